// The cube pass of front-face extraction (4.5) over the TSDF's per-row bit masks ("negative"
// and "integrated", bit x of row y + 10 z of a brick), shared by the reconstructor, which makes
// the triangles from it, and the grid geometry codec, which sends the masks and makes the same
// triangles again on the client: a brick's rows extended by its +x, +y, +z neighbours, the
// cubes with a crossing between integrated corners (the ones towards an unintegrated corner are
// the artificial surface of Fig. 8 and make nothing), their marching-cubes cases, and the order
// in which the triangles come (z, then y, then x ascending; a cube's as the case table lists
// them).
#pragma once

#include <cstdint>

#include "tp/recon/kernels.h"
#include "tp/recon/mc_table.h"

namespace tp {

constexpr uint32_t kRowBits = (1u << kBrickSide) - 1;
constexpr int kBrickRows = kBrickSide * kBrickSide;  // rows of a brick's masks: y + kBrickSide z
// A brick's edges that start at one of its voxels: ((z * 10 + y) * 10 + x) * 3 + axis.
constexpr int kBrickEdges = kBrickVoxels * 3;

// Set bits of a row mask (baseline x86-64 has no popcount instruction).
struct RowPopcount {
  uint8_t n[1 << kBrickSide];
  constexpr RowPopcount() : n{} {
    for (int i = 0; i < (1 << kBrickSide); ++i) n[i] = uint8_t((i & 1) + (i > 0 ? n[i >> 1] : 0));
  }
};
inline constexpr RowPopcount kRowPopcount{};

// Per cube edge: its first corner's offset in the cube and its axis (mc_edge_corner).
struct EdgeStart {
  int8_t dx, dy, dz, axis;
};
struct EdgeStarts {
  EdgeStart e[12];
  constexpr EdgeStarts() : e{} {
    for (int k = 0; k < 12; ++k) {
      const int c = mc_edge_corner(k, 0);
      e[k] = {int8_t(c & 1), int8_t((c >> 1) & 1), int8_t((c >> 2) & 1), int8_t(k >> 2)};
    }
  }
};
inline constexpr EdgeStarts kEdgeStart{};

// Rows (y, z), y and z in 0..10, of a brick extended by one voxel towards +x, +y, +z: 11 bits
// of "negative" and of "integrated" each. A missing brick is unintegrated (negative, not valid).
struct RowMasks {
  uint32_t neg[kBrickSide + 1][kBrickSide + 1];
  uint32_t valid[kBrickSide + 1][kBrickSide + 1];
};

// A missing brick's rows: negative, not integrated.
struct MissingRows {
  uint16_t neg[kBrickRows], valid[kBrickRows];
  constexpr MissingRows() : neg{}, valid{} {
    for (int r = 0; r < kBrickRows; ++r) neg[r] = uint16_t(kRowBits), valid[r] = 0;
  }
};
inline constexpr MissingRows kMissingRows{};

// The extended rows of brick nb[0] from the masks of every brick (kBrickRows per brick, by
// slot) and its 2 x 2 x 2 bricks towards +x, +y, +z (k = dx + 2 dy + 4 dz) as slots (-1: none).
inline void extend_row_masks(const uint16_t* neg, const uint16_t* valid, const int32_t nb[8], RowMasks& m) {
  // Per neighbour, its rows (a missing one's: kMissingRows), so the loops have no branch.
  const uint16_t* n[8];
  const uint16_t* v[8];
  for (int k = 0; k < 8; ++k) {
    n[k] = nb[k] >= 0 ? neg + size_t(nb[k]) * kBrickRows : kMissingRows.neg;
    v[k] = nb[k] >= 0 ? valid + size_t(nb[k]) * kBrickRows : kMissingRows.valid;
  }
  // Row (y, z) of the extended brick: brick k = 2 (y / 10) + 4 (z / 10) at row (y % 10, z % 10),
  // and bit 10 from the first voxel of the same row in the brick across +x (k + 1).
  auto put = [&](int y, int z, int k, int r) {
    m.neg[y][z] = uint32_t(n[k][r]) | (uint32_t(n[k + 1][r]) & 1u) << kBrickSide;
    m.valid[y][z] = uint32_t(v[k][r]) | (uint32_t(v[k + 1][r]) & 1u) << kBrickSide;
  };
  for (int z = 0; z < kBrickSide; ++z) {
    for (int y = 0; y < kBrickSide; ++y) put(y, z, 0, z * kBrickSide + y);
    put(kBrickSide, z, 2, z * kBrickSide);
  }
  for (int y = 0; y < kBrickSide; ++y) put(y, kBrickSide, 4, y);
  put(kBrickSide, kBrickSide, 6, 0);
}

// Per row of cubes (crossing[z][y], bit x), the cubes with a crossing between integrated
// corners (one integer operation per ten cubes); the cubes whose crossing runs towards an
// unintegrated corner are added to `artificial`. Returns the number of crossing cubes.
inline uint32_t crossing_cubes(const RowMasks& m, uint32_t crossing[kBrickSide][kBrickSide], uint32_t& artificial) {
  // Per extended row, its pairs of voxels along x (any and all negative, all integrated),
  // then the pairs of rows along y, then along z.
  uint32_t any[kBrickSide + 1][kBrickSide], all[kBrickSide + 1][kBrickSide], valid[kBrickSide + 1][kBrickSide];
  for (int z = 0; z <= kBrickSide; ++z)
    for (int y = 0; y < kBrickSide; ++y) {
      const uint32_t n0 = m.neg[y][z], n1 = m.neg[y + 1][z], v0 = m.valid[y][z], v1 = m.valid[y + 1][z];
      any[z][y] = n0 | (n0 >> 1) | n1 | (n1 >> 1);
      all[z][y] = n0 & (n0 >> 1) & n1 & (n1 >> 1);
      valid[z][y] = v0 & (v0 >> 1) & v1 & (v1 >> 1);
    }
  uint32_t count = 0;
  for (int z = 0; z < kBrickSide; ++z)
    for (int y = 0; y < kBrickSide; ++y) {
      const uint32_t mixed = (any[z][y] | any[z + 1][y]) & ~(all[z][y] & all[z + 1][y]) & kRowBits;
      const uint32_t all_valid = valid[z][y] & valid[z + 1][y];
      crossing[z][y] = mixed & all_valid;
      artificial += kRowPopcount.n[mixed & ~all_valid];
      count += kRowPopcount.n[crossing[z][y]];
    }
  return count;
}

// The crossing cubes in the order of their triangles (z, then y, then x ascending) as
// x | y << 4 | z << 8 | mc_case << 12 into out (room for kBrickVoxels + 16: a row's vector is
// stored whole); returns their number. Corner c = dx + 2 dy + 4 dz of the case is bit c, set
// where negative. `vector`: in vector registers where the CPU has AVX-512 (no loop exit per
// row of cubes), else row by row; the same list.
uint32_t list_crossing_cubes(const RowMasks& m, const uint32_t crossing[kBrickSide][kBrickSide], uint32_t* out, bool vector = true);

// Calls f(x, y, z, mc_case) for every crossing cube, in list_crossing_cubes' order.
template <class F>
inline void for_each_crossing_cube(const RowMasks& m, const uint32_t crossing[kBrickSide][kBrickSide], F&& f) {
  uint32_t list[kBrickVoxels + 16];
  const uint32_t n = list_crossing_cubes(m, crossing, list);
  for (uint32_t k = 0; k < n; ++k) {
    const uint32_t c = list[k];
    f(int(c & 15u), int((c >> 4) & 15u), int((c >> 8) & 15u), int(c >> 12));
  }
}

// A brick's own edges (those starting at one of its voxels) with a crossing between two
// integrated voxels, per row r = y + 10 z and axis: bit x, and the id of the row's first one
// among the brick's; ids run over rows, then axes, then x. 1.2 KB a brick.
struct RowEdges {
  uint16_t bits[kBrickRows][3];
  uint16_t base[kBrickRows][3];
  uint64_t rows[2];  // bit r (of the 100): row r holds one of them
};

// Fills e from the brick's extended rows; returns the number of its own crossing edges (the
// vertices it owns).
inline uint32_t owned_edges(const RowMasks& m, RowEdges& e) {
  uint32_t count = 0;
  uint64_t rows_lo = 0, rows_hi = 0;
  for (int z = 0; z < kBrickSide; ++z)
    for (int y = 0; y < kBrickSide; ++y) {
      const uint32_t n = m.neg[y][z], v = m.valid[y][z];
      const uint32_t cross[3] = {(n ^ (n >> 1)) & v & (v >> 1) & kRowBits, (n ^ m.neg[y + 1][z]) & v & m.valid[y + 1][z] & kRowBits,
                                 (n ^ m.neg[y][z + 1]) & v & m.valid[y][z + 1] & kRowBits};
      const int r = z * kBrickSide + y;
      for (int a = 0; a < 3; ++a) {
        e.bits[r][a] = uint16_t(cross[a]);
        e.base[r][a] = uint16_t(count);
        count += kRowPopcount.n[cross[a]];
      }
      const uint64_t any = uint64_t((cross[0] | cross[1] | cross[2]) != 0) << (r & 63);
      rows_lo |= r < 64 ? any : 0u;
      rows_hi |= r < 64 ? 0u : any;
    }
  e.rows[0] = rows_lo, e.rows[1] = rows_hi;
  return count;
}

// The id of the vertex on the owner's edge (row r, axis, x) when the owner's ids start at
// `offset`: the owner's vertices along a row and axis are numbered in x order.
inline uint32_t edge_vertex(const RowEdges& owner, uint32_t offset, int r, int axis, int x) {
  return offset + owner.base[r][axis] + kRowPopcount.n[uint32_t(owner.bits[r][axis]) & ((1u << x) - 1u)];
}

// Every triangle of a brick's crossing cubes (front and back, in for_each_crossing_cube's
// order) as vertex ids into out (room for crossing_cubes' count x kMcMaxTriangles): the
// vertex of an edge the brick owns from its own rows, of an edge across its +x, +y, +z faces
// from the rows of the brick that owns it (nb: the brick's 2 x 2 x 2 neighbourhood as slots;
// row_edges and vertex_offset per slot). Returns the number written. A cube whose triangles
// [k, k + n) of this call get want(k, n) false is counted but neither looked up nor written
// (out left as it was). A cube of at most four triangles writes four (past its count they are
// overwritten by the next cube's, or lie past the returned count).
struct EveryCube {
  bool operator()(uint32_t, int) const { return true; }
};
template <class Tri, class Want = EveryCube>
inline uint32_t cube_triangles(const RowMasks& m, const uint32_t crossing[kBrickSide][kBrickSide], const int32_t nb[8], const RowEdges* row_edges,
                               const uint32_t* vertex_offset, Tri* out, Want&& want = {}) {
  const McTable& table = mc_table();
  const RowEdges& own = row_edges[nb[0]];
  const uint32_t own_offset = vertex_offset[nb[0]];
  uint32_t count = 0;
  for_each_crossing_cube(m, crossing, [&](int x, int y, int z, int mask) {
    const int ntri = table.triangle_count[mask];
    if (!want(count, ntri)) {
      count += uint32_t(ntri);
      return;
    }
    // The vertex of each crossed edge, looked up once per cube: in this brick's rows for a cube
    // inside it, else in the row of the brick that owns the edge.
    uint32_t edge_id[12];
    if (x < kBrickSide - 1 && y < kBrickSide - 1 && z < kBrickSide - 1) {
      // All twelve, crossed or not (a fixed count: no loop exit to mispredict; a not crossed
      // edge's id is its row's next vertex, never read).
#pragma GCC unroll 12
      for (int e = 0; e < 12; ++e) {
        const EdgeStart& es = kEdgeStart.e[e];
        const int r = (z + es.dz) * kBrickSide + y + es.dy;
        edge_id[e] = edge_vertex(own, own_offset, r, es.axis, x + es.dx);
      }
    } else {
      // On the +x, +y or +z layer: all twelve as well, each in the brick that owns it (the
      // one across the faces its start lies past). A crossed edge's brick exists (the cube's
      // corners are all integrated); for one not crossed whose brick is missing, this brick's
      // row at the same place serves (its id is never read). (A loop over the crossed edges
      // only, with its exit at a varying count, made these 27 % of the cubes 40 % of the pass.)
      const int bx = x == kBrickSide - 1, by = y == kBrickSide - 1, bz = z == kBrickSide - 1;
#pragma GCC unroll 12
      for (int e = 0; e < 12; ++e) {
        const EdgeStart& es = kEdgeStart.e[e];
        const int ix = es.dx & bx, iy = es.dy & by, iz = es.dz & bz;
        const int32_t across = nb[ix + 2 * iy + 4 * iz];
        const int oslot = across < 0 ? nb[0] : across;
        const int r = (z + es.dz - iz * kBrickSide) * kBrickSide + y + es.dy - iy * kBrickSide;
        edge_id[e] = edge_vertex(row_edges[oslot], vertex_offset[oslot], r, es.axis, x + es.dx - ix * kBrickSide);
      }
    }
    const int8_t* corners = table.edges[mask];
    if (ntri <= 4) {
      // Four written whatever the count (no loop exit at a varying count; the table's unused
      // corners are edge 0, whose id is some id; what lies past the count is overwritten by
      // the next cube or cut: out has room for the most a brick's cubes make).
#pragma GCC unroll 4
      for (int t = 0; t < 4; ++t) out[count + uint32_t(t)] = {edge_id[corners[3 * t]], edge_id[corners[3 * t + 1]], edge_id[corners[3 * t + 2]]};
      count += uint32_t(ntri);
      return;
    }
    for (int t = 0; t < ntri; ++t) out[count++] = {edge_id[corners[3 * t]], edge_id[corners[3 * t + 1]], edge_id[corners[3 * t + 2]]};
  });
  return count;
}

}  // namespace tp
