// tp-recon: runs the output-sensitive geometry pipeline on a recording or the synthetic capture
// for one scripted viewer, prints a line per frame, and writes meshes (PLY) and renderings (PNG).
//   tp-recon (--recording DIR | --synth) [--frames 10] [--mode IV] [--eye 0,-2,1.6] [--target 0,0,1]
//            [--out DIR] [--ply] [--png]
#include <cstdio>
#include <filesystem>
#include <glm/gtc/matrix_transform.hpp>
#include <map>
#include <sstream>

#include "cli.h"
#include "tp/core/memory.h"
#include "preview.h"
#include "tp/capture/recording.h"
#include "tp/capture/synth.h"
#include "tp/recon/reconstructor.h"

using namespace tp;

namespace {

int fail(const std::string& m) {
  std::fprintf(stderr, "tp-recon: %s\n", m.c_str());
  return 2;
}

bool parse_vec3(const std::string& s, glm::vec3& out) {
  std::istringstream in(s);
  char c1, c2;
  return bool(in >> out.x >> c1 >> out.y >> c2 >> out.z) && c1 == ',' && c2 == ',' && in.peek() == EOF;
}

}  // namespace

int main(int argc, char** argv) {
  tp::tune_allocator_for_frames();
  cli::Args a(argc, argv, 1, {"synth", "ply", "png"});
  if (!a.check_known({"recording", "synth", "frames", "mode", "eye", "target", "out", "ply", "png"})) return fail(a.error());
  const int64_t frames = a.integer("frames", 10);
  if (!a.ok()) return fail(a.error());
  const std::string mode_name = a.get("mode", "IV");
  const std::map<std::string, ReconstructionMode> modes = {
      {"I", ReconstructionMode::kI}, {"II", ReconstructionMode::kII}, {"III", ReconstructionMode::kIII}, {"IV", ReconstructionMode::kIV}};
  if (!modes.count(mode_name)) return fail("--mode must be I, II, III or IV");
  glm::vec3 eye(0, -2, 1.6f), target(0, 0, 1.f);
  if (a.has("eye") && !parse_vec3(a.get("eye"), eye)) return fail("--eye needs x,y,z");
  if (a.has("target") && !parse_vec3(a.get("target"), target)) return fail("--target needs x,y,z");
  if (frames < 1) return fail("--frames must be >= 1");
  std::unique_ptr<CaptureSource> source;
  if (a.has("recording")) {
    auto r = RecordingReader::open(a.get("recording"));
    if (!r) return fail(r.error());
    PlaybackOptions po;
    po.realtime = false;
    source = std::make_unique<PlaybackSource>(std::move(*r), po);
  } else {
    SynthOptions o;
    o.frames = frames;
    auto s = SynthSource::create(o);
    if (!s) return fail(s.error());
    source = std::move(*s);
  }
  const std::string out = a.get("out", "");
  if (!out.empty()) {
    Status st = make_dirs(out);
    if (!st.ok()) return fail(st.message());
  }
  auto cal = std::make_shared<CalibrationSet>(build_calibration(source->rig()));
  ThreadPool& pool = ThreadPool::global();
  Reconstructor rec(source->rig(), cal, ReconstructionParams(), &pool);
  ViewFeedback f;
  EyeView e;
  e.view = glm::lookAt(eye, target, glm::vec3(0, 0, 1));
  e.projection = glm::perspective(glm::radians(60.f), 16.f / 9.f, 0.05f, 100.f);
  e.viewport_width = 1280;
  e.viewport_height = 720;
  f.eyes.push_back(e);
  f.mode = modes.at(mode_name);
  f.switches = PipelineSwitches::for_mode(f.mode);
  std::printf("%-6s %5s %9s %17s %8s %7s %8s %8s %8s %8s %8s\n", "frame", "l", "voxel mm", "bricks tot/occ/vis", "voxels",
              "tris", "images", "integr", "extract", "total", "ms");
  CaptureFrame frame;
  for (int64_t i = 0; i < frames; ++i) {
    auto more = source->next(frame);
    if (!more) return fail(more.error());
    if (!*more) break;
    AvatarGeometry g;
    FrameStats st;
    Status ok = rec.run(frame, f, glm::mat4(1.f), {}, g, st);
    if (!ok.ok()) return fail(ok.message());
    char bricks[40];
    std::snprintf(bricks, sizeof bricks, "%u/%u/%u", st.bricks_total, st.bricks_occupied, st.bricks_visible);
    std::printf("%-6llu %5.2f %9.1f %17s %8llu %7u %8.2f %8.2f %8.2f %8.2f\n", (unsigned long long)frame.index,
                st.geometry_lod, st.voxel_m * 1e3, bricks, (unsigned long long)st.voxels_integrated, st.triangles,
                st.ms.images, st.ms.integration, st.ms.extraction, st.ms.total);
    if (!out.empty()) {
      char name[64];
      std::snprintf(name, sizeof name, "/avatar_%06llu", (unsigned long long)frame.index);
      if (a.has("ply")) {
        TriMesh m;
        m.positions = g.positions;
        m.triangles = g.triangles;
        Status s = save_ply(out + name + ".ply", m);
        if (!s.ok()) return fail(s.message());
      }
      if (a.has("png") || i == 0) {  // the first frame is always rendered
        Status s = write_mesh_render(g.positions, g.triangles, e.view, e.projection, 960, 540, out + name + ".png");
        if (!s.ok()) return fail(s.message());
      }
    }
  }
  return 0;
}
