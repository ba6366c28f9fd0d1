// The default figure through the whole pipeline (4 sensors on a ring, as the synthetic
// generator makes them): the reconstructed surface against the true, posed mesh.
#include <gtest/gtest.h>

#include <cmath>
#include <glm/gtc/matrix_transform.hpp>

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
// in every mode and at a lower level of detail.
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

}  // namespace
}  // namespace tp
