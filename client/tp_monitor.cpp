// tp-monitor: every party's and stream's bandwidth, frame rate, drops, round trips, LOD,
// triangles and reconstruction time, live and refreshed in place (or as CSV / JSON lines).
//   tp-monitor --scene ADDR --session ID --secret S [--csv FILE] [--jsonl FILE] [--duration S] [--plain]
#include <unistd.h>

#include <cstdio>
#include <fstream>
#include <thread>

#include "cli.h"
#include "monitor.h"
#include "wire/serve.h"

using namespace tp;

int main(int argc, char** argv) {
  cli::Args a(argc, argv, 1, {"plain"});
  if (!a.check_known({"scene", "session", "secret", "csv", "jsonl", "duration", "plain"}) || !a.ok() || !a.has("scene") ||
      !a.has("session") || !a.has("secret")) {
    std::fprintf(stderr, "tp-monitor: %s\nusage: tp-monitor --scene ADDR --session ID --secret S [--csv FILE] [--jsonl FILE] [--duration S] [--plain]\n",
                 a.ok() ? "--scene, --session and --secret are required" : a.error().c_str());
    return 2;
  }
  std::ofstream csv, jsonl;
  if (a.has("csv")) {
    csv.open(a.get("csv"));
    csv << MonitorTable::csv_header() << "\n";
  }
  if (a.has("jsonl")) jsonl.open(a.get("jsonl"));
  if ((a.has("csv") && !csv) || (a.has("jsonl") && !jsonl)) {
    std::fprintf(stderr, "tp-monitor: cannot write the output file\n");
    return 1;
  }
  wire::install_stop_signals();
  const bool in_place = !a.has("plain") && isatty(1);
  MonitorTable table;
  std::atomic<bool> stop{false};
  wire::StopOnSignal on_signal(stop);
  auto last_print = std::chrono::steady_clock::now();
  Status st = watch_session(
      a.get("scene"), a.get("session"), a.get("secret"),
      [&](const v1::WatchEvent& e) {
        table.apply(e);
        for (const std::string& key : table.last_updated()) {
          const MonitorRow& r = table.rows().at(key);
          if (csv.is_open()) csv << table.csv(r) << "\n" << std::flush;
          if (jsonl.is_open()) jsonl << table.json_line(r) << "\n" << std::flush;
        }
        const auto now = std::chrono::steady_clock::now();
        if (now - last_print > std::chrono::milliseconds(1000)) {
          last_print = now;
          std::printf("%s%s\n", in_place ? "\x1b[H\x1b[2J" : "", table.render().c_str());
          std::fflush(stdout);
        }
      },
      stop, a.number("duration", 0));
  std::printf("%s", table.render().c_str());
  if (!st.ok()) {
    std::fprintf(stderr, "tp-monitor: %s\n", st.message().c_str());
    return 1;
  }
  return 0;
}
