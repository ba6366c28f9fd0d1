// The marching-cubes case table, generated (not copied) from first principles: for each of the
// 256 inside/outside configurations of a cube's corners, the iso-contour on every face (the
// face ambiguity resolved by separating inside corners, a rule that depends only on the face,
// so the two cubes sharing a face always agree and the surface is watertight), chained into
// closed loops, oriented so that front faces point to the outside (positive distance), and
// fanned into triangles. Plain arrays: a CUDA backend copies them to constant memory.
//
// Corner c sits at (c & 1, (c >> 1) & 1, (c >> 2) & 1). Edge e = axis * 4 + k runs along axis
// `axis` from corner kEdgeCorner[e][0] (coordinate 0 on that axis) to kEdgeCorner[e][1].
#pragma once

#include <cstdint>

#include "tp/core/hd.h"

namespace tp {

constexpr int kMcMaxTriangles = 6;

struct McTable {
  uint8_t triangle_count[256];
  int8_t edges[256][kMcMaxTriangles * 3];  // triangle corners as cube edges, counter-clockwise seen from outside
  uint16_t edge_mask[256];                 // edges with a crossing
};

// Built once on first use (thread-safe).
const McTable& mc_table();

// Corners of each edge, and each edge's axis; a corner's offset is (c & 1, c >> 1 & 1, c >> 2 & 1).
TP_HD constexpr int mc_edge_corner(int edge, int end) {
  const int axis = edge >> 2, k = edge & 3;
  // The two other axes' bits come from k (lower axis first).
  const int a1 = axis == 0 ? 1 : 0, a2 = axis == 2 ? 1 : 2;
  const int base = ((k & 1) << a1) | (((k >> 1) & 1) << a2);
  return base | (end << axis);
}

}  // namespace tp
