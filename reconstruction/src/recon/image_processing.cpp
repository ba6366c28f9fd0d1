#include "tp/recon/image_processing.h"

#include <algorithm>
#include <cmath>
#include <cstring>

namespace tp {

void build_pixel_rays(const SensorCalibration& cal, int W, int H, int scale, const Box3& volume, float floor_clip_m,
                      PixelRays& out) {
  const int s = std::max(1, scale);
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
}

namespace {

// The per-row loops below are written so the compiler vectorizes them (no branches, affine
// neighbour offsets); each is compiled for AVX-512, AVX2 and baseline x86-64 and picked at run
// time, so binaries stay portable.
#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__) && !defined(__SANITIZE_ADDRESS__)
#define TP_CLONES __attribute__((target_clones("avx512f", "avx2", "default")))
#else
#define TP_CLONES
#endif

// Full resolution: millimetres to metres (no return: -1, free until step 6 says otherwise)
// and the foreground test against the ray's inside interval.
TP_CLONES void level_row_full(const uint16_t* raw, const uint16_t* lo, const uint16_t* hi, int w, float* d, uint8_t* fg) {
#pragma omp simd
  for (int x = 0; x < w; ++x) {
    const uint16_t mm = raw[x];
    d[x] = mm ? float(mm) * 0.001f : -1.f;
    fg[x] = uint8_t((mm >= lo[x]) & (mm <= hi[x]));
  }
}

// Downsampled by s: the mean of the block's depths within `jump` of its nearest one, so a
// block on the silhouette never mixes the subject with what lies behind it. Column-wise passes
// over the s rows of the block, then a short pass per block.
struct DownsampleScratch {
  uint32_t *colmin, *limit, *colsum, *colcnt;  // one per full-resolution column
};

TP_CLONES void column_min(const uint16_t* raw, int W, uint32_t* colmin) {
#pragma omp simd
  for (int x = 0; x < W; ++x) {
    const uint32_t mm = raw[x] ? raw[x] : 65535u;
    colmin[x] = colmin[x] < mm ? colmin[x] : mm;
  }
}

TP_CLONES void column_near_sum(const uint16_t* raw, const uint32_t* limit, int W, uint32_t* colsum, uint32_t* colcnt) {
#pragma omp simd
  for (int x = 0; x < W; ++x) {
    const uint32_t mm = raw[x];
    const uint32_t ok = (mm != 0u) & (mm <= limit[x]);
    colsum[x] += ok ? mm : 0u;
    colcnt[x] += ok;
  }
}

void level_row_downsampled(const DepthImage& depth, int y, int s, int w, uint32_t jump_mm, const uint16_t* lo, const uint16_t* hi,
                           DownsampleScratch& k, float* d, uint8_t* fg) {
  const int W = depth.width, H = depth.height;
  const int y0 = y * s, y1 = std::min(H, y0 + s);
  std::fill(k.colmin, k.colmin + W, 65535u);
  for (int yy = y0; yy < y1; ++yy) column_min(&depth.data[size_t(yy) * W], W, k.colmin);
  for (int x = 0; x < w; ++x) {
    const int x0 = x * s, x1 = std::min(W, x0 + s);
    uint32_t m = 65535u;
    for (int xx = x0; xx < x1; ++xx) m = std::min(m, k.colmin[size_t(xx)]);
    for (int xx = x0; xx < x1; ++xx) k.limit[size_t(xx)] = m + jump_mm;
  }
  std::fill(k.colsum, k.colsum + W, 0u);
  std::fill(k.colcnt, k.colcnt + W, 0u);
  for (int yy = y0; yy < y1; ++yy) column_near_sum(&depth.data[size_t(yy) * W], k.limit, W, k.colsum, k.colcnt);
  for (int x = 0; x < w; ++x) {
    const int x0 = x * s, x1 = std::min(W, x0 + s);
    uint32_t sum = 0, cnt = 0;
    for (int xx = x0; xx < x1; ++xx) sum += k.colsum[size_t(xx)], cnt += k.colcnt[size_t(xx)];
    const float mm = cnt ? float(sum) / float(cnt) : 0.f;
    d[x] = cnt ? mm * 0.001f : -1.f;
    fg[x] = uint8_t(cnt && mm >= float(lo[x]) && mm <= float(hi[x]));
  }
}

// Range weight of the bilateral filter: Tukey's biweight with support 3 sigma, a bounded,
// branch-free stand-in for the Gaussian (same width at half height within 10 %).
inline float range_weight(float dd, float inv_support2) {
  const float t = std::max(0.f, 1.f - dd * dd * inv_support2);
  return t * t;
}

// One pass of the separable bilateral filter over [x0, x1) of a row: the neighbours at
// offset k come from in[k][x] and fg[k][x] (rows, or the same row shifted), only foreground
// ones take part. Writes the filtered value on the foreground and the input elsewhere. R is
// the radius; the centre is in[R].
template <int R>
TP_CLONES void bilateral_pass(const float* const* in, const uint8_t* const* fg, int x0, int x1, const float* spatial,
                              float inv_support2, float* out) {
  const float* centre = in[R];
  const uint8_t* centre_fg = fg[R];
#pragma omp simd
  for (int x = x0; x < x1; ++x) {
    const float c = centre[x];
    float sum = 0.f, wsum = 0.f;
    for (int k = 0; k <= 2 * R; ++k) {
      const float loaded = in[k][x];  // unconditional loads (inside the frame): no branches
      const float use = fg[k][x] ? 1.f : 0.f;
      const float wt = use * spatial[k] * range_weight(loaded - c, inv_support2);
      sum += wt * (use * loaded);
      wsum += wt;
    }
    out[x] = centre_fg[x] ? sum / (wsum > 0.f ? wsum : 1.f) : c;
  }
}

// Runs one pass (horizontal: stride 1, vertical: stride = row width) of radius r.
void bilateral(const float* in, const uint8_t* fg, ptrdiff_t stride, int r, int x0, int x1, const float* spatial, float inv_support2,
               float* out) {
  const float* rows[2 * kImageBorder + 1];
  const uint8_t* masks[2 * kImageBorder + 1];
  for (int k = -r; k <= r; ++k) rows[k + r] = in + k * stride, masks[k + r] = fg + k * stride;
  switch (r) {
    case 1: return bilateral_pass<1>(rows, masks, x0, x1, spatial, inv_support2, out);
    case 2: return bilateral_pass<2>(rows, masks, x0, x1, spatial, inv_support2, out);
    case 3: return bilateral_pass<3>(rows, masks, x0, x1, spatial, inv_support2, out);
    default: return bilateral_pass<4>(rows, masks, x0, x1, spatial, inv_support2, out);
  }
}

// Points (volume frame) of [x0, x1) of a row from their rays: p = origin + z direction.
TP_CLONES void points_row(const PixelRays& rays, size_t base, const float* d, int x0, int x1, float* px, float* py, float* pz) {
  const float *ox = rays.origin[0].data() + base, *oy = rays.origin[1].data() + base, *oz = rays.origin[2].data() + base;
  const float *dx = rays.direction[0].data() + base, *dy = rays.direction[1].data() + base, *dz = rays.direction[2].data() + base;
#pragma omp simd
  for (int x = x0; x < x1; ++x) {
    px[x] = ox[x] + dx[x] * d[x];
    py[x] = oy[x] + dy[x] * d[x];
    pz[x] = oz[x] + dz[x] * d[x];
  }
}

struct NormalRowArgs {
  const float* d;
  const uint8_t* fg;
  const float *px, *py, *pz;  // points (valid on the foreground)
  ptrdiff_t w;                // row stride
  glm::vec3 eye;
  float jump;
  int falloff;                // edge falloff in pixels, 0..kImageBorder
  float *nx, *ny, *nz, *quality;
};

// Marks over [x0, x1) of a row (inside the frame): 1 = a pixel without a return and with at
// least three foreground neighbours (a dropout candidate), 2 = a foreground pixel with a
// background neighbour (on the silhouette), 0 = neither.
TP_CLONES void mark_row(const uint8_t* fg, const float* d, ptrdiff_t w, int x0, int x1, uint8_t* marks) {
#pragma omp simd
  for (int x = x0; x < x1; ++x) {
    const int n = int(fg[x - 1] != 0) + int(fg[x + 1] != 0) + int(fg[x - w] != 0) + int(fg[x + w] != 0);
    const bool self = fg[x] != 0;
    const uint8_t dropout = uint8_t((!self) & (d[x] <= 0.f) & (n >= 3));
    const uint8_t edge = uint8_t(self & (n < 4));
    marks[x] = uint8_t(dropout | (edge << 1));
  }
}

TP_CLONES void pack_row(const float* d, const float* q, int w, uint32_t* out) {
#pragma omp simd
  for (int x = 0; x < w; ++x) out[x] = pack_depth_quality(d[x], q[x]);
}

// Whether neighbour j belongs to the same surface as a pixel at depth z.
inline bool usable(const uint8_t* fg, const float* d, ptrdiff_t j, float z, float jump) {
  return (fg[j] != 0) & (std::abs(d[j] - z) < jump);
}

// Normals by central differences (one-sided at depth edges), facing the sensor; quality =
// cos(incidence) lowered near depth edges: over `falloff` pixels from the nearest pixel, along
// the row or column, that is no foreground or jumps in depth.
TP_CLONES void normals_row(const NormalRowArgs& a, int x0, int x1) {
  const float* d = a.d;
  const uint8_t* fg = a.fg;
  const ptrdiff_t w = a.w;
#pragma omp simd
  for (int x = x0; x < x1; ++x) {
    const float z = d[x], jump = a.jump;
    const bool l = usable(fg, d, x - 1, z, jump), r = usable(fg, d, x + 1, z, jump);
    const bool u = usable(fg, d, x - w, z, jump), dn = usable(fg, d, x + w, z, jump);
    // Neighbour points loaded unconditionally, then selected (no gathers).
    const float *px = a.px, *py = a.py, *pz = a.pz;
    const float ax = (r ? px[x + 1] : px[x]) - (l ? px[x - 1] : px[x]);
    const float ay = (r ? py[x + 1] : py[x]) - (l ? py[x - 1] : py[x]);
    const float az = (r ? pz[x + 1] : pz[x]) - (l ? pz[x - 1] : pz[x]);
    const float bx = (dn ? px[x + w] : px[x]) - (u ? px[x - w] : px[x]);
    const float by = (dn ? py[x + w] : py[x]) - (u ? py[x - w] : py[x]);
    const float bz = (dn ? pz[x + w] : pz[x]) - (u ? pz[x - w] : pz[x]);
    const float cx = ay * bz - az * by, cy = az * bx - ax * bz, cz = ax * by - ay * bx;
    const float len2 = cx * cx + cy * cy + cz * cz;
    const float rx = a.eye.x - px[x], ry = a.eye.y - py[x], rz = a.eye.z - pz[x];
    const float ray2 = rx * rx + ry * ry + rz * rz;
    const float dot = cx * rx + cy * ry + cz * rz;
    const bool ok = (l | r) & (u | dn) & (len2 > 0.f) & (fg[x] != 0);
    const float inv_len = 1.f / std::sqrt(len2 > 0.f ? len2 : 1.f);
    const float cos_t = std::abs(dot) * inv_len / std::sqrt(ray2 > 0.f ? ray2 : 1.f);
    const float sign = dot < 0.f ? -inv_len : inv_len;
    int edge = 0;
    bool alive = true;
    for (int k = 1; k <= kImageBorder; ++k) {
      alive = alive & usable(fg, d, x - k, z, jump) & usable(fg, d, x + k, z, jump) & usable(fg, d, x - k * w, z, jump) &
              usable(fg, d, x + k * w, z, jump);
      edge += int(alive & (k <= a.falloff));
    }
    const float edge_factor = a.falloff > 0 ? 0.1f + 0.9f * float(edge) / float(a.falloff) : 1.f;
    a.nx[x] = ok ? cx * sign : 0.f;
    a.ny[x] = ok ? cy * sign : 0.f;
    a.nz[x] = ok ? cz * sign : 0.f;
    a.quality[x] = fg[x] ? (ok ? cos_t * edge_factor + 1e-4f : 0.01f) : 0.f;
  }
}

}  // namespace

void process_depth(const DepthImage& depth, const SensorModel& sensor, const PixelRays& rays, const ImageParams& p,
                   SensorMaps& out) {
  const int W = depth.width, s = rays.scale;
  const int w = rays.width, h = rays.height;
  const size_t n = size_t(w) * h;
  out.scale = s;
  out.width = w;
  out.height = h;
  if (out.quality.size() != n) {
    out.quality.assign(n, 0.f);
    out.quality_set.clear();
  }
  // Quality is 0 off the foreground: clear only what the last frame set.
  for (int32_t i : out.quality_set) out.quality[size_t(i)] = 0.f;
  out.quality_set.clear();
  out.depth.resize(n);
  out.foreground.resize(n);
  out.filtered.resize(n);
  out.marks.resize(n);
  for (auto& c : out.soa) c.resize(n);
  out.spans.assign(size_t(h), glm::ivec2(0));
  out.fg_index.clear();
  std::vector<float>& d = out.depth;
  std::vector<uint8_t>& fg = out.foreground;

  // 1. Depth at the level of detail and the foreground: pixels whose point lies in the volume
  // above the floor clip, away from the image border (whose neighbourhoods are incomplete).
  if (s == 1) {
    for (int y = 0; y < h; ++y) {
      const size_t i = size_t(y) * w;
      level_row_full(&depth.data[i], &rays.inside_lo[i], &rays.inside_hi[i], w, &d[i], &fg[i]);
    }
  } else {
    out.columns.resize(size_t(W) * 4);  // reused from frame to frame
    DownsampleScratch k{&out.columns[0], &out.columns[size_t(W)], &out.columns[2 * size_t(W)], &out.columns[3 * size_t(W)]};
    const uint32_t jump_mm = uint32_t(p.silhouette_jump_m * 1000.f);
    for (int y = 0; y < h; ++y) {
      const size_t i = size_t(y) * w;
      level_row_downsampled(depth, y, s, w, jump_mm, &rays.inside_lo[i], &rays.inside_hi[i], k, &d[i], &fg[i]);
    }
  }
  const int B = kImageBorder;
  for (int y = 0; y < h; ++y) {
    uint8_t* row = &fg[size_t(y) * w];
    if (y < B || y >= h - B || w <= 2 * B) {
      std::memset(row, 0, size_t(w));
      continue;
    }
    std::memset(row, 0, size_t(B));
    std::memset(row + w - B, 0, size_t(B));
    // The row's foreground pixels, skipping eight background pixels per test.
    int x0 = w, x1 = 0;
    for (int x = 0; x < w;) {
      uint64_t word = 0;
      if (x + 8 <= w) {
        std::memcpy(&word, row + x, 8);
        if (!word) {
          x += 8;
          continue;
        }
      }
      const int end = std::min(w, x + 8);
      for (; x < end; ++x)
        if (row[x]) {
          out.fg_index.push_back(int32_t(size_t(y) * w + x));
          x0 = std::min(x0, x);
          x1 = x + 1;
        }
    }
    if (x1 > x0) out.spans[size_t(y)] = {x0, x1};
  }
  out.foreground_count = int(out.fg_index.size());

  // 2. Separable bilateral filter on the foreground (only foreground neighbours take part):
  // along rows into `filtered`, then along columns back into the depth.
  const int r = std::min(kImageBorder, std::max(p.bilateral_radius > 0 ? 1 : 0, p.bilateral_radius / s));
  if (r > 0) {
    float spatial[2 * kImageBorder + 1];
    for (int k = -r; k <= r; ++k) spatial[k + r] = std::exp(-float(k * k) / (2.f * p.bilateral_sigma_px * p.bilateral_sigma_px));
    const float support = 3.f * p.bilateral_sigma_m;
    const float inv_support2 = 1.f / (support * support);
    for (int y = 0; y < h; ++y) {
      const glm::ivec2 sp = out.spans[size_t(y)];
      if (sp.y > sp.x)
        bilateral(&d[size_t(y) * w], &fg[size_t(y) * w], 1, r, sp.x, sp.y, spatial, inv_support2, &out.filtered[size_t(y) * w]);
    }
    // Rows next to a span read `filtered` there only where foreground, which has been written.
    for (int y = 0; y < h; ++y) {
      const glm::ivec2 sp = out.spans[size_t(y)];
      if (sp.y > sp.x)
        bilateral(&out.filtered[size_t(y) * w], &fg[size_t(y) * w], w, r, sp.x, sp.y, spatial, inv_support2, &d[size_t(y) * w]);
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
    if (sp.y > sp.x) points_row(rays, base, &d[base], sp.x, sp.y, px + base, py + base, pz + base);
  }
  NormalRowArgs na;
  na.w = w;
  na.eye = sensor.position_in_volume();
  na.jump = p.silhouette_jump_m;
  na.falloff = std::clamp(p.edge_falloff_px, 0, kImageBorder);
  for (int y = 0; y < h; ++y) {
    const glm::ivec2 sp = out.spans[size_t(y)];
    if (sp.y <= sp.x) continue;
    const size_t base = size_t(y) * w;
    na.d = &d[base];
    na.fg = &fg[base];
    na.px = px + base, na.py = py + base, na.pz = pz + base;
    na.nx = out.soa[3].data() + base, na.ny = out.soa[4].data() + base, na.nz = out.soa[5].data() + base;
    na.quality = &out.quality[base];
    normals_row(na, sp.x, sp.y);
  }
  out.quality_set = out.fg_index;

  // 4. Single-pixel dropouts inside the silhouette (no return, three or four foreground
  // neighbours of similar depth) get their neighbours' mean, with a low quality, so they leave
  // no hole. 5. A pixel without a return is free space (it saw nothing within range) unless it
  // lies within free_margin_px of the foreground, where it may be a dropout on the subject:
  // unknown. Both found by one vectorized pass over each span widened by a pixel, then only
  // the marked pixels are visited.
  const float jump = p.silhouette_jump_m;
  const int fm = std::max(0, p.free_margin_px);
  std::vector<int32_t>& silhouette = out.silhouette;
  silhouette.clear();
  for (int y = 0; y < h; ++y) {
    const glm::ivec2 sp = out.spans[size_t(y)];
    if (sp.y <= sp.x) continue;
    const size_t base = size_t(y) * w;
    const int x0 = sp.x - 1, x1 = sp.y + 1;
    mark_row(&fg[base], &d[base], w, x0, x1, &out.marks[base]);
    const uint8_t* mk = &out.marks[base];
    for (int x = x0; x < x1;) {
      uint64_t word = 0;
      if (x + 8 <= x1) {
        std::memcpy(&word, mk + x, 8);
        if (!word) {
          x += 8;
          continue;
        }
      }
      const int end = std::min(x1, x + 8);
      for (; x < end; ++x) {
        const size_t j = base + size_t(x);
        if (mk[x] == 2) {
          silhouette.push_back(int32_t(j));
        } else if (mk[x] == 1) {
          const size_t nb[4] = {j - 1, j + 1, j - size_t(w), j + size_t(w)};
          float sum = 0.f, lo = 1e30f, hi = -1e30f;
          int cnt = 0;
          for (size_t q : nb)
            if (fg[q]) sum += d[q], ++cnt, lo = std::min(lo, d[q]), hi = std::max(hi, d[q]);
          if (cnt >= 3 && hi - lo < jump) {
            d[j] = sum / float(cnt);
            out.quality[j] = 0.05f;
            out.quality_set.push_back(int32_t(j));
          }
        }
      }
    }
  }
  for (int32_t ii : silhouette) {
    const int x = ii % w, y = ii / w;
    for (int yy = std::max(0, y - fm); yy <= std::min(h - 1, y + fm); ++yy)
      for (int xx = std::max(0, x - fm); xx <= std::min(w - 1, x + fm); ++xx) {
        float& v = d[size_t(yy) * w + xx];
        v = v < 0.f ? 0.f : v;
      }
  }

  // 6. Depth and quality packed for integration.
  out.packed.resize(n);
  for (int y = 0; y < h; ++y) pack_row(&d[size_t(y) * w], &out.quality[size_t(y) * w], w, &out.packed[size_t(y) * w]);
}

void count_occupancy(const SensorMaps& maps, const BrickGrid& grid, float margin, std::vector<uint32_t>& counts) {
  const float inv_side = 1.f / grid.brick_side();
  const float m = margin * inv_side;  // margin in brick units
  const int step[3] = {1, grid.dims.x, grid.dims.x * grid.dims.y};
  for (int32_t i : maps.fg_index) {
    const glm::vec3 g = (maps.point(size_t(i)) - grid.origin) * inv_side;
    // Foreground points lie in the volume (g >= 0 but for rounding): truncation is the floor.
    const glm::ivec3 b(int(g.x), int(g.y), int(g.z));
    if (!grid.contains(b)) continue;
    const glm::vec3 f = g - glm::vec3(b);
    // Per axis, the neighbour whose face lies within the margin (if it exists): the point
    // counts into every combination of those neighbours, found as subsets of a 3-bit set.
    int offset[3] = {0, 0, 0}, axes = 0;
    for (int a = 0; a < 3; ++a) {
      const int dir = f[a] < m ? -1 : (f[a] > 1.f - m ? 1 : 0);
      const int nb = b[a] + dir;
      if (dir != 0 && nb >= 0 && nb < grid.dims[a]) {
        offset[a] = dir * step[a];
        axes |= 1 << a;
      }
    }
    const int key = grid.index(b);
    ++counts[size_t(key)];
    for (int sub = axes; sub; sub = (sub - 1) & axes)
      ++counts[size_t(key + ((sub & 1) ? offset[0] : 0) + ((sub & 2) ? offset[1] : 0) + ((sub & 4) ? offset[2] : 0))];
  }
}

void downsample_color(const ColorImage& in, int scale, ColorImage& out) {
  const int s = std::max(1, scale);
  if (s == 1) {
    out = in;
    return;
  }
  const int w = (in.width + s - 1) / s, h = (in.height + s - 1) / s;
  out.resize(w, h, 3);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      int sum[3] = {0, 0, 0}, cnt = 0;
      for (int yy = y * s; yy < std::min(in.height, y * s + s); ++yy)
        for (int xx = x * s; xx < std::min(in.width, x * s + s); ++xx) {
          const uint8_t* px = &in.data[(size_t(yy) * in.width + xx) * 3];
          sum[0] += px[0], sum[1] += px[1], sum[2] += px[2], ++cnt;
        }
      for (int k = 0; k < 3; ++k) out.data[(size_t(y) * w + x) * 3 + k] = uint8_t((sum[k] + cnt / 2) / cnt);
    }
}

}  // namespace tp
