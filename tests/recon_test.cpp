// Known-answer tests of the geometry pipeline (sections 4.1-4.5): the generated marching-cubes
// table, surface accuracy and watertightness on a synthetic sphere, culling, LOD, modes and
// bad input.
#include <gtest/gtest.h>

#include <cmath>
#include <glm/gtc/matrix_transform.hpp>
#include <map>
#include <random>
#include <set>
#include <thread>

#include "tp/capture/synth.h"
#include "tp/recon/integrate.h"
#include "tp/recon/mc_table.h"
#include "tp/recon/reconstructor.h"

namespace tp {
namespace {

const glm::vec3 kCenter(0.f, 0.f, 1.25f);
constexpr float kRadius = 0.4f;

// Six sensors on the axes around the sphere, 1.8 m from its centre.
SensorRig six_axis_rig() {
  SensorRig rig = make_ring_rig();
  SensorModel proto = rig.sensors[0];
  rig.sensors.clear();
  const glm::vec3 dirs[6] = {{1, 0, 0}, {-1, 0, 0}, {0, 1, 0}, {0, -1, 0}, {0, 0, 1}, {0, 0, -1}};
  for (int i = 0; i < 6; ++i) {
    SensorModel s = proto;
    s.name = "axis" + std::to_string(i);
    s.volume_from_depth = world_from_camera_look_at(kCenter + 1.8f * dirs[i], kCenter, {0, 0, 1});
    rig.sensors.push_back(s);
  }
  return rig;
}

struct Scene {
  SensorRig rig;
  std::shared_ptr<CalibrationSet> cal;
  CaptureFrame frame;
};

const Scene& sphere_scene() {
  static Scene* scene = [] {
    auto* s = new Scene;
    SynthOptions o;
    o.background = false;
    o.depth_noise.enabled = false;
    o.color_noise_sigma = 0;
    auto src = SynthSource::create(o, make_sphere_subject(kCenter, kRadius), six_axis_rig());
    EXPECT_TRUE(src.ok()) << src.error();
    s->rig = (*src)->rig();
    s->cal = std::make_shared<CalibrationSet>(build_calibration(s->rig));
    EXPECT_TRUE((*src)->render(0, s->frame).ok());
    return s;
  }();
  return *scene;
}

// A viewer at `eye` looking at the sphere (scene = volume frame).
ViewFeedback look_at(glm::vec3 eye, ReconstructionMode mode, float fov_deg = 60.f, glm::vec3 target = kCenter) {
  ViewFeedback f;
  EyeView e;
  e.view = glm::lookAt(eye, target, glm::vec3(0, 0, 1));
  e.projection = glm::perspective(glm::radians(fov_deg), 16.f / 9.f, 0.05f, 100.f);
  e.viewport_width = 1280;
  e.viewport_height = 720;
  f.eyes.push_back(e);
  f.mode = mode;
  f.switches = PipelineSwitches::for_mode(mode);
  return f;
}

struct Result3 {
  AvatarGeometry mesh;
  FrameStats stats;
};

Result3 reconstruct(const Scene& s, const ViewFeedback& f, const std::vector<OccluderBuffer>& occ = {},
                    Reconstructor** keep = nullptr) {
  static std::vector<std::unique_ptr<Reconstructor>> keepalive;
  keepalive.push_back(std::make_unique<Reconstructor>(s.rig, s.cal));
  Result3 r;
  Status st = keepalive.back()->run(s.frame, f, glm::mat4(1.f), occ, r.mesh, r.stats);
  EXPECT_TRUE(st.ok()) << st.message();
  if (keep) *keep = keepalive.back().get();
  return r;
}

TEST(McTable, IsCompleteAndConsistent) {
  const McTable& t = mc_table();
  EXPECT_EQ(t.triangle_count[0], 0);
  EXPECT_EQ(t.triangle_count[255], 0);
  int max_tris = 0;
  for (int m = 1; m < 255; ++m) {
    EXPECT_GT(t.triangle_count[m], 0) << m;
    max_tris = std::max(max_tris, int(t.triangle_count[m]));
    uint16_t used = 0;
    std::map<std::pair<int, int>, int> directed;
    for (int i = 0; i < t.triangle_count[m] * 3; ++i) used |= uint16_t(1u << t.edges[m][i]);
    EXPECT_EQ(used, t.edge_mask[m]) << "every crossing edge gets a vertex, no other edge does; case " << m;
    // Every crossing edge lies on exactly one corner pair of different signs.
    for (int e = 0; e < 12; ++e) {
      const bool a = (m >> mc_edge_corner(e, 0)) & 1, b = (m >> mc_edge_corner(e, 1)) & 1;
      EXPECT_EQ(bool((t.edge_mask[m] >> e) & 1), a != b);
    }
  }
  EXPECT_LE(max_tris, kMcMaxTriangles);
  // One inside corner: a single triangle whose normal points away from that corner.
  const int e0 = t.edges[1][0], e1 = t.edges[1][1], e2 = t.edges[1][2];
  auto mid = [](int e) {
    glm::vec3 a(mc_edge_corner(e, 0) & 1, (mc_edge_corner(e, 0) >> 1) & 1, (mc_edge_corner(e, 0) >> 2) & 1);
    glm::vec3 b(mc_edge_corner(e, 1) & 1, (mc_edge_corner(e, 1) >> 1) & 1, (mc_edge_corner(e, 1) >> 2) & 1);
    return 0.5f * (a + b);
  };
  glm::vec3 n = glm::cross(mid(e1) - mid(e0), mid(e2) - mid(e0));
  EXPECT_GT(glm::dot(n, glm::vec3(1, 1, 1)), 0.f);
  EXPECT_EQ(t.triangle_count[1], 1);
}

TEST(Reconstruction, SphereIsAccurateAndWatertight) {
  const Scene& s = sphere_scene();
  Result3 r = reconstruct(s, look_at({0, -3, 1.25f}, ReconstructionMode::kI));
  ASSERT_GT(r.mesh.triangles.size(), 10000u);
  double sum = 0, worst = 0;
  for (const glm::vec3& p : r.mesh.positions) {
    double e = std::abs(glm::length(p - kCenter) - kRadius);
    sum += e;
    worst = std::max(worst, e);
  }
  const double mean = sum / double(r.mesh.positions.size());
  EXPECT_LT(mean, 0.002) << "mean distance to the true surface";
  EXPECT_LT(worst, 0.01) << "max distance: one voxel";
  // Watertight and consistently oriented: every directed edge once, its reverse once.
  std::map<std::pair<uint32_t, uint32_t>, int> directed;
  for (const glm::uvec3& t : r.mesh.triangles)
    for (int k = 0; k < 3; ++k) ++directed[{t[k], t[(k + 1) % 3]}];
  size_t boundary = 0, nonmanifold = 0;
  for (const auto& [e, n] : directed) {
    if (n != 1) ++nonmanifold;
    if (!directed.count({e.second, e.first})) ++boundary;
  }
  EXPECT_EQ(boundary, 0u);
  EXPECT_EQ(nonmanifold, 0u);
  // Euler characteristic of a sphere: V - E + F = 2.
  const long V = long(r.mesh.positions.size()), F = long(r.mesh.triangles.size()), E = long(directed.size() / 2);
  EXPECT_EQ(V - E + F, 2);
  // Outward orientation: normals point away from the centre.
  int outward = 0;
  for (const glm::uvec3& t : r.mesh.triangles) {
    glm::vec3 a = r.mesh.positions[t.x], b = r.mesh.positions[t.y], c = r.mesh.positions[t.z];
    outward += glm::dot(glm::cross(b - a, c - a), (a + b + c) / 3.f - kCenter) > 0;
  }
  EXPECT_EQ(outward, int(r.mesh.triangles.size()));
  EXPECT_EQ(r.stats.backfacing_removed, 0u);
  std::printf("sphere: %u bricks occupied, %zu triangles, mean error %.3f mm, max %.3f mm, artificial cubes skipped %u\n",
              r.stats.bricks_occupied, r.mesh.triangles.size(), mean * 1e3, worst * 1e3, r.stats.artificial_cubes_skipped);
}

// The integration kernel's instruction sets give the same volume as the scalar body, and the
// scalar body (trilinear projection per octant) matches the direct per-voxel rule fuse_voxel.
TEST(Reconstruction, IntegrationKernelsAgreeWithTheDirectRule) {
  const Scene& s = sphere_scene();
  const ViewFeedback f = look_at({0, -3, 1.25f}, ReconstructionMode::kI);
  Reconstructor scalar(s.rig, s.cal);
  ASSERT_TRUE(scalar.set_isa(Isa::kScalar));
  AvatarGeometry g0;
  FrameStats st0;
  ASSERT_TRUE(scalar.run(s.frame, f, glm::mat4(1.f), {}, g0, st0).ok());
  const BrickGrid& grid = scalar.grid();
  const glm::ivec3 voxels = grid.dims * kBrickSide;

  // Against fuse_voxel at the voxel centres, with every sensor (the pipeline uses the sensors
  // whose points touched the brick; elsewhere the rule agrees by construction).
  std::vector<SensorDepthView> views;
  for (size_t k = 0; k < s.rig.sensors.size(); ++k) {
    const SensorMaps& m = scalar.sensor_maps(k);
    const CameraIntrinsics& cam = s.rig.sensors[k].depth;
    views.push_back({s.cal->sensors[k].tsdf_to_d.view(), m.packed.data(), m.width, m.height, 1.f / float(m.scale),
                     float(cam.width) - 0.5f, float(cam.height) - 0.5f});
  }
  size_t near_surface = 0, close = 0;
  for (int z = 0; z < voxels.z; ++z)
    for (int y = 0; y < voxels.y; ++y)
      for (int x = 0; x < voxels.x; ++x) {
        const float v = scalar.voxel_value({x, y, z});
        if (!integrated(v) || std::abs(v) >= 0.9f * 0.03f) continue;
        const glm::ivec3 g(x, y, z);
        const float direct = fuse_voxel(views.data(), int(views.size()), grid.voxel_center(g / kBrickSide, g % kBrickSide), 0.03f);
        ++near_surface;
        close += std::abs(direct - v) < 1e-3f;
      }
  ASSERT_GT(near_surface, 10000u);
  EXPECT_GT(double(close) / double(near_surface), 0.99) << close << " of " << near_surface << " within 1 mm";

  for (Isa isa : {Isa::kAvx2, Isa::kAvx512}) {
    Reconstructor vec(s.rig, s.cal);
    if (!vec.set_isa(isa)) {
      std::printf("%s not supported on this CPU: not compared\n", isa_name(isa));
      continue;
    }
    AvatarGeometry g1;
    FrameStats st1;
    ASSERT_TRUE(vec.run(s.frame, f, glm::mat4(1.f), {}, g1, st1).ok());
    // Fused multiply-adds round differently: a voxel right on a pixel border may read the
    // neighbouring pixel. Nearly all voxels agree to rounding, and the surfaces match.
    size_t both = 0, same = 0, mismatch = 0;
    for (int z = 0; z < voxels.z; ++z)
      for (int y = 0; y < voxels.y; ++y)
        for (int x = 0; x < voxels.x; ++x) {
          const float a = scalar.voxel_value({x, y, z}), b = vec.voxel_value({x, y, z});
          mismatch += integrated(a) != integrated(b);
          if (!integrated(a) || !integrated(b)) continue;
          ++both;
          same += std::abs(a - b) < 1e-5f;
        }
    EXPECT_LT(double(mismatch), 1e-4 * double(both)) << isa_name(isa);
    EXPECT_GT(double(same), 0.999 * double(both)) << isa_name(isa) << ": " << same << " of " << both;
    EXPECT_NEAR(double(g1.triangles.size()), double(g0.triangles.size()), 0.002 * double(g0.triangles.size())) << isa_name(isa);
  }
}

// Octant occupancy: the octants no point reaches stay unintegrated, every other voxel keeps
// the value whole bricks give it (the same kernel, the same sensors), with each instruction set.
// The fill of an unmeasured voxel: the mean of its measured neighbours (|v| < limit), not of
// free (+limit), behind (-limit) or unintegrated ones; none measured: it stays unintegrated.
TEST(Reconstruction, UnmeasuredVoxelTakesTheMeanOfItsMeasuredNeighbours) {
  const float L = 0.03f;
  const float a[6] = {0.01f, kUnintegrated, L, -0.02f, -L, kUnintegrated};
  EXPECT_FLOAT_EQ(unmeasured_fill(a, L), -0.005f);
  const float b[6] = {L, -L, kUnintegrated, kUnintegrated, L, L};
  EXPECT_EQ(unmeasured_fill(b, L), kUnintegrated);
  const float c[6] = {0.004f, 0.002f, 0.006f, 0.f, 0.008f, 0.01f};
  EXPECT_FLOAT_EQ(unmeasured_fill(c, L), 0.005f);
  const float d[6] = {0.01f, -0.01f, kUnintegrated, kUnintegrated, kUnintegrated, kUnintegrated};
  EXPECT_GT(unmeasured_fill(d, L), 0.f) << "never exactly 0, as integrated values";
  EXPECT_TRUE(integrated(unmeasured_fill(d, L)));
}

TEST(Reconstruction, OctantsNotReachedStayUnintegratedAndTheRestIsUnchanged) {
  const Scene& s = sphere_scene();
  const ViewFeedback f = look_at({0, -3, 1.25f}, ReconstructionMode::kI);
  for (Isa isa : {Isa::kScalar, Isa::kAvx2, Isa::kAvx512}) {
    ReconstructionParams whole_p, octant_p;
    whole_p.octant_occupancy = false;
    Reconstructor whole(s.rig, s.cal, whole_p), octants(s.rig, s.cal, octant_p);
    if (!whole.set_isa(isa) || !octants.set_isa(isa)) continue;
    AvatarGeometry g0, g1;
    FrameStats st0, st1;
    ASSERT_TRUE(whole.run(s.frame, f, glm::mat4(1.f), {}, g0, st0).ok());
    ASSERT_TRUE(octants.run(s.frame, f, glm::mat4(1.f), {}, g1, st1).ok());
    EXPECT_EQ(st0.bricks_visible, st1.bricks_visible);
    EXPECT_LT(st1.voxels_integrated, st0.voxels_integrated) << isa_name(isa);
    const glm::ivec3 voxels = whole.grid().dims * kBrickSide;
    size_t in_whole = 0, in_octants = 0, differ = 0;
    for (int z = 0; z < voxels.z; ++z)
      for (int y = 0; y < voxels.y; ++y)
        for (int x = 0; x < voxels.x; ++x) {
          const float a = whole.voxel_value({x, y, z}), b = octants.voxel_value({x, y, z});
          in_whole += integrated(a);
          in_octants += integrated(b);
          differ += integrated(b) && a != b;
        }
    EXPECT_EQ(differ, 0u) << isa_name(isa);
    EXPECT_LT(in_octants, in_whole) << isa_name(isa);
    EXPECT_EQ(g0.triangles, g1.triangles) << isa_name(isa);
    EXPECT_EQ(g0.positions, g1.positions) << isa_name(isa);
  }
}

// A capture reused at the same level keeps its image maps: the same avatar, stage 3 skipped;
// a new level or a new frame processes the images again.
TEST(Reconstruction, RepeatedCaptureReusesItsImageMaps) {
  const Scene& s = sphere_scene();
  Reconstructor rec(s.rig, s.cal);
  AvatarGeometry a, b, c;
  FrameStats sa, sb, sc;
  const ViewFeedback near_view = look_at({0, -3, 1.25f}, ReconstructionMode::kIV);
  ASSERT_TRUE(rec.run(s.frame, near_view, glm::mat4(1.f), {}, a, sa).ok());
  ASSERT_TRUE(rec.run(s.frame, look_at({0.2f, -3, 1.25f}, ReconstructionMode::kIV), glm::mat4(1.f), {}, b, sb).ok());
  EXPECT_FALSE(sa.images_reused);
  EXPECT_TRUE(sb.images_reused);
  EXPECT_EQ(sa.bricks_occupied, sb.bricks_occupied);
  ASSERT_TRUE(rec.run(s.frame, near_view, glm::mat4(1.f), {}, c, sc).ok());
  EXPECT_EQ(c.triangles, a.triangles);
  EXPECT_EQ(c.positions, a.positions);
  CaptureFrame other = s.frame;
  other.index += 1;
  ASSERT_TRUE(rec.run(other, near_view, glm::mat4(1.f), {}, c, sc).ok());
  EXPECT_FALSE(sc.images_reused);
  ASSERT_TRUE(rec.run(other, look_at({0, -30, 1.25f}, ReconstructionMode::kIV), glm::mat4(1.f), {}, c, sc).ok());
  EXPECT_FALSE(sc.images_reused) << "another level of detail";
}

// prepare() does stages 2 and 3 ahead of the feedback: the run that follows at that level
// reuses them and gives what a run alone gives; at another level it does them again.
TEST(Reconstruction, PreparedCaptureGivesTheSameAvatar) {
  const Scene& s = sphere_scene();
  const ViewFeedback view = look_at({0, -3, 1.25f}, ReconstructionMode::kIV);
  Reconstructor alone(s.rig, s.cal), prepared(s.rig, s.cal);
  AvatarGeometry a, b;
  FrameStats sa, sb;
  ASSERT_TRUE(alone.run(s.frame, view, glm::mat4(1.f), {}, a, sa).ok());
  ASSERT_TRUE(prepared.prepare(s.frame, sa.geometry_lod).ok());
  ASSERT_TRUE(prepared.run(s.frame, view, glm::mat4(1.f), {}, b, sb).ok());
  EXPECT_TRUE(sb.images_reused);
  EXPECT_EQ(b.triangles, a.triangles);
  EXPECT_EQ(b.positions, a.positions);
  EXPECT_EQ(sb.bricks_occupied, sa.bricks_occupied);
  CaptureFrame other = s.frame;
  other.index += 1;
  ASSERT_TRUE(prepared.prepare(other, sa.geometry_lod * 0.5f).ok());
  ASSERT_TRUE(prepared.run(other, view, glm::mat4(1.f), {}, b, sb).ok());
  EXPECT_FALSE(sb.images_reused) << "prepared at another level";
  EXPECT_EQ(b.triangles, a.triangles);
  // Bad levels and frames are refused.
  EXPECT_FALSE(prepared.prepare(s.frame, 0.f).ok());
  EXPECT_FALSE(prepared.prepare(s.frame, std::nanf("")).ok());
  EXPECT_FALSE(prepared.prepare(s.frame, 1.5f).ok());
  CaptureFrame empty;
  EXPECT_FALSE(prepared.prepare(empty, 1.f).ok());
}

// The same capture with the same visible bricks keeps its TSDF and vertices: only the triangles
// are made again for the new eyes, and the avatar is what a fresh reconstructor gives. Other
// visible bricks (frustum) or another capture integrate again.
TEST(Reconstruction, RepeatedCaptureAndBricksKeepTheirTsdf) {
  const Scene& s = sphere_scene();
  Reconstructor rec(s.rig, s.cal);
  const ViewFeedback front = look_at({0, -3, 1.25f}, ReconstructionMode::kII);
  const ViewFeedback side = look_at({-3, -0.5f, 1.25f}, ReconstructionMode::kII);
  const ViewFeedback left = look_at({-0.3f, -3, 1.25f}, ReconstructionMode::kII, 10, {-0.3f, 0, 1.25f});
  auto expect_fresh = [&](const ViewFeedback& f, const CaptureFrame& frame, const AvatarGeometry& g, const char* what) {
    Reconstructor fresh(s.rig, s.cal);
    AvatarGeometry e;
    FrameStats st;
    ASSERT_TRUE(fresh.run(frame, f, glm::mat4(1.f), {}, e, st).ok());
    EXPECT_EQ(g.triangles, e.triangles) << what;
    EXPECT_EQ(g.positions, e.positions) << what;
  };
  AvatarGeometry g;
  FrameStats st;
  ASSERT_TRUE(rec.run(s.frame, front, glm::mat4(1.f), {}, g, st).ok());
  EXPECT_FALSE(st.tsdf_reused);
  ASSERT_TRUE(rec.run(s.frame, side, glm::mat4(1.f), {}, g, st).ok());
  EXPECT_TRUE(st.tsdf_reused) << "the same capture and bricks, other eyes";
  EXPECT_EQ(st.voxels_integrated, 0u);
  expect_fresh(side, s.frame, g, "other eyes");
  // Kept triangles, by source id: the same corners as in the first run of this vertex set.
  const AvatarGeometry side_mesh = g;
  ASSERT_EQ(g.triangle_source.size(), g.triangles.size());
  // The back-face test off and on again on the kept triangles (modes I and II).
  const ViewFeedback side_all = look_at({-3, -0.5f, 1.25f}, ReconstructionMode::kI);
  ASSERT_TRUE(rec.run(s.frame, side_all, glm::mat4(1.f), {}, g, st).ok());
  EXPECT_TRUE(st.tsdf_reused);
  EXPECT_EQ(st.backfacing_removed, 0u);
  expect_fresh(side_all, s.frame, g, "mode I on kept triangles");
  EXPECT_EQ(g.source_triangles, side_mesh.source_triangles);
  EXPECT_EQ(g.triangles.size(), size_t(g.source_triangles)) << "mode I keeps every triangle";
  EXPECT_EQ(g.vertex_generation, side_mesh.vertex_generation);
  size_t matched = 0;
  for (size_t k = 0; k < side_mesh.triangles.size(); ++k) {
    const uint32_t src = side_mesh.triangle_source[k];
    ASSERT_LT(src, g.triangles.size());
    for (int c = 0; c < 3; ++c) ASSERT_EQ(side_mesh.positions[side_mesh.triangles[k][c]], g.positions[g.triangles[src][c]]);
    ++matched;
  }
  EXPECT_GT(matched, 100u);
  ASSERT_TRUE(rec.run(s.frame, front, glm::mat4(1.f), {}, g, st).ok());
  EXPECT_TRUE(st.tsdf_reused);
  EXPECT_GT(st.backfacing_removed, 0u);
  expect_fresh(front, s.frame, g, "mode II again on kept triangles");
  ASSERT_TRUE(rec.run(s.frame, left, glm::mat4(1.f), {}, g, st).ok());
  EXPECT_FALSE(st.tsdf_reused) << "fewer bricks in the frustum";
  expect_fresh(left, s.frame, g, "a narrow frustum");
  ASSERT_TRUE(rec.run(s.frame, front, glm::mat4(1.f), {}, g, st).ok());
  EXPECT_FALSE(st.tsdf_reused) << "more bricks again";
  expect_fresh(front, s.frame, g, "back to the front view");
  CaptureFrame other = s.frame;
  other.index += 1;
  ASSERT_TRUE(rec.run(other, front, glm::mat4(1.f), {}, g, st).ok());
  EXPECT_FALSE(st.tsdf_reused) << "another capture";
  ReconstructionParams off;
  off.reuse_tsdf = false;
  Reconstructor no_reuse(s.rig, s.cal, off);
  ASSERT_TRUE(no_reuse.run(s.frame, front, glm::mat4(1.f), {}, g, st).ok());
  ASSERT_TRUE(no_reuse.run(s.frame, side, glm::mat4(1.f), {}, g, st).ok());
  EXPECT_FALSE(st.tsdf_reused);
}

// Reconstructors sharing their capture stages (one site's pipelines) process each capture once
// and give what a reconstructor of their own gives, in turn and from two threads at once; a
// stage a reconstructor still holds keeps its maps while others move on.
TEST(Reconstruction, PipelinesSharingCaptureStagesGiveTheSameAvatars) {
  const Scene& s = sphere_scene();
  std::vector<CaptureFrame> captures(4, s.frame);
  for (size_t c = 1; c < captures.size(); ++c) {
    captures[c].index += c;
    for (SensorImages& sf : captures[c].sensors) {  // the subject shifted by c pixels
      DepthImage& d = sf.depth;
      for (int y = 0; y < d.height; ++y)
        for (int x = d.width - 1; x >= 0; --x) d.at(x, y) = x >= int(c) ? d.at(x - int(c), y) : uint16_t(0);
    }
  }
  const ViewFeedback views[2] = {look_at({0, -3, 1.25f}, ReconstructionMode::kIV), look_at({-3, -0.5f, 1.25f}, ReconstructionMode::kII)};
  auto expected = [&](size_t c, int v) {
    Reconstructor own(s.rig, s.cal);
    AvatarGeometry g;
    FrameStats st;
    EXPECT_TRUE(own.run(captures[c], views[v], glm::mat4(1.f), {}, g, st).ok());
    return g;
  };
  std::vector<AvatarGeometry> expect[2];
  for (int v = 0; v < 2; ++v)
    for (size_t c = 0; c < captures.size(); ++c) expect[v].push_back(expected(c, v));

  auto cache = std::make_shared<CaptureStageCache>(2);
  Reconstructor a(s.rig, s.cal, {}, nullptr, cache), b(s.rig, s.cal, {}, nullptr, cache);
  AvatarGeometry g;
  FrameStats st;
  ASSERT_TRUE(a.run(captures[0], views[0], glm::mat4(1.f), {}, g, st).ok());
  EXPECT_FALSE(st.images_reused);
  EXPECT_EQ(g.triangles, expect[0][0].triangles);
  ASSERT_TRUE(b.run(captures[0], views[1], glm::mat4(1.f), {}, g, st).ok());
  EXPECT_TRUE(st.images_reused) << "the other pipeline's stage";
  EXPECT_EQ(g.triangles, expect[1][0].triangles);
  EXPECT_EQ(g.positions, expect[1][0].positions);
  // a moves on through every capture (past the cache's two), b keeps capture 0's maps.
  const std::vector<uint32_t> held = b.sensor_maps(0).packed;
  for (size_t c = 1; c < captures.size(); ++c) {
    ASSERT_TRUE(a.run(captures[c], views[0], glm::mat4(1.f), {}, g, st).ok());
    EXPECT_FALSE(st.images_reused) << c;
    EXPECT_EQ(g.triangles, expect[0][c].triangles) << c;
  }
  EXPECT_EQ(b.sensor_maps(0).packed, held) << "a stage someone holds is not recycled";
  // Two threads through the captures in opposite orders, twice.
  std::vector<AvatarGeometry> got[2];
  auto work = [&](int v) {
    Reconstructor& r = v == 0 ? a : b;
    for (int round = 0; round < 2; ++round)
      for (size_t k = 0; k < captures.size(); ++k) {
        const size_t c = v == 0 ? k : captures.size() - 1 - k;
        AvatarGeometry out;
        FrameStats fs;
        if (!r.run(captures[c], views[v], glm::mat4(1.f), {}, out, fs).ok()) return;
        got[v].push_back(std::move(out));
      }
  };
  std::thread t0(work, 0), t1(work, 1);
  t0.join();
  t1.join();
  for (int v = 0; v < 2; ++v) {
    ASSERT_EQ(got[v].size(), 2 * captures.size());
    for (size_t i = 0; i < got[v].size(); ++i) {
      const size_t k = i % captures.size();
      const size_t c = v == 0 ? k : captures.size() - 1 - k;
      EXPECT_EQ(got[v][i].triangles, expect[v][c].triangles) << "view " << v << ", capture " << c;
      EXPECT_EQ(got[v][i].positions, expect[v][c].positions) << "view " << v << ", capture " << c;
    }
  }
}

// The back-face test over a triangle list (the vectorized pass) keeps exactly the triangles
// front_faces_any keeps, in order, for one eye, a group's eyes and none.
TEST(Reconstruction, FrontFacingPassKeepsWhatTheTriangleTestKeeps) {
  std::mt19937 rng(7);
  std::uniform_real_distribution<float> u(-1.f, 1.f);
  std::vector<glm::vec3> positions;
  std::vector<glm::uvec3> triangles;
  for (uint32_t t = 0; t < 3001; ++t) {  // (not a whole number of blocks)
    for (int c = 0; c < 3; ++c) positions.push_back({u(rng), u(rng), u(rng)});
    triangles.push_back({3 * t, 3 * t + 1, 3 * t + 2});
  }
  TrianglePlanes planes;
  triangle_planes(positions.data(), triangles.data(), triangles.size(), planes);
  for (const std::vector<glm::vec3>& eyes : {std::vector<glm::vec3>{{0, -3, 0}},
                                              std::vector<glm::vec3>{{0, -3, 0}, {0.065f, -3, 0}, {2, 2, 1}, {-4, 0.5f, 0.2f}},
                                              std::vector<glm::vec3>{}}) {
    std::vector<uint32_t> expect;
    for (uint32_t t = 0; t < triangles.size(); ++t) {
      const glm::uvec3 tri = triangles[t];
      if (front_faces_any(positions[tri.x], positions[tri.y], positions[tri.z], eyes.data(), int(eyes.size()))) expect.push_back(t);
    }
    std::vector<uint32_t> kept(triangles.size()), referenced(positions.size(), 0u);
    kept.resize(front_facing(planes, triangles.data(), triangles.size(), eyes, kept.data(), referenced.data()));
    EXPECT_EQ(kept, expect) << eyes.size() << " eyes";
    // The planes made a block at a time: the same triangles and marks.
    std::vector<uint32_t> kept_blocks(triangles.size()), referenced_blocks(positions.size(), 0u);
    kept_blocks.resize(front_facing(positions.data(), triangles.data(), triangles.size(), eyes, kept_blocks.data(), referenced_blocks.data()));
    EXPECT_EQ(kept_blocks, expect) << eyes.size() << " eyes";
    EXPECT_EQ(referenced_blocks, referenced) << eyes.size() << " eyes";
    std::vector<uint32_t> expect_referenced(positions.size(), 0u);
    for (uint32_t t : expect) expect_referenced[triangles[t].x] = expect_referenced[triangles[t].y] = expect_referenced[triangles[t].z] = 1u;
    EXPECT_EQ(referenced, expect_referenced) << eyes.size() << " eyes";
    if (eyes.size() == 1) {
      EXPECT_GT(kept.size(), 1200u);  // about half face any one eye
      EXPECT_LT(kept.size(), 1800u);
    }
  }
}

// A reconstructor keeps state from run to run (sensor maps cleared along last frame's spans,
// occupancy counts of touched bricks, the brick lattice cache per level): after other captures
// and levels it gives exactly what a fresh one gives.
TEST(Reconstruction, StateFromEarlierRunsChangesNothing) {
  const Scene& s = sphere_scene();
  const ViewFeedback near_view = look_at({0, -3, 1.25f}, ReconstructionMode::kIV);
  ReconstructionParams p;
  p.reuse_images = false;
  Reconstructor fresh(s.rig, s.cal, p), used(s.rig, s.cal, p);
  AvatarGeometry expect, got;
  FrameStats st, expect_st;
  ASSERT_TRUE(fresh.run(s.frame, near_view, glm::mat4(1.f), {}, expect, expect_st).ok());
  ASSERT_GT(expect.triangles.size(), 1000u);
  // Another capture: half of every depth image gone, the rest shifted by 7 pixels.
  CaptureFrame other = s.frame;
  other.index += 1;
  for (SensorImages& sf : other.sensors) {
    DepthImage& d = sf.depth;
    for (int y = 0; y < d.height; ++y)
      for (int x = d.width - 1; x >= 0; --x) d.at(x, y) = x >= 7 && y < d.height / 2 ? d.at(x - 7, y) : uint16_t(0);
  }
  ASSERT_TRUE(used.run(other, near_view, glm::mat4(1.f), {}, got, st).ok());
  ASSERT_TRUE(used.run(other, look_at({0, -12, 1.25f}, ReconstructionMode::kIV), glm::mat4(1.f), {}, got, st).ok());
  ASSERT_LT(st.geometry_lod, 1.f);
  ASSERT_TRUE(used.run(s.frame, look_at({0, -12, 1.25f}, ReconstructionMode::kIV), glm::mat4(1.f), {}, got, st).ok());
  ASSERT_TRUE(used.run(other, near_view, glm::mat4(1.f), {}, got, st).ok());
  ASSERT_TRUE(used.run(s.frame, near_view, glm::mat4(1.f), {}, got, st).ok());
  EXPECT_EQ(st.bricks_occupied, expect_st.bricks_occupied);
  EXPECT_EQ(st.bricks_visible, expect_st.bricks_visible);
  for (int b = 0; b < used.grid().count(); ++b) ASSERT_EQ(used.brick_occupied(b), fresh.brick_occupied(b)) << b;
  EXPECT_EQ(got.triangles, expect.triangles);
  EXPECT_EQ(got.positions, expect.positions);
}

// The vertex pass in vector registers (AVX-512, where the CPU has it) gives the vertices of the
// edge-by-edge pass, bit for bit and in the same order (mode I: every vertex kept), across
// bricks of two levels.
TEST(Reconstruction, VectorVertexPassGivesTheEdgeByEdgeVertices) {
  const Scene& s = sphere_scene();
  if (!isa_supported(Isa::kAvx512)) GTEST_SKIP() << "no AVX-512 on this CPU: only the edge-by-edge pass runs";
  for (float distance : {3.f, 12.f}) {
    const ViewFeedback view = look_at({0, -distance, 1.25f}, ReconstructionMode::kIV);
    ReconstructionParams p;
    Reconstructor plain(s.rig, s.cal, [&] { ReconstructionParams q = p; q.simd_vertices = false; return q; }()), vec(s.rig, s.cal, p);
    AvatarGeometry a, b;
    FrameStats sa, sb;
    ASSERT_TRUE(plain.run(s.frame, view, glm::mat4(1.f), {}, a, sa).ok());
    ASSERT_TRUE(vec.run(s.frame, view, glm::mat4(1.f), {}, b, sb).ok());
    ASSERT_GT(a.triangles.size(), 500u) << distance;
    EXPECT_EQ(sa.geometry_lod < 1.f, distance > 10.f);
    EXPECT_EQ(a.positions, b.positions) << distance;
    EXPECT_EQ(a.triangles, b.triangles) << distance;
    ASSERT_TRUE(a.grid && b.grid && a.grid->edge_key && b.grid->edge_key);
    EXPECT_EQ(*a.grid->edge_key, *b.grid->edge_key) << distance << ": the vertices' edges";
    EXPECT_EQ(a.grid->edge_key->size(), a.source_vertices) << distance;
  }
}

TEST(Reconstruction, NoVertexSharedTwiceAndNoneUnused) {
  Result3 r = reconstruct(sphere_scene(), look_at({0, -3, 1.25f}, ReconstructionMode::kIV));
  std::set<std::tuple<float, float, float>> seen;
  for (const glm::vec3& p : r.mesh.positions) EXPECT_TRUE(seen.insert({p.x, p.y, p.z}).second);
  std::vector<bool> used(r.mesh.positions.size(), false);
  for (const glm::uvec3& t : r.mesh.triangles)
    for (int k = 0; k < 3; ++k) {
      ASSERT_LT(t[k], r.mesh.positions.size());
      used[t[k]] = true;
    }
  for (bool u : used) EXPECT_TRUE(u);
}

TEST(Reconstruction, BackfacingTrianglesAreRemoved) {
  const glm::vec3 eye(0, -3, 1.25f);
  Result3 all = reconstruct(sphere_scene(), look_at(eye, ReconstructionMode::kI));
  Result3 r = reconstruct(sphere_scene(), look_at(eye, ReconstructionMode::kII));
  ASSERT_GT(r.mesh.triangles.size(), 1000u);
  EXPECT_LT(r.mesh.triangles.size(), all.mesh.triangles.size() * 0.65);
  EXPECT_GT(r.stats.backfacing_removed, 0u);
  for (const glm::uvec3& t : r.mesh.triangles) {
    glm::vec3 a = r.mesh.positions[t.x], b = r.mesh.positions[t.y], c = r.mesh.positions[t.z];
    ASSERT_GT(glm::dot(glm::cross(b - a, c - a), eye - a), 0.f);
  }
  // Front-facing triangles are present: the point nearest the eye is covered.
  bool near_front = false;
  for (const glm::vec3& p : r.mesh.positions) near_front |= glm::length(p - (kCenter + glm::vec3(0, -kRadius, 0))) < 0.01f;
  EXPECT_TRUE(near_front);
}

TEST(Reconstruction, FrustumCulling) {
  const Scene& s = sphere_scene();
  // Looking away: nothing is visible, nothing integrated.
  Result3 away = reconstruct(s, look_at({0, -3, 1.25f}, ReconstructionMode::kII, 60, {0, -6, 1.25f}));
  EXPECT_EQ(away.stats.bricks_visible, 0u);
  EXPECT_EQ(away.stats.voxels_integrated, 0u);
  EXPECT_TRUE(away.mesh.triangles.empty());
  // A narrow view of the left half (-x): bricks outside the frustum are never integrated.
  Reconstructor* rec = nullptr;
  ViewFeedback left = look_at({-0.3f, -3, 1.25f}, ReconstructionMode::kII, 10, {-0.3f, 0, 1.25f});
  Result3 half = reconstruct(s, left, {}, &rec);
  Result3 full = reconstruct(s, look_at({0, -3, 1.25f}, ReconstructionMode::kII));
  EXPECT_GT(half.stats.bricks_visible, 0u);
  EXPECT_LT(half.stats.bricks_visible, full.stats.bricks_visible);
  const glm::mat4 clip = left.eyes[0].projection * left.eyes[0].view;
  for (int b = 0; b < rec->grid().count(); ++b) {
    const glm::vec3 lo = rec->grid().brick_min(rec->grid().coord(b)), hi = lo + glm::vec3(rec->grid().brick_side());
    if (rec->brick_occupied(b)) EXPECT_EQ(rec->brick_visible(b), box_in_frustum(clip, lo, hi)) << b;
    else EXPECT_FALSE(rec->brick_visible(b));
  }
  // Group feedback: an eye on each half sees the union.
  ViewFeedback group = left;
  group.eyes.push_back(look_at({0.3f, -3, 1.25f}, ReconstructionMode::kII, 10, {0.3f, 0, 1.25f}).eyes[0]);
  Result3 both = reconstruct(s, group);
  EXPECT_GT(both.stats.bricks_visible, half.stats.bricks_visible);
}

OccluderBuffer occluder_for(const EyeView& e, float depth, int x_end_fraction_pct = 100) {
  OccluderBuffer o;
  o.width = 256;
  o.height = 144;
  o.depth.assign(size_t(o.width) * o.height, 1.f);
  for (int y = 0; y < o.height; ++y)
    for (int x = 0; x < o.width * x_end_fraction_pct / 100; ++x) o.depth[size_t(y) * o.width + x] = depth;
  o.clip_from_scene = e.projection * e.view;
  return o;
}

TEST(Reconstruction, OcclusionCulling) {
  const Scene& s = sphere_scene();
  ViewFeedback f = look_at({0, -3, 1.25f}, ReconstructionMode::kIII);
  // A wall right in front of the eye hides everything.
  Result3 hidden = reconstruct(s, f, {occluder_for(f.eyes[0], 0.1f)});
  EXPECT_GT(hidden.stats.bricks_occupied, 0u);
  EXPECT_EQ(hidden.stats.bricks_visible, 0u);
  EXPECT_TRUE(hidden.mesh.triangles.empty());
  // Mode II ignores occluders.
  ViewFeedback f2 = f;
  f2.mode = ReconstructionMode::kII;
  f2.switches = PipelineSwitches::for_mode(f2.mode);
  EXPECT_GT(reconstruct(s, f2, {occluder_for(f.eyes[0], 0.1f)}).stats.bricks_visible, 0u);
  // An occluder behind the sphere (far depth) hides nothing.
  Result3 none = reconstruct(s, f, {occluder_for(f.eyes[0], 0.9999f)});
  Result3 free = reconstruct(s, f);
  EXPECT_EQ(none.stats.bricks_visible, free.stats.bricks_visible);
  // Half the screen covered: only bricks on the other half remain.
  Result3 half = reconstruct(s, f, {occluder_for(f.eyes[0], 0.1f, 50)});
  EXPECT_GT(half.stats.bricks_visible, 0u);
  EXPECT_LT(half.stats.bricks_visible, free.stats.bricks_visible);
  // Conservative for groups: a second eye without occluder sees them all again.
  ViewFeedback group = f;
  group.eyes.push_back(look_at({0.1f, -3, 1.25f}, ReconstructionMode::kIII).eyes[0]);
  OccluderBuffer second = occluder_for(group.eyes[1], 1.f);
  Result3 g = reconstruct(s, group, {occluder_for(f.eyes[0], 0.1f), second});
  EXPECT_EQ(g.stats.bricks_visible, free.stats.bricks_visible);
}

TEST(Reconstruction, LodFollowsEquationOne) {
  const Scene& s = sphere_scene();
  for (float d : {2.f, 6.f, 10.f, 20.f}) {
    ViewFeedback f = look_at({0, -d, 1.25f}, ReconstructionMode::kIV);
    Result3 r = reconstruct(s, f);
    // Expected: alpha * projected diagonal (pixels) / volume diagonal in finest voxels.
    LodView v{f.eyes[0].projection * f.eyes[0].view, {0, -d, 1.25f}, 1280, 720};
    const float e = projected_scale(v, s.rig.volume, 0.01f);
    const float expect = std::clamp(0.5f * e, 0.05f, 1.f);
    EXPECT_NEAR(r.stats.geometry_lod, expect, 1e-5f) << d;
    EXPECT_NEAR(r.stats.voxel_m * kBrickSide, 0.1f / expect, 1e-4f);
    std::printf("distance %4.1f m: l = %.3f, brick %.1f cm, %u triangles\n", d, r.stats.geometry_lod,
                r.stats.voxel_m * kBrickSide * 100, r.stats.triangles);
  }
  // Near the avatar l = 1 and mode IV equals mode III.
  Result3 iii = reconstruct(s, look_at({0, -1.5f, 1.25f}, ReconstructionMode::kIII));
  Result3 iv = reconstruct(s, look_at({0, -1.5f, 1.25f}, ReconstructionMode::kIV));
  EXPECT_FLOAT_EQ(iv.stats.geometry_lod, 1.f);
  EXPECT_EQ(iv.mesh.positions, iii.mesh.positions);
  EXPECT_EQ(iv.mesh.triangles, iii.mesh.triangles);
  // Far away the avatar gets coarse and small.
  Result3 far = reconstruct(s, look_at({0, -10, 1.25f}, ReconstructionMode::kIV));
  EXPECT_LT(far.stats.geometry_lod, 0.5f);
  EXPECT_LT(far.stats.triangles, iv.stats.triangles / 3);
}

TEST(Reconstruction, BadInputGivesErrorsOrEmptyAvatars) {
  const Scene& s = sphere_scene();
  Reconstructor rec(s.rig, s.cal);
  AvatarGeometry g;
  FrameStats st;
  ViewFeedback f = look_at({0, -3, 1.25f}, ReconstructionMode::kIV);
  CaptureFrame empty;
  EXPECT_FALSE(rec.run(empty, f, glm::mat4(1.f), {}, g, st).ok());
  CaptureFrame blank = s.frame;
  for (auto& im : blank.sensors) std::fill(im.depth.data.begin(), im.depth.data.end(), 0);
  ASSERT_TRUE(rec.run(blank, f, glm::mat4(1.f), {}, g, st).ok());
  EXPECT_TRUE(g.triangles.empty());
  EXPECT_EQ(st.bricks_occupied, 0u);
  ViewFeedback bad = f;
  bad.eyes[0].view[1][1] = NAN;
  EXPECT_FALSE(rec.run(s.frame, bad, glm::mat4(1.f), {}, g, st).ok());
  bad = f;
  bad.eyes[0].projection = glm::mat4(0.f);
  EXPECT_FALSE(rec.run(s.frame, bad, glm::mat4(1.f), {}, g, st).ok());
  bad = f;
  bad.eyes.clear();
  EXPECT_FALSE(rec.run(s.frame, bad, glm::mat4(1.f), {}, g, st).ok());
  bad = f;
  bad.eyes.assign(5000, f.eyes[0]);
  EXPECT_FALSE(rec.run(s.frame, bad, glm::mat4(1.f), {}, g, st).ok());
  glm::mat4 singular(1.f);
  singular[0][0] = 0.f;
  EXPECT_FALSE(rec.run(s.frame, f, singular, {}, g, st).ok());
  OccluderBuffer o = occluder_for(f.eyes[0], 0.5f);
  o.depth.resize(10);
  EXPECT_FALSE(rec.run(s.frame, f, glm::mat4(1.f), {o}, g, st).ok());
  CaptureFrame wrong = s.frame;
  wrong.sensors[2].depth = DepthImage(320, 288, 1, 1000);
  EXPECT_FALSE(rec.run(wrong, f, glm::mat4(1.f), {}, g, st).ok());
  // The reconstructor still works after all that.
  ASSERT_TRUE(rec.run(s.frame, f, glm::mat4(1.f), {}, g, st).ok());
  EXPECT_GT(g.triangles.size(), 1000u);
}

}  // namespace
}  // namespace tp
