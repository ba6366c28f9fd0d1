// The body of the brick integration kernel, one template over the lane types (see
// tp/recon/integrate.h). Included by one translation unit per instruction set.
#pragma once

#include "tp/recon/integrate.h"

namespace tp {
namespace {

// Per lane of an octant: the voxel's position t in the octant and the products the trilinear
// polynomial needs. Lanes past the 125 voxels repeat the last voxel (their results are unused).
struct OctantLaneTable {
  alignas(64) float t[7][kOctantLanes];
  constexpr OctantLaneTable() : t{} {
    for (int l = 0; l < kOctantLanes; ++l) {
      const int v = l < kOctantVoxels ? l : kOctantVoxels - 1;
      const float x = (float(v % kOctantSide) + 0.5f) / float(kOctantSide);
      const float y = (float(v / kOctantSide % kOctantSide) + 0.5f) / float(kOctantSide);
      const float z = (float(v / (kOctantSide * kOctantSide)) + 0.5f) / float(kOctantSide);
      t[0][l] = x, t[1][l] = y, t[2][l] = z;
      t[3][l] = x * y, t[4][l] = x * z, t[5][l] = y * z, t[6][l] = x * y * z;
    }
  }
};
constexpr OctantLaneTable kOctantLaneTable{};

template <class L>
void integrate_octants(const BrickIntegration& b, float* out, OctantBits& bits) {
  using F = typename L::F;
  using I = typename L::I;
  using M = typename L::M;
  constexpr int W = L::width;
  using simd::fma;
  static_assert(64 % W == 0, "lane groups must not straddle a 64-bit word of the bit sets");
  const OctantLaneTable& T = kOctantLaneTable;
  bits = OctantBits{};
  for (int o = 0; o < 8; ++o) {
    if (!((b.octants >> o) & 1u)) {
      // No point reached it: unintegrated (negative, not valid), as where no sensor measured.
      for (int l = 0; l < kOctantLanes; l += W) L::store(out + o * kOctantLanes + l, F(kUnintegrated));
      bits.neg[o][0] = bits.neg[o][1] = ~uint64_t(0);
      continue;
    }
    for (int l = 0; l < kOctantLanes; l += W) {
      F t[7];
      for (int k = 0; k < 7; ++k) t[k] = L::load(&T.t[k][l]);
      VoxelAccumulator<F, M> acc;
      for (int s = 0; s < b.sensors; ++s) {
        const OctantProjection& P = b.projections[s * 8 + o];
        F h[3];
        for (int c = 0; c < 3; ++c) {
          F v(P.c[c][0]);
          for (int k = 0; k < 7; ++k) v = fma(F(P.c[c][k + 1]), t[k], v);
          h[c] = v;
        }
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
