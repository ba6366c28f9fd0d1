#include "tp/recon/image_processing.h"

#include <algorithm>
#include <cmath>

namespace tp {

void process_depth(const DepthImage& depth, const SensorModel& sensor, const SensorCalibration& cal,
                   const Box3& volume, int scale, const ImageParams& p, SensorMaps& out) {
  const int W = depth.width, H = depth.height, s = std::max(1, scale);
  const int w = (W + s - 1) / s, h = (H + s - 1) / s;
  const size_t n = size_t(w) * h;
  out.scale = s;
  out.width = w;
  out.height = h;
  out.depth.resize(n);
  out.quality.resize(n);
  out.foreground.resize(n);
  out.points.resize(n);
  out.normals.resize(n);
  std::vector<float>& d = out.depth;

  // 1. Silhouette-aware downsampling: average only the depths near the block's nearest one.
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      float nearest = 1e30f;
      for (int yy = y * s; yy < std::min(H, y * s + s); ++yy)
        for (int xx = x * s; xx < std::min(W, x * s + s); ++xx) {
          uint16_t mm = depth.data[size_t(yy) * W + xx];
          if (mm && mm < nearest) nearest = mm;
        }
      float value = 0.f;
      if (nearest < 1e30f) {
        float sum = 0.f;
        int cnt = 0;
        const float jump_mm = p.silhouette_jump_m * 1000.f;
        for (int yy = y * s; yy < std::min(H, y * s + s); ++yy)
          for (int xx = x * s; xx < std::min(W, x * s + s); ++xx) {
            uint16_t mm = depth.data[size_t(yy) * W + xx];
            if (mm && mm - nearest <= jump_mm) sum += mm, ++cnt;
          }
        value = sum / float(cnt) * 0.001f;
      }
      d[size_t(y) * w + x] = value;
    }

  // 2. Foreground: the pixel's point lies in the capture volume, above the floor clip.
  const VolumeView d2t = cal.d_to_tsdf.view();
  const glm::vec3 dmin = cal.d_to_tsdf.domain_min, dmax = cal.d_to_tsdf.domain_max;
  auto full_res = [&](int x, int y) { return glm::vec2((x + 0.5f) * s - 0.5f, (y + 0.5f) * s - 0.5f); };
  int fg_count = 0;
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      const size_t i = size_t(y) * w + x;
      out.foreground[i] = 0;
      const float z = d[i];
      if (z <= 0.f || z < dmin.z || z > dmax.z) continue;
      glm::vec3 q = lookup_depth_to_volume(d2t, full_res(x, y), z);
      if (volume.contains(q) && q.z >= volume.min.z + p.floor_clip_m) {
        out.foreground[i] = 1;
        ++fg_count;
      }
    }
  out.foreground_count = fg_count;

  // 3. Bilateral filter on the foreground (only foreground neighbours take part).
  const int r = std::min(4, std::max(p.bilateral_radius > 0 ? 1 : 0, p.bilateral_radius / s));
  float spatial[9][9];
  for (int dy = -r; dy <= r; ++dy)
    for (int dx = -r; dx <= r; ++dx)
      spatial[dy + r][dx + r] = std::exp(-(dx * dx + dy * dy) / (2.f * p.bilateral_sigma_px * p.bilateral_sigma_px));
  const float inv_2sr2 = 1.f / (2.f * p.bilateral_sigma_m * p.bilateral_sigma_m);
  std::vector<float>& filtered = out.quality;  // scratch: quality is computed after
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      const size_t i = size_t(y) * w + x;
      if (!out.foreground[i] || r == 0) {
        filtered[i] = d[i];
        continue;
      }
      const float c = d[i];
      float sum = 0.f, wsum = 0.f;
      for (int dy = -r; dy <= r; ++dy) {
        const int yy = y + dy;
        if (yy < 0 || yy >= h) continue;
        for (int dx = -r; dx <= r; ++dx) {
          const int xx = x + dx;
          if (xx < 0 || xx >= w) continue;
          const size_t j = size_t(yy) * w + xx;
          if (!out.foreground[j]) continue;
          const float diff = d[j] - c;
          const float wt = spatial[dy + r][dx + r] * std::exp(-diff * diff * inv_2sr2);
          sum += wt * d[j];
          wsum += wt;
        }
      }
      filtered[i] = sum / wsum;
    }
  d.swap(filtered);

  // 4. Points of the foreground.
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      const size_t i = size_t(y) * w + x;
      out.points[i] = out.foreground[i] ? lookup_depth_to_volume(d2t, full_res(x, y), d[i]) : glm::vec3(0.f);
    }

  // 5. Normals by central differences (one-sided at edges), facing the sensor; quality.
  const glm::vec3 eye = sensor.position_in_volume();
  const float jump = p.silhouette_jump_m;
  auto usable = [&](int x, int y, float z) {
    if (x < 0 || y < 0 || x >= w || y >= h) return false;
    const size_t j = size_t(y) * w + x;
    return out.foreground[j] && std::abs(d[j] - z) < jump;
  };
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      const size_t i = size_t(y) * w + x;
      out.quality[i] = 0.f;
      out.normals[i] = glm::vec3(0.f);
      if (!out.foreground[i]) continue;
      const float z = d[i];
      const bool l = usable(x - 1, y, z), rr = usable(x + 1, y, z), u = usable(x, y - 1, z), dn = usable(x, y + 1, z);
      if (!(l || rr) || !(u || dn)) continue;
      const glm::vec3 c = out.points[i];
      const glm::vec3 dx = (rr ? out.points[i + 1] : c) - (l ? out.points[i - 1] : c);
      const glm::vec3 dy = (dn ? out.points[i + w] : c) - (u ? out.points[i - w] : c);
      glm::vec3 nrm = glm::cross(dx, dy);
      const float len = glm::length(nrm);
      if (!(len > 0.f)) continue;
      nrm /= len;
      const glm::vec3 ray = glm::normalize(eye - c);
      float cos_t = glm::dot(nrm, ray);
      if (cos_t < 0) nrm = -nrm, cos_t = -cos_t;
      out.normals[i] = nrm;
      // Distance to the nearest depth edge (non-usable neighbour), up to the falloff.
      int edge = p.edge_falloff_px;
      for (int k = 1; k <= p.edge_falloff_px && edge == p.edge_falloff_px; ++k)
        if (!usable(x - k, y, z) || !usable(x + k, y, z) || !usable(x, y - k, z) || !usable(x, y + k, z)) edge = k - 1;
      const float edge_factor = p.edge_falloff_px > 0 ? (0.1f + 0.9f * float(edge) / float(p.edge_falloff_px)) : 1.f;
      out.quality[i] = std::max(0.f, cos_t) * edge_factor + 1e-4f;
    }

  // 6. Pixels without a return, away from the foreground, saw nothing within range: free space.
  // Near the silhouette a missing pixel may be a dropout on the subject: unknown.
  const int fm = std::max(0, p.free_margin_px);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      const size_t i = size_t(y) * w + x;
      if (d[i] != 0.f) continue;
      bool near_fg = false;
      for (int yy = std::max(0, y - fm); yy <= std::min(h - 1, y + fm) && !near_fg; ++yy)
        for (int xx = std::max(0, x - fm); xx <= std::min(w - 1, x + fm) && !near_fg; ++xx)
          near_fg = out.foreground[size_t(yy) * w + xx] != 0;
      if (!near_fg) d[i] = -1.f;
    }
}

void count_occupancy(const SensorMaps& maps, const BrickGrid& grid, float margin, std::vector<uint32_t>& counts) {
  const float inv_side = 1.f / grid.brick_side();
  const float m = margin * inv_side;  // margin in brick units
  for (size_t i = 0; i < maps.foreground.size(); ++i) {
    if (!maps.foreground[i]) continue;
    const glm::vec3 g = (maps.points[i] - grid.origin) * inv_side;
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
