// The per-element math of the geometry pipeline, written once as host/device functions over
// plain data (section 4): brick grid indexing, the TSDF rule of 4.4 for one voxel, brick
// frustum and occluder tests of 4.3, marching-cubes edge interpolation and the back-face test
// of 4.5. The CPU backend loops over elements with these; a CUDA backend calls the same.
#pragma once

#include <cmath>
#include <cstdint>

#include "tp/calib/calibration_volumes.h"
#include "tp/core/hd.h"
#include "tp/core/simd.h"

namespace tp {

constexpr int kBrickSide = 10;  // voxels per brick edge at every level of detail (Fig. 7)
constexpr int kBrickVoxels = kBrickSide * kBrickSide * kBrickSide;

// A brick's voxels are stored octant by octant (the integration kernel's order): octant
// o = ox + 2 oy + 4 oz of 5^3 voxels, x fastest inside it, padded to 128 values.
constexpr int kOctantSide = kBrickSide / 2;
constexpr int kOctantVoxels = kOctantSide * kOctantSide * kOctantSide;  // 125
constexpr int kOctantLanes = 128;                                       // padded to whole vectors
constexpr int kBrickStride = 8 * kOctantLanes;                          // floats per stored brick
TP_HD int octant_lane(int x, int y, int z) { return (z * kOctantSide + y) * kOctantSide + x; }  // inside an octant
// Separable per axis: (x >= 5) * 128 + x % 5, (y >= 5) * 256 + (y % 5) * 5, (z >= 5) * 512 + (z % 5) * 25.
TP_HD int brick_voxel_offset(int x, int y, int z) {
  const int hx = x >= kOctantSide, hy = y >= kOctantSide, hz = z >= kOctantSide;
  return hx * (kOctantLanes - kOctantSide) + x + hy * (2 * kOctantLanes - kOctantSide * kOctantSide) + y * kOctantSide +
         hz * (4 * kOctantLanes - kOctantVoxels) + z * kOctantSide * kOctantSide;
}

// "Minus infinity": the value of voxels that were never integrated (Fig. 8c).
constexpr float kUnintegrated = -1e30f;
constexpr float kIntegratedAbove = -1e29f;
TP_HD bool integrated(float v) { return v > kIntegratedAbove; }

// The bricks of the capture volume at one level of detail.
struct BrickGrid {
  glm::vec3 origin{0.f};  // capture volume min
  float voxel = 0.01f;    // voxel side at this level, metres
  glm::ivec3 dims{0};     // bricks per axis

  TP_HD float brick_side() const { return voxel * kBrickSide; }
  TP_HD int count() const { return dims.x * dims.y * dims.z; }
  TP_HD int index(glm::ivec3 b) const { return (b.z * dims.y + b.y) * dims.x + b.x; }
  TP_HD glm::ivec3 coord(int i) const { return {i % dims.x, (i / dims.x) % dims.y, i / (dims.x * dims.y)}; }
  TP_HD bool contains(glm::ivec3 b) const {
    return b.x >= 0 && b.y >= 0 && b.z >= 0 && b.x < dims.x && b.y < dims.y && b.z < dims.z;
  }
  TP_HD glm::vec3 brick_min(glm::ivec3 b) const { return origin + glm::vec3(b) * brick_side(); }
  // Voxel centres sit at (i + 0.5) * voxel inside their brick.
  TP_HD glm::vec3 voxel_center(glm::ivec3 b, glm::ivec3 v) const {
    return brick_min(b) + (glm::vec3(v) + 0.5f) * voxel;
  }
};

// A processed depth pixel and its quality in one 32-bit word, so integration reads each pixel
// once: bits 0-19 the depth in 1/16 mm (0 = unknown, kPackedFree = seen free up to the
// sensor's range), bits 20-31 the quality in steps of 1/4095, rounded up (a positive quality
// stays positive; 0 = no surface weight, the background).
constexpr uint32_t kPackedFree = 0xFFFFFu;
constexpr float kPackedDepthPerMetre = 16000.f;
// The depth bits of a depth of at least 1/16 mm (a measured one): only the upper clamp applies.
// (The conversions through int: the values fit, and AVX2 converts only to signed.)
TP_HD uint32_t pack_measured_depth(float depth_m) {
  const float dc = depth_m * kPackedDepthPerMetre + 0.5f;
  return uint32_t(int(dc > 1048574.f ? 1048574.f : dc));
}
TP_HD uint32_t pack_depth_quality(float depth_m, float quality) {
  const float dc = depth_m * kPackedDepthPerMetre + 0.5f;
  const uint32_t d = depth_m < 0.f ? kPackedFree : (dc < 1.f ? (depth_m > 0.f ? 1u : 0u) : pack_measured_depth(depth_m));
  const float qc = std::ceil(quality * 4095.f);
  const uint32_t q = qc <= 0.f ? 0u : (qc >= 4095.f ? 4095u : uint32_t(int(qc)));
  return d | (q << 20);
}

// One sensor as the integration sees it: its C_tsdf->d volume and its packed depth and
// quality map at the geometry level of detail (downsampled by `scale`).
struct SensorDepthView {
  VolumeView tsdf_to_d;
  const uint32_t* packed = nullptr;  // pack_depth_quality per pixel
  int width = 0, height = 0;
  float inv_scale = 1.f;           // 1 / downsampling factor
  float max_u = 0.f, max_v = 0.f;  // full-resolution pixel bounds: width - 0.5, height - 0.5
};

// The TSDF of one voxel (section 4.4): each sensor's signed distance sd = depth - z along its
// ray; sensors with |sd| < limit contribute their quality-weighted sd; without any such
// contribution the voxel is +limit when some sensor sees past it (free space, also where a
// pixel away from the silhouette has no return), -limit when every sensor that sees it places
// it behind a surface (a sensor without a measurement there leaves it unknown: otherwise the
// shadow of a surface next to a silhouette would become a ghost blob), and stays unintegrated
// when none sees it. Values are never exactly 0, so no two cube edges share a crossing point.
//
// Written once over F (float or a vector of floats), I (int or a vector) and M (bool or a
// vector mask): see tp/core/simd.h. Conditions are masks and selects, never branches.
template <class F, class M>
struct VoxelAccumulator {
  F wsum = F(0.f), sdsum = F(0.f);  // quality-weighted signed distances (quality in 1/4095)
  M free{}, behind{}, unknown{};    // whether some sensor saw the voxel so
};

// One sensor's contribution, given the voxel's homogeneous depth pixel h = (u z, v z, z).
template <class F, class I, class M>
TP_HD void accumulate_sensor(const SensorDepthView& sv, F hx, F hy, F hz, float limit, VoxelAccumulator<F, M>& a) {
  using simd::fma;
  using simd::gather;
  using simd::select;
  using simd::shift_right;
  using simd::to_float;
  using simd::to_int;
  const F zero(0.f), one(1.f);
  const M ahead = hz > F(1e-4f);
  const F iz = one / select(ahead, hz, one);
  const F u = hx * iz, v = hy * iz;
  const M in = ahead & (u >= F(-0.5f)) & (v >= F(-0.5f)) & (u < F(sv.max_u)) & (v < F(sv.max_v));
  // Outside the image the lookup reads pixel 0 and the masks discard it.
  const I idx = to_int((select(in, v, zero) + F(0.5f)) * F(sv.inv_scale)) * sv.width +
                to_int((select(in, u, zero) + F(0.5f)) * F(sv.inv_scale));
  const I word = gather(sv.packed, idx);
  const F dcode = to_float(word & int(kPackedFree));
  // The quality in steps of 1/4095 as it is: weights are normalized in finish_voxel.
  const F q = to_float(shift_right(word, 20));
  const M no_return = in & (dcode == zero);
  const F sd = fma(dcode, F(1.f / kPackedDepthPerMetre), zero - hz);
  // A pixel seen free (kPackedFree: 65.5 m, farther than any voxel by more than the limit:
  // validate_rig keeps the volume within 60 m of every sensor) is measured past the band.
  const M measured = in & !no_return;
  const M over = measured & (sd > F(limit)), under = measured & (sd < F(-limit));
  const M band = measured & !(over | under);
  // A background pixel (quality 0: the floor, walls) near the voxel is no surface of the
  // subject: the voxel counts as seen free, so no surface and no hole forms there.
  a.free = a.free | over | (band & (q == zero));
  a.behind = a.behind | under;
  a.unknown = a.unknown | no_return;
  const F w = select(band, q, zero);
  a.wsum = a.wsum + w;
  a.sdsum = fma(w, sd, a.sdsum);
}

template <class F, class M>
TP_HD F finish_voxel(const VoxelAccumulator<F, M>& a, float limit) {
  using simd::select;
  const F zero(0.f);
  const M has = a.wsum > zero;
  F v = a.sdsum / select(has, a.wsum, F(1.f));
  v = select((v >= zero) & (v < F(1e-6f)), F(1e-6f), v);
  v = select((v < zero) & (v > F(-1e-6f)), F(-1e-6f), v);
  const F none = select(a.free, F(limit), select(a.behind & !a.unknown, F(-limit), F(kUnintegrated)));
  return select(has, v, none);
}

// The whole rule for a voxel at p, projecting through each sensor's C_tsdf->d directly.
TP_HD float fuse_voxel(const SensorDepthView* sensors, int count, glm::vec3 p, float limit) {
  VoxelAccumulator<float, bool> acc;
  for (int s = 0; s < count; ++s) {
    float h[3] = {0.f, 0.f, 0.f};
    sample_trilinear(sensors[s].tsdf_to_d, p, h);
    accumulate_sensor<float, int, bool>(sensors[s], h[0], h[1], h[2], limit, acc);
  }
  return finish_voxel<float, bool>(acc, limit);
}

// The fill of a voxel no sensor measured nor saw past (ReconstructionParams::fill_passes): the
// mean of its six neighbours' measured values (|v| < limit: not +-limit, not unintegrated), or
// kUnintegrated when none is measured. Never exactly 0, as integrated values.
TP_HD float unmeasured_fill(const float n[6], float limit) {
  float sum = 0.f;
  int count = 0;
  for (int k = 0; k < 6; ++k) {
    const bool measured = n[k] > -limit && n[k] < limit;
    sum += measured ? n[k] : 0.f;
    count += measured ? 1 : 0;
  }
  if (count == 0) return kUnintegrated;
  const float v = sum / float(count);
  return v >= 0.f ? (v < 1e-6f ? 1e-6f : v) : (v > -1e-6f ? -1e-6f : v);
}

// Conservative frustum test of an axis-aligned box: false only when all 8 corners lie outside
// one clip plane of clip_from_volume.
TP_HD bool box_in_frustum(const glm::mat4& clip_from_volume, glm::vec3 lo, glm::vec3 hi) {
  int out[6] = {0, 0, 0, 0, 0, 0};
  for (int c = 0; c < 8; ++c) {
    const glm::vec4 q = clip_from_volume * glm::vec4((c & 1) ? hi.x : lo.x, (c & 2) ? hi.y : lo.y, (c & 4) ? hi.z : lo.z, 1.f);
    out[0] += q.x < -q.w;
    out[1] += q.x > q.w;
    out[2] += q.y < -q.w;
    out[3] += q.y > q.w;
    out[4] += q.z < -q.w;
    out[5] += q.z > q.w;
  }
  for (int i = 0; i < 6; ++i)
    if (out[i] == 8) return false;
  return true;
}

// An occluder depth buffer of one eye: window depth in [0, 1] (OpenGL convention, 1 = far) of
// everything but avatars, conservatively downsampled (farthest depth per tile).
struct OccluderView {
  const float* depth = nullptr;
  int width = 0, height = 0;
  glm::mat4 clip_from_volume{1.f};
};

// True only when every pixel the box can cover holds an occluder nearer than the box's nearest
// point. Boxes reaching behind the eye, or off the buffer, are never occluded here.
TP_HD bool box_occluded(const OccluderView& o, glm::vec3 lo, glm::vec3 hi) {
  float x0 = 1e30f, y0 = 1e30f, x1 = -1e30f, y1 = -1e30f, zmin = 1e30f;
  for (int c = 0; c < 8; ++c) {
    const glm::vec4 q = o.clip_from_volume * glm::vec4((c & 1) ? hi.x : lo.x, (c & 2) ? hi.y : lo.y, (c & 4) ? hi.z : lo.z, 1.f);
    if (q.w <= 1e-6f) return false;
    const float iw = 1.f / q.w;
    const float wx = (q.x * iw * 0.5f + 0.5f) * o.width, wy = (q.y * iw * 0.5f + 0.5f) * o.height;
    const float wz = q.z * iw * 0.5f + 0.5f;
    x0 = wx < x0 ? wx : x0;
    x1 = wx > x1 ? wx : x1;
    y0 = wy < y0 ? wy : y0;
    y1 = wy > y1 ? wy : y1;
    zmin = wz < zmin ? wz : zmin;
  }
  if (zmin < 0.f) return false;
  int ix0 = int(x0), iy0 = int(y0), ix1 = int(x1), iy1 = int(y1);
  if (x0 < 0.f || y0 < 0.f || ix1 >= o.width || iy1 >= o.height) return false;
  for (int y = iy0; y <= iy1; ++y)
    for (int x = ix0; x <= ix1; ++x)
      if (!(o.depth[y * o.width + x] < zmin)) return false;
  return true;
}

// The zero crossing on a cube edge between voxel centres p0 (value v0) and p1 (v1).
TP_HD glm::vec3 edge_crossing(glm::vec3 p0, glm::vec3 p1, float v0, float v1) {
  const float t = v0 / (v0 - v1);
  return p0 + (p1 - p0) * t;
}

// A triangle (counter-clockwise from its front) faces an eye when the eye is on its front side:
// of its plane through corner a with normal n = (b - a) x (c - a).
TP_HD glm::vec3 triangle_normal(glm::vec3 a, glm::vec3 b, glm::vec3 c) { return glm::cross(b - a, c - a); }
TP_HD bool plane_faces(glm::vec3 n, glm::vec3 a, glm::vec3 eye) { return glm::dot(n, eye - a) > 0.f; }
TP_HD bool front_faces_any(glm::vec3 a, glm::vec3 b, glm::vec3 c, const glm::vec3* eyes, int count) {
  const glm::vec3 n = triangle_normal(a, b, c);
  for (int i = 0; i < count; ++i)
    if (plane_faces(n, a, eyes[i])) return true;
  return false;
}

}  // namespace tp
