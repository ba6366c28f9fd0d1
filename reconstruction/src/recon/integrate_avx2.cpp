// The brick integration kernel with 8 lanes (AVX2); compiled with -mavx2 -mfma.
#define TP_SIMD_AVX2
#include "simd_x86.h"
// simd_x86.h first: the kernel's unqualified calls find the vector overloads.
#include "integrate_kernel.h"

namespace tp {
void integrate_brick_avx2(const BrickIntegration& b, float* out, OctantBits& bits) {
  integrate_octants<simd::Lanes>(b, out, bits);
}
}  // namespace tp
