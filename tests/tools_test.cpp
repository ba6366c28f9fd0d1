// The command-line tools as separate processes: tp-capture synth, info, preview and stream
// (to a CaptureIngest server on a loopback port picked by the OS).
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>

#include <filesystem>

#include "capture_ingest.h"
#include "test_util.h"
#include "tp/capture/recording.h"
#include "wire/capture_wire.h"

namespace tp {
namespace {

const std::string kCapture = TP_CAPTURE_BIN;
const std::string kRecon = TP_RECON_BIN;
const std::string kCalib = TP_CALIB_BIN;

TEST(TpCapture, SynthInfoPreviewAndStream) {
  test::TempDir dir;
  std::string rec = dir.file("rec");
  auto r = test::run_command(kCapture + " synth --frames 2 --sensors 2 --out " + rec + " --preview " + dir.file("p.png"));
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("rendering 2/2"), std::string::npos) << r.output;
  EXPECT_TRUE(std::filesystem::file_size(dir.file("p.png")) > 10000);
  auto reader = RecordingReader::open(rec);
  ASSERT_TRUE(reader.ok()) << reader.error();
  EXPECT_EQ((*reader)->frame_count(), 2);

  r = test::run_command(kCapture + " info " + rec);
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("2 frames at 30.00 Hz, 2 sensors"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("640x576"), std::string::npos);

  r = test::run_command(kCapture + " preview " + rec + " --frame 1 --out " + dir.file("q.png"));
  ASSERT_EQ(r.exit_code, 0) << r.output;

  CaptureIngestService service;
  grpc::ServerBuilder b;
  int port = 0;
  b.AddListeningPort("127.0.0.1:0", grpc::InsecureServerCredentials(), &port);
  b.SetMaxReceiveMessageSize(wire::kMaxMessageBytes);
  b.RegisterService(&service);
  auto server = b.BuildAndStart();
  ASSERT_TRUE(server);
  r = test::run_command(kCapture + " stream --to 127.0.0.1:" + std::to_string(port) + " --recording " + rec);
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("2 frames accepted"), std::string::npos) << r.output;
  EXPECT_EQ(service.stats().frames, 2u);
  server->Shutdown();
}

TEST(TpReconAndCalib, ReconstructARecording) {
  test::TempDir dir;
  std::string rec = dir.file("rec");
  auto r = test::run_command(kCapture + " synth --frames 2 --out " + rec);
  ASSERT_EQ(r.exit_code, 0) << r.output;
  r = test::run_command(kCalib + " build " + rec + " --out " + dir.file("cal.tpcv"));
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("C_tsdf->c"), std::string::npos) << r.output;
  r = test::run_command(kCalib + " check " + dir.file("cal.tpcv") + " " + rec);
  ASSERT_EQ(r.exit_code, 0) << r.output;
  r = test::run_command(kRecon + " --recording " + rec + " --frames 2 --mode IV --out " + dir.file("out") + " --ply");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("22500/"), std::string::npos) << r.output;  // 30 x 30 x 25 bricks at l = 1
  EXPECT_TRUE(std::filesystem::file_size(dir.file("out/avatar_000000.png")) > 5000);
  EXPECT_TRUE(std::filesystem::file_size(dir.file("out/avatar_000001.ply")) > 100000);
  r = test::run_command(kRecon + " --recording " + rec + " --frames 1 --mode IV --eye 0,-10,1.6");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_EQ(r.output.find("22500/"), std::string::npos) << "coarser bricks when minified: " << r.output;
  r = test::run_command(kRecon + " --recording " + rec + " --mode V");
  EXPECT_EQ(r.exit_code, 2);
  r = test::run_command(kRecon + " --recording " + rec + " --eye 1,2");
  EXPECT_EQ(r.exit_code, 2);
  r = test::run_command(kCalib + " check /nonexistent.tpcv " + rec);
  EXPECT_EQ(r.exit_code, 2);
}

TEST(TpCapture, BadArgumentsGiveClearErrors) {
  auto r = test::run_command(kCapture + " synth --frames abc --out /tmp/x");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("not an integer"), std::string::npos) << r.output;
  r = test::run_command(kCapture + " synth --frmes 3 --out /tmp/x");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("unknown option --frmes"), std::string::npos) << r.output;
  r = test::run_command(kCapture + " info /nonexistent/recording");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("not a folder"), std::string::npos) << r.output;
  r = test::run_command(kCapture + " stream --to 127.0.0.1:1 --frames 1 --sensors 1");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("cannot connect"), std::string::npos) << r.output;
  r = test::run_command(kCapture + " frobnicate");
  EXPECT_EQ(r.exit_code, 2);
  r = test::run_command(kCapture + " synth --mesh /nonexistent.glb --frames 1 --out /tmp/x");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("no such file"), std::string::npos) << r.output;
}

}  // namespace
}  // namespace tp
