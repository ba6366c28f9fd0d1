// The sensor model of a site: for each RGBD sensor the depth and colour intrinsics, the rigid
// depth-to-colour and depth-to-volume extrinsics and the valid depth range; plus the capture
// volume. Loaded from and saved to JSON (docs/formats.md, "Sensor rig JSON"), validated.
#pragma once

#include <string>
#include <vector>

#include "tp/calib/camera_model.h"
#include "tp/core/status.h"

namespace tp {

struct Box3 {
  glm::vec3 min{0.f};
  glm::vec3 max{0.f};
  glm::vec3 size() const { return max - min; }
  glm::vec3 center() const { return 0.5f * (min + max); }
  bool contains(glm::vec3 p) const {
    return p.x >= min.x && p.y >= min.y && p.z >= min.z && p.x <= max.x && p.y <= max.y && p.z <= max.z;
  }
};
// The box of n points (zero for none) into `box`; false, and `box` left as it was, when one of
// them is not finite. Vectorized across the points.
bool finite_box(const glm::vec3* p, size_t n, Box3& box);

// The default capture volume of the paper's lab: 3 x 3 x 2.5 m, z up, origin on the floor.
inline Box3 default_capture_volume() { return Box3{{-1.5f, -1.5f, 0.f}, {1.5f, 1.5f, 2.5f}}; }

struct SensorModel {
  std::string name;
  std::string serial;
  CameraIntrinsics depth;
  CameraIntrinsics color;
  glm::mat4 color_from_depth{1.f};
  glm::mat4 volume_from_depth{1.f};
  float min_depth_m = 0.25f;
  float max_depth_m = 6.0f;

  glm::mat4 depth_from_volume() const;
  glm::mat4 color_from_volume() const;
  glm::vec3 position_in_volume() const { return glm::vec3(volume_from_depth[3]); }
};

struct SensorRig {
  Box3 volume = default_capture_volume();
  std::vector<SensorModel> sensors;
};

// Checks everything a consumer relies on: sizes, finite values, positive focal lengths,
// rigid (orthonormal, non-singular) extrinsics, a valid depth range and volume.
Status validate_rig(const SensorRig& rig);

Result<SensorRig> parse_rig_json(const std::string& text);
std::string rig_to_json(const SensorRig& rig);
Result<SensorRig> load_rig_json(const std::string& path);
Status save_rig_json(const std::string& path, const SensorRig& rig);

// Checks that a matrix is finite and rigid (rotation + translation), with a clear message.
Status validate_rigid(const glm::mat4& m, const std::string& what);

// Builds a rigid transform whose camera (OpenCV axes) sits at `eye` looking at `target`,
// with `up` the world's up direction: the result maps camera coordinates to world.
glm::mat4 world_from_camera_look_at(glm::vec3 eye, glm::vec3 target, glm::vec3 up);

}  // namespace tp
