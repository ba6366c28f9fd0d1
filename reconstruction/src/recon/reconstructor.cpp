#include "tp/recon/reconstructor.h"

#include <atomic>

#include <algorithm>
#include <bit>
#include <chrono>
#include <cmath>
#include <cstring>
#include <type_traits>
#include <utility>

#include "tp/core/timing.h"
#include "tp/core/vectorize.h"

#if defined(TP_HAVE_X86_KERNELS)
#include <immintrin.h>
#endif
#include "tp/recon/mc_table.h"

namespace tp {

namespace {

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

std::shared_ptr<const CaptureStage> CaptureStageCache::get(const CaptureKey& key, const std::function<void(CaptureStage&)>& make,
                                                           bool& made) {
  std::unique_lock<std::mutex> lock(m_);
  for (;;) {
    auto it = std::find_if(entries_.begin(), entries_.end(), [&](const Entry& e) { return e.key == key; });
    if (it == entries_.end()) break;
    if (it->ready) {
      it->last_use = ++clock_;
      made = false;
      return it->stage;
    }
    cv_.wait(lock);  // another pipeline is making it
  }
  // A new entry, on the buffers of the least recently used ready stage no pipeline holds (once
  // `keep` are there), else on new ones.
  std::shared_ptr<CaptureStage> stage;
  if (!spare_.empty()) {
    stage = std::move(spare_.back());
    spare_.pop_back();
  } else if (entries_.size() >= keep_) {
    size_t victim = entries_.size();
    for (size_t i = 0; i < entries_.size(); ++i)
      if (entries_[i].ready && entries_[i].stage.use_count() == 1 && (victim == entries_.size() || entries_[i].last_use < entries_[victim].last_use))
        victim = i;
    if (victim < entries_.size()) {
      stage = std::move(entries_[victim].stage);
      entries_.erase(entries_.begin() + ptrdiff_t(victim));
    }
  }
  if (!stage) stage = std::make_shared<CaptureStage>();
  entries_.push_back({key, stage, false, ++clock_});
  lock.unlock();
  make(*stage);
  lock.lock();
  for (Entry& e : entries_)
    if (e.stage == stage) e.ready = true;
  // Past `keep`, stages no pipeline holds leave the cache; their buffers wait for the next
  // capture (a few, as many as pipelines come and go).
  while (entries_.size() > keep_) {
    auto victim = std::find_if(entries_.begin(), entries_.end(), [](const Entry& e) { return e.ready && e.stage.use_count() == 1; });
    if (victim == entries_.end()) break;
    if (spare_.size() < 4) spare_.push_back(std::move(victim->stage));
    entries_.erase(victim);
  }
  cv_.notify_all();
  made = true;
  return stage;
}

Reconstructor::Reconstructor(SensorRig rig, std::shared_ptr<const CalibrationSet> calibration, ReconstructionParams params,
                             ThreadPool* pool, std::shared_ptr<CaptureStageCache> stages)
    : rig_(std::move(rig)), cal_(std::move(calibration)), params_(params), pool_(pool), kernel_(integrate_kernel(isa_)),
      stages_(std::move(stages)) {
  simd_vertices_ = params_.simd_vertices && isa_supported(Isa::kAvx512);
  rays_.resize(rig_.sensors.size());
  occupancy_scratch_.resize(rig_.sensors.size());
  if (!stages_) {
    // Its own stage, the same object from run to run (so are its sensor maps).
    own_stage_ = std::make_shared<CaptureStage>();
    own_stage_->maps.resize(rig_.sensors.size());
    stage_ = own_stage_;
  }
}

const SensorMaps& Reconstructor::sensor_maps(size_t s) const {
  static const SensorMaps kNone;
  return stage_ && s < stage_->maps.size() ? stage_->maps[s] : kNone;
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
  return tsdf_[size_t(slot) * kBrickStride + size_t(brick_voxel_offset(v.x, v.y, v.z))];
}

namespace {

constexpr int kLattice = 3;  // lattice nodes per brick axis: the corners of the 8 octants

// Per row of 10 voxels (y, z) the bit masks extraction works on, from the kernel's lane bit
// sets: row (y, z) of octant o is the 5-bit field at lane octant_lane(0, y % 5, z % 5), so
// every field's place is a constant (K = y % 5 + 5 (z % 5): lane 5 K). Layers below first_z
// (the floor clip: the floor is no avatar) become unintegrated. (With the lane as a run-time
// value the shifts and their branches took two thirds of integrate_slots' own time.)
template <int K>
inline uint32_t lane_field(const uint64_t set[2]) {
  constexpr int lane = kOctantSide * K;
  if constexpr (lane + kOctantSide <= 64) return uint32_t(set[0] >> lane) & ((1u << kOctantSide) - 1);
  else if constexpr (lane >= 64) return uint32_t(set[1] >> (lane - 64)) & ((1u << kOctantSide) - 1);
  else return uint32_t((set[0] >> lane) | (set[1] << (64 - lane))) & ((1u << kOctantSide) - 1);
}

// The 25 rows of octants O and O + 1 (the two halves in x of those rows), and which of them
// hold an unintegrated voxel of an integrated octant (bits of open).
template <int O, int... K>
inline void octant_pair_rows(const OctantBits& bits, uint8_t octants, uint16_t* neg, uint16_t* valid, uint16_t* measured, uint64_t open[2],
                             std::integer_sequence<int, K...>) {
  constexpr int kBase = ((O & 4) ? kOctantSide * kBrickSide : 0) + ((O & 2) ? kOctantSide : 0);
  constexpr int kRow[] = {kBase + (K / kOctantSide) * kBrickSide + K % kOctantSide...};
  const uint32_t in_octants = ((octants >> O) & 1u ? 0x1Fu : 0u) | ((octants >> (O + 1)) & 1u ? 0x3E0u : 0u);
  ((neg[kRow[K]] = uint16_t(lane_field<K>(bits.neg[O]) | lane_field<K>(bits.neg[O + 1]) << kOctantSide)), ...);
  ((measured[kRow[K]] = uint16_t(lane_field<K>(bits.measured[O]) | lane_field<K>(bits.measured[O + 1]) << kOctantSide)), ...);
  (([&] {
     const uint32_t v = lane_field<K>(bits.valid[O]) | lane_field<K>(bits.valid[O + 1]) << kOctantSide;
     valid[kRow[K]] = uint16_t(v);
     open[kRow[K] / 64] |= uint64_t((~v & in_octants) != 0) << (kRow[K] % 64);
   }()),
   ...);
}

// ... and which rows hold an unintegrated voxel of an integrated octant (`open`: bit r of the
// 100 rows), the only ones the fill of unmeasured voxels looks at.
void store_rows(const OctantBits& bits, uint8_t octants, int first_z, float* values, uint16_t* neg, uint16_t* valid, uint16_t* measured,
                uint64_t open[2]) {
  constexpr auto kPairRows = std::make_integer_sequence<int, kOctantSide * kOctantSide>();
  uint64_t rows[2] = {0, 0};
  octant_pair_rows<0>(bits, octants, neg, valid, measured, rows, kPairRows);
  octant_pair_rows<2>(bits, octants, neg, valid, measured, rows, kPairRows);
  octant_pair_rows<4>(bits, octants, neg, valid, measured, rows, kPairRows);
  octant_pair_rows<6>(bits, octants, neg, valid, measured, rows, kPairRows);
  for (int z = 0; z < first_z; ++z)
    for (int y = 0; y < kBrickSide; ++y) {
      const int r = z * kBrickSide + y;
      for (int x = 0; x < kBrickSide; ++x) values[brick_voxel_offset(x, y, z)] = kUnintegrated;
      neg[r] = uint16_t(kRowBits);
      valid[r] = measured[r] = 0;
      rows[r / 64] &= ~(uint64_t(1) << (r % 64));  // (the floor is never filled)
    }
  open[0] = rows[0];
  open[1] = rows[1];
}

}  // namespace

bool Reconstructor::set_isa(Isa isa) {
  IntegrateFn k = integrate_kernel(isa);
  if (!k) return false;
  isa_ = isa;
  kernel_ = k;
  return true;
}

// What the kernel needs for one brick.
struct BrickJob {
  BrickIntegration job;
  OctantProjection proj[kMaxBrickSensors * 8];
  glm::vec3 lo{0.f};
};

namespace {

constexpr int kLatticeNodes = kLattice * kLattice * kLattice;

}  // namespace

// Samples the lattice of every visible brick that has none at this level yet. The pool is
// dropped when the level changes, and when it holds far more bricks than a frame uses.
void Reconstructor::update_lattice_cache(size_t ns) {
  const int nb = grid_.count();
  if (grid_.voxel != lattice_voxel_ || grid_.dims != lattice_dims_ || lattice_of_brick_.size() != size_t(nb) ||
      lattice_pool_.size() > std::max<size_t>(8 * brick_of_slot_.size(), 2048) * ns * kLatticeNodes) {
    lattice_of_brick_.assign(size_t(nb), -1);
    lattice_pool_.clear();
    lattice_reach_.clear();
    lattice_sampled_.clear();
    lattice_voxel_ = grid_.voxel;
    lattice_dims_ = grid_.dims;
  }
  // Only the sensors a brick's integration will ask for (their points touched it) are sampled;
  // the others when a later frame needs them. (Past 32 sensors, all of them at once.)
  lattice_todo_.clear();
  const size_t entry_size = ns * kLatticeNodes;
  const uint32_t all = ns >= 32 ? ~0u : (1u << ns) - 1u;
  for (int32_t b : brick_of_slot_) {
    if (lattice_of_brick_[size_t(b)] < 0) {
      lattice_of_brick_[size_t(b)] = int32_t(lattice_pool_.size() / entry_size);
      lattice_pool_.resize(lattice_pool_.size() + entry_size);
      lattice_reach_.push_back(0);
      lattice_sampled_.push_back(0);
    }
    uint32_t need = ns > 32 ? all : 0u;
    for (size_t s = 0; s < ns && s < 32; ++s) need |= uint32_t(stage_->counts[s][size_t(b)] > 0) << s;
    const uint32_t missing = need & ~lattice_sampled_[size_t(lattice_of_brick_[size_t(b)])];
    if (missing) lattice_todo_.push_back({b, missing});
  }
  const float half = 0.5f * grid_.brick_side();
  for_each(int64_t(lattice_todo_.size()), [&](int64_t i) {
    const int32_t b = lattice_todo_[size_t(i)].brick;
    const uint32_t missing = lattice_todo_[size_t(i)].sensors;
    const size_t e = size_t(lattice_of_brick_[size_t(b)]);
    const glm::vec3 lo = grid_.brick_min(grid_.coord(b));
    glm::vec3* entry = lattice_pool_.data() + e * entry_size;
    uint32_t reach = 0;
    for (size_t s = 0; s < ns; ++s) {
      if (s < 32 && !((missing >> s) & 1u)) continue;
      const CameraIntrinsics& cam = rig_.sensors[s].depth;
      for (int n = 0; n < kLatticeNodes; ++n) {
        float h[3] = {0.f, 0.f, 0.f};
        sample_trilinear(cal_->sensors[s].tsdf_to_d.view(), lo + glm::vec3(n % kLattice, n / kLattice % kLattice, n / (kLattice * kLattice)) * half, h);
        entry[s * kLatticeNodes + size_t(n)] = glm::vec3(h[0], h[1], h[2]);
        // Whether the brick reaches the sensor's image (within 8 px of it).
        if (h[2] > 1e-4f && s < 32) {
          const float u = h[0] / h[2], v = h[1] / h[2], m = 8.f;
          if (u > -m && v > -m && u < cam.width + m && v < cam.height + m) reach |= 1u << s;
        }
      }
    }
    lattice_reach_[e] |= reach;
    lattice_sampled_[e] |= missing;
  });
}

// Each sensor's homogeneous projection C_tsdf->d at the 3 x 3 x 3 corners of the brick's
// octants; only sensors whose image the brick reaches, and whose own points touched it, take
// part: elsewhere a sensor sees the brick only as free space or from behind another surface,
// which the sensors that measured the surface here decide as well.
void Reconstructor::prepare_brick(int slot, BrickJob& bj) const {
  const int b = brick_of_slot_[size_t(slot)];
  bj.lo = grid_.brick_min(grid_.coord(b));
  BrickIntegration& job = bj.job;
  job = BrickIntegration();
  job.limit = params_.truncation_m;
  job.projections = bj.proj;
  job.octants = integrated_octants(b);
  const size_t ns = depth_views_.size();
  const size_t e = size_t(lattice_of_brick_[size_t(b)]);
  const glm::vec3* entry = lattice_pool_.data() + e * ns * kLatticeNodes;
  const uint32_t reach = lattice_reach_[e];
  for (size_t s = 0; s < ns && job.sensors < kMaxBrickSensors; ++s) {
    if (stage_->counts[s][size_t(b)] == 0) continue;
    if (s < 32 && !((reach >> s) & 1u)) continue;  // (past 32 sensors: no reach bit, always tried)
    const SensorDepthView& sv = depth_views_[s];
    const glm::vec3* lattice = entry + s * kLatticeNodes;
    for (int o = 0; o < 8; ++o) {
      if (!((job.octants >> o) & 1u)) continue;  // (not integrated: its projection is never read)
      const int ox = o & 1, oy = (o >> 1) & 1, oz = (o >> 2) & 1;
      glm::vec3 corner[8];
      for (int c = 0; c < 8; ++c)
        corner[c] = lattice[((oz + ((c >> 2) & 1)) * kLattice + oy + ((c >> 1) & 1)) * kLattice + ox + (c & 1)];
      bj.proj[job.sensors * 8 + o] = octant_projection(corner);
    }
    job.views[job.sensors++] = &sv;
  }
}

void Reconstructor::integrate_slots(int64_t begin, int64_t end) {
  BrickJob bj;
  OctantBits bits;
  // Voxel layers whose centres lie below the floor clip stay unintegrated, like the foreground.
  const float floor_z = rig_.volume.min.z + params_.image.floor_clip_m;
  constexpr size_t kRows = kBrickSide * kBrickSide;
  for (int64_t i = begin; i < end; ++i) {
    prepare_brick(int(i), bj);
    float* values = tsdf_.data() + size_t(i) * kBrickStride;
    kernel_(bj.job, values, bits);
    const int first_z = std::clamp(int(std::ceil((floor_z - bj.lo.z) / grid_.voxel - 0.5f)), 0, kBrickSide);
    store_rows(bits, bj.job.octants, first_z, values, neg_.data() + size_t(i) * kRows, valid_.data() + size_t(i) * kRows,
               measured_.data() + size_t(i) * kRows, &open_rows_[size_t(i) * 2]);
  }
}

namespace {
__extension__ typedef unsigned __int128 Rows;  // a brick's 100 rows as bits (GCC and clang)
}  // namespace

// Unmeasured voxels of integrated octants beside measured ones take the mean of those
// (kernels.h: unmeasured_fill), fill_passes times; each pass reads the values before it (its
// fills are applied after it), so the result does not depend on the order. A pass finds its
// voxels by the rows' bits (unintegrated, in an integrated octant, a measured voxel beside
// it); after the first, only in the rows of the last pass's voxels and the rows beside them.
// Voxels below the floor clip stay unintegrated. Returns how many were filled.
uint32_t Reconstructor::fill_unmeasured() {
  constexpr int S = kBrickSide;
  constexpr size_t kRows = size_t(S) * S;
  fills_.clear();
  if (params_.fill_passes <= 0) return 0;
  const int slots = int(brick_of_slot_.size());
  const float limit = params_.truncation_m;
  // Per slot: its neighbours across the six faces (-x, +x, -y, +y, -z, +z) and the voxels of a
  // row in integrated octants, per half in y and z.
  fill_slots_.resize(size_t(slots));
  for (int i = 0; i < slots; ++i) {
    FillSlot& fs = fill_slots_[size_t(i)];
    const int b = brick_of_slot_[size_t(i)];
    const glm::ivec3 bc = grid_.coord(b);
    for (int k = 0; k < 6; ++k) {
      glm::ivec3 c = bc;
      c[k / 2] += k % 2 ? 1 : -1;
      fs.nb[k] = grid_.contains(c) ? slot_of_[size_t(grid_.index(c))] : -1;
    }
    const uint8_t octants = integrated_octants(b);
    for (int h = 0; h < 4; ++h) {
      const int o = 2 * (h & 1) + 4 * (h >> 1);
      fs.octant_row[h] = uint16_t(((octants >> o) & 1u ? 0x1Fu : 0u) | ((octants >> (o + 1)) & 1u ? 0x3E0u : 0u));
    }
    fs.touched = 0;
    fs.filled = 0;
  }
  // The candidates among rows `rows` (bit r) of slot i.
  auto scan = [&](int i, const uint64_t rows_mask[2]) {
    const FillSlot& fs = fill_slots_[size_t(i)];
    const uint16_t* valid = &valid_[size_t(i) * kRows];
    const uint16_t* meas = &measured_[size_t(i) * kRows];
    auto face_row = [&](int k, int r) -> uint32_t { return fs.nb[k] < 0 ? 0u : measured_[size_t(fs.nb[k]) * kRows + size_t(r)]; };
    const uint64_t* open = &open_rows_[size_t(i) * 2];
    for (int h = 0; h < 2; ++h)
      for (uint64_t rows = open[h] & rows_mask[h]; rows; rows &= rows - 1) {
        const int r = h * 64 + __builtin_ctzll(rows), y = r % S, z = r / S;
        uint32_t cand = ~uint32_t(valid[r]) & fs.octant_row[(y >= S / 2) + 2 * (z >= S / 2)];
        if (!cand) continue;
        // The measured voxels beside each of the row's: along x, and in the rows around it.
        const uint32_t m = meas[r];
        const uint32_t left = (m << 1) | ((cand & 1u) ? face_row(0, r) >> (S - 1) : 0u);
        const uint32_t right = (m >> 1) | ((cand & (1u << (S - 1))) ? (face_row(1, r) & 1u) << (S - 1) : 0u);
        const uint32_t below_y = y > 0 ? meas[r - 1] : face_row(2, z * S + S - 1);
        const uint32_t above_y = y < S - 1 ? meas[r + 1] : face_row(3, z * S);
        const uint32_t below_z = z > 0 ? meas[r - S] : face_row(4, (S - 1) * S + y);
        const uint32_t above_z = z < S - 1 ? meas[r + S] : face_row(5, y);
        // Each candidate's measured neighbours as offsets into tsdf_, read once the scan is done:
        // the six rows they lie in (this row, the rows around it, or the row across a face;
        // a missing neighbour's is this row's: never taken, its measured bits are 0), then the
        // column. (Made per neighbour from its coordinates, with their wrap across the faces,
        // the offsets took most of the scan.)
        const uint32_t around[6] = {left, right, below_y, above_y, below_z, above_z};
        auto row_base = [&](int32_t slot, int ry, int rz) {
          return uint32_t(size_t(slot < 0 ? i : slot) * kBrickStride + size_t(brick_voxel_offset(0, ry, rz)));
        };
        auto column = [](int x) { return uint32_t(brick_voxel_offset(x, 0, 0)); };  // (the offset is separable per axis)
        const uint32_t own = row_base(i, y, z);
        const uint32_t xl = row_base(fs.nb[0], y, z) + column(S - 1), xr = row_base(fs.nb[1], y, z);
        const uint32_t rows_yz[4] = {y > 0 ? row_base(i, y - 1, z) : row_base(fs.nb[2], S - 1, z),
                                     y < S - 1 ? row_base(i, y + 1, z) : row_base(fs.nb[3], 0, z),
                                     z > 0 ? row_base(i, y, z - 1) : row_base(fs.nb[4], y, S - 1),
                                     z < S - 1 ? row_base(i, y, z + 1) : row_base(fs.nb[5], y, 0)};
        for (cand &= left | right | below_y | above_y | below_z | above_z; cand; cand &= cand - 1) {
          const int x = __builtin_ctz(cand);
          // (without branches: which neighbours are measured is a coin toss; an unmeasured
          // one's offset is written and then overwritten)
          const size_t first = fill_used_;
          if (fill_offsets_.size() < first + 6) fill_offsets_.resize(std::max<size_t>(2 * fill_offsets_.size(), first + 6));
          uint32_t* out = &fill_offsets_[first];
          const uint32_t cx = column(x);
          const uint32_t offsets[6] = {x > 0 ? own + column(x - 1) : xl, x < S - 1 ? own + column(x + 1) : xr,
                                       rows_yz[0] + cx, rows_yz[1] + cx, rows_yz[2] + cx, rows_yz[3] + cx};
          int count = 0;
          for (int k = 0; k < 6; ++k) {
            out[count] = offsets[k];
            count += int((around[k] >> x) & 1u);
          }
          fill_used_ = first + size_t(count);
          fill_candidates_.push_back({uint32_t(i), uint16_t(r), uint8_t(x), uint8_t(count), uint32_t(first)});
        }
      }
  };
  auto evaluate = [&]() {
    for (const FillCandidate& c : fill_candidates_) {
      float n[6] = {kUnintegrated, kUnintegrated, kUnintegrated, kUnintegrated, kUnintegrated, kUnintegrated};
      for (int k = 0; k < c.count; ++k) n[k] = tsdf_[fill_offsets_[c.first + uint32_t(k)]];
      const float f = unmeasured_fill(n, limit);
      if (integrated(f)) fills_.push_back({c.slot, c.row, uint16_t(c.x), f});
    }
    fill_candidates_.clear();
    fill_used_ = 0;
  };
  fill_candidates_.clear();
  fill_used_ = 0;
  const uint64_t all_rows[2] = {~uint64_t(0), ~uint64_t(0)};
  for (int i = 0; i < slots; ++i) scan(i, all_rows);
  evaluate();
  uint32_t filled = 0;
  for (int pass = 1;; ++pass) {
    for (const VoxelFill& f : fills_) {
      const uint16_t bit = uint16_t(1u << f.x);
      const size_t row = size_t(f.slot) * kRows + f.row;
      tsdf_[size_t(f.slot) * kBrickStride + size_t(brick_voxel_offset(f.x, f.row % S, f.row / S))] = f.value;
      neg_[row] = f.value < 0.f ? uint16_t(neg_[row] | bit) : uint16_t(neg_[row] & ~bit);
      valid_[row] |= bit;
      measured_[row] |= bit;
    }
    filled += uint32_t(fills_.size());
    if (pass >= params_.fill_passes || fills_.empty()) break;
    // The rows the next pass scans: those of the voxels just filled and the rows beside them
    // (a voxel one step from a filled one lies in one of them), in whichever brick holds them.
    // Per brick, the rows of its fills (and of those at x = 0 and 9) as bits, then moved
    // across the rows and faces by shifts (a touch per fill and neighbour cost 70 kcycles a
    // frame).
    fill_filled_.clear();
    for (const VoxelFill& f : fills_) {
      FillSlot& fs = fill_slots_[f.slot];
      if (fs.filled != pass) {
        fs.filled = pass, fill_filled_.push_back(int32_t(f.slot));
        for (int h = 0; h < 2; ++h) fs.filled_rows[h] = fs.filled_x0[h] = fs.filled_x9[h] = 0;
      }
      const uint64_t bit = uint64_t(1) << (f.row % 64);
      const int h = f.row / 64;
      fs.filled_rows[h] |= bit;
      fs.filled_x0[h] |= f.x == 0 ? bit : 0;
      fs.filled_x9[h] |= f.x == S - 1 ? bit : 0;
    }
    auto rows_of = [](const uint64_t r[2]) { return Rows(r[0]) | Rows(r[1]) << 64; };
    // Rows y = 0 and y = 9 (of every z), z = 0 and z = 9; all 100 rows.
    static_assert(S == 10 && kBrickRows == 100, "100 rows in 128 bits");
    constexpr Rows kAll = (Rows(1) << kBrickRows) - 1;
    constexpr Rows kY0 = [] { Rows m = 0; for (int z = 0; z < S; ++z) m |= Rows(1) << (z * S); return m; }();
    constexpr Rows kY9 = kY0 << (S - 1), kZ0 = (Rows(1) << S) - 1, kZ9 = kZ0 << (S * (S - 1));
    fill_todo_.clear();
    auto touch = [&](int32_t slot, Rows rows) {
      if (slot < 0 || !rows) return;
      FillSlot& fs = fill_slots_[size_t(slot)];
      if (fs.touched != pass) fs.touched = pass, fs.rows[0] = fs.rows[1] = 0, fill_todo_.push_back(slot);
      fs.rows[0] |= uint64_t(rows), fs.rows[1] |= uint64_t(rows >> 64);
    };
    for (int32_t slot : fill_filled_) {
      const FillSlot& fs = fill_slots_[size_t(slot)];
      const Rows r = rows_of(fs.filled_rows);
      const int32_t* nb = fs.nb;
      touch(slot, (r | ((r << 1) & ~kY0) | ((r >> 1) & ~kY9) | (r << S) | (r >> S)) & kAll);
      touch(nb[2], (r & kY0) << (S - 1));      // y = 0 -> the -y brick's y = 9
      touch(nb[3], (r & kY9) >> (S - 1));      // y = 9 -> the +y brick's y = 0
      touch(nb[4], (r & kZ0) << (S * (S - 1)));  // z = 0 -> the -z brick's z = 9
      touch(nb[5], (r & kZ9) >> (S * (S - 1)));  // z = 9 -> the +z brick's z = 0
      touch(nb[0], rows_of(fs.filled_x0));
      touch(nb[1], rows_of(fs.filled_x9));
    }
    fills_.clear();
    if (params_.fill_scan_all)
      for (int i = 0; i < slots; ++i) scan(i, all_rows);
    else
      for (int32_t i : fill_todo_) scan(i, fill_slots_[size_t(i)].rows);
    evaluate();
  }
  return filled;
}

// The 2 x 2 x 2 bricks from this one towards +x, +y, +z (k = dx + 2 dy + 4 dz), as slots.
void Reconstructor::neighbour_slots(int slot, int32_t nb[8]) const {
  const glm::ivec3 bc = grid_.coord(brick_of_slot_[size_t(slot)]);
  for (int k = 0; k < 8; ++k) {
    const glm::ivec3 c = bc + glm::ivec3(k & 1, (k >> 1) & 1, (k >> 2) & 1);
    nb[k] = grid_.contains(c) ? slot_of_[size_t(grid_.index(c))] : -1;
  }
}


void Reconstructor::extended_masks(const int32_t nb[8], RowMasks& m) const { extend_row_masks(neg_.data(), valid_.data(), nb, m); }

#if defined(TP_HAVE_X86_KERNELS)
namespace {

// brick_vertices' vertex loop in vector registers: the brick's owned crossing edges as one list
// in id order (per row, its three axes' ten bits as lanes, compressed: no loop exit per row and
// axis), then 16 vertices at a time, both ends gathered from tsdf (the far end in the
// neighbour along the axis where it lies past the brick: slots nb_slot[axis]). The same
// operations as the loop, unfused: the same bits. Returns the vertices written.
TP_AVX512_BEGIN
// brick_voxel_offset lane by lane.
TP_AVX512_FN inline __m512i voxel_offsets(__m512i x, __m512i y, __m512i z) {
  const __m512i five = _mm512_set1_epi32(kOctantSide);
  const __m512i hx = _mm512_maskz_mov_epi32(_mm512_cmpge_epi32_mask(x, five), _mm512_set1_epi32(kOctantLanes - kOctantSide));
  const __m512i hy = _mm512_maskz_mov_epi32(_mm512_cmpge_epi32_mask(y, five), _mm512_set1_epi32(2 * kOctantLanes - kOctantSide * kOctantSide));
  const __m512i hz = _mm512_maskz_mov_epi32(_mm512_cmpge_epi32_mask(z, five), _mm512_set1_epi32(4 * kOctantLanes - kOctantVoxels));
  return _mm512_add_epi32(_mm512_add_epi32(_mm512_add_epi32(hx, x), _mm512_add_epi32(hy, _mm512_mullo_epi32(y, five))),
                          _mm512_add_epi32(hz, _mm512_mullo_epi32(z, _mm512_set1_epi32(kOctantSide * kOctantSide))));
}
// A coordinate one past the brick (10) as the neighbour's first (0).
TP_AVX512_FN inline __m512i wrap_past(__m512i c) {
  return _mm512_mask_mov_epi32(c, _mm512_cmpeq_epi32_mask(c, _mm512_set1_epi32(kBrickSide)), _mm512_setzero_si512());
}

TP_AVX512_FN TP_NO_FP_CONTRACT uint32_t edge_vertices_avx512(const RowEdges& e, const float* tsdf, int32_t slot, const int32_t nb_slot[3],
                                                             glm::vec3 first, float voxel, uint32_t* scratch, glm::vec3* out, uint32_t* keys) {
  static_assert(kBrickSide == 10 && kBrickRows == 100, "ten bits a row");
  const __m512i iota = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
  const __m512i iota16 = _mm512_add_epi32(iota, _mm512_set1_epi32(16));
  // 1. The edges: lane l of row r (l = 10 axis + x) as l | r << 5, over the rows that hold
  // any (about a third of them).
  uint32_t n = 0;
  for (int h = 0; h < 2; ++h)
    for (uint64_t rows = e.rows[h]; rows; rows &= rows - 1) {
      const int r = h * 64 + __builtin_ctzll(rows);
      const uint32_t m = uint32_t(e.bits[r][0]) | uint32_t(e.bits[r][1]) << 10 | uint32_t(e.bits[r][2]) << 20;
      const __m512i row = _mm512_set1_epi32(r << 5);
      _mm512_storeu_si512(scratch + n, _mm512_maskz_compress_epi32(__mmask16(m), _mm512_or_si512(iota, row)));
      n += uint32_t(__builtin_popcount(m & 0xFFFFu));
      _mm512_storeu_si512(scratch + n, _mm512_maskz_compress_epi32(__mmask16(m >> 16), _mm512_or_si512(iota16, row)));
      n += uint32_t(__builtin_popcount(m >> 16));
    }
  // 2. Their vertices: v0 at (x, y, z), v1 one voxel along the axis.
  const __m512i ten = _mm512_set1_epi32(kBrickSide);
  const __m512 vox = _mm512_set1_ps(voxel), fx = _mm512_set1_ps(first.x), fy = _mm512_set1_ps(first.y), fz = _mm512_set1_ps(first.z);
  alignas(64) float px[16], py[16], pz[16];
  for (uint32_t k = 0; k < n; k += 16) {
    const __mmask16 live = n - k >= 16 ? __mmask16(0xFFFF) : __mmask16((1u << (n - k)) - 1u);
    const __m512i d = _mm512_maskz_loadu_epi32(live, scratch + k);
    const __m512i l = _mm512_and_si512(d, _mm512_set1_epi32(31)), r = _mm512_srli_epi32(d, 5);
    const __mmask16 a1 = _mm512_cmpge_epi32_mask(l, ten), a2 = _mm512_cmpge_epi32_mask(l, _mm512_set1_epi32(20));
    const __mmask16 a0 = __mmask16(~a1);
    const __m512i x = _mm512_sub_epi32(l, _mm512_add_epi32(_mm512_maskz_mov_epi32(a1, ten), _mm512_maskz_mov_epi32(a2, ten)));
    // r = y + 10 z: z = r / 10 as (r * 205) >> 11 (exact below 1024)
    const __m512i z = _mm512_srli_epi32(_mm512_mullo_epi32(r, _mm512_set1_epi32(205)), 11);
    const __m512i y = _mm512_sub_epi32(r, _mm512_mullo_epi32(z, ten));
    const __mmask16 ay = a1 & __mmask16(~a2), az = a2;
    const __m512i one = _mm512_set1_epi32(1);
    // (the edge: ((z * 10 + y) * 10 + x) * 3 + axis in the slot's edges)
    const __m512i axis = _mm512_add_epi32(_mm512_maskz_mov_epi32(a1, one), _mm512_maskz_mov_epi32(a2, one));
    const __m512i key = _mm512_add_epi32(_mm512_mullo_epi32(_mm512_add_epi32(_mm512_mullo_epi32(r, ten), x), _mm512_set1_epi32(3)),
                                         _mm512_add_epi32(axis, _mm512_set1_epi32(slot * kBrickEdges)));
    _mm512_mask_storeu_epi32(keys + k, live, key);
    const __m512i x1 = _mm512_mask_add_epi32(x, a0, x, one), y1 = _mm512_mask_add_epi32(y, ay, y, one), z1 = _mm512_mask_add_epi32(z, az, z, one);
    const __mmask16 past = _mm512_cmpeq_epi32_mask(x1, ten) | _mm512_cmpeq_epi32_mask(y1, ten) | _mm512_cmpeq_epi32_mask(z1, ten);
    __m512i far_slot = _mm512_set1_epi32(slot);
    far_slot = _mm512_mask_mov_epi32(far_slot, past & a0, _mm512_set1_epi32(nb_slot[0]));
    far_slot = _mm512_mask_mov_epi32(far_slot, past & ay, _mm512_set1_epi32(nb_slot[1]));
    far_slot = _mm512_mask_mov_epi32(far_slot, past & az, _mm512_set1_epi32(nb_slot[2]));
    const __m512i i0 = _mm512_add_epi32(_mm512_set1_epi32(slot * kBrickStride), voxel_offsets(x, y, z));
    const __m512i i1 = _mm512_add_epi32(_mm512_mullo_epi32(far_slot, _mm512_set1_epi32(kBrickStride)),
                                        voxel_offsets(wrap_past(x1), wrap_past(y1), wrap_past(z1)));
    const __m512 v0 = _mm512_mask_i32gather_ps(_mm512_setzero_ps(), live, i0, tsdf, 4);
    const __m512 v1 = _mm512_mask_i32gather_ps(_mm512_set1_ps(1.f), live, i1, tsdf, 4);
    // t = voxel * (v0 / (v0 - v1)); first + coordinate * voxel + t along the axis (0.f elsewhere)
    const __m512 t = _mm512_mul_ps(vox, _mm512_div_ps(v0, _mm512_sub_ps(v0, v1)));
    const __m512 bx = _mm512_add_ps(fx, _mm512_mul_ps(_mm512_cvtepi32_ps(x), vox));
    const __m512 by = _mm512_add_ps(fy, _mm512_mul_ps(_mm512_cvtepi32_ps(y), vox));
    const __m512 bz = _mm512_add_ps(fz, _mm512_mul_ps(_mm512_cvtepi32_ps(z), vox));
    _mm512_store_ps(px, _mm512_add_ps(bx, _mm512_maskz_mov_ps(a0, t)));
    _mm512_store_ps(py, _mm512_add_ps(by, _mm512_maskz_mov_ps(ay, t)));
    _mm512_store_ps(pz, _mm512_add_ps(bz, _mm512_maskz_mov_ps(az, t)));
    const uint32_t m = std::min<uint32_t>(16, n - k);
    for (uint32_t j = 0; j < m; ++j) out[k + j] = glm::vec3(px[j], py[j], pz[j]);
  }
  return n;
}
TP_AVX512_END

}  // namespace
#endif

// (not contracted into fused multiply-adds: the vector pass gives the same bits on every build)
uint32_t Reconstructor::brick_edges(int slot) {
  SlotNeighbourhood& nh = neighbourhood_[size_t(slot)];
  neighbour_slots(slot, nh.nb);
  extended_masks(nh.nb, nh.masks);
  // Owned edges with a crossing between two integrated voxels, found ten at a time: the bits
  // and each row's first id.
  return owned_edges(nh.masks, row_edges_[size_t(slot)]);
}

TP_NO_FP_CONTRACT void Reconstructor::brick_vertices(int slot, glm::vec3* out, uint32_t* key) {
#if defined(__clang__)
#pragma clang fp contract(off)
#endif
  const int32_t* nb = neighbourhood_[size_t(slot)].nb;
  const glm::vec3 first = grid_.voxel_center(grid_.coord(brick_of_slot_[size_t(slot)]), glm::ivec3(0));
  const float voxel = grid_.voxel;
  const RowEdges& edges = row_edges_[size_t(slot)];
  const float* own = tsdf_.data() + size_t(slot) * kBrickStride;
#if defined(TP_HAVE_X86_KERNELS)
  if (simd_vertices_) {
    const int32_t across[3] = {nb[1], nb[2], nb[4]};
    uint32_t scratch[kBrickEdges + 16];  // (each compressed store writes 16 lanes)
    edge_vertices_avx512(edges, tsdf_.data(), slot, across, first, voxel, scratch, out, key);
    return;
  }
#endif
  // Per axis as a constant (a run-time index into a vec3 goes through the stack, and the whole
  // vector's reload then waits for the one component's store).
  const uint32_t first_key = uint32_t(slot) * uint32_t(kBrickEdges);
  auto row = [&](auto axis, int y, int z, uint32_t bits) {
    constexpr int a = decltype(axis)::value;
    for (; bits; bits &= bits - 1) {
      const int x = __builtin_ctz(bits);
      *key++ = first_key + uint32_t(((z * kBrickSide + y) * kBrickSide + x) * 3 + a);
      const int x1 = x + (a == 0), y1 = y + (a == 1), z1 = z + (a == 2);
      const int far = a == 0 ? x1 : (a == 1 ? y1 : z1);
      // The far end lies in this brick or, on its last layer, in the neighbour along a.
      const float v0 = own[brick_voxel_offset(x, y, z)];
      const float v1 = far < kBrickSide ? own[brick_voxel_offset(x1, y1, z1)]
                                        : tsdf_[size_t(nb[1 << a]) * kBrickStride + size_t(brick_voxel_offset(x1 % kBrickSide, y1 % kBrickSide, z1 % kBrickSide))];
      // edge_crossing between the two voxel centres, one voxel apart along a.
      const float t = voxel * (v0 / (v0 - v1));
      *out++ = glm::vec3(first.x + float(x) * voxel + (a == 0 ? t : 0.f), first.y + float(y) * voxel + (a == 1 ? t : 0.f),
                         first.z + float(z) * voxel + (a == 2 ? t : 0.f));
    }
  };
  for (int z = 0; z < kBrickSide; ++z)
    for (int y = 0; y < kBrickSide; ++y) {
      const int r = z * kBrickSide + y;
      row(std::integral_constant<int, 0>(), y, z, edges.bits[r][0]);
      row(std::integral_constant<int, 1>(), y, z, edges.bits[r][1]);
      row(std::integral_constant<int, 2>(), y, z, edges.bits[r][2]);
    }
}

namespace {

// One eye's flags over m planes (plane_faces, in its order of operations; vectorized).
TP_CLONES TP_NO_FP_CONTRACT void face_flags(const float* nx, const float* ny, const float* nz, const float* ax, const float* ay, const float* az,
                                            int m, glm::vec3 e, int32_t* flag) {
#pragma omp simd
  for (int j = 0; j < m; ++j) {
    const float d = nx[j] * (e.x - ax[j]) + ny[j] * (e.y - ay[j]) + nz[j] * (e.z - az[j]);
    flag[j] |= int32_t(d > 0.f);
  }
}

constexpr size_t kFaceBlock = 256;

// The back-face test of m triangles from `first` on, over their planes (n, a by component):
// a flag per triangle or-ed over the eyes, the kept ones appended to kept[out...], their
// vertices marked; returns the new count.
size_t face_block(const float* const n[3], const float* const a[3], size_t first, int m, const glm::uvec3* triangles,
                  const std::vector<glm::vec3>& eyes, uint32_t* kept, size_t out, uint32_t* referenced) {
  alignas(64) int32_t flag[kFaceBlock];
  std::fill(flag, flag + m, 0);
  for (const glm::vec3& e : eyes) face_flags(n[0], n[1], n[2], a[0], a[1], a[2], m, e, flag);
  const size_t begin = out;
  for (int j = 0; j < m; ++j) {
    kept[out] = uint32_t(first + size_t(j));
    out += size_t(flag[j]);
  }
  if (referenced)
    for (size_t k = begin; k < out; ++k) {
      const glm::uvec3 t = triangles[kept[k]];
      referenced[t.x] = referenced[t.y] = referenced[t.z] = 1u;
    }
  return out;
}

// (triangle_normal component by component, in its order of operations, into the block's
// arrays; one triangle at a time: vectorized, with nine AVX-512 gathers per 16 triangles, this
// loop took 1.37 times as long)
TP_NO_FP_CONTRACT void block_planes(const float* pos, const uint32_t* tri, int m, float* const n[3], float* const a[3]) {
  for (int j = 0; j < m; ++j) {
    const uint32_t i0 = tri[3 * j] * 3u, i1 = tri[3 * j + 1] * 3u, i2 = tri[3 * j + 2] * 3u;
    const float ax = pos[i0], ay = pos[i0 + 1], az = pos[i0 + 2];
    const float ux = pos[i1] - ax, uy = pos[i1 + 1] - ay, uz = pos[i1 + 2] - az;
    const float vx = pos[i2] - ax, vy = pos[i2 + 1] - ay, vz = pos[i2 + 2] - az;
    n[0][j] = uy * vz - vy * uz;
    n[1][j] = uz * vx - vz * ux;
    n[2][j] = ux * vy - vx * uy;
    a[0][j] = ax, a[1][j] = ay, a[2][j] = az;
  }
}

}  // namespace

void triangle_planes(const glm::vec3* positions, const glm::uvec3* triangles, size_t count, TrianglePlanes& out) {
  static_assert(sizeof(glm::vec3) == 3 * sizeof(float) && sizeof(glm::uvec3) == 3 * sizeof(uint32_t), "packed vectors");
  for (int c = 0; c < 3; ++c) out.n[c].resize(count), out.a[c].resize(count);
  for (size_t b = 0; b < count; b += kFaceBlock) {
    float* const n[3] = {out.n[0].data() + b, out.n[1].data() + b, out.n[2].data() + b};
    float* const a[3] = {out.a[0].data() + b, out.a[1].data() + b, out.a[2].data() + b};
    block_planes(reinterpret_cast<const float*>(positions), reinterpret_cast<const uint32_t*>(triangles + b), int(std::min(kFaceBlock, count - b)), n, a);
  }
}

size_t front_facing(const TrianglePlanes& planes, const glm::uvec3* triangles, size_t count, const std::vector<glm::vec3>& eyes, uint32_t* kept,
                    uint32_t* referenced) {
  size_t out = 0;
  for (size_t b = 0; b < count; b += kFaceBlock) {
    const float* const n[3] = {planes.n[0].data() + b, planes.n[1].data() + b, planes.n[2].data() + b};
    const float* const a[3] = {planes.a[0].data() + b, planes.a[1].data() + b, planes.a[2].data() + b};
    out = face_block(n, a, b, int(std::min(kFaceBlock, count - b)), triangles, eyes, kept, out, referenced);
  }
  return out;
}

size_t front_facing(const glm::vec3* positions, const glm::uvec3* triangles, size_t count, const std::vector<glm::vec3>& eyes, uint32_t* kept,
                    uint32_t* referenced) {
  static_assert(sizeof(glm::vec3) == 3 * sizeof(float) && sizeof(glm::uvec3) == 3 * sizeof(uint32_t), "packed vectors");
  alignas(64) float block[6][kFaceBlock];
  float* const n[3] = {block[0], block[1], block[2]};
  float* const a[3] = {block[3], block[4], block[5]};
  size_t out = 0;
  for (size_t b = 0; b < count; b += kFaceBlock) {
    const int m = int(std::min(kFaceBlock, count - b));
    block_planes(reinterpret_cast<const float*>(positions), reinterpret_cast<const uint32_t*>(triangles + b), m, n, a);
    out = face_block(n, a, b, m, triangles, eyes, kept, out, referenced);
  }
  return out;
}

void Reconstructor::brick_triangles(int slot) {
  const SlotNeighbourhood& nh = neighbourhood_[size_t(slot)];
  SlotOutput& so = slot_out_[size_t(slot)];
  so.artificial = 0;
  // Per row of cubes, which have a crossing between integrated voxels: they size the output
  // (room for the most triangles they can make, elements not initialized) and drive the cube
  // pass. A crossing towards "minus infinity" (a corner not integrated) is the artificial
  // surface of Fig. 8: skipped, only counted. Every triangle, front or back (the back-face
  // test runs over all of them afterwards).
  uint32_t crossing[kBrickSide][kBrickSide];
  const uint32_t bound = crossing_cubes(nh.masks, crossing, so.artificial);
  so.triangles.resize(size_t(bound) * kMcMaxTriangles);
  so.triangles.resize(cube_triangles(nh.masks, crossing, nh.nb, row_edges_.data(), vertex_offset_.data(), so.triangles.data()));
}

// Stages 2 and 3 for a capture at geometry level `lod`: the brick grid, the image maps and
// the occupied bricks. They depend only on the capture and the level: a capture seen again at
// the same level (the server reconstructs at 60 Hz from a 30 Hz capture, or prepare() ran)
// keeps them from the last run. Returns whether they were kept.
bool Reconstructor::process_capture(const CaptureFrame& frame, float lod, double& images_ms, double& occupancy_ms) {
  // 2. Bricks of 10^3 voxels of side v / l.
  grid_.origin = rig_.volume.min;
  grid_.voxel = params_.voxel_m / lod;
  // (the small tolerance keeps 3 m / 10 cm at 30 bricks despite float rounding)
  grid_.dims = glm::max(glm::ivec3(1), glm::ivec3(glm::ceil(rig_.volume.size() / grid_.brick_side() - 1e-4f)));
  const int scale = std::clamp(int(std::floor(1.f / lod + 1e-3f)), 1, std::min(params_.max_depth_scale, kMaxDepthScale));
  const CaptureKey key{frame.index, frame.timestamp_us, frame.sensors.empty() ? nullptr : frame.sensors[0].depth.data.data(), scale,
                       grid_.voxel, grid_.dims};
  images_ms = occupancy_ms = 0;
  if (params_.reuse_images && key == last_capture_) return true;
  last_capture_ = CaptureKey{};  // invalid until this run has the stage
  bool made = true;
  if (stages_ && params_.reuse_images) {
    // Shared: made by whichever pipeline needs it first (the time waiting for it counts as images).
    const auto t = Clock::now();
    stage_.reset();
    stage_ = stages_->get(key, [&](CaptureStage& st) { make_stage(frame, key, st, images_ms, occupancy_ms); }, made);
    if (!made) images_ms = ms_since(t);
  } else {
    if (!own_stage_) own_stage_ = std::make_shared<CaptureStage>();  // (shared, but the images are not reused)
    stage_ = own_stage_;
    make_stage(frame, key, *own_stage_, images_ms, occupancy_ms);
  }
  last_capture_ = key;
  return !made;
}

// Stage 3 of a capture into `st` (its buffers, and its last capture's counts, reused).
void Reconstructor::make_stage(const CaptureFrame& frame, const CaptureKey& key, CaptureStage& st, double& images_ms, double& occupancy_ms) {
  const int nb = grid_.count();
  const int scale = key.scale;
  const size_t ns = rig_.sensors.size();
  st.key = CaptureKey{};
  st.maps.resize(ns);
  st.counts.resize(ns);
  st.touched.resize(ns);
  st.reached.resize(ns);
  // The face margin: a cube across a brick face reaches half a voxel to either side of it, so
  // it holds a crossing only where the surface passes that near the face; points (noise after
  // filtering: a few millimetres) within occupancy_margin_voxels of it count into the
  // neighbour too, never more than the TSDF limit. (1.5 voxels gives the meshes of 2, with
  // their boundary edges, on the default capture, in 3-14 % fewer bricks; 1 opens a few edges.)
  const float margin = std::min(params_.truncation_m, params_.occupancy_margin_voxels * grid_.voxel);
  // Per sensor, its occupancy right after its image processing, while its points are still in
  // the cache (counted after all sensors' images, they had been evicted: 0.7 against 0.4 ms).
  // Each sensor's two times are kept apart and the wall time is split between the stages in
  // their proportion (with one thread: the stages' own times).
  std::vector<double> sensor_images(ns, 0.0), sensor_occupancy(ns, 0.0);
  auto t = Clock::now();
  for_each(int64_t(ns), [&](int64_t s) {
    const auto t0 = Clock::now();
    auto& per_scale = rays_[size_t(s)];
    if (per_scale.size() <= size_t(scale)) per_scale.resize(size_t(params_.max_depth_scale) + 1);
    PixelRays& rays = per_scale[size_t(scale)];
    const SensorModel& sm = rig_.sensors[size_t(s)];
    if (rays.scale != scale)
      build_pixel_rays(cal_->sensors[size_t(s)], sm.depth.width, sm.depth.height, scale, rig_.volume,
                       params_.image.floor_clip_m, rays);
    process_depth(frame.sensors[size_t(s)].depth, sm, rays, params_.image, st.maps[size_t(s)]);
    sensor_images[size_t(s)] = ms_since(t0);
    // Only the bricks some point touched are cleared, and looked at.
    const auto t1 = Clock::now();
    std::vector<uint32_t>& counts = st.counts[size_t(s)];
    std::vector<int32_t>& touched = st.touched[size_t(s)];
    std::vector<uint8_t>& reached = st.reached[size_t(s)];
    if (counts.size() != size_t(nb) || reached.size() != size_t(nb)) {
      counts.assign(size_t(nb), 0);
      reached.assign(size_t(nb), 0);
    } else {
      for (int32_t b : touched) counts[size_t(b)] = 0, reached[size_t(b)] = 0;
    }
    touched.clear();
    count_occupancy(st.maps[size_t(s)], grid_, margin, counts, occupancy_scratch_[size_t(s)], &touched, &reached);
    sensor_occupancy[size_t(s)] = ms_since(t1);
  });
  const double per_sensor_wall = ms_since(t);
  t = Clock::now();
  // The bricks some sensor touched, in order: flagged, then read off the flags eight at a time
  // (sorting the sensors' lists took 60 kcycles a frame).
  st.occupied.assign(size_t(nb) + 8, 0);  // (+8: whole words)
  uint8_t* flag = st.occupied.data();
  for (size_t s = 0; s < ns; ++s)
    for (int32_t b : st.touched[s]) flag[b] = 1;
  std::vector<int32_t>& occupied_list = st.occupied_list;
  occupied_list.clear();
  static_assert(std::endian::native == std::endian::little, "the flag of brick b + k is byte k of the word");
  for (int b = 0; b < nb; b += 8) {
    uint64_t word;
    std::memcpy(&word, flag + b, 8);
    for (; word; word &= word - 1) occupied_list.push_back(b + __builtin_ctzll(word) / 8);
  }
  size_t kept = 0;
  st.octants.resize(size_t(nb));
  for (int32_t b : occupied_list) {
    uint32_t c = 0;
    uint8_t reach = 0;
    for (size_t s = 0; s < ns; ++s) c += st.counts[s][size_t(b)], reach |= st.reached[s][size_t(b)];
    if (c >= params_.occupancy_threshold) {
      st.octants[size_t(b)] = reach;
      occupied_list[kept++] = b;
    } else {
      flag[b] = 0;
    }
  }
  occupied_list.resize(kept);
  st.key = key;
  double img = 0, occ = 0;
  for (size_t s = 0; s < ns; ++s) img += sensor_images[s], occ += sensor_occupancy[s];
  images_ms = img + occ > 0 ? per_sensor_wall * img / (img + occ) : 0.0;
  occupancy_ms = per_sensor_wall - images_ms + ms_since(t);
}

Status Reconstructor::prepare(const CaptureFrame& frame, float geometry_lod) {
  TP_RETURN_IF_ERROR(validate_frame(frame, rig_));
  if (!(geometry_lod > 0.f && geometry_lod <= 1.f)) return Status::error("prepare: the geometry level must lie in (0, 1]");
  if (cal_->sensors.size() != rig_.sensors.size()) return Status::error("calibration does not match the rig");
  double images_ms = 0, occupancy_ms = 0;
  process_capture(frame, geometry_lod, images_ms, occupancy_ms);
  return Status::ok_status();
}

namespace {

// One of two buffers that no one but `slots` holds, made where there is none (both held
// elsewhere: a new one takes a slot, its old one lives on with its holders).
template <class T>
const std::shared_ptr<T>& unheld_buffer(std::shared_ptr<T> (&slots)[2]) {
  std::shared_ptr<T>* pick = &slots[0];
  if (slots[0] && slots[0].use_count() > 1) pick = &slots[1];
  if (!*pick || pick->use_count() > 1) *pick = std::make_shared<T>();
  return *pick;
}

}  // namespace

Status Reconstructor::run(const CaptureFrame& frame, const ViewFeedback& feedback, const glm::mat4& scene_from_volume,
                          const std::vector<OccluderBuffer>& occluders, AvatarGeometry& out, FrameStats& stats) {
  const auto t_start = Clock::now();
  stats = FrameStats();
  out.positions.clear();
  out.triangles.clear();
  out.grid.reset();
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

  // 2. Bricks of 10^3 voxels of side v / l; 3. image processing and occupancy.
  stats.images_reused = process_capture(frame, lod.geometry, stats.ms.images, stats.ms.occupancy);
  const int nb = grid_.count();
  stats.voxel_m = grid_.voxel;
  stats.bricks_total = uint32_t(nb);
  stats.depth_scale = stage_->maps.empty() ? 1 : stage_->maps[0].scale;
  stats.bricks_occupied = uint32_t(stage_->occupied_list.size());
  const size_t ns = rig_.sensors.size();
  const std::vector<int32_t>& occupied_list = stage_->occupied_list;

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
  if (tsdf_.size() < size_t(slots) * kBrickStride) tsdf_.resize(size_t(slots) * kBrickStride);
  if (row_edges_.size() < size_t(slots)) row_edges_.resize(size_t(slots));
  if (neighbourhood_.size() < size_t(slots)) neighbourhood_.resize(size_t(slots));
  if (slot_out_.size() < size_t(slots)) slot_out_.resize(size_t(slots));
  if (neg_.size() < size_t(slots) * kBrickSide * kBrickSide) {
    neg_.resize(size_t(slots) * kBrickSide * kBrickSide);
    valid_.resize(size_t(slots) * kBrickSide * kBrickSide);
    measured_.resize(size_t(slots) * kBrickSide * kBrickSide);
    open_rows_.resize(size_t(slots) * 2);
  }
  depth_views_.resize(ns);
  for (size_t s = 0; s < ns; ++s) {
    const SensorMaps& m = stage_->maps[s];
    const CameraIntrinsics& cam = rig_.sensors[s].depth;
    depth_views_[s] = {cal_->sensors[s].tsdf_to_d.view(), m.packed.data(), m.width, m.height,
                       1.f / float(m.scale), float(cam.width) - 0.5f, float(cam.height) - 0.5f};
  }
  // The same capture at the same level with the same visible bricks as the last run (a 30 Hz
  // capture served at 60 Hz, a viewer that moved a little): the TSDF and the vertices it gives
  // are still there, only the triangles (back faces for these eyes) are made again.
  stats.tsdf_reused = params_.reuse_images && params_.reuse_tsdf && integrated_capture_ == last_capture_ && integrated_bricks_ == brick_of_slot_;
  integrated_capture_ = CaptureKey{};  // invalid until this run's vertices are made
  if (!stats.tsdf_reused) {
    update_lattice_cache(ns);
    // The packed maps around the foreground, out of the cache since the image stage wrote them
    // (occupancy and the other sensors' images ran since): fetched in one sweep each, the
    // kernel's gathers then mostly hit (integration -6 % in pipeline order, on a new capture).
    if (slots > 0)
      for (size_t s = 0; s < ns; ++s) prefetch_packed(stage_->maps[s]);
    if (pool_ && slots > 1)
      pool_->parallel_for_chunks(slots, 8, [&](int64_t b, int64_t e) { integrate_slots(b, e); });
    else
      integrate_slots(0, slots);
    stats.voxels_filled = fill_unmeasured();
    uint64_t octants = 0;
    for (int32_t b : brick_of_slot_) octants += uint64_t(std::popcount(integrated_octants(b)));
    stats.voxels_integrated = octants * kOctantVoxels;
  }
  stats.ms.integration = ms_since(t);

  // 6. Front-face extraction: vertices on owned edges, then triangles with shared vertices.
  t = Clock::now();
  if (!stats.tsdf_reused) {
    // Each slot's edges counted first, so its vertices and their edges go straight to their
    // place in the frame's lists (the edges into a buffer no earlier frame's grid holds).
    vertex_offset_.resize(size_t(slots) + 1);
    vertex_offset_[0] = 0;
    for_each(slots, [&](int64_t i) { vertex_offset_[size_t(i) + 1] = brick_edges(int(i)); });
    for (int i = 0; i < slots; ++i) vertex_offset_[size_t(i) + 1] += vertex_offset_[size_t(i)];
    // (the grids no one else holds let their edges go: each is given this frame's before it
    // goes out again; the buffer a grid out there holds is never written)
    for (std::shared_ptr<SurfaceGrid>& g : grid_out_)
      if (g && g.use_count() == 1) g->edge_key.reset();
    keys_.reset();
    keys_ = unheld_buffer(keys_out_);
    all_vertices_.resize(vertex_offset_[size_t(slots)]);
    keys_->resize(vertex_offset_[size_t(slots)]);
    for_each(slots, [&](int64_t i) { brick_vertices(int(i), all_vertices_.data() + vertex_offset_[size_t(i)], keys_->data() + vertex_offset_[size_t(i)]); });
  }
  if (!stats.tsdf_reused) {
    static std::atomic<uint64_t> generations{0};
    vertex_generation_ = ++generations;
  }
  integrated_capture_ = last_capture_;
  integrated_bricks_ = brick_of_slot_;
  // Every triangle of the visible bricks, front and back (kept, as the vertices, while the
  // TSDF is reused: a repeated capture only runs the back-face test again).
  if (!stats.tsdf_reused) {
    for_each(slots, [&](int64_t i) { brick_triangles(int(i)); });
    size_t total = 0;
    for (int i = 0; i < slots; ++i) total += slot_out_[size_t(i)].triangles.size();
    all_triangles_.resize(total);
    size_t k = 0;
    for (int i = 0; i < slots; ++i)
      for (const SlotOutput::Tri& tri : slot_out_[size_t(i)].triangles) all_triangles_[k++] = {tri[0], tri[1], tri[2]};
    planes_valid_ = false;
  }
  for (int i = 0; i < slots; ++i) stats.artificial_cubes_skipped += slot_out_[size_t(i)].artificial;
  // 6b. The back-face test against every eye (mode II and up): the triangles kept, in order
  // (their planes made once per triangle set), and their vertices marked. Then the gather,
  // keeping only referenced vertices (in their order): numbered and renamed.
  const size_t all_t = all_triangles_.size();
  const uint32_t total_v = vertex_offset_[size_t(slots)];
  remap_.assign(total_v, 0u);
  std::vector<uint32_t>& remap = remap_;
  size_t total_t = all_t;
  if (sw.backface_culling) {
    kept_.resize(all_t);
    if (params_.reuse_images && params_.reuse_tsdf) {
      // (a repeated capture may run the test again on these triangles: their planes kept)
      if (!planes_valid_) triangle_planes(all_vertices_.data(), all_triangles_.data(), all_t, planes_);
      planes_valid_ = true;
      total_t = front_facing(planes_, all_triangles_.data(), all_t, eyes, kept_.data(), remap.data());
    } else {
      total_t = front_facing(all_vertices_.data(), all_triangles_.data(), all_t, eyes, kept_.data(), remap.data());
    }
  } else {
    for (const glm::uvec3& tri : all_triangles_) remap[tri.x] = remap[tri.y] = remap[tri.z] = 1u;
  }
  stats.backfacing_removed = uint32_t(all_t - total_t);
  auto gather = [&](auto source_of) {
    out.positions.resize(total_v);
    out.vertex_source.resize(total_v);
    uint32_t used = 0;
    for (uint32_t v = 0; v < total_v; ++v) {
      out.positions[used] = all_vertices_[v];
      out.vertex_source[used] = v;
      const uint32_t referenced = remap[v];
      remap[v] = used;
      used += referenced;
    }
    out.positions.resize(used);
    out.vertex_source.resize(used);
    out.triangles.resize(total_t);
    out.triangle_source.resize(total_t);
    for (size_t k = 0; k < total_t; ++k) {
      const uint32_t src = uint32_t(source_of(k));
      const glm::uvec3 tri = all_triangles_[src];
      out.triangles[k] = {remap[tri.x], remap[tri.y], remap[tri.z]};
      out.triangle_source[k] = src;
    }
  };
  if (sw.backface_culling)
    gather([&](size_t k) { return kept_[k]; });
  else
    gather([](size_t k) { return k; });
  out.vertex_generation = vertex_generation_;
  out.source_vertices = total_v;
  out.source_triangles = uint32_t(all_t);
  // The grid's masks and edges, for the geometry codec (a copy: 400 bytes a brick and 4 a
  // vertex), into one of two buffers no one else holds (the last frame's textured avatar
  // usually holds the other).
  const std::shared_ptr<SurfaceGrid>& pick = unheld_buffer(grid_out_);
  {
    SurfaceGrid& sg = *pick;
    sg.origin = grid_.origin;
    sg.voxel = grid_.voxel;
    sg.dims = grid_.dims;
    sg.bricks.assign(brick_of_slot_.begin(), brick_of_slot_.end());
    sg.neg.assign(neg_.begin(), neg_.begin() + ptrdiff_t(slots) * kBrickRows);
    sg.valid.assign(valid_.begin(), valid_.begin() + ptrdiff_t(slots) * kBrickRows);
    sg.candidates = uint32_t(all_t);
    sg.edge_key = keys_;
  }
  out.grid = pick;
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
