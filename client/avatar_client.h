// tp-client's core: joins a session as one user or a collocated group, keeps one Avatar stream
// per remote site (one per group, not per user: group feedback yields one merged avatar),
// sends the feedback of all its eyes on every stream before each rendered frame (section
// 3.3.2), decodes the frames it receives and keeps the newest avatar per site, measures the
// round trip (feedback sent -> its frame decoded) and reports its received bytes to the scene
// server once a second.
#pragma once

#include <atomic>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "tp/recon/eye_views.h"
#include "session_member.h"
#include "tp/codec/avatar_codec.h"
#include "tp/v1/avatar.grpc.pb.h"

namespace tp {

struct ClientOptions {
  std::string scene_address, session_id, secret, name = "client";
  int users = 1;                   // 1 = single user, N > 1 = collocated group
  std::string own_site;            // party id of the client's own site (its avatar is not requested)
  double rate_hz = 60.0;           // rendered frames per second (feedback rate)
  ReconstructionMode mode = ReconstructionMode::kIV;
  DisplayParams display;
};

struct RemoteStreamSummary {
  std::string site_party_id;
  uint64_t frames = 0, bytes_total = 0, bytes_geometry = 0, bytes_texture = 0;
  uint64_t feedback_sent = 0, echo_errors = 0, decode_errors = 0, frames_dropped_by_server = 0;
  double rtt_p50_ms = 0, rtt_p95_ms = 0;
  uint32_t triangles = 0;
  float geometry_lod = 1.f;
  double first_frame_s = 0, last_frame_s = 0;  // arrival of the first and last frame, since the client started
  // Medians over the frames, ms: the server's stage timings as the frames carry them ("wait":
  // feedback arrival to pipeline start, "total": the pipeline), and "decode" on this client.
  std::map<std::string, double> stage_p50_ms;
};

class AvatarClient {
 public:
  explicit AvatarClient(ClientOptions options);
  ~AvatarClient();
  Status join();
  // Runs the render loop until `stop` is set or `duration_s` passes (0 = until stopped).
  void run(double duration_s, const std::atomic<bool>& stop);
  std::vector<RemoteStreamSummary> summary() const;
  // The newest decoded avatar of each site (capture-volume frame of that site).
  std::vector<std::pair<std::string, DecodedAvatar>> newest_avatars() const;
  const SessionMember* member() const { return member_.get(); }
  // JSON summary: party, users, streams, and the scene updates applied in order.
  std::string summary_json() const;

 private:
  struct Remote;
  void sync_streams();
  void report_stats();

  ClientOptions options_;
  std::unique_ptr<SessionMember> member_;
  mutable std::mutex mutex_;
  std::map<std::string, std::shared_ptr<Remote>> remotes_;
  std::vector<RemoteStreamSummary> finished_;
  uint64_t sequence_ = 0;
};

}  // namespace tp
