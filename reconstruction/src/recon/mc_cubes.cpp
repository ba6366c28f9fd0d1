#include "tp/recon/mc_cubes.h"

#include "tp/core/vectorize.h"
#include "tp/recon/integrate.h"  // (isa_supported)

#if defined(TP_HAVE_X86_KERNELS)
#include <immintrin.h>
#endif

namespace tp {

namespace {

// Row by row (a loop exit at every row of cubes with a crossing, and at every empty one's test).
uint32_t list_plain(const RowMasks& m, const uint32_t crossing[kBrickSide][kBrickSide], uint32_t* out) {
  uint32_t n = 0;
  for (int z = 0; z < kBrickSide; ++z)
    for (int y = 0; y < kBrickSide; ++y) {
      if (!crossing[z][y]) continue;
      // The four rows of corners of this row of cubes, [dy][dz].
      const uint32_t n00 = m.neg[y][z], n01 = m.neg[y][z + 1], n10 = m.neg[y + 1][z], n11 = m.neg[y + 1][z + 1];
      for (uint32_t bits = crossing[z][y]; bits; bits &= bits - 1) {
        const int x = __builtin_ctz(bits);
        // Bits x and x + 1 of each corner row, side by side.
        const uint32_t mask = ((n00 >> x) & 3u) | (((n10 >> x) & 3u) << 2) | (((n01 >> x) & 3u) << 4) | (((n11 >> x) & 3u) << 6);
        out[n++] = uint32_t(x) | uint32_t(y) << 4 | uint32_t(z) << 8 | mask << 12;
      }
    }
  return n;
}

#if defined(TP_HAVE_X86_KERNELS)
// The same, every row's ten cubes as lanes, compressed by its crossing bits: no branch.
TP_AVX512_BEGIN
// Bits x and x + 1 of a corner row per lane x, at `shift`.
TP_AVX512_FN inline __m512i corner_bits(uint32_t row, __m512i iota, int shift) {
  return _mm512_slli_epi32(_mm512_and_si512(_mm512_srlv_epi32(_mm512_set1_epi32(int(row)), iota), _mm512_set1_epi32(3)), unsigned(shift));
}

TP_AVX512_FN uint32_t list_avx512(const RowMasks& m, const uint32_t crossing[kBrickSide][kBrickSide], uint32_t* out) {
  static_assert(kBrickRows == 100, "rows in seven vectors");
  const __m512i iota = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
  // The rows of cubes with any crossing (about a third of them), bit y + 10 z.
  const uint32_t* flat = &crossing[0][0];
  uint64_t rows[2] = {0, 0};
  for (int k = 0; k < kBrickRows; k += 16) {
    const __mmask16 live = kBrickRows - k >= 16 ? __mmask16(0xFFFF) : __mmask16((1u << (kBrickRows - k)) - 1u);
    const __m512i v = _mm512_maskz_loadu_epi32(live, flat + k);
    const uint64_t any = _mm512_test_epi32_mask(v, v);
    rows[k / 64] |= any << (k % 64);  // (16 rows a vector: none straddles a word)
  }
  uint32_t n = 0;
  for (int h = 0; h < 2; ++h)
    for (uint64_t left = rows[h]; left; left &= left - 1) {
      const int r = h * 64 + __builtin_ctzll(left), z = r / kBrickSide, y = r % kBrickSide;
      const uint32_t bits = crossing[z][y];
      const __m512i mask = _mm512_or_si512(_mm512_or_si512(corner_bits(m.neg[y][z], iota, 12), corner_bits(m.neg[y + 1][z], iota, 14)),
                                           _mm512_or_si512(corner_bits(m.neg[y][z + 1], iota, 16), corner_bits(m.neg[y + 1][z + 1], iota, 18)));
      const __m512i entry = _mm512_or_si512(_mm512_or_si512(iota, _mm512_set1_epi32(y << 4 | z << 8)), mask);
      _mm512_storeu_si512(out + n, _mm512_maskz_compress_epi32(__mmask16(bits), entry));
      n += uint32_t(__builtin_popcount(bits));
    }
  return n;
}
TP_AVX512_END
#endif

}  // namespace

uint32_t list_crossing_cubes(const RowMasks& m, const uint32_t crossing[kBrickSide][kBrickSide], uint32_t* out, bool vector) {
#if defined(TP_HAVE_X86_KERNELS)
  static const bool have_avx512 = isa_supported(Isa::kAvx512);
  if (vector && have_avx512) return list_avx512(m, crossing, out);
#else
  (void)vector;
#endif
  return list_plain(m, crossing, out);
}

}  // namespace tp
