#include "tp/recon/reconstructor.h"

#include <algorithm>
#include <chrono>
#include <cmath>

#include "tp/recon/mc_table.h"

namespace tp {

namespace {

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t) { return std::chrono::duration<double, std::milli>(Clock::now() - t).count(); }

constexpr int kBlock = kBrickSide + 1;  // a brick plus one halo layer on the +x, +y, +z sides
inline int block_index(int x, int y, int z) { return (z * kBlock + y) * kBlock + x; }
inline int voxel_index(int x, int y, int z) { return (z * kBrickSide + y) * kBrickSide + x; }

Status check_placement(const glm::mat4& m) {
  for (int c = 0; c < 4; ++c)
    for (int r = 0; r < 4; ++r)
      if (!std::isfinite(m[c][r])) return Status::error("scene_from_volume has a non-finite value");
  if (std::abs(m[0][3]) > 1e-6f || std::abs(m[1][3]) > 1e-6f || std::abs(m[2][3]) > 1e-6f || std::abs(m[3][3] - 1.f) > 1e-6f)
    return Status::error("scene_from_volume must be affine (last row 0 0 0 1)");
  if (std::abs(glm::determinant(glm::mat3(m))) < 1e-9f) return Status::error("scene_from_volume is singular");
  return Status::ok_status();
}

}  // namespace

Reconstructor::Reconstructor(SensorRig rig, std::shared_ptr<const CalibrationSet> calibration, ReconstructionParams params,
                             ThreadPool* pool)
    : rig_(std::move(rig)), cal_(std::move(calibration)), params_(params), pool_(pool) {
  maps_.resize(rig_.sensors.size());
  counts_.resize(rig_.sensors.size());
  rays_.resize(rig_.sensors.size());
}

template <class F>
void Reconstructor::for_each(int64_t n, F&& f) {
  if (pool_ && n > 1) {
    pool_->parallel_for_chunks(n, 1, [&](int64_t b, int64_t e) {
      for (int64_t i = b; i < e; ++i) f(i);
    });
  } else {
    for (int64_t i = 0; i < n; ++i) f(i);
  }
}

float Reconstructor::voxel_value(glm::ivec3 g) const {
  if (g.x < 0 || g.y < 0 || g.z < 0) return kUnintegrated;
  const glm::ivec3 b = g / kBrickSide, v = g % kBrickSide;
  if (!grid_.contains(b)) return kUnintegrated;
  const int slot = slot_of_[size_t(grid_.index(b))];
  if (slot < 0) return kUnintegrated;
  return tsdf_[size_t(slot) * kBrickVoxels + size_t(voxel_index(v.x, v.y, v.z))];
}

namespace {

constexpr int kLattice = 3;  // lattice nodes per brick axis (half-brick spacing)
using Lattice = glm::vec3[kLattice][kLattice][kLattice];

// The voxels of one brick for the given sensors: each row of 10 voxels takes its homogeneous
// projections from the brick's lattice (linear along x inside each half brick). Compiled for
// AVX-512, AVX2 and baseline x86-64, picked at run time, so the row loops vectorize where the
// CPU allows and the binary still runs everywhere.
#if defined(__x86_64__) && !defined(__SANITIZE_ADDRESS__)
__attribute__((target_clones("avx512f", "avx2", "default")))
#endif
void integrate_voxels(const SensorDepthView* const* views, const Lattice* lattices, int n, float limit, int first_z, float* out) {
  constexpr int kHalf = kBrickSide / 2;
  for (int z = 0; z < first_z; ++z)  // below the floor clip: never integrated (the floor is no avatar)
    for (int i = 0; i < kBrickSide * kBrickSide; ++i) out[z * kBrickSide * kBrickSide + i] = kUnintegrated;
  for (int z = first_z; z < kBrickSide; ++z) {
    const int kz = z < kHalf ? 0 : 1;
    const float tz = (float(z) + 0.5f - float(kz * kHalf)) / float(kHalf);
    for (int y = 0; y < kBrickSide; ++y) {
      const int ky = y < kHalf ? 0 : 1;
      const float ty = (float(y) + 0.5f - float(ky * kHalf)) / float(kHalf);
      // Accumulators as separate arrays, one lane per voxel of the row. (GCC 12 does not
      // vectorize this loop yet, even in the AVX clones: padding to 16 lanes only cost time.)
      constexpr int kLanes = kBrickSide;
      alignas(64) float wsum[kLanes] = {}, sdsum[kLanes] = {}, fr[kLanes] = {}, be[kLanes] = {}, un[kLanes] = {};
      alignas(64) float hx[kLanes] = {}, hy[kLanes] = {}, hz[kLanes] = {};
      for (int s = 0; s < n; ++s) {
        const Lattice& L = lattices[s];
        glm::vec3 node[3];
        for (int i = 0; i < 3; ++i) {
          const glm::vec3 a = glm::mix(L[kz][ky][i], L[kz][ky + 1][i], ty);
          const glm::vec3 b = glm::mix(L[kz + 1][ky][i], L[kz + 1][ky + 1][i], ty);
          node[i] = glm::mix(a, b, tz);
        }
        for (int seg = 0; seg < 2; ++seg) {
          const glm::vec3 step = (node[seg + 1] - node[seg]) * (1.f / kHalf);
          glm::vec3 h = node[seg] + 0.5f * step;
          for (int x = seg * kHalf; x < (seg + 1) * kHalf; ++x, h += step) hx[x] = h.x, hy[x] = h.y, hz[x] = h.z;
        }
        const SensorDepthView sv = *views[s];  // a local copy: no aliasing with the accumulators
#pragma omp simd
        for (int x = 0; x < kLanes; ++x) accumulate_sensor(sv, hx[x], hy[x], hz[x], limit, wsum[x], sdsum[x], fr[x], be[x], un[x]);
      }
      float* row = out + (z * kBrickSide + y) * kBrickSide;
      for (int x = 0; x < kBrickSide; ++x) row[x] = finish_voxel({wsum[x], sdsum[x], fr[x], be[x], un[x]}, limit);
    }
  }
}

}  // namespace

void Reconstructor::integrate_brick(int slot) {
  const glm::ivec3 bc = grid_.coord(brick_of_slot_[size_t(slot)]);
  const glm::vec3 lo = grid_.brick_min(bc);
  const float side = grid_.brick_side();
  // Each sensor's homogeneous projection C_tsdf->d at a 3 x 3 x 3 lattice over the brick; only
  // sensors whose image the brick reaches take part.
  Lattice lattice[64];
  const SensorDepthView* views[64];
  int n = 0;
  for (size_t s = 0; s < depth_views_.size(); ++s) {
    const SensorDepthView& sv = depth_views_[s];
    const CameraIntrinsics& cam = rig_.sensors[s].depth;
    bool reach = false;
    for (int k = 0; k < kLattice; ++k)
      for (int j = 0; j < kLattice; ++j)
        for (int i = 0; i < kLattice; ++i) {
          float h[3];
          sample_trilinear(sv.tsdf_to_d, lo + glm::vec3(i, j, k) * (0.5f * side), h);
          lattice[n][k][j][i] = glm::vec3(h[0], h[1], h[2]);
          if (h[2] > 1e-4f) {
            const float u = h[0] / h[2], v = h[1] / h[2], m = 8.f;
            reach |= u > -m && v > -m && u < cam.width + m && v < cam.height + m;
          }
        }
    // Only sensors whose own points touched this brick (counted with the truncation margin
    // across faces) take part: elsewhere a sensor sees the brick only as free space or from
    // behind another surface, which the sensors that measured the surface here decide as well.
    const bool touched = counts_[s][size_t(grid_.index(bc))] > 0;
    if (reach && touched) views[n++] = &sv;
  }
  // Voxel layers whose centres lie below the floor clip stay unintegrated, like the foreground.
  const float floor_z = rig_.volume.min.z + params_.image.floor_clip_m;
  const int first_z = std::clamp(int(std::ceil((floor_z - lo.z) / grid_.voxel - 0.5f)), 0, kBrickSide);
  integrate_voxels(views, lattice, n, params_.truncation_m, first_z, tsdf_.data() + size_t(slot) * kBrickVoxels);
}

void Reconstructor::load_block(int slot, float* block) const {
  const glm::ivec3 bc = grid_.coord(brick_of_slot_[size_t(slot)]);
  const float* own = tsdf_.data() + size_t(slot) * kBrickVoxels;
  for (int z = 0; z < kBlock; ++z)
    for (int y = 0; y < kBlock; ++y)
      for (int x = 0; x < kBlock; ++x) {
        float v;
        if (x < kBrickSide && y < kBrickSide && z < kBrickSide) {
          v = own[voxel_index(x, y, z)];
        } else {
          const glm::ivec3 nb = bc + glm::ivec3(x / kBrickSide, y / kBrickSide, z / kBrickSide);
          const int ns = grid_.contains(nb) ? slot_of_[size_t(grid_.index(nb))] : -1;
          v = ns < 0 ? kUnintegrated
                     : tsdf_[size_t(ns) * kBrickVoxels + size_t(voxel_index(x % kBrickSide, y % kBrickSide, z % kBrickSide))];
        }
        block[block_index(x, y, z)] = v;
      }
}

void Reconstructor::brick_vertices(int slot, const std::vector<glm::vec3>&) {
  // The brick with its halo, kept for the triangle pass.
  float* block = blocks_.data() + size_t(slot) * kBlock * kBlock * kBlock;
  load_block(slot, block);
  const glm::ivec3 bc = grid_.coord(brick_of_slot_[size_t(slot)]);
  SlotOutput& so = slot_out_[size_t(slot)];
  so.vertices.clear();
  int32_t* edges = edge_vertex_.data() + size_t(slot) * kBrickVoxels * 3;
  const int step[3] = {1, kBlock, kBlock * kBlock};
  for (int z = 0; z < kBrickSide; ++z)
    for (int y = 0; y < kBrickSide; ++y)
      for (int x = 0; x < kBrickSide; ++x) {
        const int bi = block_index(x, y, z);
        const float v0 = block[bi];
        if (!integrated(v0)) continue;
        for (int a = 0; a < 3; ++a) {
          const float v1 = block[bi + step[a]];
          if (!integrated(v1) || ((v0 < 0.f) == (v1 < 0.f))) continue;
          glm::ivec3 o(x, y, z), o1 = o;
          o1[a] += 1;
          const glm::vec3 p = edge_crossing(grid_.voxel_center(bc, o), grid_.voxel_center(bc, o1), v0, v1);
          edges[voxel_index(x, y, z) * 3 + a] = int32_t(so.vertices.size());
          so.vertices.push_back(p);
        }
      }
}

void Reconstructor::brick_triangles(int slot, const std::vector<glm::vec3>& eyes, bool backface) {
  const float* block = blocks_.data() + size_t(slot) * kBlock * kBlock * kBlock;  // from brick_vertices
  const McTable& table = mc_table();
  const glm::ivec3 bc = grid_.coord(brick_of_slot_[size_t(slot)]);
  SlotOutput& so = slot_out_[size_t(slot)];
  so.triangles.clear();
  so.backfacing = 0;
  so.artificial = 0;
  for (int z = 0; z < kBrickSide; ++z)
    for (int y = 0; y < kBrickSide; ++y)
      for (int x = 0; x < kBrickSide; ++x) {
        int mask = 0;
        bool unintegrated = false;
        for (int c = 0; c < 8; ++c) {
          const float v = block[block_index(x + (c & 1), y + ((c >> 1) & 1), z + ((c >> 2) & 1))];
          unintegrated |= !integrated(v);
          mask |= (v < 0.f) << c;
        }
        if (mask == 0 || mask == 255) continue;
        const int ntri = table.triangle_count[mask];
        if (unintegrated) {
          // A crossing towards "minus infinity": the artificial surface of Fig. 8, skipped.
          so.artificial += ntri > 0;
          continue;
        }
        for (int t = 0; t < ntri; ++t) {
          uint32_t id[3];
          glm::vec3 pos[3];
          for (int k = 0; k < 3; ++k) {
            const int e = table.edges[mask][t * 3 + k];
            const int c0 = mc_edge_corner(e, 0);
            glm::ivec3 owner(x + (c0 & 1), y + ((c0 >> 1) & 1), z + ((c0 >> 2) & 1));
            int oslot = slot;
            if (owner.x == kBrickSide || owner.y == kBrickSide || owner.z == kBrickSide) {
              const glm::ivec3 nb = bc + owner / kBrickSide;
              oslot = slot_of_[size_t(grid_.index(nb))];
              owner %= kBrickSide;
            }
            const int32_t local = edge_vertex_[(size_t(oslot) * kBrickVoxels + size_t(voxel_index(owner.x, owner.y, owner.z))) * 3 + size_t(e >> 2)];
            id[k] = vertex_offset_[size_t(oslot)] + uint32_t(local);
            pos[k] = slot_out_[size_t(oslot)].vertices[size_t(local)];
          }
          if (backface && !front_faces_any(pos[0], pos[1], pos[2], eyes.data(), int(eyes.size()))) {
            ++so.backfacing;
            continue;
          }
          so.triangles.push_back({id[0], id[1], id[2]});
        }
      }
}

Status Reconstructor::run(const CaptureFrame& frame, const ViewFeedback& feedback, const glm::mat4& scene_from_volume,
                          const std::vector<OccluderBuffer>& occluders, AvatarGeometry& out, FrameStats& stats) {
  const auto t_start = Clock::now();
  stats = FrameStats();
  out.positions.clear();
  out.triangles.clear();
  TP_RETURN_IF_ERROR(validate_frame(frame, rig_));
  TP_RETURN_IF_ERROR(validate_feedback(feedback));
  TP_RETURN_IF_ERROR(check_placement(scene_from_volume));
  if (cal_->sensors.size() != rig_.sensors.size()) return Status::error("calibration does not match the rig");
  for (size_t i = 0; i < occluders.size(); ++i) {
    const OccluderBuffer& o = occluders[i];
    if (o.width < 1 || o.height < 1 || o.width > 8192 || o.height > 8192 || o.depth.size() != size_t(o.width) * o.height)
      return Status::error("occluder " + std::to_string(i) + ": size does not match its depth values");
    for (int k = 0; k < 16; ++k)
      if (!std::isfinite(o.clip_from_scene[k / 4][k % 4])) return Status::error("occluder " + std::to_string(i) + ": non-finite matrix");
  }
  const PipelineSwitches sw = feedback.switches;
  stats.mode = feedback.mode;

  // 1. Level of detail from every eye (eq. 1).
  auto t = Clock::now();
  std::vector<LodView> views;
  std::vector<glm::vec3> eyes;
  for (const EyeView& e : feedback.eyes) {
    const glm::mat4 eye_from_volume = e.view * scene_from_volume;
    LodView v;
    v.clip_from_volume = e.projection * eye_from_volume;
    v.eye_in_volume = glm::vec3(glm::inverse(eye_from_volume)[3]);
    v.viewport_width = e.viewport_width;
    v.viewport_height = e.viewport_height;
    views.push_back(v);
    eyes.push_back(v.eye_in_volume);
  }
  LodParams lp = params_.lod;
  if (feedback.lod_alpha > 0) lp.alpha_geometry = feedback.lod_alpha;
  LodEstimate lod = sw.level_of_detail ? estimate_lod(views, rig_.volume, params_.voxel_m, lp) : LodEstimate{};
  stats.geometry_lod = lod.geometry;
  stats.texture_lod = lod.texture;
  stats.ms.lod = ms_since(t);

  // 2. Bricks of 10^3 voxels of side v / l.
  grid_.origin = rig_.volume.min;
  grid_.voxel = params_.voxel_m / lod.geometry;
  // (the small tolerance keeps 3 m / 10 cm at 30 bricks despite float rounding)
  grid_.dims = glm::max(glm::ivec3(1), glm::ivec3(glm::ceil(rig_.volume.size() / grid_.brick_side() - 1e-4f)));
  const int nb = grid_.count();
  stats.voxel_m = grid_.voxel;
  stats.bricks_total = uint32_t(nb);
  const int scale = std::clamp(int(std::floor(1.f / lod.geometry + 1e-3f)), 1, params_.max_depth_scale);
  stats.depth_scale = scale;

  // 3. Image processing and occupancy.
  t = Clock::now();
  const size_t ns = rig_.sensors.size();
  for_each(int64_t(ns), [&](int64_t s) {
    auto& per_scale = rays_[size_t(s)];
    if (per_scale.size() <= size_t(scale)) per_scale.resize(size_t(params_.max_depth_scale) + 1);
    PixelRays& rays = per_scale[size_t(scale)];
    const SensorModel& sm = rig_.sensors[size_t(s)];
    if (rays.scale != scale)
      build_pixel_rays(cal_->sensors[size_t(s)], sm.depth.width, sm.depth.height, scale, rig_.volume,
                       params_.image.floor_clip_m, rays);
    process_depth(frame.sensors[size_t(s)].depth, sm, rays, params_.image, maps_[size_t(s)]);
  });
  stats.ms.images = ms_since(t);
  t = Clock::now();
  for_each(int64_t(ns), [&](int64_t s) {
    counts_[size_t(s)].assign(size_t(nb), 0);
    count_occupancy(maps_[size_t(s)], grid_, params_.truncation_m, counts_[size_t(s)]);
  });
  occupied_.assign(size_t(nb), 0);
  std::vector<int> occupied_list;
  for (int b = 0; b < nb; ++b) {
    uint32_t c = 0;
    for (size_t s = 0; s < ns; ++s) c += counts_[s][size_t(b)];
    if (c >= params_.occupancy_threshold) {
      occupied_[size_t(b)] = 1;
      occupied_list.push_back(b);
    }
  }
  stats.bricks_occupied = uint32_t(occupied_list.size());
  stats.ms.occupancy = ms_since(t);

  // 4. Culling: visible if any eye has it in its frustum and not behind its occluder buffer.
  t = Clock::now();
  std::vector<OccluderView> occ;
  if (sw.occlusion_culling)
    for (const OccluderBuffer& o : occluders)
      occ.push_back({o.depth.data(), o.width, o.height, o.clip_from_scene * scene_from_volume});
  slot_of_.assign(size_t(nb), -1);
  brick_of_slot_.clear();
  for (int b : occupied_list) {
    const glm::vec3 lo = grid_.brick_min(grid_.coord(b)), hi = lo + glm::vec3(grid_.brick_side());
    bool visible = !sw.frustum_culling && occ.empty();
    for (size_t e = 0; e < views.size() && !visible; ++e) {
      if (sw.frustum_culling && !box_in_frustum(views[e].clip_from_volume, lo, hi)) continue;
      bool hidden = !occ.empty();
      for (const OccluderView& o : occ)
        if (!box_occluded(o, lo, hi)) {
          hidden = false;
          break;
        }
      visible = !hidden;
    }
    if (visible) {
      slot_of_[size_t(b)] = int32_t(brick_of_slot_.size());
      brick_of_slot_.push_back(b);
    }
  }
  const int slots = int(brick_of_slot_.size());
  stats.bricks_visible = uint32_t(slots);
  stats.ms.culling = ms_since(t);

  // 5. TSDF integration of the visible occupied bricks (storage of the finest level reused).
  t = Clock::now();
  if (tsdf_.size() < size_t(slots) * kBrickVoxels) tsdf_.resize(size_t(slots) * kBrickVoxels);
  if (edge_vertex_.size() < size_t(slots) * kBrickVoxels * 3) edge_vertex_.resize(size_t(slots) * kBrickVoxels * 3);
  if (slot_out_.size() < size_t(slots)) slot_out_.resize(size_t(slots));
  if (blocks_.size() < size_t(slots) * kBlock * kBlock * kBlock) blocks_.resize(size_t(slots) * kBlock * kBlock * kBlock);
  depth_views_.resize(ns);
  for (size_t s = 0; s < ns; ++s) {
    const SensorMaps& m = maps_[s];
    const CameraIntrinsics& cam = rig_.sensors[s].depth;
    depth_views_[s] = {cal_->sensors[s].tsdf_to_d.view(), m.depth.data(), m.quality.data(), m.width, m.height,
                       1.f / float(m.scale), float(cam.width) - 0.5f, float(cam.height) - 0.5f};
  }
  for_each(slots, [&](int64_t i) { integrate_brick(int(i)); });
  stats.voxels_integrated = uint64_t(slots) * kBrickVoxels;
  stats.ms.integration = ms_since(t);

  // 6. Front-face extraction: vertices on owned edges, then triangles with shared vertices.
  t = Clock::now();
  for_each(slots, [&](int64_t i) { brick_vertices(int(i), eyes); });
  vertex_offset_.resize(size_t(slots) + 1);
  vertex_offset_[0] = 0;
  for (int i = 0; i < slots; ++i) vertex_offset_[size_t(i) + 1] = vertex_offset_[size_t(i)] + uint32_t(slot_out_[size_t(i)].vertices.size());
  for_each(slots, [&](int64_t i) { brick_triangles(int(i), eyes, sw.backface_culling); });
  // Gather, keeping only referenced vertices.
  const uint32_t total_v = vertex_offset_[size_t(slots)];
  std::vector<uint32_t> remap(total_v, UINT32_MAX);
  size_t total_t = 0;
  for (int i = 0; i < slots; ++i) {
    total_t += slot_out_[size_t(i)].triangles.size();
    stats.backfacing_removed += slot_out_[size_t(i)].backfacing;
    stats.artificial_cubes_skipped += slot_out_[size_t(i)].artificial;
  }
  out.triangles.reserve(total_t);
  for (int i = 0; i < slots; ++i)
    for (const glm::uvec3& tri : slot_out_[size_t(i)].triangles) {
      glm::uvec3 r;
      for (int k = 0; k < 3; ++k) {
        uint32_t& m = remap[tri[k]];
        if (m == UINT32_MAX) {
          m = uint32_t(out.positions.size());
          // Find the vertex: the slot whose offset range holds it.
          const size_t s = size_t(std::upper_bound(vertex_offset_.begin(), vertex_offset_.end(), tri[k]) - vertex_offset_.begin()) - 1;
          out.positions.push_back(slot_out_[s].vertices[tri[k] - vertex_offset_[s]]);
        }
        r[k] = m;
      }
      out.triangles.push_back(r);
    }
  stats.vertices = uint32_t(out.positions.size());
  stats.triangles = uint32_t(out.triangles.size());
  stats.ms.extraction = ms_since(t);
  out.voxel_m = grid_.voxel;
  out.geometry_lod = lod.geometry;
  out.texture_lod = lod.texture;
  stats.ms.total = ms_since(t_start);
  return Status::ok_status();
}

}  // namespace tp
