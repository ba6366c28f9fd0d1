// tp-scene-server: the global scene server. Hosts sessions over tp.v1.Scene; optionally creates
// one at start-up (for scripted sessions) and prints its id.
//   tp-scene-server [--listen 127.0.0.1:0] [--session NAME --secret SECRET] [--duration S]
// Prints "LISTENING host:port" (and "SESSION id") on stdout once serving.
#include <cstdio>

#include "cli.h"
#include "scene_service.h"
#include "tp/core/log.h"
#include "wire/serve.h"

int main(int argc, char** argv) {
  using namespace tp;
  cli::Args a(argc, argv, 1, {});
  if (!a.check_known({"listen", "session", "secret", "duration"}) || !a.ok()) {
    std::fprintf(stderr, "tp-scene-server: %s\nusage: tp-scene-server [--listen ADDR] [--session NAME --secret SECRET] [--duration S]\n",
                 a.error().c_str());
    return 2;
  }
  if (a.has("session") != a.has("secret")) {
    std::fprintf(stderr, "tp-scene-server: --session and --secret go together\n");
    return 2;
  }
  wire::install_stop_signals();
  SceneService service;
  auto server = wire::start_server(a.get("listen", "127.0.0.1:0"), {&service});
  if (!server) {
    std::fprintf(stderr, "tp-scene-server: %s\n", server.error().c_str());
    return 1;
  }
  std::printf("LISTENING %s\n", server->address.c_str());
  if (a.has("session")) {
    v1::CreateSessionRequest req;
    req.set_name(a.get("session"));
    req.set_join_secret(a.get("secret"));
    v1::CreateSessionResponse resp;
    grpc::ServerContext ctx;
    grpc::Status st = service.CreateSession(&ctx, &req, &resp);
    if (!st.ok()) {
      std::fprintf(stderr, "tp-scene-server: %s\n", st.error_message().c_str());
      return 2;
    }
    std::printf("SESSION %s\n", resp.session_id().c_str());
  }
  std::fflush(stdout);
  log_line("scene", "serving on %s", server->address.c_str());
  wire::wait_for_stop(std::chrono::milliseconds(int64_t(a.number("duration", 0) * 1000)));
  log_line("scene", "stopping");
  service.shutdown();
  server->server->Shutdown(std::chrono::system_clock::now() + std::chrono::seconds(2));
  return 0;
}
