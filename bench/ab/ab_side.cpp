// One side of an in-process A/B comparison (see ab_main.cpp and tools/ab_compare.sh): a
// workload of the pipeline over a few synthetic captures, one frame per call, exported under
// the side's name (AB_SIDE: base or new). tools/ab_compare.sh compiles it twice: against this
// tree's library, and against an older commit's library built with -Dtp=tpbase, so both live
// in one process and take turns, and the machine's drift falls on both alike.
#include <memory>
#include <string>
#include <vector>

#include "bench_views.h"
#include "digest.h"
#include "tp/capture/synth.h"
#include "tp/codec/avatar_codec.h"
#include "tp/core/timing.h"
#include "tp/recon/image_processing.h"
#include "tp/recon/reconstructor.h"
#include "tp/recon/texture.h"

#ifndef AB_SIDE
#error "AB_SIDE (base or new) names the side"
#endif
#define AB_CAT2(a, b) a##b
#define AB_CAT(a, b) AB_CAT2(a, b)
#define AB_EXPORT(name) AB_CAT(name##_, AB_SIDE)

namespace {

enum class Workload { kImages, kRecon, kTexture, kCodec };

struct Side {
  Workload workload = Workload::kRecon;
  tp::SensorRig rig;
  std::shared_ptr<tp::CalibrationSet> cal;
  std::vector<tp::CaptureFrame> frames;
  std::vector<tp::PixelRays> rays;
  std::vector<tp::SensorMaps> maps;
  tp::ImageParams image;
  std::unique_ptr<tp::Reconstructor> rec;
  std::unique_ptr<tp::TextureBuilder> tex;
  tp::ViewFeedback feedback;
  tp::TexturedAvatar avatar;
  tp::EncodedAvatar encoded;
  tp::DecodedAvatar decoded;
  size_t next = 0;
};

const char* const kColumns[][8] = {
    {"images", nullptr},
    {"images", "occupancy", "culling", "integration", "extraction", "total", nullptr},
    {"weigh", "texels", "group", "raster", "texture", "reconstruct", nullptr},
    {"texture", "encode", "decode", "tex+enc", nullptr},
};

}  // namespace

// workload: images | recon | texture | codec; mode: 1 (I) or 4 (IV), viewer at 2 m. Null on
// a bad workload or capture.
extern "C" void* AB_EXPORT(ab_setup)(const char* workload, int mode, int frames) {
  auto side = std::make_unique<Side>();
  const std::string w = workload;
  if (w == "images") side->workload = Workload::kImages;
  else if (w == "recon") side->workload = Workload::kRecon;
  else if (w == "texture") side->workload = Workload::kTexture;
  else if (w == "codec") side->workload = Workload::kCodec;
  else return nullptr;
  auto src = tp::SynthSource::create(tp::SynthOptions());
  if (!src) return nullptr;
  side->rig = (*src)->rig();
  side->frames.resize(size_t(frames));
  for (int i = 0; i < frames; ++i)
    if (!(*src)->render(uint64_t(i * 9), side->frames[size_t(i)]).ok()) return nullptr;
  side->cal = std::make_shared<tp::CalibrationSet>(tp::build_calibration(side->rig));
  const size_t ns = side->rig.sensors.size();
  side->rays.resize(ns);
  side->maps.resize(ns);
  for (size_t s = 0; s < ns; ++s)
    tp::build_pixel_rays(side->cal->sensors[s], side->rig.sensors[s].depth.width, side->rig.sensors[s].depth.height, 1, side->rig.volume,
                         side->image.floor_clip_m, side->rays[s]);
  tp::ReconstructionParams rp;
  rp.reuse_images = false;  // every call a new capture's work
  side->rec = std::make_unique<tp::Reconstructor>(side->rig, side->cal, rp);
  side->tex = std::make_unique<tp::TextureBuilder>(side->rig, side->cal);
  side->feedback = tp::bench::viewer_at_2m(mode == 1 ? tp::ReconstructionMode::kI : tp::ReconstructionMode::kIV);
  return side.release();
}

extern "C" void AB_EXPORT(ab_free)(void* p) { delete static_cast<Side*>(p); }

// The column names (null-terminated).
extern "C" const char* const* AB_EXPORT(ab_columns)(void* p) { return kColumns[int(static_cast<Side*>(p)->workload)]; }

// One frame: its times in ms into `ms` (one per column); returns the digest of its output, 0
// when a stage failed.
extern "C" uint64_t AB_EXPORT(ab_run)(void* p, double* ms) {
  Side& s = *static_cast<Side*>(p);
  const tp::CaptureFrame& f = s.frames[s.next++ % s.frames.size()];
  if (s.workload == Workload::kImages) {
    const auto t0 = tp::Clock::now();
    for (size_t k = 0; k < s.maps.size(); ++k) tp::process_depth(f.sensors[k].depth, s.rig.sensors[k], s.rays[k], s.image, s.maps[k]);
    ms[0] = tp::ms_since(t0);
    return tp::bench::maps_digest(s.maps).h;
  }
  tp::AvatarGeometry g;
  tp::FrameStats fs;
  if (!s.rec->run(f, s.feedback, glm::mat4(1.f), {}, g, fs).ok()) return 0;
  if (s.workload == Workload::kRecon) {
    const double v[6] = {fs.ms.images, fs.ms.occupancy, fs.ms.culling, fs.ms.integration, fs.ms.extraction, fs.ms.total};
    for (int k = 0; k < 6; ++k) ms[k] = v[k];
    return tp::bench::mesh_digest(g).h;
  }
  std::vector<const tp::SensorMaps*> maps;
  for (size_t k = 0; k < s.rig.sensors.size(); ++k) maps.push_back(&s.rec->sensor_maps(k));
  if (!s.tex->build(g, f, maps, s.avatar).ok()) return 0;
  if (s.workload == Workload::kTexture) {
    const tp::TexturedAvatar& a = s.avatar;
    const double v[6] = {a.phases.weigh, a.phases.texels, a.phases.group, a.phases.raster, a.ms, fs.ms.total};
    for (int k = 0; k < 6; ++k) ms[k] = v[k];
    return tp::bench::textured_digest(a).h;
  }
  const double texture_ms = s.avatar.ms;
  tp::bench::Digest d = tp::bench::textured_digest(s.avatar);  // (before encoding fills the empty texels)
  auto t0 = tp::Clock::now();
  if (!tp::encode_avatar(s.avatar, tp::CodecParams{}, s.encoded).ok()) return 0;
  ms[1] = tp::ms_since(t0);
  t0 = tp::Clock::now();
  if (!tp::decode_avatar(s.encoded, *s.cal, s.decoded).ok()) return 0;
  ms[2] = tp::ms_since(t0);
  ms[0] = texture_ms;
  ms[3] = texture_ms + ms[1];
  d.add_vector(s.decoded.corner_uv);
  return d.h;
}
