// tp.v1.Scene: hosts sessions (create, list, close), their rosters and shared scene state, and
// broadcasts every change to every attached party and monitor in one session-wide order (a
// late joiner gets a snapshot, then the stream). Parties report statistics, monitors watch
// them. A party whose Updates stream ends, or that never attaches one within
// `attach_timeout`, is removed from the roster for everyone.
#pragma once

#include <grpcpp/grpcpp.h>

#include <chrono>
#include <condition_variable>
#include <deque>
#include <map>
#include <memory>
#include <mutex>
#include <set>
#include <thread>

#include "scene_state.h"
#include "tp/v1/scene.grpc.pb.h"

namespace tp {

struct SceneServiceOptions {
  std::chrono::milliseconds attach_timeout{10000};
  size_t max_queued_updates = 10000;  // a subscriber further behind is disconnected
};

class SceneService final : public v1::Scene::Service {
 public:
  explicit SceneService(SceneServiceOptions options = {});
  ~SceneService() override;

  grpc::Status CreateSession(grpc::ServerContext*, const v1::CreateSessionRequest*, v1::CreateSessionResponse*) override;
  grpc::Status ListSessions(grpc::ServerContext*, const v1::ListSessionsRequest*, v1::ListSessionsResponse*) override;
  grpc::Status CloseSession(grpc::ServerContext*, const v1::CloseSessionRequest*, v1::CloseSessionResponse*) override;
  grpc::Status Join(grpc::ServerContext*, const v1::JoinRequest*, v1::JoinResponse*) override;
  grpc::Status Leave(grpc::ServerContext*, const v1::LeaveRequest*, v1::LeaveResponse*) override;
  grpc::Status Updates(grpc::ServerContext*, grpc::ServerReaderWriter<v1::SceneUpdate, v1::SceneClientMessage>*) override;
  grpc::Status ReportStats(grpc::ServerContext*, const v1::StatsReport*, v1::StatsAck*) override;
  grpc::Status Watch(grpc::ServerContext*, const v1::WatchRequest*, grpc::ServerWriter<v1::WatchEvent>*) override;

  // Ends every stream (before the server shuts down).
  void shutdown();

 private:
  // An attached Updates stream or monitor: a queue its writer drains.
  struct Subscriber {
    std::mutex mutex;
    std::condition_variable cv;
    std::deque<v1::WatchEvent> queue;  // monitors get WatchEvents; parties the updates inside
    bool closed = false;
    void push(v1::WatchEvent e, size_t limit);
    bool pop(v1::WatchEvent& e, std::chrono::milliseconds wait);
    void close();
  };
  struct Session {
    std::string id, name, secret;
    int64_t created_wall_us = 0;
    SceneState state;
    std::map<std::string, std::shared_ptr<Subscriber>> attached;  // party id -> its Updates stream
    std::map<std::string, std::chrono::steady_clock::time_point> unattached_since;
    std::set<std::shared_ptr<Subscriber>> watchers;
    bool closed = false;
  };

  std::shared_ptr<Session> find(const std::string& id);
  // Broadcasts an applied update to every attached party and monitor (session mutex held).
  void broadcast(Session& s, const v1::SceneUpdate& u);
  void remove_party_locked(Session& s, const std::string& party_id, const std::string& why);
  void reap();

  SceneServiceOptions options_;
  std::mutex mutex_;  // guards sessions_ and every Session
  std::map<std::string, std::shared_ptr<Session>> sessions_;
  uint64_t next_session_ = 1, next_party_ = 1;
  bool stopping_ = false;
  std::condition_variable stop_cv_;
  std::thread reaper_;
};

}  // namespace tp
