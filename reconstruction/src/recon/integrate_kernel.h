// The body of the brick integration kernel, one template over the lane types (see
// tp/recon/integrate.h). Included by one translation unit per instruction set.
#pragma once

#include "tp/recon/integrate.h"

namespace tp {
namespace {

// Per lane of an octant: the voxel's position t_x in the octant. Lanes past the 125 voxels
// repeat the last voxel (their results are unused).
struct OctantLaneTable {
  alignas(64) float x[kOctantLanes];
  constexpr OctantLaneTable() : x{} {
    for (int l = 0; l < kOctantLanes; ++l) {
      const int v = l < kOctantVoxels ? l : kOctantVoxels - 1;
      x[l] = (float(v % kOctantSide) + 0.5f) / float(kOctantSide);
    }
  }
};
constexpr OctantLaneTable kOctantLaneTable{};

// The octant's rows of voxels along x: row k = y + 5 z (lane l lies in row l / 5; the lanes
// past the voxels in row 25, which repeats row 24), with t_y, t_z and t_y t_z. 32 rows, so
// every width's vectors cover them whole.
constexpr int kOctantRows = kOctantSide * kOctantSide;
constexpr int kRowLanes = 32;
struct OctantRowTable {
  alignas(64) float t[3][kRowLanes];
  constexpr OctantRowTable() : t{} {
    for (int k = 0; k < kRowLanes; ++k) {
      const int r = k < kOctantRows ? k : kOctantRows - 1;
      const float y = (float(r % kOctantSide) + 0.5f) / float(kOctantSide), z = (float(r / kOctantSide) + 0.5f) / float(kOctantSide);
      t[0][k] = y, t[1][k] = z, t[2][k] = y * z;
    }
  }
};
constexpr OctantRowTable kOctantRowTable{};

// Per sensor and channel, the trilinear polynomial of the octant as a + t_x b along each row
// (a and b bilinear in t_y, t_z: three multiply-adds each per row, not per voxel), then per
// voxel one multiply-add from its row's a and b, spread to the lanes (L::spread5: lane i of
// the vector at l gets its row (l + i) / 5's value). 7 multiply-adds a voxel and sensor per
// channel became 1 and two permutes (AVX-512 kernel 4.20 -> 4.03 us a brick of three sensors,
// AVX2 8.4 -> 6.5, plain 42.6 -> 30.2: `core_bench`).
struct OctantRows {
  alignas(64) float ab[kMaxBrickSensors][3][2][kRowLanes];
};

// Every vector's rows lie in one aligned vector of the rows (what spread5 reads).
constexpr bool rows_within_vectors(int w) {
  for (int l = 0; l < kOctantLanes; l += w)
    if ((l / kOctantSide) / w != ((l + w - 1) / kOctantSide) / w) return false;
  return true;
}
static_assert(rows_within_vectors(8) && rows_within_vectors(16), "spread5 reads one vector of rows");

template <class L>
void integrate_octants(const BrickIntegration& b, float* out, OctantBits& bits) {
  using F = typename L::F;
  using I = typename L::I;
  using M = typename L::M;
  constexpr int W = L::width;
  using simd::fma;
  static_assert(64 % W == 0 && kRowLanes % W == 0, "lane groups must not straddle a 64-bit word of the bit sets");
  const OctantLaneTable& T = kOctantLaneTable;
  const OctantRowTable& R = kOctantRowTable;
  OctantRows rows;
  bits = OctantBits{};
  for (int o = 0; o < 8; ++o) {
    if (!((b.octants >> o) & 1u)) {
      // No point reached it: unintegrated (negative, not valid), as where no sensor measured.
      for (int l = 0; l < kOctantLanes; l += W) L::store(out + o * kOctantLanes + l, F(kUnintegrated));
      bits.neg[o][0] = bits.neg[o][1] = ~uint64_t(0);
      continue;
    }
    // (rows 0..25 are read: the lanes past the voxels lie in row 25)
    constexpr int kRowsUsed = W == 1 ? kOctantRows + 1 : kRowLanes;
    for (int s = 0; s < b.sensors; ++s) {
      const OctantProjection& P = b.projections[s * 8 + o];
      for (int k = 0; k < kRowsUsed; k += W) {
        const F ty = L::load(&R.t[0][k]), tz = L::load(&R.t[1][k]), tyz = L::load(&R.t[2][k]);
        for (int c = 0; c < 3; ++c) {
          L::store(&rows.ab[s][c][0][k], fma(F(P.c[c][6]), tyz, fma(F(P.c[c][3]), tz, fma(F(P.c[c][2]), ty, F(P.c[c][0])))));
          L::store(&rows.ab[s][c][1][k], fma(F(P.c[c][7]), tyz, fma(F(P.c[c][5]), tz, fma(F(P.c[c][4]), ty, F(P.c[c][1])))));
        }
      }
    }
    for (int l = 0; l < kOctantLanes; l += W) {
      const F tx = L::load(&T.x[l]);
      VoxelAccumulator<F, M> acc;
      for (int s = 0; s < b.sensors; ++s) {
        F h[3];
        for (int c = 0; c < 3; ++c) h[c] = fma(tx, L::spread5(rows.ab[s][c][1], l), L::spread5(rows.ab[s][c][0], l));
        accumulate_sensor<F, I, M>(*b.views[s], h[0], h[1], h[2], b.limit, acc);
      }
      const F value = finish_voxel<F, M>(acc, b.limit);
      L::store(out + o * kOctantLanes + l, value);
      bits.neg[o][l / 64] |= uint64_t(L::bits(value < F(0.f))) << (l % 64);
      bits.valid[o][l / 64] |= uint64_t(L::bits(value > F(kIntegratedAbove))) << (l % 64);
      bits.measured[o][l / 64] |= uint64_t(L::bits((value > F(-b.limit)) & (value < F(b.limit)))) << (l % 64);
    }
  }
}

}  // namespace
}  // namespace tp
