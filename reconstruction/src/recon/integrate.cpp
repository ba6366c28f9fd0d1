#include "tp/recon/integrate.h"

#include "integrate_kernel.h"

namespace tp {

#if defined(TP_HAVE_X86_KERNELS)
void integrate_brick_avx2(const BrickIntegration& b, float* out, OctantBits& bits);
void integrate_brick_avx512(const BrickIntegration& b, float* out, OctantBits& bits);
#endif

namespace {
void integrate_brick_scalar(const BrickIntegration& b, float* out, OctantBits& bits) { integrate_octants<simd::ScalarLanes>(b, out, bits); }
}  // namespace

OctantProjection octant_projection(const glm::vec3 c[8]) {
  OctantProjection p;
  for (int k = 0; k < 3; ++k) {
    const float c000 = c[0][k], c100 = c[1][k], c010 = c[2][k], c110 = c[3][k];
    const float c001 = c[4][k], c101 = c[5][k], c011 = c[6][k], c111 = c[7][k];
    p.c[k][0] = c000;
    p.c[k][1] = c100 - c000;
    p.c[k][2] = c010 - c000;
    p.c[k][3] = c001 - c000;
    p.c[k][4] = c110 - c100 - c010 + c000;
    p.c[k][5] = c101 - c100 - c001 + c000;
    p.c[k][6] = c011 - c010 - c001 + c000;
    p.c[k][7] = c111 - c110 - c101 - c011 + c100 + c010 + c001 - c000;
  }
  return p;
}

const char* isa_name(Isa isa) {
  switch (isa) {
    case Isa::kAvx512: return "avx512";
    case Isa::kAvx2: return "avx2";
    default: return "scalar";
  }
}

bool isa_supported(Isa isa) {
  switch (isa) {
    case Isa::kScalar: return true;
#if defined(TP_HAVE_X86_KERNELS)
    case Isa::kAvx2: return __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
    case Isa::kAvx512: return __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("fma");
#endif
    default: return false;
  }
}

Isa best_isa() {
  for (Isa i : {Isa::kAvx512, Isa::kAvx2})
    if (isa_supported(i)) return i;
  return Isa::kScalar;
}

IntegrateFn integrate_kernel(Isa isa) {
  if (!isa_supported(isa)) return nullptr;
  switch (isa) {
#if defined(TP_HAVE_X86_KERNELS)
    case Isa::kAvx512: return &integrate_brick_avx512;
    case Isa::kAvx2: return &integrate_brick_avx2;
#endif
    default: return &integrate_brick_scalar;
  }
}

}  // namespace tp
