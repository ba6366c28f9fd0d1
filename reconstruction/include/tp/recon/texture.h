// Pre-blended, masked textures (section 4.6, Algorithm 1). Each triangle of the extracted
// surface is assigned to the sensor with the highest weight at its centroid (quality /
// (distance + eps), where the triangle's front faces the sensor and the sensor's processed
// depth agrees with the surface within the TSDF limit); the colours of every sensor that sees it are blended with the normalized
// weights and written into the best sensor's texture over the triangle's footprint, rasterized
// in that sensor's colour image (through C_tsdf->c) at the texture level of detail. Texels no
// triangle uses stay empty, so each visible surface point is stored once. Triangles are grouped
// by sensor, so a client knows each triangle's texture without texture coordinates.
//
// A triangle no sensor sees (its centroid agrees with no depth map) falls back, among the
// sensors whose colour image contains its centroid, to the one whose depth map holds the
// nearest surface in front of it (the inner side of an arm, filled where no sensor saw, takes
// the colour of the arm that hides it), else to the one facing it most; colour taken from that
// sensor alone. When no colour image contains it, it keeps sensor 0 and gets no texels.
#pragma once

#include <memory>
#include <vector>

#include "tp/calib/calibration_volumes.h"
#include "tp/capture/frame.h"
#include "tp/core/raster.h"
#include "tp/recon/image_processing.h"
#include "tp/recon/reconstructor.h"

namespace tp {

struct TextureParams {
  float weight_epsilon_m = 0.1f;  // eps of get_weight in Algorithm 1
  float agree_m = 0.03f;          // |depth - z| under this: the sensor sees the surface (the TSDF limit)
  int max_scale = 8;              // coarsest colour downsampling
  // The texels of small triangles (the box of their texels under 4 x 4) blended across texels
  // at once; off, one by one as those of larger triangles (the reference: the same bytes).
  bool vector_blend = true;
  // Where the CPU has AVX-512, the lists the weights and the raster compact (the triangles
  // facing a sensor, the small triangles' texels, those a sensor blends into) made by
  // compressing in vector registers; off, one element at a time (the reference: the same lists,
  // the same bytes).
  bool simd_compaction = true;
  // Below texture level 1, the colour downsampled only where the frame's triangles read it;
  // off, over the whole image (the reference: the same bytes).
  bool color_where_read = true;
  // A triangle no depth map agrees with takes the sensor whose depth map holds the nearest
  // surface in front of it (what hides it, most likely the same body part), else the one facing
  // it most; off, always the one facing it most (the reference).
  bool fallback_to_hiding = true;
  // With four sensors (the default rig), each triangle's best sensor, normalized weights and
  // blending sensors in one pass over the triangles; off, or for another count, a pass per
  // sensor (the reference: the same values).
  bool one_pass_weights = true;
};

// Texels [x0, x1) x [y0, y1) of a sensor's texture; empty when x1 <= x0.
struct TexelBox {
  int x0 = 0, y0 = 0, x1 = 0, y1 = 0;
  bool empty() const { return x1 <= x0 || y1 <= y0; }
  int width() const { return empty() ? 0 : x1 - x0; }
  int height() const { return empty() ? 0 : y1 - y0; }
};

struct BlendedTexture {
  int sensor = 0;
  int width = 0, height = 0;          // the colour image at the texture level of detail
  TexelBox box;                       // tight box of the texels triangles wrote
  uint32_t first_triangle = 0, triangle_count = 0;
  ColorImage image;                   // width x height; meaningful where `used`
  std::vector<uint8_t> used;          // width x height: 1 where a triangle wrote the texel
};

// The avatar as it goes to the encoder: the geometry in canonical order (triangles grouped by
// sensor; the reconstructor's vertices in the order of their edges, as the grid payload's
// canonical mesh has them, any other mesh's numbered in order of first use, as the mesh
// payload's) and one texture per sensor.
struct TexturedAvatar {
  AvatarGeometry geometry;
  int texture_scale = 1;              // colour downsampling factor of the textures
  std::vector<BlendedTexture> textures;
  uint32_t fallback_triangles = 0;    // triangles no depth map agreed with (see above)
  uint32_t untextured_triangles = 0;  // of those, the ones no colour image contains
  uint32_t triangles_weighed = 0;     // triangles whose weights were made (not kept from the last frame)
  uint64_t texels_written = 0;
  double ms = 0;
  // build()'s parts, ms: step 1 (the input checked, each triangle's weights with the
  // centroids' depth projections), the vertices' texel projections (and below texture level 1
  // the colour where they fall), step 2 (grouping by sensor; a mesh without a grid's vertices
  // renumbered) and step 3 (raster and blend).
  struct Phases {
    double weigh = 0, texels = 0, group = 0, raster = 0;
  } phases;
};

// Colour downsampling factor for a texture level of detail.
int texture_scale_for(float texture_lod, int max_scale);

// Renumbers vertices in order of first use by the triangles (unused vertices dropped).
void canonicalize_vertices(AvatarGeometry& g);

// The indices i of [0, n) whose bits[i] meet `bit`, in order, into pick, and their points (3
// floats each) into at unless points is null; returns how many (pick and at hold kPickSlack
// entries more than n). With `simd`, 16 at a time in AVX-512 registers where the CPU has them.
constexpr size_t kPickSlack = 16;
typedef int (*PickPointsFn)(const uint32_t* bits, const float* points, int n, uint32_t bit, int32_t* pick, float* at);
PickPointsFn pick_points_for(bool simd);

// Each triangle's sensor from the textures' triangle ranges (0 where no range covers it, and
// for ranges that do not fit the triangles or name no byte-sized sensor).
void triangle_sensors(const TexturedAvatar& avatar, std::vector<uint8_t>& out);

class TextureBuilder {
 public:
  TextureBuilder(SensorRig rig, std::shared_ptr<const CalibrationSet> calibration, TextureParams params = {});

  // `maps` are the reconstructor's per-sensor maps of the same frame (depth and quality at the
  // geometry level). Buffers are reused from frame to frame.
  Status build(const AvatarGeometry& geometry, const CaptureFrame& frame, const std::vector<const SensorMaps*>& maps,
               TexturedAvatar& out);

  // What of build() depends only on the triangles and the capture (each triangle's weights,
  // the corners' projections), ahead of the feedback: for the reconstructor's geometry of a
  // new capture from the last frame's eyes. A following build() of the same vertex generation
  // weighs only the triangles this one did not see.
  Status prepare(const AvatarGeometry& geometry, const CaptureFrame& frame, const std::vector<const SensorMaps*>& maps);

  typedef tp::PickPointsFn PickPointsFn;

 private:
  SensorRig rig_;
  std::shared_ptr<const CalibrationSet> cal_;
  TextureParams params_;
  std::vector<ColorImage> scaled_;         // per sensor, colour at the texture level (scale > 1)
  struct ScaledKey {                       // the capture and scale scaled_ holds
    uint64_t index = 0;
    int64_t timestamp_us = 0;
    const void* color = nullptr;
    int scale = 0;
    bool operator==(const ScaledKey& o) const {
      return color && index == o.index && timestamp_us == o.timestamp_us && color == o.color && scale == o.scale;
    }
  };
  ScaledKey scaled_key_;
  std::vector<TexelBox> scaled_box_;       // per sensor, the blocks of scaled_ filled for scaled_key_
  void fill_scaled_color(const CaptureFrame& frame, int scale);
  double weigh_ms_ = 0, texels_ms_ = 0;    // weigh_frame's parts (TexturedAvatar::Phases)
  // Step 1's result for a list of triangles.
  struct TriangleWeights {
    std::vector<uint8_t> assigned;         // the sensor whose texture holds it
    std::vector<float> weights;            // per triangle x sensor, normalized
    std::vector<uint32_t> blend;           // bit s = sensor s blends into it (past 32: all)
    std::vector<uint8_t> flags;            // kFallback, kUntextured
  };
  void weigh(const AvatarGeometry& geometry, const glm::uvec3* tris, size_t nt, const std::vector<const SensorMaps*>& maps,
             const std::vector<const ColorImage*>& color, int scale, TriangleWeights& out);
  Status weigh_frame(const AvatarGeometry& geometry, const CaptureFrame& frame, const std::vector<const SensorMaps*>& maps,
                     std::vector<const ColorImage*>& color, int& scale);
  TriangleWeights frame_;                  // of this frame's triangles
  uint32_t weighed_ = 0;                   // how many of them were weighed (not kept)
  TriangleWeights fresh_;                  // of the ones not kept
  // Kept per source triangle (AvatarGeometry::triangle_source) for one vertex generation,
  // capture and texture scale.
  struct TriangleCacheKey {
    uint64_t generation = 0, frame_index = 0;
    int64_t timestamp_us = 0;
    int scale = 0;
    uint32_t source_triangles = 0;
    bool operator==(const TriangleCacheKey& o) const {
      return generation == o.generation && frame_index == o.frame_index && timestamp_us == o.timestamp_us && scale == o.scale &&
             source_triangles == o.source_triangles;
    }
  };
  TriangleCacheKey tri_key_;
  // A new key's weights stay in frame_ (in that frame's order) with their sources, and go into
  // the cache by source only when a later frame of the key reads it (a new capture every frame
  // never does: the scattered writes cost it 0.3 ms in mode I).
  bool tri_pending_ = false;
  std::vector<uint32_t> tri_pending_source_;
  std::vector<uint8_t> tc_known_, tc_assigned_, tc_flags_;
  std::vector<uint32_t> tc_blend_;
  std::vector<float> tc_weights_;
  std::vector<glm::uvec3> new_tris_;
  std::vector<uint32_t> new_index_;
  std::vector<float> sensor_weight_;       // per sensor x triangle: the weight before normalizing
  std::vector<uint32_t> order_;
  std::vector<uint32_t> remap_;            // step 2's vertex renumbering
  std::vector<float> weight_sum_, best_weight_;  // per triangle (the sum becomes 1 / sum)
  std::vector<int> best_sensor_;           // per triangle, -1: no sensor sees it
  std::vector<float> weight_scratch_;      // centroid_weights: C_tsdf->d at the centroids, and the weights (4 floats a triangle)
  std::vector<glm::vec2> vertex_texel_;     // per vertex x sensor: texel at the texture level
  std::vector<float> point_samples_;
  std::vector<uint32_t> vertex_need_;      // per vertex: bit s = some triangle of it needs sensor s's projection
  std::vector<uint32_t> needed_;           // scratch: the vertices one sensor samples, and their positions
  std::vector<glm::vec3> needed_pos_;      // (in weigh: the centroids of the triangles facing one sensor)
  PickPointsFn pick_points_;               // (AVX-512 where the CPU has it and simd_compaction is on)
  Box3 mesh_box_;                        // this frame's vertices' box
  std::vector<uint32_t> facing_;           // per triangle: bit s = its front faces sensor s
  std::vector<int32_t> facing_pick_;       // the triangles facing one sensor
  void sample_needed(const VolumeView& view, const AvatarGeometry& g, size_t s, size_t ns, glm::vec2* texel, int scale);
  // Projections of the vertices of one vertex generation (AvatarGeometry::vertex_generation),
  // by source id: per source vertex and sensor, C_tsdf->c as a homogeneous pixel, and bit s
  // where it is known. At most 16 sensors.
  uint64_t cache_generation_ = 0;
  std::vector<uint32_t> cache_bits_;
  uint32_t cache_any_ = 0;                 // the bits some vertex of the generation has
  std::vector<glm::vec3> cache_c_;         // at source * ns + s
  // The same deferred: a generation's first projections of sensor s, at pending_[s], are
  // written into the cache by source when a later frame of the generation looks one up
  // (flush_pending).
  struct PendingSamples {
    bool pending = false;
    std::vector<uint32_t> source;
    std::vector<float> samples;  // x, y, z rows of source.size() each
  };
  std::vector<PendingSamples> pending_;
  void flush_pending(size_t s, size_t ns);
  std::vector<glm::vec3> face_normal_;     // per triangle, unnormalized, counter-clockwise front
  std::vector<glm::vec3> face_centroid_;   // per triangle
  std::vector<uint32_t> fallback_;         // the triangles no depth map agrees with, their centroids,
  std::vector<glm::vec3> fallback_pos_;    // and per such triangle the fallback's two candidates so far
  std::vector<float> fallback_facing_, fallback_gap_;
  std::vector<int> fallback_best_, fallback_hidden_;
};

// The texture coordinate of a volume point in sensor s's texture of the given size and scale:
// texel units (x right, y down; texel centres at + 0.5).
// Full-resolution pixel centres lie at integers, so texel x spans [x, x + 1) here.
// The same from a sampled homogeneous colour pixel (u z, v z, z) (see sample_points).
TP_HD glm::vec2 texel_from_homogeneous(float hx, float hy, float hz, int scale) {
  const float iz = hz > 1e-6f ? 1.f / hz : 0.f;  // behind the camera: pixel (0, 0), as lookup_pixel
  return glm::vec2(hx * iz + 0.5f, hy * iz + 0.5f) / float(scale);
}

TP_HD glm::vec2 texel_of(const VolumeView& tsdf_to_c, glm::vec3 p, int scale) {
  const glm::vec3 c = lookup_volume_to_pixel(tsdf_to_c, p);  // (u, v, z); z <= 0 behind the camera
  return glm::vec2(c.x + 0.5f, c.y + 0.5f) / float(scale);
}

}  // namespace tp
