// Vector types for the width-generic kernels on x86: 16 lanes with AVX-512F or 8 lanes with
// AVX2 + FMA, chosen by the translation unit that includes this (it defines TP_SIMD_AVX512 or
// TP_SIMD_AVX2 and is compiled with the matching -m flags). Everything here lives in an
// anonymous namespace, so kernels instantiated with these types stay inside that translation
// unit and can never be picked by the linker for code that runs on a CPU without the ISA.
#pragma once

#include <immintrin.h>

#include <cstdint>

namespace tp::simd {
namespace {

#if defined(TP_SIMD_AVX512)
constexpr int kWidth = 16;
struct VM {
  __mmask16 m;
};
struct VI {
  __m512i v;
};
struct VF {
  __m512 v;
  VF() = default;
  explicit VF(float x) : v(_mm512_set1_ps(x)) {}
  VF(__m512 x) : v(x) {}
};
inline VF operator+(VF a, VF b) { return _mm512_add_ps(a.v, b.v); }
inline VF operator-(VF a, VF b) { return _mm512_sub_ps(a.v, b.v); }
inline VF operator*(VF a, VF b) { return _mm512_mul_ps(a.v, b.v); }
inline VF operator/(VF a, VF b) { return _mm512_div_ps(a.v, b.v); }
inline VF fma(VF a, VF b, VF c) { return _mm512_fmadd_ps(a.v, b.v, c.v); }
inline VM operator>(VF a, VF b) { return {_mm512_cmp_ps_mask(a.v, b.v, _CMP_GT_OQ)}; }
inline VM operator>=(VF a, VF b) { return {_mm512_cmp_ps_mask(a.v, b.v, _CMP_GE_OQ)}; }
inline VM operator<(VF a, VF b) { return {_mm512_cmp_ps_mask(a.v, b.v, _CMP_LT_OQ)}; }
inline VM operator==(VF a, VF b) { return {_mm512_cmp_ps_mask(a.v, b.v, _CMP_EQ_OQ)}; }
inline VM operator&(VM a, VM b) { return {__mmask16(a.m & b.m)}; }
inline VM operator|(VM a, VM b) { return {__mmask16(a.m | b.m)}; }
inline VM operator!(VM a) { return {__mmask16(~a.m)}; }
inline VF select(VM m, VF a, VF b) { return _mm512_mask_blend_ps(m.m, b.v, a.v); }
inline VI to_int(VF a) { return {_mm512_cvttps_epi32(a.v)}; }
inline VI operator*(VI a, int b) { return {_mm512_mullo_epi32(a.v, _mm512_set1_epi32(b))}; }
inline VI operator+(VI a, VI b) { return {_mm512_add_epi32(a.v, b.v)}; }
inline VF gather(const float* p, VI i) { return _mm512_i32gather_ps(i.v, p, 4); }
inline VI gather(const uint32_t* p, VI i) { return {_mm512_i32gather_epi32(i.v, p, 4)}; }
inline VF to_float(VI a) { return _mm512_cvtepi32_ps(a.v); }
inline VI operator&(VI a, int b) { return {_mm512_and_si512(a.v, _mm512_set1_epi32(b))}; }
inline VI shift_right(VI a, int n) { return {_mm512_srli_epi32(a.v, unsigned(n))}; }
struct Lanes {
  using F = VF;
  using I = VI;
  using M = VM;
  static constexpr int width = kWidth;
  static VF load(const float* p) { return _mm512_loadu_ps(p); }
  static void store(float* p, VF a) { _mm512_storeu_ps(p, a.v); }
  static uint32_t bits(VM m) { return uint32_t(m.m); }
  // Lane i: p[(l + i) / 5], for l a multiple of 16 below 128: those rows lie in one aligned
  // vector, p[16 ((l / 5) / 16)...] (integrate_kernel.h checks it), read whole as it was
  // stored, and permuted (the permute takes the index modulo 16). (A 128-bit broadcast of
  // p[l / 5...] and an in-lane permute was slower: that load did not take its value from the
  // store before it.)
  static VF spread5(const float* p, int l) {
    const __m512i i = _mm512_add_epi32(_mm512_set1_epi32(l), _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15));
    // (x / 5 as (x * 205) >> 10: exact below 1024)
    const __m512i idx = _mm512_srli_epi32(_mm512_mullo_epi32(i, _mm512_set1_epi32(205)), 10);
    return _mm512_permutexvar_ps(idx, _mm512_load_ps(p + kWidth * (l / 5 / kWidth)));
  }
};
#elif defined(TP_SIMD_AVX2)
constexpr int kWidth = 8;
struct VM {
  __m256 m;  // all ones or all zeros per lane
};
struct VI {
  __m256i v;
};
struct VF {
  __m256 v;
  VF() = default;
  explicit VF(float x) : v(_mm256_set1_ps(x)) {}
  VF(__m256 x) : v(x) {}
};
inline VF operator+(VF a, VF b) { return _mm256_add_ps(a.v, b.v); }
inline VF operator-(VF a, VF b) { return _mm256_sub_ps(a.v, b.v); }
inline VF operator*(VF a, VF b) { return _mm256_mul_ps(a.v, b.v); }
inline VF operator/(VF a, VF b) { return _mm256_div_ps(a.v, b.v); }
inline VF fma(VF a, VF b, VF c) { return _mm256_fmadd_ps(a.v, b.v, c.v); }
inline VM operator>(VF a, VF b) { return {_mm256_cmp_ps(a.v, b.v, _CMP_GT_OQ)}; }
inline VM operator>=(VF a, VF b) { return {_mm256_cmp_ps(a.v, b.v, _CMP_GE_OQ)}; }
inline VM operator<(VF a, VF b) { return {_mm256_cmp_ps(a.v, b.v, _CMP_LT_OQ)}; }
inline VM operator==(VF a, VF b) { return {_mm256_cmp_ps(a.v, b.v, _CMP_EQ_OQ)}; }
inline VM operator&(VM a, VM b) { return {_mm256_and_ps(a.m, b.m)}; }
inline VM operator|(VM a, VM b) { return {_mm256_or_ps(a.m, b.m)}; }
inline VM operator!(VM a) { return {_mm256_xor_ps(a.m, _mm256_castsi256_ps(_mm256_set1_epi32(-1)))}; }
inline VF select(VM m, VF a, VF b) { return _mm256_blendv_ps(b.v, a.v, m.m); }
inline VI to_int(VF a) { return {_mm256_cvttps_epi32(a.v)}; }
inline VI operator*(VI a, int b) { return {_mm256_mullo_epi32(a.v, _mm256_set1_epi32(b))}; }
inline VI operator+(VI a, VI b) { return {_mm256_add_epi32(a.v, b.v)}; }
inline VF gather(const float* p, VI i) { return _mm256_i32gather_ps(p, i.v, 4); }
inline VI gather(const uint32_t* p, VI i) { return {_mm256_i32gather_epi32(reinterpret_cast<const int*>(p), i.v, 4)}; }
inline VF to_float(VI a) { return _mm256_cvtepi32_ps(a.v); }
inline VI operator&(VI a, int b) { return {_mm256_and_si256(a.v, _mm256_set1_epi32(b))}; }
inline VI shift_right(VI a, int n) { return {_mm256_srli_epi32(a.v, n)}; }
struct Lanes {
  using F = VF;
  using I = VI;
  using M = VM;
  static constexpr int width = kWidth;
  static VF load(const float* p) { return _mm256_loadu_ps(p); }
  static void store(float* p, VF a) { _mm256_storeu_ps(p, a.v); }
  static uint32_t bits(VM m) { return uint32_t(_mm256_movemask_ps(m.m)); }
  // Lane i: p[(l + i) / 5], for l a multiple of 8 below 128, as with 16 lanes.
  static VF spread5(const float* p, int l) {
    const __m256i i = _mm256_add_epi32(_mm256_set1_epi32(l), _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7));
    const __m256i idx = _mm256_srli_epi32(_mm256_mullo_epi32(i, _mm256_set1_epi32(205)), 10);
    return _mm256_permutevar8x32_ps(_mm256_load_ps(p + kWidth * (l / 5 / kWidth)), idx);
  }
};
#else
#error "define TP_SIMD_AVX512 or TP_SIMD_AVX2 before including simd_x86.h"
#endif

}  // namespace
}  // namespace tp::simd
