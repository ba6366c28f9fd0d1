#include "tp/recon/texture.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>

#if defined(TP_HAVE_X86_KERNELS)
#include <immintrin.h>
#endif

#include "tp/core/mesh.h"
#include "tp/core/raster_batch.h"
#include "tp/core/timing.h"
#include "tp/core/vectorize.h"
#include "tp/recon/integrate.h"  // (isa_supported)

namespace tp {

int texture_scale_for(float texture_lod, int max_scale) {
  if (!(texture_lod > 0.f)) return std::max(1, max_scale);
  return std::clamp(int(std::floor(1.f / std::min(texture_lod, 1.f) + 1e-3f)), 1, std::max(1, max_scale));
}

namespace {

// Triangles tris[order[k]] (order null: tris[k]) into out_tris[k] with their vertices renumbered
// in order of first use, and those vertices' positions into out_positions (no unused ones),
// with their sources (source[v] into out_source) when `source` is given; `remap` is scratch.
// out_tris may be tris itself when order is null.
void renumber_by_first_use(const glm::vec3* positions, size_t nv, const glm::uvec3* tris, const uint32_t* order, size_t nt,
                           std::vector<uint32_t>& remap, std::vector<glm::vec3>& out_positions, glm::uvec3* out_tris,
                           const uint32_t* source = nullptr, std::vector<uint32_t>* out_source = nullptr) {
  remap.assign(nv, UINT32_MAX);
  out_positions.resize(nv + 1);  // (+1: the store past the last vertex below)
  for (size_t k = 0; k < nt; ++k) out_tris[k] = tris[order ? order[k] : k];
  glm::vec3* out = out_positions.data();
  uint32_t used = 0;
  if (source && out_source) {
    out_source->resize(nv + 1);
    uint32_t* src = out_source->data();
    used = number_by_first_use(out_tris, nt, remap.data(), [&](uint32_t to, uint32_t v) { out[to] = positions[v], src[to] = source[v]; });
    out_source->resize(used);
  } else {
    used = number_by_first_use(out_tris, nt, remap.data(), [&](uint32_t to, uint32_t v) { out[to] = positions[v]; });
  }
  out_positions.resize(used);
}

}  // namespace

void canonicalize_vertices(AvatarGeometry& g) {
  const std::vector<glm::vec3> positions = std::move(g.positions);
  std::vector<uint32_t> remap;
  renumber_by_first_use(positions.data(), positions.size(), g.triangles.data(), nullptr, g.triangles.size(), remap, g.positions,
                        g.triangles.data());
}

void triangle_sensors(const TexturedAvatar& avatar, std::vector<uint8_t>& out) {
  out.assign(avatar.geometry.triangles.size(), 0);
  for (const BlendedTexture& bt : avatar.textures)
    if (uint64_t(bt.first_triangle) + bt.triangle_count <= out.size() && bt.sensor >= 0 && bt.sensor < 255)
      std::fill_n(out.begin() + bt.first_triangle, bt.triangle_count, uint8_t(bt.sensor));
}

TextureBuilder::TextureBuilder(SensorRig rig, std::shared_ptr<const CalibrationSet> calibration, TextureParams params)
    : rig_(std::move(rig)), cal_(std::move(calibration)), params_(params), pick_points_(pick_points_for(params_.simd_compaction)) {
  scaled_.resize(rig_.sensors.size());
}

namespace {

constexpr int kMaxBlendSensors = 32;
constexpr size_t kPrefetchTriangles = 4096;  // triangles to weigh from which a sensor's packed map is fetched first
constexpr uint8_t kFallback = 1, kUntextured = 2;  // TriangleWeights::flags

// Bilinear colour at continuous texel coordinates (texel centres at + 0.5), clamped to the image.
inline glm::vec3 sample_color(const ColorImage& img, glm::vec2 t) {
  const float x = clamp_from_zero(t.x - 0.5f, float(img.width - 1)), y = clamp_from_zero(t.y - 0.5f, float(img.height - 1));
  const int x0 = std::min(int(x), img.width - 2 < 0 ? 0 : img.width - 2), y0 = std::min(int(y), img.height - 2 < 0 ? 0 : img.height - 2);
  const int x1 = std::min(x0 + 1, img.width - 1), y1 = std::min(y0 + 1, img.height - 1);
  const float fx = x - float(x0), fy = y - float(y0);
  const uint8_t* p00 = &img.data[(size_t(y0) * img.width + x0) * 3];
  const uint8_t* p10 = &img.data[(size_t(y0) * img.width + x1) * 3];
  const uint8_t* p01 = &img.data[(size_t(y1) * img.width + x0) * 3];
  const uint8_t* p11 = &img.data[(size_t(y1) * img.width + x1) * 3];
  glm::vec3 c;
  for (int k = 0; k < 3; ++k) {
    const float a = float(p00[k]) + (float(p10[k]) - float(p00[k])) * fx;
    const float b = float(p01[k]) + (float(p11[k]) - float(p01[k])) * fx;
    c[k] = a + (b - a) * fy;
  }
  return c;
}

// Per triangle: its normal (unnormalized, counter-clockwise front) and centroid, 3 floats each.
// Scalar: vectorized across triangles, the corners' nine gathers and the strided stores took
// longer (weigh 0.95 against it, mode I).
__attribute__((optimize("no-tree-vectorize"))) void face_normals(const uint32_t* tri, const float* pos, int nt, float* normal, float* centroid) {
  for (int t = 0; t < nt; ++t) {
    const int a = 3 * int(tri[3 * t]), b = 3 * int(tri[3 * t + 1]), c = 3 * int(tri[3 * t + 2]);
    const float ux = pos[b] - pos[a], uy = pos[b + 1] - pos[a + 1], uz = pos[b + 2] - pos[a + 2];
    const float vx = pos[c] - pos[a], vy = pos[c + 1] - pos[a + 1], vz = pos[c + 2] - pos[a + 2];
    normal[3 * t] = uy * vz - uz * vy;
    normal[3 * t + 1] = uz * vx - ux * vz;
    normal[3 * t + 2] = ux * vy - uy * vx;
    centroid[3 * t] = (pos[a] + pos[b] + pos[c]) / 3.f;
    centroid[3 * t + 1] = (pos[a + 1] + pos[b + 1] + pos[c + 1]) / 3.f;
    centroid[3 * t + 2] = (pos[a + 2] + pos[b + 2] + pos[c + 2]) / 3.f;
  }
}

// PickPointsFn (the triangles facing a sensor with their centroids, the vertices a sensor
// blends into with their positions, and without points the texels a sensor blends into; the
// decoder's vertices of a sensor's triangles).
int pick_points_plain(const uint32_t* bits, const float* points, int n, uint32_t bit, int32_t* pick, float* at) {
  int np = 0;
  if (!points) {
    for (int i = 0; i < n; ++i) {  // (compacted without a branch)
      pick[np] = i;
      np += int((bits[i] & bit) != 0u);
    }
    return np;
  }
  for (int i = 0; i < n; ++i) {
    pick[np] = i;
    at[3 * np] = points[3 * i], at[3 * np + 1] = points[3 * i + 1], at[3 * np + 2] = points[3 * i + 2];
    np += int((bits[i] & bit) != 0u);
  }
  return np;
}
#if defined(TP_HAVE_X86_KERNELS)
// The same 16 at a time, compressed in registers and stored whole: the indices, and the 48
// floats of their points as three vectors under the mask with each bit tripled.
TP_AVX512_BEGIN
TP_AVX512_FN int pick_points_avx512(const uint32_t* bits, const float* points, int nt, uint32_t bit, int32_t* pick, float* at) {
  static constexpr uint16_t kTriple[16] = {0x000, 0x007, 0x038, 0x03F, 0x1C0, 0x1C7, 0x1F8, 0x1FF,
                                           0xE00, 0xE07, 0xE38, 0xE3F, 0xFC0, 0xFC7, 0xFF8, 0xFFF};
  const __m512i iota = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
  const __m512i b = _mm512_set1_epi32(int32_t(bit));
  int n = 0;
  for (int t = 0; t < nt; t += 16) {
    const int k = nt - t >= 16 ? 16 : nt - t;
    const uint64_t valid48 = k == 16 ? (uint64_t(1) << 48) - 1 : (uint64_t(1) << (3 * k)) - 1;
    const __mmask16 m = _mm512_test_epi32_mask(_mm512_maskz_loadu_epi32(__mmask16((1u << k) - 1u), bits + t), b);
    _mm512_storeu_si512(pick + n, _mm512_maskz_compress_epi32(m, _mm512_add_epi32(iota, _mm512_set1_epi32(t))));
    if (!points) {
      n += __builtin_popcount(m);
      continue;
    }
    const uint64_t m48 = uint64_t(kTriple[m & 15]) | uint64_t(kTriple[(m >> 4) & 15]) << 12 | uint64_t(kTriple[(m >> 8) & 15]) << 24 |
                         uint64_t(kTriple[m >> 12]) << 36;
    float* out = at + 3 * n;
    for (int q = 0; q < 3; ++q) {
      const __mmask16 lq = __mmask16(valid48 >> (16 * q));
      const __mmask16 mq = __mmask16(m48 >> (16 * q));
      const __m512 v = _mm512_maskz_loadu_ps(lq, points + 3 * t + 16 * q);
      _mm512_storeu_ps(out, _mm512_maskz_compress_ps(mq, v));
      out += __builtin_popcount(mq);
    }
    n += __builtin_popcount(m);
  }
  return n;
}
TP_AVX512_END
#endif

}  // namespace

PickPointsFn pick_points_for(bool simd) {
#if defined(TP_HAVE_X86_KERNELS)
  if (simd && isa_supported(Isa::kAvx512)) return &pick_points_avx512;
#endif
  (void)simd;
  return &pick_points_plain;
}

namespace {

// Bit k of facing[t] set where triangle t's front faces the eye.
TP_CLONES void add_facing(const float* normal, const float* centroid, int nt, glm::vec3 eye, uint32_t k, uint32_t* facing) {
  const float ex = eye.x, ey = eye.y, ez = eye.z;
#pragma omp simd
  for (int t = 0; t < nt; ++t) {
    const float d = normal[3 * t] * (ex - centroid[3 * t]) + normal[3 * t + 1] * (ey - centroid[3 * t + 1]) +
                    normal[3 * t + 2] * (ez - centroid[3 * t + 2]);
    facing[t] |= uint32_t(d > 0.f) << k;
  }
}

// Algorithm 1's get_weight at the centroids of triangles pick[0, n) (those facing the sensor)
// for one sensor: quality / (distance + eps) where the sensor's processed depth agrees with the
// centroid's within `agree`, else 0. The centroids (3 floats each, in pick order) and their
// homogeneous depth pixels C_tsdf->d (hx, hy, hz, rows of n) come in; vectorized across the
// triangles (one gather: the packed word): the pixel is clamped into the map so its load is
// always valid, and one condition decides at the end. (GCC 12 vectorizes neither a load at a
// conditionally chosen index nor this chain of int-converted conditions.)
struct CentroidWeightArgs {
  const float* centroid;   // 3 floats per picked triangle
  const float *hx, *hy, *hz;
  const uint32_t* packed;  // the sensor's packed depth and quality at the geometry level
  int width, height;
  float inv_scale;
  glm::vec3 eye;
  float agree, epsilon;
  float* scratch;          // n floats
};

TP_CLONES void centroid_weights(const CentroidWeightArgs& a, const int32_t* pick, int n, float* out) {
  const float* cen = a.centroid;
  const float *hxs = a.hx, *hys = a.hy, *hzs = a.hz;
  const uint32_t* packed = a.packed;
  const int w = a.width;
  const float inv_scale = a.inv_scale, ex = a.eye.x, ey = a.eye.y, ez = a.eye.z, agree = a.agree, eps = a.epsilon;
  const float umax = float(w) / inv_scale, vmax = float(a.height) / inv_scale;
  const float fw = float(w), fh = float(a.height), xmax = float(w - 1), ymax = float(a.height - 1);
  float* sc = a.scratch;
#pragma omp simd
  for (int k = 0; k < n; ++k) {
    const float hx = hxs[k], hy = hys[k], hz = hzs[k];
    const float iz = 1.f / (hz > 1e-4f ? hz : 1.f), u = hx * iz, v = hy * iz;
    const float sx = (u + 0.5f) * inv_scale, sy = (v + 0.5f) * inv_scale;
    const int px = int(std::min(std::max(sx, 0.f), xmax)), py = int(std::min(std::max(sy, 0.f), ymax));
    // Depth and quality from the packed word integration read.
    const uint32_t word = packed[py * w + px], code = word & kPackedFree;
    const float d = float(int(code)) * (1.f / kPackedDepthPerMetre), q = float(int(word >> 20)) * (1.f / 4095.f);
    const float tx = ex - cen[3 * k], ty = ey - cen[3 * k + 1], tz = ez - cen[3 * k + 2];
    const bool ok = (hz > 1e-4f) & (u >= -0.5f) & (v >= -0.5f) & (u < umax) & (v < vmax) & (sx < fw) & (sy < fh) & (code != 0u) &
                    (code != kPackedFree) & (q > 0.f) & (std::abs(d - hz) < agree);
    sc[k] = ok ? q / (std::sqrt(tx * tx + ty * ty + tz * tz) + eps) : 0.f;
  }
  // (the picked triangles are distinct)
  for (int k = 0; k < n; ++k) out[pick[k]] = sc[k];
}

// For NS sensors at once (the rig's count known when compiled): per triangle t, the sum of
// the sensors' weights w[s * nt + t], the best sensor (the first of equal weights, -1 for
// none), the weights times 1 / sum into rows[t * NS + s] (0 where the sum is 0) and bit s of
// bits[t] where that is positive: what add_best and normalize_into give, in one pass.
template <int NS>
TP_CLONES void best_and_normalized(const float* w, int nt, int* best_s, float* rows, uint32_t* bits) {
#pragma omp simd
  for (int t = 0; t < nt; ++t) {
    float sum = 0.f, best = 0.f;
    int bs = -1;
    for (int s = 0; s < NS; ++s) {
      const float x = w[s * nt + t];
      sum += x;
      const int better = int(x > best);
      best = better ? x : best;
      bs = better ? s : bs;
    }
    const float inv = sum > 0.f ? 1.f / sum : 0.f;
    uint32_t b = 0;
    for (int s = 0; s < NS; ++s) {
      const float x = w[s * nt + t] * inv;
      rows[t * NS + s] = x;
      b |= x > 0.f ? 1u << s : 0u;
    }
    best_s[t] = bs;
    bits[t] = b;
  }
}

// One sensor's weights into every triangle's running sum and best (the first of equal weights).
TP_CLONES void add_best(const float* w, int nt, int s, float* sum, float* best_w, int* best_s) {
#pragma omp simd
  for (int t = 0; t < nt; ++t) {
    const float x = w[t];
    sum[t] += x;
    const int better = int(x > best_w[t]);
    best_w[t] = better ? x : best_w[t];
    best_s[t] = better ? s : best_s[t];
  }
}

// One sensor's weights times each triangle's 1 / sum into the per-triangle rows (ns weights a
// triangle), and its bit into the triangle's sensors that take part.
TP_CLONES void normalize_into(const float* w, const float* inv_sum, int nt, int s, int ns, uint32_t bit, float* rows, uint32_t* bits) {
#pragma omp simd
  for (int t = 0; t < nt; ++t) {
    const float x = w[t] * inv_sum[t];
    rows[t * ns + s] = x;
    bits[t] |= x > 0.f ? bit : 0u;
  }
}

// The fallback's two candidates of one sensor for triangles fb[0, n) (centroids cen, 3 floats
// each; hc and hd: C_tsdf->c and C_tsdf->d sampled at them, x, y, z rows of n): f, how much the
// triangle faces the sensor (-inf where the colour image does not contain the centroid), and
// gap, how far in front of the centroid the sensor's depth map holds a surface (+inf where it
// holds none in front, or the centroid lies outside either image).
struct FallbackArgs {
  const uint32_t* fb;      // the triangles
  const float* normal;     // 3 floats per triangle (all triangles)
  const float* cen;        // 3 floats per fallback triangle
  const float* hc;
  const float* hd;
  glm::vec3 eye;
  float texture_scale;
  int color_width, color_height;
  const uint32_t* packed;  // the sensor's packed depth and quality at the geometry level
  float depth_scale;
  int width, height;
};

// Sensor s's candidates into the best so far: the most facing (the first of equal ones) and
// the nearest gap.
TP_CLONES void keep_fallback_candidates(const float* f, const float* gap, int n, int s, float* best_f, int* best_s, float* best_gap,
                                        int* hidden_s) {
#pragma omp simd
  for (int i = 0; i < n; ++i) {
    const bool more = f[i] > best_f[i], nearer = gap[i] < best_gap[i];
    best_f[i] = more ? f[i] : best_f[i];
    best_s[i] = more ? s : best_s[i];
    best_gap[i] = nearer ? gap[i] : best_gap[i];
    hidden_s[i] = nearer ? s : hidden_s[i];
  }
}

TP_CLONES void fallback_candidates(const FallbackArgs& a, int n, float* f, float* gap) {
  const uint32_t* fb = a.fb;
  const float *nrm = a.normal, *cen = a.cen, *hc = a.hc, *hd = a.hd;
  const uint32_t* packed = a.packed;
  const float ex = a.eye.x, ey = a.eye.y, ez = a.eye.z, ts = a.texture_scale, ds = a.depth_scale;
  const float cw = float(a.color_width), ch = float(a.color_height), fw = float(a.width), fh = float(a.height);
  const float xmax = float(a.width - 1), ymax = float(a.height - 1);
  const int w = a.width;
#pragma omp simd
  for (int i = 0; i < n; ++i) {
    // (as lookup_pixel: a point behind the camera has no pixel)
    const float cz = hc[2 * n + i], icz = 1.f / (cz > 1e-6f ? cz : 1.f);
    const float tcx = ((cz > 1e-6f ? hc[i] * icz : 0.f) + 0.5f) / ts, tcy = ((cz > 1e-6f ? hc[n + i] * icz : 0.f) + 0.5f) / ts;
    const bool in_color = (cz > 1e-4f) & (tcx >= 0.f) & (tcy >= 0.f) & (tcx < cw) & (tcy < ch);
    const int t = int(fb[i]);
    const float dx = ex - cen[3 * i], dy = ey - cen[3 * i + 1], dz = ez - cen[3 * i + 2];
    const float inv = 1.f / std::sqrt(dx * dx + dy * dy + dz * dz);
    const float facing = nrm[3 * t] * (dx * inv) + nrm[3 * t + 1] * (dy * inv) + nrm[3 * t + 2] * (dz * inv);
    f[i] = in_color ? facing : -INFINITY;
    const float z = hd[2 * n + i], iz = 1.f / (z > 1e-6f ? z : 1.f);
    const float sx = ((z > 1e-6f ? hd[i] * iz : 0.f) + 0.5f) / ds, sy = ((z > 1e-6f ? hd[n + i] * iz : 0.f) + 0.5f) / ds;
    // (the pixel clamped into the map so the load is always valid; the test below decides)
    const int px = int(std::min(std::max(sx, 0.f), xmax)), py = int(std::min(std::max(sy, 0.f), ymax));
    const uint32_t code = packed[py * w + px] & kPackedFree;
    const float g = z - float(int(code)) * (1.f / kPackedDepthPerMetre);
    const bool in_front = in_color & (z > 1e-4f) & (sx >= 0.f) & (sy >= 0.f) & (sx < fw) & (sy < fh) & (code != 0u) & (code != kPackedFree) &
                          (g > 0.f);
    gap[i] = in_front ? g : INFINITY;
  }
}

// A batch of one sensor's triangles in its texture (kCoverBatch at most): corners, pixel box
// (as triangle_pixel_box of the corners - 0.5 gives it: texel (x, y) is covered when its
// centre lies inside) and kind; small ones (box under 4 x 4) go into the coverage batch, every
// other lane of it gets an empty triangle. Vectorized across triangles.
enum : int32_t { kSkipTriangle, kSmallTriangle, kLargeTriangle };
struct BatchSetupArgs {
  const uint32_t* order;   // the batch's triangles
  const uint32_t* tri;     // 3 vertex ids per triangle
  const float* texel;      // per vertex and sensor: texel (x, y) at (v * ns + s) * 2
  const float* weights;    // per triangle and sensor
  int ns, s, width, height;
};

TP_CLONES void batch_setup(const BatchSetupArgs& a, int n, CoverBatch& cb, int32_t* kind, int32_t* bx0, int32_t* by0, int32_t* bx1,
                           int32_t* by1) {
  const uint32_t* order = a.order;
  const uint32_t* tri = a.tri;
  const float* tx = a.texel;
  const float* wt = a.weights;
  const int ns = a.ns, s = a.s, w = a.width, h = a.height;
#pragma omp simd
  for (int j = 0; j < n; ++j) {
    const int t = int(order[j]);
    const int i0 = (int(tri[3 * t]) * ns + s) * 2, i1 = (int(tri[3 * t + 1]) * ns + s) * 2, i2 = (int(tri[3 * t + 2]) * ns + s) * 2;
    const float ax = tx[i0], ay = tx[i0 + 1], bx = tx[i1], by = tx[i1 + 1], cx = tx[i2], cy = tx[i2 + 1];
    int x0, y0, x1, y1;
    pixel_range(std::min(ax, std::min(bx, cx)) - 0.5f, std::max(ax, std::max(bx, cx)) - 0.5f, w, x0, x1);
    pixel_range(std::min(ay, std::min(by, cy)) - 0.5f, std::max(ay, std::max(by, cy)) - 0.5f, h, y0, y1);
    const bool drawn = (wt[t * ns + s] > 0.f) & (x0 <= x1) & (y0 <= y1);
    const bool small = drawn & (x1 - x0 < 4) & (y1 - y0 < 4);
    kind[j] = drawn ? (small ? kSmallTriangle : kLargeTriangle) : kSkipTriangle;
    bx0[j] = x0, by0[j] = y0, bx1[j] = x1, by1[j] = y1;
    cb.ax[j] = small ? ax : 0.f, cb.ay[j] = small ? ay : 0.f, cb.bx[j] = small ? bx : 0.f;
    cb.by[j] = small ? by : 0.f, cb.cx[j] = small ? cx : 0.f, cb.cy[j] = small ? cy : 0.f;
    cb.x0[j] = small ? x0 : 0, cb.y0[j] = small ? y0 : 0, cb.x1[j] = small ? x1 : 0, cb.y1[j] = small ? y1 : 0;
  }
}

// The texels of a batch's small triangles, blended across texels at once (the scalar blend of
// large triangles in build() is the reference: the same operations in the same order, without
// contraction into fused multiply-adds, so both give the same bytes). Per texel: the best
// sensor's own pixel times its weight, then, sensor by sensor in increasing order, every other
// sensor that blends into the triangle: its bilinear colour at the texel's point (through its
// corners' texels) times its weight.
struct TexelJobs {
  static constexpr int kCapacity = kCoverBatch * 16;  // a batch of small triangles covers at most this many
  static constexpr int kSlack = 16;                   // (past them: a triangle's 16 slots may be stored whole)
  int n = 0;
  int32_t x[kCapacity + kSlack], y[kCapacity + kSlack], tri[kCapacity + kSlack];
  uint32_t blend[kCapacity + kSlack];  // the triangle's blending sensors, but the best one
  int32_t slot[kCapacity + kSlack];    // where its weights are in the batch's coverage: k * kCoverBatch + j (CoverBatch::l0[k][j])
  uint32_t rgb[kCapacity];     // the results: r | g << 8 | b << 16
  int32_t texel[kCapacity];   // and where they go: y * width + x
  int32_t x0, y0, x1, y1;     // the texels' box (x1, y1 exclusive)
};
struct BlendJobArgs {
  const float *l0, *l1, *l2;   // the batch's coverage weights (CoverBatch::l0 ... as flat arrays, at TexelJobs::slot)
  const uint8_t* own_pixels;  // the best sensor's colour image (width x height x 3)
  const uint8_t* const* pixels;  // per sensor, its colour image at the texture level
  const int* widths;
  const int* heights;
  const uint32_t* tri;        // 3 vertex ids per triangle
  const float* texel;         // per vertex and sensor: texel (x, y) at (v * ns + s) * 2
  const float* weights;       // per triangle and sensor
  uint32_t others;            // bit s: some triangle of the jobs blends sensor s (not the best one)
  TextureBuilder::PickPointsFn pick;  // (without points: the texels a sensor blends into)
  int ns, hs, width, height;
};
// (unaligned, aliasing 32-bit loads, gathered: a pixel's three colour bytes and one more. The
// word's offset is kept inside the image, 4 bytes or more, and shifted down to the pixel.)
typedef uint32_t LooseWord __attribute__((aligned(1), may_alias));
// (no contraction into fused multiply-adds: GCC by the function's optimize attribute, clang by
// its pragma in the body)
TP_CLONES TP_NO_FP_CONTRACT void blend_jobs(const BlendJobArgs& a, TexelJobs& jb) {
#if defined(__clang__)
#pragma clang fp contract(off)
#endif
  const int n = jb.n, ns = a.ns, hs = a.hs, w = a.width;
  const int own_size = a.width * a.height * 3;
  float cr[TexelJobs::kCapacity], cg[TexelJobs::kCapacity], cb[TexelJobs::kCapacity];
  const uint8_t* own = a.own_pixels;
  const float* wt = a.weights;
#pragma omp simd
  for (int i = 0; i < n; ++i) {
    const int at = (jb.y[i] * w + jb.x[i]) * 3;
    const int off = at < own_size - 4 ? at : own_size - 4;
    const uint32_t word = *reinterpret_cast<const LooseWord*>(own + off) >> (8 * (at - off));
    const float o = wt[jb.tri[i] * ns + hs];
    cr[i] = o * float(word & 0xFFu);
    cg[i] = o * float((word >> 8) & 0xFFu);
    cb[i] = o * float((word >> 16) & 0xFFu);
  }
  int32_t pick[TexelJobs::kCapacity + TexelJobs::kSlack];
  struct PairSamples {
    int32_t a00[TexelJobs::kCapacity], a10[TexelJobs::kCapacity], a01[TexelJobs::kCapacity], a11[TexelJobs::kCapacity];
    float fx[TexelJobs::kCapacity], fy[TexelJobs::kCapacity], sw[TexelJobs::kCapacity];
  };
  thread_local PairSamples ps;
  for (uint32_t m = a.others; m; m &= m - 1) {
    const int s = __builtin_ctz(m);
    // The texels whose triangle sensor s blends into.
    const int np = a.pick(jb.blend, nullptr, n, 1u << s, pick, nullptr);
    const uint8_t* img = a.pixels[s];
    const int iw = a.widths[s], ih = a.heights[s], size = iw * ih * 3;
    const float xmax = float(iw - 1), ymax = float(ih - 1);
    const int x0max = iw - 2 < 0 ? 0 : iw - 2, y0max = ih - 2 < 0 ? 0 : ih - 2;
    const float* tx = a.texel;
    const uint32_t* tri = a.tri;
    // First each texel's four pixels and weights, then (scalar) their rows fetched, then the
    // gathers: the pixels of the other images are far from the cache when a batch blends.
#pragma omp simd
    for (int k = 0; k < np; ++k) {
      const int i = pick[k];
      const int t = jb.tri[i];
      ps.sw[k] = wt[t * ns + s];
      const int i0 = (int(tri[3 * t]) * ns + s) * 2, i1 = (int(tri[3 * t + 1]) * ns + s) * 2, i2 = (int(tri[3 * t + 2]) * ns + s) * 2;
      const int at = jb.slot[i];
      const float l0 = a.l0[at], l1 = a.l1[at], l2 = a.l2[at];
      // (as glm evaluates l0 * c0 + l1 * c1 + l2 * c2)
      const float ux = (l0 * tx[i0] + l1 * tx[i1] + l2 * tx[i2]) - 0.5f;
      const float uy = (l0 * tx[i0 + 1] + l1 * tx[i1 + 1] + l2 * tx[i2 + 1]) - 0.5f;
      // sample_color: clamped to the image, the last cell for the far edges
      const float x = clamp_from_zero(ux, xmax), y = clamp_from_zero(uy, ymax);
      const int xi = int(x), yi = int(y);
      const int x0 = xi < x0max ? xi : x0max, y0 = yi < y0max ? yi : y0max;
      const int x1 = x0 + 1 < iw - 1 ? x0 + 1 : iw - 1, y1 = y0 + 1 < ih - 1 ? y0 + 1 : ih - 1;
      ps.fx[k] = x - float(x0), ps.fy[k] = y - float(y0);
      ps.a00[k] = (y0 * iw + x0) * 3, ps.a10[k] = (y0 * iw + x1) * 3, ps.a01[k] = (y1 * iw + x0) * 3, ps.a11[k] = (y1 * iw + x1) * 3;
    }
    for (int k = 0; k < np; ++k) __builtin_prefetch(img + ps.a00[k]), __builtin_prefetch(img + ps.a01[k]);
#pragma omp simd
    for (int k = 0; k < np; ++k) {
      const int i = pick[k];
      const int a00 = ps.a00[k], a10 = ps.a10[k], a01 = ps.a01[k], a11 = ps.a11[k];
      const float fx = ps.fx[k], fy = ps.fy[k], sw = ps.sw[k];
      const int o00 = a00 < size - 4 ? a00 : size - 4, o10 = a10 < size - 4 ? a10 : size - 4;
      const int o01 = a01 < size - 4 ? a01 : size - 4, o11 = a11 < size - 4 ? a11 : size - 4;
      const uint32_t p00 = *reinterpret_cast<const LooseWord*>(img + o00) >> (8 * (a00 - o00));
      const uint32_t p10 = *reinterpret_cast<const LooseWord*>(img + o10) >> (8 * (a10 - o10));
      const uint32_t p01 = *reinterpret_cast<const LooseWord*>(img + o01) >> (8 * (a01 - o01));
      const uint32_t p11 = *reinterpret_cast<const LooseWord*>(img + o11) >> (8 * (a11 - o11));
      float c[3];
      for (int q = 0; q < 3; ++q) {
        const float q00 = float((p00 >> (8 * q)) & 0xFFu), q10 = float((p10 >> (8 * q)) & 0xFFu);
        const float q01 = float((p01 >> (8 * q)) & 0xFFu), q11 = float((p11 >> (8 * q)) & 0xFFu);
        const float ta = q00 + (q10 - q00) * fx;
        const float tb = q01 + (q11 - q01) * fx;
        c[q] = ta + (tb - ta) * fy;
      }
      // (the picked texels are distinct: the scatter has no conflicts)
      cr[i] = cr[i] + sw * c[0];
      cg[i] = cg[i] + sw * c[1];
      cb[i] = cb[i] + sw * c[2];
    }
  }
  int bx0 = jb.x0, by0 = jb.y0, bx1 = jb.x1, by1 = jb.y1;
#pragma omp simd reduction(min : bx0, by0) reduction(max : bx1, by1)
  for (int i = 0; i < n; ++i) {
    const float r = cr[i] + 0.5f, g = cg[i] + 0.5f, b = cb[i] + 0.5f;
    const uint32_t ir = uint32_t(int(r < 0.f ? 0.f : (255.f < r ? 255.f : r))), ig = uint32_t(int(g < 0.f ? 0.f : (255.f < g ? 255.f : g)));
    const uint32_t ib = uint32_t(int(b < 0.f ? 0.f : (255.f < b ? 255.f : b)));
    jb.rgb[i] = ir | ig << 8 | ib << 16;
    jb.texel[i] = jb.y[i] * w + jb.x[i];
    bx0 = bx0 < jb.x[i] ? bx0 : jb.x[i], by0 = by0 < jb.y[i] ? by0 : jb.y[i];
    bx1 = bx1 > jb.x[i] + 1 ? bx1 : jb.x[i] + 1, by1 = by1 > jb.y[i] + 1 ? by1 : jb.y[i] + 1;
  }
  jb.x0 = bx0, jb.y0 = by0, jb.x1 = bx1, jb.y1 = by1;
}

// The texel jobs of a batch's small triangles j, j + 1, ... up to its first large one (whose
// index it returns, or n), in order; each triangle's first texel rows fetched kAhead triangles
// ahead, and the blending sensors of those that cover a texel or-ed into `others`.
struct ExpandArgs {
  const CoverBatch* cb;
  const int32_t* kind;
  const uint32_t* order;    // the batch's triangles
  const uint32_t* blend;    // per triangle: the sensors that blend into it
  uint32_t not_own;         // every bit but the best sensor's
  const int32_t *box_x0, *box_y0;
  const uint8_t* own_pixels;
  uint8_t* texels;
  size_t width;
};
constexpr int kAhead = 12;  // triangles whose first texel rows are fetched ahead
inline void fetch_ahead(const ExpandArgs& a, int j, int n) {
  if (j + kAhead < n && a.kind[j + kAhead] != kSkipTriangle) {
    const size_t i0 = (size_t(a.box_y0[j + kAhead]) * a.width + size_t(a.box_x0[j + kAhead])) * 3;
    __builtin_prefetch(a.own_pixels + i0);
    __builtin_prefetch(a.own_pixels + i0 + a.width * 3);
    __builtin_prefetch(a.texels + i0, 1);
    __builtin_prefetch(a.texels + i0 + a.width * 3, 1);
  }
}
int expand_small(const ExpandArgs& a, int j, int n, TexelJobs& jb, uint32_t& others) {
  const CoverBatch& cb = *a.cb;
  for (; j < n; ++j) {
    fetch_ahead(a, j, n);
    if (a.kind[j] == kLargeTriangle) break;
    if (a.kind[j] == kSkipTriangle || !cb.mask[j]) continue;
    const uint32_t t = a.order[j];
    const uint32_t o = a.blend[t] & a.not_own;
    for (uint32_t m = cb.mask[j]; m; m &= m - 1) {
      const int k = __builtin_ctz(m);
      jb.x[jb.n] = cb.x0[j] + (k & 3), jb.y[jb.n] = cb.y0[j] + (k >> 2), jb.tri[jb.n] = int32_t(t), jb.blend[jb.n] = o;
      jb.slot[jb.n] = k * kCoverBatch + j;
      ++jb.n;
    }
    others |= o;
  }
  return j;
}
#if defined(TP_HAVE_X86_KERNELS)
// The same with AVX-512: a triangle's covered slots compressed into one vector, its five job
// rows stored whole (up to 16 entries; the ones past its count are overwritten or never read),
// so no branch depends on how many texels a triangle covers.
TP_AVX512_BEGIN
TP_AVX512_FN int expand_small_avx512(const ExpandArgs& a, int j, int n, TexelJobs& jb, uint32_t& others) {
  static_assert((kCoverBatch & (kCoverBatch - 1)) == 0, "slot = k * kCoverBatch + j");
  constexpr int kShift = __builtin_ctz(kCoverBatch);
  const CoverBatch& cb = *a.cb;
  const __m512i iota = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
  const __m512i three = _mm512_set1_epi32(3);
  int at = jb.n;
  uint32_t any = others;
  for (; j < n; ++j) {
    fetch_ahead(a, j, n);
    const int32_t kind = a.kind[j];
    if (kind == kLargeTriangle) break;
    const uint32_t m = kind == kSmallTriangle ? cb.mask[j] : 0u;
    const uint32_t t = a.order[j];
    const uint32_t o = a.blend[t] & a.not_own;
    const __m512i k = _mm512_maskz_compress_epi32(__mmask16(m), iota);
    _mm512_storeu_si512(jb.x + at, _mm512_add_epi32(_mm512_set1_epi32(cb.x0[j]), _mm512_and_si512(k, three)));
    _mm512_storeu_si512(jb.y + at, _mm512_add_epi32(_mm512_set1_epi32(cb.y0[j]), _mm512_srli_epi32(k, 2)));
    _mm512_storeu_si512(jb.tri + at, _mm512_set1_epi32(int32_t(t)));
    _mm512_storeu_si512(jb.blend + at, _mm512_set1_epi32(int32_t(o)));
    _mm512_storeu_si512(jb.slot + at, _mm512_add_epi32(_mm512_slli_epi32(k, kShift), _mm512_set1_epi32(j)));
    at += __builtin_popcount(m);
    any |= m ? o : 0u;
  }
  jb.n = at;
  others = any;
  return j;
}
TP_AVX512_END
#endif

// Samples (x, y, z rows of n, see sample_points) to the vertices idx[i] as texels of sensor s
// at `scale` (at v * ns + s). (Not cloned: with FMA contracted
// into it, a texel could differ in its last bit from the one the decoder's
// texel_from_homogeneous computes on the same machine.)
void scatter_texels(const float* smp, const uint32_t* idx, int n, int ns, int s, int scale, glm::vec2* texel) {
  const float *hx = smp, *hy = smp + n, *hz = smp + 2 * n;
  for (int i = 0; i < n; ++i) texel[size_t(idx[i]) * size_t(ns) + size_t(s)] = texel_from_homogeneous(hx[i], hy[i], hz[i], scale);
}

}  // namespace

// The generation's first samples of sensor s (C_tsdf->c), kept as made, into the cache by
// source.
void TextureBuilder::flush_pending(size_t s, size_t ns) {
  PendingSamples& p = pending_[s];
  if (!p.pending) return;
  p.pending = false;
  const uint32_t cache_bit = 1u << s;
  const size_t n = p.source.size();
  const float *hx = p.samples.data(), *hy = hx + n, *hz = hy + n;
  float* c = &cache_c_[0].x;
  uint32_t* known = cache_bits_.data();
  for (size_t i = 0; i < n; ++i) {
    const uint32_t src = p.source[i];
    const size_t o = (size_t(src) * ns + s) * 3;
    c[o] = hx[i], c[o + 1] = hy[i], c[o + 2] = hz[i];
    known[src] |= cache_bit;
  }
  cache_any_ |= cache_bit;
}

// Samples `view` (C_tsdf->c of sensor s) at the vertices whose need bit s is set (past 32
// sensors: every vertex), and stores the texel at `scale` (texel, at v * ns + s). Vertices of
// the cached generation whose projection is known take it from the cache; the others are
// sampled (and cached: the first frame of a generation keeps its samples pending until a
// later frame of it looks one up).
void TextureBuilder::sample_needed(const VolumeView& view, const AvatarGeometry& g, size_t s, size_t ns, glm::vec2* texel, int scale) {
  const std::vector<glm::vec3>& positions = g.positions;
  const uint32_t bit = s < 32 ? 1u << s : 0u;
  const size_t nv = positions.size();
  const bool cached = cache_generation_ != 0 && cache_generation_ == g.vertex_generation;
  const uint32_t cache_bit = cached ? 1u << s : 0u;
  if (cached) flush_pending(s, ns);
  // (a new generation has nothing cached yet: no lookups)
  const bool lookup = cached && (cache_any_ & cache_bit);
  needed_.resize(nv + kPickSlack);
  needed_pos_.resize(nv + kPickSlack);
  size_t n = 0;
  const uint32_t* need_bits = vertex_need_.data();
  const uint32_t* source = g.vertex_source.data();
  if (!lookup && bit && nv) {
    n = size_t(pick_points_(need_bits, &positions[0].x, int(nv), bit, reinterpret_cast<int32_t*>(needed_.data()), &needed_pos_[0].x));
  } else if (!lookup) {
    for (size_t v = 0; v < nv; ++v) {  // (every vertex: past 32 sensors there are no need bits)
      needed_[n] = uint32_t(v);
      needed_pos_[n] = positions[v];
      ++n;
    }
  } else {
    const uint32_t* known = cache_bits_.data();
    for (size_t v = 0; v < nv; ++v) {
      const bool need = !bit || (need_bits[v] & bit);
      if (need && (known[source[v]] & cache_bit)) {
        const glm::vec3 h = cache_c_[size_t(source[v]) * ns + s];
        texel[v * ns + s] = texel_from_homogeneous(h.x, h.y, h.z, scale);
        continue;
      }
      needed_[n] = uint32_t(v);
      needed_pos_[n] = positions[v];
      n += size_t(need);
    }
  }
  // Samples for the cache go through pending_: a generation's first ones stay there (a new
  // capture every frame never reads them), a later frame's are written at once.
  PendingSamples* pend = cached && n ? &pending_[s] : nullptr;
  std::vector<float>& samples = pend ? pend->samples : point_samples_;
  samples.resize(3 * n);
  float* smp = samples.data();
  // (nothing else keeps the volumes cached from frame to frame: the cells around the mesh
  // fetched in one sweep, the samples then mostly hit)
  if (n >= kPrefetchPoints) prefetch_volume_box(view, mesh_box_);
  sample_points(view, needed_pos_.data(), int(n), smp, smp + n, smp + 2 * n);
  const uint32_t* idx = needed_.data();
  scatter_texels(smp, idx, int(n), int(ns), int(s), scale, texel);
  if (pend) {
    pend->source.resize(n);
    for (size_t i = 0; i < n; ++i) pend->source[i] = source[idx[i]];
    pend->pending = true;
    if (lookup) flush_pending(s, ns);
  }
}

namespace {

// A counting sort of 0..n-1 by key (each under `groups`): first[g] the place of group g's
// first (groups + 1 entries), order the indices grouped, ascending within a group. In four
// interleaved quarters, each with its own counts and places: one counter bumped for every
// index chains each bump to the last one's store (runs of one key are long here).
void group_stably(const uint8_t* key, size_t n, size_t groups, uint32_t* first, uint32_t* order) {
  constexpr size_t kParts = 4;
  std::vector<uint32_t> place(kParts * groups, 0);
  const size_t q = n / kParts;
  size_t begin[kParts + 1];
  for (size_t p = 0; p <= kParts; ++p) begin[p] = p < kParts ? p * q : n;
  for (size_t i = 0; i < q; ++i)
    for (size_t p = 0; p < kParts; ++p) ++place[p * groups + key[begin[p] + i]];
  for (size_t i = begin[kParts - 1] + q; i < n; ++i) ++place[(kParts - 1) * groups + key[i]];
  // Group g's quarter p starts after every earlier group and quarters 0..p-1 of g.
  uint32_t at = 0;
  for (size_t g = 0; g < groups; ++g) {
    first[g] = at;
    for (size_t p = 0; p < kParts; ++p) {
      const uint32_t c = place[p * groups + g];
      place[p * groups + g] = at;
      at += c;
    }
  }
  first[groups] = at;
  for (size_t i = 0; i < q; ++i)
    for (size_t p = 0; p < kParts; ++p) {
      const size_t t = begin[p] + i;
      order[place[p * groups + key[t]]++] = uint32_t(t);
    }
  for (size_t t = begin[kParts - 1] + q; t < n; ++t) order[place[(kParts - 1) * groups + key[t]]++] = uint32_t(t);
}

}  // namespace

// Step 1 of build() for triangles tris[0, nt) of `geometry`: weights at each centroid, the
// best sensor (Algorithm 1, get_weight), the normalized weights and the blending sensors.
void TextureBuilder::weigh(const AvatarGeometry& geometry, const glm::uvec3* tris, size_t nt, const std::vector<const SensorMaps*>& maps,
                           const std::vector<const ColorImage*>& color, int scale, TriangleWeights& out) {
  const size_t ns = rig_.sensors.size();
  out.assigned.assign(nt, 0);
  out.weights.resize(nt * ns);
  out.flags.assign(nt, 0);
  std::vector<glm::vec3> eye(ns);
  for (size_t s = 0; s < ns; ++s) eye[s] = rig_.sensors[s].position_in_volume();
  // 1a. Each face's normal and centroid, and the sensors its front faces: a sensor sees only
  // triangles whose front faces it (else it would lend the colour of the other side of a thin
  // part). Past 32 sensors every one is tried.
  face_normal_.resize(nt);
  face_centroid_.resize(nt);
  facing_.resize(nt);
  const uint32_t all = ns >= 32 ? ~0u : (1u << ns) - 1u;
  static_assert(sizeof(glm::vec3) == 3 * sizeof(float), "flat arrays");
  if (nt) {
    float* normal = &face_normal_[0].x;
    float* centroid = &face_centroid_[0].x;
    face_normals(&tris[0].x, &geometry.positions[0].x, int(nt), normal, centroid);
    std::fill(facing_.begin(), facing_.end(), ns > 32 ? all : 0u);
    for (size_t k = 0; k < ns && k < 32; ++k) add_facing(normal, centroid, int(nt), eye[k], uint32_t(k), facing_.data());
  }
  // 1c. Sensor by sensor (one depth map in the cache at a time): the weight at every centroid
  // of a triangle facing the sensor (picked first: every lane of the gathers then counts), 0
  // at the others.
  sensor_weight_.assign(nt * ns, 0.f);
  facing_pick_.resize(nt + kPickSlack);
  const PickPointsFn pick_points = pick_points_;
  for (size_t s = 0; s < ns; ++s) {
    const SensorMaps& m = *maps[s];
    CentroidWeightArgs wa;
    const uint32_t bit = s < 32 ? 1u << s : ~0u;  // (past 32 sensors every triangle is tried)
    wa.packed = m.packed.data();
    wa.width = m.width, wa.height = m.height;
    wa.inv_scale = 1.f / float(m.scale);
    wa.eye = eye[s];
    wa.agree = params_.agree_m;
    wa.epsilon = params_.weight_epsilon_m;
    weight_scratch_.resize(4 * nt);
    float* w = sensor_weight_.data() + s * nt;
    // (the centroids' pixels lie around the foreground, and the map is out of the cache by
    // now: fetched in one sweep, the scattered lookups below hit, 0.4-0.5 ms less for a new
    // capture in mode I; not for the few triangles new to a repeated capture)
    if (nt >= kPrefetchTriangles) prefetch_packed(m);
    int32_t* pick = facing_pick_.data();
    needed_pos_.resize(nt + kPickSlack);
    glm::vec3* at = needed_pos_.data();
    const int n = pick_points(facing_.data(), reinterpret_cast<const float*>(face_centroid_.data()), int(nt), bit, pick, &at[0].x);
    if (n == 0) continue;  // (its weights stay 0)
    // C_tsdf->d at the picked centroids (the volume's cells around the mesh fetched first).
    const VolumeView dv = cal_->sensors[s].tsdf_to_d.view();
    if (size_t(n) >= kPrefetchPoints) prefetch_volume_box(dv, mesh_box_);
    float* h = weight_scratch_.data();
    sample_points(dv, at, n, h, h + n, h + 2 * n);
    wa.hx = h, wa.hy = h + n, wa.hz = h + 2 * n;
    wa.centroid = &at[0].x;
    wa.scratch = h + 3 * n;
    centroid_weights(wa, pick, n, w);
  }
  // 1d. Per triangle: the best sensor (the first of equal weights), the weights normalized, and
  // the sensors that take part (vectorized passes over the sensors' weight rows).
  best_sensor_.resize(nt);
  out.blend.resize(nt);
  if (ns == 4 && params_.one_pass_weights) {
    best_and_normalized<4>(sensor_weight_.data(), int(nt), best_sensor_.data(), out.weights.data(), out.blend.data());
  } else {
    weight_sum_.assign(nt, 0.f);
    best_weight_.assign(nt, 0.f);
    std::fill(best_sensor_.begin(), best_sensor_.end(), -1);
    std::fill(out.blend.begin(), out.blend.end(), 0u);
    for (size_t s = 0; s < ns; ++s) add_best(sensor_weight_.data() + s * nt, int(nt), int(s), weight_sum_.data(), best_weight_.data(), best_sensor_.data());
    for (size_t t = 0; t < nt; ++t) weight_sum_[t] = weight_sum_[t] > 0.f ? 1.f / weight_sum_[t] : 0.f;
    for (size_t s = 0; s < ns; ++s)
      normalize_into(sensor_weight_.data() + s * nt, weight_sum_.data(), int(nt), int(s), int(ns), 1u << std::min<size_t>(s, 31),
                     out.weights.data(), out.blend.data());
  }
  // Fallback for the triangles no depth map agrees with, among the sensors whose colour image
  // contains the centroid: the one whose depth map holds the nearest surface in front of it (a
  // surface no sensor saw, such as the inner side of an arm filled from its neighbours, is most
  // likely the colour of what hides it just in front: the same arm), else the one facing the
  // triangle most (which may see past it, to what lies behind). Both volumes sampled at the
  // centroids per sensor, vectorized (one lookup at a time was 30 ns, 0.8 ms in mode I).
  // (picked by the sign bit of their best sensor, -1)
  fallback_.resize(nt + kPickSlack);
  fallback_pos_.resize(nt + kPickSlack);
  const int nf = nt ? pick_points(reinterpret_cast<const uint32_t*>(best_sensor_.data()), reinterpret_cast<const float*>(face_centroid_.data()),
                                  int(nt), 0x80000000u, reinterpret_cast<int32_t*>(fallback_.data()), &fallback_pos_[0].x)
                    : 0;
  fallback_.resize(size_t(nf));
  fallback_pos_.resize(size_t(nf));
  if (nf > 0) {
    fallback_facing_.assign(size_t(nf), -1e30f);
    fallback_gap_.assign(size_t(nf), 1e30f);
    fallback_best_.assign(size_t(nf), -1);
    fallback_hidden_.assign(size_t(nf), -1);
    point_samples_.resize(8 * size_t(nf));
    float* hc = point_samples_.data();
    float* hd = hc + 3 * nf;
    float* f = hd + 3 * nf;
    float* gap = f + nf;
    for (size_t s = 0; s < ns; ++s) {
      // (the first look at C_tsdf->c this frame: its cells around the mesh fetched first, for
      // the fallback and the texels after it)
      if (size_t(nf) >= kPrefetchPoints / 4) prefetch_volume_box(cal_->sensors[s].tsdf_to_c.view(), mesh_box_);
      sample_points(cal_->sensors[s].tsdf_to_c.view(), fallback_pos_.data(), nf, hc, hc + nf, hc + 2 * nf);
      sample_points(cal_->sensors[s].tsdf_to_d.view(), fallback_pos_.data(), nf, hd, hd + nf, hd + 2 * nf);
      const SensorMaps& m = *maps[s];
      FallbackArgs fa{fallback_.data(), &face_normal_[0].x, &fallback_pos_[0].x, hc, hd, eye[s], float(scale), color[s]->width, color[s]->height,
                      m.packed.data(), float(m.scale), m.width, m.height};
      fallback_candidates(fa, nf, f, gap);
      keep_fallback_candidates(f, gap, nf, int(s), fallback_facing_.data(), fallback_best_.data(), fallback_gap_.data(), fallback_hidden_.data());
    }
  }
  for (int i = 0; i < nf; ++i) {
    const size_t t = fallback_[size_t(i)];
    out.flags[t] |= kFallback;
    int best_s = fallback_best_[size_t(i)];
    if (fallback_hidden_[size_t(i)] >= 0 && params_.fallback_to_hiding) best_s = fallback_hidden_[size_t(i)];
    if (best_s < 0) {
      out.flags[t] |= kUntextured;
    } else {
      out.weights[t * ns + size_t(best_s)] = 1.f;
      out.blend[t] = 1u << std::min(best_s, 31);
      best_sensor_[t] = best_s;
    }
  }
  for (size_t t = 0; t < nt; ++t) out.assigned[t] = uint8_t(std::max(best_sensor_[t], 0));
  if (ns > 32)
    for (uint32_t& b : out.blend) b = b ? all : 0u;
}

// The colour at texture scale `scale` > 1 where this frame's triangles read it: per sensor,
// the box of the texels of the vertices it blends into (vertex_need_, vertex_texel_), widened
// by two texels (the raster reads a triangle's texels and, bilinearly, their right and lower
// neighbours). Blocks downsampled for an earlier frame of the same capture stay; a box
// reaching past them is downsampled again with them. At 10 m the avatar covers about 2 % of
// the image: whole images took 1.5 ms per capture at scale 3.
void TextureBuilder::fill_scaled_color(const CaptureFrame& frame, int scale) {
  const size_t ns = rig_.sensors.size(), nv = vertex_need_.size();
  for (size_t s = 0; s < ns; ++s) {
    ColorImage& out = scaled_[s];
    const float w = float(out.width), h = float(out.height);
    TexelBox need{out.width, out.height, 0, 0};
    if (s >= 32 || !params_.color_where_read) {
      need = {0, 0, out.width, out.height};  // (no need bits past 32 sensors: every vertex has a texel)
    } else {
      float x0 = 1e30f, y0 = 1e30f, x1 = -1e30f, y1 = -1e30f;
      const uint32_t bit = 1u << s;
      bool any = false;
      for (size_t v = 0; v < nv; ++v) {
        if (!(vertex_need_[v] & bit)) continue;
        const glm::vec2 t = vertex_texel_[v * ns + s];
        x0 = std::min(x0, t.x), y0 = std::min(y0, t.y), x1 = std::max(x1, t.x), y1 = std::max(y1, t.y);
        any = true;
      }
      if (any) {
        // (texel centres at +0.5; clamped as floats first, so no value converts out of range.
        // The bilinear samples clamp into the image and read columns [0, size - 2] + 1, so a
        // box past an edge still keeps the last two. The texels are finite: the positions are,
        // and texel_from_homogeneous maps a point behind the camera to pixel 0.)
        auto lo = [](float v, float size) { return int(std::clamp(std::floor(v - 0.5f) - 2.f, 0.f, std::max(size - 2.f, 0.f))); };
        auto hi = [](float v, float size) { return int(std::clamp(std::floor(v - 0.5f) + 3.f, std::min(2.f, size), size)); };
        need = {lo(x0, w), lo(y0, h), hi(x1, w), hi(y1, h)};
      }
    }
    if (need.empty()) continue;
    TexelBox& done = scaled_box_[s];
    if (!done.empty() && need.x0 >= done.x0 && need.y0 >= done.y0 && need.x1 <= done.x1 && need.y1 <= done.y1) continue;
    if (!done.empty())
      need = {std::min(need.x0, done.x0), std::min(need.y0, done.y0), std::max(need.x1, done.x1), std::max(need.y1, done.y1)};
    downsample_color_region(frame.sensors[s].color, scale, need.x0, need.y0, need.x1, need.y1, out);
    done = need;
  }
}

// Steps 0 and 1 of build(): the input checked, the colour at the texture level, each
// triangle's weights (frame_) and the corners' texels.
Status TextureBuilder::weigh_frame(const AvatarGeometry& geometry, const CaptureFrame& frame, const std::vector<const SensorMaps*>& maps,
                                   std::vector<const ColorImage*>& color, int& scale) {
  const auto t0 = Clock::now();
  const size_t ns = rig_.sensors.size();
  TP_RETURN_IF_ERROR(validate_frame(frame, rig_));
  if (maps.size() != ns || cal_->sensors.size() != ns) return Status::error("texture: sensor maps or calibration do not match the rig");
  if (ns > 255) return Status::error("texture: at most 255 sensors");
  for (size_t s = 0; s < ns; ++s)
    if (!maps[s] || maps[s]->packed.size() != size_t(maps[s]->width) * maps[s]->height || maps[s]->width < 1)
      return Status::error("texture: sensor " + std::to_string(s) + " has no processed maps");
  if (!geometry.triangles.empty() && largest_corner(&geometry.triangles[0].x, 3 * geometry.triangles.size()) >= geometry.positions.size())
    return Status::error("texture: triangle index out of range");
  // (a NaN would pass every clamp of the calibration lookups and index outside the volume)
  if (!finite_box(geometry.positions.data(), geometry.positions.size(), mesh_box_)) return Status::error("texture: non-finite vertex position");
  scale = texture_scale_for(geometry.texture_lod, params_.max_scale);

  // Colour at the texture level: the frame's own image at scale 1, else a box-filtered copy,
  // filled after step 1e where the triangles read it (see fill_scaled_color).
  color.resize(ns);
  const ScaledKey sk{frame.index, frame.timestamp_us, ns ? frame.sensors[0].color.data.data() : nullptr, scale};
  if (!(scale > 1 && sk == scaled_key_)) scaled_box_.assign(ns, TexelBox{});
  for (size_t s = 0; s < ns; ++s) {
    if (scale == 1) {
      color[s] = &frame.sensors[s].color;
    } else {
      const ColorImage& in = frame.sensors[s].color;
      const int w = (in.width + scale - 1) / scale, h = (in.height + scale - 1) / scale;
      if (scaled_[s].width != w || scaled_[s].height != h || scaled_[s].channels != 3) scaled_[s].resize(w, h, 3);
      color[s] = &scaled_[s];
    }
  }
  scaled_key_ = scale > 1 ? sk : ScaledKey{};

  // 1. Per triangle: weights, best sensor, blending sensors (weigh). Both depend only on the
  // triangle's corners and the capture: while the reconstructor keeps its triangles (the same
  // vertex generation, the same capture and texture level) they are kept by source triangle,
  // and only the triangles new to this frame are weighed.
  const size_t nt = geometry.triangles.size();
  const size_t nv = geometry.positions.size();
  // (the vertex projections cache: reset for a new vertex generation)
  const bool cacheable = ns <= 16 && geometry.vertex_generation != 0 && geometry.vertex_source.size() == nv &&
                         std::all_of(geometry.vertex_source.begin(), geometry.vertex_source.end(),
                                     [&](uint32_t src) { return src < geometry.source_vertices; });
  if (!cacheable) {
    cache_generation_ = 0;
  } else if (geometry.vertex_generation != cache_generation_) {
    cache_generation_ = geometry.vertex_generation;
    cache_bits_.assign(geometry.source_vertices, 0u);
    cache_any_ = 0;
    pending_.resize(ns);
    for (PendingSamples& p : pending_) p.pending = false;
    cache_c_.resize(size_t(geometry.source_vertices) * ns);
  }
  const bool keep_triangles = cacheable && geometry.triangle_source.size() == nt &&
                              std::all_of(geometry.triangle_source.begin(), geometry.triangle_source.end(),
                                          [&](uint32_t src) { return src < geometry.source_triangles; });
  const TriangleCacheKey key{geometry.vertex_generation, frame.index, frame.timestamp_us, scale, geometry.source_triangles};
  size_t fresh_count = nt;  // the triangles weighed (not kept)
  if (!keep_triangles) {
    tri_key_ = {};
    tri_pending_ = false;
    weigh(geometry, nt ? geometry.triangles.data() : nullptr, nt, maps, color, scale, frame_);
  } else if (!(key == tri_key_)) {
    // A new key knows no triangle: all are weighed, in order, into the frame's weights, which
    // go into the cache only if a later frame of the key comes (tri_pending_).
    tri_key_ = key;
    weigh(geometry, nt ? geometry.triangles.data() : nullptr, nt, maps, color, scale, frame_);
    tri_pending_source_.assign(geometry.triangle_source.begin(), geometry.triangle_source.end());
    tri_pending_ = true;
  } else {
    // Triangle i of w into the cache as source triangle src.
    auto keep = [&](const TriangleWeights& w, size_t i, uint32_t src) {
      tc_known_[src] = 1;
      tc_assigned_[src] = w.assigned[i];
      tc_flags_[src] = w.flags[i];
      tc_blend_[src] = w.blend[i];
      std::copy_n(&w.weights[i * ns], ns, &tc_weights_[size_t(src) * ns]);
    };
    if (tri_pending_) {
      // The key's first frame (still in frame_) into the cache.
      tri_pending_ = false;
      tc_known_.assign(geometry.source_triangles, 0);
      tc_assigned_.resize(geometry.source_triangles);
      tc_flags_.resize(geometry.source_triangles);
      tc_blend_.resize(geometry.source_triangles);
      tc_weights_.resize(size_t(geometry.source_triangles) * ns);
      for (size_t i = 0; i < tri_pending_source_.size(); ++i) keep(frame_, i, tri_pending_source_[i]);
    }
    new_tris_.clear();
    new_index_.clear();
    for (size_t t = 0; t < nt; ++t)
      if (!tc_known_[geometry.triangle_source[t]]) new_tris_.push_back(geometry.triangles[t]), new_index_.push_back(uint32_t(t));
    fresh_count = new_tris_.size();
    if (fresh_count) weigh(geometry, new_tris_.data(), fresh_count, maps, color, scale, fresh_);
    for (size_t i = 0; i < fresh_count; ++i) keep(fresh_, i, geometry.triangle_source[new_index_[i]]);
    if (nt > 0 && fresh_count == nt) {
      std::swap(frame_, fresh_);  // (every triangle is new: the frame's weights are the fresh ones, in order)
    } else {
      frame_.assigned.resize(nt);
      frame_.flags.resize(nt);
      frame_.blend.resize(nt);
      frame_.weights.resize(nt * ns);
      for (size_t t = 0; t < nt; ++t) {
        const uint32_t src = geometry.triangle_source[t];
        frame_.assigned[t] = tc_assigned_[src];
        frame_.flags[t] = tc_flags_[src];
        frame_.blend[t] = tc_blend_[src];
        std::copy_n(&tc_weights_[size_t(src) * ns], ns, &frame_.weights[t * ns]);
      }
    }
  }
  weighed_ = uint32_t(fresh_count);
  // The texels of the sensors that take part, at each triangle's corners.
  vertex_need_.assign(nv, 0u);
  for (size_t t = 0; t < nt; ++t) {
    const glm::uvec3 tri = geometry.triangles[t];
    const uint32_t used = frame_.blend[t];
    vertex_need_[tri.x] |= used, vertex_need_[tri.y] |= used, vertex_need_[tri.z] |= used;
  }
  // 1e. The texels (C_tsdf->c) of the sensors that blend into a triangle, at its corners.
  const auto t1 = Clock::now();
  vertex_texel_.resize(nv * ns);
  for (size_t s = 0; s < ns; ++s) sample_needed(cal_->sensors[s].tsdf_to_c.view(), geometry, s, ns, vertex_texel_.data(), scale);
  if (scale > 1) fill_scaled_color(frame, scale);
  weigh_ms_ = ms_between(t0, t1);
  texels_ms_ = ms_between(t1, Clock::now());

  return Status::ok_status();
}

Status TextureBuilder::prepare(const AvatarGeometry& geometry, const CaptureFrame& frame, const std::vector<const SensorMaps*>& maps) {
  std::vector<const ColorImage*> color;
  int scale = 1;
  return weigh_frame(geometry, frame, maps, color, scale);
}

Status TextureBuilder::build(const AvatarGeometry& geometry, const CaptureFrame& frame, const std::vector<const SensorMaps*>& maps,
                             TexturedAvatar& out) {
  const auto t0 = Clock::now();
  const size_t ns = rig_.sensors.size();
  std::vector<const ColorImage*> color;
  int scale = 1;
  TP_RETURN_IF_ERROR(weigh_frame(geometry, frame, maps, color, scale));
  const size_t nt = geometry.triangles.size();
  out.texture_scale = scale;
  out.texels_written = 0;
  out.textures.resize(ns);
  out.triangles_weighed = weighed_;
  out.fallback_triangles = 0;
  out.untextured_triangles = 0;
  for (size_t t = 0; t < nt; ++t) {
    out.fallback_triangles += (frame_.flags[t] & kFallback) != 0;
    out.untextured_triangles += (frame_.flags[t] & kUntextured) != 0;
  }

  out.phases.weigh = weigh_ms_;
  out.phases.texels = texels_ms_;
  const auto t_group = Clock::now();
  // 2. Triangles grouped by sensor (stable). The reconstructor's vertices (those of a grid,
  // with their sources) stay as they are, in the order of their edges, as the grid payload's
  // canonical mesh has them; any other mesh's are renumbered by first use (the mesh payload's).
  std::vector<uint32_t> first(ns + 1, 0);
  order_.resize(nt);
  group_stably(frame_.assigned.data(), nt, ns, first.data(), order_.data());
  out.geometry.triangles.resize(nt);
  const bool sourced = geometry.vertex_source.size() == geometry.positions.size();
  if (sourced && geometry.grid) {
    out.geometry.positions.assign(geometry.positions.begin(), geometry.positions.end());
    out.geometry.vertex_source.assign(geometry.vertex_source.begin(), geometry.vertex_source.end());
    for (size_t k = 0; k < nt; ++k) out.geometry.triangles[k] = geometry.triangles[order_[k]];
  } else {
    renumber_by_first_use(geometry.positions.data(), geometry.positions.size(), geometry.triangles.data(), order_.data(), nt, remap_,
                          out.geometry.positions, out.geometry.triangles.data(), sourced ? geometry.vertex_source.data() : nullptr,
                          &out.geometry.vertex_source);
  }
  out.geometry.voxel_m = geometry.voxel_m;
  out.geometry.geometry_lod = geometry.geometry_lod;
  out.geometry.texture_lod = geometry.texture_lod;
  // What the grid geometry codec needs: the grid, each triangle's source and each vertex's (no
  // vertex generation: the avatar's vertices are not the reconstructor's output itself, and a
  // mesh without a grid's are renumbered, so no cache keeps anything by them).
  out.geometry.vertex_generation = 0;
  out.geometry.source_vertices = sourced ? geometry.source_vertices : 0;
  if (!sourced) out.geometry.vertex_source.clear();
  out.geometry.grid = geometry.grid;
  out.geometry.source_triangles = geometry.source_triangles;
  if (geometry.triangle_source.size() == nt) {
    out.geometry.triangle_source.resize(nt);
    for (size_t k = 0; k < nt; ++k) out.geometry.triangle_source[k] = geometry.triangle_source[order_[k]];
  } else {
    out.geometry.triangle_source.clear();
  }

  const auto t_raster = Clock::now();
  out.phases.group = ms_between(t_group, t_raster);
  // 3. Each triangle's footprint in its sensor's texture, blended from every sensor that sees it.
  for (size_t s = 0; s < ns; ++s) {
    BlendedTexture& bt = out.textures[s];
    const int w = color[s]->width, h = color[s]->height;
    if (bt.width != w || bt.height != h) {
      bt.image.resize(w, h, 3);
      bt.used.assign(size_t(w) * h, 0);
      bt.box = {};
    }
    for (int y = bt.box.y0; y < bt.box.y1; ++y) std::fill(bt.used.begin() + ptrdiff_t(y) * w + bt.box.x0, bt.used.begin() + ptrdiff_t(y) * w + bt.box.x1, 0);
    bt.sensor = int(s);
    bt.width = w;
    bt.height = h;
    bt.first_triangle = first[s];
    bt.triangle_count = first[s + 1] - first[s];
    bt.box = {w, h, 0, 0};
  }
  // Sensor by sensor (one sensor's colour and texture images in the cache at a time), in
  // extraction order within a sensor (brick by brick: nearby texels follow each other); in
  // batches whose small triangles' coverage is found at once.
  struct Other {
    const ColorImage* image;
    float weight;
    glm::vec2 c0, c1, c2;
  };
  CoverBatch cb;  // (60 KB)
  int32_t kind[kCoverBatch], box_x0[kCoverBatch], box_y0[kCoverBatch], box_x1[kCoverBatch], box_y1[kCoverBatch];
  static_assert(sizeof(glm::vec2) == 2 * sizeof(float) && sizeof(glm::uvec3) == 3 * sizeof(uint32_t), "flat arrays");
  // The small triangles' texels go through blend_jobs (up to 32 sensors, images of 4 bytes or
  // more), the others through the scalar blend below, in triangle order either way.
  std::vector<const uint8_t*> pixels(ns);
  std::vector<int> widths(ns), heights(ns);
  bool vector_blend = params_.vector_blend && ns <= 32;
  for (size_t s = 0; s < ns; ++s) {
    pixels[s] = color[s]->data.data(), widths[s] = color[s]->width, heights[s] = color[s]->height;
    vector_blend = vector_blend && widths[s] * heights[s] >= 2;
  }
  auto jobs = std::make_unique<TexelJobs>();  // (148 KB)
  auto expand = &expand_small;
  const PickPointsFn pick = pick_points_;
#if defined(TP_HAVE_X86_KERNELS)
  if (params_.simd_compaction && isa_supported(Isa::kAvx512)) expand = &expand_small_avx512;
#endif
  for (size_t hs = 0; hs < ns; ++hs) {
    BlendedTexture& bt = out.textures[hs];
    const int w = bt.width, h = bt.height;
    const uint8_t* own_pixels = color[hs]->data.data();
    uint8_t* texels = bt.image.data.data();
    uint8_t* used = bt.used.data();
    int x0 = w, y0 = h, x1 = 0, y1 = 0;
    uint64_t written = 0;
    BatchSetupArgs setup{nullptr, nt ? &geometry.triangles[0].x : nullptr, vertex_texel_.empty() ? nullptr : &vertex_texel_[0].x,
                         frame_.weights.data(), int(ns), int(hs), w, h};
    BlendJobArgs ja{&cb.l0[0][0], &cb.l1[0][0], &cb.l2[0][0], own_pixels, pixels.data(), widths.data(), heights.data(), nt ? &geometry.triangles[0].x : nullptr,
                    vertex_texel_.empty() ? nullptr : &vertex_texel_[0].x, frame_.weights.data(), 0u, pick, int(ns), int(hs), w, h};
    ExpandArgs ea{&cb, kind, nullptr, frame_.blend.data(), ~(1u << hs), box_x0, box_y0, own_pixels, texels, size_t(w)};
    auto store = [&](int x, int y, int r, int g, int b) __attribute__((always_inline)) {
      const size_t i = size_t(y) * size_t(w) + size_t(x);
      uint8_t* px = texels + i * 3;
      px[0] = uint8_t(r), px[1] = uint8_t(g), px[2] = uint8_t(b);
      used[i] = 1;
      x0 = std::min(x0, x), y0 = std::min(y0, y), x1 = std::max(x1, x + 1), y1 = std::max(y1, y + 1);
      ++written;
    };
    auto flush = [&]() {
      TexelJobs& jb = *jobs;
      if (!jb.n) return;
      jb.x0 = x0, jb.y0 = y0, jb.x1 = x1, jb.y1 = y1;
      blend_jobs(ja, jb);
      for (int i = 0; i < jb.n; ++i) {  // (in order: a texel two triangles cover keeps the later one's colour)
        const size_t at = size_t(jb.texel[i]);
        uint8_t* px = texels + at * 3;
        const uint32_t c = jb.rgb[i];
        const uint16_t rg = uint16_t(c);
        std::memcpy(px, &rg, 2);  // (two stores a texel, none loaded)
        px[2] = uint8_t(c >> 16);
        used[at] = 1;
      }
      x0 = jb.x0, y0 = jb.y0, x1 = jb.x1, y1 = jb.y1;
      written += uint64_t(jb.n);
      jb.n = 0;
      ja.others = 0;
    };
    for (size_t tb = first[hs]; tb < first[hs + 1]; tb += kCoverBatch) {
      const int n = int(std::min<size_t>(kCoverBatch, first[hs + 1] - tb));
      setup.order = order_.data() + tb;
      batch_setup(setup, n, cb, kind, box_x0, box_y0, box_x1, box_y1);
      cover_small_triangles(cb, n);
      ea.order = order_.data() + tb;
      for (int j = 0; j < n; ++j) {
        if (vector_blend) {
          j = expand(ea, j, n, *jobs, ja.others);  // (the small triangles up to the next large one)
          if (j == n) break;
        } else {
          fetch_ahead(ea, j, n);
        }
        if (kind[j] == kSkipTriangle || (kind[j] == kSmallTriangle && !cb.mask[j])) continue;
        const size_t t = order_[tb + size_t(j)];
        flush();  // (the texels of the triangles before this one are written first)
        const float* wt = &frame_.weights[t * ns];
        const glm::uvec3 tri = geometry.triangles[t];
        // The other contributing sensors with their corners (an affine map over the triangle); the
        // best sensor's own colour is the texel's pixel of its image.
        Other others[kMaxBlendSensors];
        int n_others = 0;
        auto add_other = [&](size_t s) {
          others[n_others++] = {color[s], wt[s], vertex_texel_[tri.x * ns + s], vertex_texel_[tri.y * ns + s], vertex_texel_[tri.z * ns + s]};
        };
        if (ns <= 32) {
          for (uint32_t m = frame_.blend[t] & ~(1u << hs); m; m &= m - 1) add_other(size_t(__builtin_ctz(m)));
        } else {
          for (size_t s = 0; s < ns && n_others < kMaxBlendSensors; ++s)
            if (s != hs && wt[s] > 0.f) add_other(s);
        }
        const float own = wt[hs];
        auto blend = [&](int x, int y, float l0, float l1, float l2) __attribute__((always_inline)) {
          const size_t i = size_t(y) * size_t(w) + size_t(x);
          const uint8_t* mine = own_pixels + i * 3;
          glm::vec3 col = own * glm::vec3(mine[0], mine[1], mine[2]);
          for (int o = 0; o < n_others; ++o) {
            const Other& s2 = others[o];
            col += s2.weight * sample_color(*s2.image, l0 * s2.c0 + l1 * s2.c1 + l2 * s2.c2);
          }
          store(x, y, int(std::clamp(col[0] + 0.5f, 0.f, 255.f)), int(std::clamp(col[1] + 0.5f, 0.f, 255.f)),
                int(std::clamp(col[2] + 0.5f, 0.f, 255.f)));
        };
        if (kind[j] == kSmallTriangle) {
          for (uint32_t m = cb.mask[j]; m; m &= m - 1) {
            const int k = __builtin_ctz(m);
            blend(cb.x0[j] + (k & 3), cb.y0[j] + (k >> 2), cb.l0[k][j], cb.l1[k][j], cb.l2[k][j]);
          }
        } else {
          const glm::vec2 a = vertex_texel_[tri.x * ns + hs], b = vertex_texel_[tri.y * ns + hs], c = vertex_texel_[tri.z * ns + hs];
          rasterize_triangle(a, b, c, PixelBox{box_x0[j], box_y0[j], box_x1[j], box_y1[j]}, [](int x, int y) { return glm::vec2(float(x) + 0.5f, float(y) + 0.5f); }, blend);
        }
      }
      flush();
    }
    bt.box = {x0, y0, x1, y1};
    out.texels_written += written;
  }
  for (BlendedTexture& bt : out.textures)
    if (bt.box.empty()) bt.box = {};
  const auto t_end = Clock::now();
  out.phases.raster = ms_between(t_raster, t_end);
  out.ms = ms_between(t0, t_end);
  return Status::ok_status();
}

}  // namespace tp
