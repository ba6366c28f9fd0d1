#include "tp/calib/sensor_model.h"

#include <cfloat>
#include <cmath>
#include <glm/gtc/matrix_inverse.hpp>
#include <nlohmann/json.hpp>

#include "tp/core/file_io.h"
#include "tp/core/vectorize.h"

namespace tp {

TP_CLONES bool finite_box(const glm::vec3* p, size_t n, Box3& box) {
  if (n == 0) {
    box = Box3{};
    return true;
  }
  const float* f = &p[0].x;
  float x0 = f[0], y0 = f[1], z0 = f[2], x1 = f[0], y1 = f[1], z1 = f[2];
  int bad = 0;
#pragma omp simd reduction(min : x0, y0, z0) reduction(max : x1, y1, z1) reduction(| : bad)
  for (size_t i = 0; i < n; ++i) {
    const float x = f[3 * i], y = f[3 * i + 1], z = f[3 * i + 2];
    // (false for NaN and the infinities)
    bad |= int(!(std::abs(x) <= FLT_MAX)) | int(!(std::abs(y) <= FLT_MAX)) | int(!(std::abs(z) <= FLT_MAX));
    x0 = std::min(x0, x), y0 = std::min(y0, y), z0 = std::min(z0, z);
    x1 = std::max(x1, x), y1 = std::max(y1, y), z1 = std::max(z1, z);
  }
  if (bad) return false;
  box.min = {x0, y0, z0};
  box.max = {x1, y1, z1};
  return true;
}

using nlohmann::json;

glm::mat4 SensorModel::depth_from_volume() const { return glm::affineInverse(volume_from_depth); }
glm::mat4 SensorModel::color_from_volume() const { return color_from_depth * depth_from_volume(); }

Status validate_rigid(const glm::mat4& m, const std::string& what) {
  for (int c = 0; c < 4; ++c)
    for (int r = 0; r < 4; ++r)
      if (!std::isfinite(m[c][r])) return Status::error(what + ": matrix has a non-finite value");
  if (std::abs(m[0][3]) > 1e-6f || std::abs(m[1][3]) > 1e-6f || std::abs(m[2][3]) > 1e-6f ||
      std::abs(m[3][3] - 1.f) > 1e-6f)
    return Status::error(what + ": last row must be 0 0 0 1");
  glm::mat3 r(m);
  float det = glm::determinant(r);
  if (std::abs(det) < 1e-6f) return Status::error(what + ": rotation is singular");
  if (det < 0) return Status::error(what + ": rotation is a reflection (determinant < 0)");
  glm::mat3 rtr = glm::transpose(r) * r;
  for (int c = 0; c < 3; ++c)
    for (int rr = 0; rr < 3; ++rr)
      if (std::abs(rtr[c][rr] - (c == rr ? 1.f : 0.f)) > 1e-3f)
        return Status::error(what + ": rotation is not orthonormal");
  return Status::ok_status();
}

namespace {

Status validate_intrinsics(const CameraIntrinsics& c, const std::string& what) {
  if (c.width <= 0 || c.height <= 0 || c.width > 16384 || c.height > 16384)
    return Status::error(what + ": image size must be 1..16384 pixels");
  for (float v : {c.fx, c.fy, c.cx, c.cy})
    if (!std::isfinite(v)) return Status::error(what + ": non-finite intrinsic");
  if (c.fx <= 0 || c.fy <= 0) return Status::error(what + ": focal lengths must be positive");
  if (c.cx < -c.width || c.cx > 2 * c.width || c.cy < -c.height || c.cy > 2 * c.height)
    return Status::error(what + ": principal point far outside the image");
  for (float k : c.k)
    if (!std::isfinite(k)) return Status::error(what + ": non-finite distortion coefficient");
  // The distortion must stay invertible over the whole image.
  CameraIntrinsics f = c;
  finalize_intrinsics(f);
  for (float u : {-0.5f, c.width - 0.5f})
    for (float v : {-0.5f, c.height - 0.5f}) {
      glm::vec2 n = undistort_normalized(f, {(u - c.cx) / c.fx, (v - c.cy) / c.fy});
      if (glm::dot(n, n) > f.max_radius2)
        return Status::error(what + ": distortion is not invertible over the image (it folds)");
      glm::vec2 back = distort_normalized(f, n);
      float err = std::hypot((back.x * c.fx + c.cx) - u, (back.y * c.fy + c.cy) - v);
      if (!(err < 0.01f)) return Status::error(what + ": distortion is not invertible over the image");
    }
  return Status::ok_status();
}

Status get_number(const json& j, const char* key, double& out, const std::string& what) {
  auto it = j.find(key);
  if (it == j.end()) return Status::error(what + ": missing field '" + key + "'");
  if (!it->is_number()) return Status::error(what + ": field '" + key + "' must be a number");
  out = it->get<double>();
  if (!std::isfinite(out)) return Status::error(what + ": field '" + key + "' is not finite");
  return Status::ok_status();
}

Status parse_vec3(const json& j, const char* key, glm::vec3& out, const std::string& what) {
  auto it = j.find(key);
  if (it == j.end()) return Status::error(what + ": missing field '" + key + "'");
  if (!it->is_array() || it->size() != 3) return Status::error(what + ": '" + key + "' must be 3 numbers");
  for (int i = 0; i < 3; ++i) {
    if (!(*it)[i].is_number()) return Status::error(what + ": '" + key + "' must be 3 numbers");
    out[i] = (*it)[i].get<float>();
  }
  return Status::ok_status();
}

// Matrices are written row-major as 4 rows of 4 numbers, the way people read them.
Status parse_mat4(const json& j, const char* key, glm::mat4& out, const std::string& what) {
  auto it = j.find(key);
  if (it == j.end()) return Status::error(what + ": missing field '" + key + "'");
  const std::string bad = what + ": '" + key + "' must be 4 rows of 4 numbers";
  if (!it->is_array() || it->size() != 4) return Status::error(bad);
  for (int r = 0; r < 4; ++r) {
    const json& row = (*it)[r];
    if (!row.is_array() || row.size() != 4) return Status::error(bad);
    for (int c = 0; c < 4; ++c) {
      if (!row[c].is_number()) return Status::error(bad);
      out[c][r] = row[c].get<float>();
    }
  }
  return Status::ok_status();
}

json mat4_json(const glm::mat4& m) {
  json rows = json::array();
  for (int r = 0; r < 4; ++r) rows.push_back({m[0][r], m[1][r], m[2][r], m[3][r]});
  return rows;
}

Status parse_intrinsics(const json& j, const char* key, CameraIntrinsics& c, const std::string& what0) {
  std::string what = what0 + "." + key;
  auto it = j.find(key);
  if (it == j.end()) return Status::error(what0 + ": missing field '" + key + "'");
  if (!it->is_object()) return Status::error(what + ": must be an object");
  double w, h, fx, fy, cx, cy;
  TP_RETURN_IF_ERROR(get_number(*it, "width", w, what));
  TP_RETURN_IF_ERROR(get_number(*it, "height", h, what));
  TP_RETURN_IF_ERROR(get_number(*it, "fx", fx, what));
  TP_RETURN_IF_ERROR(get_number(*it, "fy", fy, what));
  TP_RETURN_IF_ERROR(get_number(*it, "cx", cx, what));
  TP_RETURN_IF_ERROR(get_number(*it, "cy", cy, what));
  if (w != std::floor(w) || h != std::floor(h)) return Status::error(what + ": width/height must be integers");
  c.width = static_cast<int>(std::clamp(w, -1.0, 1e6));
  c.height = static_cast<int>(std::clamp(h, -1.0, 1e6));
  c.fx = float(fx), c.fy = float(fy), c.cx = float(cx), c.cy = float(cy);
  for (float& k : c.k) k = 0.f;
  if (auto d = it->find("distortion"); d != it->end()) {
    if (!d->is_array() || d->size() > 8)
      return Status::error(what + ": 'distortion' must be up to 8 numbers (k1 k2 p1 p2 k3 k4 k5 k6)");
    for (size_t i = 0; i < d->size(); ++i) {
      if (!(*d)[i].is_number()) return Status::error(what + ": 'distortion' must hold numbers");
      c.k[i] = (*d)[i].get<float>();
    }
  }
  TP_RETURN_IF_ERROR(validate_intrinsics(c, what));
  finalize_intrinsics(c);
  return Status::ok_status();
}

json intrinsics_json(const CameraIntrinsics& c) {
  json d = json::array();
  int n = 8;
  while (n > 0 && c.k[n - 1] == 0.f) --n;
  for (int i = 0; i < std::max(n, 5); ++i) d.push_back(c.k[i]);
  return {{"width", c.width}, {"height", c.height}, {"fx", c.fx}, {"fy", c.fy},
          {"cx", c.cx},       {"cy", c.cy},         {"distortion", d}};
}

}  // namespace

Status validate_rig(const SensorRig& rig) {
  for (int i = 0; i < 3; ++i)
    if (!std::isfinite(rig.volume.min[i]) || !std::isfinite(rig.volume.max[i]) ||
        !(rig.volume.min[i] < rig.volume.max[i]))
      return Status::error("volume: min must be below max on every axis, all finite");
  if (rig.sensors.empty()) return Status::error("rig has no sensors");
  if (rig.sensors.size() > 64) return Status::error("rig has more than 64 sensors");
  for (size_t i = 0; i < rig.sensors.size(); ++i) {
    const SensorModel& s = rig.sensors[i];
    std::string what = "sensors[" + std::to_string(i) + "]";
    TP_RETURN_IF_ERROR(validate_intrinsics(s.depth, what + ".depth"));
    TP_RETURN_IF_ERROR(validate_intrinsics(s.color, what + ".color"));
    TP_RETURN_IF_ERROR(validate_rigid(s.color_from_depth, what + ".color_from_depth"));
    TP_RETURN_IF_ERROR(validate_rigid(s.volume_from_depth, what + ".volume_from_depth"));
    if (!std::isfinite(s.min_depth_m) || !std::isfinite(s.max_depth_m) || !(s.min_depth_m > 0) ||
        !(s.min_depth_m < s.max_depth_m) || s.max_depth_m > 65.f)
      return Status::error(what + ".depth_range_m: need 0 < min < max <= 65 m");
    // Depth codes end at 65.5 m, where a pixel seen free lies (kPackedFree): integration takes
    // it as a depth past every voxel.
    const glm::vec3 origin(s.volume_from_depth[3]);
    for (int c = 0; c < 8; ++c) {
      const glm::vec3 corner((c & 1) ? rig.volume.max.x : rig.volume.min.x, (c & 2) ? rig.volume.max.y : rig.volume.min.y,
                             (c & 4) ? rig.volume.max.z : rig.volume.min.z);
      if (glm::length(corner - origin) > 60.f) return Status::error(what + ": the capture volume reaches farther than 60 m from it");
    }
  }
  return Status::ok_status();
}

Result<SensorRig> parse_rig_json(const std::string& text) {
  json j = json::parse(text, nullptr, /*allow_exceptions=*/false);
  if (j.is_discarded()) return Status::error("not valid JSON");
  if (!j.is_object()) return Status::error("rig JSON must be an object");
  auto format = j.find("format");
  if (format == j.end() || !format->is_string() || format->get<std::string>() != "tp.rig.v1")
    return Status::error("rig JSON: 'format' must be \"tp.rig.v1\"");
  SensorRig rig;
  auto vol = j.find("volume");
  if (vol == j.end() || !vol->is_object()) return Status::error("rig JSON: missing object 'volume'");
  TP_RETURN_IF_ERROR(parse_vec3(*vol, "min", rig.volume.min, "volume"));
  TP_RETURN_IF_ERROR(parse_vec3(*vol, "max", rig.volume.max, "volume"));
  auto sensors = j.find("sensors");
  if (sensors == j.end() || !sensors->is_array()) return Status::error("rig JSON: missing array 'sensors'");
  for (size_t i = 0; i < sensors->size(); ++i) {
    const json& js = (*sensors)[i];
    std::string what = "sensors[" + std::to_string(i) + "]";
    if (!js.is_object()) return Status::error(what + ": must be an object");
    SensorModel s;
    s.name = "sensor" + std::to_string(i);
    if (auto n = js.find("name"); n != js.end()) {
      if (!n->is_string()) return Status::error(what + ": 'name' must be a string");
      s.name = n->get<std::string>();
    }
    if (auto n = js.find("serial"); n != js.end()) {
      if (!n->is_string()) return Status::error(what + ": 'serial' must be a string");
      s.serial = n->get<std::string>();
    }
    TP_RETURN_IF_ERROR(parse_intrinsics(js, "depth", s.depth, what));
    TP_RETURN_IF_ERROR(parse_intrinsics(js, "color", s.color, what));
    TP_RETURN_IF_ERROR(parse_mat4(js, "color_from_depth", s.color_from_depth, what));
    TP_RETURN_IF_ERROR(parse_mat4(js, "volume_from_depth", s.volume_from_depth, what));
    auto range = js.find("depth_range_m");
    if (range == js.end()) return Status::error(what + ": missing field 'depth_range_m'");
    if (!range->is_array() || range->size() != 2 || !(*range)[0].is_number() || !(*range)[1].is_number())
      return Status::error(what + ": 'depth_range_m' must be [min, max]");
    s.min_depth_m = (*range)[0].get<float>();
    s.max_depth_m = (*range)[1].get<float>();
    rig.sensors.push_back(std::move(s));
  }
  TP_RETURN_IF_ERROR(validate_rig(rig));
  return rig;
}

std::string rig_to_json(const SensorRig& rig) {
  json j;
  j["format"] = "tp.rig.v1";
  j["volume"] = {{"min", {rig.volume.min.x, rig.volume.min.y, rig.volume.min.z}},
                 {"max", {rig.volume.max.x, rig.volume.max.y, rig.volume.max.z}}};
  json sensors = json::array();
  for (const SensorModel& s : rig.sensors) {
    sensors.push_back({{"name", s.name},
                       {"serial", s.serial},
                       {"depth", intrinsics_json(s.depth)},
                       {"color", intrinsics_json(s.color)},
                       {"color_from_depth", mat4_json(s.color_from_depth)},
                       {"volume_from_depth", mat4_json(s.volume_from_depth)},
                       {"depth_range_m", {s.min_depth_m, s.max_depth_m}}});
  }
  j["sensors"] = sensors;
  return j.dump(2) + "\n";
}

Result<SensorRig> load_rig_json(const std::string& path) {
  auto bytes = read_file(path);
  if (!bytes) return bytes.status();
  auto rig = parse_rig_json(std::string(bytes->begin(), bytes->end()));
  if (!rig) return rig.status().with_context(path);
  return rig;
}

Status save_rig_json(const std::string& path, const SensorRig& rig) {
  TP_RETURN_IF_ERROR(validate_rig(rig).with_context(path));
  std::string text = rig_to_json(rig);
  return write_file(path, text.data(), text.size());
}

glm::mat4 world_from_camera_look_at(glm::vec3 eye, glm::vec3 target, glm::vec3 up) {
  glm::vec3 z = glm::normalize(target - eye);        // forward
  glm::vec3 side = glm::cross(z, up);
  if (glm::length(side) < 1e-4f) side = glm::cross(z, glm::vec3(0, 1, 0));  // looking along up
  glm::vec3 x = glm::normalize(side);                // right (camera y points down)
  glm::vec3 y = glm::cross(z, x);                    // down
  glm::mat4 m(1.f);
  m[0] = glm::vec4(x, 0.f);
  m[1] = glm::vec4(y, 0.f);
  m[2] = glm::vec4(z, 0.f);
  m[3] = glm::vec4(eye, 1.f);
  return m;
}

}  // namespace tp
