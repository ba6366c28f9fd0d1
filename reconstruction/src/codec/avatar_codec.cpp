#include "tp/codec/avatar_codec.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>

#include "tp/core/bytes.h"
#include "tp/core/image_codec.h"
#include "tp/core/timing.h"
#include "payload_body.h"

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
  if (magic != kGeometryMagic) return Status::error("geometry: neither a mesh (TPG2) nor a grid (TPM2) payload");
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

// The ring of empty texels around the written ones: a texel with a written one among its eight
// neighbours takes the colour of the first of them in the order left, right, above, below,
// then the diagonals, and counts as written; the box grows by one texel (within the image).
// Sampling a triangle near its edge reads texels up to one past the ones whose centres it
// covers (nearest: the texel under the point; bilinear: the four around it); where the
// neighbouring triangle went to another sensor's texture, those texels would otherwise hold the
// row fill below, a colour from anywhere in the row.
void pad_written_texels(BlendedTexture& t) {
  const TexelBox b = t.box;
  if (b.empty()) return;
  const int w = t.width, h = t.height;
  const TexelBox g{std::max(0, b.x0 - 1), std::max(0, b.y0 - 1), std::min(w, b.x1 + 1), std::min(h, b.y1 + 1)};
  const int gw = g.width();
  // Per row of the grown box, each texel's source as a code (0: none or written itself, else
  // 1 + the neighbour's index in that order), found without branches over rows padded with a
  // column of zeros on each side; then the ring's texels, eight codes at a time. They are
  // listed and marked at the end, so they make no ring of their own.
  thread_local std::vector<uint8_t> pad_rows, code;
  thread_local std::vector<uint32_t> ring;
  const size_t words = (size_t(gw) + 7) / 8, stride = words * 8 + 2;
  pad_rows.assign(stride * 3, 0);
  code.assign(words * 8, 0);
  ring.clear();
  static constexpr int8_t kDx[9] = {0, -1, 1, 0, 0, -1, 1, -1, 1}, kDy[9] = {0, 0, 0, -1, 1, -1, -1, 1, 1};
  auto load_row = [&](int yy, uint8_t* dst) {  // flags of row yy over the grown box's columns (0 outside the tight box)
    if (yy >= b.y0 && yy < b.y1)
      std::memcpy(dst + 1, &t.used[size_t(yy) * w + size_t(g.x0)], size_t(gw));
    else
      std::memset(dst + 1, 0, size_t(gw));
  };
  uint8_t* up = pad_rows.data();
  uint8_t* mid = up + stride;
  uint8_t* down = mid + stride;
  load_row(g.y0 - 1, up);
  load_row(g.y0, mid);
  for (int y = g.y0; y < g.y1; ++y) {
    // (the image rows a ring texel reads, fetched two rows ahead: the textures left the cache
    // since the raster wrote them)
    if (y + 2 < h)
      for (size_t o = (size_t(y + 2) * w + size_t(g.x0)) * 3, end = o + size_t(gw) * 3; o < end; o += 64) __builtin_prefetch(&t.image.data[o]);
    load_row(y + 1, down);  // (every row of the grown box has a row of the tight box within one)
    uint8_t* c = code.data();
    const uint8_t *U = up + 1, *M = mid + 1, *D = down + 1;
#pragma omp simd
    for (int x = 0; x < gw; ++x) {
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
    for (size_t j = 0; j < words; ++j) {
      uint64_t word;
      std::memcpy(&word, c + j * 8, 8);
      while (word) {
        const int shift = __builtin_ctzll(word) & ~7;
        const int x = int(j * 8) + shift / 8, k = int((word >> shift) & 0xFF);
        word &= ~(uint64_t(0xFF) << shift);
        const size_t at = size_t(y) * w + size_t(g.x0 + x);
        const size_t from = size_t(y + kDy[k]) * w + size_t(g.x0 + x + kDx[k]);
        std::memcpy(&t.image.data[at * 3], &t.image.data[from * 3], 3);
        ring.push_back(uint32_t(at));
      }
    }
    std::swap(up, mid), std::swap(mid, down);
  }
  for (uint32_t i : ring) t.used[i] = 1;
  t.box = g;
}

// Empty texels of the box take the colour of the nearest written texel to their left in their
// row (the first written one left of it); rows without any take the row above, or (above the
// first written row) that first row, so the JPEG spends few bits on them. Run by run.
void fill_empty_texels(BlendedTexture& t) {
  const TexelBox b = t.box;
  if (b.empty()) return;
  const int w = t.width, bw = b.width();
  const size_t row_bytes = size_t(bw) * 3;
  auto row_at = [&](int y) { return &t.image.data[(size_t(y) * w + b.x0) * 3]; };
  int first_full = -1;
  for (int y = b.y0; y < b.y1; ++y) {
    const uint8_t* used = &t.used[size_t(y) * w + b.x0];
    uint8_t* row = row_at(y);
    const int first = run_end(used, 0, bw, 0);
    if (first == bw) {  // no texel in this row
      if (first_full >= 0) std::memcpy(row, row_at(y - 1), row_bytes);
      continue;
    }
    if (first_full < 0) first_full = y;
    replicate_texel(row, row + size_t(first) * 3, size_t(first));
    for (int x = first; x < bw;) {
      x = run_end(used, x, bw, 1);  // written texels stay
      const int gap_end = run_end(used, x, bw, 0);
      replicate_texel(row + size_t(x) * 3, row + size_t(x - 1) * 3, size_t(gap_end - x));
      x = gap_end;
    }
  }
  // The box is tight, so some row has texels; the rows above it copy it.
  for (int y = b.y0; first_full >= 0 && y < first_full; ++y) std::memcpy(row_at(y), row_at(first_full), row_bytes);
}

namespace {

// The squares of the box holding a written texel, or with `widen` one within one texel of
// them (so bilinear sampling around any written texel reads sent texels only; padded textures
// hold that ring already): one byte per square, row-major. Returns how many.
int used_tiles(const BlendedTexture& t, int tile, bool widen, std::vector<uint8_t>& mask, int& tiles_x, int& tiles_y) {
  const TexelBox b = t.box;
  const int bw = b.width(), bh = b.height();
  tiles_x = (bw + tile - 1) / tile, tiles_y = (bh + tile - 1) / tile;
  mask.assign(size_t(tiles_x) * size_t(tiles_y), 0);
  if (!widen && (tile == 8 || tile == 16)) {
    // Each row's squares as 8-byte words of flags (the last, partial one texel by texel).
    const int full = bw / tile;
    for (int y = 0; y < bh; ++y) {
      const uint8_t* used = &t.used[size_t(b.y0 + y) * size_t(t.width) + size_t(b.x0)];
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
    const uint8_t* used = &t.used[size_t(b.y0 + y) * size_t(t.width) + size_t(b.x0)];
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

Status encode_avatar(TexturedAvatar& avatar, const CodecParams& params, EncodedAvatar& out, ThreadPool* pool) {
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
  if (!out.grid_geometry) {
    auto g = encode_geometry(ag.positions, ag.triangles, params.zstd_level, &out.quantization_box);
    if (!g) return g.status();
    out.geometry = std::move(*g);
  }
  out.vertex_count = uint32_t(avatar.geometry.positions.size());
  out.triangle_count = uint32_t(avatar.geometry.triangles.size());
  out.texture_scale = avatar.texture_scale;
  out.geometry_ms = ms_since(t);
  t = Clock::now();
  const size_t ns = avatar.textures.size();
  out.textures.resize(ns);
  std::vector<Status> status(ns, Status::ok_status());
  auto encode_one = [&](int64_t s) {
    BlendedTexture& bt = avatar.textures[size_t(s)];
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
    if (params.pad_texels) pad_written_texels(bt);
    et.box = bt.box;
    fill_empty_texels(bt);
    const uint8_t* box_pixels = &bt.image.data[(size_t(bt.box.y0) * bt.width + bt.box.x0) * 3];
    const int bw = bt.box.width(), bh = bt.box.height();
    // (a square is a JPEG block, or with subsampled chroma a 16 x 16 MCU)
    const int tile = params.subsample_chroma ? 16 : 8;
    thread_local std::vector<uint8_t> mask, atlas;
    int tiles_x = 0, tiles_y = 0;
    const int sent = params.tiles ? used_tiles(bt, tile, !params.pad_texels, mask, tiles_x, tiles_y) : 0;
    const bool whole = !params.tiles || sent == 0 || double(sent) * tile * tile > double(params.whole_box_fraction) * bw * bh;
    Result<Bytes> j = Status::error("texture: not encoded");
    if (whole) {
      j = encode_jpeg(box_pixels, bw, bh, bt.width * 3, params.jpeg_quality, params.subsample_chroma);
    } else {
      // The sent squares into the atlas; the parts of edge squares outside the box repeat the
      // box's last column and row (few bits).
      const int aw = atlas_width(sent, tile), ah = atlas_height(sent, tile);
      atlas.assign(size_t(aw) * size_t(ah) * 3, 0);
      et.tile = tile;
      et.tile_mask.assign((mask.size() + 7) / 8, 0);
      int k = 0;
      for (size_t i = 0; i < mask.size(); ++i) {
        if (!mask[i]) continue;
        et.tile_mask[i / 8] |= uint8_t(1u << (i % 8));
        const int tx = int(i % size_t(tiles_x)), ty = int(i / size_t(tiles_x));
        const int ax = (k % kAtlasTiles) * tile, ay = (k / kAtlasTiles) * tile;
        ++k;
        for (int y = 0; y < tile; ++y) {
          const int sy = std::min(ty * tile + y, bh - 1), sx = tx * tile, n = std::min(tile, bw - sx);
          uint8_t* dst = &atlas[(size_t(ay + y) * size_t(aw) + size_t(ax)) * 3];
          const uint8_t* src = box_pixels + (size_t(sy) * size_t(bt.width) + size_t(sx)) * 3;
          std::memcpy(dst, src, size_t(n) * 3);
          for (int x = n; x < tile; ++x) std::memcpy(dst + size_t(x) * 3, dst + size_t(n - 1) * 3, 3);
        }
      }
      j = encode_jpeg(atlas.data(), aw, ah, aw * 3, params.jpeg_quality, params.subsample_chroma);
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
  // sensor (a vertex has about six corners), then copied to the corners. The geometry decodes
  // in order of first use (decode_geometry makes it so), so the vertices a range uses first
  // follow each other: they are sampled where they lie; the few it shares with earlier ranges
  // are gathered.
  out.corner_uv.resize(nt * 3);
  std::vector<glm::ivec2> size(ns, glm::ivec2(0));
  for (const EncodedTexture& et : in.textures) size[size_t(et.sensor)] = {et.width, et.height};
  // (scratch kept from call to call)
  thread_local std::vector<uint16_t> mark;
  thread_local std::vector<uint32_t> local;
  thread_local std::vector<glm::vec3> shared;
  thread_local std::vector<float> h;
  thread_local std::vector<glm::vec2> uv;
  mark.assign(out.positions.size(), 0xffff);
  local.resize(out.positions.size());
  uint32_t used = 0;  // vertices [0, used) appear in earlier ranges
  for (const Range& r : ranges) {
    const size_t s = r.sensor;
    const uint32_t vb = used;
    shared.clear();
    for (const glm::uvec3* tri = &out.triangles[r.first]; tri != &out.triangles[r.first] + r.count; ++tri)
      for (int k = 0; k < 3; ++k) {
        const uint32_t vi = (*tri)[k];
        if (vi >= vb) {
          used = std::max(used, vi + 1);
        } else if (mark[vi] != s) {
          mark[vi] = uint16_t(s);
          local[vi] = uint32_t(shared.size());
          shared.push_back(out.positions[vi]);
        }
      }
    const size_t fresh = used - vb, n = fresh + shared.size();
    h.resize(3 * n);
    const VolumeView view = cal.sensors[s].tsdf_to_c.view();
    // (the volume's cells around the range fetched in one sweep first, as the texture stage does)
    Box3 box;
    if (fresh >= kPrefetchPoints && finite_box(&out.positions[vb], fresh, box)) prefetch_volume_box(view, box);
    if (fresh) sample_points(view, &out.positions[vb], int(fresh), h.data(), h.data() + n, h.data() + 2 * n);
    if (!shared.empty()) sample_points(view, shared.data(), int(shared.size()), h.data() + fresh, h.data() + n + fresh, h.data() + 2 * n + fresh);
    const glm::vec2 inv(size[s].x > 0 ? 1.f / float(size[s].x) : 0.f, size[s].y > 0 ? 1.f / float(size[s].y) : 0.f);
    uv.resize(n);
    for (size_t j = 0; j < n; ++j) uv[j] = texel_from_homogeneous(h[j], h[n + j], h[2 * n + j], in.texture_scale) * inv;
    glm::vec2* corner = &out.corner_uv[size_t(r.first) * 3];
    for (const glm::uvec3* tri = &out.triangles[r.first]; tri != &out.triangles[r.first] + r.count; ++tri)
      for (int k = 0; k < 3; ++k) {
        const uint32_t vi = (*tri)[k];
        *corner++ = uv[vi >= vb ? size_t(vi - vb) : fresh + local[vi]];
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
