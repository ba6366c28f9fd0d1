#include "monitor.h"

#include <chrono>
#include <cstdio>
#include <nlohmann/json.hpp>
#include <thread>

#include "scene_state.h"
#include "wire/serve.h"

namespace tp {

namespace {
const char* kind_name(v1::StreamKind k) {
  switch (k) {
    case v1::STREAM_AVATAR: return "avatar";
    case v1::STREAM_FEEDBACK: return "feedback";
    case v1::STREAM_SCENE: return "scene";
    case v1::STREAM_CAPTURE: return "capture";
    default: return "?";
  }
}
}  // namespace

void MonitorTable::apply(const v1::WatchEvent& e) {
  last_updated_.clear();
  if (e.kind_case() == v1::WatchEvent::kUpdate) {
    const v1::SceneUpdate& u = e.update();
    if (u.change_case() == v1::SceneUpdate::kSnapshot) {
      parties_.clear();
      for (const v1::Party& p : u.snapshot().parties()) parties_[p.party_id()] = p;
    } else if (u.change_case() == v1::SceneUpdate::kPartyJoined) {
      parties_[u.party_joined().party_id()] = u.party_joined();
    } else if (u.change_case() == v1::SceneUpdate::kPartyLeft) {
      parties_.erase(u.party_left());
      for (auto it = rows_.begin(); it != rows_.end();)
        it = (it->second.party_id == u.party_left()) ? rows_.erase(it) : std::next(it);
    }
    return;
  }
  if (e.kind_case() != v1::WatchEvent::kStats) return;
  const v1::StatsReport& r = e.stats();
  for (const v1::StreamStats& s : r.streams()) {
    const std::string dir = s.direction() == v1::DIRECTION_SENT ? "sent" : "received";
    const std::string key = r.party_id() + "/" + s.peer_party_id() + "/" + kind_name(s.kind()) + "/" + dir;
    MonitorRow& row = rows_[key];
    const double dt = row.report_wall_us > 0 ? double(r.report_wall_us() - row.report_wall_us) / 1e6 : 0.0;
    if (dt > 0) {
      row.geometry_Bps = double(s.bytes_geometry() - std::min(row.bytes_geometry, s.bytes_geometry())) / dt;
      row.texture_Bps = double(s.bytes_texture() - std::min(row.bytes_texture, s.bytes_texture())) / dt;
      row.total_Bps = double(s.bytes_total() - std::min(row.bytes_total, s.bytes_total())) / dt;
      row.fps = double(s.frames() - std::min(row.frames, s.frames())) / dt;
    }
    row.party_id = r.party_id();
    auto p = parties_.find(r.party_id());
    row.party_name = p == parties_.end() ? "" : p->second.name();
    row.peer = s.peer_party_id();
    row.kind = kind_name(s.kind());
    row.direction = dir;
    row.bytes_total = s.bytes_total();
    row.bytes_geometry = s.bytes_geometry();
    row.bytes_texture = s.bytes_texture();
    row.frames = s.frames();
    row.frames_dropped = s.frames_dropped();
    row.rtt_p50_ms = s.rtt_p50_ms();
    row.rtt_p95_ms = s.rtt_p95_ms();
    row.lod = s.geometry_lod();
    row.triangles = s.triangles();
    row.reconstruction_ms = s.reconstruction_ms();
    row.report_wall_us = r.report_wall_us();
    last_updated_.push_back(key);
  }
}

std::string MonitorTable::render() const {
  std::string out;
  char line[512];
  std::snprintf(line, sizeof line, "%zu parties\n%-10s %-12s %-10s %-8s %9s %9s %9s %6s %7s %7s %7s %5s %7s %7s\n", parties_.size(), "party",
                "name", "peer", "dir", "geo kB/s", "tex kB/s", "Mbit/s", "fps", "dropped", "rtt p50", "rtt p95", "lod", "tris", "rec ms");
  out += line;
  for (const auto& [key, r] : rows_) {
    std::snprintf(line, sizeof line, "%-10s %-12.12s %-10s %-8s %9.1f %9.1f %9.2f %6.1f %7llu %7.1f %7.1f %5.2f %7u %7.1f\n",
                  r.party_id.c_str(), r.party_name.c_str(), r.peer.c_str(), r.direction.c_str(), r.geometry_Bps / 1e3, r.texture_Bps / 1e3,
                  r.total_Bps * 8 / 1e6, r.fps, (unsigned long long)r.frames_dropped, r.rtt_p50_ms, r.rtt_p95_ms, r.lod, r.triangles,
                  r.reconstruction_ms);
    out += line;
  }
  return out;
}

std::string MonitorTable::csv_header() {
  return "report_wall_us,party,name,peer,kind,direction,bytes_total,bytes_geometry,bytes_texture,frames,frames_dropped,"
         "total_Bps,geometry_Bps,texture_Bps,fps,rtt_p50_ms,rtt_p95_ms,lod,triangles,reconstruction_ms";
}

std::string MonitorTable::csv(const MonitorRow& r) const {
  char line[512];
  std::snprintf(line, sizeof line, "%lld,%s,%s,%s,%s,%s,%llu,%llu,%llu,%llu,%llu,%.1f,%.1f,%.1f,%.2f,%.2f,%.2f,%.3f,%u,%.2f",
                (long long)r.report_wall_us, r.party_id.c_str(), r.party_name.c_str(), r.peer.c_str(), r.kind.c_str(), r.direction.c_str(),
                (unsigned long long)r.bytes_total, (unsigned long long)r.bytes_geometry, (unsigned long long)r.bytes_texture,
                (unsigned long long)r.frames, (unsigned long long)r.frames_dropped, r.total_Bps, r.geometry_Bps, r.texture_Bps, r.fps,
                r.rtt_p50_ms, r.rtt_p95_ms, r.lod, r.triangles, r.reconstruction_ms);
  return line;
}

std::string MonitorTable::json_line(const MonitorRow& r) const {
  nlohmann::json j = {{"report_wall_us", r.report_wall_us}, {"party", r.party_id}, {"name", r.party_name}, {"peer", r.peer},
                      {"kind", r.kind}, {"direction", r.direction}, {"bytes_total", r.bytes_total},
                      {"bytes_geometry", r.bytes_geometry}, {"bytes_texture", r.bytes_texture}, {"frames", r.frames},
                      {"frames_dropped", r.frames_dropped}, {"total_Bps", r.total_Bps}, {"fps", r.fps},
                      {"rtt_p50_ms", r.rtt_p50_ms}, {"rtt_p95_ms", r.rtt_p95_ms}, {"lod", r.lod}, {"triangles", r.triangles},
                      {"reconstruction_ms", r.reconstruction_ms}};
  return j.dump();
}

Status watch_session(const std::string& scene_address, const std::string& session_id, const std::string& secret,
                     const std::function<void(const v1::WatchEvent&)>& on_event, const std::atomic<bool>& stop, double duration_s) {
  auto channel = wire::make_channel(scene_address);
  auto stub = v1::Scene::NewStub(channel);
  grpc::ClientContext ctx;
  ctx.set_wait_for_ready(true);
  v1::WatchRequest req;
  req.set_session_id(session_id);
  req.set_join_secret(secret);
  auto reader = stub->Watch(&ctx, req);
  std::atomic<bool> done{false};
  std::thread watchdog([&] {
    const auto start = std::chrono::steady_clock::now();
    while (!done) {
      if (stop || (duration_s > 0 && std::chrono::steady_clock::now() - start > std::chrono::duration<double>(duration_s))) {
        ctx.TryCancel();
        break;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
  });
  v1::WatchEvent e;
  while (reader->Read(&e)) on_event(e);
  done = true;
  watchdog.join();
  grpc::Status st = reader->Finish();
  if (!st.ok() && st.error_code() != grpc::StatusCode::CANCELLED) return Status::error("watch: " + st.error_message());
  return Status::ok_status();
}

}  // namespace tp
