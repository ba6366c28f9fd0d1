// Known-answer tests of the camera model (against OpenCV), the rig JSON and the four
// calibration volumes (against direct projection through the sensor model).
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <opencv2/calib3d.hpp>
#include <random>

#include "test_util.h"
#include "tp/calib/calibration_volumes.h"
#include "tp/calib/default_rig.h"
#include "tp/calib/sensor_model.h"
#include "tp/core/file_io.h"

namespace tp {
namespace {

CameraIntrinsics rational_camera() {
  CameraIntrinsics c;
  c.width = 640, c.height = 576, c.fx = 504.f, c.fy = 505.f, c.cx = 321.f, c.cy = 330.f;
  const float k[8] = {0.3f, -0.02f, 0.0004f, -0.0002f, 0.001f, 0.35f, 0.05f, 0.005f};
  for (int i = 0; i < 8; ++i) c.k[i] = k[i];
  finalize_intrinsics(c);
  return c;
}

TEST(CameraModel, ProjectionMatchesOpenCV) {
  for (const CameraIntrinsics& cam : {make_ring_rig().sensors[0].depth, make_ring_rig().sensors[0].color,
                                      rational_camera()}) {
    std::mt19937 rng(7);
    std::uniform_real_distribution<float> ux(-0.5f, cam.width - 0.5f), uy(-0.5f, cam.height - 0.5f),
        uz(0.5f, 4.f);
    std::vector<cv::Point3f> pts;
    for (int i = 0; i < 500; ++i) {
      // Points that land in the image: unproject random pixels.
      pts.push_back({0, 0, 0});
      glm::vec3 p = unproject_pixel(cam, {ux(rng), uy(rng)}, uz(rng));
      pts.back() = cv::Point3f(p.x, p.y, p.z);
    }
    cv::Matx33d K(cam.fx, 0, cam.cx, 0, cam.fy, cam.cy, 0, 0, 1);
    std::vector<double> dist(cam.k, cam.k + 8);
    std::vector<cv::Point2f> ref;
    cv::projectPoints(pts, cv::Vec3d(0, 0, 0), cv::Vec3d(0, 0, 0), K, dist, ref);
    for (size_t i = 0; i < pts.size(); ++i) {
      glm::vec2 px = project_point(cam, {pts[i].x, pts[i].y, pts[i].z});
      ASSERT_NEAR(px.x, ref[i].x, 2e-3) << i;
      ASSERT_NEAR(px.y, ref[i].y, 2e-3) << i;
    }
  }
}

TEST(CameraModel, UnprojectInvertsProject) {
  CameraIntrinsics cam = rational_camera();
  SensorRig rig = make_ring_rig();
  rig.sensors[0].depth = cam;
  ASSERT_TRUE(validate_rig(rig).ok()) << validate_rig(rig).message();
  double worst = 0;
  for (int y = 0; y < cam.height; y += 7)
    for (int x = 0; x < cam.width; x += 7) {
      glm::vec3 p = unproject_pixel(cam, {float(x), float(y)}, 2.f);
      EXPECT_FLOAT_EQ(p.z, 2.f);
      glm::vec2 back = project_point(cam, p);
      worst = std::max(worst, double(glm::length(back - glm::vec2(x, y))));
    }
  EXPECT_LT(worst, 1e-3);
}

TEST(SensorRigJson, RoundTrip) {
  SensorRig rig = make_ring_rig();
  auto parsed = parse_rig_json(rig_to_json(rig));
  ASSERT_TRUE(parsed.ok()) << parsed.error();
  ASSERT_EQ(parsed->sensors.size(), rig.sensors.size());
  for (size_t i = 0; i < rig.sensors.size(); ++i) {
    const SensorModel &a = rig.sensors[i], &b = parsed->sensors[i];
    EXPECT_EQ(a.name, b.name);
    EXPECT_EQ(a.depth.width, b.depth.width);
    EXPECT_FLOAT_EQ(a.depth.fx, b.depth.fx);
    EXPECT_FLOAT_EQ(a.color.k[0], b.color.k[0]);
    EXPECT_FLOAT_EQ(a.depth.max_radius2, b.depth.max_radius2);
    for (int c = 0; c < 4; ++c)
      for (int r = 0; r < 4; ++r) {
        EXPECT_NEAR(a.volume_from_depth[c][r], b.volume_from_depth[c][r], 1e-6);
        EXPECT_NEAR(a.color_from_depth[c][r], b.color_from_depth[c][r], 1e-6);
      }
    EXPECT_FLOAT_EQ(a.max_depth_m, b.max_depth_m);
  }
  test::TempDir dir;
  ASSERT_TRUE(save_rig_json(dir.file("rig.json"), rig).ok());
  EXPECT_TRUE(load_rig_json(dir.file("rig.json")).ok());
}

// Replaces the first occurrence of `from` in the rig JSON and expects an error naming `expect`.
void expect_bad(const std::string& from, const std::string& to, const std::string& expect) {
  std::string text = rig_to_json(make_ring_rig());
  size_t at = text.find(from);
  ASSERT_NE(at, std::string::npos) << from;
  text.replace(at, from.size(), to);
  auto r = parse_rig_json(text);
  ASSERT_FALSE(r.ok()) << "accepted: " << to;
  EXPECT_NE(r.error().find(expect), std::string::npos) << r.error();
}

TEST(SensorRigJson, BadInputGivesClearErrors) {
  expect_bad("\"fx\"", "\"fx_typo\"", "missing field 'fx'");
  expect_bad("\"width\": 640", "\"width\": null", "'width' must be a number");
  expect_bad("\"width\": 640", "\"width\": -640", "image size");
  expect_bad("\"fy\": ", "\"fy\": 0.0, \"fy_old\": ", "focal lengths must be positive");
  expect_bad("\"depth_range_m\": [", "\"depth_range_m\": [9.0, ", "depth_range_m");
  expect_bad("\"format\": \"tp.rig.v1\"", "\"format\": \"other\"", "format");
  expect_bad("\"sensors\": [", "\"sensors\": 3, \"x\": [", "sensors");
  // A singular matrix (a zeroed rotation row) and a scaled, non-rigid one.
  expect_bad("\"volume_from_depth\": [\n        [", "\"volume_from_depth\": [\n        [0, 0, 0, 0], [", "");
  // Truncated text.
  auto r = parse_rig_json(rig_to_json(make_ring_rig()).substr(0, 300));
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.error().find("not valid JSON"), std::string::npos);
  // Folding distortion (not invertible over the image).
  expect_bad("\"distortion\": [\n          -0.04", "\"distortion\": [\n          -2.5", "distortion");
  EXPECT_FALSE(load_rig_json("/nonexistent/rig.json").ok());
}

TEST(SensorRigJson, RejectsNanAndNonRigidMatrices) {
  SensorRig rig = make_ring_rig();
  rig.sensors[1].volume_from_depth[3][0] = std::nanf("");
  Status s = validate_rig(rig);
  ASSERT_FALSE(s.ok());
  EXPECT_NE(s.message().find("non-finite"), std::string::npos) << s.message();
  rig = make_ring_rig();
  rig.sensors[0].color_from_depth[0][0] = 2.f;
  s = validate_rig(rig);
  ASSERT_FALSE(s.ok());
  EXPECT_NE(s.message().find("orthonormal"), std::string::npos) << s.message();
  rig = make_ring_rig();
  rig.sensors[0].color_from_depth[2] = glm::vec4(0.f);
  s = validate_rig(rig);
  ASSERT_FALSE(s.ok());
  EXPECT_NE(s.message().find("singular"), std::string::npos) << s.message();
  rig = make_ring_rig();
  rig.sensors[0].depth.cx = std::nanf("");
  EXPECT_FALSE(validate_rig(rig).ok());
  rig = make_ring_rig();
  rig.volume.max.z = -1.f;
  EXPECT_FALSE(validate_rig(rig).ok());
}

// Accuracy of every volume against direct projection through the model, over the capture
// volume: < 0.1 pixel and < 1 mm (the foundation issue's bounds).
class CalibrationVolumes : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    rig_ = new SensorRig(make_ring_rig());
    set_ = new CalibrationSet(build_calibration(*rig_));
  }
  static void TearDownTestSuite() {
    delete set_;
    delete rig_;
  }
  static SensorRig* rig_;
  static CalibrationSet* set_;
};
SensorRig* CalibrationVolumes::rig_ = nullptr;
CalibrationSet* CalibrationVolumes::set_ = nullptr;

TEST_F(CalibrationVolumes, VolumeToSensorLookupsMatchProjection) {
  std::mt19937 rng(11);
  const Box3 v = rig_->volume;
  std::uniform_real_distribution<float> ux(v.min.x, v.max.x), uy(v.min.y, v.max.y), uz(v.min.z, v.max.z);
  for (size_t s = 0; s < rig_->sensors.size(); ++s) {
    const SensorModel& sm = rig_->sensors[s];
    const SensorCalibration& cal = set_->sensors[s];
    double worst_d = 0, worst_c = 0, worst_z = 0;
    int tested = 0;
    for (int i = 0; i < 20000; ++i) {
      glm::vec3 p(ux(rng), uy(rng), uz(rng));
      glm::vec3 pd = transform_point(sm.depth_from_volume(), p);
      glm::vec3 pc = transform_point(sm.color_from_volume(), p);
      if (pd.z < sm.min_depth_m || pd.z > sm.max_depth_m) continue;
      glm::vec2 d = project_point(sm.depth, pd), c = project_point(sm.color, pc);
      glm::vec3 ld = lookup_volume_to_pixel(cal.tsdf_to_d.view(), p);
      glm::vec3 lc = lookup_volume_to_pixel(cal.tsdf_to_c.view(), p);
      if (in_image(sm.depth, d)) {
        worst_d = std::max(worst_d, double(glm::length(glm::vec2(ld) - d)));
        worst_z = std::max(worst_z, double(std::abs(ld.z - pd.z)));
        ++tested;
      }
      if (in_image(sm.color, c)) {
        worst_c = std::max(worst_c, double(glm::length(glm::vec2(lc) - c)));
        worst_z = std::max(worst_z, double(std::abs(lc.z - pc.z)));
      }
    }
    EXPECT_GT(tested, 3000);
    EXPECT_LT(worst_d, 0.1) << "C_tsdf->d, sensor " << s;
    EXPECT_LT(worst_c, 0.1) << "C_tsdf->c, sensor " << s;
    EXPECT_LT(worst_z, 0.001) << "depth along the axis, sensor " << s;
    std::printf("sensor %zu: worst C_tsdf->d %.4f px, C_tsdf->c %.4f px, z %.5f mm\n", s, worst_d, worst_c,
                worst_z * 1000);
  }
}

TEST_F(CalibrationVolumes, SensorToVolumeLookupsMatchUnprojection) {
  std::mt19937 rng(5);
  for (size_t s = 0; s < rig_->sensors.size(); ++s) {
    const SensorModel& sm = rig_->sensors[s];
    const SensorCalibration& cal = set_->sensors[s];
    const glm::vec3 lo = cal.d_to_tsdf.domain_min, hi = cal.d_to_tsdf.domain_max;
    std::uniform_real_distribution<float> uu(lo.x, hi.x), uv(lo.y, hi.y), uz(lo.z, hi.z);
    double worst_p = 0, worst_c = 0, worst_inv_px = 0, worst_inv_z = 0;
    int inside = 0;
    for (int i = 0; i < 20000; ++i) {
      glm::vec2 px(uu(rng), uv(rng));
      float z = uz(rng);
      glm::vec3 pd = unproject_pixel(sm.depth, px, z);
      glm::vec3 p = transform_point(sm.volume_from_depth, pd);
      if (!rig_->volume.contains(p)) continue;
      ++inside;
      glm::vec3 lp = lookup_depth_to_volume(cal.d_to_tsdf.view(), px, z);
      worst_p = std::max(worst_p, double(glm::length(lp - p)));
      glm::vec3 pc = transform_point(sm.color_from_depth, pd);
      glm::vec2 c = project_point(sm.color, pc);
      if (in_image(sm.color, c)) {
        glm::vec3 lc = lookup_depth_to_color(cal.d_to_c.view(), px, z);
        worst_c = std::max(worst_c, double(glm::length(glm::vec2(lc) - c)));
        worst_inv_z = std::max(worst_inv_z, double(std::abs(lc.z - pc.z)));
      }
      // The inverse volume really inverts the forward one.
      glm::vec3 back = lookup_volume_to_pixel(cal.tsdf_to_d.view(), lp);
      worst_inv_px = std::max(worst_inv_px, double(glm::length(glm::vec2(back) - px)));
      worst_inv_z = std::max(worst_inv_z, double(std::abs(back.z - z)));
    }
    EXPECT_GT(inside, 2000);
    EXPECT_LT(worst_p, 0.001) << "C_d->tsdf, sensor " << s;
    EXPECT_LT(worst_c, 0.1) << "C_d->c, sensor " << s;
    EXPECT_LT(worst_inv_px, 0.1) << "C_tsdf->d(C_d->tsdf), sensor " << s;
    EXPECT_LT(worst_inv_z, 0.001) << "C_tsdf->d(C_d->tsdf) depth, sensor " << s;
    std::printf("sensor %zu: worst C_d->tsdf %.4f mm, C_d->c %.4f px, inverse %.4f px / %.4f mm\n", s,
                worst_p * 1000, worst_c, worst_inv_px, worst_inv_z * 1000);
  }
}

TEST_F(CalibrationVolumes, FileRoundTripIsExact) {
  Bytes file = serialize_calibration(*set_);
  auto back = parse_calibration(file.data(), file.size());
  ASSERT_TRUE(back.ok()) << back.error();
  ASSERT_EQ(back->sensors.size(), set_->sensors.size());
  for (size_t s = 0; s < set_->sensors.size(); ++s) {
    EXPECT_EQ(back->sensors[s].tsdf_to_c.data, set_->sensors[s].tsdf_to_c.data);
    EXPECT_EQ(back->sensors[s].d_to_tsdf.data, set_->sensors[s].d_to_tsdf.data);
    EXPECT_EQ(back->sensors[s].d_to_c.dims, set_->sensors[s].d_to_c.dims);
  }
  std::printf("calibration file: %zu bytes for %zu sensors\n", file.size(), set_->sensors.size());
}

TEST_F(CalibrationVolumes, CorruptFilesAreRejected) {
  Bytes file = serialize_calibration(*set_);
  for (size_t cut : {size_t(0), size_t(3), size_t(16), file.size() / 2, file.size() - 1}) {
    auto r = parse_calibration(file.data(), cut);
    EXPECT_FALSE(r.ok()) << "accepted a file truncated to " << cut;
  }
  Bytes bad = file;
  for (size_t i = 40; i < bad.size(); i += 97) bad[i] ^= 0x5A;
  EXPECT_FALSE(parse_calibration(bad.data(), bad.size()).ok());
  bad = file;
  bad[4] = 9;  // version
  auto r = parse_calibration(bad.data(), bad.size());
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.error().find("version"), std::string::npos);
  EXPECT_FALSE(load_calibration("/nonexistent.tpcv").ok());
}

TEST(CalibrationVolume, TrilinearIsExactOnLinearFields) {
  CalibrationVolume v;
  v.allocate({3, 4, 5}, {-1, 0, 2}, {1, 3, 6}, 2);
  for (int k = 0; k < 5; ++k)
    for (int j = 0; j < 4; ++j)
      for (int i = 0; i < 3; ++i) {
        glm::vec3 p = v.node_position(i, j, k);
        v.node(i, j, k)[0] = 2 * p.x - p.y + 0.5f * p.z;
        v.node(i, j, k)[1] = p.x * p.y;  // bilinear: also exact
      }
  float out[2];
  sample_trilinear(v.view(), {0.3f, 1.7f, 4.1f}, out);
  EXPECT_NEAR(out[0], 2 * 0.3f - 1.7f + 0.5f * 4.1f, 1e-5);
  EXPECT_NEAR(out[1], 0.3f * 1.7f, 1e-5);
  sample_trilinear(v.view(), {5.f, -2.f, 100.f}, out);  // clamped to the corner (1, 0, 6)
  EXPECT_NEAR(out[0], 2 - 0 + 3, 1e-5);
}

}  // namespace
}  // namespace tp
