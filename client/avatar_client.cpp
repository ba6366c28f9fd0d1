#include "avatar_client.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <nlohmann/json.hpp>

#include "tp/core/log.h"
#include "wire/avatar_wire.h"
#include "wire/capture_wire.h"
#include "wire/feedback_wire.h"
#include "wire/serve.h"

namespace tp {

namespace {

int64_t steady_us() {
  return std::chrono::duration_cast<std::chrono::microseconds>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

double percentile(std::vector<double> v, double p) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v[std::min(v.size() - 1, size_t(std::ceil(p * double(v.size())) - 1))];
}

}  // namespace

// One Avatar stream to a remote site.
struct AvatarClient::Remote {
  std::string site_party_id, endpoint;
  std::shared_ptr<grpc::Channel> channel;
  std::unique_ptr<v1::Avatar::Stub> stub;
  grpc::ClientContext ctx;
  std::unique_ptr<grpc::ClientReaderWriter<v1::AvatarClientMessage, v1::AvatarServerMessage>> stream;
  std::thread reader;
  std::atomic<bool> ready{false}, ended{false};
  std::mutex m;  // guards what follows
  std::shared_ptr<const CalibrationSet> cal;
  DecodedAvatar newest;
  DecodedAvatar spare;  // the reader decodes into it unlocked, then swaps it with newest under m
  RemoteStreamSummary sum;
  std::vector<double> rtt_all, rtt_interval;
  std::map<std::string, std::vector<double>> stage_ms;  // per stage name, every frame's value
  uint64_t last_sent = 0, last_echo = 0;

  // The summary with its percentiles (under m).
  RemoteStreamSummary summarized() const {
    RemoteStreamSummary s = sum;
    s.rtt_p50_ms = percentile(rtt_all, 0.5);
    s.rtt_p95_ms = percentile(rtt_all, 0.95);
    for (const auto& [stage, v] : stage_ms) s.stage_p50_ms[stage] = percentile(v, 0.5);
    return s;
  }
  int64_t start_us = steady_us();

  void read_loop() {
    v1::AvatarServerMessage msg;
    std::string calibration;
    uint32_t expected_chunk = 0;
    while (stream->Read(&msg)) {
      if (msg.kind_case() == v1::AvatarServerMessage::kConstants) {
        const v1::SessionConstants& c = msg.constants();
        if (c.total_bytes() > (1ull << 31) || c.chunk_index() != expected_chunk || c.chunk_count() == 0 ||
            calibration.size() + c.calibration_chunk().size() > c.total_bytes()) {
          log_line("client", "site %s: malformed session constants", site_party_id.c_str());
          break;
        }
        ++expected_chunk;
        calibration += c.calibration_chunk();
        if (c.chunk_index() + 1 == c.chunk_count()) {
          if (calibration.size() != c.total_bytes()) {
            log_line("client", "site %s: calibration size mismatch", site_party_id.c_str());
            break;
          }
          auto parsed = parse_calibration(reinterpret_cast<const uint8_t*>(calibration.data()), calibration.size());
          if (!parsed) {
            log_line("client", "site %s: %s", site_party_id.c_str(), parsed.error().c_str());
            break;
          }
          std::lock_guard<std::mutex> lock(m);
          cal = std::make_shared<CalibrationSet>(std::move(*parsed));
          calibration.clear();
          ready = true;
        }
        continue;
      }
      if (msg.kind_case() != v1::AvatarServerMessage::kFrame || !cal) continue;
      const v1::AvatarFrame& f = msg.frame();
      auto e = wire::from_proto(f);
      // Decoded outside the lock (the feedback loop takes it every frame), into the spare
      // avatar, which then becomes the newest; the spare keeps its buffers for the next frame.
      const int64_t decode_start_us = steady_us();
      Status ok = e.ok() ? decode_avatar(*e, *cal, spare) : e.status();
      const double decode_ms = double(steady_us() - decode_start_us) / 1000.0;
      std::lock_guard<std::mutex> lock(m);
      if (ok.ok()) std::swap(newest, spare);
      ++sum.frames;
      sum.bytes_total += msg.ByteSizeLong();
      sum.bytes_geometry += f.geometry_bytes();
      sum.bytes_texture += f.texture_bytes();
      sum.frames_dropped_by_server = f.frames_dropped();
      sum.triangles = f.geometry().triangle_count();
      sum.geometry_lod = f.geometry_lod();
      // The echoed feedback must be one this client sent, in order.
      if (f.feedback_sequence() < last_echo || f.feedback_sequence() > last_sent || f.feedback_sequence() == 0) ++sum.echo_errors;
      last_echo = f.feedback_sequence();
      if (!ok.ok()) {
        ++sum.decode_errors;
        log_line("client", "site %s: frame %llu: %s", site_party_id.c_str(), (unsigned long long)f.frame_id(), ok.message().c_str());
        continue;
      }
      const int64_t done_us = steady_us();
      const double rtt = double(done_us - f.feedback_send_time_steady_us()) / 1000.0;
      if (sum.first_frame_s == 0) sum.first_frame_s = double(done_us - start_us) / 1e6;
      sum.last_frame_s = double(done_us - start_us) / 1e6;
      rtt_all.push_back(rtt);
      rtt_interval.push_back(rtt);
      stage_ms["decode"].push_back(decode_ms);
      for (const v1::StageTiming& t : f.timings())
        if (stage_ms.size() < 32 || stage_ms.count(t.stage())) stage_ms[t.stage()].push_back(double(t.ms()));
    }
    ended = true;
  }
};

AvatarClient::AvatarClient(ClientOptions options) : options_(std::move(options)) {}

AvatarClient::~AvatarClient() {
  std::map<std::string, std::shared_ptr<Remote>> remotes;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    remotes.swap(remotes_);
  }
  for (auto& [id, r] : remotes) {
    r->ctx.TryCancel();
    if (r->reader.joinable()) r->reader.join();
  }
}

Status AvatarClient::join() {
  if (options_.users < 1 || options_.users > 8) return Status::error("a client has 1..8 users");
  SessionMember::Options mo;
  mo.scene_address = options_.scene_address;
  mo.session_id = options_.session_id;
  mo.secret = options_.secret;
  mo.party.set_kind(v1::PARTY_CLIENT);
  mo.party.set_name(options_.name);
  mo.party.set_site_party_id(options_.own_site);
  for (int u = 0; u < options_.users; ++u) {
    v1::User* user = mo.party.mutable_client()->add_users();
    user->set_user_id(uint32_t(u));
    user->set_name(options_.name + "/" + std::to_string(u));
  }
  auto m = SessionMember::join(mo);
  if (!m) return m.status();
  member_ = std::move(*m);
  log_line("client", "%s joined as %s with %d user(s)", options_.name.c_str(), member_->party_id().c_str(), options_.users);
  return Status::ok_status();
}

void AvatarClient::sync_streams() {
  const v1::SceneSnapshot snap = member_->snapshot();
  std::map<std::string, std::string> sites;  // party id -> endpoint
  for (const v1::Party& p : snap.parties())
    if (p.kind() == v1::PARTY_SITE && p.party_id() != options_.own_site) sites[p.party_id()] = p.site().avatar_endpoint();
  std::vector<std::shared_ptr<Remote>> closing;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    for (auto it = remotes_.begin(); it != remotes_.end();) {
      if (!sites.count(it->first) || it->second->ended) {
        closing.push_back(it->second);
        it = remotes_.erase(it);
      } else {
        ++it;
      }
    }
  }
  for (auto& r : closing) {
    r->ctx.TryCancel();
    if (r->reader.joinable()) r->reader.join();
    std::lock_guard<std::mutex> lock(mutex_);
    std::lock_guard<std::mutex> rl(r->m);
    finished_.push_back(r->summarized());
    log_line("client", "%s: stream to site %s closed", options_.name.c_str(), r->site_party_id.c_str());
  }
  for (const auto& [id, endpoint] : sites) {
    {
      std::lock_guard<std::mutex> lock(mutex_);
      if (remotes_.count(id)) continue;
    }
    auto r = std::make_shared<Remote>();
    r->site_party_id = id;
    r->endpoint = endpoint;
    r->sum.site_party_id = id;
    r->channel = wire::make_channel(endpoint);
    r->stub = v1::Avatar::NewStub(r->channel);
    r->stream = r->stub->Stream(&r->ctx);
    v1::AvatarClientMessage hello;
    hello.mutable_hello()->set_session_id(options_.session_id);
    hello.mutable_hello()->set_client_party_id(member_->party_id());
    hello.mutable_hello()->set_join_token(member_->token());
    if (!r->stream->Write(hello)) continue;
    r->reader = std::thread([p = r.get()] { p->read_loop(); });
    std::lock_guard<std::mutex> lock(mutex_);
    remotes_[id] = r;
    log_line("client", "%s: avatar stream to site %s at %s", options_.name.c_str(), id.c_str(), endpoint.c_str());
  }
}

void AvatarClient::report_stats() {
  v1::StatsReport r;
  r.set_report_wall_us(std::chrono::duration_cast<std::chrono::microseconds>(std::chrono::system_clock::now().time_since_epoch()).count());
  std::lock_guard<std::mutex> lock(mutex_);
  for (auto& [id, rem] : remotes_) {
    std::lock_guard<std::mutex> rl(rem->m);
    v1::StreamStats* s = r.add_streams();
    s->set_peer_party_id(id);
    s->set_kind(v1::STREAM_AVATAR);
    s->set_direction(v1::DIRECTION_RECEIVED);
    s->set_bytes_geometry(rem->sum.bytes_geometry);
    s->set_bytes_texture(rem->sum.bytes_texture);
    s->set_bytes_total(rem->sum.bytes_total);
    s->set_frames(rem->sum.frames);
    s->set_frames_dropped(rem->sum.frames_dropped_by_server);
    s->set_rtt_p50_ms(float(percentile(rem->rtt_interval, 0.5)));
    s->set_rtt_p95_ms(float(percentile(rem->rtt_interval, 0.95)));
    s->set_geometry_lod(rem->sum.geometry_lod);
    s->set_triangles(rem->sum.triangles);
    rem->rtt_interval.clear();
  }
  Status ok = member_->report(r);
  if (!ok.ok()) log_line("client", "%s", ok.message().c_str());
}

void AvatarClient::run(double duration_s, const std::atomic<bool>& stop) {
  const auto start = std::chrono::steady_clock::now();
  const auto period = std::chrono::microseconds(int64_t(1e6 / std::max(1.0, options_.rate_hz)));
  auto next = start, next_report = start + std::chrono::seconds(1), next_sync = start;
  while (!stop && !member_->session_closed()) {
    const auto now = std::chrono::steady_clock::now();
    const double t = std::chrono::duration<double>(now - start).count();
    if (duration_s > 0 && t >= duration_s) break;
    if (now >= next_sync) {
      sync_streams();
      next_sync = now + std::chrono::milliseconds(250);
    }
    // Every user's head on a scripted path in front of the avatars, looking at them.
    std::vector<std::vector<EyeView>> users;
    for (int u = 0; u < options_.users; ++u) {
      const float x = -0.35f * float(options_.users - 1) + 0.7f * float(u);
      const glm::vec3 eye(x + 0.25f * std::sin(float(0.4 * t + u)), -2.2f + 0.15f * std::cos(float(0.3 * t + u)), 1.6f);
      users.push_back(user_eyes(uint32_t(u), scene_from_head_look_at(eye, glm::vec3(0, 0, 1.0f)), options_.display));
    }
    const ViewFeedback f = make_feedback(++sequence_, steady_us(), users, options_.mode);
    v1::AvatarClientMessage msg;
    wire::to_proto(f, msg.mutable_feedback());
    {
      std::lock_guard<std::mutex> lock(mutex_);
      for (auto& [id, r] : remotes_) {
        if (!r->ready || r->ended) continue;
        {
          std::lock_guard<std::mutex> rl(r->m);
          r->last_sent = sequence_;
          ++r->sum.feedback_sent;
        }
        if (!r->stream->Write(msg)) r->ended = true;
      }
    }
    if (now >= next_report) {
      report_stats();
      next_report += std::chrono::seconds(1);
    }
    next += period;
    std::this_thread::sleep_until(next);
  }
  report_stats();
}

std::vector<std::pair<std::string, DecodedAvatar>> AvatarClient::newest_avatars() const {
  std::lock_guard<std::mutex> lock(mutex_);
  std::vector<std::pair<std::string, DecodedAvatar>> out;
  for (const auto& [id, r] : remotes_) {
    std::lock_guard<std::mutex> rl(r->m);
    out.emplace_back(id, r->newest);
  }
  return out;
}

std::vector<RemoteStreamSummary> AvatarClient::summary() const {
  std::lock_guard<std::mutex> lock(mutex_);
  std::vector<RemoteStreamSummary> out = finished_;
  for (const auto& [id, r] : remotes_) {
    std::lock_guard<std::mutex> rl(r->m);
    out.push_back(r->summarized());
  }
  return out;
}

std::string AvatarClient::summary_json() const {
  nlohmann::json j;
  j["party_id"] = member_ ? member_->party_id() : "";
  j["name"] = options_.name;
  j["users"] = options_.users;
  j["feedback_frames"] = sequence_;
  nlohmann::json streams = nlohmann::json::array();
  for (const RemoteStreamSummary& s : summary())
    streams.push_back({{"site", s.site_party_id}, {"frames", s.frames}, {"bytes_total", s.bytes_total},
                       {"bytes_geometry", s.bytes_geometry}, {"bytes_texture", s.bytes_texture}, {"feedback_sent", s.feedback_sent},
                       {"echo_errors", s.echo_errors}, {"decode_errors", s.decode_errors}, {"rtt_p50_ms", s.rtt_p50_ms},
                       {"rtt_p95_ms", s.rtt_p95_ms}, {"triangles", s.triangles}, {"geometry_lod", s.geometry_lod},
                       {"first_frame_s", s.first_frame_s}, {"last_frame_s", s.last_frame_s}, {"stage_p50_ms", s.stage_p50_ms}});
  j["streams"] = streams;
  nlohmann::json updates = nlohmann::json::array();
  if (member_)
    for (const auto& [seq, kind] : member_->applied()) updates.push_back({seq, kind});
  j["updates"] = updates;
  return j.dump(1);
}

}  // namespace tp
