// The output-sensitive geometry pipeline of sections 4.1-4.5, one body for the four modes of
// section 5.3: LOD estimation, bricks, image processing and occupancy, frustum and occlusion
// culling, TSDF integration of visible occupied bricks, and front-face marching cubes.
#pragma once

#include <algorithm>
#include <condition_variable>
#include <functional>
#include <memory>
#include <mutex>
#include <vector>

#include "tp/capture/frame.h"
#include "tp/core/parallel.h"
#include "tp/recon/feedback.h"
#include "tp/recon/image_processing.h"
#include "tp/recon/integrate.h"
#include "tp/recon/mc_cubes.h"
#include "tp/recon/lod.h"

namespace tp {

struct ReconstructionParams {
  float voxel_m = 0.01f;            // finest voxel side
  float truncation_m = 0.03f;       // the TSDF limit of 4.4
  uint32_t occupancy_threshold = 4; // foreground points a brick needs to be occupied
  float occupancy_margin_voxels = 1.5f; // a point this near a brick face (capped at the TSDF limit) also occupies the neighbour
  // Only the octants (5^3 voxels) of a brick that foreground points reach within the face
  // margin are integrated; the others stay unintegrated (a crossing cube has the surface within
  // half a voxel of it: it lies in reached octants).
  bool octant_occupancy = true;
  // Passes of the fill of unmeasured voxels (fill_unmeasured): a voxel of an integrated octant
  // that no sensor measured nor saw past (a pixel without a return beside a depth edge leaves
  // it unknown) takes the mean of its measured six-neighbours, so a surface seen around it has
  // no hole there. 0: the rule of 4.4 alone.
  int fill_passes = 2;
  // Each pass after the first scans only the rows beside the last pass's fills (the only place
  // a new candidate can lie: every candidate of a pass is filled); on: every row (the same
  // volume, slower: a check).
  bool fill_scan_all = false;
  int max_depth_scale = 8;          // coarsest depth downsampling (at most kMaxDepthScale)
  bool reuse_images = true;         // skip stage 3 when the capture and level repeat (benchmarks turn it off)
  bool reuse_tsdf = true;           // ... and integration and the vertex pass when the visible bricks repeat too
  bool simd_vertices = true;        // the vertex pass in vector registers where the CPU has AVX-512 (off: edge by edge; the same vertices)
  ImageParams image;
  LodParams lod;
};

// An occluder depth buffer for culling: window depth in [0, 1] (1 = far) rendered with
// clip_from_scene (the scene frame, as the feedback); a brick is culled by occlusion only if
// every buffer hides it and no eye sees it otherwise.
struct OccluderBuffer {
  int width = 0, height = 0;
  std::vector<float> depth;
  glm::mat4 clip_from_scene{1.f};
};

struct StageTimes {
  double lod = 0, images = 0, occupancy = 0, culling = 0, integration = 0, extraction = 0, total = 0;
};

struct FrameStats {
  ReconstructionMode mode = ReconstructionMode::kIV;
  float geometry_lod = 1.f, texture_lod = 1.f;
  float voxel_m = 0.01f;
  int depth_scale = 1;
  uint32_t bricks_total = 0, bricks_occupied = 0, bricks_visible = 0;
  uint64_t voxels_integrated = 0;
  uint32_t vertices = 0, triangles = 0;
  uint32_t backfacing_removed = 0;      // triangles dropped by the back-face test
  uint32_t artificial_cubes_skipped = 0;// cubes touching unintegrated voxels that would have made triangles
  uint32_t voxels_filled = 0;           // unmeasured voxels given their neighbours' mean (ReconstructionParams::fill_passes)
  bool images_reused = false;           // same capture at the same level as the last run (or prepare()): stage 3 skipped
  bool tsdf_reused = false;             // ... and the same visible bricks as the last run: integration and vertices kept
  StageTimes ms;
};

// The potentially visible surface: an indexed mesh in the capture volume frame.
// The grid marching cubes ran on, for the geometry codec that sends it instead of the mesh
// (encode_grid_geometry): the visible bricks in the order their triangles come, and their
// rows of "negative" and "integrated" bits (mc_cubes.h).
struct SurfaceGrid {
  glm::vec3 origin{0.f};              // the brick grid's corner (voxel (0, 0, 0)'s low corner)
  float voxel = 0.f;
  glm::ivec3 dims{0};                 // bricks per axis
  std::vector<int32_t> bricks;        // grid index (x fastest) of each visible brick
  std::vector<uint16_t> neg, valid;   // kBrickRows per brick
  uint32_t candidates = 0;            // the triangles marching cubes makes over them, front and back
  // Per edge vertex of the bricks (numbered brick by brick, then rows, axes, x: the source ids
  // of the reconstructor's vertices), its edge: slot * kBrickEdges + ((z * 10 + y) * 10 + x) * 3 +
  // axis. What the grid codec's encoder would find from the masks; null when not given.
  std::shared_ptr<const std::vector<uint32_t>> edge_key;
};

struct AvatarGeometry {
  std::vector<glm::vec3> positions;
  std::vector<glm::uvec3> triangles;  // counter-clockwise seen from outside
  float voxel_m = 0.01f;
  float geometry_lod = 1.f, texture_lod = 1.f;
  // Where the vertices come from: vertex i is vertex vertex_source[i] of `source_vertices`
  // the reconstructor made; the same (non-zero) generation means the same vertex set, so a
  // source id stands for the same position (the texture stage keeps projections by it while
  // the TSDF is reused). Generation 0: nothing may be kept by the ids (any other producer of
  // meshes, whose sources are empty, or TextureBuilder's renumbered copy). With a grid, a
  // source is also the vertex's id among the grid's edge vertices (brick by brick, as the
  // grid codec numbers them), which the grid codec reads.
  uint64_t vertex_generation = 0;
  uint32_t source_vertices = 0;
  std::vector<uint32_t> vertex_source;
  // The same for triangles: triangle i is triangle triangle_source[i] of the
  // `source_triangles` (front and back) the reconstructor made from that vertex set, so under
  // one generation a source id stands for the same corners.
  uint32_t source_triangles = 0;
  std::vector<uint32_t> triangle_source;
  // The reconstructor's grid, whose cubes made the `source_triangles` (null for other meshes).
  std::shared_ptr<const SurfaceGrid> grid;
};

// The planes of a triangle list for the back-face test (kernels.h: triangle_normal, by
// component): normal n and first corner a of each triangle.
struct TrianglePlanes {
  std::vector<float> n[3], a[3];
};
void triangle_planes(const glm::vec3* positions, const glm::uvec3* triangles, size_t count, TrianglePlanes& out);
// The back-face test over them: the indices (ascending) of the first `count` triangles whose
// plane faces at least one eye (plane_faces: the same test as front_faces_any) into `kept`, and,
// where `referenced` is given, 1 at each of their corners' vertices (others left as they are);
// returns how many.
size_t front_facing(const TrianglePlanes& planes, const glm::uvec3* triangles, size_t count, const std::vector<glm::vec3>& eyes, uint32_t* kept,
                    uint32_t* referenced = nullptr);
// The same with the planes made a block at a time and not kept (where no repeated capture
// runs the test again on the same triangles: 1 MB of plane arrays a frame not written).
size_t front_facing(const glm::vec3* positions, const glm::uvec3* triangles, size_t count, const std::vector<glm::vec3>& eyes, uint32_t* kept,
                    uint32_t* referenced = nullptr);

// A visible brick's 2 x 2 x 2 bricks towards +x, +y, +z (k = dx + 2 dy + 4 dz) as slots (-1:
// none) and its extended row masks: made by the vertex pass, read by the triangle pass.
struct SlotNeighbourhood {
  int32_t nb[8];
  RowMasks masks;
};
struct BrickJob;

// A capture at a level: frames with the same index, time stamp and image buffers are the same
// capture; the level fixes the depth scale and the brick grid.
struct CaptureKey {
  uint64_t index = 0;
  int64_t timestamp_us = 0;
  const void* depth = nullptr;
  int scale = 0;
  float voxel = 0.f;
  glm::ivec3 dims{0};
  bool operator==(const CaptureKey& o) const {
    return depth && index == o.index && timestamp_us == o.timestamp_us && depth == o.depth && scale == o.scale && voxel == o.voxel &&
           dims == o.dims;
  }
};

// Stages 2 and 3 of one capture at one level: the sensor maps, each sensor's occupancy counts
// and the occupied bricks. They depend on nothing else, so every pipeline of a site may share
// them (CaptureStageCache); read-only while a pipeline holds them.
struct CaptureStage {
  CaptureKey key;
  std::vector<SensorMaps> maps;
  std::vector<std::vector<uint32_t>> counts;   // per sensor, per brick
  std::vector<std::vector<int32_t>> touched;   // per sensor, the bricks with a count
  std::vector<std::vector<uint8_t>> reached;   // per sensor, per brick: the octants its points reach
  std::vector<uint8_t> octants;                // per occupied brick: the octants some sensor's points reach
  std::vector<int32_t> occupied_list;          // ascending
  std::vector<uint8_t> occupied;               // per brick (and 8 zeros past the last: whole words)
};

// The capture stages one site's pipelines share: the first pipeline that needs a capture at a
// level makes it, any other that needs it meanwhile waits for it, and later ones take it. The
// newest `keep` are kept; an older stage no pipeline holds lends its buffers to the next. (A
// new stage's buffers cost 0.2-1.3 s of first touches on these machines: by default one stage
// is kept beyond those the pipelines hold, and the buffers of those that leave the cache are
// kept for the next captures.)
class CaptureStageCache {
 public:
  explicit CaptureStageCache(size_t keep = 1) : keep_(std::max<size_t>(1, keep)) {}
  // The stage for `key`: made by make(stage) on the calling thread (stage: a recycled or new
  // one, with whatever it held) when no pipeline has made or is making it; `made` says which.
  std::shared_ptr<const CaptureStage> get(const CaptureKey& key, const std::function<void(CaptureStage&)>& make, bool& made);

 private:
  struct Entry {
    CaptureKey key;
    std::shared_ptr<CaptureStage> stage;
    bool ready = false;
    uint64_t last_use = 0;
  };
  size_t keep_;
  std::mutex m_;
  std::condition_variable cv_;
  std::vector<Entry> entries_;
  std::vector<std::shared_ptr<CaptureStage>> spare_;  // buffers of stages out of the cache
  uint64_t clock_ = 0;
};

class Reconstructor {
 public:
  // pool = nullptr runs every stage on the calling thread. With `stages`, stages 2 and 3 are
  // shared with the other reconstructors of that cache (the same rig, calibration and image
  // parameters): a capture is processed once per level for all of them.
  Reconstructor(SensorRig rig, std::shared_ptr<const CalibrationSet> calibration, ReconstructionParams params = {},
                ThreadPool* pool = nullptr, std::shared_ptr<CaptureStageCache> stages = nullptr);

  // One frame for one client's feedback. Bad input (frame not matching the rig, invalid
  // feedback, a non-invertible placement, malformed occluders) returns an error.
  Status run(const CaptureFrame& frame, const ViewFeedback& feedback, const glm::mat4& scene_from_volume,
             const std::vector<OccluderBuffer>& occluders, AvatarGeometry& out, FrameStats& stats);

  // Stages 2 and 3 (bricks, image processing, occupancy) of a capture at a geometry level in
  // (0, 1], ahead of the feedback: a following run() on the same capture at the same level
  // starts at culling. A server calls it while it waits for a client's feedback.
  Status prepare(const CaptureFrame& frame, float geometry_lod);

  // Introspection for tests and tools (valid after run()).
  const BrickGrid& grid() const { return grid_; }
  bool brick_occupied(int b) const { return stage_ && stage_->occupied[size_t(b)] != 0; }
  bool brick_visible(int b) const { return slot_of_[size_t(b)] >= 0; }
  // The same object from run to run without a CaptureStageCache; with one, valid until the
  // next run() or prepare() (which may take another capture's stage).
  const SensorMaps& sensor_maps(size_t s) const;
  // TSDF value of a voxel (global voxel coordinates at the current level), kUnintegrated if none.
  float voxel_value(glm::ivec3 g) const;
  const ReconstructionParams& params() const { return params_; }
  // The integration kernel's instruction set: the widest the CPU supports unless set (false,
  // and no change, when that one is not supported here).
  bool set_isa(Isa isa);
  Isa isa() const { return isa_; }
  const SensorRig& rig() const { return rig_; }

 private:
  template <class F>
  void for_each(int64_t n, F&& f);
  bool process_capture(const CaptureFrame& frame, float lod, double& images_ms, double& occupancy_ms);
  void make_stage(const CaptureFrame& frame, const CaptureKey& key, CaptureStage& st, double& images_ms, double& occupancy_ms);
  void update_lattice_cache(size_t sensors);
  // The octants of brick b that integration fills (all without octant_occupancy).
  uint8_t integrated_octants(int b) const { return params_.octant_occupancy ? stage_->octants[size_t(b)] : uint8_t(0xFF); }
  void prepare_brick(int slot, BrickJob& job) const;
  void integrate_slots(int64_t begin, int64_t end);
  uint32_t fill_unmeasured();
  void neighbour_slots(int slot, int32_t nb[8]) const;
  void extended_masks(const int32_t nb[8], RowMasks& m) const;
  uint32_t brick_edges(int slot);  // its neighbourhood, extended masks and owned crossing edges: how many
  void brick_vertices(int slot, glm::vec3* out, uint32_t* keys);  // their vertices and edges
  void brick_triangles(int slot);

  SensorRig rig_;
  std::shared_ptr<const CalibrationSet> cal_;
  ReconstructionParams params_;
  ThreadPool* pool_;
  Isa isa_ = best_isa();
  bool simd_vertices_ = false;                 // ReconstructionParams::simd_vertices, where the CPU has AVX-512
  IntegrateFn kernel_;
  // The capture and level of the current stage 2 and 3 (stage_), its own or shared.
  CaptureKey last_capture_;
  std::shared_ptr<CaptureStageCache> stages_;
  std::shared_ptr<CaptureStage> own_stage_;
  std::shared_ptr<const CaptureStage> stage_;
  // The capture and visible bricks the TSDF and the vertices in the slots were made for.
  CaptureKey integrated_capture_;
  std::vector<int32_t> integrated_bricks_;
  uint64_t vertex_generation_ = 0;             // of the vertices in the slots (unique across reconstructors)

  BrickGrid grid_;
  std::vector<std::vector<PixelRays>> rays_;   // per sensor, per depth scale (built on first use)
  std::vector<OccupancyScratch> occupancy_scratch_;  // per sensor
  std::vector<int32_t> slot_of_;               // brick -> slot, -1 when not integrated
  std::vector<int32_t> brick_of_slot_;
  std::vector<float> tsdf_;                    // slots x kBrickStride (octant order), reused at every level
  // Per slot and row (y, z) of owned edges along axis a: which x have a vertex, and the local id
  // of the first; a vertex's id is base + the vertices before it in the row (1.2 KB a brick).
  std::vector<RowEdges> row_edges_;
  std::vector<SlotNeighbourhood> neighbourhood_;  // per slot: +x/+y/+z neighbour slots and extended row masks
  std::vector<uint16_t> neg_, valid_, measured_;  // slots x 100 rows: bit x = voxel negative / integrated / |value| < limit
  std::vector<uint64_t> open_rows_;            // slots x 2: bit r = row r holds an unintegrated voxel of an integrated octant
  struct VoxelFill {
    uint32_t slot;
    uint16_t row, x;
    float value;
  };
  std::vector<VoxelFill> fills_;               // fill_unmeasured's pass, applied after it
  struct FillSlot {
    int32_t nb[6];                             // the slots across the faces -x, +x, -y, +y, -z, +z (-1: none)
    uint16_t octant_row[4];                    // a row's voxels in integrated octants, per half in y (bit 0) and z (bit 1)
    int touched;                               // the last pass that queued it
    uint64_t rows[2];                          // ... and the rows it queued (bit r)
    int filled;                                // the last pass that filled a voxel of it
    uint64_t filled_rows[2], filled_x0[2], filled_x9[2];  // ... the rows of those, and of those at x = 0 and x = 9
  };
  std::vector<FillSlot> fill_slots_;
  std::vector<int32_t> fill_todo_;             // the slots the next pass scans
  std::vector<int32_t> fill_filled_;           // the slots the last pass filled voxels of
  struct FillCandidate {
    uint32_t slot;
    uint16_t row;
    uint8_t x, count;                          // count: its measured neighbours, at fill_offsets_[first...]
    uint32_t first;
  };
  std::vector<FillCandidate> fill_candidates_;
  std::vector<uint32_t> fill_offsets_;         // into tsdf_, fill_used_ of them in use
  size_t fill_used_ = 0;
  std::vector<glm::vec3> all_vertices_;        // every slot's vertices, at vertex_offset_
  std::shared_ptr<std::vector<uint32_t>> keys_;  // and their edges (SurfaceGrid::edge_key),
  std::shared_ptr<std::vector<uint32_t>> keys_out_[2];  // in one of two buffers (reused when no grid holds one)
  std::vector<uint32_t> remap_;
  struct SlotOutput {
    struct Tri {
      uint32_t v[3];
      Tri() {}  // (not zeroed: sized to a bound, then written)
      Tri(uint32_t a, uint32_t b, uint32_t c) : v{a, b, c} {}
      uint32_t operator[](int k) const { return v[k]; }
    };
    std::vector<Tri> triangles;
    uint32_t artificial = 0;
  };
  std::vector<SlotOutput> slot_out_;
  std::shared_ptr<SurfaceGrid> grid_out_[2];    // the runs' SurfaceGrids (reused when no one else holds one)
  std::vector<glm::uvec3> all_triangles_;      // every slot's triangles (front and back), in slot order
  TrianglePlanes planes_;                      // theirs, for the back-face test (made when first needed)
  bool planes_valid_ = false;
  std::vector<uint32_t> kept_;                 // the ones this run keeps
  std::vector<uint32_t> vertex_offset_;
  std::vector<SensorDepthView> depth_views_;
  // Every sensor's C_tsdf->d at the 3 x 3 x 3 octant corners of a brick, kept per brick while
  // the level stays (consecutive frames occupy nearly the same bricks): node n of sensor s of
  // entry e at lattice_pool_[(e * sensors + s) * 27 + n].
  std::vector<int32_t> lattice_of_brick_;      // brick -> entry, -1 when not sampled yet
  std::vector<glm::vec3> lattice_pool_;
  std::vector<uint32_t> lattice_reach_;        // per entry: bit s = the brick reaches sensor s's image
  std::vector<uint32_t> lattice_sampled_;      // per entry: bit s = sensor s is sampled
  struct LatticeTodo {
    int32_t brick;
    uint32_t sensors;  // the ones to sample
  };
  std::vector<LatticeTodo> lattice_todo_;      // what this run samples
  float lattice_voxel_ = 0.f;
  glm::ivec3 lattice_dims_{0};
};

}  // namespace tp
