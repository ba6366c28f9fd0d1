#include "tp/recon/image_processing.h"

#include "tp/core/vectorize.h"
#include "tp/recon/integrate.h"  // (isa_supported)

#if defined(TP_HAVE_X86_KERNELS)
#include <immintrin.h>
#endif
#if defined(__SSE2__)
#include <emmintrin.h>
#endif

#include <algorithm>
#include <cmath>
#include <cstring>
#include <type_traits>

namespace tp {

void build_pixel_rays(const SensorCalibration& cal, int W, int H, int scale, const Box3& volume, float floor_clip_m,
                      PixelRays& out) {
  const int s = std::clamp(scale, 1, kMaxDepthScale);
  out.scale = s;
  out.width = (W + s - 1) / s;
  out.height = (H + s - 1) / s;
  out.z_min = cal.d_to_tsdf.domain_min.z;
  out.z_max = cal.d_to_tsdf.domain_max.z;
  const size_t n = size_t(out.width) * out.height;
  for (int k = 0; k < 3; ++k) {
    out.origin[k].resize(n);
    out.direction[k].resize(n);
  }
  out.inside_lo.resize(n);
  out.inside_hi.resize(n);
  const glm::vec3 vlo(volume.min.x, volume.min.y, volume.min.z + floor_clip_m), vhi = volume.max;
  const VolumeView v = cal.d_to_tsdf.view();
  for (int y = 0; y < out.height; ++y)
    for (int x = 0; x < out.width; ++x) {
      const size_t i = size_t(y) * out.width + x;
      const glm::vec2 px((x + 0.5f) * s - 0.5f, (y + 0.5f) * s - 0.5f);
      const glm::vec3 a = lookup_depth_to_volume(v, px, out.z_min), b = lookup_depth_to_volume(v, px, out.z_max);
      const glm::vec3 dir = (b - a) / (out.z_max - out.z_min);
      const glm::vec3 o = a - dir * out.z_min;
      for (int k = 0; k < 3; ++k) {
        out.origin[k][i] = o[k];
        out.direction[k][i] = dir[k];
      }
      // Slab test of o + z * dir against the box, within the depth domain.
      float t0 = out.z_min, t1 = out.z_max;
      for (int k = 0; k < 3; ++k) {
        if (std::abs(dir[k]) < 1e-12f) {
          if (o[k] < vlo[k] || o[k] > vhi[k]) t0 = 1e30f, t1 = -1e30f;
          continue;
        }
        float ta = (vlo[k] - o[k]) / dir[k], tb = (vhi[k] - o[k]) / dir[k];
        if (ta > tb) std::swap(ta, tb);
        t0 = std::max(t0, ta);
        t1 = std::min(t1, tb);
      }
      // In whole millimetres (the depth unit); an empty interval never matches, nor does 0.
      const bool empty = !(t0 <= t1) || t1 < 0.001f || t0 > 65.535f;
      out.inside_lo[i] = empty ? 65535 : uint16_t(std::clamp(std::ceil(t0 * 1000.f), 1.f, 65535.f));
      out.inside_hi[i] = empty ? 0 : uint16_t(std::clamp(std::floor(t1 * 1000.f), 0.f, 65535.f));
    }
  const int runs = (out.width + 15) / 16;
  out.inside_hi16.assign(size_t(runs) * size_t(out.height), 0);
  for (int y = 0; y < out.height; ++y)
    for (int x = 0; x < out.width; ++x) {
      uint16_t& m = out.inside_hi16[size_t(y) * size_t(runs) + size_t(x / 16)];
      m = std::max(m, out.inside_hi[size_t(y) * out.width + size_t(x)]);
    }
  // One origin for every pixel when they agree (a camera centre; not for a calibration whose
  // rays do not meet).
  out.has_common_origin = n > 0;
  for (int k = 0; k < 3 && n; ++k) {
    const auto [lo, hi] = std::minmax_element(out.origin[k].begin(), out.origin[k].end());
    double sum = 0;
    for (float o : out.origin[k]) sum += o;
    out.common_origin[k] = float(sum / double(n));
    out.has_common_origin = out.has_common_origin && *hi - *lo <= PixelRays::kCommonOriginTolerance;
  }
  if (out.has_common_origin)
    for (std::vector<float>& o : out.origin) std::vector<float>().swap(o);
}

namespace {

// The per-row loops below are written so the compiler vectorizes them (TP_CLONES).

// Full resolution, every pixel: the foreground test against the ray's inside interval, and
// the packed word integration reads where no foreground is (quality 0). A pixel without a
// return, or whose return lies beyond the volume, packs as seen free: every voxel inside the
// volume on its ray lies in front of what it saw (the same outcome as its depth would give).
// The foreground goes to 32-bit lanes first (fg32): a byte store in this loop makes GCC pick
// byte-wide vectors, 128-bit registers and spills; narrow_row then packs it to bytes.
TP_CLONES void level_row_full(const uint16_t* raw, const uint16_t* lo, const uint16_t* hi, int w, int fg_begin, int fg_end, int32_t* fg32,
                              uint32_t* packed, int* span_begin, int* span_end, int* count) {
  int x0 = w, x1 = 0, n = 0;
#pragma omp simd reduction(min : x0) reduction(max : x1) reduction(+ : n)
  for (int x = 0; x < w; ++x) {
    const uint32_t mm = raw[x];
    const int f = int(mm >= lo[x]) & int(mm <= hi[x]) & int(x >= fg_begin) & int(x < fg_end);
    fg32[x] = f;
    packed[x] = (mm == 0u) | (mm > hi[x]) ? kPackedFree : mm * uint32_t(kPackedDepthPerMetre / 1000.f);
    x0 = std::min(x0, f ? x : w);
    x1 = std::max(x1, f ? x + 1 : 0);
    n += f;
  }
  *span_begin = x0;
  *span_end = x1;
  *count += n;
}

#if defined(TP_HAVE_X86_KERNELS)
// The same 16 pixels at a time in AVX-512 registers, the foreground as a mask (the compiler's
// version of the loop above works on 256-bit halves, about 60 instructions a 16 pixels; this
// one about 20): the same flags, words, span and count.
TP_AVX512_BEGIN
// Pixels x.. of the row (r, a, b: their depths and inside intervals; `live` lanes stored);
// returns the foreground mask.
TP_AVX512_FN inline __mmask16 full_pass_16(const uint16_t* r, const uint16_t* a, const uint16_t* b, int x, __mmask16 live, int fg_begin,
                                           int fg_end, int32_t* fg32, uint32_t* packed) {
  static_assert(uint32_t(kPackedDepthPerMetre / 1000.f) == 16u, "a millimetre is 16 steps: a shift by 4");
  const __m512i iota = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
  const __m512i mm = _mm512_cvtepu16_epi32(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(r)));
  const __m512i l = _mm512_cvtepu16_epi32(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(a)));
  const __m512i h = _mm512_cvtepu16_epi32(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(b)));
  const __m512i xs = _mm512_add_epi32(iota, _mm512_set1_epi32(x));
  const __mmask16 inner = _mm512_mask_cmpge_epi32_mask(_mm512_cmplt_epi32_mask(xs, _mm512_set1_epi32(fg_end)), xs, _mm512_set1_epi32(fg_begin));
  const __mmask16 f = _mm512_mask_cmpge_epu32_mask(_mm512_mask_cmple_epu32_mask(inner, mm, h), mm, l) & live;
  _mm512_mask_storeu_epi32(fg32 + x, live, _mm512_maskz_mov_epi32(f, _mm512_set1_epi32(1)));
  const __mmask16 seen_free = _mm512_cmpeq_epi32_mask(mm, _mm512_setzero_si512()) | _mm512_cmpgt_epu32_mask(mm, h);
  _mm512_mask_storeu_epi32(packed + x, live, _mm512_mask_blend_epi32(seen_free, _mm512_slli_epi32(mm, 4), _mm512_set1_epi32(int(kPackedFree))));
  return f;
}

TP_AVX512_FN void level_row_full_avx512(const uint16_t* raw, const uint16_t* lo, const uint16_t* hi, const uint16_t* hi16, int w, int fg_begin,
                                        int fg_end, int32_t* fg32, uint32_t* packed, int* span_begin, int* span_end, int* count) {
  int x0 = w, x1 = 0, n = 0;
  auto add = [&](int x, uint32_t f) {
    if (!f) return;
    x0 = std::min(x0, x + __builtin_ctz(f));
    x1 = x + 32 - __builtin_clz(f);
    n += __builtin_popcount(f);
  };
  int x = 0;
  for (; x + 16 <= w; x += 16) {
    // Sixteen pixels with no return or a return past every one of their rays' intervals (the
    // background beyond the volume, most of an image): no foreground, every word "seen free",
    // without reading their intervals (4 of the pass's 6 bytes a pixel).
    // (hi16 null: rays without the maxima, every interval read)
    const __m512i mm = _mm512_cvtepu16_epi32(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(raw + x)));
    const __mmask16 past = hi16 ? __mmask16(_mm512_cmpeq_epi32_mask(mm, _mm512_setzero_si512()) |
                                            _mm512_cmpgt_epu32_mask(mm, _mm512_set1_epi32(hi16[x / 16])))
                                : __mmask16(0);
    if (past == 0xFFFF) {
      _mm512_storeu_si512(fg32 + x, _mm512_setzero_si512());
      _mm512_storeu_si512(packed + x, _mm512_set1_epi32(int(kPackedFree)));
      continue;
    }
    add(x, full_pass_16(raw + x, lo + x, hi + x, x, 0xFFFF, fg_begin, fg_end, fg32, packed));
  }
  if (x < w) {
    // (the last, partial vector through a copy: 16-bit masked loads are AVX-512BW)
    alignas(32) uint16_t tail[3][16] = {};
    std::memcpy(tail[0], raw + x, size_t(w - x) * 2), std::memcpy(tail[1], lo + x, size_t(w - x) * 2), std::memcpy(tail[2], hi + x, size_t(w - x) * 2);
    add(x, full_pass_16(tail[0], tail[1], tail[2], x, __mmask16((1u << (w - x)) - 1u), fg_begin, fg_end, fg32, packed));
  }
  *span_begin = x0;
  *span_end = x1;
  *count += n;
}
TP_AVX512_END
#endif

TP_CLONES void narrow_row(const int32_t* in, int w, uint8_t* out) {
#pragma omp simd
  for (int x = 0; x < w; ++x) out[x] = uint8_t(in[x]);
}

// Millimetres to metres over [x0, x1) of a row (no return: -1, free until step 6 says otherwise).
TP_CLONES void depth_row(const uint16_t* raw, int x0, int x1, float* d) {
#pragma omp simd
  for (int x = x0; x < x1; ++x) d[x] = raw[x] ? float(raw[x]) * 0.001f : -1.f;
}

// Downsampled by s: the mean of the block's depths within `jump` of its nearest one, so a
// block on the silhouette never mixes the subject with what lies behind it. Column-wise passes
// over the s rows of the block, then a short pass per block.
struct DownsampleScratch {
  uint32_t *colmin, *limit, *colsum, *colcnt;  // one per full-resolution column
  uint32_t *bsum, *bcnt;                       // one per block
  const uint16_t* zeros;                       // a row of zero depths (no return: neutral)
};

// Per column, over the block's n rows at once (S = 0: s rows; rows past the image are a row of
// zeros, neutral): the least non-zero depth, then the sum and count of those within the limit.
template <int S>
TP_CLONES void column_min(const uint16_t* const* rows_in, int s, int W, uint32_t* colmin) {
  const int n = S > 0 ? S : s;
  const uint16_t* rows[kMaxDepthScale];
  for (int r = 0; r < n; ++r) rows[r] = rows_in[r];
#pragma omp simd
  for (int x = 0; x < W; ++x) {
    uint32_t m = 65535u;
    for (int r = 0; r < n; ++r) {
      const uint32_t mm = rows[r][x] ? rows[r][x] : 65535u;
      m = m < mm ? m : mm;
    }
    colmin[x] = m;
  }
}

template <int S>
TP_CLONES void column_near_sum(const uint16_t* const* rows_in, int s, const uint32_t* limit, int W, uint32_t* colsum, uint32_t* colcnt) {
  const int n = S > 0 ? S : s;
  const uint16_t* rows[kMaxDepthScale];
  for (int r = 0; r < n; ++r) rows[r] = rows_in[r];
#pragma omp simd
  for (int x = 0; x < W; ++x) {
    uint32_t sum = 0, cnt = 0;
    for (int r = 0; r < n; ++r) {
      const uint32_t mm = rows[r][x];
      const uint32_t ok = (mm != 0u) & (mm <= limit[x]);
      sum += ok ? mm : 0u;
      cnt += ok;
    }
    colsum[x] = sum;
    colcnt[x] = cnt;
  }
}

// The per-block passes for S columns per block (S = 2..8 a constant, so they vectorize; S = 0:
// any block size s); the column arrays hold w * s entries, the ones past the image neutral
// (min 65535, sum and count 0).
template <int S>
TP_CLONES void block_limits(const uint32_t* colmin, int w, int s, uint32_t jump_mm, uint32_t* bmin, uint32_t* limit) {
  // Two passes, each block's limit (into bmin, w entries) and then its columns': as one loop
  // GCC 12 vectorized neither S = 2 nor 5-7 and made S = 2's min a branch (mispredicted about
  // every other block: at depth scale 2 this pass took a third of the image stage).
  const int n = S > 0 ? S : s;
#pragma omp simd
  for (int x = 0; x < w; ++x) {
    uint32_t m = colmin[x * n];
    for (int k = 1; k < n; ++k) {
      const uint32_t c = colmin[x * n + k];
      m = m < c ? m : c;
    }
    bmin[x] = m + jump_mm;
  }
#pragma omp simd
  for (int x = 0; x < w; ++x)
    for (int k = 0; k < n; ++k) limit[x * n + k] = bmin[x];
}

// The sums and counts of each block's S columns (S = 0: s columns), into bsum and bcnt.
template <int S>
TP_CLONES void block_sums(const uint32_t* colsum, const uint32_t* colcnt, int w, int s, uint32_t* bsum, uint32_t* bcnt) {
  const int n = S > 0 ? S : s;
#pragma omp simd
  for (int x = 0; x < w; ++x) {
    uint32_t sum = 0, cnt = 0;
    for (int k = 0; k < n; ++k) sum += colsum[x * n + k], cnt += colcnt[x * n + k];
    bsum[x] = sum;
    bcnt[x] = cnt;
  }
}

// Each block's mean, and the foreground (only inside [fg_begin, fg_end)), the row's span of it
// and its count, as level_row_full (a pass over whole blocks: contiguous loads only).
TP_CLONES void block_means(const uint32_t* bsum, const uint32_t* bcnt, const uint16_t* lo, const uint16_t* hi, int w, int fg_begin,
                           int fg_end, float* d, int32_t* fg32, uint32_t* packed, int* span_begin, int* span_end, int* count) {
  int x0 = w, x1 = 0, c = 0;
#pragma omp simd reduction(min : x0) reduction(max : x1) reduction(+ : c)
  for (int x = 0; x < w; ++x) {
    const uint32_t sum = bsum[x], cnt = bcnt[x];
    const float mm = cnt ? float(sum) / float(cnt) : 0.f;
    const float dm = cnt ? mm * 0.001f : -1.f;
    d[x] = dm;
    const int f = int(cnt > 0) & int(mm >= float(lo[x])) & int(mm <= float(hi[x])) & int(x >= fg_begin) & int(x < fg_end);
    fg32[x] = f;  // (32-bit lanes, as level_row_full)
    // (pack_depth_quality(dm, 0) where counted: dm is then at least 1 mm; its other branches
    // cost the pass 18 %)
    packed[x] = (cnt == 0) | (mm > float(hi[x])) ? kPackedFree : pack_measured_depth(dm);
    x0 = std::min(x0, f ? x : w);
    x1 = std::max(x1, f ? x + 1 : 0);
    c += f;
  }
  *span_begin = x0;
  *span_end = x1;
  *count += c;
}

// Calls f with the block width as a compile-time constant (0: any other width).
template <class F>
void with_block_width(int s, F&& f) {
  switch (s) {
    case 2: return f(std::integral_constant<int, 2>());
    case 3: return f(std::integral_constant<int, 3>());
    case 4: return f(std::integral_constant<int, 4>());
    case 5: return f(std::integral_constant<int, 5>());
    case 6: return f(std::integral_constant<int, 6>());
    case 7: return f(std::integral_constant<int, 7>());
    case 8: return f(std::integral_constant<int, 8>());
    default: return f(std::integral_constant<int, 0>());
  }
}

void level_row_downsampled(const DepthImage& depth, int y, int s, int w, uint32_t jump_mm, const uint16_t* lo, const uint16_t* hi,
                           int fg_begin, int fg_end, DownsampleScratch& k, float* d, int32_t* fg32, uint32_t* packed, int* span_begin,
                           int* span_end, int* count) {
  const int W = depth.width, H = depth.height, padded = w * s;
  const int y0 = y * s, y1 = std::min(H, y0 + s);
  // The columns past the image stay neutral (min 65535, sum and count 0).
  std::fill(k.colmin + W, k.colmin + padded, 65535u);
  std::fill(k.colsum + W, k.colsum + padded, 0u);
  std::fill(k.colcnt + W, k.colcnt + padded, 0u);
  const uint16_t* rows[kMaxDepthScale];
  for (int r = 0; r < s; ++r) rows[r] = y0 + r < y1 ? &depth.data[size_t(y0 + r) * W] : k.zeros;
  // The next block's rows are fetched meanwhile (a cold capture is read once, s rows at a time).
  for (int r = y1; r < std::min(H, y1 + s); ++r)
    for (int x = 0; x < W; x += 32) __builtin_prefetch(&depth.data[size_t(r) * W + size_t(x)]);
  with_block_width(s, [&](auto S) { column_min<S()>(rows, s, W, k.colmin); });
  // (bsum serves as block_limits' scratch: block_sums writes it afterwards)
  with_block_width(s, [&](auto S) { block_limits<S()>(k.colmin, w, s, jump_mm, k.bsum, k.limit); });
  with_block_width(s, [&](auto S) { column_near_sum<S()>(rows, s, k.limit, W, k.colsum, k.colcnt); });
  with_block_width(s, [&](auto S) { block_sums<S()>(k.colsum, k.colcnt, w, s, k.bsum, k.bcnt); });
  block_means(k.bsum, k.bcnt, lo, hi, w, fg_begin, fg_end, d, fg32, packed, span_begin, span_end, count);
}

// Range weight of the bilateral filter: Tukey's biweight with support 3 sigma, a bounded,
// branch-free stand-in for the Gaussian (same width at half height within 10 %).
inline float range_weight(float dd, float inv_support2) {
  const float t = std::max(0.f, 1.f - dd * dd * inv_support2);
  return t * t;
}

// The filters and the normals read neighbours from one float array, the foreground depth:
// the depth on the foreground and kNotForeground elsewhere, so a neighbour's test is one float
// comparison and every loop runs on 32-bit lanes only (byte masks would make the vectorizer
// pick four times as many lanes and spill).
constexpr float kNotForeground = 1e9f;
constexpr float kForegroundBelow = 1e8f;

// [x0, x1) widened to whole vectors of 16 lanes inside [lo, hi), where every neighbour a loop
// reads exists: the vectorized loops then run without a scalar tail.
glm::ivec2 whole_vectors(glm::ivec2 sp, int lo, int hi) {
  if (sp.y <= sp.x) return sp;
  constexpr int kLanes = 16;
  const int len = std::min((sp.y - sp.x + kLanes - 1) / kLanes * kLanes, hi - lo);
  const int x0 = std::max(lo, std::min(sp.x, hi - len));
  return {x0, x0 + len};
}
// A span so widened inside [kImageBorder, w - kImageBorder).
glm::ivec2 vector_span(glm::ivec2 sp, int w) { return whole_vectors(sp, kImageBorder, w - kImageBorder); }

// Per row y, the union of ranges[yy] over the rows yy within r of y that have one (x1 > x0):
// {w, 0} for none; every row's at once, as the least start and the largest end over the
// window, one pass per offset over padded rows (these vectorize: the union row by row, with a
// branch per range, cost 14,000 loop steps a sensor). `bounds`: scratch.
TP_CLONES void window_bounds(const int32_t* lo, const int32_t* hi, int h, int r, int32_t* out_lo, int32_t* out_hi) {
  for (int y = 0; y < h; ++y) out_lo[y] = lo[y], out_hi[y] = hi[y];
  for (int k = 1; k <= 2 * r; ++k)
#pragma omp simd
    for (int y = 0; y < h; ++y) {
      out_lo[y] = std::min(out_lo[y], lo[y + k]);
      out_hi[y] = std::max(out_hi[y], hi[y + k]);
    }
}
void rows_unions(const std::vector<glm::ivec2>& ranges, int r, int w, std::vector<int32_t>& bounds, std::vector<glm::ivec2>& out) {
  const int h = int(ranges.size());
  const size_t padded = size_t(h) + 2 * size_t(r);
  bounds.resize(2 * padded + 2 * size_t(h));
  int32_t *lo = bounds.data(), *hi = lo + padded, *ulo = hi + padded, *uhi = ulo + h;
  for (int k = 0; k < r; ++k) lo[k] = lo[padded - 1 - size_t(k)] = w, hi[k] = hi[padded - 1 - size_t(k)] = 0;
  for (int y = 0; y < h; ++y) {
    const glm::ivec2 g = ranges[size_t(y)];
    const bool has = g.y > g.x;
    lo[size_t(y + r)] = has ? g.x : w;
    hi[size_t(y + r)] = has ? g.y : 0;
  }
  window_bounds(lo, hi, h, r, ulo, uhi);
  out.resize(size_t(h));
  for (int y = 0; y < h; ++y) out[size_t(y)] = glm::ivec2(ulo[y], uhi[y]);
}

// Row y's place in a ring of k rows of w floats (the rows a pass keeps only while the passes
// after it read them).
inline float* ring_row(std::vector<float>& ring, int k, int w, int y) { return ring.data() + size_t(y % k) * size_t(w); }

TP_CLONES void foreground_depth_row(const float* d, const uint8_t* fg, int x0, int x1, float* zd) {
#pragma omp simd
  for (int x = x0; x < x1; ++x) zd[x] = fg[x] ? d[x] : kNotForeground;
}

// One pass of the separable bilateral filter over [x0, x1) of a row: the neighbours at
// offset k come from in[k][x] (rows, or the same row shifted, of foreground depths): the
// background's range weight is 0. Writes the filtered value on the foreground and the input
// elsewhere. R is the radius; the centre is in[R].
template <int R>
TP_CLONES void bilateral_pass(const float* const* in, int x0, int x1, const float* spatial, float inv_support2, float* out) {
  const float* centre = in[R];
#pragma omp simd
  for (int x = x0; x < x1; ++x) {
    const float c = centre[x];
    float sum = 0.f, wsum = 0.f;
    for (int k = 0; k <= 2 * R; ++k) {
      const float loaded = in[k][x];  // unconditional loads (inside the frame): no branches
      const float wt = spatial[k] * range_weight(loaded - c, inv_support2);
      sum += wt * loaded;
      wsum += wt;
    }
    out[x] = c < kForegroundBelow ? sum / wsum : c;
  }
}

// Runs one pass of radius r over the neighbours rows[0 .. 2 r] (the centre rows[r]).
void bilateral_rows(const float* const* rows, int r, int x0, int x1, const float* spatial, float inv_support2, float* out) {
  switch (r) {
    case 1: return bilateral_pass<1>(rows, x0, x1, spatial, inv_support2, out);
    case 2: return bilateral_pass<2>(rows, x0, x1, spatial, inv_support2, out);
    case 3: return bilateral_pass<3>(rows, x0, x1, spatial, inv_support2, out);
    default: return bilateral_pass<4>(rows, x0, x1, spatial, inv_support2, out);
  }
}

// Runs one pass (horizontal: stride 1, vertical: stride = row width) of radius r.
void bilateral(const float* in, ptrdiff_t stride, int r, int x0, int x1, const float* spatial, float inv_support2, float* out) {
  const float* rows[2 * kImageBorder + 1];
  for (int k = -r; k <= r; ++k) rows[k + r] = in + k * stride;
  bilateral_rows(rows, r, x0, x1, spatial, inv_support2, out);
}

// Points (volume frame) of [x0, x1) of a row from their rays: p = origin + z direction (z: the
// foreground depth; off the foreground the points are never read).
TP_CLONES void points_row(const PixelRays& rays, size_t base, const float* d, int x0, int x1, float* px, float* py, float* pz) {
  const float *dx = rays.direction[0].data() + base, *dy = rays.direction[1].data() + base, *dz = rays.direction[2].data() + base;
  if (rays.has_common_origin) {
    const float ox = rays.common_origin.x, oy = rays.common_origin.y, oz = rays.common_origin.z;
#pragma omp simd
    for (int x = x0; x < x1; ++x) {
      px[x] = ox + dx[x] * d[x];
      py[x] = oy + dy[x] * d[x];
      pz[x] = oz + dz[x] * d[x];
    }
    return;
  }
  const float *ox = rays.origin[0].data() + base, *oy = rays.origin[1].data() + base, *oz = rays.origin[2].data() + base;
#pragma omp simd
  for (int x = x0; x < x1; ++x) {
    px[x] = ox[x] + dx[x] * d[x];
    py[x] = oy[x] + dy[x] * d[x];
    pz[x] = oz[x] + dz[x] * d[x];
  }
}

struct NormalRowArgs {
  const float* zd;            // foreground depth
  const float *px, *py, *pz;  // points (valid on the foreground)
  ptrdiff_t w;                // row stride
  glm::vec3 eye;
  float jump;
  float *nx, *ny, *nz, *quality;
};

// Within r pixels of the foreground (Chebyshev distance), by rows: the least foreground depth
// of the 2r + 1 pixels around each pixel of [x0, x1) of a row, then over 2r + 1 such rows.
template <int R>
TP_CLONES void row_min_row(const float* zd, int x0, int x1, float* out) {
#pragma omp simd
  for (int x = x0; x < x1; ++x) {
    float m = zd[x];
    for (int k = 1; k <= R; ++k) m = std::min(m, std::min(zd[x - k], zd[x + k]));
    out[x] = m;
  }
}

// Calls f with the free margin (0..2 pixels, kImageBorder / 2 at most) as a compile-time constant.
template <class F>
void with_free_margin(int fm, F&& f) {
  static_assert(kImageBorder / 2 == 2, "margins 0..2");
  switch (fm) {
    case 0: return f(std::integral_constant<int, 0>());
    case 1: return f(std::integral_constant<int, 1>());
    default: return f(std::integral_constant<int, 2>());
  }
}

// Steps 4 to 6 of a row in one pass over [x0, x1) (inside the frame): a single-pixel dropout
// inside the silhouette (no return, three or four foreground neighbours of similar depth) gets
// their mean with a low quality, so it leaves no hole; a pixel without a return within R pixels
// of the foreground (`rows`: the 2 R + 1 row minima around it) may be a dropout on the subject:
// unknown (0), not free space (-1); the foreground's (filtered) depth goes into the depth, and
// with its quality is packed for integration. The neighbours are foreground and stay so: no
// pixel's result depends on another's. (As three passes, each reading the row again, the image
// stage took 1.02 times as long; over the natural ranges, with scalar tails, this pass was no
// faster than those three.)
template <int R>
TP_CLONES void finish_row(const float* zd, ptrdiff_t w, const float* const* rows, int x0, int x1, float jump, float* d, float* quality,
                          uint32_t* packed) {
  // The row pointers in locals: read through `rows` in the loop, GCC keeps it scalar (the
  // stores might change them).
  const float* r[2 * R + 1];
  for (int k = 0; k <= 2 * R; ++k) r[k] = rows[k];
#pragma omp simd
  for (int x = x0; x < x1; ++x) {
    const float z[4] = {zd[x - 1], zd[x + 1], zd[x - w], zd[x + w]};
    float sum = 0.f, lo = 1e30f, hi = -1e30f;
    int cnt = 0;
    for (int k = 0; k < 4; ++k) {
      const int f = z[k] < kForegroundBelow;
      sum += f ? z[k] : 0.f;
      cnt += f;
      lo = f ? std::min(lo, z[k]) : lo;
      hi = f ? std::max(hi, z[k]) : hi;
    }
    const float c = zd[x], dx = d[x], q = quality[x];
    const int fg = c < kForegroundBelow;
    const int fill = int(!fg) & int(dx <= 0.f) & int(cnt >= 3) & int(hi - lo < jump);
    const float mean = sum / float(cnt > 0 ? cnt : 1);
    float m = r[0][x];
    for (int k = 1; k <= 2 * R; ++k) m = std::min(m, r[k][x]);
    const int unknown = int(!fill) & int(m < kForegroundBelow) & int(dx < 0.f);
    // (Every store whole, of values selected one after the other: as one nested choice in
    // which a value may stay as it was, GCC writes each choice under a mask of its own, with
    // a branch on whether any lane takes it.)
    float dv = unknown ? 0.f : dx;
    dv = fill ? mean : dv;
    d[x] = fg ? c : dv;
    quality[x] = fill ? 0.05f : q;
    // (one packing, of the foreground's depth or the dropout's mean: they never coincide)
    const uint32_t word = pack_depth_quality(fg ? c : mean, fg ? q : 0.05f);
    uint32_t pv = unknown ? 0u : packed[x];
    packed[x] = fg | fill ? word : pv;
  }
}

// Normals by central differences (one-sided at depth edges), facing the sensor; quality =
// cos(incidence) lowered near depth edges: over `Falloff` pixels from the nearest pixel, along
// the row or column, that is no foreground or jumps in depth.
template <int Falloff, bool Store>
TP_CLONES void normals_row(const NormalRowArgs& a, int x0, int x1) {
  const float* zd = a.zd;
  const ptrdiff_t w = a.w;
  const float *px = a.px, *py = a.py, *pz = a.pz;
  float *nx = a.nx, *ny = a.ny, *nz = a.nz, *quality = a.quality;
  const float jump = a.jump, ex = a.eye.x, ey = a.eye.y, ez = a.eye.z;
#pragma omp simd
  for (int x = x0; x < x1; ++x) {
    const float z = zd[x];
    // The same surface: foreground (its foreground depth is near) within the jump.
    // (conditions as int, not bool: a byte-sized type would make the vectorizer pick byte lanes)
    const int l = std::abs(zd[x - 1] - z) < jump, r = std::abs(zd[x + 1] - z) < jump;
    const int u = std::abs(zd[x - w] - z) < jump, dn = std::abs(zd[x + w] - z) < jump;
    // Neighbour points loaded unconditionally, then selected (no gathers, no control flow).
    const float p0x = px[x], p0y = py[x], p0z = pz[x];
    const float lx = px[x - 1], ly = py[x - 1], lz = pz[x - 1], rxp = px[x + 1], ryp = py[x + 1], rzp = pz[x + 1];
    const float ux = px[x - w], uy = py[x - w], uz = pz[x - w], dx = px[x + w], dy = py[x + w], dz = pz[x + w];
    const float ax = (r ? rxp : p0x) - (l ? lx : p0x);
    const float ay = (r ? ryp : p0y) - (l ? ly : p0y);
    const float az = (r ? rzp : p0z) - (l ? lz : p0z);
    const float bx = (dn ? dx : p0x) - (u ? ux : p0x);
    const float by = (dn ? dy : p0y) - (u ? uy : p0y);
    const float bz = (dn ? dz : p0z) - (u ? uz : p0z);
    const float cx = ay * bz - az * by, cy = az * bx - ax * bz, cz = ax * by - ay * bx;
    const float len2 = cx * cx + cy * cy + cz * cz;
    const float rx = ex - p0x, ry = ey - p0y, rz = ez - p0z;
    const float ray2 = rx * rx + ry * ry + rz * rz;
    const float dot = cx * rx + cy * ry + cz * rz;
    const int fg = z < kForegroundBelow;
    const int ok = (l | r) & (u | dn) & int(len2 > 0.f) & fg;
    // cos = |n . r| / (|n| |r|), with one square root and one division (the normal's own
    // length only where the normals are kept)
    const float lr = len2 * ray2;
    const float cos_t = std::abs(dot) / std::sqrt(lr > 0.f ? lr : 1.f);
    // Pixels to the nearest break: the running largest depth step along the four directions.
    float edge = 0.f, reach = 0.f;
    for (int k = 1; k <= Falloff; ++k) {
      const float a0 = std::abs(zd[x - k] - z), a1 = std::abs(zd[x + k] - z);
      const float a2 = std::abs(zd[x - k * w] - z), a3 = std::abs(zd[x + k * w] - z);
      const float m01 = a0 > a1 ? a0 : a1, m23 = a2 > a3 ? a2 : a3, m = m01 > m23 ? m01 : m23;
      reach = reach > m ? reach : m;
      edge += reach < jump ? 1.f : 0.f;
    }
    const float edge_factor = Falloff > 0 ? 0.1f + 0.9f * edge / float(Falloff > 0 ? Falloff : 1) : 1.f;
    if (Store) {
      const float inv_len = 1.f / std::sqrt(len2 > 0.f ? len2 : 1.f);
      const float sign = dot < 0.f ? -inv_len : inv_len;
      nx[x] = ok ? cx * sign : 0.f;
      ny[x] = ok ? cy * sign : 0.f;
      nz[x] = ok ? cz * sign : 0.f;
    }
    quality[x] = fg ? (ok ? cos_t * edge_factor + 1e-4f : 0.01f) : 0.f;
  }
}

template <bool Store>
void normals_falloff(const NormalRowArgs& a, int falloff, int x0, int x1) {
  switch (falloff) {
    case 0: return normals_row<0, Store>(a, x0, x1);
    case 1: return normals_row<1, Store>(a, x0, x1);
    case 2: return normals_row<2, Store>(a, x0, x1);
    case 3: return normals_row<3, Store>(a, x0, x1);
    default: return normals_row<4, Store>(a, x0, x1);
  }
}

void normals(const NormalRowArgs& a, int falloff, bool store, int x0, int x1) {
  if (store)
    normals_falloff<true>(a, falloff, x0, x1);
  else
    normals_falloff<false>(a, falloff, x0, x1);
}

}  // namespace

void process_depth(const DepthImage& depth, const SensorModel& sensor, const PixelRays& rays, const ImageParams& p,
                   SensorMaps& out) {
  const int s = rays.scale;
  const int w = rays.width, h = rays.height;
  const size_t n = size_t(w) * h;
  out.scale = s;
  out.width = w;
  out.height = h;
  const bool fresh = out.quality.size() != n || out.spans.size() != size_t(h);
  if (fresh) {
    out.quality.assign(n, 0.f);
    out.fg_depth.assign(n, kNotForeground);
    out.foreground.assign(n, 0);
    out.last_spans.assign(size_t(h), glm::ivec2(0));
  } else {
    std::swap(out.spans, out.last_spans);  // (cleared after step 1, where this frame does not write)
  }
  out.depth.resize(n);
  out.packed.resize(n);
  out.foreground.resize(n);
  for (int c = 0; c < 6; ++c) out.soa[c].resize(c < 3 || p.store_normals ? n : 0);
  out.spans.assign(size_t(h), glm::ivec2(0));
  out.foreground_count = 0;
  std::vector<float>& d = out.depth;
  std::vector<uint8_t>& fg = out.foreground;

  // 1. The foreground at the level of detail: pixels whose point lies in the volume above the
  // floor clip, away from the image border (whose neighbourhoods are incomplete); the packed
  // words of the background; downsampled depth (full-resolution depth follows in step 1b,
  // only around the foreground).
  const int B = kImageBorder;
  if (s == 1) {
#if defined(TP_HAVE_X86_KERNELS)
    static const bool have_avx512 = isa_supported(Isa::kAvx512);
    const bool full_pass_avx512 = p.simd_full_pass && have_avx512;
    // (rays made elsewhere than by build_pixel_rays may lack the per-16-pixel maxima: the pass
    // then reads every interval)
    const size_t runs16 = size_t(w + 15) / 16;
    const bool have_hi16 = rays.inside_hi16.size() == runs16 * size_t(h);
#endif
    out.columns.resize(size_t(w));  // (the downsampling's scratch: a row of 32-bit foreground flags here)
    int32_t* fg32 = reinterpret_cast<int32_t*>(out.columns.data());
    for (int y = 0; y < h; ++y) {
      const size_t i = size_t(y) * w;
      const bool inner = y >= B && y < h - B;
      int x0, x1;
#if defined(TP_HAVE_X86_KERNELS)
      if (full_pass_avx512)
        level_row_full_avx512(&depth.data[i], &rays.inside_lo[i], &rays.inside_hi[i],
                              have_hi16 ? &rays.inside_hi16[size_t(y) * runs16] : nullptr, w, inner ? B : w, inner ? w - B : 0, fg32,
                              &out.packed[i], &x0, &x1, &out.foreground_count);
      else
#endif
        level_row_full(&depth.data[i], &rays.inside_lo[i], &rays.inside_hi[i], w, inner ? B : w, inner ? w - B : 0, fg32, &out.packed[i],
                       &x0, &x1, &out.foreground_count);
      if (x1 > x0) narrow_row(fg32 + x0, x1 - x0, &fg[i + size_t(x0)]);  // (0 off the span: cleared above)
      out.spans[size_t(y)] = x1 > x0 ? glm::ivec2(x0, x1) : glm::ivec2(0);
    }
  } else {
    const size_t cols = size_t(w) * size_t(s);  // >= W: whole blocks
    out.columns.resize(cols * 4 + size_t(w) * 3);  // reused from frame to frame
    out.zero_row.assign(size_t(depth.width), 0);
    DownsampleScratch k{&out.columns[0], &out.columns[cols], &out.columns[2 * cols], &out.columns[3 * cols],
                        &out.columns[4 * cols + size_t(w)], &out.columns[4 * cols + 2 * size_t(w)], out.zero_row.data()};
    int32_t* fg32 = reinterpret_cast<int32_t*>(&out.columns[4 * cols]);
    const uint32_t jump_mm = uint32_t(p.silhouette_jump_m * 1000.f);
    for (int y = 0; y < h; ++y) {
      const size_t i = size_t(y) * w;
      const bool inner = y >= B && y < h - B;
      int x0, x1;
      level_row_downsampled(depth, y, s, w, jump_mm, &rays.inside_lo[i], &rays.inside_hi[i], inner ? B : w, inner ? w - B : 0, k, &d[i],
                            fg32, &out.packed[i], &x0, &x1, &out.foreground_count);
      if (x1 > x0) narrow_row(fg32 + x0, x1 - x0, &fg[i + size_t(x0)]);  // (0 off the span: cleared above)
      out.spans[size_t(y)] = x1 > x0 ? glm::ivec2(x0, x1) : glm::ivec2(0);
    }
  }
  // Quality and the foreground flags are 0 and the foreground depths kNotForeground off the
  // foreground: what the last frame set along its spans (quality also one pixel beyond: filled
  // dropouts) is cleared where this frame's spans do not cover it (along them step 1 wrote the
  // flags, and steps 2 and 3 write every pixel's foreground depth and quality). (Clearing the
  // last spans whole cost 30 kcycles a sensor; they mostly overlap the new ones.)
  if (!fresh)
    for (int y = 0; y < h; ++y) {
      const glm::ivec2 old = out.last_spans[size_t(y)];
      if (old.y <= old.x) continue;
      const glm::ivec2 now = out.spans[size_t(y)];
      const size_t base = size_t(y) * w;
      // [lo, hi) less this frame's span
      auto outside = [&](int lo, int hi, auto&& clear) {
        if (now.y <= now.x) return clear(lo, hi);
        if (lo < now.x) clear(lo, std::min(hi, now.x));
        if (hi > now.y) clear(std::max(lo, now.y), hi);
      };
      outside(old.x, old.y, [&](int a, int b) {
        std::fill(out.fg_depth.begin() + ptrdiff_t(base) + a, out.fg_depth.begin() + ptrdiff_t(base) + b, kNotForeground);
        std::fill(out.foreground.begin() + ptrdiff_t(base) + a, out.foreground.begin() + ptrdiff_t(base) + b, uint8_t(0));
      });
      outside(std::max(0, old.x - 1), std::min(w, old.y + 1),
              [&](int a, int b) { std::fill(out.quality.begin() + ptrdiff_t(base) + a, out.quality.begin() + ptrdiff_t(base) + b, 0.f); });
    }

  // 1b. Where depth is read: every span widened by kImageBorder, over the rows within
  // kImageBorder of it (the filters' and the silhouette margin's reach); at full resolution the
  // depth is converted there only.
  out.ranges.resize(size_t(h));
  for (int y = 0; y < h; ++y) {
    const glm::ivec2 sp = out.spans[size_t(y)];
    out.ranges[size_t(y)] = sp.y > sp.x ? glm::ivec2(std::max(0, sp.x - B), std::min(w, sp.y + B)) : glm::ivec2(0);
  }
  rows_unions(out.ranges, B, w, out.bounds, out.region);
  for (glm::ivec2& u : out.region)
    if (u.y <= u.x) u = glm::ivec2(0);
  if (s == 1)
    for (int y = 0; y < h; ++y) {
      const glm::ivec2 r = out.region[size_t(y)];
      if (r.y > r.x) depth_row(&depth.data[size_t(y) * w], r.x, r.y, &d[size_t(y) * w]);
    }

  // 2. Separable bilateral filter on the foreground (only foreground neighbours take part),
  // on the foreground depth: along rows into `filtered`, then along columns back into it, and
  // into the depth. Both hold kNotForeground off the foreground, so the heavy loops may run
  // past a span to whole vectors.
  float* zd = out.fg_depth.data();
  for (int y = 0; y < h; ++y) {
    const glm::ivec2 sp = out.spans[size_t(y)];
    if (sp.y > sp.x) foreground_depth_row(&d[size_t(y) * w], &fg[size_t(y) * w], sp.x, sp.y, zd + size_t(y) * w);
  }
  const int r = std::min(kImageBorder, std::max(p.bilateral_radius > 0 ? 1 : 0, p.bilateral_radius / s));
  if (r > 0) {
    float spatial[2 * kImageBorder + 1];
    for (int k = -r; k <= r; ++k) spatial[k + r] = std::exp(-float(k * k) / (2.f * p.bilateral_sigma_px * p.bilateral_sigma_px));
    const float support = 3.f * p.bilateral_sigma_m;
    const float inv_support2 = 1.f / (support * support);
    // The rows' pass into a ring of 2 r + 1 rows, each row made (over every span of the rows
    // around it, so no stale value is read) just before the last column pass that reads it
    // (as a whole-image array, cleared along the last frame's spans, it cost a write miss per
    // line). A row's column pass writes its foreground depth after every row pass that reads it.
    const int K = 2 * r + 1;
    out.filtered.resize(size_t(K) * w);
    for (int y = 0; y < h; ++y) out.ranges[size_t(y)] = vector_span(out.spans[size_t(y)], w);
    rows_unions(out.ranges, r, w, out.bounds, out.unions);
    for (int y = 0; y < h + r; ++y) {
      if (y < h) {
        const glm::ivec2 u = out.unions[size_t(y)];
        if (u.y > u.x) {
          const glm::ivec2 vs = whole_vectors(u, kImageBorder, w - kImageBorder);
          bilateral(zd + size_t(y) * w, 1, r, vs.x, vs.y, spatial, inv_support2, ring_row(out.filtered, K, w, y));
        }
      }
      const int yc = y - r;
      if (yc < 0) continue;
      const glm::ivec2 vs = vector_span(out.spans[size_t(yc)], w);
      if (vs.y <= vs.x) continue;
      const float* rows[2 * kImageBorder + 1];
      for (int k = -r; k <= r; ++k) rows[k + r] = ring_row(out.filtered, K, w, yc + k);  // (rows with a span lie kImageBorder inside)
      bilateral_rows(rows, r, vs.x, vs.y, spatial, inv_support2, zd + size_t(yc) * w);
    }
  }

  // 3. Points, normals and quality along each row's span.
  float* px = out.soa[0].data();
  float* py = out.soa[1].data();
  float* pz = out.soa[2].data();
  for (int y = 0; y < h; ++y) {
    const glm::ivec2 sp = out.spans[size_t(y)];
    const size_t base = size_t(y) * w;
    // One pixel beyond the span on each side, and the rows around it, are read as neighbours
    // only where foreground: their points come from their own rows' spans.
    if (sp.y > sp.x) points_row(rays, base, zd + base, sp.x, sp.y, px + base, py + base, pz + base);
  }
  NormalRowArgs na;
  na.w = w;
  na.eye = sensor.position_in_volume();
  na.jump = p.silhouette_jump_m;
  const int falloff = std::clamp(p.edge_falloff_px, 0, kImageBorder);
  for (int y = 0; y < h; ++y) {
    const glm::ivec2 sp = out.spans[size_t(y)];
    if (sp.y <= sp.x) continue;
    const size_t base = size_t(y) * w;
    na.zd = zd + base;
    na.px = px + base, na.py = py + base, na.pz = pz + base;
    na.nx = out.soa[3].data() + base, na.ny = out.soa[4].data() + base, na.nz = out.soa[5].data() + base;
    na.quality = &out.quality[base];
    const glm::ivec2 vs = vector_span(sp, w);
    normals(na, falloff, p.store_normals, vs.x, vs.y);
  }

  // 4-6. Single-pixel dropouts inside the silhouette get their neighbours' mean; a pixel
  // without a return is free space (it saw nothing within range) unless it lies within
  // free_margin_px of the foreground, where it may be a dropout on the subject: unknown; the
  // foreground's depth and quality packed for integration. The margin is separable: row minima
  // of the foreground depth, then the least of the rows around each row (finish_row), over the
  // spans of those rows widened by the margin and by the pixel a dropout may lie beside its
  // row's span.
  const int fm = std::clamp(p.free_margin_px, 0, B / 2);
  // Each row's range, widened to whole vectors (more pixels: no dropout lies there, nor a
  // foreground pixel within the margin, when the row minima are made there too: they are, over
  // every range of the rows around).
  out.finish.assign(size_t(h), glm::ivec2(0));
  for (int y = 0; y < h; ++y) {
    const glm::ivec2 sp = out.spans[size_t(y)];
    out.ranges[size_t(y)] = sp.y > sp.x ? glm::ivec2(sp.x - fm, sp.y + fm) : glm::ivec2(0);
  }
  rows_unions(out.ranges, fm, w, out.bounds, out.unions);
  for (int y = 0; y < h; ++y) {
    glm::ivec2 u = out.unions[size_t(y)];
    const glm::ivec2 own = out.spans[size_t(y)];
    if (own.y > own.x) u = glm::ivec2(std::min(u.x, own.x - 1), std::max(u.y, own.y + 1));
    if (u.y > u.x) out.finish[size_t(y)] = whole_vectors(u, B / 2, w - B / 2);
  }
  // The row minima in a ring of 2 fm + 1 rows, each made just before the last row that needs
  // it is finished (a whole-image array of them cost a write miss per line: 0.1 ms a frame).
  const int K = 2 * fm + 1;
  out.row_min.resize(size_t(K) * w);
  rows_unions(out.finish, fm, w, out.bounds, out.unions);
  for (int y = 0; y < h + fm; ++y) {
    if (y < h) {
      // Row y's minima over every range of the rows around it.
      const glm::ivec2 u = out.unions[size_t(y)];
      if (u.y > u.x) {
        const glm::ivec2 vs = whole_vectors(u, fm, w - fm);
        with_free_margin(fm, [&](auto R) { row_min_row<R()>(zd + size_t(y) * w, vs.x, vs.y, ring_row(out.row_min, K, w, y)); });
      }
    }
    const int yf = y - fm;  // (its rows' minima, yf - fm .. yf + fm, are in the ring)
    if (yf < 0) continue;
    const glm::ivec2 f = out.finish[size_t(yf)];
    if (f.y <= f.x) continue;
    const float* rows[2 * kImageBorder + 1];
    for (int k = -fm; k <= fm; ++k) rows[k + fm] = ring_row(out.row_min, K, w, yf + k);  // (rows with a span lie kImageBorder inside)
    const size_t base = size_t(yf) * w;
    with_free_margin(fm, [&](auto R) {
      finish_row<R()>(zd + base, w, rows, f.x, f.y, p.silhouette_jump_m, &d[base], &out.quality[base], &out.packed[base]);
    });
  }
}

namespace {

// Per foreground pixel of [x0, x1) of a row, its brick and, per axis, whether the point lies
// within the margin of the brick's lower (bit 0) or upper (bit 1) face with a neighbour
// there: key | faces << 20; background pixels and points off the grid get the key of no
// brick, the brick count, without face bits (the grid has fewer than 2^20 - 1 bricks). And the
// octants of its brick it reaches within the margin (`reach`: bit ox + 2 oy + 4 oz; both
// halves along an axis where the point lies within the margin of the middle).
constexpr int kFaceShift = 20;

struct BrickCodeArgs {
  const float *px, *py, *pz, *zd;
  glm::vec3 origin;
  float inv_side, margin;  // margin in brick units
  int dx, dy, dz;          // bricks per axis
  float fx, fy, fz;        // the same as floats
};

TP_CLONES void brick_code_row(const BrickCodeArgs& a, int x0, int x1, uint32_t* code, uint32_t* reach) {
  // Every field in a local: the stores to `code` could alias the struct's ints otherwise.
  const float *px = a.px, *py = a.py, *pz = a.pz, *zd = a.zd;
  const float m = a.margin, m1 = 1.f - a.margin, inv = a.inv_side, ox = a.origin.x, oy = a.origin.y, oz = a.origin.z;
  const float lower = 0.5f + a.margin, upper = 0.5f - a.margin;
  const float fdx = a.fx, fdy = a.fy, fdz = a.fz;
  const int dx = a.dx, dy = a.dy, dz = a.dz;
  const uint32_t no_brick = uint32_t(dx * dy * dz);
#pragma omp simd
  for (int x = x0; x < x1; ++x) {
    // Foreground points lie in the volume (g >= 0 but for rounding): truncation is the floor.
    float gx = (px[x] - ox) * inv, gy = (py[x] - oy) * inv, gz = (pz[x] - oz) * inv;
    const int inside = int(zd[x] < kForegroundBelow) & int(gx >= 0.f) & int(gy >= 0.f) & int(gz >= 0.f) & int(gx < fdx) &
                       int(gy < fdy) & int(gz < fdz);
    // (clamped, NaN to 0, so the conversion is defined; the result is unused off the grid)
    gx = std::min(std::max(0.f, gx), fdx), gy = std::min(std::max(0.f, gy), fdy), gz = std::min(std::max(0.f, gz), fdz);
    // (trunc, not float(int(g)): GCC does not if-convert the latter)
    const float tx = std::trunc(gx), ty = std::trunc(gy), tz = std::trunc(gz);
    const int bx = int(tx), by = int(ty), bz = int(tz);
    const float fx = gx - tx, fy = gy - ty, fz = gz - tz;
    const int faces = (int(fx < m) & int(bx > 0)) | ((int(fx > m1) & int(bx < dx - 1)) << 1) | ((int(fy < m) & int(by > 0)) << 2) |
                      ((int(fy > m1) & int(by < dy - 1)) << 3) | ((int(fz < m) & int(bz > 0)) << 4) |
                      ((int(fz > m1) & int(bz < dz - 1)) << 5);
    const uint32_t key = uint32_t((bz * dy + by) * dx + bx) | (uint32_t(faces) << kFaceShift);
    code[x] = inside ? key : no_brick;
    // The octants with ox in the reached halves along x (0x55: ox = 0, 0xAA: ox = 1), and so on.
    const uint32_t rx = (fx < lower ? 0x55u : 0u) | (fx >= upper ? 0xAAu : 0u);
    const uint32_t ry = (fy < lower ? 0x33u : 0u) | (fy >= upper ? 0xCCu : 0u);
    const uint32_t rz = (fz < lower ? 0x0Fu : 0u) | (fz >= upper ? 0xF0u : 0u);
    reach[x] = rx & ry & rz;
  }
}

// A row's codes as runs of equal ones: per run its code, the position of its last point and the
// octants its points reach (or-ed), into run_code, run_end and run_reach; returns the number of
// runs. Runs end where the code changes and at the end of every 16 points, so the same code may
// follow itself (its pair is then counted into twice: the same sums). [x0, x1) whole vectors.
#if defined(TP_HAVE_X86_KERNELS)
TP_AVX512_BEGIN
TP_AVX512_FN int code_runs_avx512(const uint32_t* code, const uint32_t* reach, int x0, int x1, uint32_t* run_code, int32_t* run_end,
                                  uint32_t* run_reach) {
  const __m512i iota = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
  const __m512i none = _mm512_set1_epi32(-1);
  int n = 0;
  for (int x = x0; x < x1; x += 16) {
    const __m512i c = _mm512_loadu_si512(code + x);
    __m512i r = _mm512_loadu_si512(reach + x);
    // Each lane or-ed with the lanes before it of the same code (a segmented scan: a same-code
    // lane of an earlier run adds octants its pair holds anyway).
    for (int k = 1; k < 16; k *= 2) {
      const __m512i up = _mm512_sub_epi32(iota, _mm512_set1_epi32(k));  // lane l takes lane l - k
      const __mmask16 has = _mm512_cmpge_epi32_mask(up, _mm512_setzero_si512());
      const __m512i cu = _mm512_mask_permutexvar_epi32(none, has, up, c);
      const __m512i ru = _mm512_maskz_permutexvar_epi32(has, up, r);
      const __mmask16 same = _mm512_mask_cmpeq_epi32_mask(has, cu, c);
      r = _mm512_mask_or_epi32(r, same, r, ru);
    }
    // A run ends where the next lane's code differs, and at lane 15.
    const __m512i next = _mm512_permutexvar_epi32(_mm512_min_epi32(_mm512_add_epi32(iota, _mm512_set1_epi32(1)), _mm512_set1_epi32(15)), c);
    const __mmask16 end = _mm512_cmpneq_epi32_mask(next, c) | __mmask16(0x8000);
    _mm512_storeu_si512(run_code + n, _mm512_maskz_compress_epi32(end, c));
    _mm512_storeu_si512(run_reach + n, _mm512_maskz_compress_epi32(end, r));
    _mm512_storeu_si512(run_end + n, _mm512_maskz_compress_epi32(end, _mm512_add_epi32(iota, _mm512_set1_epi32(x))));
    n += __builtin_popcount(end);
  }
  return n;
}
TP_AVX512_END
#endif

// The octants a point reaching `own` octants of its brick reaches in the neighbour at offset
// (dx, dy, dz) in {-1, 0, 1}^3 (direction (dx + 1) + 3 (dy + 1) + 9 (dz + 1)): its octants'
// coordinates along the axes not crossed, in the neighbour's half next to the point along the
// others.
struct ReachAcross {
  uint8_t mask[27][256];
  constexpr ReachAcross() : mask{} {
    for (int d = 0; d < 27; ++d)
      for (int own = 0; own < 256; ++own) {
        const int dir[3] = {d % 3 - 1, d / 3 % 3 - 1, d / 9 - 1};
        int out = 0;
        for (int o = 0; o < 8; ++o) {
          if (!((own >> o) & 1)) continue;
          int n = 0;
          for (int a = 0; a < 3; ++a) {
            const int c = dir[a] > 0 ? 0 : (dir[a] < 0 ? 1 : (o >> a) & 1);
            n |= c << a;
          }
          out |= 1 << n;
        }
        mask[d][own] = uint8_t(out);
      }
  }
};
constexpr ReachAcross kReachAcross{};

}  // namespace

namespace {

// Bit i set where w[i] != 0, for 64 words (four at a time with SSE2, which every x86-64 has).
inline uint64_t nonzero_words(const uint32_t* w) {
  uint64_t m = 0;
#if defined(__SSE2__)
  const __m128i zero = _mm_setzero_si128();
  for (int i = 0; i < 64; i += 4) {
    const __m128i z = _mm_cmpeq_epi32(_mm_loadu_si128(reinterpret_cast<const __m128i*>(w + i)), zero);
    m |= uint64_t(~_mm_movemask_ps(_mm_castsi128_ps(z)) & 0xF) << i;
  }
#else
  for (int i = 0; i < 64; ++i) m |= uint64_t(w[i] != 0u) << i;
#endif
  return m;
}

}  // namespace

void prefetch_packed(const SensorMaps& maps) {
  if (maps.region.size() != size_t(maps.height) || maps.packed.size() != size_t(maps.width) * size_t(maps.height)) return;
  constexpr int kWordsPerLine = 64 / int(sizeof(uint32_t));
  for (int y = 0; y < maps.height; ++y) {
    const glm::ivec2 r = maps.region[size_t(y)];
    const uint32_t* row = maps.packed.data() + size_t(y) * size_t(maps.width);
    for (int x = r.x; x < r.y; x += kWordsPerLine) __builtin_prefetch(row + x);
  }
}

void count_occupancy(const SensorMaps& maps, const BrickGrid& grid, float margin, std::vector<uint32_t>& counts,
                     OccupancyScratch& scratch, std::vector<int32_t>* touched, std::vector<uint8_t>* octants) {
  // More bricks than the code holds (never at 1 cm over a room), or more pixels than a tally
  // counts (2^24: beyond 4096 x 4096): point by point.
  if (grid.count() >= (1 << kFaceShift) - 1 || size_t(maps.width) * size_t(maps.height) >= (size_t(1) << 24)) {
    count_occupancy_points(maps, grid, margin, counts, octants);
    if (touched)
      for (int b = 0; b < grid.count(); ++b)
        if (counts[size_t(b)]) touched->push_back(b);
    return;
  }
  BrickCodeArgs a;
  a.origin = grid.origin;
  a.inv_side = 1.f / grid.brick_side();
  a.margin = margin * a.inv_side;
  a.dx = grid.dims.x, a.dy = grid.dims.y, a.dz = grid.dims.z;
  a.fx = float(a.dx), a.fy = float(a.dy), a.fz = float(a.dz);
  const int step[3] = {1, grid.dims.x, grid.dims.x * grid.dims.y};
  const int w = maps.width;
  // (runs: at most one a point, and each vector's compressed stores write 16 lanes)
  const size_t runs = size_t(w) + 16;
  scratch.row.resize(2 * size_t(w) + 3 * runs);
  uint32_t* code = scratch.row.data();
  uint32_t* reach = scratch.row.data() + w;
  uint32_t* run_code = scratch.row.data() + 2 * w;
  int32_t* run_end = reinterpret_cast<int32_t*>(run_code + runs);
  uint32_t* run_reach = run_code + 2 * runs;
  static const bool have_avx512 = isa_supported(Isa::kAvx512);
  const bool vector_runs = scratch.vector_runs && have_avx512;
  (void)run_code, (void)run_end, (void)run_reach, (void)vector_runs;
  uint8_t* oct = octants ? octants->data() : nullptr;
  // The points are gathered per brick and face code first (in a slot per brick touched), so
  // the bricks and neighbours each pair counts into are visited once per pair: on the default
  // capture 3,557 pairs for 82,907 points, where runs of equal codes (3.9 points on average:
  // the face flags change every few pixels) made 54,210 visits and a mispredicted branch at
  // every run's end. A pair's tally is one word, its points' count times 256 or-ed with the
  // octants they reach: one read-modify-write a point (a count and a byte of octants apart,
  // each point's second store, a byte, made the compiler reload the slot behind it). The
  // background (and points off the grid) tally into a slot of their own, the key past the
  // last brick's, rather than behind a branch (which mispredicted at every gap in a span).
  // (Four copies of the tallies, point x into copy x % 4 so that neighbouring points' updates
  // do not wait on each other's stores: occupancy 1.06, slower.)
  const int none = grid.count();
  if (scratch.slot_of.size() != size_t(none) + 1) scratch.slot_of.assign(size_t(none) + 1, -1);
  int32_t* slot_of = scratch.slot_of.data();
  scratch.slot_brick.clear();
  scratch.tally.clear();
  uint32_t* tally = scratch.tally.data();
  for (int y = 0; y < maps.height; ++y) {
    const glm::ivec2 vs = vector_span(maps.spans[size_t(y)], w);
    if (vs.y <= vs.x) continue;
    const size_t base = size_t(y) * w;
    a.px = maps.soa[0].data() + base, a.py = maps.soa[1].data() + base, a.pz = maps.soa[2].data() + base;
    a.zd = maps.fg_depth.data() + base;
    brick_code_row(a, vs.x, vs.y, code, reach);
    // One tally update per run of equal codes (runs: 3.9 points on average), made in vector
    // registers where the CPU has AVX-512, else point by point.
    auto add = [&](uint32_t c, uint32_t points, uint32_t r) {
      const int key = int(c & ((1u << kFaceShift) - 1));
      int32_t slot = slot_of[key];
      if (slot < 0) {
        slot = slot_of[key] = int32_t(scratch.slot_brick.size());
        scratch.slot_brick.push_back(key);
        scratch.tally.resize(scratch.tally.size() + 64, 0u);
        tally = scratch.tally.data();
      }
      uint32_t& t = tally[size_t(slot) * 64 + (c >> kFaceShift)];
      t = (t + 256u * points) | r;
    };
    int x = vs.x;
#if defined(TP_HAVE_X86_KERNELS)
    if (vector_runs) {
      const int whole = vs.x + (vs.y - vs.x) / 16 * 16;
      const int n = code_runs_avx512(code, reach, vs.x, whole, run_code, run_end, run_reach);
      int32_t last = vs.x - 1;
      for (int k = 0; k < n; ++k) {
        add(run_code[k], uint32_t(run_end[k] - last), run_reach[k]);
        last = run_end[k];
      }
      x = whole;
    }
#endif
    for (; x < vs.y; ++x) add(code[x], 1u, reach[x]);
  }
  auto bump = [&](int key, uint32_t n, uint32_t r) {
    uint32_t& c = counts[size_t(key)];
    if (touched && c == 0) touched->push_back(key);
    c += n;
    if (oct) oct[key] |= uint8_t(r);
  };
  // Per face code, the key offsets of those neighbours (every combination of the neighbours
  // across the faces the points are near: subsets of up to three axes), made once per call.
  struct Neighbours {
    int count;
    int offset[7];
    uint8_t direction[7];  // ReachAcross's direction of each
  } neighbours[64];
  for (int faces = 0; faces < 64; ++faces) {
    int offset[3], axes = 0;
    for (int ax = 0; ax < 3; ++ax) {
      const int f = (faces >> (2 * ax)) & 3;
      offset[ax] = f == 1 ? -step[ax] : (f == 2 ? step[ax] : 0);
      axes |= (f != 0) << ax;
    }
    Neighbours& nb = neighbours[faces];
    nb.count = 0;
    for (int sub = axes; sub; sub = (sub - 1) & axes) {
      int direction = 0;
      for (int ax = 0, scale = 1; ax < 3; ++ax, scale *= 3) {
        const int f = ((sub >> ax) & 1) ? (faces >> (2 * ax)) & 3 : 0;
        direction += (f == 1 ? 0 : (f == 2 ? 2 : 1)) * scale;
      }
      nb.direction[nb.count] = uint8_t(direction);
      nb.offset[nb.count++] = ((sub & 1) ? offset[0] : 0) + ((sub & 2) ? offset[1] : 0) + ((sub & 4) ? offset[2] : 0);
    }
  }
  for (size_t slot = 0; slot < scratch.slot_brick.size(); ++slot) {
    const int key = scratch.slot_brick[slot];
    slot_of[key] = -1;
    if (key == none) continue;
    const uint32_t* t = &tally[slot * 64];
    // (the face codes the brick's points have, as bits: a slot holds a few of the 64, and a
    // branch per code mispredicted)
    for (uint64_t used = nonzero_words(t); used; used &= used - 1) {
      const int faces = __builtin_ctzll(used);
      const uint32_t n = t[faces] >> 8, r = t[faces] & 0xFFu;
      const Neighbours& nb = neighbours[faces];
      bump(key, n, r);
      for (int k = 0; k < nb.count; ++k) bump(key + nb.offset[k], n, kReachAcross.mask[nb.direction[k]][r]);
    }
  }
}

void count_occupancy_points(const SensorMaps& maps, const BrickGrid& grid, float margin, std::vector<uint32_t>& counts,
                            std::vector<uint8_t>* octants) {
  const float inv_side = 1.f / grid.brick_side();
  const float m = margin * inv_side;  // margin in brick units
  const int step[3] = {1, grid.dims.x, grid.dims.x * grid.dims.y};
  for (int y = 0; y < maps.height; ++y)
    for (int x = maps.spans[size_t(y)].x; x < maps.spans[size_t(y)].y; ++x) {
      const size_t i = size_t(y) * maps.width + x;
      if (!maps.foreground[i]) continue;
      const glm::vec3 g = (maps.point(i) - grid.origin) * inv_side;
      // Foreground points lie in the volume (g >= 0 but for rounding): truncation is the floor.
      const glm::ivec3 b(int(g.x), int(g.y), int(g.z));
      if (!grid.contains(b)) continue;
      const glm::vec3 f = g - glm::vec3(b);
      // Per axis, the neighbour whose face lies within the margin (if it exists): the point
      // counts into every combination of those neighbours, found as subsets of a 3-bit set.
      // Per axis too, the halves of the brick (octant coordinate 0 or 1) the point lies within
      // the margin of; in a neighbour, only its half next to the point.
      int offset[3] = {0, 0, 0}, axes = 0, own[3], across[3];
      for (int a = 0; a < 3; ++a) {
        const int dir = f[a] < m ? -1 : (f[a] > 1.f - m ? 1 : 0);
        const int nb = b[a] + dir;
        if (dir != 0 && nb >= 0 && nb < grid.dims[a]) {
          offset[a] = dir * step[a];
          axes |= 1 << a;
        }
        own[a] = (f[a] < 0.5f + m ? 1 : 0) | (f[a] >= 0.5f - m ? 2 : 0);
        across[a] = dir < 0 ? 2 : 1;
      }
      auto reach = [&](int sub) {
        uint8_t mask = 0;
        for (int o = 0; o < 8; ++o) {
          bool in = true;
          for (int a = 0; a < 3; ++a) in = in && ((((sub >> a) & 1) ? across[a] : own[a]) >> ((o >> a) & 1) & 1);
          if (in) mask |= uint8_t(1u << o);
        }
        return mask;
      };
      const int key = grid.index(b);
      ++counts[size_t(key)];
      if (octants) (*octants)[size_t(key)] |= reach(0);
      for (int sub = axes; sub; sub = (sub - 1) & axes) {
        const size_t nb = size_t(key + ((sub & 1) ? offset[0] : 0) + ((sub & 2) ? offset[1] : 0) + ((sub & 4) ? offset[2] : 0));
        ++counts[nb];
        if (octants) (*octants)[nb] |= reach(sub);
      }
    }
}

namespace {

// One output row of downsample_color over blocks [bx0, bx1): the block row's channel sums per
// input column in acc (from column bx0 s on), S columns a block (a constant for 2..8; 0: s);
// full blocks first with the rounded mean (sum + cnt / 2) / cnt as a multiply by
// ceil(2^32 / cnt) and a shift (exact: the sums stay under 2^15 and cnt under 2^8), then a
// partial block at the right edge of the image.
template <int S>
void color_block_row(const uint32_t* acc, int cols, int s, int rows, int blocks, uint8_t* o) {
  const int n = S > 0 ? S : s;
  const int full = std::min(blocks, cols / n);
  const uint32_t cnt = uint32_t(rows * n), half = cnt / 2;
  const uint64_t magic = ((uint64_t(1) << 32) + cnt - 1) / cnt;
  for (int x = 0; x < full; ++x)
    for (int k = 0; k < 3; ++k) {
      uint32_t sum = 0;
      for (int j = 0; j < n; ++j) sum += acc[size_t(x * n + j) * 3 + size_t(k)];
      o[size_t(x) * 3 + size_t(k)] = uint8_t((uint64_t(sum + half) * magic) >> 32);
    }
  if (full < blocks) {
    const uint32_t c = uint32_t(rows * (cols - full * n));
    for (int k = 0; k < 3; ++k) {
      uint32_t sum = 0;
      for (int xx = full * n; xx < cols; ++xx) sum += acc[size_t(xx) * 3 + size_t(k)];
      o[size_t(full) * 3 + size_t(k)] = uint8_t((sum + c / 2) / c);
    }
  }
}

}  // namespace

// Each block row's input rows summed into one row of column sums (contiguous: vectorized),
// then the blocks' sums and means per output pixel. (The earlier pixel-by-pixel loop with a
// division per channel took 2.5 ms per 1280 x 720 image at scale 2; the means are the same.)
void downsample_color_region(const ColorImage& in, int scale, int bx0, int by0, int bx1, int by1, ColorImage& out) {
  const int s = std::max(1, scale);
  const int W = in.width, H = in.height;
  const int w = (W + s - 1) / s, h = (H + s - 1) / s;
  if (out.width != w || out.height != h || out.channels != 3) out.resize(w, h, 3);
  bx0 = std::max(bx0, 0), by0 = std::max(by0, 0), bx1 = std::min(bx1, w), by1 = std::min(by1, h);
  if (bx1 <= bx0 || by1 <= by0 || in.channels != 3) return;
  const size_t row_bytes = size_t(W) * 3;
  const int c0 = bx0 * s, cols = std::min(W, bx1 * s) - c0;
  const size_t n = size_t(cols) * 3;
  std::vector<uint32_t> acc(n);
  uint32_t* a = acc.data();
  for (int y = by0; y < by1; ++y) {
    const int y0 = y * s, y1 = std::min(H, y0 + s);
    const uint8_t* r0 = &in.data[size_t(y0) * row_bytes + size_t(c0) * 3];
    for (size_t i = 0; i < n; ++i) a[i] = r0[i];
    for (int yy = y0 + 1; yy < y1; ++yy) {
      const uint8_t* r = &in.data[size_t(yy) * row_bytes + size_t(c0) * 3];
      for (size_t i = 0; i < n; ++i) a[i] += r[i];
    }
    uint8_t* o = &out.data[(size_t(y) * size_t(w) + size_t(bx0)) * 3];
    with_block_width(s, [&](auto S) { color_block_row<S()>(a, cols, s, y1 - y0, bx1 - bx0, o); });
  }
}

void downsample_color(const ColorImage& in, int scale, ColorImage& out) {
  if (std::max(1, scale) == 1) {
    out = in;
    return;
  }
  downsample_color_region(in, scale, 0, 0, in.width, in.height, out);
}

}  // namespace tp
