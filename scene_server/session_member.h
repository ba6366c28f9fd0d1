// The party side of tp.v1.Scene, shared by site servers and clients.
#pragma once

#include <grpcpp/grpcpp.h>

#include <atomic>
#include <condition_variable>
#include <memory>
#include <mutex>
#include <thread>
#include <vector>

#include "tp/core/status.h"
#include "tp/v1/scene.grpc.pb.h"

namespace tp {

// Membership of one party in a session: Join, the Updates stream (kept alive, with the roster
// and scene state applied locally), Leave at the end.
class SessionMember {
 public:
  struct Options {
    std::string scene_address, session_id, secret;
    v1::Party party;  // kind, name and site/client info
  };
  static Result<std::unique_ptr<SessionMember>> join(const Options& options);
  ~SessionMember();

  const std::string& party_id() const { return party_id_; }
  const std::string& token() const { return token_; }
  const std::string& session_id() const { return options_.session_id; }
  v1::SceneSnapshot snapshot() const;
  // Every update applied so far, in order (sequence and kind), for the ordering checks.
  std::vector<std::pair<uint64_t, int>> applied() const;
  bool has_party(const std::string& id, std::chrono::milliseconds wait) const;
  bool session_closed() const { return closed_; }
  bool connected() const { return connected_; }
  Status report(const v1::StatsReport& r);
  void leave();

 private:
  SessionMember() = default;
  void run_updates();

  Options options_;
  std::string party_id_, token_;
  std::shared_ptr<grpc::Channel> channel_;
  std::unique_ptr<v1::Scene::Stub> stub_;
  mutable std::mutex mutex_;
  mutable std::condition_variable cv_;
  v1::SceneSnapshot state_;
  std::vector<std::pair<uint64_t, int>> applied_;
  std::atomic<bool> stop_{false}, closed_{false}, connected_{false};
  std::unique_ptr<grpc::ClientContext> updates_ctx_;
  std::thread updates_;
};

}  // namespace tp
