// tp-capture: make, inspect and preview RGBD recordings.
//   tp-capture synth --out DIR [options]     render a synthetic capture (see --help)
//   tp-capture info DIR                      print a recording's sensors and frames
//   tp-capture preview DIR --out PNG [--frame N]
#include <chrono>
#include <cstdio>
#include <memory>
#include <set>
#include <string>

#include "cli.h"
#include "tp/core/memory.h"
#include "preview.h"
#include "tp/capture/recording.h"
#include "tp/capture/synth.h"
#include "capture_stream_client.h"

using namespace tp;

namespace {

const char* kUsage = R"(usage:
  tp-capture synth --out DIR [--sensors 4] [--frames 300] [--rate 30] [--seed 1]
                   [--mesh FILE [--mesh-part NAME] [--up y|z] [--no-animation]] [--height 1.75]
                   [--color-1440p] [--no-background] [--no-noise] [--no-distortion]
                   [--turn-period 10] [--png-color] [--jpeg-quality 95] [--preview PNG]
      Renders N virtual Azure-Kinect-like sensors (depth 640x576, colour 1280x720 or 2560x1440)
      around a 3 x 3 x 2.5 m volume looking at an animated, textured subject: a procedural
      figure, or a mesh file (OBJ, glTF/GLB, FBX, PLY). Writes a recording folder.
  tp-capture stream --to HOST:PORT (--recording DIR [--fast] [--loop] | synth options)
                   [--frames N] [--jpeg-quality 92]
      Streams a recording (at its recorded rate unless --fast) or the synthetic generator to
      a site server's capture input (tp.v1.CaptureIngest).
  tp-capture info DIR
  tp-capture preview DIR --out PNG [--frame 0]
)";

const std::set<std::string> kSynthFlags = {"sensors", "frames", "rate", "seed", "mesh", "mesh-part", "up",
                                           "no-animation", "height", "color-1440p", "no-background", "no-noise",
                                           "no-distortion", "turn-period"};

int fail(const std::string& msg) {
  std::fprintf(stderr, "tp-capture: %s\n", msg.c_str());
  return 2;
}

// Reads the synthetic generator's options; returns an error message or "".
std::string synth_options(cli::Args& a, SynthOptions& o) {
  o.rig.sensors = int(a.integer("sensors", 4));
  o.frames = a.integer("frames", 300);
  o.frame_rate_hz = a.number("rate", 30);
  o.seed = uint32_t(a.integer("seed", 1));
  o.mesh_path = a.get("mesh");
  o.mesh.part = a.get("mesh-part");
  std::string up = a.get("up", "y");
  o.mesh.animate = !a.has("no-animation");
  o.figure.height_m = o.mesh.height_m = float(a.number("height", 1.75));
  o.figure.turn_period_s = o.mesh.turn_period_s = a.number("turn-period", 10);
  o.rig.color_1440p = a.has("color-1440p");
  o.rig.distortion = !a.has("no-distortion");
  o.background = !a.has("no-background");
  if (a.has("no-noise")) {
    o.depth_noise.enabled = false;
    o.color_noise_sigma = 0;
  }
  if (!a.ok()) return a.error();
  if (o.frames < 1 || o.frames > 100000) return "--frames must be 1..100000";
  if (up.size() != 1 || (up[0] != 'y' && up[0] != 'z')) return "--up must be y or z";
  o.mesh.up_axis = up[0];
  return "";
}

int cmd_synth(cli::Args& a) {
  std::set<std::string> known = kSynthFlags;
  known.insert({"out", "png-color", "jpeg-quality", "preview"});
  if (!a.check_known(known)) return fail(a.error());
  SynthOptions o;
  std::string err = synth_options(a, o);
  if (!err.empty()) return fail(err);
  std::string out = a.get("out");
  RecordingWriterOptions w;
  w.frame_rate_hz = o.frame_rate_hz;
  w.color_format = a.has("png-color") ? ColorFileFormat::kPng : ColorFileFormat::kJpeg;
  w.jpeg_quality = int(a.integer("jpeg-quality", 95));
  if (!a.ok()) return fail(a.error());
  if (out.empty()) return fail("synth needs --out DIR");

  auto src = SynthSource::create(o);
  if (!src) return fail(src.error());
  auto writer = RecordingWriter::create(out, (*src)->rig(), w);
  if (!writer) return fail(writer.error());
  std::fprintf(stderr, "tp-capture: %d sensors, %lld frames at %.0f Hz, subject: %s\n", o.rig.sensors,
               (long long)o.frames, o.frame_rate_hz, (*src)->scene().subject().description().c_str());
  cli::Progress progress("rendering", o.frames);
  CaptureFrame frame;
  for (int64_t i = 0; i < o.frames; ++i) {
    auto more = (*src)->next(frame);
    if (!more) return fail(more.error());
    Status st = (*writer)->write(frame);
    if (!st.ok()) return fail(st.message());
    if (i == 0 && a.has("preview")) {
      Status p = write_frame_preview(frame, a.get("preview"));
      if (!p.ok()) return fail(p.message());
    }
    progress.update(i + 1);
  }
  progress.finish();
  Status st = (*writer)->finish();
  if (!st.ok()) return fail(st.message());
  std::printf("wrote %lld frames of %d sensors to %s\n", (long long)o.frames, o.rig.sensors, out.c_str());
  return 0;
}

int cmd_stream(cli::Args& a) {
  std::set<std::string> known = kSynthFlags;
  known.insert({"to", "recording", "fast", "loop", "jpeg-quality"});
  if (!a.check_known(known)) return fail(a.error());
  std::string to = a.get("to");
  if (to.empty()) return fail("stream needs --to HOST:PORT");
  std::unique_ptr<CaptureSource> source;
  CaptureStreamOptions so;
  so.encoding.jpeg_quality = int(a.integer("jpeg-quality", 92));
  if (a.has("recording")) {
    auto r = RecordingReader::open(a.get("recording"));
    if (!r) return fail(r.error());
    PlaybackOptions po;
    po.realtime = !a.has("fast");
    po.loop = a.has("loop");
    source = std::make_unique<PlaybackSource>(std::move(*r), po);
    so.max_frames = a.integer("frames", -1);
  } else {
    SynthOptions o;
    std::string err = synth_options(a, o);
    if (!err.empty()) return fail(err);
    auto s = SynthSource::create(o);
    if (!s) return fail(s.error());
    source = std::move(*s);
  }
  if (!a.ok()) return fail(a.error());
  so.site = a.get("recording", "synthetic");
  cli::Progress progress("streaming", source->frame_count());
  auto summary = stream_capture(to, *source, so, [&](int64_t n) { progress.update(n); });
  progress.finish();
  if (!summary) return fail(summary.error());
  std::printf("streamed to %s: %llu frames accepted, %llu dropped, %.1f MB\n", to.c_str(),
              (unsigned long long)summary->frames_received(), (unsigned long long)summary->frames_dropped(),
              summary->bytes_received() / 1e6);
  return 0;
}

int cmd_info(cli::Args& a) {
  if (a.positional().empty()) return fail("info needs a recording folder");
  auto r = RecordingReader::open(a.positional()[0]);
  if (!r) return fail(r.error());
  const SensorRig& rig = (*r)->rig();
  std::printf("recording %s: %lld frames at %.2f Hz, %zu sensors, volume (%.2f %.2f %.2f)..(%.2f %.2f %.2f) m\n",
              a.positional()[0].c_str(), (long long)(*r)->frame_count(), (*r)->frame_rate_hz(), rig.sensors.size(),
              rig.volume.min.x, rig.volume.min.y, rig.volume.min.z, rig.volume.max.x, rig.volume.max.y,
              rig.volume.max.z);
  std::printf("%-10s %-11s %-11s %-26s %s\n", "sensor", "depth", "colour", "position (m)", "depth range (m)");
  for (const SensorModel& s : rig.sensors) {
    glm::vec3 p = s.position_in_volume();
    char d[32], c[32], pos[64];
    std::snprintf(d, sizeof d, "%dx%d", s.depth.width, s.depth.height);
    std::snprintf(c, sizeof c, "%dx%d", s.color.width, s.color.height);
    std::snprintf(pos, sizeof pos, "(%.2f, %.2f, %.2f)", p.x, p.y, p.z);
    std::printf("%-10s %-11s %-11s %-26s %.2f..%.2f\n", s.name.c_str(), d, c, pos, s.min_depth_m, s.max_depth_m);
  }
  return 0;
}

int cmd_preview(cli::Args& a) {
  if (a.positional().empty() || !a.has("out")) return fail("preview needs DIR and --out PNG");
  auto r = RecordingReader::open(a.positional()[0]);
  if (!r) return fail(r.error());
  int64_t i = a.integer("frame", 0);
  if (!a.ok()) return fail(a.error());
  auto f = (*r)->read(i);
  if (!f) return fail(f.error());
  Status st = write_frame_preview(*f, a.get("out"));
  if (!st.ok()) return fail(st.message());
  std::printf("wrote %s\n", a.get("out").c_str());
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  tp::tune_allocator_for_frames();
  if (argc < 2 || std::string(argv[1]) == "--help" || std::string(argv[1]) == "-h") {
    std::fputs(kUsage, argc < 2 ? stderr : stdout);
    return argc < 2 ? 2 : 0;
  }
  std::string cmd = argv[1];
  cli::Args a(argc, argv, 2,
              {"no-animation", "color-1440p", "no-background", "no-noise", "no-distortion", "png-color", "fast", "loop"});
  if (!a.ok()) return fail(a.error());
  if (cmd == "synth") return cmd_synth(a);
  if (cmd == "stream") return cmd_stream(a);
  if (cmd == "info") return cmd_info(a);
  if (cmd == "preview") return cmd_preview(a);
  return fail("unknown command '" + cmd + "'\n" + kUsage);
}
