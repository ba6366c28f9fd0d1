// Pinhole camera with OpenCV's distortion model (Brown-Conrady radial k1 k2 k3 and tangential
// p1 p2, plus the optional rational terms k4 k5 k6). Plain data and host/device functions:
// the calibration volumes are built from these, and the synthetic generator renders with them.
// Camera frame: x right, y down, z forward; pixel centres at integer coordinates.
#pragma once

#include "tp/core/hd.h"

namespace tp {

struct CameraIntrinsics {
  int width = 0;
  int height = 0;
  float fx = 0, fy = 0, cx = 0, cy = 0;
  float k[8] = {0, 0, 0, 0, 0, 0, 0, 0};  // k1 k2 p1 p2 k3 k4 k5 k6 (OpenCV order)
  // Squared normalized radius up to which the distortion polynomial is trusted (it is
  // monotonic there); beyond it points project without distortion, far outside the image.
  // Set by finalize_intrinsics().
  float max_radius2 = 1e30f;
};

TP_HD bool has_distortion(const CameraIntrinsics& c) {
  for (int i = 0; i < 8; ++i)
    if (c.k[i] != 0.f) return true;
  return false;
}

// Normalized undistorted (x/z, y/z) -> normalized distorted coordinates.
TP_HD glm::vec2 distort_normalized(const CameraIntrinsics& c, glm::vec2 p) {
  const float x = p.x, y = p.y;
  const float r2 = x * x + y * y;
  if (r2 > c.max_radius2) return p;
  const float r4 = r2 * r2, r6 = r4 * r2;
  const float radial = (1.f + c.k[0] * r2 + c.k[1] * r4 + c.k[4] * r6) /
                       (1.f + c.k[5] * r2 + c.k[6] * r4 + c.k[7] * r6);
  const float xd = x * radial + 2.f * c.k[2] * x * y + c.k[3] * (r2 + 2.f * x * x);
  const float yd = y * radial + c.k[2] * (r2 + 2.f * y * y) + 2.f * c.k[3] * x * y;
  return {xd, yd};
}

// Inverse of distort_normalized: fixed-point iterations (as OpenCV's undistortPoints) refined
// by Newton steps, so the result reprojects to well under 1e-3 pixel.
TP_HD glm::vec2 undistort_normalized(const CameraIntrinsics& c, glm::vec2 pd) {
  if (!has_distortion(c)) return pd;
  glm::vec2 p = pd;
  for (int it = 0; it < 8; ++it) {
    const float r2 = p.x * p.x + p.y * p.y;
    if (r2 > c.max_radius2) break;
    const float r4 = r2 * r2, r6 = r4 * r2;
    const float icdist = (1.f + c.k[5] * r2 + c.k[6] * r4 + c.k[7] * r6) /
                         (1.f + c.k[0] * r2 + c.k[1] * r4 + c.k[4] * r6);
    const float dx = 2.f * c.k[2] * p.x * p.y + c.k[3] * (r2 + 2.f * p.x * p.x);
    const float dy = c.k[2] * (r2 + 2.f * p.y * p.y) + 2.f * c.k[3] * p.x * p.y;
    p = glm::vec2((pd.x - dx) * icdist, (pd.y - dy) * icdist);
  }
  const float h = 1e-3f;
  for (int it = 0; it < 4; ++it) {
    const glm::vec2 f = distort_normalized(c, p) - pd;
    const glm::vec2 fx = (distort_normalized(c, p + glm::vec2(h, 0)) - distort_normalized(c, p - glm::vec2(h, 0))) / (2.f * h);
    const glm::vec2 fy = (distort_normalized(c, p + glm::vec2(0, h)) - distort_normalized(c, p - glm::vec2(0, h))) / (2.f * h);
    const float det = fx.x * fy.y - fy.x * fx.y;
    if (det == 0.f) break;
    p -= glm::vec2((fy.y * f.x - fy.x * f.y) / det, (-fx.y * f.x + fx.x * f.y) / det);
  }
  return p;
}

// Camera-frame point (z > 0) -> pixel, with distortion.
TP_HD glm::vec2 project_point(const CameraIntrinsics& c, glm::vec3 p) {
  const glm::vec2 d = distort_normalized(c, glm::vec2(p.x / p.z, p.y / p.z));
  return {c.fx * d.x + c.cx, c.fy * d.y + c.cy};
}

// Pixel and depth (z along the optical axis, metres) -> camera-frame point.
TP_HD glm::vec3 unproject_pixel(const CameraIntrinsics& c, glm::vec2 px, float z) {
  const glm::vec2 n = undistort_normalized(c, glm::vec2((px.x - c.cx) / c.fx, (px.y - c.cy) / c.fy));
  return {n.x * z, n.y * z, z};
}

// True when a pixel position lies within the image (pixel centres 0..w-1, with half a pixel
// of border on each side).
TP_HD bool in_image(const CameraIntrinsics& c, glm::vec2 px) {
  return px.x >= -0.5f && px.y >= -0.5f && px.x <= c.width - 0.5f && px.y <= c.height - 0.5f;
}

TP_HD glm::vec3 transform_point(const glm::mat4& m, glm::vec3 p) {
  return glm::vec3(m * glm::vec4(p, 1.f));
}

// Sets max_radius2: the monotonic range of the distortion, capped a margin beyond the image.
void finalize_intrinsics(CameraIntrinsics& c);

}  // namespace tp
