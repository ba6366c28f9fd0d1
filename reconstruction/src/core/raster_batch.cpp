#include "tp/core/raster_batch.h"

#include "tp/core/raster.h"
#include "tp/core/vectorize.h"

namespace tp {

TP_CLONES void cover_small_triangles(CoverBatch& cb, int n) {
  // (raster.h's scalar forms, not glm vectors, and the texel loop unrolled: GCC vectorizes only
  // a single loop)
#pragma omp simd
  for (int j = 0; j < n; ++j) {
    const float ax = cb.ax[j], ay = cb.ay[j];
    const float area0 = edge_function(ax, ay, cb.bx[j], cb.by[j], cb.cx[j], cb.cy[j]);
    const int swapped = area0 < 0.f;
    // Counter-clockwise in texel space.
    const float bx = swapped ? cb.cx[j] : cb.bx[j], by = swapped ? cb.cy[j] : cb.by[j];
    const float cx = swapped ? cb.bx[j] : cb.cx[j], cy = swapped ? cb.by[j] : cb.cy[j];
    const float area = swapped ? -area0 : area0;
    const int ok = area > 1e-20f;
    const float inv_area = 1.f / (ok ? area : 1.f);
    const int o0 = edge_owns(bx, by, cx, cy), o1 = edge_owns(cx, cy, ax, ay), o2 = edge_owns(ax, ay, bx, by);
    const int x0 = cb.x0[j], y0 = cb.y0[j], x1 = cb.x1[j], y1 = cb.y1[j];
    uint32_t mask = 0;
#pragma GCC unroll 16
    for (int k = 0; k < 16; ++k) {
      const int x = x0 + (k & 3), y = y0 + (k >> 2);
      const float px = float(x) + 0.5f, py = float(y) + 0.5f;
      const float w0 = edge_function(bx, by, cx, cy, px, py), w1 = edge_function(cx, cy, ax, ay, px, py), w2 = edge_function(ax, ay, bx, by, px, py);
      const int in = ok & int(x <= x1) & int(y <= y1) & int(w0 >= 0.f) & int(w1 >= 0.f) & int(w2 >= 0.f) & (int(w0 != 0.f) | o0) &
                     (int(w1 != 0.f) | o1) & (int(w2 != 0.f) | o2);
      mask |= uint32_t(in) << k;
      cb.l0[k][j] = w0 * inv_area;
      cb.l1[k][j] = (swapped ? w2 : w1) * inv_area;
      cb.l2[k][j] = (swapped ? w1 : w2) * inv_area;
    }
    cb.mask[j] = mask;
  }
}

}  // namespace tp
