// Coverage of many small triangles at once, for the texture rasterizer: nearly every triangle
// of a 1 cm mesh covers a box of at most 4 x 4 texels, where a branch per texel (covered or
// not) mispredicts half the time. The rules are rasterize_triangle's (raster.h): a texel is
// covered when its centre (x + 0.5, y + 0.5) lies inside, edges shared by two triangles are
// covered once (top-left rule), and the weights are the screen-space barycentric ones in the
// caller's vertex order.
#pragma once

#include <cstdint>

namespace tp {

// (256: the texture raster blends a batch's texels at once, and its per-sensor loops run longer
// than at 64, raster 0.96)
constexpr int kCoverBatch = 256;
struct CoverBatch {
  // Per triangle: corners in texel units, and its pixel box (inclusive, at most 4 x 4: x1 - x0
  // and y1 - y0 below 4). A triangle with zero area covers nothing.
  float ax[kCoverBatch], ay[kCoverBatch], bx[kCoverBatch], by[kCoverBatch], cx[kCoverBatch], cy[kCoverBatch];
  int x0[kCoverBatch], y0[kCoverBatch], x1[kCoverBatch], y1[kCoverBatch];
  // Results: bit (y - y0) * 4 + (x - x0) per covered texel, and its weights.
  uint32_t mask[kCoverBatch];
  float l0[16][kCoverBatch], l1[16][kCoverBatch], l2[16][kCoverBatch];
};

// Fills mask, l0, l1, l2 of the first n triangles (vectorized across triangles).
void cover_small_triangles(CoverBatch& cb, int n);

}  // namespace tp
