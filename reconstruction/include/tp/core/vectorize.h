// TP_CLONES: a function whose loops are written for the compiler to vectorize (no branches,
// affine or gathered loads, 32-bit lanes) is compiled for AVX-512, AVX2 and baseline x86-64
// and picked at run time, so binaries stay portable. (Off for sanitizer builds and other
// compilers, where the loops run as written.)
#pragma once

#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__) && !defined(__SANITIZE_ADDRESS__)
#define TP_CLONES __attribute__((target_clones("avx512f", "avx2", "default")))
#else
#define TP_CLONES
#endif
