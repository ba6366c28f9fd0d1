// The default figure through the whole pipeline (4 sensors on a ring, as the synthetic
// generator makes them): the reconstructed surface against the true, posed mesh.
#include <gtest/gtest.h>

#include <array>
#include <cmath>
#include <glm/gtc/matrix_transform.hpp>
#include <set>
#include <tuple>
#include <unordered_map>

#include "test_util.h"
#include "tp/capture/datasets.h"
#include "tp/capture/synth.h"
#include "tp/recon/eye_views.h"
#include "mesh_distance.h"
#include "tp/recon/reconstructor.h"

namespace tp {
namespace {

struct FigureError {
  double mean = 0, worst = 0;
};

FigureError figure_error(bool noise) {
  SynthOptions o;
  o.depth_noise.enabled = noise;
  o.color_noise_sigma = noise ? 1.5f : 0.f;
  auto src = SynthSource::create(o);
  EXPECT_TRUE(src.ok());
  CaptureFrame frame;
  EXPECT_TRUE((*src)->render(0, frame).ok());
  auto cal = std::make_shared<CalibrationSet>(build_calibration((*src)->rig()));
  Reconstructor rec((*src)->rig(), cal);
  DisplayParams mono;
  mono.eye_separation_m = 0.f;
  const ViewFeedback f = make_feedback(1, 0, {user_eyes(0, scene_from_head_look_at({0, -2.5f, 1.5f}, {0, 0, 1}), mono)}, ReconstructionMode::kI);
  AvatarGeometry g;
  FrameStats st;
  EXPECT_TRUE(rec.run(frame, f, glm::mat4(1.f), {}, g, st).ok());
  EXPECT_GT(g.triangles.size(), 20000u);
  // Covered: the vertex is the surface some sensor measured (its depth along that sensor's ray
  // agrees within the truncation limit with the noiseless depth image there).
  const SensorRig& rig = (*src)->rig();
  const TriMesh& truth = (*src)->scene().objects()[0].mesh;
  test::MeshDistance dist(truth, 0.02f);
  double sum = 0, worst = 0;
  int covered = 0;
  for (const glm::vec3& p : g.positions) {
    bool seen = false;
    for (size_t s = 0; s < rig.sensors.size() && !seen; ++s) {
      const SensorModel& sm = rig.sensors[s];
      glm::vec3 c = transform_point(sm.depth_from_volume(), p);
      if (c.z <= 0) continue;
      glm::vec2 px = project_point(sm.depth, c);
      int x = int(std::lround(px.x)), y = int(std::lround(px.y));
      if (x < 0 || y < 0 || x >= sm.depth.width || y >= sm.depth.height) continue;
      uint16_t mm = frame.sensors[s].depth.at(x, y);
      seen = mm && std::abs(mm * 0.001f - c.z) < 0.01f;
    }
    if (!seen) continue;
    ++covered;
    double d = dist(p);
    sum += d;
    if (d > worst && getenv("TP_DEBUG_WORST")) std::printf("worst so far %.1f mm at (%.3f %.3f %.3f)\n", d * 1e3, p.x, p.y, p.z);
    worst = std::max(worst, d);
  }
  EXPECT_GT(covered, int(g.positions.size() * 0.6));
  const double mean = sum / std::max(1, covered);
  std::printf("figure (%s): %zu vertices (%d covered), %u triangles, mean distance %.3f mm, max %.3f mm\n",
              noise ? "depth noise on" : "noiseless", g.positions.size(), covered, st.triangles, mean * 1e3, worst * 1e3);
  return {mean, worst};
}

TEST(ReconstructionFigure, SurfaceMatchesTheTrueMeshWhereCovered) {
  FigureError e = figure_error(false);
  EXPECT_LT(e.mean, 0.002);
  EXPECT_LT(e.worst, 0.01);
}

// With the (Kinect-v1, about 8.6 mm at 2.4 m) noise model the filtered, fused surface stays
// within a few millimetres on average.
TEST(ReconstructionFigure, NoisyCaptureStaysClose) {
  FigureError e = figure_error(true);
  EXPECT_LT(e.mean, 0.005);
}

// Integrating only the octants the points reach (ReconstructionParams::octant_occupancy)
// leaves out voxels that hold no surface: the same mesh as whole bricks, from far fewer voxels,
// in every mode and at a lower level of detail. (Under the rule of 4.4 alone: the fill of
// unmeasured voxels reaches into every octant of whole bricks, so it fills more there.)
TEST(ReconstructionFigure, OctantsThePointsReachGiveTheWholeBricksMesh) {
  auto src = SynthSource::create(SynthOptions());
  ASSERT_TRUE(src.ok());
  auto cal = std::make_shared<CalibrationSet>(build_calibration((*src)->rig()));
  DisplayParams mono;
  mono.eye_separation_m = 0.f;
  for (uint64_t index : {0u, 9u}) {
    CaptureFrame frame;
    ASSERT_TRUE((*src)->render(index, frame).ok());
    for (ReconstructionMode mode : {ReconstructionMode::kI, ReconstructionMode::kIV})
      for (float distance : {2.5f, 9.f}) {
        const ViewFeedback f = make_feedback(1, 0, {user_eyes(0, scene_from_head_look_at({0, -distance, 1.5f}, {0, 0, 1}), mono)}, mode);
        AvatarGeometry g[2];
        FrameStats st[2];
        for (int octants = 0; octants < 2; ++octants) {
          ReconstructionParams p;
          p.octant_occupancy = octants == 1;
          p.fill_passes = 0;
          Reconstructor rec((*src)->rig(), cal, p);
          ASSERT_TRUE(rec.run(frame, f, glm::mat4(1.f), {}, g[octants], st[octants]).ok());
        }
        SCOPED_TRACE("frame " + std::to_string(index) + ", mode " + std::to_string(int(mode)) + ", at " + std::to_string(distance) + " m");
        ASSERT_GT(g[0].triangles.size(), 1000u);
        EXPECT_EQ(st[0].bricks_visible, st[1].bricks_visible);
        EXPECT_LT(double(st[1].voxels_integrated), 0.8 * double(st[0].voxels_integrated));
        EXPECT_EQ(g[0].triangles, g[1].triangles);
        EXPECT_EQ(g[0].positions, g[1].positions);
      }
  }
}

// Pixels without a return beside depth edges (the synthetic sensors drop them, as real ones
// do) leave voxels near a surface unknown: unintegrated, so marching cubes skips their cubes
// and the surface gets holes, most where an arm is seen past the torso. The fill of unmeasured
// voxels (ReconstructionParams::fill_passes) closes most of them; what it adds lies near the
// true surface.
// Every pass of the fill after the first scans only the rows beside the last pass's fills
// (within the brick and across its six faces): the same volume as scanning every row, on the
// figure's frames (three passes, so the second and third rely on it).
TEST(ReconstructionFigure, LaterFillPassesFindEveryCandidate) {
  auto src = SynthSource::create(SynthOptions());
  ASSERT_TRUE(src.ok());
  auto cal = std::make_shared<CalibrationSet>(build_calibration((*src)->rig()));
  const ViewFeedback f = make_feedback(1, 0, {user_eyes(0, scene_from_head_look_at({0, -2.5f, 1.5f}, {0, 0, 1}), DisplayParams())},
                                       ReconstructionMode::kI);
  for (uint64_t index : {0u, 9u}) {
    SCOPED_TRACE("frame " + std::to_string(index));
    CaptureFrame frame;
    ASSERT_TRUE((*src)->render(index, frame).ok());
    ReconstructionParams rows_p, all_p;
    rows_p.fill_passes = all_p.fill_passes = 3;
    all_p.fill_scan_all = true;
    Reconstructor rows((*src)->rig(), cal, rows_p), all((*src)->rig(), cal, all_p);
    AvatarGeometry g0, g1;
    FrameStats st0, st1;
    ASSERT_TRUE(rows.run(frame, f, glm::mat4(1.f), {}, g0, st0).ok());
    ASSERT_TRUE(all.run(frame, f, glm::mat4(1.f), {}, g1, st1).ok());
    EXPECT_GT(st0.voxels_filled, 1000u);
    EXPECT_EQ(st0.voxels_filled, st1.voxels_filled);
    const glm::ivec3 voxels = rows.grid().dims * kBrickSide;
    size_t differ = 0;
    for (int z = 0; z < voxels.z; ++z)
      for (int y = 0; y < voxels.y; ++y)
        for (int x = 0; x < voxels.x; ++x) differ += rows.voxel_value({x, y, z}) != all.voxel_value({x, y, z});
    EXPECT_EQ(differ, 0u);
    EXPECT_EQ(g0.triangles, g1.triangles);
  }
}

TEST(ReconstructionFigure, FillClosesTheHolesDepthEdgesLeave) {
  auto src = SynthSource::create(SynthOptions());
  ASSERT_TRUE(src.ok());
  auto cal = std::make_shared<CalibrationSet>(build_calibration((*src)->rig()));
  DisplayParams mono;
  mono.eye_separation_m = 0.f;
  const ViewFeedback f = make_feedback(1, 0, {user_eyes(0, scene_from_head_look_at({0, -2.5f, 1.5f}, {0, 0, 1}), mono)}, ReconstructionMode::kI);
  for (uint64_t index : {0u, 9u}) {
    SCOPED_TRACE("frame " + std::to_string(index));
    CaptureFrame frame;
    ASSERT_TRUE((*src)->render(index, frame).ok());
    const test::MeshDistance dist((*src)->scene().objects()[0].mesh, 0.02f);
    size_t open[2], far[2], vertices[2];
    uint32_t filled[2];
    for (int fill = 0; fill < 2; ++fill) {
      ReconstructionParams p;
      p.fill_passes = fill ? 2 : 0;
      Reconstructor rec((*src)->rig(), cal, p);
      AvatarGeometry g;
      FrameStats st;
      ASSERT_TRUE(rec.run(frame, f, glm::mat4(1.f), {}, g, st).ok());
      // Open edges above the feet (the floor clip cuts the soles open).
      open[fill] = 0;
      for (const auto& [a, b] : test::open_edges(g.triangles)) open[fill] += g.positions[a].z > 0.15f && g.positions[b].z > 0.15f;
      far[fill] = 0;
      for (const glm::vec3& q : g.positions) far[fill] += dist(q) > 0.015f;
      vertices[fill] = g.positions.size();
      filled[fill] = st.voxels_filled;
    }
    std::printf("frame %llu: open edges above the feet %zu -> %zu with the fill (%u voxels filled); vertices farther than 1.5 cm "
                "from the true surface %zu of %zu -> %zu of %zu\n",
                (unsigned long long)index, open[0], open[1], filled[1], far[0], vertices[0], far[1], vertices[1]);
    EXPECT_EQ(filled[0], 0u);
    EXPECT_GT(filled[1], 500u);
    EXPECT_GT(open[0], 500u) << "the capture has the holes this test is about";
    EXPECT_LT(open[1] * 4, open[0]);
    EXPECT_LT(double(far[1]), 0.015 * double(vertices[1]));
  }
}

// On real depth (Kinect v1, RealSense D415: one sensor each, with the holes, flying pixels and
// quantization of real sensors) the octants leave out only surface no point measured: every
// triangle they keep is one of the whole bricks' mesh, and every one they drop lies farther
// than a voxel from every foreground point (where a sensor's shadow meets the free space it
// sees, not a surface), so the mesh has fewer open edges, not more.
TEST(ReconstructionFigure, OctantsDropOnlyUnmeasuredSurfaceOnRealDepth) {
  for (const char* name : {"pcl_five_people_kinect", "vcl3d_realsense_d415_person"}) {
    TP_REQUIRE_DATA(name);
    SCOPED_TRACE(name);
    auto d = load_dataset(data_path);
    ASSERT_TRUE(d.ok()) << d.error();
    auto cal = std::make_shared<CalibrationSet>(build_calibration(d->rig));
    DisplayParams mono;
    mono.eye_separation_m = 0.f;
    const glm::vec3 c = d->rig.volume.center();
    const ViewFeedback f =
        make_feedback(1, 0, {user_eyes(0, scene_from_head_look_at(c + glm::vec3(0, -2.5f, 0.5f), c), mono)}, ReconstructionMode::kI);
    AvatarGeometry g[2];
    FrameStats st[2];
    std::vector<glm::vec3> points;  // every sensor's foreground points
    for (int octants = 0; octants < 2; ++octants) {
      ReconstructionParams p;
      p.octant_occupancy = octants == 1;
      p.fill_passes = 0;  // (as above)
      Reconstructor rec(d->rig, cal, p);
      ASSERT_TRUE(rec.run(d->frames[0], f, glm::mat4(1.f), {}, g[octants], st[octants]).ok());
      if (octants == 0)
        for (size_t s = 0; s < d->rig.sensors.size(); ++s) {
          const SensorMaps& m = rec.sensor_maps(s);
          for (size_t i = 0; i < m.foreground.size(); ++i)
            if (m.foreground[i]) points.push_back(m.point(i));
        }
    }
    ASSERT_GT(g[0].triangles.size(), 1000u);
    EXPECT_LT(double(st[1].voxels_integrated), 0.8 * double(st[0].voxels_integrated));
    // Triangles as their corner positions, in a canonical order.
    using test::Corners;
    auto corners = [](const AvatarGeometry& m, const glm::uvec3& t) { return test::sorted_corners(m.positions, t); };
    std::set<Corners> kept;
    for (const glm::uvec3& t : g[1].triangles) kept.insert(corners(g[1], t));
    std::set<Corners> whole;
    for (const glm::uvec3& t : g[0].triangles) whole.insert(corners(g[0], t));
    for (const Corners& k : kept) ASSERT_TRUE(whole.count(k)) << "a triangle the whole bricks do not make";
    // The dropped ones: their centroids against the points (a 1 cm hash grid, 3 x 3 x 3 cells).
    const float cell = 0.01f, reach = 0.01f;
    auto key = [&](glm::ivec3 q) { return (int64_t(q.x) * 73856093) ^ (int64_t(q.y) * 19349663) ^ (int64_t(q.z) * 83492791); };
    std::unordered_multimap<int64_t, glm::vec3> grid;
    for (const glm::vec3& p : points) grid.emplace(key(glm::ivec3(glm::floor(p / cell))), p);
    size_t dropped = 0, near = 0;
    for (const glm::uvec3& t : g[0].triangles) {
      if (kept.count(corners(g[0], t))) continue;
      ++dropped;
      const glm::vec3 m = (g[0].positions[t.x] + g[0].positions[t.y] + g[0].positions[t.z]) / 3.f;
      const glm::ivec3 q(glm::floor(m / cell));
      bool close = false;
      for (int dz = -1; dz <= 1 && !close; ++dz)
        for (int dy = -1; dy <= 1 && !close; ++dy)
          for (int dx = -1; dx <= 1 && !close; ++dx) {
            auto range = grid.equal_range(key(q + glm::ivec3(dx, dy, dz)));
            for (auto it = range.first; it != range.second && !close; ++it) close = glm::length(it->second - m) < reach;
          }
      near += close;
    }
    const size_t open0 = test::open_edges(g[0].triangles).size(), open1 = test::open_edges(g[1].triangles).size();
    std::printf("%s: %llu -> %llu voxels, %zu -> %zu triangles (%zu dropped, %zu of them within 1 cm of a point), %zu -> %zu open edges\n",
                name, (unsigned long long)st[0].voxels_integrated, (unsigned long long)st[1].voxels_integrated, g[0].triangles.size(),
                g[1].triangles.size(), dropped, near, open0, open1);
    EXPECT_EQ(near, 0u);
    EXPECT_LE(open1, open0);
  }
}

}  // namespace
}  // namespace tp
