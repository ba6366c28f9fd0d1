// The avatar codec (section 4.7): what a site server sends per frame and what a client
// rebuilds from it. Geometry from the reconstructor: its grid's bits, which the decoder turns
// into the identical mesh with the reconstructor's own cube pass (encode_grid_geometry, TPM4);
// any other mesh: positions quantized to 16 bits per axis over the mesh's tight box (65535
// steps), the indexed mesh in canonical order (triangles grouped by sensor, vertices in order of
// first use), per-axis deltas and first-use index codes, byte planes, zstd (TPG2). Textures:
// each sensor's tight box of pre-blended texels with a padded ring of one texel, the other
// empty texels filled from their row, JPEG
// (libjpeg-turbo). The decoder returns positions, indices, each triangle's sensor, texture
// coordinates from C_tsdf->c (the calibration is sent once per connection) and the decoded
// texture regions placed in per-sensor textures. Layout: docs/formats.md.
#pragma once

#include <vector>

#include "tp/calib/calibration_volumes.h"
#include "tp/core/file_io.h"
#include "tp/core/parallel.h"
#include "tp/recon/texture.h"

namespace tp {

struct CodecParams {
  int zstd_level = 1;  // geometry: level 1 encodes ~1 ms faster than 3 for 44k triangles at ~2 % more bytes (docs/measuring.md)
  int jpeg_quality = 90;
  // Textures: only the squares of the box that hold written texels (or lie within one texel
  // of one: what bilinear sampling reads) are sent, packed into an atlas; the whole box when
  // those cover more than `whole_box_fraction` of it, or with tiles off.
  bool tiles = true;
  float whole_box_fraction = 0.85f;
  // The ring of texels around the written ones filled from them (pad_written_texels), so
  // sampling at a triangle's edge reads its neighbourhood's colour; off, the row fill (the
  // texels past a triangle whose neighbour went to another sensor: colours from anywhere in
  // the row).
  bool pad_texels = true;
  // Where the CPU has AVX-512 (with BW, VL and CD), the padded and filled rows made 16 texels at
  // a time in vector registers; off, texel by texel and run by run (the reference: the same bytes).
  bool simd_texels = true;
  // Pre-blended texels change colour from triangle to triangle: full-resolution chroma keeps
  // them within the JPEG tolerance (PSNR > 35 dB at quality 90) at ~1.3x the bytes of 4:2:0.
  bool subsample_chroma = false;
  // Geometry from the reconstructor: its grid's bits instead of the mesh (encode_grid_geometry:
  // a third to a quarter of the bytes); off, or for any other mesh, the mesh itself.
  bool grid_geometry = true;
  // The grid payload's encoder runs the decoder's cube pass and sends the grid only if its
  // mesh is the avatar's (encode_grid_geometry's check_mesh; ~1 ms in mode I). Off, the order
  // and the vertices' sources are checked, and the corners are the reconstructor's.
  bool check_grid_mesh = false;
};

struct EncodedTexture {
  int sensor = 0;
  int width = 0, height = 0;  // the sensor's texture size at the texture level
  TexelBox box;               // the encoded region
  uint32_t first_triangle = 0, triangle_count = 0;
  // tile = 0: `jpeg` is the whole box (box.width() x box.height() RGB; empty when the box is).
  // tile > 0: the box is cut into tile x tile squares from its corner, `tile_mask` has a bit per
  // square (row-major, least significant bit first) for those sent, and `jpeg` is an atlas of
  // the sent squares in mask order, kAtlasTiles to a row (docs/formats.md).
  int tile = 0;
  Bytes tile_mask;
  Bytes jpeg;
};

// Squares per atlas row.
constexpr int kAtlasTiles = 32;
// The atlas of `tiles` squares of side `tile`: width and height in texels.
inline int atlas_width(int tiles, int tile) { return tile * (tiles < kAtlasTiles ? tiles : kAtlasTiles); }
inline int atlas_height(int tiles, int tile) { return tile * ((tiles + kAtlasTiles - 1) / kAtlasTiles); }

struct EncodedAvatar {
  Box3 quantization_box;
  uint32_t vertex_count = 0, triangle_count = 0;
  int texture_scale = 1;
  Bytes geometry;
  bool grid_geometry = false;  // `geometry` is a grid payload (TPM4), else the mesh (TPG2)
  std::vector<EncodedTexture> textures;
  double geometry_ms = 0, texture_ms = 0;  // encode times
  size_t texture_bytes() const;
};

// Geometry alone. The mesh must be canonical (vertices in order of first use; see
// canonicalize_vertices): otherwise an error.
Result<Bytes> encode_geometry(const std::vector<glm::vec3>& positions, const std::vector<glm::uvec3>& triangles, int zstd_level,
                              Box3* quantization_box = nullptr);
// Either payload (the mesh, or encode_grid_geometry's grid); a grid payload also gives each
// triangle's sensor (`triangle_sensor`, if given; cleared for a mesh payload, which has none).
Status decode_geometry(const uint8_t* data, size_t size, std::vector<glm::vec3>& positions, std::vector<glm::uvec3>& triangles,
                       Box3* quantization_box = nullptr, std::vector<uint8_t>* triangle_sensor = nullptr);

// The grid payload (TPM4, docs/formats.md): the reconstructor's mesh is marching cubes over
// its visible bricks' rows of "negative" and "integrated" bits (geometry.grid), so it sends
// those, which of the cubes' triangles passed the back-face test, each kept triangle's sensor
// (the canonical order follows from them) and each vertex's step along its grid edge, fine
// enough to be as precise as 16 bits per axis over the mesh's box. `geometry` must be the
// canonical mesh the grid gives for those triangles (triangle_source, and triangle_sensor per
// triangle: what TextureBuilder makes): otherwise an error (and encode_avatar sends the mesh).
// With each vertex's id among the grid's edge vertices (geometry.vertex_source, which the
// reconstructor and TextureBuilder keep) the order is checked on the mesh and the triangles'
// corners are taken as the reconstructor's cube pass made them; with check_mesh, or without
// vertex sources, the decoder's cube pass runs and its mesh must equal this one (~1 ms more
// in mode I). At most kMaxGridBricks bricks.
constexpr int kMaxGridBricks = 4096;
Result<Bytes> encode_grid_geometry(const AvatarGeometry& geometry, const std::vector<uint8_t>& triangle_sensor, int zstd_level,
                                   Box3* quantization_box = nullptr, bool check_mesh = false);
Status decode_grid_geometry(const uint8_t* data, size_t size, std::vector<glm::vec3>& positions, std::vector<glm::uvec3>& triangles,
                            std::vector<uint8_t>& triangle_sensor, Box3* quantization_box = nullptr);
bool is_grid_geometry(const uint8_t* data, size_t size);

// The whole avatar; textures are encoded in parallel on `pool` when given. The avatar is not
// changed: each texture's texels go to the JPEG as pad_written_texels and then
// fill_empty_texels would leave them, made row by row (only the sent squares' rows kept).
Status encode_avatar(const TexturedAvatar& avatar, const CodecParams& params, EncodedAvatar& out, ThreadPool* pool = nullptr);

// The padding the encoder does first (CodecParams::pad_texels): every empty texel with a
// written one among its eight neighbours takes the colour of the first of them in the order
// left, right, above, below, above left, above right, below left, below right, and counts as
// written; the box grows by one texel within the image.
void pad_written_texels(BlendedTexture& t);

// The filling it does then: inside the box, every empty texel takes the colour of the
// nearest written texel to its left in its row (texels left of a row's first written one: that
// one); rows with none copy the row above (above the first written row: that row).
void fill_empty_texels(BlendedTexture& t);

struct DecodedAvatar {
  std::vector<glm::vec3> positions;
  std::vector<glm::uvec3> triangles;
  std::vector<uint8_t> triangle_sensor;   // per triangle
  std::vector<glm::vec2> corner_uv;       // 3 per triangle: [0, 1]^2 in its sensor's texture (y down)
  std::vector<ColorImage> textures;       // per sensor (calibration order), decoded box placed, rest black
  std::vector<TexelBox> boxes;            // per sensor
  double geometry_ms = 0, texture_ms = 0;
};

// Checks everything against the calibration (sensor ids, texture sizes, boxes, triangle
// ranges covering every triangle once) and returns a clear error on any mismatch or corrupt
// payload; never reads out of bounds.
Status decode_avatar(const EncodedAvatar& in, const CalibrationSet& calibration, DecodedAvatar& out, ThreadPool* pool = nullptr);

}  // namespace tp
