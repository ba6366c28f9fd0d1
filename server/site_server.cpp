#include "site_server.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <sys/resource.h>
#include <sys/syscall.h>
#include <unistd.h>

#include "pacer.h"
#include "session_token.h"
#include "tp/core/log.h"
#include "tp/core/timing.h"
#include "wire/avatar_wire.h"
#include "wire/capture_wire.h"
#include "wire/feedback_wire.h"

namespace tp {

using GStatus = grpc::Status;
using grpc::StatusCode;

void CaptureFeed::publish(std::shared_ptr<const CaptureFrame> frame) {
  std::lock_guard<std::mutex> lock(mutex_);
  frame_ = std::move(frame);
  ++index_;
  cv_.notify_all();
}

std::shared_ptr<const CaptureFrame> CaptureFeed::newest(uint64_t* index) const {
  std::lock_guard<std::mutex> lock(mutex_);
  if (index) *index = index_;
  return frame_;
}

std::shared_ptr<const CaptureFrame> CaptureFeed::wait_first(std::chrono::milliseconds timeout) const {
  std::unique_lock<std::mutex> lock(mutex_);
  cv_.wait_for(lock, timeout, [&] { return frame_ != nullptr; });
  return frame_;
}

// A counting semaphore over the pipelines that may run at once.
class AvatarService::Slots {
 public:
  explicit Slots(int n) : free_(n) {}
  void acquire() {
    std::unique_lock<std::mutex> lock(m_);
    cv_.wait(lock, [&] { return free_ > 0; });
    --free_;
  }
  void release() {
    std::lock_guard<std::mutex> lock(m_);
    ++free_;
    cv_.notify_one();
  }

 private:
  std::mutex m_;
  std::condition_variable cv_;
  int free_;
};

void loop_frames(const std::vector<std::shared_ptr<const CaptureFrame>>& frames, double rate_hz, CaptureFeed& feed,
                 const std::atomic<bool>& stop) {
  if (frames.empty()) return;
  const auto period = std::chrono::microseconds(int64_t(1e6 / std::max(0.1, rate_hz)));
  auto next = std::chrono::steady_clock::now();
  for (size_t i = 0; !stop; ++i) {
    feed.publish(frames[i % frames.size()]);
    next += period;
    std::this_thread::sleep_until(next);
  }
}

Status play_source(CaptureSource& source, CaptureFeed& feed, const std::atomic<bool>& stop) {
  FrameRecycler recycler;
  while (!stop) {
    std::shared_ptr<CaptureFrame> f = recycler.take();
    auto more = source.next(*f);
    if (!more) return more.status();
    if (!*more) return Status::ok_status();
    recycler.keep(f);
    feed.publish(std::move(f));
  }
  return Status::ok_status();
}

AvatarService::AvatarService(SensorRig rig, std::shared_ptr<const CalibrationSet> calibration, const CaptureFeed& feed,
                             AvatarServiceOptions options)
    : rig_(std::move(rig)), cal_(std::move(calibration)), feed_(feed), options_(std::move(options)) {
  const Bytes b = serialize_calibration(client_calibration(*cal_));
  calibration_bytes_.assign(b.begin(), b.end());
  const int hw = int(std::max(1u, std::thread::hardware_concurrency()));
  slots_ = std::make_shared<Slots>(options_.compute_slots > 0 ? options_.compute_slots : hw);
  stages_ = std::make_shared<CaptureStageCache>();
}

void AvatarService::attach(const SessionMember* member, const std::string& site_party_id) {
  site_party_id_ = site_party_id;
  member_ = member;
}

glm::mat4 AvatarService::placement() const {
  glm::mat4 m(1.f);
  const SessionMember* member = member_.load();
  if (!member) return m;
  const v1::SceneSnapshot s = member->snapshot();
  for (const v1::Party& p : s.parties())
    if (p.party_id() == site_party_id_) {
      glm::mat4 g;
      if (wire::from_proto(p.site().scene_from_volume(), g, "placement").ok()) m = g;
    }
  return m;
}

std::vector<AvatarStreamStats> AvatarService::stats() const {
  std::lock_guard<std::mutex> lock(stats_mutex_);
  std::vector<AvatarStreamStats> out;
  for (const auto& [id, s] : streams_) out.push_back(s);
  return out;
}

namespace {

v1::ReconstructionMode mode_to_proto(ReconstructionMode m) { return v1::ReconstructionMode(int(m)); }

}  // namespace

GStatus AvatarService::Stream(grpc::ServerContext* ctx,
                              grpc::ServerReaderWriter<v1::AvatarServerMessage, v1::AvatarClientMessage>* stream) {
  v1::AvatarClientMessage first;
  if (!stream->Read(&first)) return GStatus(StatusCode::CANCELLED, "stream ended before hello");
  auto reject = [&](StatusCode code, const std::string& why) {
    log_line("site", "avatar stream rejected: %s", why.c_str());
    return GStatus(code, why);
  };
  const SessionMember* member = member_.load();
  if (!member) return reject(StatusCode::UNAVAILABLE, "site server still joining the session");
  if (first.kind_case() != v1::AvatarClientMessage::kHello) return reject(StatusCode::INVALID_ARGUMENT, "the first message must be hello");
  const v1::AvatarHello hello = first.hello();
  if (hello.session_id() != options_.session_id) return reject(StatusCode::NOT_FOUND, "unknown session " + hello.session_id());
  if (hello.client_party_id().empty() || hello.join_token() != session_token(options_.secret, options_.session_id, hello.client_party_id()))
    return reject(StatusCode::PERMISSION_DENIED, "wrong join token for party " + hello.client_party_id());
  if (!member->has_party(hello.client_party_id(), std::chrono::milliseconds(3000)))
    return reject(StatusCode::NOT_FOUND, "party " + hello.client_party_id() + " is not in the session");
  const std::string client = hello.client_party_id();
  log_line("site", "client %s connected", client.c_str());

  // Session constants: the rig and the calibration volumes, in chunks.
  {
    const size_t chunk = options_.calibration_chunk_bytes;
    const uint32_t count = uint32_t((calibration_bytes_.size() + chunk - 1) / chunk);
    for (uint32_t i = 0; i < count; ++i) {
      v1::AvatarServerMessage m;
      v1::SessionConstants* c = m.mutable_constants();
      c->set_site_party_id(site_party_id_);
      if (i == 0) wire::to_proto(rig_, c->mutable_rig());
      c->set_chunk_index(i);
      c->set_chunk_count(count);
      c->set_total_bytes(calibration_bytes_.size());
      c->set_calibration_chunk(calibration_bytes_.substr(size_t(i) * chunk, chunk));
      if (!stream->Write(m)) return GStatus(StatusCode::CANCELLED, "client left");
    }
  }
  uint64_t stream_id;
  {
    std::lock_guard<std::mutex> lock(stats_mutex_);
    stream_id = next_stream_++;
    streams_[stream_id].client_party_id = client;
  }

  std::mutex m;
  std::condition_variable cv;
  std::optional<ViewFeedback> feedback;  // newest, not yet answered
  int64_t feedback_send_us = 0;
  uint64_t feedback_seq = 0;
  std::chrono::steady_clock::time_point feedback_arrival;  // of the newest feedback
  std::optional<v1::AvatarServerMessage> outbox;  // newest frame not yet written
  bool done = false, reader_done = false;
  GStatus result = GStatus::OK;

  std::thread reader([&] {
    v1::AvatarClientMessage msg;
    uint64_t last_seq = 0;
    while (stream->Read(&msg)) {
      std::string error;
      if (msg.kind_case() != v1::AvatarClientMessage::kFeedback) {
        error = "only feedback may follow the hello";
      } else if (msg.feedback().sequence() <= last_seq) {
        error = "feedback sequence must increase";
      } else {
        auto f = wire::from_proto(msg.feedback());
        if (!f) {
          error = f.error();
        } else {
          last_seq = msg.feedback().sequence();
          std::lock_guard<std::mutex> lock(m);
          feedback = std::move(*f);
          feedback_send_us = msg.feedback().send_time_steady_us();
          feedback_seq = msg.feedback().sequence();
          feedback_arrival = std::chrono::steady_clock::now();
          cv.notify_all();
          continue;
        }
      }
      log_line("site", "client %s: bad feedback: %s", client.c_str(), error.c_str());
      std::lock_guard<std::mutex> lock(m);
      result = GStatus(StatusCode::INVALID_ARGUMENT, error);
      break;
    }
    std::lock_guard<std::mutex> lock(m);
    done = reader_done = true;
    cv.notify_all();
  });

  std::thread producer([&] {
    // (per thread on Linux: the nice value belongs to the thread id)
    if (options_.compute_nice != 0 && setpriority(PRIO_PROCESS, id_t(syscall(SYS_gettid)), options_.compute_nice) != 0)
      log_line("site", "client %s: could not lower the pipeline's priority (nice %d)", client.c_str(), options_.compute_nice);
    Reconstructor rec(rig_, cal_, options_.recon, nullptr, stages_);
    TextureBuilder textures(rig_, cal_);
    AvatarGeometry geometry;
    FrameStats fs;
    TexturedAvatar textured;
    EncodedAvatar encoded;
    uint64_t frame_id = 0, dropped = 0;
    // Frames start at most at about the rate on average (a token bucket, see pacer.h): feedback
    // arriving at the rate is answered at once, whatever its phase and jitter.
    FramePacer pacer(options_.rate_hz);
    std::shared_ptr<const CaptureFrame> prepared;  // the capture last prepared
    std::optional<ViewFeedback> last_feedback;      // the last frame's
    AvatarGeometry ahead;                           // (what the preparation made)
    FrameStats ahead_stats;
    double prepare_ms = 0;
    auto sensor_maps = [&] {
      std::vector<const SensorMaps*> maps;
      for (size_t s = 0; s < rig_.sensors.size(); ++s) maps.push_back(&rec.sensor_maps(s));
      return maps;
    };
    for (;;) {
      // What needs no new feedback first: a new capture goes through the pipeline with the last
      // frame's feedback (viewers move little from frame to frame) up to the triangles' texture
      // weights, so the frame that answers the next feedback keeps the TSDF, the triangles and
      // their weights when it sees the same bricks, and runs only the back-face test, the
      // texture raster and the encoder. Before any feedback: stage 3 at level 1. Only while no
      // feedback waits: otherwise its own frame does that work, with its own eyes.
      bool waiting;
      {
        std::lock_guard<std::mutex> lock(m);
        waiting = feedback.has_value();
      }
      bool prepared_now = false;
      if (std::shared_ptr<const CaptureFrame> newest = feed_.newest(); newest && newest != prepared && !waiting) {
        slots_->acquire();
        const auto p0 = std::chrono::steady_clock::now();
        Status ok = Status::ok_status();
        if (last_feedback) {
          ok = rec.run(*newest, *last_feedback, placement(), {}, ahead, ahead_stats);
          if (ok.ok()) ok = textures.prepare(ahead, *newest, sensor_maps());
        } else {
          ok = rec.prepare(*newest, 1.f);
        }
        prepare_ms = ms_since(p0);
        slots_->release();
        if (!ok.ok()) log_line("site", "client %s: capture not prepared: %s", client.c_str(), ok.message().c_str());
        prepared = std::move(newest);
        prepared_now = true;
      }
      {
        std::unique_lock<std::mutex> lock(m);
        cv.wait(lock, [&] { return done || feedback.has_value() || stopping_; });
        if (done || stopping_) break;
      }
      // Paced to the rate, then a pipeline slot; only then the newest feedback is taken, so a
      // frame answers the freshest view (what waited for the pace or the slot was replaced).
      std::this_thread::sleep_until(pacer.earliest());
      pacer.start(std::chrono::steady_clock::now());
      // The capture: the one prepared in this round if there was one (a capture that came while
      // the round waited for its feedback is the next round's: taking it here would do a
      // capture's work twice whenever captures come about as fast as a pipeline runs), else
      // the newest, whose work this frame does (and no later round repeats).
      std::shared_ptr<const CaptureFrame> frame = prepared_now ? prepared : feed_.newest();
      if (!frame) continue;
      prepared = frame;
      slots_->acquire();
      ViewFeedback f;
      int64_t send_us;
      uint64_t seq;
      std::chrono::steady_clock::time_point arrival;
      {
        std::unique_lock<std::mutex> lock(m);
        if (done || stopping_ || !feedback) {
          slots_->release();
          if (done || stopping_) break;
          continue;
        }
        f = std::move(*feedback);
        feedback.reset();
        send_us = feedback_send_us;
        seq = feedback_seq;
        arrival = feedback_arrival;
      }
      const auto t0 = std::chrono::steady_clock::now();
      const double wait_ms = ms_between(arrival, t0);
      Status ok = rec.run(*frame, f, placement(), {}, geometry, fs);
      if (ok.ok()) last_feedback = f;
      if (ok.ok()) ok = textures.build(geometry, *frame, sensor_maps(), textured);
      if (ok.ok()) ok = encode_avatar(textured, options_.codec, encoded);
      const double total_ms = ms_since(t0);
      slots_->release();
      if (!ok.ok()) {
        log_line("site", "client %s: frame failed: %s", client.c_str(), ok.message().c_str());
        continue;
      }
      v1::AvatarServerMessage out;
      v1::AvatarFrame* af = out.mutable_frame();
      wire::to_proto(encoded, af);
      af->set_frame_id(++frame_id);
      af->set_feedback_sequence(seq);
      af->set_feedback_send_time_steady_us(send_us);
      af->set_capture_timestamp_us(frame->timestamp_us);
      af->set_mode(mode_to_proto(fs.mode));
      af->set_geometry_lod(fs.geometry_lod);
      af->set_texture_lod(fs.texture_lod);
      af->set_voxel_size_m(fs.voxel_m);
      af->mutable_bricks()->set_total(fs.bricks_total);
      af->mutable_bricks()->set_occupied(fs.bricks_occupied);
      af->mutable_bricks()->set_visible(fs.bricks_visible);
      af->set_voxels_integrated(fs.voxels_integrated);
      const std::pair<const char*, double> timings[] = {
          {"lod", fs.ms.lod},           {"images", fs.ms.images},   {"occupancy", fs.ms.occupancy},       {"culling", fs.ms.culling},
          {"integration", fs.ms.integration}, {"extraction", fs.ms.extraction}, {"texture", textured.ms},
          {"encode", encoded.geometry_ms + encoded.texture_ms}, {"total", total_ms}, {"wait", wait_ms},
          {"prepare", fs.images_reused ? prepare_ms : 0.0}};
      for (const auto& [name, ms] : timings) {
        v1::StageTiming* t = af->add_timings();
        t->set_stage(name);
        t->set_ms(float(ms));
      }
      {
        std::lock_guard<std::mutex> lock(m);
        if (outbox) ++dropped;  // the client has not taken the previous one: replaced
        af->set_frames_dropped(dropped);
        outbox = std::move(out);
        cv.notify_all();
      }
      std::lock_guard<std::mutex> lock(stats_mutex_);
      AvatarStreamStats& st = streams_[stream_id];
      st.frames_dropped = dropped;
      st.geometry_lod = fs.geometry_lod;
      st.triangles = fs.triangles;
      st.reconstruction_ms = float(total_ms);
    }
    std::lock_guard<std::mutex> lock(m);
    done = true;
    cv.notify_all();
  });

  // This thread writes: the newest frame, whenever the client has taken the last one.
  for (;;) {
    v1::AvatarServerMessage out;
    {
      std::unique_lock<std::mutex> lock(m);
      cv.wait(lock, [&] { return done || outbox.has_value(); });
      if (!outbox) break;
      out = std::move(*outbox);
      outbox.reset();
    }
    const v1::AvatarFrame& af = out.frame();
    const uint64_t geo = af.geometry_bytes(), tex = af.texture_bytes();
    const uint64_t total = out.ByteSizeLong();
    if (!stream->Write(out)) break;
    std::lock_guard<std::mutex> lock(stats_mutex_);
    AvatarStreamStats& st = streams_[stream_id];
    ++st.frames;
    st.bytes_geometry += geo;
    st.bytes_texture += tex;
    st.bytes_total += total;
  }
  bool cancel;
  {
    std::lock_guard<std::mutex> lock(m);
    done = true;
    cv.notify_all();
    cancel = !reader_done;  // the client is still sending: end its stream
  }
  if (cancel) ctx->TryCancel();
  reader.join();
  producer.join();
  {
    std::lock_guard<std::mutex> lock(stats_mutex_);
    streams_.erase(stream_id);
  }
  log_line("site", "client %s disconnected", client.c_str());
  std::lock_guard<std::mutex> lock(m);
  return result;
}

}  // namespace tp
