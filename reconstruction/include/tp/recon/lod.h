// Level-of-detail estimation (section 4.1, eq. 1): l = min(1, alpha * max_i E(V, f_i)), where
// E is the projected screen-space size of the capture volume V for view f_i, measured here in
// pixels per finest voxel along the volume's projected diagonal (so alpha = 0.5 asks for one
// finest voxel per two pixels). Separate factors for geometry (voxels) and texture (colour
// texels); alpha may fall off with distance.
#pragma once

#include <vector>

#include "tp/calib/sensor_model.h"

namespace tp {

struct LodParams {
  float alpha_geometry = 0.5f;
  float alpha_texture = 1.0f;
  float alpha_falloff_per_m = 0.f;  // alpha(d) = alpha / (1 + falloff * d), d = eye to volume centre
  float min_lod = 0.05f;
  float texel_m = 0.004f;           // colour texel footprint on the subject at full resolution
};

struct LodView {
  glm::mat4 clip_from_volume{1.f};
  glm::vec3 eye_in_volume{0.f};
  int viewport_width = 0, viewport_height = 0;
};

struct LodEstimate {
  float geometry = 1.f;
  float texture = 1.f;
  float max_pixels_per_voxel = 0.f;  // max_i E(V, f_i)
};

// Pixels per unit length `unit_m` of volume diagonal, as seen by one view (infinite when a
// corner is behind or at the eye).
float projected_scale(const LodView& view, const Box3& volume, float unit_m);

LodEstimate estimate_lod(const std::vector<LodView>& views, const Box3& volume, float voxel_m, const LodParams& p);

}  // namespace tp
