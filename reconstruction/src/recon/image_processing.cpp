#include "tp/recon/image_processing.h"

#include <algorithm>
#include <cmath>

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
  out.origin.resize(n);
  out.direction.resize(n);
  out.inside.resize(n);
  const glm::vec3 vlo(volume.min.x, volume.min.y, volume.min.z + floor_clip_m), vhi = volume.max;
  const VolumeView v = cal.d_to_tsdf.view();
  for (int y = 0; y < out.height; ++y)
    for (int x = 0; x < out.width; ++x) {
      const glm::vec2 px((x + 0.5f) * s - 0.5f, (y + 0.5f) * s - 0.5f);
      const glm::vec3 a = lookup_depth_to_volume(v, px, out.z_min), b = lookup_depth_to_volume(v, px, out.z_max);
      const glm::vec3 dir = (b - a) / (out.z_max - out.z_min);
      const glm::vec3 o = a - dir * out.z_min;
      out.origin[size_t(y) * out.width + x] = o;
      out.direction[size_t(y) * out.width + x] = dir;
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
      out.inside[size_t(y) * out.width + x] = glm::vec2(t0, t1);
    }
}

void process_depth(const DepthImage& depth, const SensorModel& sensor, const PixelRays& rays, const ImageParams& p,
                   SensorMaps& out) {
  const int W = depth.width, H = depth.height, s = rays.scale;
  const int w = rays.width, h = rays.height;
  const size_t n = size_t(w) * h;
  out.scale = s;
  out.width = w;
  out.height = h;
  out.depth.resize(n);
  out.quality.resize(n);
  out.foreground.resize(n);
  out.points.resize(n);
  out.normals.resize(n);
  out.fg_index.clear();
  std::vector<float>& d = out.depth;
  // 1. One pass over all pixels: silhouette-aware downsampling (average only the depths near the
  // block's nearest one), pixels without a return marked free (-1, revisited in step 5), the
  // foreground test (the pixel's point lies in the volume above the floor clip), quality 0.
  const float jump_mm = p.silhouette_jump_m * 1000.f;
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      const size_t i = size_t(y) * w + x;
      float z;
      if (s == 1) {
        const uint16_t mm = depth.data[i];
        z = mm ? float(mm) * 0.001f : -1.f;
      } else {
        const int y1 = std::min(H, y * s + s), x1 = std::min(W, x * s + s);
        uint32_t nearest = 65536;
        for (int yy = y * s; yy < y1; ++yy)
          for (int xx = x * s; xx < x1; ++xx) {
            const uint32_t mm = depth.data[size_t(yy) * W + xx];
            if (mm && mm < nearest) nearest = mm;
          }
        z = -1.f;
        if (nearest < 65536) {
          uint32_t sum = 0, cnt = 0;
          for (int yy = y * s; yy < y1; ++yy)
            for (int xx = x * s; xx < x1; ++xx) {
              const uint32_t mm = depth.data[size_t(yy) * W + xx];
              if (mm && float(mm - nearest) <= jump_mm) sum += mm, ++cnt;
            }
          z = float(sum) / float(cnt) * 0.001f;
        }
      }
      d[i] = z;
      out.quality[i] = 0.f;
      const glm::vec2 in = rays.inside[i];
      const uint8_t fg = z >= in.x && z <= in.y;
      out.foreground[i] = fg;
      if (fg) out.fg_index.push_back(int32_t(i));
    }
  out.foreground_count = int(out.fg_index.size());

  // 2. Bilateral filter on the foreground (only foreground neighbours take part); the range
  // weight comes from a table in steps of `s` millimetres.
  const int r = std::min(4, std::max(p.bilateral_radius > 0 ? 1 : 0, p.bilateral_radius / s));
  float spatial[9][9];
  for (int dy = -r; dy <= r; ++dy)
    for (int dx = -r; dx <= r; ++dx)
      spatial[dy + r][dx + r] = std::exp(-float(dx * dx + dy * dy) / (2.f * p.bilateral_sigma_px * p.bilateral_sigma_px));
  constexpr int kRange = 128;
  float range[kRange];
  for (int k = 0; k < kRange; ++k) {
    const float m = float(k) * 0.001f * float(s);
    range[k] = std::exp(-m * m / (2.f * p.bilateral_sigma_m * p.bilateral_sigma_m));
  }
  const float to_index = 1000.f / float(s);
  std::vector<float>& filtered = out.filtered;
  filtered.resize(out.fg_index.size());
  for (size_t k = 0; k < out.fg_index.size(); ++k) {
    const int i = out.fg_index[k], x = i % w, y = i / w;
    const float c = d[size_t(i)];
    if (r == 0) {
      filtered[k] = c;
      continue;
    }
    float sum = 0.f, wsum = 0.f;
    for (int dy = std::max(-r, -y); dy <= std::min(r, h - 1 - y); ++dy) {
      const size_t row = size_t(y + dy) * w;
      for (int dx = std::max(-r, -x); dx <= std::min(r, w - 1 - x); ++dx) {
        const size_t j = row + size_t(x + dx);
        if (!out.foreground[j]) continue;
        const int q = int(std::abs(d[j] - c) * to_index + 0.5f);
        if (q >= kRange) continue;
        const float wt = spatial[dy + r][dx + r] * range[q];
        sum += wt * d[j];
        wsum += wt;
      }
    }
    filtered[k] = sum / wsum;
  }
  for (size_t k = 0; k < out.fg_index.size(); ++k) {
    const size_t i = size_t(out.fg_index[k]);
    d[i] = filtered[k];
    out.points[i] = rays.origin[i] + rays.direction[i] * d[i];
  }

  // 3. Normals by central differences (one-sided at edges), facing the sensor; quality from the
  // incidence angle, lowered near depth edges.
  const glm::vec3 eye = sensor.position_in_volume();
  const float jump = p.silhouette_jump_m;
  auto usable = [&](int x, int y, float z) {
    if (x < 0 || y < 0 || x >= w || y >= h) return false;
    const size_t j = size_t(y) * w + x;
    return out.foreground[j] && std::abs(d[j] - z) < jump;
  };
  for (int32_t ii : out.fg_index) {
    const size_t i = size_t(ii);
    const int x = ii % w, y = ii / w;
    out.normals[i] = glm::vec3(0.f);
    out.quality[i] = 0.01f;  // a foreground pixel without a normal still counts, barely
    const float z = d[i];
    const bool l = usable(x - 1, y, z), rr = usable(x + 1, y, z), u = usable(x, y - 1, z), dn = usable(x, y + 1, z);
    if (!(l || rr) || !(u || dn)) continue;
    const glm::vec3 c = out.points[i];
    const glm::vec3 dx = (rr ? out.points[i + 1] : c) - (l ? out.points[i - 1] : c);
    const glm::vec3 dy = (dn ? out.points[i + size_t(w)] : c) - (u ? out.points[i - size_t(w)] : c);
    glm::vec3 nrm = glm::cross(dx, dy);
    const float len = glm::length(nrm);
    if (!(len > 0.f)) continue;
    nrm /= len;
    const glm::vec3 ray = glm::normalize(eye - c);
    float cos_t = glm::dot(nrm, ray);
    if (cos_t < 0) nrm = -nrm, cos_t = -cos_t;
    out.normals[i] = nrm;
    int edge = (l && rr && u && dn) ? p.edge_falloff_px : 0;
    for (int k = 2; k <= p.edge_falloff_px && edge == p.edge_falloff_px; ++k)
      if (!usable(x - k, y, z) || !usable(x + k, y, z) || !usable(x, y - k, z) || !usable(x, y + k, z)) edge = k - 1;
    const float edge_factor = p.edge_falloff_px > 0 ? (0.1f + 0.9f * float(edge) / float(p.edge_falloff_px)) : 1.f;
    out.quality[i] = std::max(0.f, cos_t) * edge_factor + 1e-4f;
  }

  // 4. Single-pixel dropouts inside the silhouette (three or four foreground neighbours of
  // similar depth) get their neighbours' mean, with a low quality, so they leave no hole.
  for (int32_t ii : out.fg_index) {
    const int x = ii % w, y = ii / w;
    const int nx[4] = {x - 1, x + 1, x, x}, ny[4] = {y, y, y - 1, y + 1};
    for (int k = 0; k < 4; ++k) {
      if (nx[k] < 1 || ny[k] < 1 || nx[k] >= w - 1 || ny[k] >= h - 1) continue;
      const size_t j = size_t(ny[k]) * w + nx[k];
      if (d[j] > 0.f || out.foreground[j]) continue;
      const size_t nb[4] = {j - 1, j + 1, j - size_t(w), j + size_t(w)};
      float sum = 0.f, lo = 1e30f, hi = -1e30f;
      int cnt = 0;
      for (size_t q : nb)
        if (out.foreground[q]) sum += d[q], ++cnt, lo = std::min(lo, d[q]), hi = std::max(hi, d[q]);
      if (cnt >= 3 && hi - lo < jump) {
        d[j] = sum / float(cnt);
        out.quality[j] = 0.05f;
      }
    }
  }

  // 5. A pixel without a return is free space (it saw nothing within range) unless it lies
  // within free_margin_px of the foreground, where it may be a dropout on the subject: unknown.
  const int fm = std::max(0, p.free_margin_px);
  for (int32_t ii : out.fg_index) {
    const int x = ii % w, y = ii / w;
    const bool border = x == 0 || y == 0 || x == w - 1 || y == h - 1 || !out.foreground[size_t(ii) - 1] ||
                        !out.foreground[size_t(ii) + 1] || !out.foreground[size_t(ii) - size_t(w)] ||
                        !out.foreground[size_t(ii) + size_t(w)];
    if (!border) continue;
    for (int yy = std::max(0, y - fm); yy <= std::min(h - 1, y + fm); ++yy)
      for (int xx = std::max(0, x - fm); xx <= std::min(w - 1, x + fm); ++xx) {
        float& v = d[size_t(yy) * w + xx];
        if (v < 0.f) v = 0.f;
      }
  }
}

void count_occupancy(const SensorMaps& maps, const BrickGrid& grid, float margin, std::vector<uint32_t>& counts) {
  const float inv_side = 1.f / grid.brick_side();
  const float m = margin * inv_side;  // margin in brick units
  for (int32_t i : maps.fg_index) {
    const glm::vec3 g = (maps.points[size_t(i)] - grid.origin) * inv_side;
    const glm::ivec3 b(glm::floor(g));
    const glm::vec3 f = g - glm::vec3(b);
    glm::ivec3 lo = b, hi = b;
    for (int a = 0; a < 3; ++a) {
      if (f[a] < m) lo[a] -= 1;
      if (f[a] > 1.f - m) hi[a] += 1;
    }
    for (int z = lo.z; z <= hi.z; ++z)
      for (int y = lo.y; y <= hi.y; ++y)
        for (int x = lo.x; x <= hi.x; ++x) {
          const glm::ivec3 c(x, y, z);
          if (grid.contains(c)) ++counts[size_t(grid.index(c))];
        }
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
