// The scalar side of the width-generic kernels: a per-element kernel is written once as a
// template over a float type F, an int type I and a mask type M. With F = float, I = int and
// M = bool (these overloads) it is the plain per-voxel code a CUDA thread or the portable CPU
// path runs; the x86 backends instantiate the same template with 8- or 16-lane vector types
// (src/recon/simd_x86.h). Operations a kernel may use: + - * / on F, comparisons giving M,
// & | ! on M, select, to_int (truncation), to_float, I * int, I + I, I & int, shift_right
// (logical) on I, gather (of floats, or of 32-bit words as I), fma; loads and stores
// of whole lane sets go through the lane set's static load and store, and a mask becomes
// one bit per lane through its static bits.
#pragma once

#include <cstdint>

#include "tp/core/hd.h"

namespace tp::simd {

TP_HD float select(bool m, float a, float b) { return m ? a : b; }
TP_HD int to_int(float x) { return int(x); }
TP_HD float gather(const float* p, int i) { return p[i]; }
TP_HD int gather(const uint32_t* p, int i) { return int(p[i]); }
TP_HD float to_float(int x) { return float(x); }
TP_HD int shift_right(int x, int n) { return int(uint32_t(x) >> n); }  // logical

}  // namespace tp::simd

namespace tp::simd {

TP_HD float fma(float a, float b, float c) { return a * b + c; }

// The lane set a kernel template is instantiated with: one lane of plain types.
struct ScalarLanes {
  using F = float;
  using I = int;
  using M = bool;
  static constexpr int width = 1;
  TP_HD static float load(const float* p) { return *p; }
  TP_HD static void store(float* p, float v) { *p = v; }
  TP_HD static uint32_t bits(bool m) { return m ? 1u : 0u; }  // lane i's mask as bit i
  TP_HD static float spread5(const float* p, int l) { return p[l / 5]; }  // lane i: p[(l + i) / 5]
};

}  // namespace tp::simd
