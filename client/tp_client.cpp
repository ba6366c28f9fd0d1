// tp-client: joins a session as one user or a collocated group of N users (heads on scripted
// paths), receives every other site's avatar, and sends its feedback each frame. Headless
// until the rendering issue: --dump writes the newest avatar of each site as PLY at the end,
// --summary a JSON summary (streams, bytes, round trips, scene updates in order).
//   tp-client --scene ADDR --session ID --secret S [--name NAME] [--users 1] [--site PARTY]
//             [--rate 60] [--mode I|II|III|IV] [--duration S] [--summary FILE] [--dump DIR]
#include <cstdio>
#include <fstream>
#include <thread>

#include <glm/gtc/matrix_transform.hpp>

#include "avatar_client.h"
#include "cli.h"
#include "preview.h"
#include "tp/core/mesh.h"
#include "tp/core/memory.h"
#include "wire/serve.h"

using namespace tp;

int main(int argc, char** argv) {
  tune_allocator_for_frames();
  cli::Args a(argc, argv, 1, {});
  if (!a.check_known({"scene", "session", "secret", "name", "users", "site", "rate", "mode", "duration", "summary", "dump"}) || !a.ok() ||
      !a.has("scene") || !a.has("session") || !a.has("secret")) {
    std::fprintf(stderr,
                 "tp-client: %s\nusage: tp-client --scene ADDR --session ID --secret S [--name NAME] [--users N] [--site PARTY]\n"
                 "       [--rate 60] [--mode I|II|III|IV] [--duration S] [--summary FILE] [--dump DIR]\n",
                 a.ok() ? "--scene, --session and --secret are required" : a.error().c_str());
    return 2;
  }
  ClientOptions o;
  o.scene_address = a.get("scene");
  o.session_id = a.get("session");
  o.secret = a.get("secret");
  o.name = a.get("name", "client");
  o.users = int(a.integer("users", 1));
  o.own_site = a.get("site");
  o.rate_hz = a.number("rate", 60);
  const std::string mode = a.get("mode", "IV");
  const char* names[] = {"I", "II", "III", "IV"};
  bool known = false;
  for (int m = 0; m < 4; ++m)
    if (mode == names[m]) o.mode = ReconstructionMode(m + 1), known = true;
  if (!a.ok() || !known || o.users < 1 || o.users > 8 || !(o.rate_hz > 0 && o.rate_hz <= 240)) {
    std::fprintf(stderr, "tp-client: %s\n", a.ok() ? "--users 1..8, --rate (0, 240], --mode I..IV" : a.error().c_str());
    return 2;
  }
  wire::install_stop_signals();
  AvatarClient client(o);
  Status ok = client.join();
  if (!ok.ok()) {
    std::fprintf(stderr, "tp-client: %s\n", ok.message().c_str());
    return 1;
  }
  std::printf("PARTY %s\n", client.member()->party_id().c_str());
  std::fflush(stdout);
  std::atomic<bool> stop{false};
  {
    wire::StopOnSignal on_signal(stop);
    client.run(a.number("duration", 0), stop);
  }
  if (a.has("summary")) {
    std::ofstream f(a.get("summary"));
    f << client.summary_json() << "\n";
    if (!f) {
      std::fprintf(stderr, "tp-client: cannot write %s\n", a.get("summary").c_str());
      return 1;
    }
  }
  // The newest avatar of each site: PLY, and a PNG rendering seen from 2.5 m in front.
  if (a.has("dump")) {
    for (const auto& [site, avatar] : client.newest_avatars()) {
      const std::string base = a.get("dump") + "/" + o.name + "-" + site;
      TriMesh mesh;
      mesh.positions = avatar.positions;
      mesh.triangles = avatar.triangles;
      Status s = save_ply(base + ".ply", mesh);
      const glm::mat4 view = glm::lookAt(glm::vec3(0, -2.5f, 1.3f), glm::vec3(0, 0, 1.f), glm::vec3(0, 0, 1));
      const glm::mat4 proj = glm::perspective(glm::radians(50.f), 4.f / 3.f, 0.05f, 20.f);
      if (s.ok()) s = write_avatar_render(avatar, view, proj, 640, 480, base + ".png");
      if (!s.ok()) std::fprintf(stderr, "tp-client: %s\n", s.message().c_str());
    }
  }
  for (const RemoteStreamSummary& s : client.summary())
    std::printf("site %s: %llu frames, %.2f MB, RTT p50 %.1f ms p95 %.1f ms\n", s.site_party_id.c_str(), (unsigned long long)s.frames,
                double(s.bytes_total) / 1e6, s.rtt_p50_ms, s.rtt_p95_ms);
  return 0;
}
