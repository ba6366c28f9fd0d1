// The brick integration kernel with 16 lanes (AVX-512F); compiled with -mavx512f -mfma.
#define TP_SIMD_AVX512
#include "simd_x86.h"
// simd_x86.h first: the kernel's unqualified calls find the vector overloads.
#include "integrate_kernel.h"

namespace tp {
void integrate_brick_avx512(const BrickIntegration& b, float* out, OctantBits& bits) {
  integrate_octants<simd::Lanes>(b, out, bits);
}
}  // namespace tp
