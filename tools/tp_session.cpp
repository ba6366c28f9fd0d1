// tp-session: hosts a whole session on this machine from a session file (deploy/sessions/*.json,
// docs/sessions.md): starts the scene server, every site server and every client as separate
// processes, shows the monitor refreshed in place, and stops everything cleanly on Ctrl-C or
// after --duration.
//   tp-session FILE [--duration S] [--out DIR] [--plain] [--mode I|II|III|IV]
// --out keeps each process's log, each client's summary, the newest avatar each client
// received (PLY and a PNG rendering) and the monitor's CSV there.
#include <unistd.h>

#include <cstdio>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <thread>

#include "cli.h"
#include "monitor.h"
#include "subprocess.h"
#include "wire/serve.h"

using namespace tp;
using nlohmann::json;

namespace {

struct Bins {
  std::string scene = TP_SCENE_SERVER_BIN, site = TP_SITE_SERVER_BIN, client = TP_CLIENT_BIN;
};

std::string num(const json& j, const char* key, double fallback) {
  if (!j.contains(key)) return cli::format_number(fallback);
  return cli::format_number(j.at(key).get<double>());
}

}  // namespace

int main(int argc, char** argv) {
  cli::Args a(argc, argv, 1, {"plain"});
  if (!a.check_known({"duration", "out", "plain", "mode"}) || !a.ok() || a.positional().size() != 1) {
    std::fprintf(stderr, "tp-session: %s\nusage: tp-session FILE [--duration S] [--out DIR] [--plain] [--mode I|II|III|IV]\n",
                 a.ok() ? "one session file" : a.error().c_str());
    return 2;
  }
  json cfg;
  try {
    std::ifstream f(a.positional()[0]);
    if (!f) throw std::runtime_error("cannot read " + a.positional()[0]);
    cfg = json::parse(f);
    if (!cfg.contains("sites") || !cfg["sites"].is_array() || !cfg.contains("clients") || !cfg["clients"].is_array())
      throw std::runtime_error("a session needs \"sites\" and \"clients\" arrays");
  } catch (const std::exception& e) {
    std::fprintf(stderr, "tp-session: %s: %s\n", a.positional()[0].c_str(), e.what());
    return 2;
  }
  const std::string out = a.get("out", "");
  if (!out.empty() && system(("mkdir -p '" + out + "'").c_str()) != 0) {
    std::fprintf(stderr, "tp-session: cannot create %s\n", out.c_str());
    return 1;
  }
  auto log_path = [&](const std::string& n) { return out.empty() ? std::string("/dev/null") : out + "/" + n + ".log"; };
  wire::install_stop_signals();
  const Bins bins;
  std::vector<std::unique_ptr<Subprocess>> procs;
  auto fail = [&](const std::string& why) {
    std::fprintf(stderr, "tp-session: %s\n", why.c_str());
    for (auto it = procs.rbegin(); it != procs.rend(); ++it) (*it)->stop();
    return 1;
  };
  try {
    const std::string name = cfg.value("name", "session"), secret = cfg.value("secret", "telepresence");
    // 1. The scene server, hosting the session.
    auto scene = Subprocess::start({bins.scene, "--listen", cfg.value("scene_listen", "127.0.0.1:0"), "--session", name, "--secret", secret},
                                   log_path("scene-server"));
    if (!scene) return fail(scene.error());
    procs.push_back(std::move(*scene));
    auto addr = procs.back()->wait_for_line("LISTENING", std::chrono::seconds(20));
    auto sid = procs.back()->wait_for_line("SESSION", std::chrono::seconds(20));
    if (!addr || !sid) return fail(addr ? sid.error() : addr.error());
    std::printf("scene server %s, session %s \"%s\"\n", addr->c_str(), sid->c_str(), name.c_str());
    // 2. The site servers (they render or load their capture first: this can take a while).
    std::map<std::string, std::string> site_party;
    std::vector<Subprocess*> sites;
    for (const json& s : cfg["sites"]) {
      const std::string sname = s.value("name", "site");
      std::string place;
      for (const json& v : s.value("place", json::array({0, 0, 0, 0}))) {
        if (!place.empty()) place.push_back(',');
        place.append(cli::format_number(v.get<double>()));
      }
      auto p = Subprocess::start({bins.site, "--scene", *addr, "--session", *sid, "--secret", secret, "--name", sname, "--capture",
                                  s.value("capture", "synth"), "--sensors", num(s, "sensors", 4), "--synth-frames", num(s, "synth_frames", 8),
                                  "--place", place.empty() ? "0,0,0" : place, "--rate", num(s, "rate", 60), "--slots", num(s, "slots", 0)},
                                 log_path("site-" + sname));
      if (!p) return fail(p.error());
      procs.push_back(std::move(*p));
      sites.push_back(procs.back().get());
      std::printf("site %s starting (capture %s)\n", sname.c_str(), s.value("capture", "synth").c_str());
      std::fflush(stdout);
    }
    size_t k = 0;
    for (const json& s : cfg["sites"]) {
      auto party = sites[k++]->wait_for_line("PARTY", std::chrono::seconds(300));
      if (!party) return fail(party.error());
      site_party[s.value("name", "site")] = *party;
      std::printf("site %s joined as %s\n", s.value("name", "site").c_str(), party->c_str());
    }
    // 3. The clients.
    for (const json& c : cfg["clients"]) {
      const std::string cname = c.value("name", "client");
      std::vector<std::string> args = {bins.client, "--scene", *addr, "--session", *sid, "--secret", secret, "--name", cname, "--users",
                                       num(c, "users", 1), "--rate", num(c, "rate", 60), "--mode", a.get("mode", c.value("mode", "IV"))};
      if (c.contains("site")) {
        auto it = site_party.find(c["site"].get<std::string>());
        if (it == site_party.end()) return fail("client " + cname + ": unknown site " + c["site"].get<std::string>());
        args.insert(args.end(), {"--site", it->second});
      }
      if (!out.empty()) args.insert(args.end(), {"--summary", out + "/client-" + cname + ".json", "--dump", out});
      auto p = Subprocess::start(args, log_path("client-" + cname));
      if (!p) return fail(p.error());
      procs.push_back(std::move(*p));
      auto party = procs.back()->wait_for_line("PARTY", std::chrono::seconds(30));
      if (!party) return fail(party.error());
      std::printf("client %s (%d user%s) joined as %s\n", cname.c_str(), c.value("users", 1), c.value("users", 1) > 1 ? "s" : "",
                  party->c_str());
    }
    std::fflush(stdout);
    // 4. The monitor, in place, until Ctrl-C or --duration.
    std::ofstream csv;
    if (!out.empty()) {
      csv.open(out + "/monitor.csv");
      csv << MonitorTable::csv_header() << "\n";
    }
    const bool in_place = !a.has("plain") && isatty(1);
    MonitorTable table;
    std::atomic<bool> stop{false};
    wire::StopOnSignal on_signal(stop);
    auto last = std::chrono::steady_clock::now();
    Status st = watch_session(
        *addr, *sid, secret,
        [&](const v1::WatchEvent& e) {
          table.apply(e);
          if (csv.is_open())
            for (const std::string& key : table.last_updated()) csv << table.csv(table.rows().at(key)) << "\n";
          const auto now = std::chrono::steady_clock::now();
          if (now - last >= std::chrono::seconds(1)) {
            last = now;
            std::printf("%s%s\n", in_place ? "\x1b[H\x1b[2J" : "", table.render().c_str());
            std::fflush(stdout);
          }
        },
        stop, a.number("duration", 0));
    if (!st.ok()) std::fprintf(stderr, "tp-session: %s\n", st.message().c_str());
    std::printf("%s", table.render().c_str());
  } catch (const std::exception& e) {
    return fail(std::string("session file: ") + e.what());
  }
  // 5. Stop in reverse order: clients, sites, the scene server.
  int worst = 0;
  for (auto it = procs.rbegin(); it != procs.rend(); ++it) {
    const int code = (*it)->stop(std::chrono::seconds(10));
    if (code != 0) {
      std::fprintf(stderr, "tp-session: %s exited with %d\n", (*it)->name().c_str(), code);
      worst = 1;
    }
  }
  std::printf("session stopped\n");
  return worst;
}
