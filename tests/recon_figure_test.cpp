// The default figure through the whole pipeline (4 sensors on a ring, as the synthetic
// generator makes them): the reconstructed surface against the true, posed mesh.
#include <gtest/gtest.h>

#include <cmath>
#include <glm/gtc/matrix_transform.hpp>
#include <unordered_map>

#include "tp/capture/synth.h"
#include "tp/recon/reconstructor.h"

namespace tp {
namespace {

glm::vec3 closest_on_triangle(glm::vec3 p, glm::vec3 a, glm::vec3 b, glm::vec3 c) {
  // After Ericson, Real-Time Collision Detection, 5.1.5 (Voronoi regions of the triangle).
  const glm::vec3 ab = b - a, ac = c - a, ap = p - a;
  const float d1 = glm::dot(ab, ap), d2 = glm::dot(ac, ap);
  if (d1 <= 0 && d2 <= 0) return a;
  const glm::vec3 bp = p - b;
  const float d3 = glm::dot(ab, bp), d4 = glm::dot(ac, bp);
  if (d3 >= 0 && d4 <= d3) return b;
  const float vc = d1 * d4 - d3 * d2;
  if (vc <= 0 && d1 >= 0 && d3 <= 0) return a + ab * (d1 / (d1 - d3));
  const glm::vec3 cp = p - c;
  const float d5 = glm::dot(ab, cp), d6 = glm::dot(ac, cp);
  if (d6 >= 0 && d5 <= d6) return c;
  const float vb = d5 * d2 - d1 * d6;
  if (vb <= 0 && d2 >= 0 && d6 <= 0) return a + ac * (d2 / (d2 - d6));
  const float va = d3 * d6 - d5 * d4;
  if (va <= 0 && (d4 - d3) >= 0 && (d5 - d6) >= 0) return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)));
  const float denom = 1.f / (va + vb + vc);
  return a + ab * (vb * denom) + ac * (vc * denom);
}

// Distance from points to a mesh, with triangles binned into a uniform grid.
class MeshDistance {
 public:
  MeshDistance(const TriMesh& m, float cell) : m_(m), cell_(cell) {
    for (uint32_t t = 0; t < m.triangles.size(); ++t) {
      glm::vec3 lo = glm::min(glm::min(m.positions[m.triangles[t].x], m.positions[m.triangles[t].y]), m.positions[m.triangles[t].z]);
      glm::vec3 hi = glm::max(glm::max(m.positions[m.triangles[t].x], m.positions[m.triangles[t].y]), m.positions[m.triangles[t].z]);
      glm::ivec3 a = cell_of(lo), b = cell_of(hi);
      for (int z = a.z; z <= b.z; ++z)
        for (int y = a.y; y <= b.y; ++y)
          for (int x = a.x; x <= b.x; ++x) bins_[key({x, y, z})].push_back(t);
    }
  }
  // Distance up to `cell`; beyond that returns `cell`.
  float operator()(glm::vec3 p) const {
    float best = cell_;
    const glm::ivec3 c = cell_of(p);
    for (int z = -1; z <= 1; ++z)
      for (int y = -1; y <= 1; ++y)
        for (int x = -1; x <= 1; ++x) {
          auto it = bins_.find(key(c + glm::ivec3(x, y, z)));
          if (it == bins_.end()) continue;
          for (uint32_t t : it->second) {
            const glm::uvec3 tri = m_.triangles[t];
            best = std::min(best, glm::length(p - closest_on_triangle(p, m_.positions[tri.x], m_.positions[tri.y], m_.positions[tri.z])));
          }
        }
    return best;
  }

 private:
  glm::ivec3 cell_of(glm::vec3 p) const { return glm::ivec3(glm::floor(p / cell_)); }
  static int64_t key(glm::ivec3 c) { return (int64_t(c.x + 1000) * 2048 + (c.y + 1000)) * 2048 + (c.z + 1000); }
  const TriMesh& m_;
  float cell_;
  std::unordered_map<int64_t, std::vector<uint32_t>> bins_;
};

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
  ViewFeedback f;
  EyeView e;
  e.view = glm::lookAt(glm::vec3(0, -2.5f, 1.5f), glm::vec3(0, 0, 1), glm::vec3(0, 0, 1));
  e.projection = glm::perspective(glm::radians(60.f), 16.f / 9.f, 0.05f, 100.f);
  e.viewport_width = 1280;
  e.viewport_height = 720;
  f.eyes.push_back(e);
  f.mode = ReconstructionMode::kI;
  f.switches = PipelineSwitches::for_mode(f.mode);
  AvatarGeometry g;
  FrameStats st;
  EXPECT_TRUE(rec.run(frame, f, glm::mat4(1.f), {}, g, st).ok());
  EXPECT_GT(g.triangles.size(), 20000u);
  // Covered: the vertex is the surface some sensor measured (its depth along that sensor's ray
  // agrees within the truncation limit with the noiseless depth image there).
  const SensorRig& rig = (*src)->rig();
  const TriMesh& truth = (*src)->scene().objects()[0].mesh;
  MeshDistance dist(truth, 0.02f);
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

}  // namespace
}  // namespace tp
