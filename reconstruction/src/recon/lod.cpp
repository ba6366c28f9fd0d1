#include "tp/recon/lod.h"

#include <algorithm>
#include <cmath>

namespace tp {

float projected_scale(const LodView& v, const Box3& volume, float unit_m) {
  float x0 = 1e30f, y0 = 1e30f, x1 = -1e30f, y1 = -1e30f;
  for (int c = 0; c < 8; ++c) {
    glm::vec4 q = v.clip_from_volume * glm::vec4((c & 1) ? volume.max.x : volume.min.x,
                                                 (c & 2) ? volume.max.y : volume.min.y,
                                                 (c & 4) ? volume.max.z : volume.min.z, 1.f);
    if (q.w <= 1e-3f) return INFINITY;
    float x = (q.x / q.w * 0.5f + 0.5f) * float(v.viewport_width);
    float y = (q.y / q.w * 0.5f + 0.5f) * float(v.viewport_height);
    x0 = std::min(x0, x), x1 = std::max(x1, x), y0 = std::min(y0, y), y1 = std::max(y1, y);
  }
  const float diag_px = std::hypot(x1 - x0, y1 - y0);
  const float diag_units = glm::length(volume.size()) / unit_m;
  return diag_px / diag_units;
}

LodEstimate estimate_lod(const std::vector<LodView>& views, const Box3& volume, float voxel_m, const LodParams& p) {
  LodEstimate e;
  float g = 0.f, t = 0.f;
  for (const LodView& v : views) {
    const float d = glm::length(v.eye_in_volume - volume.center());
    const float fall = 1.f / (1.f + p.alpha_falloff_per_m * d);
    const float ev = projected_scale(v, volume, voxel_m);
    const float et = projected_scale(v, volume, p.texel_m);
    e.max_pixels_per_voxel = std::max(e.max_pixels_per_voxel, ev);
    g = std::max(g, p.alpha_geometry * fall * ev);
    t = std::max(t, p.alpha_texture * fall * et);
  }
  e.geometry = std::clamp(g, p.min_lod, 1.f);
  e.texture = std::clamp(t, p.min_lod, 1.f);
  if (std::isnan(e.geometry)) e.geometry = 1.f;
  if (std::isnan(e.texture)) e.texture = 1.f;
  return e;
}

}  // namespace tp
