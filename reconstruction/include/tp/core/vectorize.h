// TP_CLONES: a function whose loops are written for the compiler to vectorize (no branches,
// affine or gathered loads, 32-bit lanes) is compiled for AVX-512 (x86-64-v4: F, BW, DQ, VL,
// and FMA; with plain "avx512f" the image stage ran 13-19 % slower, the texture stage 5-9 %),
// AVX2 and baseline x86-64 and picked at run time, so binaries stay portable. The clones may
// round differently (fused multiply-adds where the target has them): results agree within
// float rounding, not bit for bit, across machines. (Off for sanitizer builds and other
// compilers, where the loops run as written.)
#pragma once

#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__) && !defined(__SANITIZE_ADDRESS__)
#define TP_CLONES __attribute__((target_clones("arch=x86-64-v4", "avx2", "default")))
#else
#define TP_CLONES
#endif

// TP_NO_FP_CONTRACT: a function computed without contraction into fused multiply-adds, so every
// clone (and machine) gives the same bits: GCC by this attribute, clang by the pragma
// `#pragma clang fp contract(off)` in the function's body, which it needs as well.
#if defined(__clang__)
#define TP_NO_FP_CONTRACT
#else
#define TP_NO_FP_CONTRACT __attribute__((optimize("fp-contract=off")))
#endif

// TP_AVX512_FN: a function written with AVX-512F intrinsics (<immintrin.h>), in a library built
// with TP_HAVE_X86_KERNELS, called only where isa_supported(Isa::kAvx512) (tp/recon/integrate.h)
// says the CPU has it, beside a plain version of the same results. TP_AVX512_BEGIN / _END go
// around it: GCC 12 warns about the undefined source vectors inside its own intrinsics (maybe
// and surely uninitialized).
#if defined(TP_HAVE_X86_KERNELS)
#define TP_AVX512_FN __attribute__((target("avx512f")))
#define TP_AVX512_BEGIN                                                                                        \
  _Pragma("GCC diagnostic push") _Pragma("GCC diagnostic ignored \"-Wmaybe-uninitialized\"") \
      _Pragma("GCC diagnostic ignored \"-Wuninitialized\"")
#define TP_AVX512_END _Pragma("GCC diagnostic pop")
#endif
