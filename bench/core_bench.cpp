// Hot paths of the foundation: calibration-volume lookups (every voxel of TSDF integration
// and every vertex of texturing go through them), building the volumes, and rendering one
// synthetic capture frame.
#include <benchmark/benchmark.h>

#include <random>

#include "tp/calib/calibration_volumes.h"
#include "tp/calib/default_rig.h"
#include "tp/capture/synth.h"
#include "tp/recon/integrate.h"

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

// One brick of 10^3 voxels integrated from three sensors, each seeing it over 30 x 30 pixels
// at 2 m with the surface through the brick: the kernel alone, its pixels in the cache.
void BM_IntegrateBrick(benchmark::State& state) {
  const Isa isa = Isa(state.range(0));
  IntegrateFn kernel = integrate_kernel(isa);
  if (!kernel) {
    state.SkipWithError("instruction set not supported here");
    return;
  }
  const int w = 640, h = 576;
  std::vector<uint32_t> packed(size_t(w) * h);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) packed[size_t(y) * w + x] = pack_depth_quality(2.05f + 0.0005f * float(x - 100), 0.8f);
  SensorDepthView view{VolumeView{}, packed.data(), w, h, 1.f, w - 0.5f, h - 0.5f};
  std::vector<OctantProjection> proj(3 * 8);
  for (int s = 0; s < 3; ++s)
    for (int o = 0; o < 8; ++o) {
      glm::vec3 corner[8];
      for (int c = 0; c < 8; ++c) {
        const float tx = 0.5f * float((o & 1) + (c & 1)), ty = 0.5f * float(((o >> 1) & 1) + ((c >> 1) & 1));
        const float tz = 0.5f * float(((o >> 2) & 1) + ((c >> 2) & 1));
        const float z = 2.f + 0.1f * tz, u = 100.f + 30.f * tx + float(s), v = 100.f + 30.f * ty;
        corner[c] = glm::vec3(u * z, v * z, z);
      }
      proj[size_t(s * 8 + o)] = octant_projection(corner);
    }
  BrickIntegration job;
  job.sensors = 3;
  for (int s = 0; s < 3; ++s) job.views[s] = &view;
  job.projections = proj.data();
  alignas(64) float out[kBrickStride];
  OctantBits bits;
  for (auto _ : state) {
    kernel(job, out, bits);
    benchmark::DoNotOptimize(out[0]);
  }
  state.SetLabel(isa_name(isa));
  state.SetItemsProcessed(state.iterations() * kBrickVoxels * job.sensors);  // voxel-sensor pairs
}
BENCHMARK(BM_IntegrateBrick)->Arg(int(Isa::kScalar))->Arg(int(Isa::kAvx2))->Arg(int(Isa::kAvx512));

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
