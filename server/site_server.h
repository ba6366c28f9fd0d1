// tp-site-server's parts: the newest capture frame (from the synthetic generator, a recording
// or the CaptureIngest service), the site's membership in a session (joined as a site, roster
// and avatar placement kept current from the Updates stream, statistics reported), and the
// Avatar service: per connected client (one feedback stream per user or per group) the
// reconstruction pipeline runs with that stream's newest feedback on the newest capture, at
// most `rate_hz`, and the encoded frame is sent; a slow client gets the newest frame (an unsent
// one is replaced and counted). At most `compute_slots` pipelines run at once.
#pragma once

#include <grpcpp/grpcpp.h>

#include <atomic>
#include <condition_variable>
#include <map>
#include <memory>
#include <mutex>
#include <thread>

#include "tp/codec/avatar_codec.h"
#include "tp/recon/reconstructor.h"
#include "tp/v1/avatar.grpc.pb.h"
#include "frame_recycler.h"
#include "session_member.h"

namespace tp {

// Frames decoded once and replayed in a loop at `rate_hz` (no decoding per frame): the site
// server's source for short recordings and for the synthetic generator, whose frames take
// about half a second each to render. Publishes into `feed` until `stop`.
void loop_frames(const std::vector<std::shared_ptr<const CaptureFrame>>& frames, double rate_hz, class CaptureFeed& feed,
                 const std::atomic<bool>& stop);

// Frames from `source` (a long recording decoded as it plays) published into `feed` until
// `stop` or the source ends; returns the source's error, if any. Frames no pipeline holds any
// more are decoded into again (a recording's images then reuse their buffers: a 4-sensor
// frame read into fresh memory took 2.5 times as long, in page faults and zero fills).
Status play_source(CaptureSource& source, class CaptureFeed& feed, const std::atomic<bool>& stop);

// The newest complete capture frame; readers never wait for a particular one.
class CaptureFeed {
 public:
  void publish(std::shared_ptr<const CaptureFrame> frame);
  std::shared_ptr<const CaptureFrame> newest(uint64_t* index = nullptr) const;
  // Waits up to `timeout` for any frame.
  std::shared_ptr<const CaptureFrame> wait_first(std::chrono::milliseconds timeout) const;

 private:
  mutable std::mutex mutex_;
  mutable std::condition_variable cv_;
  std::shared_ptr<const CaptureFrame> frame_;
  uint64_t index_ = 0;
};

struct AvatarServiceOptions {
  std::string session_id, secret;  // clients' tokens are checked against these
  double rate_hz = 60.0;
  int compute_slots = 0;           // concurrent pipelines; 0 = hardware threads
  // Nice value of the pipeline threads: the short, latency-critical work (reading feedback,
  // writing frames, and on a shared machine the clients' decoding) runs first. 0 = unchanged.
  int compute_nice = 10;
  ReconstructionParams recon;
  CodecParams codec;
  size_t calibration_chunk_bytes = 4 << 20;
};

struct AvatarStreamStats {
  std::string client_party_id;
  uint64_t frames = 0, frames_dropped = 0, bytes_geometry = 0, bytes_texture = 0, bytes_total = 0;
  float geometry_lod = 1.f, reconstruction_ms = 0.f;
  uint32_t triangles = 0;
};

class AvatarService final : public v1::Avatar::Service {
 public:
  // `member` (may be null for tests) supplies the roster and the avatar placement.
  AvatarService(SensorRig rig, std::shared_ptr<const CalibrationSet> calibration, const CaptureFeed& feed,
                AvatarServiceOptions options);
  // Once the site has joined: its membership (roster for the clients' party check, the avatar
  // placement) and party id. Until then streams are refused as UNAVAILABLE.
  void attach(const SessionMember* member, const std::string& site_party_id);
  grpc::Status Stream(grpc::ServerContext* ctx,
                      grpc::ServerReaderWriter<v1::AvatarServerMessage, v1::AvatarClientMessage>* stream) override;
  std::vector<AvatarStreamStats> stats() const;
  void stop() { stopping_ = true; }

 private:
  class Slots;
  glm::mat4 placement() const;

  SensorRig rig_;
  std::shared_ptr<const CalibrationSet> cal_;
  const CaptureFeed& feed_;
  std::atomic<const SessionMember*> member_{nullptr};
  std::string site_party_id_;
  AvatarServiceOptions options_;
  std::string calibration_bytes_;
  std::shared_ptr<Slots> slots_;
  std::shared_ptr<CaptureStageCache> stages_;  // image processing and occupancy, once per capture for all streams
  mutable std::mutex stats_mutex_;
  std::map<uint64_t, AvatarStreamStats> streams_;
  uint64_t next_stream_ = 1;
  std::atomic<bool> stopping_{false};
};

}  // namespace tp
