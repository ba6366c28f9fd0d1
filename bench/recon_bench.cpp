// recon_bench: the geometry pipeline through every mode for four viewing situations (the
// avatar fully in view at 2 m; minified at 10 m; half out of the frustum; half behind an
// occluder), on one thread and on all threads. Prints one table of medians and p95 per stage.
//   recon_bench [--frames 8] [--repeats 5] [--recording DIR] [--threads N] [--csv FILE]
//               [--mode 1-4] [--situation 0-3]   (only that mode / situation, for profiling)
//               [--isa scalar|avx2|avx512]      (the integration kernel; default the widest here)
//               [--occupancy-margin VOXELS]     (ReconstructionParams::occupancy_margin_voxels)
//               [--octants 0|1]                 (ReconstructionParams::octant_occupancy; default 1)
//               [--fill-passes N]               (ReconstructionParams::fill_passes; default 2)
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <glm/gtc/matrix_transform.hpp>
#include <string>
#include <vector>

#include "bench_views.h"
#include "cli.h"
#include "tp/core/memory.h"
#include "tp/capture/recording.h"
#include "tp/capture/synth.h"
#include "tp/recon/eye_views.h"
#include "tp/recon/reconstructor.h"

using namespace tp;

namespace {

struct Situation {
  std::string name;
  ViewFeedback feedback;
  std::vector<OccluderBuffer> occluders;
};

ViewFeedback stereo(glm::vec3 eye, glm::vec3 target) { return bench::stereo_viewer(eye, target); }

// The lower half of the screen is covered by a wall 1 m in front of the eye.
OccluderBuffer lower_half_wall(const EyeView& e) {
  OccluderBuffer o;
  o.width = 256;
  o.height = 144;
  o.clip_from_scene = e.projection * e.view;
  glm::vec4 q = e.projection * glm::vec4(0, 0, -1.0f, 1);
  const float wall = q.z / q.w * 0.5f + 0.5f;
  o.depth.assign(size_t(o.width) * o.height, 1.f);
  for (int y = 0; y < o.height / 2 + 4; ++y)  // window y grows upwards: rows 0.. are the bottom
    for (int x = 0; x < o.width; ++x) o.depth[size_t(y) * o.width + x] = wall;
  return o;
}

double percentile(std::vector<double> v, double p) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  size_t i = size_t(std::min<double>(double(v.size() - 1), std::ceil(p * double(v.size())) - 1));
  return v[i];
}

}  // namespace

int main(int argc, char** argv) {
  tp::tune_allocator_for_frames();
  cli::Args a(argc, argv, 1, {});
  if (!a.check_known({"frames", "repeats", "recording", "threads", "csv", "mode", "situation", "isa", "occupancy-margin", "octants", "fill-passes"})) {
    std::fprintf(stderr, "recon_bench: %s\n", a.error().c_str());
    return 2;
  }
  const int frames = int(a.integer("frames", 8)), repeats = int(a.integer("repeats", 5));
  const int threads = int(a.integer("threads", 0));
  const int only_mode = int(a.integer("mode", 0)), only_situation = int(a.integer("situation", -1));
  if (!a.ok() || frames < 1 || repeats < 1) {
    std::fprintf(stderr, "recon_bench: %s\n", a.ok() ? "--frames and --repeats must be >= 1" : a.error().c_str());
    return 2;
  }
  // The capture: the synthetic default (4 sensors, 640x576 depth, 1280x720 colour, noise,
  // floor and walls), or a recording.
  SensorRig rig;
  std::vector<CaptureFrame> capture;
  std::string source;
  if (a.has("recording")) {
    auto r = RecordingReader::open(a.get("recording"));
    if (!r) {
      std::fprintf(stderr, "recon_bench: %s\n", r.error().c_str());
      return 2;
    }
    rig = (*r)->rig();
    for (int64_t i = 0; i < std::min<int64_t>(frames, (*r)->frame_count()); ++i) {
      auto f = (*r)->read(i);
      if (!f) {
        std::fprintf(stderr, "recon_bench: %s\n", f.error().c_str());
        return 2;
      }
      capture.push_back(std::move(*f));
    }
    source = a.get("recording");
  } else {
    auto src = SynthSource::create(SynthOptions());
    if (!src) return 2;
    rig = (*src)->rig();
    cli::Progress progress("rendering the synthetic capture", frames);
    for (int i = 0; i < frames; ++i) {
      CaptureFrame f;
      (void)(*src)->render(uint64_t(i * 9), f);  // 0.3 s apart: different poses
      capture.push_back(std::move(f));
      progress.update(i + 1);
    }
    progress.finish();
    source = "synthetic default capture (4 sensors, procedural figure, noise, floor and walls)";
  }
  auto cal = std::make_shared<CalibrationSet>(build_calibration(rig));

  const glm::vec3 avatar(0, 0, 1.0f);
  std::vector<Situation> situations;
  situations.push_back({"in view 2 m", stereo({0, -2, 1.6f}, avatar), {}});
  situations.push_back({"minified 10 m", stereo({0, -10, 1.6f}, avatar), {}});
  situations.push_back({"half out of frustum", stereo({0, -2, 1.6f}, {2.2f, 0, 1.0f}), {}});
  Situation occ{"half behind occluder", stereo({0, -2, 1.6f}, avatar), {}};
  for (const EyeView& e : occ.feedback.eyes) occ.occluders.push_back(lower_half_wall(e));
  situations.push_back(occ);

  ThreadPool pool(threads);
  std::printf("recon_bench: %s; %zu frames x %d repeats; 1 cm finest voxel, truncation 3 cm; all threads = %d\n",
              source.c_str(), capture.size(), repeats, pool.thread_count());
  std::printf("times in ms, median/p95 over all runs (and p99 of the total)\n\n");
  std::printf("%-4s %-21s %-3s %5s %17s %8s %7s | %11s %11s %11s %11s %11s %11s %6s\n", "mode", "situation", "thr", "l",
              "bricks tot/occ/vis", "voxels", "tris", "images", "occupancy", "culling", "integrate", "extract", "total", "p99");
  FILE* csv = a.has("csv") ? std::fopen(a.get("csv").c_str(), "w") : nullptr;
  if (csv)
    std::fprintf(csv, "mode,situation,threads,lod,bricks_total,bricks_occupied,bricks_visible,voxels,triangles,"
                      "images_p50,occupancy_p50,culling_p50,integration_p50,extraction_p50,total_p50,total_p95\n");
  const char* mode_names[] = {"", "I", "II", "III", "IV"};
  struct Target {
    std::string row;
    double median, target, p99;
  };
  std::vector<Target> targets;
  for (int m = 1; m <= 4; ++m)
    for (size_t si = 0; si < situations.size(); ++si)
      for (int t : pool.thread_count() > 1 ? std::vector<int>{1, pool.thread_count()} : std::vector<int>{1}) {
        if ((only_mode && m != only_mode) || (only_situation >= 0 && int(si) != only_situation)) continue;
        const Situation& s = situations[si];
        ViewFeedback f = s.feedback;
        f.mode = ReconstructionMode(m);
        f.switches = PipelineSwitches::for_mode(f.mode);
        ReconstructionParams rp;
        rp.reuse_images = false;  // every run does the whole pipeline, even with one frame
        rp.occupancy_margin_voxels = float(a.number("occupancy-margin", rp.occupancy_margin_voxels));
        rp.octant_occupancy = a.integer("octants", 1) != 0;
        rp.fill_passes = int(a.integer("fill-passes", rp.fill_passes));
        Reconstructor rec(rig, cal, rp, t == 1 ? nullptr : &pool);
        if (a.has("isa")) {
          const std::string want = a.get("isa");
          bool set = false;
          for (Isa i : {Isa::kScalar, Isa::kAvx2, Isa::kAvx512})
            if (want == isa_name(i)) set = rec.set_isa(i);
          if (!set) {
            std::fprintf(stderr, "recon_bench: --isa %s is not supported here (scalar, avx2, avx512)\n", want.c_str());
            return 2;
          }
        }
        std::vector<double> st[6];
        FrameStats last;
        AvatarGeometry g;
        for (int r = 0; r < repeats + 1; ++r)
          for (const CaptureFrame& frame : capture) {
            FrameStats fs;
            Status ok = rec.run(frame, f, glm::mat4(1.f), s.occluders, g, fs);
            if (!ok.ok()) {
              std::fprintf(stderr, "recon_bench: %s\n", ok.message().c_str());
              return 1;
            }
            if (r == 0) continue;  // warm-up
            st[0].push_back(fs.ms.images);
            st[1].push_back(fs.ms.occupancy);
            st[2].push_back(fs.ms.culling);
            st[3].push_back(fs.ms.integration);
            st[4].push_back(fs.ms.extraction);
            st[5].push_back(fs.ms.total);
            last = fs;
          }
        char bricks[32];
        std::snprintf(bricks, sizeof bricks, "%u/%u/%u", last.bricks_total, last.bricks_occupied, last.bricks_visible);
        std::printf("%-4s %-21s %-3d %5.2f %17s %8llu %7u |", mode_names[m], s.name.c_str(), t, last.geometry_lod, bricks,
                    (unsigned long long)last.voxels_integrated, last.triangles);
        for (auto& v : st) std::printf(" %5.2f/%5.2f", percentile(v, 0.5), percentile(v, 0.95));
        std::printf(" %6.2f\n", percentile(st[5], 0.99));
        std::fflush(stdout);
        // The one-core targets (medians; p99 at most 1.5 x the median): mode I in view
        // 6 ms, mode IV in view 4 ms and minified 1 ms.
        if (t == 1) {
          const double target = m == 1 && si == 0 ? 6.0 : m == 4 && si == 0 ? 4.0 : m == 4 && si == 1 ? 1.0 : 0.0;
          if (target > 0)
            targets.push_back({std::string(mode_names[m]) + ", " + s.name, percentile(st[5], 0.5), target, percentile(st[5], 0.99)});
        }
        if (csv)
          std::fprintf(csv, "%s,%s,%d,%.3f,%u,%u,%u,%llu,%u,%.3f,%.3f,%.3f,%.3f,%.3f,%.3f,%.3f\n", mode_names[m], s.name.c_str(), t,
                       last.geometry_lod, last.bricks_total, last.bricks_occupied, last.bricks_visible,
                       (unsigned long long)last.voxels_integrated, last.triangles, percentile(st[0], 0.5), percentile(st[1], 0.5),
                       percentile(st[2], 0.5), percentile(st[3], 0.5), percentile(st[4], 0.5), percentile(st[5], 0.5),
                       percentile(st[5], 0.95));
      }
  if (csv) std::fclose(csv);
  if (!targets.empty()) {
    std::printf("\none-thread targets (total median; p99 / median at most 1.5):\n");
    for (const Target& tg : targets)
      std::printf("  %-28s %6.2f ms  target %4.1f  %-4s  p99 %.2f x median  %s\n", tg.row.c_str(), tg.median, tg.target,
                  tg.median <= tg.target ? "met" : "not", tg.median > 0 ? tg.p99 / tg.median : 0.0,
                  tg.median > 0 && tg.p99 <= 1.5 * tg.median ? "met" : "not");
  }
  return 0;
}
