// stage_bench: every stage of a frame's pipeline, each repeated many times on the same input,
// on the calling thread. Prints the minimum and the median per stage: on a shared machine the
// minimum over many short runs moves far less than a median over a few long ones, so two
// builds compare best by running this one after the other (or under `taskset -c 1`).
//   stage_bench [--repeats 300] [--frame 0]
// Stages: the image stage (4 sensors, depth scale 1, 2 and 3), occupancy (4 sensors, 1 cm),
// integration and extraction (modes I and II, viewer at 2 m: the reconstructor reruns on the
// same capture, reusing its image maps), texture generation, geometry and texture encoding and
// decoding (modes I and II). The notes carry a digest of the mesh and of the textured avatar:
// equal digests, equal outputs.
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <functional>
#include <string>
#include <vector>

#include "bench_views.h"
#include "cli.h"
#include "digest.h"
#include "tp/capture/synth.h"
#include "tp/codec/avatar_codec.h"
#include "tp/core/memory.h"
#include "tp/core/timing.h"
#include "tp/recon/eye_views.h"
#include "tp/recon/reconstructor.h"
#include "tp/recon/texture.h"

using namespace tp;

namespace {

struct Row {
  std::string stage;
  double min_ms = 0, median_ms = 0;
  std::string note;
};

// Runs f `repeats` times (after one warm-up run) and returns min and median in ms; `before`
// (untimed) runs before each.
Row time_stage(const std::string& stage, int repeats, const std::function<void()>& f, std::string note = {},
               const std::function<void()>& before = {}) {
  f();
  std::vector<double> ms;
  ms.reserve(size_t(repeats));
  for (int r = 0; r < repeats; ++r) {
    if (before) before();
    const auto t0 = Clock::now();
    f();
    ms.push_back(ms_since(t0));
  }
  std::sort(ms.begin(), ms.end());
  return {stage, ms.front(), ms[ms.size() / 2], std::move(note)};
}

ViewFeedback viewer(ReconstructionMode mode) { return bench::viewer_at_2m(mode); }

using bench::digest_of;

}  // namespace

int main(int argc, char** argv) {
  tp::tune_allocator_for_frames();
  cli::Args a(argc, argv, 1, {});
  if (!a.check_known({"repeats", "frame"})) {
    std::fprintf(stderr, "stage_bench: %s\n", a.error().c_str());
    return 2;
  }
  const int repeats = int(a.integer("repeats", 300)), frame_index = int(a.integer("frame", 0));
  if (!a.ok() || repeats < 1 || frame_index < 0) {
    std::fprintf(stderr, "stage_bench: %s\n", a.ok() ? "bad --repeats or --frame" : a.error().c_str());
    return 2;
  }
  auto src = SynthSource::create(SynthOptions());
  if (!src) {
    std::fprintf(stderr, "stage_bench: %s\n", src.error().c_str());
    return 2;
  }
  const SensorRig rig = (*src)->rig();
  CaptureFrame frame;
  if (Status st = (*src)->render(uint64_t(frame_index), frame); !st.ok()) {
    std::fprintf(stderr, "stage_bench: %s\n", st.message().c_str());
    return 2;
  }
  auto cal = std::make_shared<CalibrationSet>(build_calibration(rig));
  const size_t ns = rig.sensors.size();
  std::vector<Row> rows;

  // The image stage and occupancy, as the reconstructor runs them per sensor.
  const ImageParams ip;
  std::vector<SensorMaps> maps(ns);
  for (int scale : {1, 2, 3}) {
    std::vector<PixelRays> rays(ns);
    for (size_t s = 0; s < ns; ++s)
      build_pixel_rays(cal->sensors[s], rig.sensors[s].depth.width, rig.sensors[s].depth.height, scale, rig.volume, ip.floor_clip_m, rays[s]);
    rows.push_back(time_stage("images, depth scale " + std::to_string(scale), repeats, [&] {
      for (size_t s = 0; s < ns; ++s) process_depth(frame.sensors[s].depth, rig.sensors[s], rays[s], ip, maps[s]);
    }));
    rows.back().note = std::to_string(ns) + " sensors, maps " + digest_of(maps);  // (after the runs: of their maps)
    // The same after 32 MB of other data went through the caches, as a frame's other stages
    // (and the next capture) have them: a stage repeated back to back keeps its working set
    // (raw depth, rays, maps) cached.
    static std::vector<uint64_t> evict(size_t(32) << 17);
    rows.push_back(time_stage("  the same, caches evicted (scale " + std::to_string(scale) + ")", repeats, [&] {
      for (size_t s = 0; s < ns; ++s) process_depth(frame.sensors[s].depth, rig.sensors[s], rays[s], ip, maps[s]);
    }, "", [&] {
      for (size_t i = 0; i < evict.size(); i += 8) evict[i] += 1;
    }));
    if (scale != 1) continue;
    BrickGrid g;
    g.origin = rig.volume.min;
    g.voxel = 0.01f;
    g.dims = glm::max(glm::ivec3(1), glm::ivec3(glm::ceil(rig.volume.size() / g.brick_side() - 1e-4f)));
    std::vector<std::vector<uint32_t>> counts(ns, std::vector<uint32_t>(size_t(g.count()), 0u));
    std::vector<std::vector<int32_t>> touched(ns);
    std::vector<std::vector<uint8_t>> octants(ns, std::vector<uint8_t>(size_t(g.count()), 0u));
    OccupancyScratch scratch;
    const float margin_voxels = ReconstructionParams().occupancy_margin_voxels, margin = margin_voxels * g.voxel;
    rows.push_back(time_stage("occupancy", repeats, [&] {
      for (size_t s = 0; s < ns; ++s) {
        for (int32_t b : touched[s]) counts[s][size_t(b)] = 0, octants[s][size_t(b)] = 0;
        touched[s].clear();
        count_occupancy(maps[s], g, margin, counts[s], scratch, &touched[s], &octants[s]);  // (as the pipeline counts)
      }
    }, "1 cm, " + cli::format_number(margin_voxels) + "-voxel face margin"));
  }

  // Integration and extraction, then textures and the codec, per mode.
  for (ReconstructionMode mode : {ReconstructionMode::kI, ReconstructionMode::kII}) {
    const std::string m = mode == ReconstructionMode::kI ? "I" : "II";
    ReconstructionParams rp;
    rp.reuse_images = true;  // the same capture: stage 3 once, then integration and extraction
    rp.reuse_tsdf = false;   // (every run integrates)
    Reconstructor rec(rig, cal, rp);
    AvatarGeometry g;
    FrameStats fs;
    std::vector<double> integ, extract;
    const ViewFeedback fb = viewer(mode);
    rows.push_back(time_stage("integration + extraction, mode " + m, repeats, [&] {
      if (!rec.run(frame, fb, glm::mat4(1.f), {}, g, fs).ok()) std::abort();
      integ.push_back(fs.ms.integration);
      extract.push_back(fs.ms.extraction);
    }));
    std::sort(integ.begin(), integ.end());
    std::sort(extract.begin(), extract.end());
    rows.push_back({"  integration, mode " + m, integ.front(), integ[integ.size() / 2], std::to_string(fs.bricks_visible) + " bricks"});
    rows.push_back({"  extraction, mode " + m, extract.front(), extract[extract.size() / 2],
                    std::to_string(fs.triangles) + " triangles, mesh " + digest_of(g)});
    {
      // A repeated capture (a 30 Hz capture served at 60 Hz): the TSDF, vertices and triangles
      // are kept, only the back-face test runs again.
      ReconstructionParams rk = rp;
      rk.reuse_tsdf = true;
      Reconstructor kept(rig, cal, rk);
      AvatarGeometry gk;
      FrameStats fk;
      if (!kept.run(frame, fb, glm::mat4(1.f), {}, gk, fk).ok()) std::abort();
      std::vector<double> ex;
      time_stage("", repeats, [&] {
        if (!kept.run(frame, fb, glm::mat4(1.f), {}, gk, fk).ok() || !fk.tsdf_reused) std::abort();
        ex.push_back(fk.ms.extraction);
      });
      std::sort(ex.begin(), ex.end());
      rows.push_back({"  extraction, TSDF kept", ex.front(), ex[ex.size() / 2], "mesh " + digest_of(gk)});
    }
    std::vector<const SensorMaps*> sm;
    for (size_t s = 0; s < ns; ++s) sm.push_back(&rec.sensor_maps(s));
    TextureBuilder tb(rig, cal);
    TexturedAvatar ta;
    // (first as for a new capture: the vertex projections are made every run; then as for a
    // repeated one, where the reconstructor kept its vertices and the builder its projections)
    AvatarGeometry fresh = g;
    fresh.vertex_generation = 0;
    rows.push_back(time_stage("texture generation, mode " + m, repeats, [&] {
      if (!tb.build(fresh, frame, sm, ta).ok()) std::abort();
    }));
    rows.back().note = std::to_string(ta.texels_written) + " texels, textured avatar " + digest_of(ta);
    rows.push_back(time_stage("  the same, vertex projections kept", repeats, [&] {
      if (!tb.build(g, frame, sm, ta).ok()) std::abort();
    }));
    rows.back().note = "textured avatar " + digest_of(ta);
    const CodecParams cp;
    EncodedAvatar ea;
    rows.push_back(time_stage("encode (geometry + textures), mode " + m, repeats, [&] {
      if (!encode_avatar(ta, cp, ea).ok()) std::abort();
    }));
    rows.back().note = std::to_string(ea.geometry.size()) + " + " + std::to_string(ea.texture_bytes()) + " bytes";
    auto bits = [&](size_t bytes) {
      return std::to_string(8.0 * double(bytes) / double(std::max<size_t>(1, ta.geometry.triangles.size()))).substr(0, 4) + " bits per triangle";
    };
    // The geometry as encode_avatar sends it (the grid payload) and as the mesh payload.
    std::vector<uint8_t> sensor;
    triangle_sensors(ta, sensor);
    if (!ea.grid_geometry) std::abort();
    rows.push_back(time_stage("  geometry encode alone (grid), mode " + m, repeats, [&] {
      if (!encode_grid_geometry(ta.geometry, sensor, cp.zstd_level).ok()) std::abort();
    }, bits(ea.geometry.size())));
    size_t mesh_bytes = 0;
    AvatarGeometry canon = ta.geometry;  // (the mesh payload's vertices by first use)
    canonicalize_vertices(canon);
    rows.push_back(time_stage("  geometry encode alone (mesh), mode " + m, repeats, [&] {
      auto b = encode_geometry(canon.positions, canon.triangles, cp.zstd_level);
      if (!b.ok()) std::abort();
      mesh_bytes = b->size();
    }));
    rows.back().note = bits(mesh_bytes);
    DecodedAvatar da;
    rows.push_back(time_stage("decode (with texture coordinates), mode " + m, repeats, [&] {
      if (!decode_avatar(ea, *cal, da).ok()) std::abort();
    }));
    std::vector<glm::vec3> dp;
    std::vector<glm::uvec3> dt;
    rows.push_back(time_stage("  geometry decode alone (grid), mode " + m, repeats, [&] {
      if (!decode_geometry(ea.geometry.data(), ea.geometry.size(), dp, dt).ok()) std::abort();
    }, "positions and indices"));
    const auto mesh = encode_geometry(canon.positions, canon.triangles, cp.zstd_level);
    if (!mesh.ok()) std::abort();
    rows.push_back(time_stage("  geometry decode alone (mesh), mode " + m, repeats, [&] {
      if (!decode_geometry(mesh->data(), mesh->size(), dp, dt).ok()) std::abort();
    }, "positions and indices"));
  }

  std::printf("stage_bench: synthetic default capture, frame %d, %d repeats per stage, one thread; ms\n\n", frame_index, repeats);
  std::printf("%-44s %9s %9s   %s\n", "stage", "min", "median", "");
  for (const Row& r : rows) std::printf("%-44s %9.3f %9.3f   %s\n", r.stage.c_str(), r.min_ms, r.median_ms, r.note.c_str());
  return 0;
}
