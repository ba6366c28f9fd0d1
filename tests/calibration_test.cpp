// Known-answer tests of the camera model (against OpenCV), the rig JSON and the four
// calibration volumes (against direct projection through the sensor model).
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <opencv2/calib3d.hpp>
#include <random>
#include <glm/gtc/matrix_inverse.hpp>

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
  // A sensor 70 m from the volume: past the depth codes (65.5 m, where "seen free" lies).
  rig = make_ring_rig();
  rig.sensors[2].volume_from_depth[3] = glm::vec4(70.f, 0.f, 1.f, 1.f);
  s = validate_rig(rig);
  ASSERT_FALSE(s.ok());
  EXPECT_NE(s.message().find("farther than 60 m"), std::string::npos) << s.message();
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

TEST_F(CalibrationVolumes, LookupsMatchDirectProjection) {
  auto acc = measure_calibration_accuracy(*rig_, *set_, 20000, 11);
  ASSERT_EQ(acc.size(), rig_->sensors.size());
  for (size_t s = 0; s < acc.size(); ++s) {
    const SensorAccuracy& a = acc[s];
    for (const VolumeAccuracy* v : {&a.d_to_tsdf, &a.d_to_c, &a.tsdf_to_d, &a.tsdf_to_c, &a.inverse})
      EXPECT_GT(v->samples, 2000) << "sensor " << s;
    EXPECT_LT(a.d_to_tsdf.max_mm, 1.0) << "C_d->tsdf, sensor " << s;
    EXPECT_LT(a.d_to_c.max_px, 0.1) << "C_d->c, sensor " << s;
    EXPECT_LT(a.tsdf_to_d.max_px, 0.1) << "C_tsdf->d, sensor " << s;
    EXPECT_LT(a.tsdf_to_c.max_px, 0.1) << "C_tsdf->c, sensor " << s;
    EXPECT_LT(a.inverse.max_px, 0.1) << "C_tsdf->d(C_d->tsdf), sensor " << s;
    for (const VolumeAccuracy* v : {&a.d_to_c, &a.tsdf_to_d, &a.tsdf_to_c, &a.inverse})
      EXPECT_LT(v->max_mm, 1.0) << "depth, sensor " << s;
    std::printf("sensor %zu: worst C_d->tsdf %.4f mm, C_d->c %.4f px, C_tsdf->d %.4f px, C_tsdf->c %.4f px, inverse %.4f px\n",
                s, a.d_to_tsdf.max_mm, a.d_to_c.max_px, a.tsdf_to_d.max_px, a.tsdf_to_c.max_px, a.inverse.max_px);
  }
}

// An independent spot check: the volume centre, seen by sensor 0, by hand.
TEST_F(CalibrationVolumes, SpotCheckAtTheVolumeCentre) {
  const SensorModel& sm = rig_->sensors[0];
  glm::vec3 p(0.f, 0.f, 1.0f);
  glm::vec3 cam = glm::vec3(glm::inverse(sm.volume_from_depth) * glm::vec4(p, 1.f));
  glm::vec2 n = distort_normalized(sm.depth, {cam.x / cam.z, cam.y / cam.z});
  glm::vec2 px(sm.depth.fx * n.x + sm.depth.cx, sm.depth.fy * n.y + sm.depth.cy);
  glm::vec3 l = lookup_volume_to_pixel(set_->sensors[0].tsdf_to_d.view(), p);
  EXPECT_NEAR(l.x, px.x, 0.1);
  EXPECT_NEAR(l.y, px.y, 0.1);
  EXPECT_NEAR(l.z, cam.z, 1e-3);
  glm::vec3 back = lookup_depth_to_volume(set_->sensors[0].d_to_tsdf.view(), px, cam.z);
  EXPECT_LT(glm::length(back - p), 1e-3f);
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

TEST_F(CalibrationVolumes, ClientSetKeepsTheColourVolumesExactly) {
  const CalibrationSet client = client_calibration(*set_);
  const Bytes full = serialize_calibration(*set_), small = serialize_calibration(client);
  EXPECT_LT(small.size(), full.size() / 3);
  auto back = parse_calibration(small.data(), small.size());
  ASSERT_TRUE(back.ok()) << back.error();
  ASSERT_EQ(back->sensors.size(), set_->sensors.size());
  for (size_t s = 0; s < set_->sensors.size(); ++s) {
    EXPECT_EQ(back->sensors[s].tsdf_to_c.data, set_->sensors[s].tsdf_to_c.data);
    EXPECT_EQ(back->sensors[s].tsdf_to_c.dims, set_->sensors[s].tsdf_to_c.dims);
    EXPECT_EQ(back->sensors[s].tsdf_to_d.dims, glm::ivec3(2));
  }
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

TEST_F(CalibrationVolumes, SampledAtManyPointsAsOneByOne) {
  const CalibrationSet& set = *set_;
  const VolumeView v = set.sensors[1].tsdf_to_c.view();
  std::mt19937 rng(5);
  std::uniform_real_distribution<float> x(-1.8f, 1.8f), z(-0.3f, 2.8f);  // inside and past the domain
  std::vector<glm::vec3> p(1003);
  for (glm::vec3& q : p) q = {x(rng), x(rng), z(rng)};
  p[0] = set.volume.min, p[1] = set.volume.max;  // the far faces take the last cell
  std::vector<float> c0(p.size()), c1(p.size()), c2(p.size());
  sample_points(v, p.data(), int(p.size()), c0.data(), c1.data(), c2.data());
  for (size_t i = 0; i < p.size(); ++i) {
    float ref[3] = {0.f, 0.f, 0.f};
    sample_trilinear(v, p[i], ref);
    const float tol = 1e-4f * (1.f + std::abs(ref[0]) + std::abs(ref[1]) + std::abs(ref[2]));
    ASSERT_NEAR(c0[i], ref[0], tol) << i;
    ASSERT_NEAR(c1[i], ref[1], tol) << i;
    ASSERT_NEAR(c2[i], ref[2], tol) << i;
  }
}

// A NaN coordinate clamps to the volume's first node along its axis, one by one and in bulk
// (it once passed every clamp and indexed outside the volume), and infinities to its faces.
TEST_F(CalibrationVolumes, NonFinitePointsStayInsideTheVolume) {
  const VolumeView v = set_->sensors[0].tsdf_to_c.view();
  const float nan = std::nanf("");
  std::vector<glm::vec3> p = {{nan, 0.f, 1.f}, {0.f, nan, nan}, {INFINITY, -INFINITY, 1.f}, {nan, nan, nan}};
  std::vector<float> c0(p.size()), c1(p.size()), c2(p.size());
  sample_points(v, p.data(), int(p.size()), c0.data(), c1.data(), c2.data());
  for (size_t i = 0; i < p.size(); ++i) {
    float ref[3] = {0.f, 0.f, 0.f};
    sample_trilinear(v, p[i], ref);
    EXPECT_TRUE(std::isfinite(ref[0]) && std::isfinite(ref[1]) && std::isfinite(ref[2])) << i;
    EXPECT_FLOAT_EQ(c0[i], ref[0]) << i;
    EXPECT_FLOAT_EQ(c1[i], ref[1]) << i;
    EXPECT_FLOAT_EQ(c2[i], ref[2]) << i;
  }
  // NaN along x samples as the first node along x.
  float at_nan[3], at_min[3];
  sample_trilinear(v, {nan, 0.f, 1.f}, at_nan);
  sample_trilinear(v, {v.origin.x - 1.f, 0.f, 1.f}, at_min);
  for (int k = 0; k < 3; ++k) EXPECT_FLOAT_EQ(at_nan[k], at_min[k]);
}

// The nodes a box's samples read (what prefetch_volume_box fetches): every sample's cell lies
// inside them, and a box of NaN or infinite corners stays inside the volume.
TEST_F(CalibrationVolumes, ABoxsNodesHoldItsSamplesCells) {
  const VolumeView v = set_->sensors[2].tsdf_to_d.view();
  Box3 box{{-0.3f, -0.2f, 0.4f}, {0.35f, 0.3f, 1.9f}};
  const NodeRange r = volume_nodes(v, box);
  std::mt19937 rng(9);
  std::uniform_real_distribution<float> u(0.f, 1.f);
  for (int i = 0; i < 500; ++i) {
    const glm::vec3 p = box.min + (box.max - box.min) * glm::vec3(u(rng), u(rng), u(rng));
    const TrilinearCell c = trilinear_cell(v, p);
    const int64_t x = c.node % v.nx, y = (c.node / v.nx) % v.ny, z = c.node / (int64_t(v.nx) * v.ny);
    ASSERT_TRUE(x >= r.lo.x && x + 1 <= r.hi.x && y >= r.lo.y && y + 1 <= r.hi.y && z >= r.lo.z && z + 1 <= r.hi.z) << i;
  }
  const float nan = std::nanf("");
  for (const Box3& b : {Box3{{nan, nan, nan}, {nan, nan, nan}}, Box3{{-INFINITY, -INFINITY, -INFINITY}, {INFINITY, INFINITY, INFINITY}},
                        Box3{{50.f, 50.f, 50.f}, {60.f, 60.f, 60.f}}, Box3{{-60.f, -60.f, -60.f}, {-50.f, -50.f, -50.f}}}) {
    const NodeRange q = volume_nodes(v, b);
    EXPECT_TRUE(q.lo.x >= 0 && q.lo.y >= 0 && q.lo.z >= 0 && q.hi.x < v.nx && q.hi.y < v.ny && q.hi.z < v.nz);
    prefetch_volume_box(v, b);  // (inside the volume's data: under the sanitizers too)
  }
}

TEST(Box3, FiniteBoxOfPoints) {
  Box3 box;
  const std::vector<glm::vec3> p = {{1, -2, 3}, {-4, 5, 0.5f}, {2, 0, -6}};
  ASSERT_TRUE(finite_box(p.data(), p.size(), box));
  EXPECT_EQ(box.min, glm::vec3(-4, -2, -6));
  EXPECT_EQ(box.max, glm::vec3(2, 5, 3));
  ASSERT_TRUE(finite_box(nullptr, 0, box));
  EXPECT_EQ(box.min, glm::vec3(0.f));
  EXPECT_EQ(box.max, glm::vec3(0.f));
  std::vector<glm::vec3> q(100, glm::vec3(1.f));
  for (float bad : {std::nanf(""), INFINITY, -INFINITY}) {
    q[57].y = bad;
    Box3 b{{7, 7, 7}, {8, 8, 8}};
    EXPECT_FALSE(finite_box(q.data(), q.size(), b));
    EXPECT_EQ(b.min, glm::vec3(7.f)) << "left as it was";
    q[57].y = 1.f;
  }
  q[0].x = std::nanf("");  // the first point too
  EXPECT_FALSE(finite_box(q.data(), q.size(), box));
}

}  // namespace
}  // namespace tp
