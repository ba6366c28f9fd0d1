// Image processing and occupancy (section 4.2), per sensor, at the geometry level of detail:
// silhouette-aware depth downsampling, foreground mask (pixels whose point lies in the capture
// volume above the floor clip), bilateral filter on the foreground, points and normals by
// central differences, a quality value per pixel; and the count of foreground points per brick.
#pragma once

#include <cstdint>
#include <vector>

#include "tp/calib/calibration_volumes.h"
#include "tp/core/image.h"
#include "tp/recon/kernels.h"

namespace tp {

// Pixels this close to the image border are never foreground: the filters and the edge test
// read up to this far around a pixel without bounds checks.
constexpr int kImageBorder = 4;
// The coarsest depth downsampling (PixelRays clamp their scale to it).
constexpr int kMaxDepthScale = 64;

struct ImageParams {
  int bilateral_radius = 2;            // 5 x 5 (separable) at the full level; shrinks with the downsampling (at most kImageBorder)
  float bilateral_sigma_px = 1.5f;
  float bilateral_sigma_m = 0.02f;
  float silhouette_jump_m = 0.04f;     // depths this far apart are never mixed
  float floor_clip_m = 0.03f;          // points below this height are background (the floor)
  int edge_falloff_px = 3;             // quality ramps up over this many pixels from a depth edge (at most kImageBorder)
  int free_margin_px = 2;              // pixels without depth farther than this from the foreground are free space (at most kImageBorder / 2)
  bool store_normals = false;          // keep the normals in SensorMaps (the pipeline needs only the quality they give)
  bool simd_full_pass = true;          // the whole-image pass (scale 1) in AVX-512 registers where the CPU has it (off: as the compiler vectorizes it; the same maps)
};

// Per-sensor maps at the level of detail (width x height = ceil(full / scale)).
struct SensorMaps {
  int scale = 1;
  int width = 0, height = 0;
  // Metres (filtered on the foreground); 0 = unknown, -1 = free space. Valid inside `region`
  // only (around the foreground): `packed` holds every pixel.
  std::vector<float> depth;
  std::vector<float> quality;         // 0 on the background
  std::vector<uint8_t> foreground;
  std::vector<uint32_t> packed;       // depth and quality for integration (pack_depth_quality)
  // Points (volume frame) and normals (towards the sensor, zero when unknown) by component,
  // x, y, z at soa[0..2] and soa[3..5] (normals only with ImageParams::store_normals); set on
  // foreground pixels only.
  std::vector<float> soa[6];
  glm::vec3 point(size_t i) const { return {soa[0][i], soa[1][i], soa[2][i]}; }
  glm::vec3 normal(size_t i) const { return {soa[3][i], soa[4][i], soa[5][i]}; }
  std::vector<glm::ivec2> spans;      // per row: [x0, x1) holding all its foreground pixels
  std::vector<glm::ivec2> last_spans; // scratch: the last frame's spans (what it set, to clear)
  std::vector<glm::ivec2> region;     // per row: [x0, x1) where depth is valid (spans within kImageBorder, widened by it)
  int foreground_count = 0;
  // scratch
  std::vector<float> filtered;        // a ring of rows: the bilateral filter's pass along rows
  std::vector<uint32_t> columns;      // the downsampling's per-column minima, limits, sums, counts, block sums and counts; a row of 32-bit foreground flags
  std::vector<uint16_t> zero_row;     // the downsampling's row of zero depths (rows past the image)
  std::vector<float> fg_depth;        // depth on the foreground, 1e9 elsewhere (inside the region)
  std::vector<float> row_min;         // a ring of rows: the least foreground depth within free_margin_px along each (around the foreground)
  std::vector<glm::ivec2> finish;     // per row: [x0, x1) of the last pass (dropouts, the free margin, packing)
  std::vector<glm::ivec2> ranges, unions;  // per row: a pass's ranges, and their unions over the rows around
  std::vector<int32_t> bounds;        // the unions' scratch
};

// Fetches the packed words of the region around the foreground into the cache, for a stage
// that looks them up at scattered pixels after other stages ran (integration, the texture's
// centroid weights).
void prefetch_packed(const SensorMaps& maps);

// C_d->tsdf along each pixel's ray at one downsampling scale: for a fixed pixel the volume is
// linear in depth (its nodes lie on the pixel's ray), so p(z) = origin + z * direction,
// sampled from the volume once per pixel instead of once per pixel and frame.
struct PixelRays {
  int scale = 0;
  int width = 0, height = 0;
  float z_min = 0, z_max = 0;        // the volume's depth domain
  // The ray of pixel i is origin + z direction: origin is C_d->tsdf(u, v, 0) extrapolated
  // along it. Through a camera centre (any lens distortion, as the calibration volumes model
  // it) every pixel's origin is the same point up to rounding; when they all lie within
  // kCommonOriginTolerance of their mean, that mean is `common_origin` and the per-pixel
  // origins are not kept (the points pass then reads half the bytes).
  static constexpr float kCommonOriginTolerance = 1e-5f;  // m
  bool has_common_origin = false;
  glm::vec3 common_origin{0.f};
  std::vector<float> origin[3];      // per pixel, by component (empty with a common origin)
  std::vector<float> direction[3];   // d C_d->tsdf / dz, by component
  // The depths in whole millimetres between which the pixel's ray runs inside the volume above
  // the floor clip (lo > hi when it never does): the foreground test reads 4 bytes per pixel.
  std::vector<uint16_t> inside_lo, inside_hi;
  // Per row and run of 16 pixels from x = 0 (a row has ceil(width / 16)): the largest inside_hi.
  std::vector<uint16_t> inside_hi16;
};
void build_pixel_rays(const SensorCalibration& cal, int full_width, int full_height, int scale, const Box3& volume,
                      float floor_clip_m, PixelRays& out);

// Processes one sensor's depth image. Buffers in `out` are reused (no allocation once sized).
void process_depth(const DepthImage& depth, const SensorModel& sensor, const PixelRays& rays, const ImageParams& params,
                   SensorMaps& out);

// Adds every foreground point to the count of its brick, and to the neighbouring bricks whose
// face lies within `margin` (so cubes across brick faces near the surface have both sides).
// The codes (brick, and the faces within the margin) vectorized over each row's span, the
// points gathered per brick and face code, and each such pair then counted once into the
// brick and its neighbours. `touched` (if given) receives every brick whose count leaves 0.
// `octants` (if given, per brick) gets the octants (bit ox + 2 oy + 4 oz of the 5^3-voxel
// octants) the points reach within the margin: a cube with a crossing has the surface within
// half a voxel of it, so it lies in those octants (or across their faces, where both are
// reached). count_occupancy_points is the same count point by point (the reference).
struct OccupancyScratch {
  std::vector<uint32_t> row;          // a row's brick codes, its reached octants, and its runs of equal codes
  std::vector<int32_t> slot_of;       // per brick (and one for no brick): its slot in this call; -1 (every entry) between calls
  std::vector<int32_t> slot_brick;    // per slot: its brick
  std::vector<uint32_t> tally;        // per slot x 64 face codes: its points x 256 | the octants they reach
  bool vector_runs = true;            // runs of equal codes found in vector registers where the CPU has AVX-512 (off: point by point; the same counts)
};
void count_occupancy(const SensorMaps& maps, const BrickGrid& grid, float margin, std::vector<uint32_t>& counts,
                     OccupancyScratch& scratch, std::vector<int32_t>* touched = nullptr, std::vector<uint8_t>* octants = nullptr);
void count_occupancy_points(const SensorMaps& maps, const BrickGrid& grid, float margin, std::vector<uint32_t>& counts,
                            std::vector<uint8_t>* octants = nullptr);

// Colour at the texture level of detail: a box filter over scale x scale blocks.
void downsample_color(const ColorImage& in, int scale, ColorImage& out);
// The same for the output pixels [x0, x1) x [y0, y1) only (clamped to the level's size), into
// `out` of the level's size (resized if it is not; the other pixels are left as they are).
void downsample_color_region(const ColorImage& in, int scale, int x0, int y0, int x1, int y1, ColorImage& out);

}  // namespace tp
