// Triangle scan conversion shared by every rasterizing stage (the synthetic sensors, texture
// footprints): a triangle given at "sample space" positions covers pixel (x, y) when the
// pixel's sample position lies inside it. Plain pinhole rasterization uses the pixel centre as
// sample position; a distorted camera uses each pixel's undistorted ray, which makes the
// result exact for any lens model.
#pragma once

#include <algorithm>
#include <cmath>

#include "tp/core/hd.h"

namespace tp {

struct PixelBox {
  int x0, y0, x1, y1;  // inclusive
};

// (The scalar forms serve loops vectorized across triangles, where glm vectors stop GCC.)
TP_HD float edge_function(float ax, float ay, float bx, float by, float px, float py) {
  return (bx - ax) * (py - ay) - (by - ay) * (px - ax);
}
TP_HD float edge_function(glm::vec2 a, glm::vec2 b, glm::vec2 p) { return edge_function(a.x, a.y, b.x, b.y, p.x, p.y); }

// Top-left rule: edge p -> q of a counter-clockwise triangle owns the pixels exactly on it
// when it is a "top" or "left" edge. (int, no branch: vectorizes)
TP_HD int edge_owns(float px, float py, float qx, float qy) { return int(qy > py) | (int(qy == py) & int(qx < px)); }
TP_HD bool edge_owns(glm::vec2 p, glm::vec2 q) { return edge_owns(p.x, p.y, q.x, q.y) != 0; }

// Calls f(x, y, l0, l1, l2) for every pixel of `box` whose sample position s(x, y) lies in
// triangle (a, b, c); l are the screen-space barycentric weights (sum 1). Edges shared by two
// triangles are covered once (top-left rule on the sample positions). Either winding.
template <class SamplePos, class F>
TP_HD void rasterize_triangle(glm::vec2 a, glm::vec2 b, glm::vec2 c, PixelBox box, SamplePos&& s, F&& f) {
  float area = edge_function(a, b, c);
  if (!(std::abs(area) > 1e-20f)) return;
  const bool swapped = area < 0;
  if (swapped) {  // make it counter-clockwise in sample space
    glm::vec2 t = b;
    b = c;
    c = t;
    area = -area;
  }
  const float inv_area = 1.f / area;
  const bool o0 = edge_owns(b, c), o1 = edge_owns(c, a), o2 = edge_owns(a, b);
  for (int y = box.y0; y <= box.y1; ++y)
    for (int x = box.x0; x <= box.x1; ++x) {
      const glm::vec2 p = s(x, y);
      const float w0 = edge_function(b, c, p), w1 = edge_function(c, a, p), w2 = edge_function(a, b, p);
      if (w0 < 0 || w1 < 0 || w2 < 0) continue;
      if ((w0 == 0 && !o0) || (w1 == 0 && !o1) || (w2 == 0 && !o2)) continue;
      // Report weights in the caller's vertex order.
      if (swapped)
        f(x, y, w0 * inv_area, w2 * inv_area, w1 * inv_area);
      else
        f(x, y, w0 * inv_area, w1 * inv_area, w2 * inv_area);
    }
}

// One axis of a pixel box: the pixels first..last whose coordinate lies in [lo, hi], clipped to
// 0..size - 1 (empty when first > last). The bounds are clamped just outside the image before
// the conversions, which changes no range and keeps them defined for any finite value.
// (Scalar, for loops vectorized across triangles too.)
TP_HD void pixel_range(float lo, float hi, int size, int& first, int& last) {
  const float outside = float(size) + 1.f;
  lo = std::min(std::max(lo, -1.f), outside);
  hi = std::min(std::max(hi, -1.f), outside);
  first = std::max(0, int(std::ceil(lo)));
  last = std::min(size - 1, int(std::floor(hi)));
}

// The pixel box of a triangle given in pixel coordinates, clipped to a width x height image.
TP_HD bool triangle_pixel_box(glm::vec2 a, glm::vec2 b, glm::vec2 c, int width, int height, PixelBox& box) {
  pixel_range(std::min(a.x, std::min(b.x, c.x)), std::max(a.x, std::max(b.x, c.x)), width, box.x0, box.x1);
  pixel_range(std::min(a.y, std::min(b.y, c.y)), std::max(a.y, std::max(b.y, c.y)), height, box.y0, box.y1);
  return box.x0 <= box.x1 && box.y0 <= box.y1;
}

}  // namespace tp
