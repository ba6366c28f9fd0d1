#include "tp/calib/calibration_volumes.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <random>

#include "tp/core/bytes.h"
#include "tp/core/parallel.h"
#include "tp/core/vectorize.h"

namespace tp {

namespace {

constexpr uint32_t kMagic = 0x56435054;  // "TPCV" little-endian
constexpr uint32_t kVersion = 1;

// Depth range of the capture volume as seen by one depth camera, inside its valid range.
glm::vec2 volume_depth_range(const SensorModel& s, const Box3& volume) {
  glm::mat4 d_from_v = s.depth_from_volume();
  float lo = 1e30f, hi = -1e30f;
  for (int i = 0; i < 8; ++i) {
    glm::vec3 corner((i & 1) ? volume.max.x : volume.min.x, (i & 2) ? volume.max.y : volume.min.y,
                     (i & 4) ? volume.max.z : volume.min.z);
    float z = transform_point(d_from_v, corner).z;
    lo = std::min(lo, z);
    hi = std::max(hi, z);
  }
  lo = std::max(lo, s.min_depth_m);
  hi = std::min(hi, s.max_depth_m);
  if (!(hi > lo + 0.01f)) return {s.min_depth_m, s.max_depth_m};
  return {lo, hi};
}

template <class F>
void fill_volume(CalibrationVolume& vol, F&& f) {
  const glm::ivec3 d = vol.dims;
  parallel_for(int64_t(d.y) * d.z, [&](int64_t row) {
    int j = int(row % d.y), k = int(row / d.y);
    for (int i = 0; i < d.x; ++i) f(vol.node_position(i, j, k), vol.node(i, j, k));
  });
}

void write_volume(ByteWriter& w, const CalibrationVolume& v) {
  w.put(int32_t(v.dims.x));
  w.put(int32_t(v.dims.y));
  w.put(int32_t(v.dims.z));
  w.put(int32_t(v.channels));
  for (int i = 0; i < 3; ++i) w.put(v.domain_min[i]);
  for (int i = 0; i < 3; ++i) w.put(v.domain_max[i]);
  // Second-order deltas of the float bit patterns along x, then byte planes: the fields are
  // smooth, so most high bytes become zero and zstd shrinks them (lossless).
  std::vector<uint32_t> bits(v.data.size());
  std::memcpy(bits.data(), v.data.data(), bits.size() * 4);
  delta2_encode_rows(bits.data(), size_t(v.dims.x), bits.size() / (size_t(v.dims.x) * v.channels), v.channels);
  std::vector<uint8_t> shuffled(bits.size() * 4);
  shuffle_bytes(reinterpret_cast<const uint8_t*>(bits.data()), bits.size(), 4, shuffled.data());
  w.put_bytes(shuffled.data(), shuffled.size());
}

Status read_volume(ByteReader& r, CalibrationVolume& v, int expect_channels, const std::string& what) {
  int32_t d[3], c;
  for (int32_t& x : d) r.get(x);
  r.get(c);
  for (int i = 0; i < 3; ++i) r.get(v.domain_min[i]);
  for (int i = 0; i < 3; ++i) r.get(v.domain_max[i]);
  if (r.failed()) return Status::error(what + ": truncated header");
  if (c != expect_channels) return Status::error(what + ": wrong channel count " + std::to_string(c));
  for (int i = 0; i < 3; ++i) {
    if (d[i] < 2 || d[i] > 4096) return Status::error(what + ": bad grid size");
    if (!std::isfinite(v.domain_min[i]) || !std::isfinite(v.domain_max[i]) ||
        !(v.domain_min[i] < v.domain_max[i]))
      return Status::error(what + ": bad domain");
  }
  size_t count = size_t(d[0]) * d[1] * d[2] * c;
  if (count * 4 > r.remaining()) return Status::error(what + ": truncated data");
  v.dims = {d[0], d[1], d[2]};
  v.channels = c;
  v.data.resize(count);
  const uint8_t* src = r.skip(count * 4);
  std::vector<uint32_t> bits(count);
  unshuffle_bytes(src, count, 4, reinterpret_cast<uint8_t*>(bits.data()));
  delta2_decode_rows(bits.data(), size_t(d[0]), count / (size_t(d[0]) * c), c);
  std::memcpy(v.data.data(), bits.data(), count * 4);
  for (float x : v.data)
    if (!std::isfinite(x)) return Status::error(what + ": non-finite value");
  return Status::ok_status();
}

}  // namespace

CalibrationSet build_calibration(const SensorRig& rig, const CalibrationResolution& res) {
  CalibrationSet set;
  set.resolution = res;
  set.volume = rig.volume;
  set.sensors.resize(rig.sensors.size());
  const glm::vec3 vsize = rig.volume.size();
  const glm::ivec3 vdims = glm::max(glm::ivec3(2), glm::ivec3(glm::ceil(vsize / res.volume_cell_m)) + 1);
  for (size_t s = 0; s < rig.sensors.size(); ++s) {
    const SensorModel& sm = rig.sensors[s];
    SensorCalibration& cal = set.sensors[s];
    const glm::mat4 v_from_d = sm.volume_from_depth;
    const glm::mat4 d_from_v = sm.depth_from_volume();
    const glm::mat4 c_from_d = sm.color_from_depth;
    const glm::mat4 c_from_v = sm.color_from_volume();
    const glm::vec2 zr = volume_depth_range(sm, rig.volume);
    const int step = std::max(1, res.depth_pixel_step);
    glm::ivec3 ddims(int(std::ceil(float(sm.depth.width) / step)) + 1,
                     int(std::ceil(float(sm.depth.height) / step)) + 1, std::max(2, res.depth_nodes));
    glm::vec3 dlo(-0.5f, -0.5f, zr.x), dhi(sm.depth.width - 0.5f, sm.depth.height - 0.5f, zr.y);

    cal.d_to_tsdf.allocate(ddims, dlo, dhi, 3);
    fill_volume(cal.d_to_tsdf, [&](glm::vec3 q, float* out) {
      glm::vec3 p = transform_point(v_from_d, unproject_pixel(sm.depth, glm::vec2(q), q.z));
      out[0] = p.x, out[1] = p.y, out[2] = p.z;
    });
    cal.d_to_c.allocate(ddims, dlo, dhi, 3);
    fill_volume(cal.d_to_c, [&](glm::vec3 q, float* out) {
      glm::vec3 pc = transform_point(c_from_d, unproject_pixel(sm.depth, glm::vec2(q), q.z));
      glm::vec3 h = homogeneous_pixel(sm.color, pc);
      out[0] = h.x, out[1] = h.y, out[2] = h.z;
    });
    cal.tsdf_to_d.allocate(vdims, rig.volume.min, rig.volume.max, 3);
    fill_volume(cal.tsdf_to_d, [&](glm::vec3 p, float* out) {
      glm::vec3 h = homogeneous_pixel(sm.depth, transform_point(d_from_v, p));
      out[0] = h.x, out[1] = h.y, out[2] = h.z;
    });
    cal.tsdf_to_c.allocate(vdims, rig.volume.min, rig.volume.max, 3);
    fill_volume(cal.tsdf_to_c, [&](glm::vec3 p, float* out) {
      glm::vec3 h = homogeneous_pixel(sm.color, transform_point(c_from_v, p));
      out[0] = h.x, out[1] = h.y, out[2] = h.z;
    });
  }
  return set;
}

CalibrationSet client_calibration(const CalibrationSet& full) {
  CalibrationSet c;
  c.resolution = full.resolution;
  c.volume = full.volume;
  for (const SensorCalibration& s : full.sensors) {
    SensorCalibration r;
    r.tsdf_to_c = s.tsdf_to_c;
    r.d_to_tsdf.allocate({2, 2, 2}, s.d_to_tsdf.domain_min, s.d_to_tsdf.domain_max, 3);
    r.d_to_c.allocate({2, 2, 2}, s.d_to_c.domain_min, s.d_to_c.domain_max, 3);
    r.tsdf_to_d.allocate({2, 2, 2}, s.tsdf_to_d.domain_min, s.tsdf_to_d.domain_max, 3);
    c.sensors.push_back(std::move(r));
  }
  return c;
}

Bytes serialize_calibration(const CalibrationSet& set, int zstd_level) {
  ByteWriter payload;
  payload.put(uint32_t(set.sensors.size()));
  payload.put(set.resolution.volume_cell_m);
  payload.put(int32_t(set.resolution.depth_pixel_step));
  payload.put(int32_t(set.resolution.depth_nodes));
  for (int i = 0; i < 3; ++i) payload.put(set.volume.min[i]);
  for (int i = 0; i < 3; ++i) payload.put(set.volume.max[i]);
  for (const SensorCalibration& c : set.sensors) {
    write_volume(payload, c.d_to_tsdf);
    write_volume(payload, c.d_to_c);
    write_volume(payload, c.tsdf_to_d);
    write_volume(payload, c.tsdf_to_c);
  }
  Bytes z = zstd_compress(payload.bytes().data(), payload.bytes().size(), zstd_level);
  ByteWriter file;
  file.put(kMagic);
  file.put(kVersion);
  file.put(uint64_t(payload.bytes().size()));
  file.put_bytes(z.data(), z.size());
  return std::move(file.bytes());
}

Result<CalibrationSet> parse_calibration(const uint8_t* data, size_t size) {
  ByteReader header(data, size);
  uint32_t magic = 0, version = 0;
  uint64_t raw_size = 0;
  header.get(magic);
  header.get(version);
  header.get(raw_size);
  if (header.failed() || magic != kMagic) return Status::error("not a calibration volume file");
  if (version != kVersion) return Status::error("unsupported calibration file version " + std::to_string(version));
  auto raw = zstd_decompress(data + 16, size - 16, raw_size, size_t(1) << 32);
  if (!raw) return raw.status();
  ByteReader r(raw->data(), raw->size());
  CalibrationSet set;
  uint32_t n = 0;
  int32_t step = 0, nodes = 0;
  r.get(n);
  r.get(set.resolution.volume_cell_m);
  r.get(step);
  r.get(nodes);
  for (int i = 0; i < 3; ++i) r.get(set.volume.min[i]);
  for (int i = 0; i < 3; ++i) r.get(set.volume.max[i]);
  if (r.failed()) return Status::error("calibration file: truncated header");
  if (n == 0 || n > 64) return Status::error("calibration file: bad sensor count " + std::to_string(n));
  set.resolution.depth_pixel_step = step;
  set.resolution.depth_nodes = nodes;
  set.sensors.resize(n);
  for (uint32_t s = 0; s < n; ++s) {
    std::string what = "calibration file: sensor " + std::to_string(s);
    SensorCalibration& c = set.sensors[s];
    TP_RETURN_IF_ERROR(read_volume(r, c.d_to_tsdf, 3, what + " C_d->tsdf"));
    TP_RETURN_IF_ERROR(read_volume(r, c.d_to_c, 3, what + " C_d->c"));
    TP_RETURN_IF_ERROR(read_volume(r, c.tsdf_to_d, 3, what + " C_tsdf->d"));
    TP_RETURN_IF_ERROR(read_volume(r, c.tsdf_to_c, 3, what + " C_tsdf->c"));
  }
  if (r.remaining() != 0) return Status::error("calibration file: trailing bytes");
  return set;
}

namespace {
void add_sample(VolumeAccuracy& a, double px, double mm) {
  a.max_px = std::max(a.max_px, px);
  a.max_mm = std::max(a.max_mm, mm);
  a.mean_px += px;
  a.mean_mm += mm;
  ++a.samples;
}
void finish(VolumeAccuracy& a) {
  if (a.samples) a.mean_px /= a.samples, a.mean_mm /= a.samples;
}
}  // namespace

std::vector<SensorAccuracy> measure_calibration_accuracy(const SensorRig& rig, const CalibrationSet& set,
                                                          int samples, uint32_t seed) {
  std::vector<SensorAccuracy> out(rig.sensors.size());
  for (size_t s = 0; s < rig.sensors.size() && s < set.sensors.size(); ++s) {
    const SensorModel& sm = rig.sensors[s];
    const SensorCalibration& cal = set.sensors[s];
    SensorAccuracy& acc = out[s];
    std::mt19937 rng(seed + uint32_t(s));
    const Box3& v = rig.volume;
    std::uniform_real_distribution<float> ux(v.min.x, v.max.x), uy(v.min.y, v.max.y), uz(v.min.z, v.max.z);
    for (int i = 0; i < samples; ++i) {
      glm::vec3 p(ux(rng), uy(rng), uz(rng));
      glm::vec3 pd = transform_point(sm.depth_from_volume(), p), pc = transform_point(sm.color_from_volume(), p);
      if (pd.z < sm.min_depth_m || pd.z > sm.max_depth_m) continue;
      glm::vec2 d = project_point(sm.depth, pd), c = project_point(sm.color, pc);
      if (in_image(sm.depth, d)) {
        glm::vec3 l = lookup_volume_to_pixel(cal.tsdf_to_d.view(), p);
        add_sample(acc.tsdf_to_d, glm::length(glm::vec2(l) - d), std::abs(l.z - pd.z) * 1e3);
      }
      if (in_image(sm.color, c)) {
        glm::vec3 l = lookup_volume_to_pixel(cal.tsdf_to_c.view(), p);
        add_sample(acc.tsdf_to_c, glm::length(glm::vec2(l) - c), std::abs(l.z - pc.z) * 1e3);
      }
    }
    const glm::vec3 lo = cal.d_to_tsdf.domain_min, hi = cal.d_to_tsdf.domain_max;
    std::uniform_real_distribution<float> du(lo.x, hi.x), dv(lo.y, hi.y), dz(lo.z, hi.z);
    for (int i = 0; i < samples; ++i) {
      glm::vec2 px(du(rng), dv(rng));
      float z = dz(rng);
      glm::vec3 pd = unproject_pixel(sm.depth, px, z);
      glm::vec3 p = transform_point(sm.volume_from_depth, pd);
      if (!rig.volume.contains(p)) continue;
      glm::vec3 lp = lookup_depth_to_volume(cal.d_to_tsdf.view(), px, z);
      add_sample(acc.d_to_tsdf, 0.0, glm::length(lp - p) * 1e3);
      glm::vec3 pc = transform_point(sm.color_from_depth, pd);
      glm::vec2 c = project_point(sm.color, pc);
      if (in_image(sm.color, c)) {
        glm::vec3 l = lookup_depth_to_color(cal.d_to_c.view(), px, z);
        add_sample(acc.d_to_c, glm::length(glm::vec2(l) - c), std::abs(l.z - pc.z) * 1e3);
      }
      glm::vec3 back = lookup_volume_to_pixel(cal.tsdf_to_d.view(), lp);
      add_sample(acc.inverse, glm::length(glm::vec2(back) - px), std::abs(back.z - z) * 1e3);
    }
    for (VolumeAccuracy* a : {&acc.d_to_tsdf, &acc.d_to_c, &acc.tsdf_to_d, &acc.tsdf_to_c, &acc.inverse}) finish(*a);
  }
  return out;
}

Status save_calibration(const std::string& path, const CalibrationSet& set) {
  return write_file(path, serialize_calibration(set));
}

Result<CalibrationSet> load_calibration(const std::string& path) {
  auto bytes = read_file(path);
  if (!bytes) return bytes.status();
  auto set = parse_calibration(bytes->data(), bytes->size());
  if (!set) return set.status().with_context(path);
  return set;
}

NodeRange volume_nodes(const VolumeView& v, const Box3& box) {
  NodeRange r;
  if (!v.data || v.nx < 2 || v.ny < 2 || v.nz < 2) return r;
  // The cells as trilinear_cell finds them (clamped, NaN to the first), and their far nodes.
  const glm::ivec3 n(v.nx, v.ny, v.nz);
  for (int k = 0; k < 3; ++k) {
    const float m = float(n[k] - 1);
    r.lo[k] = std::min(int(clamp_from_zero((box.min[k] - v.origin[k]) * v.inv_step[k], m)), n[k] - 2);
    r.hi[k] = std::min(int(clamp_from_zero((box.max[k] - v.origin[k]) * v.inv_step[k], m)), n[k] - 2) + 1;
  }
  return r;
}

void prefetch_volume_box(const VolumeView& v, const Box3& box) {
  if (v.channels != 3) return;
  const NodeRange r = volume_nodes(v, box);
  constexpr int kFloatsPerLine = 64 / int(sizeof(float));
  const int row_floats = (r.hi.x - r.lo.x + 1) * 3;
  for (int z = r.lo.z; z <= r.hi.z; ++z)
    for (int y = r.lo.y; y <= r.hi.y; ++y) {
      const float* row = v.data + ((size_t(z) * size_t(v.ny) + size_t(y)) * size_t(v.nx) + size_t(r.lo.x)) * 3;
      for (int k = 0; k < row_floats; k += kFloatsPerLine) __builtin_prefetch(row + k);
      __builtin_prefetch(row + row_floats - 1);
    }
}

namespace {

// Two 3-channel nodes side by side along x and two more floats: what sample_points reads per
// row of a cell, in one load.
typedef float Pair8 __attribute__((vector_size(32)));

}  // namespace

// In chunks: each point's cell and place in it for a chunk at once (vectorized across the
// points), then per point its cell's four rows of two nodes as four 8-float loads, lerped along
// x (the second node's channels shuffled onto the first's), y and z as vectors of 8 lanes, the
// three channels in lanes 0-2. The lerps are sample_trilinear's, in its order, so the values
// are those of one lookup at a time (with fused multiply-adds where the clone has them).
// (Gathering the 24 corner values across 16 points took 7.1 ns a point, this 5.5.)
TP_CLONES void sample_points(const VolumeView& v, const glm::vec3* p, int n, float* out0, float* out1, float* out2) {
  const float* data = v.data;
  const float ox = v.origin.x, oy = v.origin.y, oz = v.origin.z, ix = v.inv_step.x, iy = v.inv_step.y, iz = v.inv_step.z;
  const float mx = float(v.nx - 1), my = float(v.ny - 1), mz = float(v.nz - 1);
  const float cx = float(v.nx - 2), cy = float(v.ny - 2), cz = float(v.nz - 2);
  const int nx = v.nx, ny = v.ny, sy = v.nx * 3, sz = v.nx * v.ny * 3;
  // (the last cell's last row ends at the array's end: its 8-float load reads 2 past it)
  const int64_t last_full = int64_t(v.nx) * v.ny * v.nz * 3 - 8;
  constexpr int kChunk = 256;
  int32_t base[kChunk];
  float fx[kChunk], fy[kChunk], fz[kChunk];
  const float* pf = reinterpret_cast<const float*>(p);  // (p may be null when n is 0)
  for (int c0 = 0; c0 < n; c0 += kChunk) {
    const int m = std::min(kChunk, n - c0);
    const float* q = pf + 3 * size_t(c0);
#pragma omp simd
    for (int i = 0; i < m; ++i) {
      // As trilinear_cell: clamped into the domain (NaN to 0), the last cell for the far faces.
      const float gx = clamp_from_zero((q[3 * i] - ox) * ix, mx);
      const float gy = clamp_from_zero((q[3 * i + 1] - oy) * iy, my);
      const float gz = clamp_from_zero((q[3 * i + 2] - oz) * iz, mz);
      const float tx = std::min(std::trunc(gx), cx), ty = std::min(std::trunc(gy), cy), tz = std::min(std::trunc(gz), cz);
      fx[i] = gx - tx, fy[i] = gy - ty, fz[i] = gz - tz;
      base[i] = (int(tz) * ny + int(ty)) * nx * 3 + int(tx) * 3;
    }
    for (int i = 0; i < m; ++i) {
      const float* b = data + base[i];
      Pair8 r00, r10, r01, r11;
      std::memcpy(&r00, b, sizeof r00);
      std::memcpy(&r10, b + sy, sizeof r10);
      std::memcpy(&r01, b + sz, sizeof r01);
      if (base[i] + sz + sy <= last_full) {
        std::memcpy(&r11, b + sz + sy, sizeof r11);
      } else {
        float tail[8] = {0.f, 0.f, 0.f, 0.f, 0.f, 0.f, 0.f, 0.f};
        std::memcpy(tail, b + sz + sy, 6 * sizeof(float));
        std::memcpy(&r11, tail, sizeof r11);
      }
      const float ax = fx[i], ay = fy[i], az = fz[i];
      const Pair8 c00 = r00 + (__builtin_shufflevector(r00, r00, 3, 4, 5, 3, 4, 5, 3, 4) - r00) * ax;
      const Pair8 c10 = r10 + (__builtin_shufflevector(r10, r10, 3, 4, 5, 3, 4, 5, 3, 4) - r10) * ax;
      const Pair8 c01 = r01 + (__builtin_shufflevector(r01, r01, 3, 4, 5, 3, 4, 5, 3, 4) - r01) * ax;
      const Pair8 c11 = r11 + (__builtin_shufflevector(r11, r11, 3, 4, 5, 3, 4, 5, 3, 4) - r11) * ax;
      const Pair8 y0 = c00 + (c10 - c00) * ay, y1 = c01 + (c11 - c01) * ay;
      const Pair8 r = y0 + (y1 - y0) * az;
      out0[c0 + i] = r[0], out1[c0 + i] = r[1], out2[c0 + i] = r[2];
    }
  }
}

}  // namespace tp
