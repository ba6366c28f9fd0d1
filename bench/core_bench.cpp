// Hot paths of the foundation: calibration-volume lookups (every voxel of TSDF integration
// and every vertex of texturing go through them), building the volumes, and rendering one
// synthetic capture frame.
#include <benchmark/benchmark.h>

#include <random>

#include "tp/calib/calibration_volumes.h"
#include "tp/calib/default_rig.h"
#include "tp/capture/synth.h"

namespace tp {
namespace {

const CalibrationSet& calibration() {
  static CalibrationSet set = build_calibration(make_ring_rig());
  return set;
}

std::vector<glm::vec3> random_points(size_t n) {
  std::mt19937 rng(3);
  std::uniform_real_distribution<float> x(-1.5f, 1.5f), z(0.f, 2.5f);
  std::vector<glm::vec3> p(n);
  for (auto& q : p) q = {x(rng), x(rng), z(rng)};
  return p;
}

void BM_VolumeToDepthLookup(benchmark::State& state) {
  VolumeView v = calibration().sensors[0].tsdf_to_d.view();
  auto pts = random_points(1 << 16);
  for (auto _ : state) {
    float acc = 0;
    for (const glm::vec3& p : pts) acc += lookup_volume_to_pixel(v, p).x;
    benchmark::DoNotOptimize(acc);
  }
  state.SetItemsProcessed(state.iterations() * int64_t(pts.size()));
}
BENCHMARK(BM_VolumeToDepthLookup);

void BM_DirectProjection(benchmark::State& state) {
  SensorModel s = make_ring_rig().sensors[0];
  glm::mat4 m = s.depth_from_volume();
  auto pts = random_points(1 << 16);
  for (auto _ : state) {
    float acc = 0;
    for (const glm::vec3& p : pts) {
      glm::vec3 c = transform_point(m, p);
      acc += project_point(s.depth, c).x;
    }
    benchmark::DoNotOptimize(acc);
  }
  state.SetItemsProcessed(state.iterations() * int64_t(pts.size()));
}
BENCHMARK(BM_DirectProjection);

void BM_BuildCalibration(benchmark::State& state) {
  SensorRig rig = make_ring_rig();
  for (auto _ : state) benchmark::DoNotOptimize(build_calibration(rig));
}
BENCHMARK(BM_BuildCalibration)->Unit(benchmark::kMillisecond);

void BM_SynthFrame(benchmark::State& state) {
  SynthOptions o;
  auto src = SynthSource::create(o);
  CaptureFrame f;
  uint64_t i = 0;
  for (auto _ : state) benchmark::DoNotOptimize((*src)->render(i++, f));
}
BENCHMARK(BM_SynthFrame)->Unit(benchmark::kMillisecond);

}  // namespace
}  // namespace tp
