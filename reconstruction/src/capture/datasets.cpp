#include "tp/capture/datasets.h"

#include <algorithm>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <regex>
#include <sstream>

#include "tp/core/file_io.h"
#include "tp/core/image_codec.h"

namespace tp {

namespace fs = std::filesystem;
using nlohmann::json;

namespace {

CameraIntrinsics pinhole(int w, int h, float fx, float fy, float cx, float cy) {
  CameraIntrinsics c;
  c.width = w, c.height = h, c.fx = fx, c.fy = fy, c.cx = cx, c.cy = cy;
  finalize_intrinsics(c);
  return c;
}

Result<std::string> read_text(const std::string& path) {
  auto b = read_file(path);
  if (!b) return b.status();
  return std::string(b->begin(), b->end());
}

// A frame of one sensor from a depth PNG and an optional colour image (grey when absent).
Result<CaptureFrame> load_frame(const SensorRig& rig, uint64_t index, int64_t t_us, const std::string& depth_png,
                                const std::string& color_path) {
  CaptureFrame f;
  f.index = index;
  f.timestamp_us = t_us;
  f.sensors.resize(1);
  auto d = load_depth_png(depth_png);
  if (!d) return d.status();
  f.sensors[0].depth = std::move(*d);
  f.sensors[0].timestamp_us = t_us;
  if (color_path.empty()) {
    f.sensors[0].color = ColorImage(rig.sensors[0].color.width, rig.sensors[0].color.height, 3, 128);
  } else {
    auto c = decode_color_file(color_path);
    if (!c) return c.status();
    f.sensors[0].color = std::move(*c);
  }
  TP_RETURN_IF_ERROR(validate_frame(f, rig).with_context(depth_png));
  return f;
}

Status number_field(const json& j, const char* key, double& out, const std::string& where) {
  if (!j.contains(key) || !j[key].is_number()) return Status::error(where + ": missing number '" + key + "'");
  out = j[key].get<double>();
  return Status::ok_status();
}

// Open3D/Redwood .log trajectory: "i i i+1" then 4 rows of a camera-to-world matrix.
Result<std::vector<glm::mat4>> read_log_trajectory(const std::string& path) {
  auto text = read_text(path);
  if (!text) return text.status();
  std::istringstream in(*text);
  std::vector<glm::mat4> poses;
  long a, b, c;
  while (in >> a >> b >> c) {
    glm::mat4 m(1.f);
    for (int r = 0; r < 4; ++r)
      for (int k = 0; k < 4; ++k) {
        double v;
        if (!(in >> v)) return Status::error(path + ": truncated pose");
        m[k][r] = float(v);
      }
    poses.push_back(m);
  }
  if (poses.empty()) return Status::error(path + ": no poses");
  return poses;
}

std::string xml_value(const std::string& xml, const std::string& section, const std::string& tag) {
  size_t s = xml.find("<" + section + ">");
  if (s == std::string::npos) return {};
  size_t e = xml.find("</" + section + ">", s);
  std::string body = xml.substr(s, e == std::string::npos ? std::string::npos : e - s);
  std::smatch m;
  if (std::regex_search(body, m, std::regex("<" + tag + ">\\s*([^<]+?)\\s*</" + tag + ">"))) return m[1];
  return {};
}

}  // namespace

SensorRig single_view_rig(const CameraIntrinsics& intrinsics, glm::vec3 up_camera, float height_m, float distance_m,
                          float max_depth_m) {
  SensorRig rig;
  SensorModel s;
  s.name = "sensor0";
  s.depth = intrinsics;
  s.color = intrinsics;  // registered: colour shares the depth pixel grid
  s.min_depth_m = 0.2f;
  s.max_depth_m = max_depth_m;
  // World: z up; the camera's forward direction projected onto the floor is +y.
  glm::vec3 up = glm::normalize(up_camera);
  glm::vec3 fwd = glm::normalize(glm::vec3(0, 0, 1) - up * glm::dot(glm::vec3(0, 0, 1), up));
  glm::vec3 right = glm::cross(fwd, up);
  glm::mat3 world_from_cam_rot = glm::transpose(glm::mat3(right, fwd, up));  // rows: world axes in camera coords
  glm::mat4 m(world_from_cam_rot);
  m[3] = glm::vec4(0.f, -distance_m, height_m, 1.f);
  s.volume_from_depth = m;
  rig.sensors.push_back(s);
  return rig;
}

Result<Dataset> load_pcl_five_people(const std::string& dir) {
  auto text = read_text(dir + "/intrinsics.json");
  if (!text) return text.status();
  json j = json::parse(*text, nullptr, false);
  if (j.is_discarded()) return Status::error(dir + "/intrinsics.json: not valid JSON");
  double w, h, fx, fy, cx, cy;
  const std::string where = dir + "/intrinsics.json";
  for (auto [k, v] : {std::pair{"width", &w}, {"height", &h}, {"fx", &fx}, {"fy", &fy}, {"cx", &cx}, {"cy", &cy}})
    TP_RETURN_IF_ERROR(number_field(j, k, *v, where));
  Dataset d;
  d.name = "pcl_five_people_kinect";
  // Ground plane from PCL's people-detection test (SOURCE.md): the camera is ~1.27 m high.
  d.ground_plane_camera = {-0.0103586f, 0.997011f, 0.0765573f, -1.26614f};
  glm::vec3 n(d.ground_plane_camera);
  float height = std::abs(d.ground_plane_camera.w) / glm::length(n);
  d.rig = single_view_rig(pinhole(int(w), int(h), float(fx), float(fy), float(cx), float(cy)), -n, height, 4.0f, 10.f);
  auto f = load_frame(d.rig, 0, 0, dir + "/five_people_depth_mm.png", dir + "/five_people_color.png");
  if (!f) return f.status();
  d.frames.push_back(std::move(*f));
  return d;
}

Result<Dataset> load_pcl_image_grabber(const std::string& dir) {
  std::vector<std::string> stamps;
  std::error_code ec;
  for (const auto& e : fs::directory_iterator(dir, ec)) {
    std::string n = e.path().filename().string();
    if (n.rfind("frame_", 0) == 0 && e.path().extension() == ".xml") stamps.push_back(n.substr(6, n.size() - 10));
  }
  if (ec) return Status::error(dir + ": " + ec.message());
  if (stamps.empty()) return Status::error(dir + ": no frame_*.xml files");
  std::sort(stamps.begin(), stamps.end());
  Dataset d;
  d.name = "pcl_image_grabber_3frames";
  for (size_t i = 0; i < stamps.size(); ++i) {
    std::string base = dir + "/frame_" + stamps[i];
    auto xml = read_text(base + ".xml");
    if (!xml) return xml.status();
    if (i == 0) {
      float v[4];
      const char* tags[4] = {"focal_length_x", "focal_length_y", "principal_point_x", "principal_point_y"};
      for (int k = 0; k < 4; ++k) {
        std::string s = xml_value(*xml, "depth", tags[k]);
        if (s.empty()) return Status::error(base + ".xml: missing depth/" + tags[k]);
        v[k] = std::stof(s);
      }
      // Depth is registered to rgb, 640x480 (SOURCE.md); a level camera 1 m above the floor.
      d.rig = single_view_rig(pinhole(640, 480, v[0], v[1], v[2], v[3]), {0, -1, 0}, 1.0f, 2.0f, 10.f);
    }
    // Time stamps from the file names, e.g. 20121214T142255.814212 -> microseconds of the day.
    int hh = std::stoi(stamps[i].substr(9, 2)), mm = std::stoi(stamps[i].substr(11, 2));
    double ss = std::stod(stamps[i].substr(13));
    int64_t t = int64_t(((hh * 60 + mm) * 60 + ss) * 1e6);
    auto f = load_frame(d.rig, i, t, base + "_depth_mm.png", base + "_rgb.png");
    if (!f) return f.status();
    d.frames.push_back(std::move(*f));
  }
  return d;
}

Result<Dataset> load_vcl3d_realsense(const std::string& dir) {
  // Factory intrinsics of device M11 at 1280x720 divided by 2, as the data set's own loader
  // does (SOURCE.md): fx = fy = 481.940, cx = 315.164, cy = 174.970, 640x360, no distortion.
  auto text = read_text(dir + "/device_repository.json");
  if (!text) return text.status();
  json j = json::parse(*text, nullptr, false);
  if (j.is_discarded() || !j.is_array()) return Status::error(dir + "/device_repository.json: not a JSON array");
  float fx = 0, fy = 0, cx = 0, cy = 0;
  for (const json& dev : j) {
    if (dev.value("Device", "") != "M11") continue;
    for (const json& e : dev.value("Depth Intrinsics", json::array())) {
      if (!e.contains("1280x720")) continue;
      const json& k = e["1280x720"];
      if (!k.is_array() || k.size() != 9) break;
      fx = k[0].get<float>() / 2, cx = k[2].get<float>() / 2, fy = k[4].get<float>() / 2, cy = k[5].get<float>() / 2;
    }
  }
  if (fx <= 0) return Status::error(dir + "/device_repository.json: no 1280x720 depth intrinsics for device M11");
  Dataset d;
  d.name = "vcl3d_realsense_d415_person";
  d.rig = single_view_rig(pinhole(640, 360, fx, fy, cx, cy), {0, -1, 0}, 1.2f, 2.0f, 10.f);
  for (int i = 0; i < 2; ++i) {
    auto f = load_frame(d.rig, uint64_t(i), int64_t(i) * 33333, dir + "/0_M11_depth_" + std::to_string(i) + ".png", "");
    if (!f) return f.status();
    d.frames.push_back(std::move(*f));
  }
  return d;
}

Result<Dataset> load_open3d_redwood(const std::string& dir) {
  auto text = read_text(dir + "/camera_primesense.json");
  if (!text) return text.status();
  json j = json::parse(*text, nullptr, false);
  const std::string where = dir + "/camera_primesense.json";
  if (j.is_discarded() || !j.contains("intrinsic_matrix") || !j["intrinsic_matrix"].is_array() ||
      j["intrinsic_matrix"].size() != 9)
    return Status::error(where + ": needs a 9-element intrinsic_matrix");
  const json& k = j["intrinsic_matrix"];  // column-major
  int w = j.value("width", 640), h = j.value("height", 480);
  Dataset d;
  d.name = "open3d_sample_redwood_rgbd_5";
  d.rig = single_view_rig(pinhole(w, h, k[0].get<float>(), k[4].get<float>(), k[6].get<float>(), k[7].get<float>()),
                          {0, -1, 0}, 1.3f, 2.0f, 10.f);
  auto poses = read_log_trajectory(dir + "/odometry.log");
  if (!poses) return poses.status();
  auto match = read_text(dir + "/rgbd.match");
  if (!match) return match.status();
  std::istringstream in(*match);
  std::string depth, color;
  uint64_t i = 0;
  while (in >> depth >> color) {
    auto f = load_frame(d.rig, i, int64_t(i) * 33333, dir + "/" + depth, dir + "/" + color);
    if (!f) return f.status();
    d.frames.push_back(std::move(*f));
    ++i;
  }
  if (d.frames.empty()) return Status::error(dir + "/rgbd.match: no frames");
  if (poses->size() < d.frames.size()) return Status::error(dir + "/odometry.log: fewer poses than frames");
  poses->resize(d.frames.size());
  d.world_from_camera = std::move(*poses);
  return d;
}

Result<Dataset> load_dataset(const std::string& dir) {
  if (fs::exists(dir + "/five_people_depth_mm.png")) return load_pcl_five_people(dir);
  if (fs::exists(dir + "/device_repository.json")) return load_vcl3d_realsense(dir);
  if (fs::exists(dir + "/camera_primesense.json")) return load_open3d_redwood(dir);
  if (fs::exists(dir)) {
    std::error_code ec;
    for (const auto& e : fs::directory_iterator(dir, ec))
      if (e.path().extension() == ".xml") return load_pcl_image_grabber(dir);
  }
  return Status::error(dir + ": not a known data set folder");
}

}  // namespace tp
