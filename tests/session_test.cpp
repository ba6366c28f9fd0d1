// The whole session over loopback, as separate processes: a scene server, two site servers
// and three clients (one user, a group of two, a group of three) plus a monitor; then killed
// and restarted parties; then bad input over the network. Ports are picked by the OS.
#include <gtest/gtest.h>
#include <signal.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <functional>
#include <limits>
#include <nlohmann/json.hpp>
#include <thread>

#include "session_member.h"
#include "subprocess.h"
#include "test_util.h"
#include "tp/v1/avatar.grpc.pb.h"
#include "wire/serve.h"

namespace tp {
namespace {

using nlohmann::json;
using namespace std::chrono_literals;

constexpr const char* kSecret = "pw";

struct Session {
  test::TempDir dir;
  // On a failure, the tail of every process's log (the directory is removed afterwards).
  ~Session() {
    if (!::testing::Test::HasFailure()) return;
    for (const auto& e : std::filesystem::directory_iterator(dir.path())) {
      if (e.path().extension() != ".log") continue;
      std::ifstream f(e.path());
      std::string all((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
      std::printf("---- %s (last 3000 bytes)\n%s\n", e.path().filename().c_str(), all.substr(all.size() > 3000 ? all.size() - 3000 : 0).c_str());
    }
  }
  std::unique_ptr<Subprocess> scene;
  std::string address, session;
  std::vector<std::unique_ptr<Subprocess>> sites;
  std::vector<std::string> site_party;

  void start_scene() {
    auto p = Subprocess::start({TP_SCENE_SERVER_BIN, "--session", "test", "--secret", kSecret}, dir.file("scene.log"));
    ASSERT_TRUE(p.ok()) << p.error();
    scene = std::move(*p);
    auto a = scene->wait_for_line("LISTENING", 20s);
    auto s = scene->wait_for_line("SESSION", 20s);
    ASSERT_TRUE(a.ok() && s.ok());
    address = *a;
    session = *s;
  }
  // A site with a 2-frame synthetic capture replayed at 30 Hz (or another capture source);
  // `before_party` runs once the site listens (an ingest site waits for its capture there).
  void start_site(const std::string& name, const std::string& place, const std::string& capture = "synth",
                  const std::function<void(const std::string&)>& before_party = {}) {
    auto p = Subprocess::start({TP_SITE_SERVER_BIN, "--scene", address, "--session", session, "--secret", kSecret, "--name", name,
                                "--capture", capture, "--synth-frames", "2", "--place", place, "--rate", "30"},
                               dir.file("site-" + name + ".log"));
    ASSERT_TRUE(p.ok()) << p.error();
    sites.push_back(std::move(*p));
    auto listening = sites.back()->wait_for_line("LISTENING", 60s);
    ASSERT_TRUE(listening.ok()) << listening.error();
    if (before_party) before_party(*listening);
    auto party = sites.back()->wait_for_line("PARTY", 120s);
    ASSERT_TRUE(party.ok()) << party.error();
    site_party.push_back(*party);
  }
  std::unique_ptr<Subprocess> client(const std::string& name, int users, const std::string& own_site, double duration) {
    std::vector<std::string> args = {TP_CLIENT_BIN, "--scene", address, "--session", session, "--secret", kSecret, "--name", name,
                                     "--users", std::to_string(users), "--rate", "30", "--duration", std::to_string(duration),
                                     "--summary", dir.file(name + ".json")};
    if (!own_site.empty()) args.insert(args.end(), {"--site", own_site});
    auto p = Subprocess::start(args, dir.file(name + ".log"));
    EXPECT_TRUE(p.ok()) << p.error();
    return p.ok() ? std::move(*p) : nullptr;
  }
  json summary(const std::string& name) const {
    std::ifstream f(dir.file(name + ".json"));
    json j;
    if (f) f >> j;
    return j;
  }
  uint32_t party_count() const {
    auto stub = v1::Scene::NewStub(wire::make_channel(address));
    grpc::ClientContext ctx;
    ctx.set_deadline(std::chrono::system_clock::now() + 5s);
    v1::ListSessionsResponse r;
    if (!stub->ListSessions(&ctx, {}, &r).ok() || r.sessions_size() == 0) return 0;
    return r.sessions(0).party_count();
  }
};

const json* stream_from(const json& summary, const std::string& site) {
  for (const json& s : summary["streams"])
    if (s["site"] == site) return &s;
  return nullptr;
}

TEST(Session, TwoSitesThreeClientsOverLoopback) {
  Session s;
  ASSERT_NO_FATAL_FAILURE(s.start_scene());
  ASSERT_NO_FATAL_FAILURE(s.start_site("A", "-0.8,0,0"));
  ASSERT_NO_FATAL_FAILURE(s.start_site("B", "0.8,0,0,180"));
  auto monitor = Subprocess::start({TP_MONITOR_BIN, "--scene", s.address, "--session", s.session, "--secret", kSecret, "--plain",
                                    "--jsonl", s.dir.file("monitor.jsonl"), "--duration", "30"},
                                   s.dir.file("monitor.log"));
  ASSERT_TRUE(monitor.ok());
  auto single = s.client("single", 1, s.site_party[0], 8);
  auto pair = s.client("pair", 2, s.site_party[1], 8);
  auto trio = s.client("trio", 3, "", 8);
  ASSERT_TRUE(single && pair && trio);
  EXPECT_EQ(single->wait(60s), 0) << single->output();
  EXPECT_EQ(pair->wait(60s), 0);
  EXPECT_EQ(trio->wait(60s), 0);
  std::this_thread::sleep_for(1500ms);  // the monitor receives the clients' last reports
  (*monitor)->stop();

  const json js = s.summary("single"), jp = s.summary("pair"), jt = s.summary("trio");
  ASSERT_FALSE(js.is_null() || jp.is_null() || jt.is_null());
  // Every client receives every other site's avatar, and not its own site's.
  EXPECT_EQ(js["streams"].size(), 1u);
  EXPECT_EQ(jp["streams"].size(), 1u);
  ASSERT_NE(stream_from(js, s.site_party[1]), nullptr);
  ASSERT_NE(stream_from(jp, s.site_party[0]), nullptr);
  // Groups get one merged avatar per remote site: one stream per site, not per user.
  EXPECT_EQ(jt["streams"].size(), 2u);
  ASSERT_NE(stream_from(jt, s.site_party[0]), nullptr);
  ASSERT_NE(stream_from(jt, s.site_party[1]), nullptr);
  for (const json* j : {&js, &jp, &jt})
    for (const json& st : (*j)["streams"]) {
      EXPECT_GT(st["frames"].get<uint64_t>(), 10u) << (*j)["name"] << " from " << st["site"];
      EXPECT_EQ(st["echo_errors"].get<uint64_t>(), 0u) << "feedback ids round-trip";
      EXPECT_EQ(st["decode_errors"].get<uint64_t>(), 0u);
    }
  // Roster and scene updates in the same order everywhere: the same sequence number is the
  // same change for every client, and each client's sequence numbers follow each other.
  std::map<uint64_t, int> kinds;
  for (const json* j : {&js, &jp, &jt}) {
    uint64_t prev = 0;
    bool first = true;
    for (const json& u : (*j)["updates"]) {
      const uint64_t seq = u[0].get<uint64_t>();
      const int kind = u[1].get<int>();
      if (!first) {
        EXPECT_EQ(seq, prev + 1) << (*j)["name"];
      }
      first = false;
      prev = seq;
      if (kind == int(v1::SceneUpdate::kSnapshot)) continue;
      auto [it, inserted] = kinds.emplace(seq, kind);
      if (!inserted) {
        EXPECT_EQ(it->second, kind) << "update " << seq;
      }
    }
  }
  // The monitor's byte counts agree with what the clients counted.
  std::map<std::string, uint64_t> monitored;  // party/peer -> last bytes_total received
  std::ifstream mon(s.dir.file("monitor.jsonl"));
  std::string line;
  while (std::getline(mon, line)) {
    const json r = json::parse(line);
    if (r["direction"] == "received") monitored[r["party"].get<std::string>() + "/" + r["peer"].get<std::string>()] = r["bytes_total"];
  }
  for (const json* j : {&js, &jp, &jt})
    for (const json& st : (*j)["streams"]) {
      const std::string key = (*j)["party_id"].get<std::string>() + "/" + st["site"].get<std::string>();
      ASSERT_TRUE(monitored.count(key)) << key;
      const double counted = st["bytes_total"].get<double>();
      EXPECT_NEAR(double(monitored[key]), counted, 0.05 * counted) << key;
    }
  for (auto& site : s.sites) EXPECT_TRUE(site->running()) << "site servers keep serving";
}

TEST(Session, KilledPartiesLeaveTheRosterAndClientsRejoin) {
  Session s;
  ASSERT_NO_FATAL_FAILURE(s.start_scene());
  ASSERT_NO_FATAL_FAILURE(s.start_site("A", "-0.8,0,0"));
  ASSERT_NO_FATAL_FAILURE(s.start_site("B", "0.8,0,0"));
  auto watcher = s.client("watcher", 1, "", 20);
  auto doomed = s.client("doomed", 1, "", 60);
  ASSERT_TRUE(watcher && doomed);
  ASSERT_TRUE(doomed->wait_for_line("PARTY", 30s).ok());
  ASSERT_TRUE(watcher->wait_for_line("PARTY", 30s).ok());
  std::this_thread::sleep_for(3s);
  EXPECT_EQ(s.party_count(), 4u);
  // A client dies mid-stream: the roster loses it, everyone else keeps running.
  doomed->signal(SIGKILL);
  bool gone = false;
  for (int i = 0; i < 100 && !gone; ++i, std::this_thread::sleep_for(100ms)) gone = s.party_count() == 3;
  EXPECT_TRUE(gone) << "killed client removed from the roster";
  for (auto& site : s.sites) EXPECT_TRUE(site->running());
  // It restarts and rejoins (a new party), and receives avatars again.
  auto again = s.client("again", 1, "", 5);
  ASSERT_TRUE(again);
  EXPECT_EQ(again->wait(60s), 0);
  const json ja = s.summary("again");
  ASSERT_EQ(ja["streams"].size(), 2u);
  for (const json& st : ja["streams"]) EXPECT_GT(st["frames"].get<uint64_t>(), 5u);
  // A site server dies: it leaves the roster; the watcher keeps receiving the other site.
  s.sites[1]->signal(SIGKILL);
  gone = false;
  for (int i = 0; i < 100 && !gone; ++i, std::this_thread::sleep_for(100ms)) gone = s.party_count() == 2;
  EXPECT_TRUE(gone) << "killed site removed from the roster";
  EXPECT_EQ(watcher->wait(60s), 0);
  const json jw = s.summary("watcher");
  const json* a = stream_from(jw, s.site_party[0]);
  ASSERT_NE(a, nullptr);
  EXPECT_GT((*a)["frames"].get<uint64_t>(), 100u) << "site A served the whole 20 s";
  EXPECT_TRUE(s.sites[0]->running());
}

// The other two capture sources of a site: a recording on disk, and a capture process
// streaming frames over gRPC (tp-capture stream into the site's CaptureIngest service).
TEST(Session, SitesTakeRecordingsAndStreamedCaptures) {
  Session s;
  const std::string rec = s.dir.file("recording");
  auto synth = Subprocess::start({TP_CAPTURE_BIN, "synth", "--sensors", "4", "--frames", "2", "--out", rec}, s.dir.file("synth.log"));
  ASSERT_TRUE(synth.ok());
  ASSERT_EQ((*synth)->wait(120s), 0);
  ASSERT_NO_FATAL_FAILURE(s.start_scene());
  ASSERT_NO_FATAL_FAILURE(s.start_site("recorded", "-0.8,0,0", "recording:" + rec));
  std::unique_ptr<Subprocess> streamer;
  ASSERT_NO_FATAL_FAILURE(s.start_site("streamed", "0.8,0,0", "ingest", [&](const std::string& addr) {
    auto p = Subprocess::start({TP_CAPTURE_BIN, "stream", "--to", addr, "--recording", rec, "--loop"}, s.dir.file("stream.log"));
    ASSERT_TRUE(p.ok()) << p.error();
    streamer = std::move(*p);
  }));
  auto viewer = s.client("viewer", 1, "", 6);
  ASSERT_TRUE(viewer);
  EXPECT_EQ(viewer->wait(60s), 0);
  const json j = s.summary("viewer");
  ASSERT_EQ(j["streams"].size(), 2u);
  for (const json& st : j["streams"]) {
    EXPECT_GT(st["frames"].get<uint64_t>(), 10u) << st["site"];
    EXPECT_GT(st["triangles"].get<uint32_t>(), 10000u) << st["site"];
  }
  EXPECT_TRUE(streamer->running()) << "the capture process keeps streaming";
}

// Bad input over the network gets gRPC error statuses; the servers keep serving.
TEST(Session, BadSiteServerFlagsExitWithUsage) {
  // Checked before anything starts: a clear message and status 2, no thread left running.
  test::TempDir dir;
  for (const std::vector<std::string>& extra : {std::vector<std::string>{"--nice", "30"}, {"--rate", "abc"}, {"--slots", "-1"},
                                                std::vector<std::string>{"--rate", "0"}}) {
    std::vector<std::string> args = {TP_SITE_SERVER_BIN, "--scene", "127.0.0.1:1", "--session", "s", "--secret", kSecret};
    args.insert(args.end(), extra.begin(), extra.end());
    auto p = Subprocess::start(args, dir.file("bad.log"));
    ASSERT_TRUE(p.ok()) << p.error();
    EXPECT_EQ((*p)->wait(std::chrono::seconds(20)), 2) << extra[0] << " " << extra[1];
  }
}

TEST(Session, BadInputGetsErrorStatusesAndServersKeepServing) {
  Session s;
  ASSERT_NO_FATAL_FAILURE(s.start_scene());
  ASSERT_NO_FATAL_FAILURE(s.start_site("A", "0,0,0"));
  auto scene = v1::Scene::NewStub(wire::make_channel(s.address));
  auto call_join = [&](const std::string& session, const std::string& secret, v1::Party party) {
    grpc::ClientContext ctx;
    ctx.set_deadline(std::chrono::system_clock::now() + 5s);
    v1::JoinRequest req;
    req.set_session_id(session);
    req.set_join_secret(secret);
    *req.mutable_party() = party;
    v1::JoinResponse resp;
    return scene->Join(&ctx, req, &resp).error_code();
  };
  v1::Party client;
  client.set_kind(v1::PARTY_CLIENT);
  client.mutable_client()->add_users()->set_user_id(0);
  EXPECT_EQ(call_join(s.session, "wrong", client), grpc::StatusCode::PERMISSION_DENIED);
  EXPECT_EQ(call_join("nope", kSecret, client), grpc::StatusCode::NOT_FOUND);
  v1::Party nobody;
  EXPECT_EQ(call_join(s.session, kSecret, nobody), grpc::StatusCode::INVALID_ARGUMENT);
  v1::Party crowd = client;
  for (int i = 0; i < 20; ++i) crowd.mutable_client()->add_users()->set_user_id(uint32_t(i + 1));
  EXPECT_EQ(call_join(s.session, kSecret, crowd), grpc::StatusCode::INVALID_ARGUMENT);
  v1::Party nan_site;
  nan_site.set_kind(v1::PARTY_SITE);
  nan_site.mutable_site()->set_avatar_endpoint("127.0.0.1:1");
  for (int i = 0; i < 16; ++i) nan_site.mutable_site()->mutable_scene_from_volume()->add_m(std::numeric_limits<float>::quiet_NaN());
  EXPECT_EQ(call_join(s.session, kSecret, nan_site), grpc::StatusCode::INVALID_ARGUMENT);
  {  // An Updates stream with a wrong token, and one with an unknown party.
    grpc::ClientContext ctx;
    auto st = scene->Updates(&ctx);
    v1::SceneClientMessage m;
    m.set_session_id(s.session);
    m.mutable_attach()->set_party_id(s.site_party[0]);
    m.mutable_attach()->set_join_token("forged");
    st->Write(m);
    st->WritesDone();
    v1::SceneUpdate u;
    while (st->Read(&u)) {
    }
    EXPECT_EQ(st->Finish().error_code(), grpc::StatusCode::PERMISSION_DENIED);
  }
  // A real client party, for the Avatar stream checks.
  SessionMember::Options mo;
  mo.scene_address = s.address;
  mo.session_id = s.session;
  mo.secret = kSecret;
  mo.party = client;
  auto member = SessionMember::join(mo);
  ASSERT_TRUE(member.ok()) << member.error();
  v1::SceneSnapshot snap;
  for (int i = 0; i < 50; ++i, std::this_thread::sleep_for(100ms)) {
    snap = (*member)->snapshot();
    if (snap.parties_size() >= 2) break;
  }
  std::string endpoint;
  for (const v1::Party& p : snap.parties())
    if (p.kind() == v1::PARTY_SITE) endpoint = p.site().avatar_endpoint();
  ASSERT_FALSE(endpoint.empty());
  // No client-side size limits: the server's own limit is what is tested.
  grpc::ChannelArguments unlimited;
  unlimited.SetMaxReceiveMessageSize(-1);
  unlimited.SetMaxSendMessageSize(-1);
  auto avatar = v1::Avatar::NewStub(grpc::CreateCustomChannel(endpoint, grpc::InsecureChannelCredentials(), unlimited));
  auto stream_status = [&](const std::vector<v1::AvatarClientMessage>& msgs, int* frames = nullptr) {
    grpc::ClientContext ctx;
    ctx.set_deadline(std::chrono::system_clock::now() + 20s);
    auto st = avatar->Stream(&ctx);
    for (const auto& m : msgs)
      if (!st->Write(m)) break;
    st->WritesDone();
    v1::AvatarServerMessage r;
    int n = 0;
    while (st->Read(&r)) n += r.kind_case() == v1::AvatarServerMessage::kFrame;
    if (frames) *frames = n;
    return st->Finish().error_code();
  };
  v1::AvatarClientMessage hello;
  hello.mutable_hello()->set_session_id(s.session);
  hello.mutable_hello()->set_client_party_id((*member)->party_id());
  hello.mutable_hello()->set_join_token((*member)->token());
  v1::AvatarClientMessage forged = hello;
  forged.mutable_hello()->set_join_token("forged");
  EXPECT_EQ(stream_status({forged}), grpc::StatusCode::PERMISSION_DENIED);
  v1::AvatarClientMessage unknown = hello;
  unknown.mutable_hello()->set_session_id("nope");
  EXPECT_EQ(stream_status({unknown}), grpc::StatusCode::NOT_FOUND);
  // Feedback: a valid one, then NaN matrices / no eyes / absurd viewport.
  v1::AvatarClientMessage fb;
  v1::Feedback* f = fb.mutable_feedback();
  f->set_sequence(1);
  f->set_mode(v1::MODE_IV);
  v1::EyeView* e = f->add_eyes();
  const float view[16] = {1, 0, 0, 0, 0, 0, -1, 0, 0, 1, 0, 0, 0, -1, -2.5f, 1};  // at y = -2.5 m looking along +y
  const float proj[16] = {1.f, 0, 0, 0, 0, 1.7f, 0, 0, 0, 0, -1.001f, -1, 0, 0, -0.1f, 0};
  for (float v : view) e->mutable_view()->add_m(v);
  for (float v : proj) e->mutable_projection()->add_m(v);
  e->set_viewport_width(1280);
  e->set_viewport_height(720);
  v1::AvatarClientMessage nan_fb = fb;
  nan_fb.mutable_feedback()->set_sequence(2);
  nan_fb.mutable_feedback()->mutable_eyes(0)->mutable_view()->set_m(3, std::numeric_limits<float>::quiet_NaN());
  EXPECT_EQ(stream_status({hello, fb, nan_fb}), grpc::StatusCode::INVALID_ARGUMENT);
  v1::AvatarClientMessage no_eyes = fb;
  no_eyes.mutable_feedback()->clear_eyes();
  EXPECT_EQ(stream_status({hello, no_eyes}), grpc::StatusCode::INVALID_ARGUMENT);
  v1::AvatarClientMessage huge_viewport = fb;
  huge_viewport.mutable_feedback()->mutable_eyes(0)->set_viewport_width(1u << 30);
  EXPECT_EQ(stream_status({hello, huge_viewport}), grpc::StatusCode::INVALID_ARGUMENT);
  v1::AvatarClientMessage replay = fb;  // sequence numbers must increase
  EXPECT_EQ(stream_status({hello, fb, replay}), grpc::StatusCode::INVALID_ARGUMENT);
  v1::AvatarClientMessage oversized = hello;
  oversized.mutable_hello()->set_join_token(std::string(65 << 20, 'x'));
  EXPECT_EQ(stream_status({oversized}), grpc::StatusCode::RESOURCE_EXHAUSTED);
  // And the site still serves a well-behaved stream.
  int frames = 0;
  std::vector<v1::AvatarClientMessage> good = {hello};
  for (int i = 1; i <= 5; ++i) {
    v1::AvatarClientMessage m = fb;
    m.mutable_feedback()->set_sequence(uint64_t(i));
    good.push_back(m);
  }
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + 20s);
  auto st = avatar->Stream(&ctx);
  for (const auto& m : good) ASSERT_TRUE(st->Write(m));
  v1::AvatarServerMessage r;
  while (frames == 0 && st->Read(&r)) frames += r.kind_case() == v1::AvatarServerMessage::kFrame;
  EXPECT_GE(frames, 1) << "a valid stream after all that still gets frames";
  ctx.TryCancel();
  EXPECT_TRUE(s.sites[0]->running());
  EXPECT_TRUE(s.scene->running());
}

}  // namespace
}  // namespace tp
