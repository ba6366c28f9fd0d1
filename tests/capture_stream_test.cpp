// The capture link over gRPC on loopback: a capture process streams frames to the site
// server's CaptureIngest service; malformed streams get INVALID_ARGUMENT and the server
// keeps serving.
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>

#include <thread>

#include "capture_ingest.h"
#include "capture_stream_client.h"
#include "site_server.h"
#include "tp/capture/synth.h"
#include "tp/v1/capture.grpc.pb.h"

namespace tp {
namespace {

class CaptureStream : public ::testing::Test {
 protected:
  void SetUp() override {
    grpc::ServerBuilder b;
    b.AddListeningPort("127.0.0.1:0", grpc::InsecureServerCredentials(), &port_);
    b.SetMaxReceiveMessageSize(wire::kMaxMessageBytes);
    b.RegisterService(&service_);
    server_ = b.BuildAndStart();
    ASSERT_TRUE(server_);
    ASSERT_GT(port_, 0);
    target_ = "127.0.0.1:" + std::to_string(port_);
  }
  void TearDown() override { server_->Shutdown(std::chrono::system_clock::now() + std::chrono::seconds(2)); }

  // Sends raw messages and returns the final status.
  grpc::Status send_raw(const std::vector<v1::CaptureMessage>& msgs) {
    auto channel = grpc::CreateChannel(target_, grpc::InsecureChannelCredentials());
    auto stub = v1::CaptureIngest::NewStub(channel);
    grpc::ClientContext ctx;
    ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(20));
    v1::CaptureSummary summary;
    auto w = stub->StreamCapture(&ctx, &summary);
    for (const auto& m : msgs)
      if (!w->Write(m)) break;
    w->WritesDone();
    return w->Finish();
  }

  // A two-sensor rig's hello, sensor 0 of frame 1 (a0), and both sensors of frame 2 (b0, b1).
  struct TwoSensorMessages {
    v1::CaptureMessage hello, a0, b0, b1;
  };
  static bool make_two_sensor_messages(TwoSensorMessages& m) {
    SynthOptions o;
    o.frames = 1;
    o.rig.sensors = 2;
    auto src = SynthSource::create(o);
    if (!src.ok()) return false;
    CaptureFrame f;
    if (!(*src)->render(0, f).ok()) return false;
    wire::to_proto((*src)->rig(), m.hello.mutable_hello()->mutable_rig());
    return wire::encode_sensor_frame(f.sensors[0], 1, 0, {}, m.a0.mutable_sensor_frame()).ok() &&
           wire::encode_sensor_frame(f.sensors[0], 2, 0, {}, m.b0.mutable_sensor_frame()).ok() &&
           wire::encode_sensor_frame(f.sensors[1], 2, 1, {}, m.b1.mutable_sensor_frame()).ok();
  }

  CaptureIngestService service_;
  std::unique_ptr<grpc::Server> server_;
  int port_ = 0;
  std::string target_;
};

TEST_F(CaptureStream, FramesArriveIntact) {
  SynthOptions o;
  o.frames = 3;
  o.rig.sensors = 2;
  auto src = SynthSource::create(o);
  ASSERT_TRUE(src.ok());
  CaptureStreamOptions so;
  so.encoding.color = v1::COLOR_RAW_RGB8;
  auto summary = stream_capture(target_, **src, so);
  ASSERT_TRUE(summary.ok()) << summary.error();
  EXPECT_EQ(summary->frames_received(), 3u);
  EXPECT_GT(summary->bytes_received(), 3u * 2 * 1280 * 720 * 3);
  SensorRig rig;
  auto newest = service_.wait_newer(1, std::chrono::milliseconds(100), &rig);
  ASSERT_TRUE(newest);
  EXPECT_EQ(newest->index, 2u);
  ASSERT_EQ(rig.sensors.size(), 2u);
  EXPECT_FLOAT_EQ(rig.sensors[1].depth.fx, (*src)->rig().sensors[1].depth.fx);
  CaptureFrame expect;
  ASSERT_TRUE((*src)->render(2, expect).ok());
  for (size_t s = 0; s < 2; ++s) {
    EXPECT_EQ(newest->sensors[s].depth.data, expect.sensors[s].depth.data);
    EXPECT_EQ(newest->sensors[s].color.data, expect.sensors[s].color.data);
    EXPECT_EQ(newest->sensors[s].timestamp_us, expect.sensors[s].timestamp_us);
  }
  EXPECT_FALSE(service_.wait_newer(2, std::chrono::milliseconds(20)));
}

TEST_F(CaptureStream, MalformedStreamsAreRejectedAndTheServerKeepsServing) {
  SynthOptions o;
  o.frames = 1;
  o.rig.sensors = 1;
  auto src = SynthSource::create(o);
  ASSERT_TRUE(src.ok());
  CaptureFrame f;
  ASSERT_TRUE(*(*src)->next(f));
  v1::CaptureMessage hello;
  hello.mutable_hello()->set_site("test");
  wire::to_proto((*src)->rig(), hello.mutable_hello()->mutable_rig());
  v1::CaptureMessage good;
  ASSERT_TRUE(wire::encode_sensor_frame(f.sensors[0], 5, 0, {}, good.mutable_sensor_frame()).ok());

  auto expect_invalid = [&](std::vector<v1::CaptureMessage> msgs, const std::string& text) {
    grpc::Status st = send_raw(msgs);
    EXPECT_EQ(st.error_code(), grpc::StatusCode::INVALID_ARGUMENT) << text;
    EXPECT_NE(st.error_message().find(text), std::string::npos) << st.error_message();
  };
  expect_invalid({good}, "first message must be CaptureHello");
  expect_invalid({}, "empty capture stream");
  v1::CaptureMessage bad_rig = hello;
  bad_rig.mutable_hello()->mutable_rig()->mutable_sensors(0)->mutable_volume_from_depth()->set_m(5, NAN);
  expect_invalid({bad_rig}, "non-finite");
  bad_rig = hello;
  bad_rig.mutable_hello()->mutable_rig()->mutable_sensors(0)->mutable_color_from_depth()->clear_m();
  expect_invalid({bad_rig}, "16 values");
  v1::CaptureMessage m = good;
  m.mutable_sensor_frame()->set_sensor(7);
  expect_invalid({hello, m}, "out of range");
  m = good;
  m.mutable_sensor_frame()->mutable_depth()->set_width(320);
  expect_invalid({hello, m}, "depth is 320x576");
  m = good;
  std::string* data = m.mutable_sensor_frame()->mutable_depth()->mutable_data();
  data->resize(data->size() / 2);
  expect_invalid({hello, m}, "zstd");
  m = good;
  m.mutable_sensor_frame()->mutable_color()->mutable_data()->resize(100);
  expect_invalid({hello, m}, "JPEG");
  m = good;
  m.mutable_sensor_frame()->mutable_depth()->set_encoding(v1::DepthEncoding(42));
  expect_invalid({hello, m}, "unknown depth encoding");
  expect_invalid({hello, hello}, "twice");
  EXPECT_EQ(service_.stats().rejected_streams, 10u);
  EXPECT_FALSE(service_.wait_newer(0, std::chrono::milliseconds(10)));
  // And a good stream still goes through.
  EXPECT_TRUE(send_raw({hello, good}).ok());
  auto newest = service_.wait_newer(0, std::chrono::milliseconds(1000));
  ASSERT_TRUE(newest);
  EXPECT_EQ(newest->index, 5u);
}

TEST_F(CaptureStream, ADisconnectingCaptureProcessFreesTheInput) {
  TwoSensorMessages m;
  ASSERT_TRUE(make_two_sensor_messages(m));
  const v1::CaptureMessage &hello = m.hello, &a0 = m.a0, &b0 = m.b0, &b1 = m.b1;
  {
    // Half a frame, then the process goes away without finishing its stream.
    auto channel = grpc::CreateChannel(target_, grpc::InsecureChannelCredentials());
    auto stub = v1::CaptureIngest::NewStub(channel);
    grpc::ClientContext ctx;
    v1::CaptureSummary summary;
    auto w = stub->StreamCapture(&ctx, &summary);
    ASSERT_TRUE(w->Write(hello));
    ASSERT_TRUE(w->Write(a0));
    ctx.TryCancel();
    EXPECT_FALSE(w->Finish().ok());
  }
  // The server notices, publishes nothing incomplete, and takes the next capture process.
  grpc::Status st;
  for (int attempt = 0; attempt < 50; ++attempt) {  // the cancelled stream may take a moment to end
    st = send_raw({hello, b0, b1});
    if (st.error_code() != grpc::StatusCode::FAILED_PRECONDITION) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  EXPECT_TRUE(st.ok()) << st.error_message();
  auto newest = service_.wait_newer(0, std::chrono::milliseconds(500));
  ASSERT_TRUE(newest);
  EXPECT_EQ(newest->index, 2u);
  EXPECT_EQ(service_.stats().frames, 1u);
}

TEST_F(CaptureStream, IncompleteFramesAreReplacedNotQueued) {
  TwoSensorMessages m;
  ASSERT_TRUE(make_two_sensor_messages(m));
  const v1::CaptureMessage &hello = m.hello, &a0 = m.a0, &b0 = m.b0, &b1 = m.b1;
  // Frame 1 never completes; frame 2 does; a late piece of frame 1 is ignored.
  EXPECT_TRUE(send_raw({hello, a0, b0, b1, a0}).ok());
  EXPECT_EQ(service_.stats().frames, 1u);
  EXPECT_EQ(service_.stats().frames_dropped, 1u);
  auto newest = service_.wait_newer(0, std::chrono::milliseconds(100));
  ASSERT_TRUE(newest);
  EXPECT_EQ(newest->index, 2u);
}

// A published frame is decoded into again only once no pipeline holds it.
TEST(FrameRecycler, HandsBackOnlyFramesNobodyElseHolds) {
  FrameRecycler r(2);
  std::shared_ptr<CaptureFrame> a = r.take();
  a->index = 7;
  r.keep(a);
  std::shared_ptr<const CaptureFrame> held = a;  // a pipeline still reads it
  a.reset();
  std::shared_ptr<CaptureFrame> b = r.take();
  EXPECT_NE(b.get(), held.get());
  const CaptureFrame* first = held.get();
  held.reset();
  std::shared_ptr<CaptureFrame> c = r.take();
  EXPECT_EQ(c.get(), first);
  EXPECT_EQ(c->index, 7u);
  // At most `capacity` kept: the oldest is let go.
  r.keep(b), r.keep(c), r.keep(std::make_shared<CaptureFrame>());
  b.reset(), c.reset();
  const CaptureFrame* third = nullptr;
  std::shared_ptr<CaptureFrame> d = r.take(), e = r.take();
  third = e.get();
  std::shared_ptr<CaptureFrame> g = r.take();
  EXPECT_EQ(d.get(), first);  // (b went first; c and the third remain, oldest first)
  EXPECT_NE(third, first);
  EXPECT_TRUE(g && g.get() != d.get() && g.get() != e.get());  // none kept: a new one
}

// play_source publishes every frame of a source in order, into recycled frames.
TEST(FrameRecycler, PlaySourcePublishesEveryFrame) {
  SynthOptions o;
  o.frames = 3;
  o.rig.sensors = 1;
  auto src = SynthSource::create(o);
  ASSERT_TRUE(src.ok()) << src.error();
  CaptureFeed feed;
  std::atomic<bool> stop{false};
  ASSERT_TRUE(play_source(**src, feed, stop).ok());
  uint64_t published = 0;
  std::shared_ptr<const CaptureFrame> last = feed.newest(&published);
  EXPECT_EQ(published, 3u);
  ASSERT_TRUE(last);
  EXPECT_EQ(last->sensors.size(), 1u);
}

}  // namespace
}  // namespace tp
