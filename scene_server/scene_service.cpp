#include "scene_service.h"

#include "session_token.h"
#include "tp/core/log.h"

namespace tp {

namespace {

using grpc::StatusCode;
using GStatus = grpc::Status;

int64_t wall_us() {
  return std::chrono::duration_cast<std::chrono::microseconds>(std::chrono::system_clock::now().time_since_epoch()).count();
}

GStatus bad(StatusCode code, const std::string& what) {
  log_line("scene", "rejected: %s", what.c_str());
  return GStatus(code, what);
}

}  // namespace

void SceneService::Subscriber::push(v1::WatchEvent e, size_t limit) {
  std::lock_guard<std::mutex> lock(mutex);
  if (closed) return;
  if (queue.size() >= limit) {
    closed = true;  // too far behind: the writer ends the stream
  } else {
    queue.push_back(std::move(e));
  }
  cv.notify_one();
}

bool SceneService::Subscriber::pop(v1::WatchEvent& e, std::chrono::milliseconds wait) {
  std::unique_lock<std::mutex> lock(mutex);
  cv.wait_for(lock, wait, [&] { return closed || !queue.empty(); });
  if (queue.empty()) return false;
  e = std::move(queue.front());
  queue.pop_front();
  return true;
}

void SceneService::Subscriber::close() {
  std::lock_guard<std::mutex> lock(mutex);
  closed = true;
  cv.notify_all();
}

SceneService::SceneService(SceneServiceOptions options) : options_(options) {
  reaper_ = std::thread([this] { reap(); });
}

SceneService::~SceneService() {
  shutdown();
  if (reaper_.joinable()) reaper_.join();
}

void SceneService::shutdown() {
  std::lock_guard<std::mutex> lock(mutex_);
  stopping_ = true;
  stop_cv_.notify_all();
  for (auto& [id, s] : sessions_) {
    for (auto& [pid, sub] : s->attached) sub->close();
    for (auto& w : s->watchers) w->close();
  }
}

std::shared_ptr<SceneService::Session> SceneService::find(const std::string& id) {
  auto it = sessions_.find(id);
  return it == sessions_.end() || it->second->closed ? nullptr : it->second;
}

void SceneService::broadcast(Session& s, const v1::SceneUpdate& u) {
  v1::WatchEvent e;
  e.set_server_wall_us(wall_us());
  *e.mutable_update() = u;
  for (auto& [pid, sub] : s.attached) sub->push(e, options_.max_queued_updates);
  for (auto& w : s.watchers) w->push(e, options_.max_queued_updates);
}

void SceneService::remove_party_locked(Session& s, const std::string& party_id, const std::string& why) {
  v1::SceneUpdate u;
  if (!s.state.remove_party(party_id, &u).ok()) return;
  log_line("scene", "session %s: party %s left (%s)", s.id.c_str(), party_id.c_str(), why.c_str());
  s.unattached_since.erase(party_id);
  auto it = s.attached.find(party_id);
  if (it != s.attached.end()) {
    it->second->close();
    s.attached.erase(it);
  }
  broadcast(s, u);
}

void SceneService::reap() {
  std::unique_lock<std::mutex> lock(mutex_);
  while (!stopping_) {
    stop_cv_.wait_for(lock, std::chrono::milliseconds(500));
    const auto now = std::chrono::steady_clock::now();
    for (auto& [id, s] : sessions_) {
      std::vector<std::string> late;
      for (auto& [pid, since] : s->unattached_since)
        if (now - since > options_.attach_timeout) late.push_back(pid);
      for (const std::string& pid : late) remove_party_locked(*s, pid, "no Updates stream attached in time");
    }
  }
}

GStatus SceneService::CreateSession(grpc::ServerContext*, const v1::CreateSessionRequest* req, v1::CreateSessionResponse* resp) {
  if (req->name().empty() || req->name().size() > 200) return bad(StatusCode::INVALID_ARGUMENT, "session name must have 1..200 characters");
  if (req->join_secret().empty() || req->join_secret().size() > 200)
    return bad(StatusCode::INVALID_ARGUMENT, "join secret must have 1..200 characters");
  if (req->objects_size() > 10000) return bad(StatusCode::INVALID_ARGUMENT, "too many scene objects");
  std::vector<v1::SceneObject> objects(req->objects().begin(), req->objects().end());
  std::lock_guard<std::mutex> lock(mutex_);
  auto s = std::make_shared<Session>();
  s->id = std::to_string(next_session_++);
  s->id.insert(0, 1, 's');  // (not "s" + ...: GCC 12 warns falsely about that)
  s->name = req->name();
  s->secret = req->join_secret();
  s->created_wall_us = wall_us();
  s->state = SceneState(objects);
  sessions_[s->id] = s;
  resp->set_session_id(s->id);
  log_line("scene", "session %s \"%s\" created", s->id.c_str(), s->name.c_str());
  return GStatus::OK;
}

GStatus SceneService::ListSessions(grpc::ServerContext*, const v1::ListSessionsRequest*, v1::ListSessionsResponse* resp) {
  std::lock_guard<std::mutex> lock(mutex_);
  for (auto& [id, s] : sessions_) {
    if (s->closed) continue;
    v1::SessionInfo* i = resp->add_sessions();
    i->set_session_id(id);
    i->set_name(s->name);
    i->set_party_count(uint32_t(s->state.party_count()));
    i->set_created_wall_us(s->created_wall_us);
  }
  return GStatus::OK;
}

GStatus SceneService::CloseSession(grpc::ServerContext*, const v1::CloseSessionRequest* req, v1::CloseSessionResponse*) {
  std::lock_guard<std::mutex> lock(mutex_);
  auto s = find(req->session_id());
  if (!s) return bad(StatusCode::NOT_FOUND, "unknown session " + req->session_id());
  if (req->join_secret() != s->secret) return bad(StatusCode::PERMISSION_DENIED, "wrong join secret for session " + s->id);
  v1::SceneUpdate u;
  u.set_sequence(s->state.last_sequence() + 1);
  u.set_server_wall_us(wall_us());
  u.set_session_closed(true);
  broadcast(*s, u);
  for (auto& [pid, sub] : s->attached) sub->close();
  for (auto& w : s->watchers) w->close();
  s->closed = true;
  log_line("scene", "session %s closed", s->id.c_str());
  return GStatus::OK;
}

GStatus SceneService::Join(grpc::ServerContext*, const v1::JoinRequest* req, v1::JoinResponse* resp) {
  std::lock_guard<std::mutex> lock(mutex_);
  auto s = find(req->session_id());
  if (!s) return bad(StatusCode::NOT_FOUND, "unknown session " + req->session_id());
  if (req->join_secret() != s->secret) return bad(StatusCode::PERMISSION_DENIED, "wrong join secret for session " + s->id);
  v1::Party party = req->party();
  if (party.kind() != v1::PARTY_SITE && party.kind() != v1::PARTY_CLIENT)
    return bad(StatusCode::INVALID_ARGUMENT, "a party joins as a site or a client");
  if (party.name().size() > 200) return bad(StatusCode::INVALID_ARGUMENT, "party name too long");
  if (party.kind() == v1::PARTY_SITE && (party.site().avatar_endpoint().empty() || party.site().avatar_endpoint().size() > 256))
    return bad(StatusCode::INVALID_ARGUMENT, "a site needs its avatar endpoint");
  party.set_party_id(std::string(party.kind() == v1::PARTY_SITE ? "site" : "client") + std::to_string(next_party_++));
  v1::SceneUpdate u;
  auto r = s->state.add_party(party, &u);
  if (!r) return bad(StatusCode::INVALID_ARGUMENT, r.error());
  s->unattached_since[party.party_id()] = std::chrono::steady_clock::now();
  broadcast(*s, u);
  resp->set_party_id(party.party_id());
  resp->set_join_token(session_token(s->secret, s->id, party.party_id()));
  log_line("scene", "session %s: %s %s \"%s\" joined", s->id.c_str(), party.kind() == v1::PARTY_SITE ? "site" : "client",
           party.party_id().c_str(), party.name().c_str());
  return GStatus::OK;
}

GStatus SceneService::Leave(grpc::ServerContext*, const v1::LeaveRequest* req, v1::LeaveResponse*) {
  std::lock_guard<std::mutex> lock(mutex_);
  auto s = find(req->session_id());
  if (!s) return bad(StatusCode::NOT_FOUND, "unknown session " + req->session_id());
  if (!s->state.has_party(req->party_id())) return bad(StatusCode::NOT_FOUND, "unknown party " + req->party_id());
  if (req->join_token() != session_token(s->secret, s->id, req->party_id())) return bad(StatusCode::PERMISSION_DENIED, "wrong join token");
  remove_party_locked(*s, req->party_id(), "left");
  return GStatus::OK;
}

GStatus SceneService::Updates(grpc::ServerContext* ctx, grpc::ServerReaderWriter<v1::SceneUpdate, v1::SceneClientMessage>* stream) {
  v1::SceneClientMessage first;
  if (!stream->Read(&first)) return GStatus(StatusCode::CANCELLED, "stream ended before attach");
  if (first.kind_case() != v1::SceneClientMessage::kAttach) return bad(StatusCode::INVALID_ARGUMENT, "the first message must be attach");
  const std::string party_id = first.attach().party_id();
  auto sub = std::make_shared<Subscriber>();
  std::shared_ptr<Session> s;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    s = find(first.session_id());
    if (!s) return bad(StatusCode::NOT_FOUND, "unknown session " + first.session_id());
    if (!s->state.has_party(party_id)) return bad(StatusCode::NOT_FOUND, "unknown party " + party_id);
    if (first.attach().join_token() != session_token(s->secret, s->id, party_id))
      return bad(StatusCode::PERMISSION_DENIED, "wrong join token for party " + party_id);
    if (s->attached.count(party_id)) return bad(StatusCode::ALREADY_EXISTS, "party " + party_id + " is already attached");
    // The snapshot first, then every update after it, in order.
    v1::WatchEvent e;
    v1::SceneUpdate* snap = e.mutable_update();
    snap->set_sequence(s->state.last_sequence());
    snap->set_server_wall_us(wall_us());
    *snap->mutable_snapshot() = s->state.snapshot();
    sub->push(std::move(e), options_.max_queued_updates);
    s->attached[party_id] = sub;
    s->unattached_since.erase(party_id);
  }
  std::thread writer([&] {
    v1::WatchEvent e;
    for (;;) {
      if (sub->pop(e, std::chrono::milliseconds(200))) {
        if (!stream->Write(e.update())) break;
        continue;
      }
      std::lock_guard<std::mutex> lock(sub->mutex);
      if (sub->closed && sub->queue.empty()) break;
    }
    ctx->TryCancel();  // ends the reader's Read
  });
  GStatus result = GStatus::OK;
  v1::SceneClientMessage m;
  while (stream->Read(&m)) {
    std::lock_guard<std::mutex> lock(mutex_);
    if (s->closed) break;
    v1::SceneUpdate u;
    tp::Status applied = tp::Status::ok_status();
    switch (m.kind_case()) {
      case v1::SceneClientMessage::kKeepalive: continue;
      case v1::SceneClientMessage::kObjectTransform: {
        auto r = s->state.set_object_transform(party_id, m.object_transform(), &u);
        applied = r.ok() ? tp::Status::ok_status() : r.status();
        break;
      }
      case v1::SceneClientMessage::kAvatarPlacement: {
        auto r = s->state.set_avatar_placement(party_id, m.avatar_placement(), &u);
        applied = r.ok() ? tp::Status::ok_status() : r.status();
        break;
      }
      case v1::SceneClientMessage::kNavigation: {
        v1::Navigation n = m.navigation();
        n.set_party_id(party_id);  // a party navigates itself only
        auto r = s->state.set_navigation(party_id, n, &u);
        applied = r.ok() ? tp::Status::ok_status() : r.status();
        break;
      }
      default: applied = tp::Status::error("unexpected message on the Updates stream");
    }
    if (!applied.ok()) {
      result = bad(StatusCode::INVALID_ARGUMENT, "party " + party_id + ": " + applied.message());
      break;
    }
    broadcast(*s, u);
  }
  {
    std::lock_guard<std::mutex> lock(mutex_);
    auto it = s->attached.find(party_id);
    if (it != s->attached.end() && it->second == sub) remove_party_locked(*s, party_id, result.ok() ? "stream ended" : "bad input");
    sub->close();
  }
  writer.join();
  return result;
}

GStatus SceneService::ReportStats(grpc::ServerContext*, const v1::StatsReport* req, v1::StatsAck*) {
  std::lock_guard<std::mutex> lock(mutex_);
  auto s = find(req->session_id());
  if (!s) return bad(StatusCode::NOT_FOUND, "unknown session " + req->session_id());
  if (!s->state.has_party(req->party_id())) return bad(StatusCode::NOT_FOUND, "unknown party " + req->party_id());
  if (req->join_token() != session_token(s->secret, s->id, req->party_id())) return bad(StatusCode::PERMISSION_DENIED, "wrong join token");
  if (req->streams_size() > 1000) return bad(StatusCode::INVALID_ARGUMENT, "too many streams in one report");
  v1::WatchEvent e;
  e.set_server_wall_us(wall_us());
  *e.mutable_stats() = *req;
  for (auto& w : s->watchers) w->push(e, options_.max_queued_updates);
  return GStatus::OK;
}

GStatus SceneService::Watch(grpc::ServerContext* ctx, const v1::WatchRequest* req, grpc::ServerWriter<v1::WatchEvent>* writer) {
  auto sub = std::make_shared<Subscriber>();
  std::shared_ptr<Session> s;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    s = find(req->session_id());
    if (!s) return bad(StatusCode::NOT_FOUND, "unknown session " + req->session_id());
    if (req->join_secret() != s->secret) return bad(StatusCode::PERMISSION_DENIED, "wrong join secret for session " + s->id);
    v1::WatchEvent e;
    e.set_server_wall_us(wall_us());
    v1::SceneUpdate* snap = e.mutable_update();
    snap->set_sequence(s->state.last_sequence());
    *snap->mutable_snapshot() = s->state.snapshot();
    sub->push(std::move(e), options_.max_queued_updates);
    s->watchers.insert(sub);
  }
  v1::WatchEvent e;
  for (;;) {
    if (ctx->IsCancelled()) break;
    if (sub->pop(e, std::chrono::milliseconds(200))) {
      if (!writer->Write(e)) break;
      continue;
    }
    std::lock_guard<std::mutex> lock(sub->mutex);
    if (sub->closed && sub->queue.empty()) break;
  }
  std::lock_guard<std::mutex> lock(mutex_);
  s->watchers.erase(sub);
  return GStatus::OK;
}

}  // namespace tp
