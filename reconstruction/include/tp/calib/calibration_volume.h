// A calibration volume: a regular 3-D grid of C floats per node over an axis-aligned domain,
// sampled trilinearly (section 4 and Fig. 5 of the paper). The view is plain data for kernels.
#pragma once

#include <cstdint>
#include <vector>

#include "tp/core/hd.h"

namespace tp {

struct VolumeView {
  const float* data = nullptr;
  int nx = 0, ny = 0, nz = 0, channels = 0;
  glm::vec3 origin{0.f};    // domain min: node (0,0,0)
  glm::vec3 inv_step{0.f};  // nodes per domain unit along each axis
};

// v clamped into [0, hi], NaN to 0 (a NaN passes a clamp written as v < 0 ? 0 : ..., and its
// conversion to int would index outside the data); for every other value the same as the
// plain clamp. Shared by the volume lookups and the texture's colour samples.
TP_HD float clamp_from_zero(float v, float hi) { return v > 0.f ? (v < hi ? v : hi) : 0.f; }

// The grid cell holding domain point p (clamped into the domain, NaN to its first node) and
// p's place in it.
struct TrilinearCell {
  int64_t node = 0;  // index of the cell's lowest node
  float fx = 0, fy = 0, fz = 0;
};
TP_HD TrilinearCell trilinear_cell(const VolumeView& v, glm::vec3 p) {
  glm::vec3 g = (p - v.origin) * v.inv_step;
  const float mx = float(v.nx - 1), my = float(v.ny - 1), mz = float(v.nz - 1);
  g.x = clamp_from_zero(g.x, mx), g.y = clamp_from_zero(g.y, my), g.z = clamp_from_zero(g.z, mz);
  int x0 = int(g.x), y0 = int(g.y), z0 = int(g.z);
  if (x0 > v.nx - 2) x0 = v.nx - 2;
  if (y0 > v.ny - 2) y0 = v.ny - 2;
  if (z0 > v.nz - 2) z0 = v.nz - 2;
  return {x0 + (int64_t(y0) + int64_t(z0) * v.ny) * v.nx, g.x - x0, g.y - y0, g.z - z0};
}

// The `channels` values of volume v interpolated in cell c (C > 0: exactly C channels).
template <int C>
TP_HD void interpolate_cell_n(const VolumeView& v, const TrilinearCell& cell, float* out) {
  const int c = C > 0 ? C : v.channels;
  const int64_t sx = c, sy = int64_t(v.nx) * c, sz = int64_t(v.nx) * v.ny * c;
  const float* p000 = v.data + cell.node * c;
  const float fx = cell.fx, fy = cell.fy, fz = cell.fz;
  for (int k = 0; k < c; ++k) {
    const float c00 = p000[k] + (p000[sx + k] - p000[k]) * fx;
    const float c10 = p000[sy + k] + (p000[sy + sx + k] - p000[sy + k]) * fx;
    const float c01 = p000[sz + k] + (p000[sz + sx + k] - p000[sz + k]) * fx;
    const float c11 = p000[sz + sy + k] + (p000[sz + sy + sx + k] - p000[sz + sy + k]) * fx;
    const float c0 = c00 + (c10 - c00) * fy;
    const float c1 = c01 + (c11 - c01) * fy;
    out[k] = c0 + (c1 - c0) * fz;
  }
}

TP_HD void interpolate_cell(const VolumeView& v, const TrilinearCell& cell, float* out) {
  if (v.channels == 3) {
    interpolate_cell_n<3>(v, cell, out);  // every projection volume: unrolled
    return;
  }
  interpolate_cell_n<0>(v, cell, out);
}

// Trilinear sample at domain point p (clamped into the domain). Writes `channels` values.
TP_HD void sample_trilinear(const VolumeView& v, glm::vec3 p, float* out) { interpolate_cell(v, trilinear_cell(v, p), out); }

struct CalibrationVolume {
  glm::ivec3 dims{0};     // nodes per axis, each >= 2
  glm::vec3 domain_min{0.f};
  glm::vec3 domain_max{0.f};
  int channels = 0;
  std::vector<float> data;  // x fastest, then y, then z; `channels` floats per node

  void allocate(glm::ivec3 d, glm::vec3 lo, glm::vec3 hi, int c) {
    dims = d;
    domain_min = lo;
    domain_max = hi;
    channels = c;
    data.assign(size_t(d.x) * d.y * d.z * c, 0.f);
  }
  glm::vec3 node_position(int i, int j, int k) const {
    glm::vec3 t(float(i) / float(dims.x - 1), float(j) / float(dims.y - 1), float(k) / float(dims.z - 1));
    return domain_min + t * (domain_max - domain_min);
  }
  float* node(int i, int j, int k) {
    return data.data() + ((size_t(k) * dims.y + j) * dims.x + i) * channels;
  }
  VolumeView view() const {
    VolumeView v;
    v.data = data.data();
    v.nx = dims.x, v.ny = dims.y, v.nz = dims.z, v.channels = channels;
    v.origin = domain_min;
    v.inv_step = glm::vec3(dims - 1) / (domain_max - domain_min);
    return v;
  }
  bool contains(glm::vec3 p) const {
    return p.x >= domain_min.x && p.y >= domain_min.y && p.z >= domain_min.z && p.x <= domain_max.x &&
           p.y <= domain_max.y && p.z <= domain_max.z;
  }
};

}  // namespace tp
