// tp-site-server: one site of a session. Takes the site's capture, joins the session as a
// site, and serves the Avatar stream to every client with the reconstruction pipeline and
// codec embedded.
//   tp-site-server --scene ADDR --session ID --secret S [--name NAME] [--listen 127.0.0.1:0]
//                  [--capture synth|recording:DIR|ingest] [--sensors 4] [--synth-frames 8]
//                  [--cache-frames 90] [--place X,Y,Z,YAW_DEG] [--rate 60] [--slots N] [--duration S]
// synth renders --synth-frames frames at start and replays them at 30 Hz; a recording of up to
// --cache-frames frames is decoded once and replayed, a longer one decoded as it plays; ingest
// takes frames from a capture process (tp-capture stream) on the CaptureIngest service.
// Prints "LISTENING host:port" once listening (Avatar and CaptureIngest) and "PARTY id" once
// joined and serving.
#include <cmath>
#include <cstdio>
#include <glm/gtc/matrix_transform.hpp>
#include <sstream>
#include <thread>

#include "capture_ingest.h"
#include "cli.h"
#include "site_server.h"
#include "tp/capture/recording.h"
#include "tp/capture/synth.h"
#include "tp/core/log.h"
#include "tp/core/memory.h"
#include "wire/capture_wire.h"
#include "wire/serve.h"

using namespace tp;

namespace {

bool parse_place(const std::string& s, glm::mat4& out) {
  float v[4] = {0, 0, 0, 0};
  std::stringstream ss(s);
  std::string item;
  int n = 0;
  while (std::getline(ss, item, ',') && n < 4) {
    try {
      v[n++] = std::stof(item);
    } catch (...) {
      return false;
    }
  }
  if (n < 3) return false;
  for (float x : v)
    if (!std::isfinite(x)) return false;
  out = glm::rotate(glm::translate(glm::mat4(1.f), glm::vec3(v[0], v[1], v[2])), glm::radians(v[3]), glm::vec3(0, 0, 1));
  return true;
}

}  // namespace

int main(int argc, char** argv) {
  tune_allocator_for_frames();
  cli::Args a(argc, argv, 1, {});
  if (!a.check_known({"scene", "session", "secret", "name", "listen", "capture", "sensors", "synth-frames", "cache-frames", "place", "rate",
                      "slots", "nice", "duration"}) ||
      !a.ok() || !a.has("scene") || !a.has("session") || !a.has("secret")) {
    std::fprintf(stderr,
                 "tp-site-server: %s\nusage: tp-site-server --scene ADDR --session ID --secret S [--name NAME] [--listen ADDR]\n"
                 "       [--capture synth|recording:DIR|ingest] [--sensors 4] [--place X,Y,Z,YAW_DEG] [--rate 60] [--slots N] [--nice 10] [--duration S]\n",
                 a.ok() ? "--scene, --session and --secret are required" : a.error().c_str());
    return 2;
  }
  const double rate_hz = a.number("rate", 60);
  const int slots = int(a.integer("slots", 0)), nice = int(a.integer("nice", AvatarServiceOptions().compute_nice));
  if (!a.ok() || nice < 0 || nice > 19 || !(rate_hz > 0) || slots < 0) {
    std::fprintf(stderr, "tp-site-server: %s\n", a.ok() ? "--nice must be 0-19, --rate positive, --slots >= 0" : a.error().c_str());
    return 2;
  }
  glm::mat4 place(1.f);
  if (a.has("place") && !parse_place(a.get("place"), place)) {
    std::fprintf(stderr, "tp-site-server: --place wants X,Y,Z[,YAW_DEG]\n");
    return 2;
  }
  const std::string capture = a.get("capture", "synth");
  const std::string name = a.get("name", "site");
  wire::install_stop_signals();

  // The capture source.
  CaptureFeed feed;
  std::unique_ptr<CaptureSource> source;
  CaptureIngestService ingest;
  SensorRig rig;
  // Short captures are decoded (or rendered) once and replayed from memory at 30 Hz.
  std::vector<std::shared_ptr<const CaptureFrame>> cached;
  double cached_rate = 30.0;
  if (capture == "synth") {
    SynthOptions o;
    o.rig.sensors = int(a.integer("sensors", 4));
    const int64_t n = a.integer("synth-frames", 8);
    o.frames = n;
    auto s = SynthSource::create(o);
    if (!s || n < 1 || n > 300) {
      std::fprintf(stderr, "tp-site-server: %s\n", s ? "--synth-frames must be 1..300" : s.error().c_str());
      return 2;
    }
    rig = (*s)->rig();
    cached_rate = (*s)->frame_rate_hz();
    cli::Progress progress("rendering the synthetic capture", n);
    for (int64_t i = 0; i < n; ++i) {
      auto f = std::make_shared<CaptureFrame>();
      auto r = (*s)->next(*f);
      if (!r || !*r) break;
      cached.push_back(std::move(f));
      progress.update(i + 1);
    }
    progress.finish();
  } else if (capture.rfind("recording:", 0) == 0) {
    auto r = RecordingReader::open(capture.substr(10));
    if (!r) {
      std::fprintf(stderr, "tp-site-server: %s\n", r.error().c_str());
      return 2;
    }
    rig = (*r)->rig();
    cached_rate = (*r)->frame_rate_hz();
    if ((*r)->frame_count() <= a.integer("cache-frames", 90)) {
      for (int64_t i = 0; i < (*r)->frame_count(); ++i) {
        auto f = (*r)->read(i);
        if (!f) {
          std::fprintf(stderr, "tp-site-server: %s\n", f.error().c_str());
          return 2;
        }
        cached.push_back(std::make_shared<CaptureFrame>(std::move(*f)));
      }
    } else {
      PlaybackOptions po;
      po.loop = true;
      source = std::make_unique<PlaybackSource>(std::move(*r), po);
    }
  } else if (capture != "ingest") {
    std::fprintf(stderr, "tp-site-server: --capture must be synth, recording:DIR or ingest\n");
    return 2;
  }
  std::thread capture_thread;
  std::atomic<bool> stop{false};
  if (!cached.empty()) {
    capture_thread = std::thread([&] { loop_frames(cached, cached_rate, feed, stop); });
  } else if (source) {
    capture_thread = std::thread([&] {
      const Status st = play_source(*source, feed, stop);
      if (!st.ok()) log_line("site", "capture: %s", st.message().c_str());
    });
  } else {
    // Ingest: wait for a capture process to send its rig, then forward its frames.
    log_line("site", "waiting for a capture process on the CaptureIngest service");
  }

  // One server for Avatar and, for capture processes, CaptureIngest. The Avatar service needs
  // the site's party id, known after joining, and joining needs the endpoint: until then the
  // forwarder answers UNAVAILABLE.
  std::unique_ptr<AvatarService> avatar;
  std::unique_ptr<SessionMember> member;
  std::atomic<AvatarService*> avatar_ptr{nullptr};
  struct Forward final : public v1::Avatar::Service {
    std::atomic<AvatarService*>* target = nullptr;
    grpc::Status Stream(grpc::ServerContext* c, grpc::ServerReaderWriter<v1::AvatarServerMessage, v1::AvatarClientMessage>* s) override {
      AvatarService* t = target->load();
      if (!t) return grpc::Status(grpc::StatusCode::UNAVAILABLE, "site server starting");
      return t->Stream(c, s);
    }
  } forward;
  forward.target = &avatar_ptr;
  auto server = wire::start_server(a.get("listen", "127.0.0.1:0"), {&ingest, &forward});
  if (!server) {
    std::fprintf(stderr, "tp-site-server: %s\n", server.error().c_str());
    return 1;
  }
  std::printf("LISTENING %s\n", server->address.c_str());
  std::fflush(stdout);
  if (capture == "ingest") {
    while (!wire::stop_requested()) {
      auto f = ingest.wait_newer(0, std::chrono::milliseconds(500), &rig);
      if (f) {
        feed.publish(f);
        break;
      }
    }
    capture_thread = std::thread([&] {
      uint64_t index = 0;
      while (!stop) {
        auto f = ingest.wait_newer(index, std::chrono::milliseconds(200));
        if (f) {
          index = f->index;
          feed.publish(f);
        }
      }
    });
  }
  if (wire::stop_requested()) return 0;
  auto cal = std::make_shared<CalibrationSet>(build_calibration(rig));
  feed.wait_first(std::chrono::seconds(30));

  // Join the session as a site, then serve avatars.
  AvatarServiceOptions ao;
  ao.session_id = a.get("session");
  ao.secret = a.get("secret");
  ao.rate_hz = rate_hz;
  ao.compute_slots = slots;
  ao.compute_nice = nice;

  SessionMember::Options mo;
  mo.scene_address = a.get("scene");
  mo.session_id = ao.session_id;
  mo.secret = ao.secret;
  mo.party.set_kind(v1::PARTY_SITE);
  mo.party.set_name(name);
  mo.party.mutable_site()->set_avatar_endpoint(server->address);
  wire::to_proto(rig.volume, mo.party.mutable_site()->mutable_capture_volume());
  wire::to_proto(place, mo.party.mutable_site()->mutable_scene_from_volume());
  avatar = std::make_unique<AvatarService>(rig, cal, feed, ao);
  avatar_ptr = avatar.get();
  auto joined = SessionMember::join(mo);
  if (!joined) {
    std::fprintf(stderr, "tp-site-server: %s\n", joined.error().c_str());
    return 1;
  }
  member = std::move(*joined);
  avatar->attach(member.get(), member->party_id());
  std::printf("PARTY %s\n", member->party_id().c_str());
  std::fflush(stdout);
  log_line("site", "%s: party %s serving avatars on %s (capture: %s, %zu sensors)", name.c_str(), member->party_id().c_str(),
           server->address.c_str(), capture.c_str(), rig.sensors.size());

  // Statistics once a second until stopped (signal, --duration, or the session closing).
  const double duration = a.number("duration", 0);
  const auto start = std::chrono::steady_clock::now();
  while (!wire::stop_requested() && !member->session_closed()) {
    wire::wait_for_stop(std::chrono::milliseconds(1000));
    if (duration > 0 && std::chrono::steady_clock::now() - start > std::chrono::duration<double>(duration)) break;
    v1::StatsReport r;
    r.set_report_wall_us(std::chrono::duration_cast<std::chrono::microseconds>(std::chrono::system_clock::now().time_since_epoch()).count());
    for (const AvatarStreamStats& s : avatar->stats()) {
      v1::StreamStats* st = r.add_streams();
      st->set_peer_party_id(s.client_party_id);
      st->set_kind(v1::STREAM_AVATAR);
      st->set_direction(v1::DIRECTION_SENT);
      st->set_bytes_geometry(s.bytes_geometry);
      st->set_bytes_texture(s.bytes_texture);
      st->set_bytes_total(s.bytes_total);
      st->set_frames(s.frames);
      st->set_frames_dropped(s.frames_dropped);
      st->set_geometry_lod(s.geometry_lod);
      st->set_triangles(s.triangles);
      st->set_reconstruction_ms(s.reconstruction_ms);
    }
    Status ok = member->report(r);
    if (!ok.ok()) log_line("site", "%s", ok.message().c_str());
  }
  log_line("site", "%s: stopping", name.c_str());
  stop = true;
  avatar->stop();
  member->leave();
  server->server->Shutdown(std::chrono::system_clock::now() + std::chrono::seconds(2));
  if (capture_thread.joinable()) capture_thread.join();
  return 0;
}
