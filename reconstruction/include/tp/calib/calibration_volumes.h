// The four calibration volume types of the paper's section 4 / Fig. 5, per sensor:
//   C_d->tsdf : depth pixel (u, v) and depth z      -> capture-volume position (x, y, z)
//   C_d->c    : depth pixel (u, v) and depth z      -> colour pixel and colour-camera depth
//   C_tsdf->d : capture-volume position             -> depth pixel and depth (u, v, z)
//   C_tsdf->c : capture-volume position             -> colour pixel and colour-camera depth
// C_d->c, C_tsdf->d and C_tsdf->c store homogeneous pixels (u*z, v*z, z): for a pinhole
// these are linear in the position (bilinear in (u, z) for C_d->c), so trilinear
// interpolation is exact up to the distortion terms and a coarse grid reaches sub-0.1-pixel
// accuracy (docs/formats.md has the numbers).
#pragma once

#include <string>
#include <vector>

#include "tp/calib/calibration_volume.h"
#include "tp/calib/sensor_model.h"
#include "tp/core/file_io.h"
#include "tp/core/status.h"

namespace tp {

struct CalibrationResolution {
  float volume_cell_m = 0.04f;  // node spacing of C_tsdf->d and C_tsdf->c over the capture volume
  int depth_pixel_step = 8;     // node spacing, in depth pixels, of C_d->tsdf and C_d->c
  int depth_nodes = 48;         // nodes along depth of C_d->tsdf and C_d->c
};

struct SensorCalibration {
  CalibrationVolume d_to_tsdf;  // 3 channels; domain (u, v, z_m)
  CalibrationVolume d_to_c;     // 3 channels (uc zc, vc zc, zc); domain (u, v, z_m)
  CalibrationVolume tsdf_to_d;  // 3 channels (u z, v z, z); domain = capture volume
  CalibrationVolume tsdf_to_c;  // 3 channels (uc zc, vc zc, zc); domain = capture volume
};

struct CalibrationSet {
  CalibrationResolution resolution;
  Box3 volume;
  std::vector<SensorCalibration> sensors;
};

// Builds all volumes of every sensor from the sensor model (in parallel).
CalibrationSet build_calibration(const SensorRig& rig, const CalibrationResolution& res = {});

// What a client needs: every sensor's C_tsdf->c (texture coordinates); the other three
// volumes are reduced to 2 x 2 x 2 nodes over their domains (placeholders a client never
// samples), which makes the per-connection transfer about a quarter of the full set.
CalibrationSet client_calibration(const CalibrationSet& full);

// The binary calibration file (docs/formats.md, "Calibration volume file"): zstd-compressed.
Bytes serialize_calibration(const CalibrationSet& set, int zstd_level = 3);
Result<CalibrationSet> parse_calibration(const uint8_t* data, size_t size);
Status save_calibration(const std::string& path, const CalibrationSet& set);
Result<CalibrationSet> load_calibration(const std::string& path);

// Worst and mean errors of every volume type against direct projection through the model,
// over random points of the capture volume (and of each depth camera's (u, v, z) domain)
// that the sensor actually sees.
struct VolumeAccuracy {
  double max_px = 0, mean_px = 0;  // pixel error (C_d->c, C_tsdf->d, C_tsdf->c, and the inverse)
  double max_mm = 0, mean_mm = 0;  // metric error (C_d->tsdf position; depth of the others)
  int samples = 0;
};
struct SensorAccuracy {
  VolumeAccuracy d_to_tsdf, d_to_c, tsdf_to_d, tsdf_to_c, inverse;  // inverse: C_tsdf->d(C_d->tsdf(u, v, z))
};
std::vector<SensorAccuracy> measure_calibration_accuracy(const SensorRig& rig, const CalibrationSet& set,
                                                          int samples_per_sensor = 20000, uint32_t seed = 1);

// A 3-channel volume sampled at n points, vectorized across the points (the same values as
// sample_trilinear): out[k][i] is channel k at p[i].
void sample_points(const VolumeView& v, const glm::vec3* p, int n, float* out0, float* out1, float* out2);

// Fetches the nodes of the cells that the points of `box` fall in (3 channels) into the cache,
// row by row: for a stage that samples scattered points of a region of a volume that no other
// stage of the frame keeps cached (sample_points then hits instead of waiting on each cell).
// Below kPrefetchPoints samples the sweep does not pay. The nodes are volume_nodes(v, box).
struct NodeRange {
  glm::ivec3 lo{0}, hi{-1};  // inclusive; empty when hi < lo
};
NodeRange volume_nodes(const VolumeView& v, const Box3& box);
void prefetch_volume_box(const VolumeView& v, const Box3& box);
constexpr size_t kPrefetchPoints = 4096;

// --- lookups (host and device) ---

TP_HD glm::vec3 lookup_depth_to_volume(const VolumeView& v, glm::vec2 px, float z) {
  float o[3] = {0.f, 0.f, 0.f};
  sample_trilinear(v, glm::vec3(px, z), o);
  return {o[0], o[1], o[2]};
}

// Samples a homogeneous-pixel volume (C_d->c, C_tsdf->d, C_tsdf->c) at its domain point q
// and returns (u, v, z); z <= 0 means behind the camera (u, v are then invalid).
TP_HD glm::vec3 lookup_pixel(const VolumeView& v, glm::vec3 q) {
  float o[3] = {0.f, 0.f, 0.f};
  sample_trilinear(v, q, o);
  if (o[2] <= 1e-6f) return {0.f, 0.f, o[2]};
  return {o[0] / o[2], o[1] / o[2], o[2]};
}

// C_tsdf->d / C_tsdf->c: capture-volume position -> (u, v, z) of that camera.
TP_HD glm::vec3 lookup_volume_to_pixel(const VolumeView& v, glm::vec3 p) { return lookup_pixel(v, p); }

// C_d->c: depth pixel and depth -> (uc, vc, zc) of the colour camera.
TP_HD glm::vec3 lookup_depth_to_color(const VolumeView& v, glm::vec2 px, float z) {
  return lookup_pixel(v, glm::vec3(px, z));
}

// The homogeneous value stored at a volume node: distorted projection times depth.
TP_HD glm::vec3 homogeneous_pixel(const CameraIntrinsics& c, glm::vec3 p_cam) {
  if (p_cam.z > 1e-6f) {
    const glm::vec2 px = project_point(c, p_cam);
    return {px.x * p_cam.z, px.y * p_cam.z, p_cam.z};
  }
  // Behind the camera: the pinhole's homogeneous value, continuous with the front.
  return {c.fx * p_cam.x + c.cx * p_cam.z, c.fy * p_cam.y + c.cy * p_cam.z, p_cam.z};
}

}  // namespace tp
