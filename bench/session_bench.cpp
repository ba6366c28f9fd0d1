// session_bench: a one-to-two session (deploy/sessions/one-to-two.json: one site, a single
// user and a group of two) hosted on this machine for each mode, over loopback; prints per
// client the frames/s delivered, RTT p50/p95 (feedback sent -> its frame decoded) and Mbit/s.
//   session_bench [--duration 12] [--session FILE] [--modes I,II,III,IV] [--out DIR]
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "cli.h"
#include "subprocess.h"

using namespace tp;
using nlohmann::json;

int main(int argc, char** argv) {
  cli::Args a(argc, argv, 1, {});
  if (!a.check_known({"duration", "session", "modes", "out"}) || !a.ok()) {
    std::fprintf(stderr, "session_bench: %s\n", a.error().c_str());
    return 2;
  }
  const double duration = a.number("duration", 12);
  const std::string session = a.get("session", TP_SOURCE_DIR "/deploy/sessions/one-to-two.json");
  const std::string out = a.get("out", (std::filesystem::temp_directory_path() / "tp-session-bench").string());
  std::vector<std::string> modes;
  std::stringstream ms(a.get("modes", "I,II,III,IV"));
  for (std::string m; std::getline(ms, m, ',');) modes.push_back(m);
  std::printf("session_bench: %s, %.0f s per mode, loopback, this machine\n\n", session.c_str(), duration);
  std::printf("%-4s %-12s %5s %8s %9s %9s %9s %8s | %7s %7s %7s %7s\n", "mode", "client", "users", "frames/s", "rtt p50", "rtt p95", "Mbit/s",
              "tris", "wait", "server", "decode", "rest");
  for (const std::string& mode : modes) {
    const std::string dir = out + "/" + mode;
    std::filesystem::remove_all(dir);
    std::filesystem::create_directories(out);
    auto p = Subprocess::start({TP_SESSION_BIN, session, "--duration", cli::format_number(duration), "--out", dir, "--plain", "--mode", mode},
                               dir + ".log");
    if (!p) {
      std::fprintf(stderr, "session_bench: %s\n", p.error().c_str());
      return 1;
    }
    const int code = (*p)->wait(std::chrono::seconds(int64_t(duration) + 400));
    if (code != 0) {
      std::fprintf(stderr, "session_bench: tp-session exited with %d (log: %s.log)\n", code, dir.c_str());
      return 1;
    }
    for (const auto& entry : std::filesystem::directory_iterator(dir)) {
      const std::string name = entry.path().filename().string();
      if (name.rfind("client-", 0) != 0 || entry.path().extension() != ".json") continue;
      json j;
      std::ifstream(entry.path()) >> j;
      for (const json& s : j["streams"]) {
        const double span = s["last_frame_s"].get<double>() - s["first_frame_s"].get<double>();
        const double fps = span > 0 ? double(s["frames"].get<uint64_t>() - 1) / span : 0;
        const double mbps = span > 0 ? s["bytes_total"].get<double>() * 8 / span / 1e6 : 0;
        // The round trip's parts (medians): feedback waiting at the server for a pipeline,
        // the pipeline, decoding; the rest is transport, queues and the client's own loop.
        auto stage = [&](const char* k) { return s.contains("stage_p50_ms") && s["stage_p50_ms"].contains(k) ? s["stage_p50_ms"][k].get<double>() : 0.0; };
        const double rtt = s["rtt_p50_ms"].get<double>(), wait = stage("wait"), server = stage("total"), decode = stage("decode");
        std::printf("%-4s %-12s %5d %8.1f %9.1f %9.1f %9.1f %8u | %7.1f %7.1f %7.1f %7.1f\n", mode.c_str(), j["name"].get<std::string>().c_str(),
                    j["users"].get<int>(), fps, rtt, s["rtt_p95_ms"].get<double>(), mbps, s["triangles"].get<uint32_t>(), wait, server, decode,
                    rtt - wait - server - decode);
      }
    }
    std::fflush(stdout);
  }
  return 0;
}
