// Tests of the recording format, playback, the synthetic generator and the data set readers.
#include <gtest/gtest.h>

#include <chrono>
#include <cmath>
#include <filesystem>

#include "test_util.h"
#include "tp/calib/calibration_volumes.h"
#include "tp/capture/datasets.h"
#include "tp/capture/recording.h"
#include "tp/capture/synth.h"
#include "tp/core/file_io.h"
#include "tp/core/image_codec.h"

namespace tp {
namespace {

SynthOptions small_options() {
  SynthOptions o;
  o.frames = 3;
  return o;
}

std::unique_ptr<SynthSource> make_synth(const SynthOptions& o) {
  auto s = SynthSource::create(o);
  EXPECT_TRUE(s.ok()) << s.error();
  return std::move(*s);
}

TEST(Recording, RoundTripIsLosslessWithPngColor) {
  test::TempDir dir;
  auto src = make_synth(small_options());
  RecordingWriterOptions wo;
  wo.color_format = ColorFileFormat::kPng;
  auto w = RecordingWriter::create(dir.path(), src->rig(), wo);
  ASSERT_TRUE(w.ok()) << w.error();
  std::vector<CaptureFrame> written;
  CaptureFrame f;
  while (*src->next(f)) {
    ASSERT_TRUE((*w)->write(f).ok());
    written.push_back(f);
  }
  ASSERT_TRUE((*w)->finish().ok());
  auto r = RecordingReader::open(dir.path());
  ASSERT_TRUE(r.ok()) << r.error();
  ASSERT_EQ((*r)->frame_count(), 3);
  EXPECT_DOUBLE_EQ((*r)->frame_rate_hz(), 30.0);
  EXPECT_EQ((*r)->rig().sensors.size(), 4u);
  for (int i = 0; i < 3; ++i) {
    auto back = (*r)->read(i);
    ASSERT_TRUE(back.ok()) << back.error();
    EXPECT_EQ(back->index, written[i].index);
    EXPECT_EQ(back->timestamp_us, written[i].timestamp_us);
    for (size_t s = 0; s < 4; ++s) {
      EXPECT_EQ(back->sensors[s].timestamp_us, written[i].sensors[s].timestamp_us);
      EXPECT_EQ(back->sensors[s].depth.data, written[i].sensors[s].depth.data);
      EXPECT_EQ(back->sensors[s].color.data, written[i].sensors[s].color.data);
    }
  }
  EXPECT_EQ(written[1].timestamp_us, 33333);
  EXPECT_EQ(written[1].sensors[2].timestamp_us, 33333 + 2 * 160);
}

double psnr(const ColorImage& a, const ColorImage& b) {
  double se = 0;
  for (size_t i = 0; i < a.data.size(); ++i) se += double(a.data[i] - b.data[i]) * (a.data[i] - b.data[i]);
  double mse = se / double(a.data.size());
  return 10 * std::log10(255.0 * 255.0 / std::max(mse, 1e-12));
}

TEST(Recording, JpegColorStaysClose) {
  test::TempDir dir;
  SynthOptions o = small_options();
  o.frames = 1;
  auto src = make_synth(o);
  auto w = RecordingWriter::create(dir.path(), src->rig());
  ASSERT_TRUE(w.ok());
  CaptureFrame f;
  ASSERT_TRUE(*src->next(f));
  ASSERT_TRUE((*w)->write(f).ok());
  ASSERT_TRUE((*w)->finish().ok());
  auto r = RecordingReader::open(dir.path());
  ASSERT_TRUE(r.ok());
  auto back = (*r)->read(0);
  ASSERT_TRUE(back.ok());
  EXPECT_EQ(back->sensors[0].depth.data, f.sensors[0].depth.data);
  EXPECT_GT(psnr(back->sensors[0].color, f.sensors[0].color), 35.0);
}

class BadRecording : public ::testing::Test {
 protected:
  void SetUp() override {
    SynthOptions o = small_options();
    o.frames = 2;
    auto src = make_synth(o);
    auto w = RecordingWriter::create(dir.path(), src->rig());
    ASSERT_TRUE(w.ok());
    CaptureFrame f;
    while (*src->next(f)) ASSERT_TRUE((*w)->write(f).ok());
    ASSERT_TRUE((*w)->finish().ok());
  }
  std::string error_of_frame(int64_t i) {
    auto r = RecordingReader::open(dir.path());
    if (!r) return r.error();
    auto f = (*r)->read(i);
    return f.ok() ? std::string() : f.error();
  }
  test::TempDir dir;
};

// A frame read into an earlier frame keeps its buffers (no allocation: the decoders write into
// them) and gets the very images a fresh read gives.
class Recorded : public BadRecording {};
TEST_F(Recorded, ReadIntoAFrameReusesItsBuffers) {
  auto r = RecordingReader::open(dir.path());
  ASSERT_TRUE(r.ok()) << r.error();
  CaptureFrame f;
  ASSERT_TRUE((*r)->read_into(0, f).ok());
  std::vector<const void*> buffers;
  for (const SensorImages& im : f.sensors) buffers.push_back(im.depth.data.data()), buffers.push_back(im.color.data.data());
  ASSERT_TRUE((*r)->read_into(1, f).ok());
  auto fresh = (*r)->read(1);
  ASSERT_TRUE(fresh.ok()) << fresh.error();
  EXPECT_EQ(f.index, fresh->index);
  EXPECT_EQ(f.timestamp_us, fresh->timestamp_us);
  ASSERT_EQ(f.sensors.size(), fresh->sensors.size());
  for (size_t s = 0; s < f.sensors.size(); ++s) {
    EXPECT_EQ(f.sensors[s].depth.data.data(), buffers[2 * s]) << "sensor " << s;
    EXPECT_EQ(f.sensors[s].color.data.data(), buffers[2 * s + 1]) << "sensor " << s;
    EXPECT_EQ(f.sensors[s].depth.data, fresh->sensors[s].depth.data) << "sensor " << s;
    EXPECT_EQ(f.sensors[s].color.data, fresh->sensors[s].color.data) << "sensor " << s;
    EXPECT_EQ(f.sensors[s].timestamp_us, fresh->sensors[s].timestamp_us) << "sensor " << s;
  }
  EXPECT_FALSE((*r)->read_into(2, f).ok());
}

TEST_F(BadRecording, TruncatedDepthPng) {
  std::string p = recording_depth_path(dir.path(), 1, 0);
  auto bytes = read_file(p);
  ASSERT_TRUE(bytes.ok());
  ASSERT_TRUE(write_file(p, bytes->data(), bytes->size() / 2).ok());
  std::string e = error_of_frame(0);
  EXPECT_NE(e.find("corrupt or truncated PNG"), std::string::npos) << e;
  EXPECT_NE(e.find(p), std::string::npos) << e;
  EXPECT_EQ(error_of_frame(1), "");
}

TEST_F(BadRecording, WrongDepthSize) {
  ASSERT_TRUE(save_depth_png(recording_depth_path(dir.path(), 0, 1), DepthImage(320, 288, 1, 1000)).ok());
  std::string e = error_of_frame(1);
  EXPECT_NE(e.find("depth is 320x288, calibrated 640x576"), std::string::npos) << e;
}

TEST_F(BadRecording, CorruptJpegAndMissingFiles) {
  std::string p = recording_color_path(dir.path(), 2, 1, "jpg");
  auto bytes = read_file(p);
  ASSERT_TRUE(bytes.ok());
  Bytes bad(bytes->begin(), bytes->begin() + 600);
  ASSERT_TRUE(write_file(p, bad).ok());
  EXPECT_NE(error_of_frame(1).find("JPEG"), std::string::npos) << error_of_frame(1);
  std::filesystem::remove(recording_depth_path(dir.path(), 3, 0));
  std::string e0 = error_of_frame(0);
  EXPECT_NE(e0.find("cannot open"), std::string::npos) << e0;
  EXPECT_NE(error_of_frame(7).find("out of range"), std::string::npos);
}

TEST_F(BadRecording, BrokenIndexAndRig) {
  ASSERT_TRUE(write_file(dir.file("capture.json"), "{\"format\": \"tp.capture.v1\", \"frames\": [", 38).ok());
  EXPECT_NE(error_of_frame(0).find("not valid JSON"), std::string::npos) << error_of_frame(0);
  std::string idx = "{\"format\": \"tp.capture.v1\", \"frame_rate_hz\": 30, \"sensor_count\": 3, \"color\": \"jpg\", \"frames\": []}";
  ASSERT_TRUE(write_file(dir.file("capture.json"), idx.data(), idx.size()).ok());
  EXPECT_NE(error_of_frame(0).find("sensor_count"), std::string::npos) << error_of_frame(0);
  idx = "{\"format\": \"tp.capture.v1\", \"frame_rate_hz\": \"fast\", \"sensor_count\": 4, \"color\": \"jpg\", \"frames\": []}";
  ASSERT_TRUE(write_file(dir.file("capture.json"), idx.data(), idx.size()).ok());
  EXPECT_FALSE(error_of_frame(0).empty());
  std::filesystem::remove(dir.file("rig.json"));
  EXPECT_NE(error_of_frame(0).find("rig.json"), std::string::npos);
  EXPECT_FALSE(RecordingReader::open("/nonexistent/recording").ok());
}

TEST_F(BadRecording, PlaybackPacesAndLoops) {
  auto r = RecordingReader::open(dir.path());
  ASSERT_TRUE(r.ok());
  PlaybackOptions po;
  po.loop = true;
  po.rate_hz = 20;
  PlaybackSource src(std::move(*r), po);
  CaptureFrame f;
  auto t0 = std::chrono::steady_clock::now();
  std::vector<uint64_t> idx;
  std::vector<int64_t> ts;
  for (int i = 0; i < 5; ++i) {
    auto more = src.next(f);
    ASSERT_TRUE(more.ok() && *more) << more.error();
    idx.push_back(f.index);
    ts.push_back(f.timestamp_us);
  }
  double elapsed = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  EXPECT_GE(elapsed, 4 / 20.0 - 0.002);  // 5 frames at 20 Hz: at least 4 periods
  EXPECT_EQ(idx, (std::vector<uint64_t>{0, 1, 2, 3, 4}));
  for (int i = 1; i < 5; ++i) EXPECT_GT(ts[i], ts[i - 1]);

  auto r2 = RecordingReader::open(dir.path());
  PlaybackOptions fast;
  fast.realtime = false;
  PlaybackSource once(std::move(*r2), fast);
  int n = 0;
  while (*once.next(f)) ++n;
  EXPECT_EQ(n, 2);
}

TEST(Synth, IsDeterministicForASeed) {
  SynthOptions o = small_options();
  auto a = make_synth(o), b = make_synth(o);
  o.seed = 2;
  auto c = make_synth(o);
  CaptureFrame fa, fb, fc;
  ASSERT_TRUE(a->render(2, fa).ok());
  ASSERT_TRUE(b->render(2, fb).ok());
  ASSERT_TRUE(c->render(2, fc).ok());
  for (size_t s = 0; s < fa.sensors.size(); ++s) {
    EXPECT_EQ(fa.sensors[s].depth.data, fb.sensors[s].depth.data);
    EXPECT_EQ(fa.sensors[s].color.data, fb.sensors[s].color.data);
  }
  EXPECT_NE(fa.sensors[0].depth.data, fc.sensors[0].depth.data);
}

// Without noise every depth pixel is the exact distance along its own ray through the lens
// model: the surface point seen there projects back onto the pixel centre.
TEST(Synth, NoiselessDepthIsExactThroughTheLens) {
  SynthOptions o = small_options();
  o.depth_noise.enabled = false;
  o.color_noise_sigma = 0;
  auto src = make_synth(o);
  CaptureFrame f;
  ASSERT_TRUE(src->render(0, f).ok());
  for (size_t s = 0; s < src->rig().sensors.size(); ++s) {
    const SensorModel& sm = src->rig().sensors[s];
    const auto& frags = src->renderer(s).depth_fragments();
    double worst_px = 0, worst_mm = 0;
    int subject = 0;
    for (int y = 0; y < sm.depth.height; ++y)
      for (int x = 0; x < sm.depth.width; ++x) {
        const Fragment& fr = frags[size_t(y) * sm.depth.width + x];
        if (fr.object < 0) continue;
        if (fr.object == 0) ++subject;
        glm::vec3 p = transform_point(sm.depth_from_volume(), src->scene().surface_point(fr.object, fr.triangle, fr.bary));
        glm::vec2 px = project_point(sm.depth, p);
        worst_px = std::max(worst_px, double(glm::length(px - glm::vec2(x, y))));
        uint16_t mm = f.sensors[s].depth.at(x, y);
        if (mm) worst_mm = std::max(worst_mm, std::abs(mm - p.z * 1000.0));
      }
    EXPECT_GT(subject, 15000) << "the subject should cover a good part of sensor " << s;
    EXPECT_LT(worst_px, 0.01) << "sensor " << s;
    EXPECT_LE(worst_mm, 0.51) << "sensor " << s;
  }
}

TEST(Synth, DepthNoiseFollowsTheModel) {
  SynthOptions o = small_options();
  auto noisy = make_synth(o);
  CaptureFrame f;
  ASSERT_TRUE(noisy->render(0, f).ok());
  const SensorModel& sm = noisy->rig().sensors[0];
  const auto& frags = noisy->renderer(0).depth_fragments();
  double sum = 0, sum2 = 0, expected_var = 0;
  int n = 0, subject = 0, missing = 0;
  for (size_t i = 0; i < frags.size(); ++i) {
    const Fragment& fr = frags[i];
    if (fr.object != 0 || fr.z > sm.max_depth_m) continue;
    ++subject;
    uint16_t mm = f.sensors[0].depth.data[i];
    if (!mm) {
      ++missing;
      continue;
    }
    double e = mm / 1000.0 - fr.z;
    sum += e;
    sum2 += e * e;
    double s = 0.0012 + 0.0019 * (fr.z - 0.4) * (fr.z - 0.4);  // the model at normal incidence
    expected_var += s * s;
    ++n;
  }
  double mean = sum / n, sd = std::sqrt(sum2 / n - mean * mean), model_sd = std::sqrt(expected_var / n);
  EXPECT_LT(std::abs(mean), 0.001);
  EXPECT_GT(sd, model_sd * 0.95);  // incidence only adds noise
  EXPECT_LT(sd, model_sd * 2.0);
  double missing_fraction = double(missing) / subject;
  EXPECT_GT(missing_fraction, 0.01);  // silhouette edges and grazing surfaces
  EXPECT_LT(missing_fraction, 0.3);
  std::printf("subject pixels %d, missing %.1f %%, noise sd %.2f mm (model at normal incidence %.2f mm)\n", subject,
              100 * missing_fraction, sd * 1e3, model_sd * 1e3);
}

TEST(Synth, FigureIsHumanSizedAndStandsOnTheFloor) {
  for (float h : {1.6f, 1.75f, 1.9f}) {
    FigureOptions fo;
    fo.height_m = h;
    auto fig = make_procedural_figure(fo);
    for (double t : {0.0, 0.5, 1.3, 3.0}) {
      TexturedMesh m;
      fig->pose(t, m);
      glm::vec3 lo, hi;
      m.mesh.bounds(lo, hi);
      if (t != 3.0) {  // at 3 s the right hand waves above the head
        EXPECT_NEAR(hi.z, h, 0.05f * h) << "t=" << t;
      }
      EXPECT_NEAR(lo.z, 0.005f, 1e-4f) << "the lowest point touches the floor";
      EXPECT_LT(std::max(std::abs(lo.x), std::abs(hi.x)), 1.0f);
      ASSERT_EQ(m.mesh.uvs.size(), m.mesh.positions.size());
      ASSERT_TRUE(m.texture);
    }
  }
}

TEST(Synth, HighResolutionColourAndSensorCount) {
  SynthOptions o;
  o.frames = 1;
  o.rig.sensors = 3;
  o.rig.color_1440p = true;
  auto src = make_synth(o);
  CaptureFrame f;
  ASSERT_TRUE(*src->next(f));
  ASSERT_EQ(f.sensors.size(), 3u);
  EXPECT_EQ(f.sensors[0].color.width, 2560);
  EXPECT_EQ(f.sensors[0].color.height, 1440);
  EXPECT_EQ(f.sensors[2].depth.width, 640);
  EXPECT_EQ(f.sensors[2].depth.height, 576);
  // Every sensor sees the subject: the volume centre at 1 m height projects into both images.
  for (const SensorModel& s : src->rig().sensors) {
    glm::vec3 c = transform_point(s.depth_from_volume(), {0, 0, 1});
    EXPECT_TRUE(in_image(s.depth, project_point(s.depth, c)));
    glm::vec3 k = transform_point(s.color_from_volume(), {0, 0, 1});
    EXPECT_TRUE(in_image(s.color, project_point(s.color, k)));
  }
  EXPECT_FALSE(f.sensors[1].color.data.empty());
}

TEST(Synth, BadOptionsAreRejected) {
  SynthOptions o;
  o.rig.sensors = 0;
  EXPECT_FALSE(SynthSource::create(o).ok());
  o = SynthOptions();
  o.mesh_path = "/nonexistent/mesh.obj";
  auto s = SynthSource::create(o);
  ASSERT_FALSE(s.ok());
  EXPECT_NE(s.error().find("no such file"), std::string::npos);
  test::TempDir dir;
  ASSERT_TRUE(write_file(dir.file("broken.obj"), "v 1 2\nf 1 2 9\n", 14).ok());
  o.mesh_path = dir.file("broken.obj");
  EXPECT_FALSE(SynthSource::create(o).ok());
}

TEST(SynthMesh, CesiumManIsSkinnedAndScaled) {
  TP_REQUIRE_DATA("khronos_cesiumman/CesiumMan.glb");
  auto s = load_mesh_subject(data_path);
  ASSERT_TRUE(s.ok()) << s.error();
  TexturedMesh a, b;
  (*s)->pose(0.0, a);
  (*s)->pose(0.5, b);
  EXPECT_EQ(a.mesh.triangles.size(), 4672u);
  ASSERT_TRUE(a.texture);
  EXPECT_GT(a.texture->width, 16);
  glm::vec3 lo, hi;
  a.mesh.bounds(lo, hi);
  EXPECT_NEAR(hi.z - lo.z, 1.75f, 0.15f);
  double moved = 0;
  for (size_t i = 0; i < a.mesh.positions.size(); ++i) moved = std::max(moved, double(glm::length(a.mesh.positions[i] - b.mesh.positions[i])));
  EXPECT_GT(moved, 0.05) << "the walking animation should move limbs";
  EXPECT_NE((*s)->description().find("skinned"), std::string::npos);
}

TEST(SynthMesh, MakeHumanBodyGroup) {
  TP_REQUIRE_DATA("makehuman_base_mesh_cc0/base.obj");
  MeshSubjectOptions mo;
  mo.part = "body";
  auto s = load_mesh_subject(data_path, mo);
  ASSERT_TRUE(s.ok()) << s.error();
  TexturedMesh m;
  (*s)->pose(0.0, m);
  glm::vec3 lo, hi;
  m.mesh.bounds(lo, hi);
  EXPECT_NEAR(hi.z - lo.z, 1.75f, 0.01f);
  EXPECT_NEAR(lo.z, 0.f, 1e-3f);
  EXPECT_GT(m.mesh.triangles.size(), 20000u);  // 13,378 quads
  mo.part = "no-such-part";
  EXPECT_FALSE(load_mesh_subject(data_path, mo).ok());
}

struct DepthStats {
  double valid_fraction;
  uint16_t lo, hi;
};
DepthStats depth_stats(const DepthImage& d) {
  size_t valid = 0;
  uint16_t lo = 65535, hi = 0;
  for (uint16_t v : d.data)
    if (v) {
      ++valid;
      lo = std::min(lo, v);
      hi = std::max(hi, v);
    }
  return {double(valid) / double(d.data.size()), lo, hi};
}

// Valid fractions and depth ranges as stated in each folder's SOURCE.md.
TEST(Datasets, PclFivePeople) {
  TP_REQUIRE_DATA("pcl_five_people_kinect");
  auto d = load_dataset(data_path);
  ASSERT_TRUE(d.ok()) << d.error();
  ASSERT_EQ(d->frames.size(), 1u);
  DepthStats st = depth_stats(d->frames[0].sensors[0].depth);
  EXPECT_NEAR(st.valid_fraction, 0.778, 0.005);
  EXPECT_EQ(st.lo, 1759);
  EXPECT_EQ(st.hi, 9757);
  // Real floor pixels, unprojected through the model, lie on PCL's fitted ground plane.
  const SensorModel& sm = d->rig.sensors[0];
  const DepthImage& depth = d->frames[0].sensors[0].depth;
  int near_plane = 0, tested = 0;
  glm::vec3 n(d->ground_plane_camera);
  // (Kinect v1 quantizes depth in steps of ~3 cm at 3 m, and legs stand in the lowest rows.)
  for (int y = 440; y < 480; ++y)
    for (int x = 0; x < 640; x += 2) {
      uint16_t mm = depth.at(x, y);
      if (!mm) continue;
      glm::vec3 p = unproject_pixel(sm.depth, {float(x), float(y)}, mm / 1000.f);
      ++tested;
      if (std::abs(glm::dot(n, p) + d->ground_plane_camera.w) < 0.05f) ++near_plane;
    }
  ASSERT_GT(tested, 1000);
  EXPECT_GT(double(near_plane) / tested, 0.6);
  // The rig puts the floor at z = 0 of the volume frame.
  int on_floor = 0;
  for (int y = 440; y < 480; ++y)
    for (int x = 0; x < 640; x += 2)
      if (uint16_t mm = depth.at(x, y)) {
        glm::vec3 w = transform_point(sm.volume_from_depth, unproject_pixel(sm.depth, {float(x), float(y)}, mm / 1000.f));
        on_floor += std::abs(w.z) < 0.05f;
      }
  EXPECT_NEAR(double(on_floor) / tested, double(near_plane) / tested, 0.02);
}

TEST(Datasets, PclImageGrabber) {
  TP_REQUIRE_DATA("pcl_image_grabber_3frames");
  auto d = load_dataset(data_path);
  ASSERT_TRUE(d.ok()) << d.error();
  ASSERT_EQ(d->frames.size(), 3u);
  EXPECT_FLOAT_EQ(d->rig.sensors[0].depth.cx, 320.f);
  EXPECT_GT(d->frames[1].timestamp_us - d->frames[0].timestamp_us, 200000);
  EXPECT_LT(d->frames[1].timestamp_us - d->frames[0].timestamp_us, 300000);
  DepthStats st = depth_stats(d->frames[2].sensors[0].depth);
  EXPECT_NEAR(st.valid_fraction, 0.88, 0.02);
  EXPECT_EQ(st.lo, 666);
  EXPECT_EQ(st.hi, 1713);
}

TEST(Datasets, Vcl3dRealSense) {
  TP_REQUIRE_DATA("vcl3d_realsense_d415_person");
  auto d = load_dataset(data_path);
  ASSERT_TRUE(d.ok()) << d.error();
  ASSERT_EQ(d->frames.size(), 2u);
  EXPECT_NEAR(d->rig.sensors[0].depth.fx, 481.940f, 1e-3f);
  EXPECT_NEAR(d->rig.sensors[0].depth.cy, 174.970f, 1e-3f);
  DepthStats st = depth_stats(d->frames[0].sensors[0].depth);
  EXPECT_NEAR(st.valid_fraction, 0.41, 0.03);
  EXPECT_GT(st.lo, 900);
  EXPECT_LT(st.hi, 5100);
}

TEST(Datasets, RedwoodWithPoses) {
  TP_REQUIRE_DATA("open3d_sample_redwood_rgbd_5");
  auto d = load_dataset(data_path);
  ASSERT_TRUE(d.ok()) << d.error();
  ASSERT_EQ(d->frames.size(), 5u);
  ASSERT_EQ(d->world_from_camera.size(), 5u);
  // Camera 0 sits at (2, 2, -0.3) in the odometry's world (SOURCE.md).
  EXPECT_NEAR(d->world_from_camera[0][3].x, 2.f, 0.01f);
  EXPECT_NEAR(d->world_from_camera[0][3].z, -0.3f, 0.01f);
  DepthStats st = depth_stats(d->frames[0].sensors[0].depth);
  EXPECT_NEAR(st.valid_fraction, 0.87, 0.02);
  EXPECT_EQ(st.lo, 955);
  EXPECT_EQ(st.hi, 2702);
  EXPECT_FALSE(load_dataset(data_path + "/depth").ok());
}

// Real depth pixels through the calibration volumes agree with direct unprojection.
TEST(Datasets, CalibrationVolumesOnRealDepth) {
  TP_REQUIRE_DATA("pcl_image_grabber_3frames");
  auto d = load_dataset(data_path);
  ASSERT_TRUE(d.ok()) << d.error();
  CalibrationSet cal = build_calibration(d->rig);
  const SensorModel& sm = d->rig.sensors[0];
  const DepthImage& depth = d->frames[0].sensors[0].depth;
  double worst = 0;
  int n = 0;
  for (int y = 0; y < depth.height; y += 3)
    for (int x = 0; x < depth.width; x += 3) {
      uint16_t mm = depth.at(x, y);
      float z = mm / 1000.f;
      if (!mm || !cal.sensors[0].d_to_tsdf.contains({float(x), float(y), z})) continue;
      glm::vec3 p = transform_point(sm.volume_from_depth, unproject_pixel(sm.depth, {float(x), float(y)}, z));
      worst = std::max(worst, double(glm::length(lookup_depth_to_volume(cal.sensors[0].d_to_tsdf.view(), {float(x), float(y)}, z) - p)));
      ++n;
    }
  EXPECT_GT(n, 5000);
  EXPECT_LT(worst, 0.001);
}

TEST(ImageCodec, CorruptDataGivesErrors) {
  ColorImage img(64, 48, 3, 77);
  auto jpg = encode_jpeg(img, 90);
  ASSERT_TRUE(jpg.ok());
  auto ok = decode_jpeg(jpg->data(), jpg->size(), 64, 48);
  ASSERT_TRUE(ok.ok()) << ok.error();
  EXPECT_FALSE(decode_jpeg(jpg->data(), jpg->size(), 32, 48).ok());
  EXPECT_FALSE(decode_jpeg(jpg->data(), jpg->size() / 2).ok());
  EXPECT_FALSE(decode_jpeg(jpg->data(), 2).ok());
  Bytes junk(500, 0xAB);
  EXPECT_FALSE(decode_jpeg(junk.data(), junk.size()).ok());
  EXPECT_FALSE(decode_png16(junk.data(), junk.size()).ok());
  EXPECT_FALSE(encode_jpeg(img, 0).ok());
  auto png = encode_png16(DepthImage(10, 10, 1, 500));
  ASSERT_TRUE(png.ok());
  EXPECT_FALSE(decode_png16(png->data(), png->size() - 20).ok());
  auto z = zstd_compress(junk.data(), junk.size(), 3);
  EXPECT_TRUE(zstd_decompress(z.data(), z.size(), junk.size()).ok());
  EXPECT_FALSE(zstd_decompress(z.data(), z.size(), junk.size() + 1).ok());
  EXPECT_FALSE(zstd_decompress(z.data(), z.size() - 3, junk.size()).ok());
}

}  // namespace
}  // namespace tp
