// tp-monitor's model: watches a session (tp.v1.Scene/Watch) and keeps one row per party and
// stream from the statistics parties report: bytes/s (geometry / texture), frames/s, dropped
// frames, RTT p50/p95, LOD, triangles, reconstruction ms; rendered as a text table, CSV or
// JSON lines.
#pragma once

#include <atomic>
#include <functional>
#include <map>
#include <string>

#include "tp/core/status.h"
#include "tp/v1/scene.grpc.pb.h"

namespace tp {

struct MonitorRow {
  std::string party_id, party_name, peer, kind, direction;
  uint64_t bytes_total = 0, bytes_geometry = 0, bytes_texture = 0, frames = 0, frames_dropped = 0;
  double geometry_Bps = 0, texture_Bps = 0, total_Bps = 0, fps = 0;  // over the last report interval
  float rtt_p50_ms = 0, rtt_p95_ms = 0, lod = 0, reconstruction_ms = 0;
  uint32_t triangles = 0;
  int64_t report_wall_us = 0;
};

class MonitorTable {
 public:
  void apply(const v1::WatchEvent& e);
  std::string render() const;
  static std::string csv_header();
  std::string csv(const MonitorRow& r) const;
  std::string json_line(const MonitorRow& r) const;
  const std::map<std::string, MonitorRow>& rows() const { return rows_; }
  // Rows updated by the last apply() (the report that arrived).
  const std::vector<std::string>& last_updated() const { return last_updated_; }
  size_t party_count() const { return parties_.size(); }

 private:
  std::map<std::string, MonitorRow> rows_;        // key: party/peer/direction
  std::map<std::string, v1::Party> parties_;
  std::vector<std::string> last_updated_;
};

// Watches until `stop` is set, the duration passes (0 = no limit) or the stream ends; calls
// `on_event` for every event.
Status watch_session(const std::string& scene_address, const std::string& session_id, const std::string& secret,
                     const std::function<void(const v1::WatchEvent&)>& on_event, const std::atomic<bool>& stop, double duration_s);

}  // namespace tp
