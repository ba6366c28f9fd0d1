#include "tp/codec/avatar_codec.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>

#include "tp/core/bytes.h"
#include "tp/core/image_codec.h"
#include "tp/core/mesh.h"
#include "tp/core/timing.h"
#include "tp/core/vectorize.h"
#include "tp/recon/integrate.h"  // (isa_supported)
#include "payload_body.h"

#if defined(TP_HAVE_X86_KERNELS)
#include <immintrin.h>
#endif

namespace tp {

namespace {

constexpr uint32_t kGeometryMagic = 0x32475054;  // "TPG2"
constexpr uint32_t kMaxTriangles = 1u << 24;
constexpr float kSteps = 65535.f;  // 16-bit positions: 65535 steps over the box

inline uint16_t zigzag16(int16_t v) { return uint16_t((uint16_t(v) << 1) ^ uint16_t(v >> 15)); }
inline int16_t unzigzag16(uint16_t v) { return int16_t((v >> 1) ^ uint16_t(-int16_t(v & 1))); }

}  // namespace

size_t EncodedAvatar::texture_bytes() const {
  size_t n = 0;
  for (const EncodedTexture& t : textures) n += t.jpeg.size() + t.tile_mask.size();
  return n;
}

Result<Bytes> encode_geometry(const std::vector<glm::vec3>& positions, const std::vector<glm::uvec3>& triangles, int zstd_level,
                              Box3* quantization_box) {
  const size_t nv = positions.size(), nt = triangles.size();
  if (nt > kMaxTriangles) return Status::error("geometry: too many triangles");
  Box3 box;
  if (!finite_box(positions.data(), nv, box)) return Status::error("geometry: non-finite position");
  if (quantization_box) *quantization_box = box;
  const glm::vec3 extent = box.max - box.min;
  glm::vec3 to_q;
  for (int k = 0; k < 3; ++k) to_q[k] = extent[k] > 0.f ? kSteps / extent[k] : 0.f;

  // Connectivity first: per corner a code (0 = the next new vertex, 1..3 = the previous
  // triangle's corner 0..2, k > 3 = the vertex introduced k - 3 before the next new one), and
  // for each new vertex its predictor (the first corner of its triangle already known, else the
  // vertex before it). Then the quantized positions as differences to their predictors.
  std::vector<uint8_t> raw(nv * 6);
  raw.reserve(raw.size() + nt * 4);
  std::vector<uint32_t> predictor(nv, UINT32_MAX);
  uint32_t next = 0;
  glm::uvec3 prev_tri(UINT32_MAX);
  for (const glm::uvec3& t : triangles) {
    for (int k = 0; k < 3; ++k) {
      const uint32_t idx = t[k];
      if (idx == next) {
        raw.push_back(0);
        predictor[idx] = idx > 0 ? idx - 1 : UINT32_MAX;
        for (int j = 0; j < 3; ++j)
          if (j != k && t[j] < idx) {
            predictor[idx] = t[j];
            break;
          }
        ++next;
      } else if (idx > next) {
        return Status::error("geometry: vertices are not in order of first use (canonicalize_vertices first)");
      } else if (idx == prev_tri.x || idx == prev_tri.y || idx == prev_tri.z) {
        raw.push_back(uint8_t(idx == prev_tri.x ? 1 : idx == prev_tri.y ? 2 : 3));
      } else {
        put_varint(raw, 3 + (next - idx));
      }
    }
    prev_tri = t;
  }
  if (next != nv) return Status::error("geometry: " + std::to_string(nv - next) + " vertices are not used by any triangle");
  {
    std::vector<uint16_t> q(nv * 3), planes(nv * 3);
    for (size_t i = 0; i < nv; ++i)
      for (int k = 0; k < 3; ++k)
        q[size_t(k) * nv + i] = uint16_t(std::clamp(std::round((positions[i][k] - box.min[k]) * to_q[k]), 0.f, kSteps));
    for (int k = 0; k < 3; ++k)
      for (size_t i = 0; i < nv; ++i) {
        const uint16_t base = predictor[i] == UINT32_MAX ? 0 : q[size_t(k) * nv + predictor[i]];
        planes[size_t(k) * nv + i] = zigzag16(int16_t(uint16_t(q[size_t(k) * nv + i] - base)));
      }
    shuffle_bytes(reinterpret_cast<const uint8_t*>(planes.data()), nv * 3, 2, raw.data());
  }
  Bytes out;
  ByteWriter w;
  w.put(kGeometryMagic);
  w.put(uint32_t(nv));
  w.put(uint32_t(nt));
  w.put(uint32_t(raw.size()));
  w.put(box.min);
  w.put(box.max);
  const Bytes z = zstd_compress(raw.data(), raw.size(), zstd_level);
  w.put_bytes(z.data(), z.size());
  return std::move(w.bytes());
}

Status decode_geometry(const uint8_t* data, size_t size, std::vector<glm::vec3>& positions, std::vector<glm::uvec3>& triangles,
                       Box3* quantization_box, std::vector<uint8_t>* triangle_sensor) {
  if (is_grid_geometry(data, size)) {
    std::vector<uint8_t> sensors;
    return decode_grid_geometry(data, size, positions, triangles, triangle_sensor ? *triangle_sensor : sensors, quantization_box);
  }
  if (triangle_sensor) triangle_sensor->clear();
  ByteReader r(data, size);
  uint32_t magic = 0, nv = 0, nt = 0, raw_size = 0;
  Box3 box;
  if (!r.get(magic) || !r.get(nv) || !r.get(nt) || !r.get(raw_size) || !r.get(box.min) || !r.get(box.max))
    return Status::error("geometry: truncated header");
  if (magic != kGeometryMagic) return Status::error("geometry: neither a mesh (TPG2) nor a grid (TPM4) payload");
  if (nt > kMaxTriangles || nv > 3ull * nt) return Status::error("geometry: vertex/triangle counts out of range");
  const uint64_t min_raw = uint64_t(nv) * 6 + uint64_t(nt) * 3, max_raw = uint64_t(nv) * 6 + uint64_t(nt) * 15;
  if (raw_size < min_raw || raw_size > max_raw) return Status::error("geometry: payload size does not match the counts");
  auto raw = payload_body(data, size, r.remaining(), raw_size, box, quantization_box, "geometry");
  if (!raw) return raw.status();
  // Connectivity (and each vertex's predictor), then the positions.
  const uint8_t* p = raw->data() + size_t(nv) * 6;
  const uint8_t* end = raw->data() + raw->size();
  triangles.resize(nt);
  std::vector<uint32_t> predictor(nv, UINT32_MAX);
  uint32_t next = 0;
  for (uint32_t t = 0; t < nt; ++t) {
    glm::uvec3& tri = triangles[t];
    bool is_new[3] = {false, false, false};
    for (int k = 0; k < 3; ++k) {
      uint32_t code;
      if (!get_varint(p, end, code)) return Status::error("geometry: truncated index codes");
      if (code == 0) {
        if (next >= nv) return Status::error("geometry: more new vertices than vertex_count");
        tri[k] = next++;
        is_new[k] = true;
      } else if (code <= 3) {
        if (t == 0) return Status::error("geometry: the first triangle refers to a previous one");
        tri[k] = triangles[t - 1][int(code) - 1];
      } else {
        if (code - 3 > next) return Status::error("geometry: index code refers before the first vertex");
        tri[k] = next - (code - 3);
      }
    }
    // A new vertex's predictor: the first other corner of its triangle introduced before it
    // (the encoder saw the same whole triangle), else the vertex before it.
    for (int k = 0; k < 3; ++k) {
      if (!is_new[k]) continue;
      const uint32_t v = tri[k];
      predictor[v] = v > 0 ? v - 1 : UINT32_MAX;
      for (int j = 0; j < 3; ++j)
        if (j != k && tri[j] < v) {
          predictor[v] = tri[j];
          break;
        }
    }
  }
  if (p != end) return Status::error("geometry: trailing bytes after the index codes");
  if (next != nv) return Status::error("geometry: not every vertex is used");
  std::vector<uint16_t> planes(size_t(nv) * 3);
  unshuffle_bytes(raw->data(), size_t(nv) * 3, 2, reinterpret_cast<uint8_t*>(planes.data()));
  positions.resize(nv);
  const glm::vec3 step = (box.max - box.min) / kSteps;
  std::vector<uint16_t> q(size_t(nv) * 3);
  for (int k = 0; k < 3; ++k)
    for (size_t i = 0; i < nv; ++i) {
      // Predictors precede their vertex, so they are decoded already.
      const uint16_t base = predictor[i] == UINT32_MAX ? 0 : q[size_t(k) * nv + predictor[i]];
      q[size_t(k) * nv + i] = uint16_t(base + uint16_t(unzigzag16(planes[size_t(k) * nv + i])));
      positions[i][k] = box.min[k] + float(q[size_t(k) * nv + i]) * step[k];
    }
  return Status::ok_status();
}

namespace {

// n copies of the 3-byte texel at src from dst on (doubling copies: runs are long).
void replicate_texel(uint8_t* dst, const uint8_t* src, size_t n) {
  if (n == 0) return;
  std::memcpy(dst, src, 3);
  for (size_t done = 1; done < n;) {
    const size_t k = std::min(done, n - done);
    std::memcpy(dst + done * 3, dst, k * 3);
    done += k;
  }
}

// The end of the run of texels from x on whose used flag equals `value` (0 or 1), eight at a time.
int run_end(const uint8_t* used, int x, int end, uint8_t value) {
  const uint64_t all = value ? 0x0101010101010101ull : 0ull;
  while (x + 8 <= end) {
    uint64_t word;
    std::memcpy(&word, used + x, 8);
    if (word != all) break;
    x += 8;
  }
  while (x < end && used[x] == value) ++x;
  return x;
}

}  // namespace

namespace {

// What of a texture the encoder sends, before any colour is read: `box`, the written texels' box
// grown by the padded ring (one texel, within the image) or the box itself without the ring;
// `used`, per texel of that box (rows of `stride` bytes, zeros past its width): 1 where written
// or padded; which rows hold a used texel, and the first of them (-1: none).
struct TexelPlan {
  TexelBox box;
  bool pad = false;
  size_t stride = 0;
  std::vector<uint8_t> used, row_used;
  int first_full = -1;
};

// Columns [x0, x1) of a plan's box.
struct TexelSpan {
  int x0, x1;
};

// The columns of a plan's box the JPEG gets, by bands of `tile` rows (the atlas's rows of
// squares): band b's spans are spans[first[b], first[b + 1]), in order, apart from each other.
// Between them no texel is used, so a row's fill there is not needed.
struct BandSpans {
  int tile = 8;
  std::vector<uint32_t> first;
  std::vector<TexelSpan> spans;
};

// A texture's used flags three rows at a time (the rows above, at and below row y of the plan's
// box) over the plan's columns, each with a zero on either side and 32 more past it: index -1
// to width + 32 of each row is valid. Rows outside the written texels' box read as zeros.
struct FlagRows {
  const BlendedTexture* t = nullptr;
  TexelBox tight, box;
  size_t stride = 0;
  std::vector<uint8_t> buf;
  uint8_t* row[3] = {};  // above, at, below
  void load(int yy, uint8_t* dst) const {  // image row yy
    if (yy >= tight.y0 && yy < tight.y1)
      std::memcpy(dst + 1, &t->used[size_t(yy) * size_t(t->width) + size_t(box.x0)], size_t(box.width()));
    else
      std::memset(dst + 1, 0, size_t(box.width()));
  }
  void start(const BlendedTexture& texture, const TexelBox& b, int y) {
    t = &texture, tight = texture.box, box = b;
    stride = size_t(b.width()) + 2 + 32;
    buf.assign(stride * 3, 0);
    for (int k = 0; k < 3; ++k) row[k] = buf.data() + stride * size_t(k);
    load(box.y0 + y - 1, row[0]);
    load(box.y0 + y, row[1]);
    load(box.y0 + y + 1, row[2]);
  }
  void next(int y) {  // from row y - 1 to y
    std::swap(row[0], row[1]), std::swap(row[1], row[2]);
    load(box.y0 + y + 1, row[2]);
  }
  const uint8_t* up() const { return row[0] + 1; }
  const uint8_t* at() const { return row[1] + 1; }
  const uint8_t* down() const { return row[2] + 1; }
};

// The padded ring's rule, for one row: per texel of it, 0 where it is written or no neighbour
// is, else 1 + the index of its first written neighbour in the order left, right, above,
// below, above left, above right, below left, below right (without branches).
TP_CLONES void ring_codes(const uint8_t* U, const uint8_t* M, const uint8_t* D, int n, uint8_t* c) {
#pragma omp simd
  for (int x = 0; x < n; ++x) {
    uint8_t k = D[x + 1] ? 8 : 0;
    k = D[x - 1] ? 7 : k;
    k = U[x + 1] ? 6 : k;
    k = U[x - 1] ? 5 : k;
    k = D[x] ? 4 : k;
    k = U[x] ? 3 : k;
    k = M[x + 1] ? 2 : k;
    k = M[x - 1] ? 1 : k;
    c[x] = M[x] ? uint8_t(0) : k;
  }
}
constexpr int8_t kRingDx[9] = {0, -1, 1, 0, 0, -1, 1, -1, 1}, kRingDy[9] = {0, 0, 0, -1, 1, -1, -1, 1, 1};

// Written or padded: a written texel among the row's texel and its eight neighbours. Returns
// whether the row has one.
TP_CLONES uint8_t ring_used(const uint8_t* U, const uint8_t* M, const uint8_t* D, int n, uint8_t* out) {
  uint8_t any = 0;
#pragma omp simd reduction(| : any)
  for (int x = 0; x < n; ++x) {
    const uint8_t u = uint8_t(U[x - 1] | U[x] | U[x + 1] | M[x - 1] | M[x] | M[x + 1] | D[x - 1] | D[x] | D[x + 1]);
    out[x] = u;
    any |= u;
  }
  return any;
}

// The plan of t's box; with `pad`, the ring of empty texels around the written ones: a texel
// with a written one among its eight neighbours takes the colour of the first of them in the
// order left, right, above, below, then the diagonals, and counts as written (the ring makes no
// ring of its own). Sampling a triangle near its edge reads texels up to one past the ones
// whose centres it covers (nearest: the texel under the point; bilinear: the four around it);
// where the neighbouring triangle went to another sensor's texture, those texels would
// otherwise hold the row fill, a colour from anywhere in the row. Reads only the used flags.
// The box the encoder sends: the texture's, with `pad` grown by the ring (within the image).
TexelBox sent_box(const BlendedTexture& t, bool pad) {
  const TexelBox b = t.box;
  return pad ? TexelBox{std::max(0, b.x0 - 1), std::max(0, b.y0 - 1), std::min(t.width, b.x1 + 1), std::min(t.height, b.y1 + 1)} : b;
}

void plan_texels(const BlendedTexture& t, bool pad, TexelPlan& p) {
  const int w = t.width;
  const TexelBox g = sent_box(t, pad);
  const int gw = g.width(), gh = g.height();
  p.box = g;
  p.pad = pad;
  p.stride = (size_t(gw) + 7) / 8 * 8;
  p.used.resize(p.stride * size_t(gh));
  p.row_used.assign(size_t(gh), 0);
  p.first_full = -1;
  thread_local FlagRows f;
  for (int y = 0; y < gh; ++y) {
    uint8_t* out = &p.used[size_t(y) * p.stride];
    std::memset(out + gw, 0, p.stride - size_t(gw));
    if (!pad) {
      const uint8_t* src = &t.used[size_t(g.y0 + y) * w + size_t(g.x0)];
      std::memcpy(out, src, size_t(gw));
      p.row_used[size_t(y)] = uint8_t(std::memchr(src, 1, size_t(gw)) != nullptr);
      continue;
    }
    if (y == 0)
      f.start(t, g, 0);
    else
      f.next(y);
    p.row_used[size_t(y)] = ring_used(f.up(), f.at(), f.down(), gw, out);
  }
  for (int y = 0; y < gh && p.first_full < 0; ++y)
    if (p.row_used[size_t(y)]) p.first_full = y;
}

// Row y of the plan's box (a row with a used texel) as the JPEG gets it, into out (3 bytes a
// texel): written texels as they are, the ring's (with the plan's pad) from their sources, and
// every empty texel the colour of the nearest used texel to its left (texels left of the row's
// first used one: that one), run by run. `f` holds the flags around the row; `code` gw bytes.
void fill_row_plain(const BlendedTexture& t, const TexelPlan& p, const FlagRows& f, int y, uint8_t* code, uint8_t* out) {
  const TexelBox g = p.box;
  const int gw = g.width();
  const uint8_t* image = t.image.data.data();
  const size_t w = size_t(t.width);
  std::memcpy(out, image + (size_t(g.y0 + y) * w + size_t(g.x0)) * 3, size_t(gw) * 3);
  if (p.pad) {
    ring_codes(f.up(), f.at(), f.down(), gw, code);
    for (int x = 0; x < gw; ++x)
      if (code[x]) std::memcpy(out + size_t(x) * 3, image + (size_t(g.y0 + y + kRingDy[code[x]]) * w + size_t(g.x0 + x + kRingDx[code[x]])) * 3, 3);
  }
  const uint8_t* used = &p.used[size_t(y) * p.stride];
  const int first = run_end(used, 0, gw, 0);
  replicate_texel(out, out + size_t(first) * 3, size_t(first));
  for (int x = first; x < gw;) {
    x = run_end(used, x, gw, 1);  // used texels stay
    const int gap_end = run_end(used, x, gw, 0);
    replicate_texel(out + size_t(x) * 3, out + size_t(x - 1) * 3, size_t(gap_end - x));
    x = gap_end;
  }
}

#if defined(TP_HAVE_X86_KERNELS)
// The same in AVX-512 registers, 16 texels at a time, as 32-bit words (r | g << 8 | b << 16)
// of the rows above, at and below (cu, cm, cd: index -1 to width + 16 valid; only read where a
// flag is set): the flags as masks, the ring's colours by masked loads in reverse order of the
// rule (the first neighbour's last), and each empty texel's nearest used one to its left by a
// leading-zero count on the used mask below its lane, then a permute; the last texel carried to
// the next 16. Only the columns of `spans` (in order, none empty; texels past a span's end may
// be written too): what lies between them holds no used texel, so each span's first ones carry
// the last of the span before. Texels left of the row's first used one are left to the caller;
// returns its column (INT32_MAX: none).
#define TP_TEXEL_TARGET __attribute__((target("avx512f,avx512bw,avx512vl,avx512cd")))
TP_AVX512_BEGIN
// Bit i: whether flag r[i] is set, for 32 flags.
TP_TEXEL_TARGET inline uint32_t flag_bits(const uint8_t* r) {
  const __m256i v = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(r));
  return _mm256_test_epi8_mask(v, v);
}
TP_TEXEL_TARGET int fill_row_avx512(const uint8_t* U, const uint8_t* M, const uint8_t* D, const uint32_t* cu, const uint32_t* cm,
                                    const uint32_t* cd, const TexelSpan* spans, int n_spans, bool pad, uint8_t* out) {
  const __m512i below = _mm512_setr_epi32(1, 3, 7, 15, 31, 63, 127, 255, 511, 1023, 2047, 4095, 8191, 16383, 32767, 65535);
  const __m512i thirty_one = _mm512_set1_epi32(31), last_lane = _mm512_set1_epi32(15);
  // (texel words into 3-byte texels: within each 128-bit lane, then the lanes' 12 bytes together)
  const __m512i pack_lane = _mm512_set4_epi32(int32_t(0x80808080), 0x0E0D0C0A, 0x09080605, 0x04020100);
  const __m512i pack_words = _mm512_setr_epi32(0, 1, 2, 4, 5, 6, 8, 9, 10, 12, 13, 14, 15, 15, 15, 15);
  __m512i carry = _mm512_setzero_si512();
  int first = INT32_MAX;
  for (const TexelSpan* sp = spans; sp != spans + n_spans; ++sp) {
    int x = sp->x0;
    __m512i filled = carry;
    for (; x < sp->x1; x += 16) {
      const uint32_t mm = flag_bits(M + x - 1);
      const __mmask16 own = __mmask16(mm >> 1);
      __m512i c = _mm512_setzero_si512();
      __mmask16 used = own;
      if (pad) {
        const uint32_t uu = flag_bits(U + x - 1), dd = flag_bits(D + x - 1);
        const __mmask16 l = __mmask16(mm), r = __mmask16(mm >> 2), u = __mmask16(uu >> 1), d = __mmask16(dd >> 1);
        const __mmask16 ul = __mmask16(uu), ur = __mmask16(uu >> 2), dl = __mmask16(dd), dr = __mmask16(dd >> 2);
        c = _mm512_mask_loadu_epi32(c, dr, cd + x + 1);
        c = _mm512_mask_loadu_epi32(c, dl, cd + x - 1);
        c = _mm512_mask_loadu_epi32(c, ur, cu + x + 1);
        c = _mm512_mask_loadu_epi32(c, ul, cu + x - 1);
        c = _mm512_mask_loadu_epi32(c, d, cd + x);
        c = _mm512_mask_loadu_epi32(c, u, cu + x);
        c = _mm512_mask_loadu_epi32(c, r, cm + x + 1);
        c = _mm512_mask_loadu_epi32(c, l, cm + x - 1);
        used = __mmask16(own | l | r | u | d | ul | ur | dl | dr);
      }
      c = _mm512_mask_loadu_epi32(c, own, cm + x);
      if (first == INT32_MAX && used) first = x + __builtin_ctz(used);
      // Lane i's nearest used lane at or below it: 31 - the leading zeros of the used mask's bits 0..i.
      const __m512i below_i = _mm512_and_si512(_mm512_set1_epi32(int32_t(used)), below);
      const __mmask16 any = _mm512_test_epi32_mask(below_i, below_i);
      const __m512i from = _mm512_sub_epi32(thirty_one, _mm512_lzcnt_epi32(below_i));
      filled = _mm512_mask_permutexvar_epi32(carry, any, from, c);
      carry = _mm512_permutexvar_epi32(last_lane, filled);
      const __m512i packed = _mm512_permutexvar_epi32(pack_words, _mm512_shuffle_epi8(filled, pack_lane));
      _mm512_mask_storeu_epi32(out + size_t(x) * 3, 0x0FFF, packed);
    }
    // (the next span's carry: this one's last texel, whose lane the last 16 may run past)
    carry = _mm512_permutexvar_epi32(_mm512_set1_epi32(sp->x1 - 1 - (x - 16)), filled);
  }
  return first;
}

// n texels of 3 bytes into 32-bit words (dst holds n + 15 more), 16 at a time.
TP_TEXEL_TARGET void expand_texels_avx512(const uint8_t* src, int n, uint32_t* dst) {
  const __m512i spread_words = _mm512_setr_epi32(0, 1, 2, 2, 3, 4, 5, 5, 6, 7, 8, 8, 9, 10, 11, 11);
  const __m512i spread_lane = _mm512_set4_epi32(int32_t(0x800B0A09), int32_t(0x80080706), int32_t(0x80050403), int32_t(0x80020100));
  for (int x = 0; x < n; x += 16) {
    const int k = n - x < 16 ? n - x : 16;
    const __m512i raw = _mm512_maskz_loadu_epi8(k == 16 ? 0xFFFFFFFFFFFFull : (uint64_t(1) << (3 * k)) - 1, src + size_t(x) * 3);
    _mm512_storeu_si512(dst + x, _mm512_shuffle_epi8(_mm512_permutexvar_epi32(spread_words, raw), spread_lane));
  }
}
TP_AVX512_END

bool texel_rows_avx512_supported() {
  return isa_supported(Isa::kAvx512) && __builtin_cpu_supports("avx512bw") && __builtin_cpu_supports("avx512vl") &&
         __builtin_cpu_supports("avx512cd");
}
#endif

// Scratch of filled_rows.
struct TexelRowScratch {
  FlagRows flags;
  std::vector<uint8_t> row, code;
  std::vector<uint32_t> words;  // the 3 rows as texel words (simd)
};

// Every row y of the plan's box as the JPEG gets it, emit(y, row) in any order: rows with a used
// texel filled (fill_row_plain, or its AVX-512 twin with `simd` where the CPU has it), rows with
// none a copy of the row above, rows above the first with one a copy of that one; without any
// used texel, the image's rows as they are. `row` holds the box's width x 3 bytes; with `bands`
// (the AVX-512 fill), only their spans' columns of each row are right, the rest is left to
// chance. (A row made for rows of other bands, the empty rows after it, is made whole.)
template <class Emit>
void filled_rows(const BlendedTexture& t, const TexelPlan& p, bool simd, TexelRowScratch& s, Emit&& emit, const BandSpans* bands = nullptr) {
  const TexelBox g = p.box;
  const int gw = g.width(), gh = g.height();
  const uint8_t* image = t.image.data.data();
  const size_t w = size_t(t.width);
  s.row.resize(size_t(gw) * 3 + 64);
  s.code.resize(size_t(gw));
  if (p.first_full < 0) {
    for (int y = 0; y < gh; ++y) emit(y, image + (size_t(g.y0 + y) * w + size_t(g.x0)) * 3);
    return;
  }
  uint8_t* row = s.row.data();
  s.flags.start(t, g, p.first_full);
#if defined(TP_HAVE_X86_KERNELS)
  simd = simd && texel_rows_avx512_supported();
  // Texel words of the image rows above, at and below row y (index -1 to gw + 16 valid: a
  // word on each side that no flag selects); rows outside the written texels' box unused.
  const size_t ws = size_t(gw) + 2 + 16;
  uint32_t* words[3] = {};
  auto expand = [&](int yy, uint32_t* dst) {  // image row yy
    if (yy >= t.box.y0 && yy < t.box.y1) expand_texels_avx512(image + (size_t(yy) * w + size_t(g.x0)) * 3, gw, dst + 1);
  };
  if (simd) {
    s.words.assign(ws * 3, 0);
    for (int k = 0; k < 3; ++k) words[k] = s.words.data() + ws * size_t(k);
    if (p.pad) expand(g.y0 + p.first_full - 1, words[0]);
    expand(g.y0 + p.first_full, words[1]);
    if (p.pad) expand(g.y0 + p.first_full + 1, words[2]);
  }
#else
  simd = false;
#endif
  // Made row y is emitted for rows [from, the next made row): the spans of their band if they
  // share one, else the whole row.
  const TexelSpan whole{0, gw};
  auto spans_for = [&](int from, int y, const TexelSpan*& sp, int& n) {
    sp = &whole, n = 1;
    if (!bands) return;
    int last = y + 1;
    while (last < gh && !p.row_used[size_t(last)]) ++last;
    const int b = from / bands->tile;
    if ((last - 1) / bands->tile != b) return;
    sp = bands->spans.data() + bands->first[size_t(b)];
    n = int(bands->first[size_t(b) + 1] - bands->first[size_t(b)]);
  };
  auto make = [&](int from, int y) {
#if defined(TP_HAVE_X86_KERNELS)
    if (simd) {
      const FlagRows& f = s.flags;
      const TexelSpan* sp = nullptr;
      int n = 0;
      spans_for(from, y, sp, n);
      const int first = fill_row_avx512(f.up(), f.at(), f.down(), words[0] + 1, words[1] + 1, words[2] + 1, sp, n, p.pad, row);
      for (const TexelSpan* k = sp; first < gw && k != sp + n && k->x0 < first; ++k)
        replicate_texel(row + size_t(k->x0) * 3, row + size_t(first) * 3, size_t(std::min(k->x1, first) - k->x0));
      return;
    }
#endif
    (void)from;
    fill_row_plain(t, p, s.flags, y, s.code.data(), row);
  };
  make(0, p.first_full);
  for (int y = 0; y <= p.first_full; ++y) emit(y, row);
  const bool flags = simd || p.pad;  // (the plain fill without the ring reads only the plan's flags)
  for (int y = p.first_full + 1; y < gh; ++y) {
    if (flags) s.flags.next(y);
#if defined(TP_HAVE_X86_KERNELS)
    if (simd) {
      if (p.pad) {
        std::swap(words[0], words[1]), std::swap(words[1], words[2]);
        expand(g.y0 + y + 1, words[2]);
      } else {
        expand(g.y0 + y, words[1]);
      }
    }
#endif
    // (the image rows a filled row reads, fetched a few rows ahead: the textures left the
    // cache since the raster wrote them)
    if (y + 3 < gh)
      for (size_t o = (size_t(g.y0 + y + 3) * w + size_t(g.x0)) * 3, end = o + size_t(gw) * 3; o < end; o += 64) __builtin_prefetch(image + o);
    if (p.row_used[size_t(y)]) make(y, y);
    emit(y, row);
  }
}

}  // namespace

void pad_written_texels(BlendedTexture& t) {
  if (t.box.empty()) return;
  thread_local FlagRows f;
  thread_local std::vector<uint8_t> code;
  const TexelBox g = sent_box(t, true);
  const int gw = g.width();
  const size_t w = size_t(t.width);
  code.resize(size_t(gw));
  uint8_t* image = t.image.data.data();
  // (the ring's texels listed first and marked at the end, so they make no ring of their own)
  thread_local std::vector<uint32_t> ring;
  ring.clear();
  for (int y = 0; y < g.height(); ++y) {
    if (y == 0)
      f.start(t, g, 0);
    else
      f.next(y);
    ring_codes(f.up(), f.at(), f.down(), gw, code.data());
    for (int x = 0; x < gw; ++x) {
      if (!code[size_t(x)]) continue;
      const size_t at = size_t(g.y0 + y) * w + size_t(g.x0 + x);
      const size_t from = size_t(g.y0 + y + kRingDy[code[size_t(x)]]) * w + size_t(g.x0 + x + kRingDx[code[size_t(x)]]);
      std::memcpy(image + at * 3, image + from * 3, 3);
      ring.push_back(uint32_t(at));
    }
  }
  for (uint32_t i : ring) t.used[i] = 1;
  t.box = g;
}

void fill_empty_texels(BlendedTexture& t) {
  if (t.box.empty()) return;
  thread_local TexelPlan p;
  thread_local TexelRowScratch s;
  plan_texels(t, false, p);
  const size_t bytes = size_t(p.box.width()) * 3;
  filled_rows(t, p, false, s, [&](int y, const uint8_t* filled) {
    uint8_t* dst = &t.image.data[(size_t(p.box.y0 + y) * size_t(t.width) + size_t(p.box.x0)) * 3];
    if (dst != filled) std::memcpy(dst, filled, bytes);
  });
}

namespace {

// The squares of a box of bw x bh texels (used flags in rows of `stride` bytes) holding a used
// texel, or with `widen` one within one texel of them (so bilinear sampling around any written
// texel reads sent texels only; padded textures hold that ring already): one byte per square,
// row-major. Returns how many.
int used_tiles(const uint8_t* used_rows, size_t stride, int bw, int bh, int tile, bool widen, std::vector<uint8_t>& mask, int& tiles_x, int& tiles_y) {
  tiles_x = (bw + tile - 1) / tile, tiles_y = (bh + tile - 1) / tile;
  mask.assign(size_t(tiles_x) * size_t(tiles_y), 0);
  if (!widen && (tile == 8 || tile == 16)) {
    // Each row's squares as 8-byte words of flags (the last, partial one texel by texel).
    const int full = bw / tile;
    for (int y = 0; y < bh; ++y) {
      const uint8_t* used = used_rows + size_t(y) * stride;
      uint8_t* m = &mask[size_t(y / tile) * size_t(tiles_x)];
      for (int tx = 0; tx < full; ++tx) {
        uint64_t lo = 0, hi = 0;
        std::memcpy(&lo, used + tx * tile, 8);
        if (tile == 16) std::memcpy(&hi, used + tx * tile + 8, 8);
        m[tx] |= uint8_t((lo | hi) != 0);
      }
      uint8_t last = 0;
      for (int x = full * tile; x < bw; ++x) last |= used[x];
      if (full < tiles_x) m[full] |= uint8_t(last != 0);
    }
    int n = 0;
    for (uint8_t m : mask) n += m;
    return n;
  }
  std::vector<uint8_t> row_hit(static_cast<size_t>(tiles_x));
  for (int y = 0; y < bh; ++y) {
    const uint8_t* used = used_rows + size_t(y) * stride;
    // Squares whose x range (widened by one texel) holds a written texel of this row.
    const int r = widen ? 1 : 0;
    std::fill(row_hit.begin(), row_hit.end(), uint8_t(0));
    bool any = false;
    for (int x = run_end(used, 0, bw, 0); x < bw;) {  // run by run
      const int run = run_end(used, x, bw, 1);
      const int lo = std::max(0, (x - r) / tile), hi = std::min(tiles_x - 1, (run - 1 + r) / tile);  // (texels x - r .. run - 1 + r)
      for (int k = lo; k <= hi; ++k) row_hit[size_t(k)] = 1;
      any = true;
      x = run_end(used, run, bw, 0);
    }
    if (!any) continue;
    // ... and the squares whose y range (widened by one texel) holds this row.
    const int lo = std::max(0, (y - r) / tile), hi = std::min(tiles_y - 1, (y + r) / tile);
    for (int ty = lo; ty <= hi; ++ty)
      for (int tx = 0; tx < tiles_x; ++tx) mask[size_t(ty) * size_t(tiles_x) + size_t(tx)] |= row_hit[size_t(tx)];
  }
  int n = 0;
  for (uint8_t m : mask) n += m;
  return n;
}

}  // namespace

Status encode_avatar(const TexturedAvatar& avatar, const CodecParams& params, EncodedAvatar& out, ThreadPool* pool) {
  auto t = Clock::now();
  // The grid payload where the geometry has its grid, else (or when the grid does not give
  // this mesh) the mesh.
  out.grid_geometry = false;
  const AvatarGeometry& ag = avatar.geometry;
  if (params.grid_geometry && ag.grid && ag.triangle_source.size() == ag.triangles.size()) {
    thread_local std::vector<uint8_t> sensor;
    triangle_sensors(avatar, sensor);
    auto gg = encode_grid_geometry(ag, sensor, params.zstd_level, &out.quantization_box, params.check_grid_mesh);
    if (gg) {
      out.geometry = std::move(*gg);
      out.grid_geometry = true;
    }
  }
  out.vertex_count = uint32_t(ag.positions.size());
  if (!out.grid_geometry) {
    // (the mesh payload numbers the vertices by first use: the reconstructor's, in the order of
    // their edges, are renumbered so first; the decoded mesh is then numbered so)
    const AvatarGeometry* mesh = &ag;
    thread_local AvatarGeometry renumbered;
    if (!numbered_by_first_use(ag.triangles.data(), ag.triangles.size(), ag.positions.size())) {
      renumbered.positions = ag.positions;
      renumbered.triangles = ag.triangles;
      canonicalize_vertices(renumbered);
      mesh = &renumbered;
    }
    auto g = encode_geometry(mesh->positions, mesh->triangles, params.zstd_level, &out.quantization_box);
    if (!g) return g.status();
    out.geometry = std::move(*g);
    out.vertex_count = uint32_t(mesh->positions.size());
  }
  out.triangle_count = uint32_t(avatar.geometry.triangles.size());
  out.texture_scale = avatar.texture_scale;
  out.geometry_ms = ms_since(t);
  t = Clock::now();
  const size_t ns = avatar.textures.size();
  out.textures.resize(ns);
  std::vector<Status> status(ns, Status::ok_status());
  auto encode_one = [&](int64_t s) {
    const BlendedTexture& bt = avatar.textures[size_t(s)];
    EncodedTexture& et = out.textures[size_t(s)];
    et.sensor = bt.sensor;
    et.width = bt.width;
    et.height = bt.height;
    et.box = bt.box;
    et.first_triangle = bt.first_triangle;
    et.triangle_count = bt.triangle_count;
    et.jpeg.clear();
    et.tile = 0;
    et.tile_mask.clear();
    if (bt.box.empty()) return;
    // The texels as the JPEG gets them, row by row (the texture itself stays as it is): the
    // box's rows into one image, or the sent squares' rows into the atlas.
    thread_local TexelPlan plan;
    thread_local TexelRowScratch scratch;
    thread_local std::vector<uint8_t> mask, pixels;
    thread_local BandSpans bands;
    thread_local std::vector<uint32_t> run_slot;
    plan_texels(bt, params.pad_texels, plan);
    et.box = plan.box;
    const int bw = plan.box.width(), bh = plan.box.height();
    // (a square is a JPEG block, or with subsampled chroma a 16 x 16 MCU)
    const int tile = params.subsample_chroma ? 16 : 8;
    int tiles_x = 0, tiles_y = 0;
    const int sent = params.tiles ? used_tiles(plan.used.data(), plan.stride, bw, bh, tile, !params.pad_texels, mask, tiles_x, tiles_y) : 0;
    const bool whole = !params.tiles || sent == 0 || double(sent) * tile * tile > double(params.whole_box_fraction) * bw * bh;
    Result<Bytes> j = Status::error("texture: not encoded");
    if (whole) {
      pixels.resize(size_t(bw) * size_t(bh) * 3);
      filled_rows(bt, plan, params.simd_texels, scratch, [&](int y, const uint8_t* filled) { std::memcpy(&pixels[size_t(y) * size_t(bw) * 3], filled, size_t(bw) * 3); });
      j = encode_jpeg(pixels.data(), bw, bh, bw * 3, params.jpeg_quality, params.subsample_chroma);
    } else {
      // The sent squares of each row of squares (their columns, in mask order); their rows go
      // into the atlas as the box's rows are made, the parts of edge squares outside the box
      // repeating the box's last column and row (few bits).
      const int aw = atlas_width(sent, tile), ah = atlas_height(sent, tile);
      pixels.resize(size_t(aw) * size_t(ah) * 3);
      et.tile = tile;
      et.tile_mask.assign((mask.size() + 7) / 8, 0);
      // Per row of squares, its runs of sent squares side by side as spans of columns (split
      // where the atlas starts a new row), each with its first square's place in the atlas.
      bands.tile = tile;
      bands.first.assign(size_t(tiles_y) + 1, 0);
      bands.spans.clear();
      run_slot.clear();
      uint32_t k = 0;
      for (int ty = 0; ty < tiles_y; ++ty) {
        const uint8_t* m = &mask[size_t(ty) * size_t(tiles_x)];
        for (int tx = 0; tx < tiles_x; ++tx) {
          if (!m[tx]) continue;
          const size_t i = size_t(ty) * size_t(tiles_x) + size_t(tx);
          et.tile_mask[i / 8] |= uint8_t(1u << (i % 8));
          if (tx == 0 || !m[tx - 1] || k % kAtlasTiles == 0) {
            bands.spans.push_back({tx * tile, 0});
            run_slot.push_back(k);
          }
          bands.spans.back().x1 = std::min(bw, (tx + 1) * tile);
          ++k;
        }
        bands.first[size_t(ty) + 1] = uint32_t(bands.spans.size());
      }
      // (the atlas's slots past the last square stay black)
      const int last = sent % kAtlasTiles;
      if (last)
        for (int y = ah - tile; y < ah; ++y) std::memset(&pixels[(size_t(y) * size_t(aw) + size_t(last * tile)) * 3], 0, size_t(aw - last * tile) * 3);
      filled_rows(
          bt, plan, params.simd_texels, scratch,
          [&](int y, const uint8_t* filled) {
            const int ty = y / tile;
            // (the box's last row also for the rows of its squares below the box)
            const int r_end = y == bh - 1 ? tile : y % tile + 1;
            for (uint32_t i = bands.first[size_t(ty)]; i < bands.first[size_t(ty) + 1]; ++i) {
              const TexelSpan sp = bands.spans[i];
              const uint32_t slot = run_slot[i];
              const int ax = int(slot % kAtlasTiles) * tile, ay = int(slot / kAtlasTiles) * tile;
              const int n = sp.x1 - sp.x0, pad_to = (n + tile - 1) / tile * tile;  // (a last square past the box: its last column again)
              for (int r = y % tile; r < r_end; ++r) {
                uint8_t* dst = &pixels[(size_t(ay + r) * size_t(aw) + size_t(ax)) * 3];
                std::memcpy(dst, filled + size_t(sp.x0) * 3, size_t(n) * 3);
                for (int x = n; x < pad_to; ++x) std::memcpy(dst + size_t(x) * 3, dst + size_t(n - 1) * 3, 3);
              }
            }
          },
          &bands);
      j = encode_jpeg(pixels.data(), aw, ah, aw * 3, params.jpeg_quality, params.subsample_chroma);
    }
    if (!j) {
      status[size_t(s)] = j.status();
      return;
    }
    et.jpeg = std::move(*j);
  };
  if (pool && ns > 1)
    pool->parallel_for_chunks(int64_t(ns), 1, [&](int64_t b, int64_t e) {
      for (int64_t s = b; s < e; ++s) encode_one(s);
    });
  else
    for (size_t s = 0; s < ns; ++s) encode_one(int64_t(s));
  for (const Status& s : status) TP_RETURN_IF_ERROR(s);
  out.texture_ms = ms_since(t);
  return Status::ok_status();
}

Status decode_avatar(const EncodedAvatar& in, const CalibrationSet& cal, DecodedAvatar& out, ThreadPool* pool) {
  auto t = Clock::now();
  Box3 qbox;
  thread_local std::vector<uint8_t> grid_sensor;
  TP_RETURN_IF_ERROR(decode_geometry(in.geometry.data(), in.geometry.size(), out.positions, out.triangles, &qbox, &grid_sensor));
  if (out.positions.size() != in.vertex_count || out.triangles.size() != in.triangle_count)
    return Status::error("avatar: geometry counts differ from the frame's");
  const size_t ns = cal.sensors.size();
  if (ns > 255) return Status::error("avatar: at most 255 sensors");  // a triangle's sensor is one byte
  if (in.texture_scale < 1 || in.texture_scale > 64) return Status::error("avatar: texture scale out of range");
  // Triangle ranges: one texture per sensor at most; in order, the non-empty ranges follow
  // each other and cover every triangle once.
  const size_t nt = out.triangles.size();
  std::vector<uint8_t> seen(ns, 0);
  struct Range {
    uint32_t first, count;
    size_t sensor;
  };
  std::vector<Range> ranges;
  for (const EncodedTexture& et : in.textures) {
    if (et.sensor < 0 || size_t(et.sensor) >= ns) return Status::error("avatar: texture for unknown sensor " + std::to_string(et.sensor));
    if (seen[size_t(et.sensor)]++) return Status::error("avatar: two textures for sensor " + std::to_string(et.sensor));
    if (uint64_t(et.first_triangle) + et.triangle_count > nt)
      return Status::error("avatar: triangle range of sensor " + std::to_string(et.sensor) + " out of range");
    if (et.triangle_count) ranges.push_back({et.first_triangle, et.triangle_count, size_t(et.sensor)});
  }
  std::sort(ranges.begin(), ranges.end(), [](const Range& a, const Range& b) { return a.first < b.first; });
  uint64_t covered = 0;
  for (const Range& r : ranges) {
    if (r.first < covered) return Status::error("avatar: triangle ranges overlap");
    if (r.first > covered) return Status::error("avatar: triangle ranges do not cover every triangle once");
    covered += r.count;
  }
  if (covered != nt) return Status::error("avatar: triangle ranges do not cover every triangle once");
  out.triangle_sensor.resize(nt);
  for (const Range& r : ranges) std::fill_n(out.triangle_sensor.begin() + r.first, r.count, uint8_t(r.sensor));
  // (a grid payload's order comes from its own sensors: the textures' ranges must agree)
  if (!grid_sensor.empty() && grid_sensor != out.triangle_sensor) return Status::error("avatar: the textures' triangle ranges differ from the geometry's sensors");
  // Texture coordinates from C_tsdf->c of each triangle's sensor, sampled once per vertex and
  // sensor (a vertex has about six corners), then copied to the corners: for up to 32 ranges
  // at a time, each vertex's ranges as bits (or-ed in at the corners), then range by range its
  // vertices picked in order with their positions, sampled, their coordinates put in each
  // vertex's place, and read from there at the range's corners. (Any vertex order: a grid
  // payload's vertices come in the order of their edges, a mesh payload's by first use.)
  out.corner_uv.resize(nt * 3);
  std::vector<glm::ivec2> size(ns, glm::ivec2(0));
  for (const EncodedTexture& et : in.textures) size[size_t(et.sensor)] = {et.width, et.height};
  // (scratch kept from call to call)
  thread_local std::vector<uint32_t> range_bits;
  thread_local std::vector<int32_t> pick;
  thread_local std::vector<glm::vec3> at;
  thread_local std::vector<float> h;
  thread_local std::vector<glm::vec2> uv;
  static const PickPointsFn pick_points = pick_points_for(true);
  const size_t nv = out.positions.size();
  pick.resize(nv + kPickSlack);
  at.resize(nv + kPickSlack);
  uv.resize(nv);
  for (size_t g0 = 0; g0 < ranges.size(); g0 += 32) {
    const size_t g1 = std::min(ranges.size(), g0 + 32);
    range_bits.assign(nv, 0u);
    for (size_t k = g0; k < g1; ++k) {
      const uint32_t bit = 1u << (k - g0);
      for (const glm::uvec3* tri = &out.triangles[ranges[k].first]; tri != &out.triangles[ranges[k].first] + ranges[k].count; ++tri)
        range_bits[tri->x] |= bit, range_bits[tri->y] |= bit, range_bits[tri->z] |= bit;
    }
    for (size_t k = g0; k < g1; ++k) {
      const Range& r = ranges[k];
      const size_t s = r.sensor;
      const int n = nv ? pick_points(range_bits.data(), &out.positions[0].x, int(nv), 1u << (k - g0), pick.data(), &at[0].x) : 0;
      h.resize(3 * size_t(n));
      const VolumeView view = cal.sensors[s].tsdf_to_c.view();
      // (the volume's cells around the range fetched in one sweep first, as the texture stage does)
      Box3 box;
      if (size_t(n) >= kPrefetchPoints && finite_box(at.data(), size_t(n), box)) prefetch_volume_box(view, box);
      if (n) sample_points(view, at.data(), n, h.data(), h.data() + n, h.data() + 2 * n);
      const glm::vec2 inv(size[s].x > 0 ? 1.f / float(size[s].x) : 0.f, size[s].y > 0 ? 1.f / float(size[s].y) : 0.f);
      for (int j = 0; j < n; ++j) uv[size_t(pick[size_t(j)])] = texel_from_homogeneous(h[size_t(j)], h[size_t(n + j)], h[size_t(2 * n + j)], in.texture_scale) * inv;
      glm::vec2* corner = &out.corner_uv[size_t(r.first) * 3];
      for (const glm::uvec3* tri = &out.triangles[r.first]; tri != &out.triangles[r.first] + r.count; ++tri)
        corner[0] = uv[tri->x], corner[1] = uv[tri->y], corner[2] = uv[tri->z], corner += 3;
    }
  }
  out.geometry_ms = ms_since(t);
  t = Clock::now();
  // Textures persist in `out` from frame to frame: only last frame's boxes are cleared.
  out.textures.resize(ns);
  out.boxes.resize(ns);
  std::vector<Status> status(ns, Status::ok_status());
  auto decode_one = [&](int64_t k) {
    const EncodedTexture& et = in.textures[size_t(k)];
    const size_t s = size_t(et.sensor);
    if (et.width < 1 || et.height < 1 || et.width > 16384 || et.height > 16384) {
      status[s] = Status::error("avatar: texture size of sensor " + std::to_string(s) + " out of range");
      return;
    }
    const TexelBox b = et.box;
    if (b.x0 < 0 || b.y0 < 0 || b.x1 > et.width || b.y1 > et.height || (!b.empty() && (b.x1 <= b.x0 || b.y1 <= b.y0))) {
      status[s] = Status::error("avatar: texture box of sensor " + std::to_string(s) + " lies outside its image");
      return;
    }
    ColorImage& img = out.textures[s];
    if (img.width != et.width || img.height != et.height) {
      img.resize(et.width, et.height, 3);
      std::fill(img.data.begin(), img.data.end(), uint8_t(0));
    } else {
      const TexelBox old = out.boxes[s];
      for (int y = old.y0; y < old.y1; ++y) std::memset(&img.data[(size_t(y) * img.width + old.x0) * 3], 0, size_t(old.width()) * 3);
    }
    out.boxes[s] = b;
    if (b.empty()) {
      if (!et.jpeg.empty()) status[s] = Status::error("avatar: texture data for an empty box, sensor " + std::to_string(s));
      return;
    }
    if (et.tile == 0) {
      if (!et.tile_mask.empty()) {
        status[s] = Status::error("avatar: texture tile mask without a tile size, sensor " + std::to_string(s));
        return;
      }
      auto j = decode_jpeg(et.jpeg.data(), et.jpeg.size(), b.width(), b.height());
      if (!j) {
        status[s] = Status::error("avatar: texture of sensor " + std::to_string(s) + ": " + j.error());
        return;
      }
      for (int y = 0; y < b.height(); ++y)
        std::memcpy(&img.data[(size_t(b.y0 + y) * et.width + b.x0) * 3], &j->data[size_t(y) * b.width() * 3], size_t(b.width()) * 3);
      return;
    }
    // Tiles: the mask must have exactly the box's squares' bits (no stray bits past them).
    if (et.tile != 8 && et.tile != 16) {
      status[s] = Status::error("avatar: texture tile size of sensor " + std::to_string(s) + " must be 8 or 16");
      return;
    }
    const int tile = et.tile, tiles_x = (b.width() + tile - 1) / tile, tiles_y = (b.height() + tile - 1) / tile;
    const size_t squares = size_t(tiles_x) * size_t(tiles_y);
    if (et.tile_mask.size() != (squares + 7) / 8 || (squares % 8 && (et.tile_mask.back() >> (squares % 8)) != 0)) {
      status[s] = Status::error("avatar: texture tile mask of sensor " + std::to_string(s) + " does not match its box");
      return;
    }
    int sent = 0;
    for (uint8_t m : et.tile_mask) sent += __builtin_popcount(m);
    if (sent == 0) {
      status[s] = Status::error("avatar: texture of sensor " + std::to_string(s) + " sends no tile of a non-empty box");
      return;
    }
    const int aw = atlas_width(sent, tile);
    auto j = decode_jpeg(et.jpeg.data(), et.jpeg.size(), aw, atlas_height(sent, tile));
    if (!j) {
      status[s] = Status::error("avatar: texture of sensor " + std::to_string(s) + ": " + j.error());
      return;
    }
    int placed = 0;
    for (size_t i = 0; i < squares; ++i) {
      if (!(et.tile_mask[i / 8] >> (i % 8) & 1)) continue;
      const int tx = int(i % size_t(tiles_x)), ty = int(i / size_t(tiles_x));
      const int ax = (placed % kAtlasTiles) * tile, ay = (placed / kAtlasTiles) * tile;
      ++placed;
      const int x0 = tx * tile, n = std::min(tile, b.width() - x0), rows = std::min(tile, b.height() - ty * tile);
      for (int y = 0; y < rows; ++y)
        std::memcpy(&img.data[(size_t(b.y0 + ty * tile + y) * et.width + size_t(b.x0 + x0)) * 3], &j->data[(size_t(ay + y) * size_t(aw) + size_t(ax)) * 3],
                    size_t(n) * 3);
    }
  };
  const int64_t nk = int64_t(in.textures.size());
  if (pool && nk > 1)
    pool->parallel_for_chunks(nk, 1, [&](int64_t b, int64_t e) {
      for (int64_t k = b; k < e; ++k) decode_one(k);
    });
  else
    for (int64_t k = 0; k < nk; ++k) decode_one(k);
  for (const Status& s : status) TP_RETURN_IF_ERROR(s);
  for (size_t s = 0; s < ns; ++s) {
    if (seen[s] || out.textures[s].width == 0) continue;
    const TexelBox old = out.boxes[s];
    ColorImage& img = out.textures[s];
    for (int y = old.y0; y < old.y1; ++y) std::memset(&img.data[(size_t(y) * img.width + old.x0) * 3], 0, size_t(old.width()) * 3);
    out.boxes[s] = TexelBox{};
  }
  out.texture_ms = ms_since(t);
  return Status::ok_status();
}

}  // namespace tp
