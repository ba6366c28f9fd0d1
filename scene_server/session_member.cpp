#include "session_member.h"

#include "scene_state.h"
#include "tp/core/log.h"
#include "wire/serve.h"

namespace tp {

Result<std::unique_ptr<SessionMember>> SessionMember::join(const Options& options) {
  std::unique_ptr<SessionMember> m(new SessionMember);
  m->options_ = options;
  m->channel_ = wire::make_channel(options.scene_address);
  m->stub_ = v1::Scene::NewStub(m->channel_);
  v1::JoinRequest req;
  req.set_session_id(options.session_id);
  req.set_join_secret(options.secret);
  *req.mutable_party() = options.party;
  v1::JoinResponse resp;
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
  ctx.set_wait_for_ready(true);
  grpc::Status st = m->stub_->Join(&ctx, req, &resp);
  if (!st.ok()) return Status::error("join " + options.scene_address + ": " + st.error_message());
  m->party_id_ = resp.party_id();
  m->token_ = resp.join_token();
  m->updates_ = std::thread([p = m.get()] { p->run_updates(); });
  return m;
}

SessionMember::~SessionMember() {
  leave();
  if (updates_.joinable()) updates_.join();
}

void SessionMember::run_updates() {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    updates_ctx_ = std::make_unique<grpc::ClientContext>();
  }
  auto stream = stub_->Updates(updates_ctx_.get());
  v1::SceneClientMessage attach;
  attach.set_session_id(options_.session_id);
  attach.mutable_attach()->set_party_id(party_id_);
  attach.mutable_attach()->set_join_token(token_);
  if (!stream->Write(attach)) {
    log_line("member", "cannot attach the Updates stream");
    return;
  }
  connected_ = true;
  std::thread keepalive([&] {
    v1::SceneClientMessage k;
    k.set_session_id(options_.session_id);
    k.set_keepalive(true);
    while (!stop_) {
      std::this_thread::sleep_for(std::chrono::milliseconds(200));
      if (stop_ || !connected_) break;
      std::lock_guard<std::mutex> lock(mutex_);
      if (!stream->Write(k)) break;
    }
  });
  v1::SceneUpdate u;
  while (stream->Read(&u)) {
    std::lock_guard<std::mutex> lock(mutex_);
    if (u.change_case() == v1::SceneUpdate::kSnapshot) {
      state_ = u.snapshot();
    } else if (u.change_case() == v1::SceneUpdate::kSessionClosed) {
      closed_ = true;
    } else {
      Status s = apply_update(u, state_);
      if (!s.ok()) log_line("member", "update %llu: %s", (unsigned long long)u.sequence(), s.message().c_str());
    }
    applied_.emplace_back(u.sequence(), int(u.change_case()));
    cv_.notify_all();
  }
  connected_ = false;
  stop_ = true;
  keepalive.join();
  grpc::Status st = stream->Finish();
  if (!st.ok() && st.error_code() != grpc::StatusCode::CANCELLED) log_line("member", "Updates stream ended: %s", st.error_message().c_str());
}

v1::SceneSnapshot SessionMember::snapshot() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return state_;
}

std::vector<std::pair<uint64_t, int>> SessionMember::applied() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return applied_;
}

bool SessionMember::has_party(const std::string& id, std::chrono::milliseconds wait) const {
  std::unique_lock<std::mutex> lock(mutex_);
  return cv_.wait_for(lock, wait, [&] {
    for (const v1::Party& p : state_.parties())
      if (p.party_id() == id) return true;
    return false;
  });
}

Status SessionMember::report(const v1::StatsReport& r) {
  v1::StatsReport req = r;
  req.set_session_id(options_.session_id);
  req.set_party_id(party_id_);
  req.set_join_token(token_);
  v1::StatsAck ack;
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(2));
  grpc::Status st = stub_->ReportStats(&ctx, req, &ack);
  if (!st.ok()) return Status::error("report: " + st.error_message());
  return Status::ok_status();
}

void SessionMember::leave() {
  if (stop_.exchange(true) && !connected_) return;
  if (!party_id_.empty() && !closed_) {
    v1::LeaveRequest req;
    req.set_session_id(options_.session_id);
    req.set_party_id(party_id_);
    req.set_join_token(token_);
    v1::LeaveResponse resp;
    grpc::ClientContext ctx;
    ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(2));
    (void)stub_->Leave(&ctx, req, &resp);
  }
  std::lock_guard<std::mutex> lock(mutex_);
  if (updates_ctx_) updates_ctx_->TryCancel();
}

}  // namespace tp
