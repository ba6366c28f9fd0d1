// Known answers for pre-blended textures (4.6) and the avatar codec (4.7): the default figure
// through reconstruction, pre-blending, encoding and decoding, against its true surface colour;
// round-trip precision; and bad payloads, which must give errors, never crashes.
#include <gtest/gtest.h>

#include <array>
#include <cmath>
#include <cstring>
#include <map>
#include <random>
#include <tuple>
#include <glm/gtc/matrix_transform.hpp>

#include "mesh_distance.h"
#include "tp/capture/synth.h"
#include "tp/recon/eye_views.h"
#include "tp/codec/avatar_codec.h"
#include "tp/core/bytes.h"
#include "tp/core/image_codec.h"
#include "wire/avatar_wire.h"

namespace tp {
namespace {

struct Pipeline {
  std::unique_ptr<SynthSource> src;
  std::shared_ptr<CalibrationSet> cal;
  CaptureFrame frame;
  std::unique_ptr<Reconstructor> rec;
  AvatarGeometry geometry;
  TexturedAvatar textured;
  EncodedAvatar encoded;
  DecodedAvatar decoded;
};

// The default figure, noiseless, seen in mode I by a viewer in front of it.
const Pipeline& pipeline() {
  static Pipeline* p = [] {
    auto* q = new Pipeline;
    SynthOptions o;
    o.depth_noise.enabled = false;
    o.color_noise_sigma = 0.f;
    auto src = SynthSource::create(o);
    EXPECT_TRUE(src.ok());
    q->src = std::move(*src);
    EXPECT_TRUE(q->src->render(0, q->frame).ok());
    q->cal = std::make_shared<CalibrationSet>(build_calibration(q->src->rig()));
    q->rec = std::make_unique<Reconstructor>(q->src->rig(), q->cal);
    DisplayParams mono;
    mono.eye_separation_m = 0.f;
    const ViewFeedback f = make_feedback(1, 0, {user_eyes(0, scene_from_head_look_at({0, -2.5f, 1.5f}, {0, 0, 1}), mono)}, ReconstructionMode::kI);
    FrameStats st;
    EXPECT_TRUE(q->rec->run(q->frame, f, glm::mat4(1.f), {}, q->geometry, st).ok());
    TextureBuilder tb(q->src->rig(), q->cal);
    std::vector<const SensorMaps*> maps;
    for (size_t s = 0; s < q->src->rig().sensors.size(); ++s) maps.push_back(&q->rec->sensor_maps(s));
    Status ok = tb.build(q->geometry, q->frame, maps, q->textured);
    EXPECT_TRUE(ok.ok()) << ok.message();
    ok = encode_avatar(q->textured, CodecParams{}, q->encoded);
    EXPECT_TRUE(ok.ok()) << ok.message();
    ok = decode_avatar(q->encoded, *q->cal, q->decoded);
    EXPECT_TRUE(ok.ok()) << ok.message();
    return q;
  }();
  return *p;
}

TEST(AvatarCodec, EmptyTexelsTakeTheNearestWrittenOneToTheirLeft) {
  // A 40 x 6 texture, box [2, 38) x [1, 5): row 1 has nothing, row 2 texels at 5 (red) and at
  // 20..29 (a ramp), row 3 one at 37 (blue), row 4 nothing.
  BlendedTexture t;
  t.width = 40, t.height = 6;
  t.image.resize(40, 6, 3);
  t.used.assign(40 * 6, 0);
  std::memset(t.image.data.data(), 77, t.image.data.size());  // what empty texels held before
  auto put = [&](int x, int y, uint8_t r, uint8_t g, uint8_t b) {
    uint8_t* p = &t.image.data[(size_t(y) * 40 + x) * 3];
    p[0] = r, p[1] = g, p[2] = b;
    t.used[size_t(y) * 40 + x] = 1;
  };
  put(5, 2, 255, 0, 0);
  for (int x = 20; x < 30; ++x) put(x, 2, uint8_t(x), uint8_t(2 * x), 9);
  put(37, 3, 0, 0, 255);
  t.box = {2, 1, 38, 5};
  fill_empty_texels(t);
  auto at = [&](int x, int y) {
    const uint8_t* p = &t.image.data[(size_t(y) * 40 + x) * 3];
    return glm::ivec3(p[0], p[1], p[2]);
  };
  for (int x = 2; x < 38; ++x) {
    const glm::ivec3 row2 = x < 20 ? glm::ivec3(255, 0, 0) : (x < 30 ? glm::ivec3(x, 2 * x, 9) : glm::ivec3(29, 58, 9));
    EXPECT_EQ(at(x, 2), row2) << x;
    EXPECT_EQ(at(x, 1), row2) << x << ": above the first written row, that row";
    EXPECT_EQ(at(x, 3), glm::ivec3(0, 0, 255)) << x << ": left of the row's only texel, that texel";
    EXPECT_EQ(at(x, 4), glm::ivec3(0, 0, 255)) << x << ": an empty row copies the one above";
  }
  EXPECT_EQ(at(1, 2), glm::ivec3(77)) << "outside the box: untouched";
  EXPECT_EQ(at(38, 3), glm::ivec3(77));
  EXPECT_EQ(at(10, 0), glm::ivec3(77));
}

// The encoder makes the texels the JPEG gets row by row and leaves the textures as they are:
// the box sent whole is, byte for byte, the JPEG of the texture padded (pad_written_texels) and
// filled (fill_empty_texels), with and without the ring, with both chroma samplings, from the
// AVX-512 rows and the plain ones, and for boxes that are not tight (rows and columns without a
// written texel on every side).
TEST(AvatarCodec, TheEncoderSendsThePaddedAndFilledTexels) {
  const Pipeline& p = pipeline();
  TexturedAvatar loose = p.textured;
  for (BlendedTexture& t : loose.textures)
    if (!t.box.empty()) t.box = {std::max(0, t.box.x0 - 5), std::max(0, t.box.y0 - 3), std::min(t.width, t.box.x1 + 4), std::min(t.height, t.box.y1 + 6)};
  int cases = 0;
  for (const TexturedAvatar* in : {&p.textured, static_cast<const TexturedAvatar*>(&loose)})
    for (bool pad : {true, false})
      for (bool chroma : {false, true})
        for (bool simd : {true, false}) {
          CodecParams whole;
          whole.tiles = false, whole.pad_texels = pad, whole.subsample_chroma = chroma, whole.simd_texels = simd;
          const TexturedAvatar before = *in;
          EncodedAvatar e;
          ASSERT_TRUE(encode_avatar(*in, whole, e).ok());
          for (size_t s = 0; s < in->textures.size(); ++s) {
            const BlendedTexture& t = in->textures[s];
            ASSERT_EQ(t.image.data, before.textures[s].image.data) << "the encoder changed a texture";
            ASSERT_EQ(t.used, before.textures[s].used);
            ASSERT_EQ(t.box.x0, before.textures[s].box.x0);
            if (t.box.empty()) continue;
            BlendedTexture ref = t;
            if (pad) pad_written_texels(ref);
            fill_empty_texels(ref);
            const TexelBox& b = ref.box;
            ASSERT_EQ(e.textures[s].box.x0, b.x0);
            ASSERT_EQ(e.textures[s].box.y1, b.y1);
            auto j = encode_jpeg(&ref.image.data[(size_t(b.y0) * ref.width + b.x0) * 3], b.width(), b.height(), ref.width * 3, whole.jpeg_quality, chroma);
            ASSERT_TRUE(j.ok());
            EXPECT_EQ(*j, e.textures[s].jpeg) << "sensor " << s << (in == &loose ? ", loose box" : "") << (pad ? ", padded" : "") << (chroma ? ", 4:2:0" : "")
                                         << (simd ? "" : ", plain rows");
            ++cases;
          }
        }
  EXPECT_GE(cases, 16 * 3);
}

// The atlas of sent squares (both fills: the AVX-512 rows make only the sent squares' columns)
// byte for byte against one cut here from the reference padded and filled texture: the squares
// in mask order, kAtlasTiles to a row, an edge square's texels past the box repeating its last
// column and row, the slots past the last square black. Returns how many atlases it compared.
int expect_reference_atlases(const TexturedAvatar& in) {
  int atlases = 0;
  for (bool pad : {true, false})
    for (bool chroma : {false, true})
      for (bool simd : {true, false}) {
        CodecParams cp;
        cp.pad_texels = pad, cp.subsample_chroma = chroma, cp.simd_texels = simd;
        cp.whole_box_fraction = 1.f;  // (always the atlas when a square is left out)
        EncodedAvatar e;
        EXPECT_TRUE(encode_avatar(in, cp, e).ok());
        for (size_t s = 0; s < e.textures.size() && s < in.textures.size(); ++s) {
          const EncodedTexture& et = e.textures[s];
          if (et.tile == 0) continue;
          BlendedTexture ref = in.textures[s];
          if (pad) pad_written_texels(ref);
          fill_empty_texels(ref);
          const TexelBox b = ref.box;
          EXPECT_TRUE(et.box.x0 == b.x0 && et.box.y0 == b.y0 && et.box.x1 == b.x1 && et.box.y1 == b.y1);
          const int tile = et.tile, tiles_x = (b.width() + tile - 1) / tile, tiles_y = (b.height() + tile - 1) / tile;
          std::vector<int> sent;
          for (int i = 0; i < tiles_x * tiles_y; ++i)
            if (et.tile_mask[size_t(i) / 8] >> (i % 8) & 1) sent.push_back(i);
          if (sent.empty()) continue;
          const int aw = atlas_width(int(sent.size()), tile), ah = atlas_height(int(sent.size()), tile);
          std::vector<uint8_t> atlas(size_t(aw) * ah * 3, 0);
          for (size_t k = 0; k < sent.size(); ++k)
            for (int y = 0; y < tile; ++y)
              for (int x = 0; x < tile; ++x) {
                const int bx = std::min(b.x0 + (sent[k] % tiles_x) * tile + x, b.x1 - 1), by = std::min(b.y0 + (sent[k] / tiles_x) * tile + y, b.y1 - 1);
                const int ax = int(k % kAtlasTiles) * tile + x, ay = int(k / kAtlasTiles) * tile + y;
                std::memcpy(&atlas[(size_t(ay) * aw + ax) * 3], &ref.image.data[(size_t(by) * ref.width + bx) * 3], 3);
              }
          auto j = encode_jpeg(atlas.data(), aw, ah, aw * 3, cp.jpeg_quality, chroma);
          EXPECT_TRUE(j.ok());
          if (j.ok()) {
            EXPECT_EQ(*j, et.jpeg) << "sensor " << s << (pad ? ", padded" : "") << (chroma ? ", 4:2:0" : "") << (simd ? "" : ", plain rows");
          }
          ++atlases;
        }
      }
  return atlases;
}

TEST(AvatarCodec, TheAtlasHoldsTheSentSquaresOfTheFilledTexture) {
  EXPECT_GE(expect_reference_atlases(pipeline().textured), 8 * 3);
}

// Two patches far apart: the empty rows between them copy the last row above them, in a row of
// squares whose sent squares (under the lower patch) that row's own squares do not cover.
TEST(AvatarCodec, TheAtlasHoldsEmptyRowsCopiedAcrossRowsOfSquares) {
  TexturedAvatar a;
  BlendedTexture& t = a.textures.emplace_back();
  t.width = 160, t.height = 48;
  t.image.resize(160, 48, 3);
  t.used.assign(160 * 48, 0);
  for (size_t i = 0; i < t.image.data.size(); ++i) t.image.data[i] = uint8_t(i * 37 % 251);
  for (int y = 2; y < 5; ++y)
    for (int x = 3; x < 20; ++x) t.used[size_t(y) * 160 + x] = 1;
  for (int y = 28; y < 31; ++y)
    for (int x = 120; x < 135; ++x) t.used[size_t(y) * 160 + x] = 1;
  t.box = {3, 2, 135, 31};
  EXPECT_GE(expect_reference_atlases(a), 8);
}

TEST(AvatarCodec, PaddingGivesTheRingTheColourOfAWrittenNeighbour) {
  // A 12 x 8 texture: a 2 x 2 block at x 3..4, y 3..4 and one texel in the top right corner.
  BlendedTexture t;
  t.width = 12, t.height = 8;
  t.image.resize(12, 8, 3);
  t.used.assign(12 * 8, 0);
  std::memset(t.image.data.data(), 77, t.image.data.size());
  auto colour = [&](int x, int y) {
    const uint8_t* p = &t.image.data[(size_t(y) * 12 + x) * 3];
    return glm::ivec3(p[0], p[1], p[2]);
  };
  auto put = [&](int x, int y, int r, int g, int b) {
    uint8_t* p = &t.image.data[(size_t(y) * 12 + x) * 3];
    p[0] = uint8_t(r), p[1] = uint8_t(g), p[2] = uint8_t(b);
    t.used[size_t(y) * 12 + x] = 1;
  };
  put(3, 3, 10, 0, 0), put(4, 3, 20, 0, 0), put(3, 4, 30, 0, 0), put(4, 4, 40, 0, 0);
  put(11, 0, 0, 0, 250);
  t.box = {3, 0, 12, 5};
  const BlendedTexture before = t;
  pad_written_texels(t);
  EXPECT_EQ(t.box.x0, 2);
  EXPECT_EQ(t.box.y0, 0) << "grown, within the image";
  EXPECT_EQ(t.box.x1, 12);
  EXPECT_EQ(t.box.y1, 6);
  // Known answers: the first written neighbour in the order left, right, above, below, then
  // above left, above right, below left, below right.
  EXPECT_EQ(colour(2, 3), glm::ivec3(10, 0, 0)) << "right";
  EXPECT_EQ(colour(5, 4), glm::ivec3(40, 0, 0)) << "left";
  EXPECT_EQ(colour(3, 2), glm::ivec3(10, 0, 0)) << "below";
  EXPECT_EQ(colour(4, 5), glm::ivec3(40, 0, 0)) << "above";
  EXPECT_EQ(colour(2, 2), glm::ivec3(10, 0, 0)) << "below right";
  EXPECT_EQ(colour(5, 5), glm::ivec3(40, 0, 0)) << "above left";
  EXPECT_EQ(colour(10, 1), glm::ivec3(0, 0, 250)) << "above right";
  EXPECT_EQ(colour(1, 3), glm::ivec3(77)) << "two texels away: untouched";
  EXPECT_EQ(t.used[size_t(3) * 12 + 1], 0);
  // Every texel against a direct reading of the rule: written ones and those without a written
  // neighbour unchanged, the ring marked written (it makes no ring of its own).
  const int dx[8] = {-1, 1, 0, 0, -1, 1, -1, 1}, dy[8] = {0, 0, -1, 1, -1, -1, 1, 1};
  int ring = 0;
  for (int y = 0; y < 8; ++y)
    for (int x = 0; x < 12; ++x) {
      const size_t i = size_t(y) * 12 + x;
      glm::ivec3 want(before.image.data[i * 3], before.image.data[i * 3 + 1], before.image.data[i * 3 + 2]);
      bool padded = false;
      for (int k = 0; k < 8 && !before.used[i]; ++k) {
        const int u = x + dx[k], v = y + dy[k];
        if (u < 0 || v < 0 || u >= 12 || v >= 8 || !before.used[size_t(v) * 12 + u]) continue;
        const size_t j = size_t(v) * 12 + u;
        want = glm::ivec3(before.image.data[j * 3], before.image.data[j * 3 + 1], before.image.data[j * 3 + 2]);
        padded = true;
        break;
      }
      ring += padded;
      EXPECT_EQ(colour(x, y), want) << x << ", " << y;
      EXPECT_EQ(t.used[i], uint8_t(before.used[i] || padded)) << x << ", " << y;
    }
  EXPECT_EQ(ring, 12 + 3);
}

TEST(AvatarCodec, GeometryRoundTripsWithinHalfAStep) {
  const Pipeline& p = pipeline();
  const AvatarGeometry& g = p.textured.geometry;
  ASSERT_GT(g.triangles.size(), 20000u);
  ASSERT_EQ(p.decoded.positions.size(), g.positions.size());
  ASSERT_EQ(p.decoded.triangles, g.triangles) << "indices identical";
  const glm::vec3 half_step = (p.encoded.quantization_box.max - p.encoded.quantization_box.min) / 65535.f * 0.5f;
  for (size_t i = 0; i < g.positions.size(); ++i)
    for (int k = 0; k < 3; ++k) ASSERT_LE(std::abs(p.decoded.positions[i][k] - g.positions[i][k]), half_step[k] * 1.001f + 1e-7f);
  // Sensor assignment: the ranges the textures carry.
  for (const BlendedTexture& t : p.textured.textures)
    for (uint32_t k = 0; k < t.triangle_count; ++k) ASSERT_EQ(p.decoded.triangle_sensor[t.first_triangle + k], t.sensor);
  const double bits = 8.0 * double(p.encoded.geometry.size()) / double(g.triangles.size());
  std::printf("geometry: %zu triangles, %zu vertices, %zu bytes, %.1f bits per triangle\n", g.triangles.size(), g.positions.size(),
              p.encoded.geometry.size(), bits);
  EXPECT_LT(bits, 48.0);  // far below the 144 of unindexed 16-bit positions
}

// Each corner's texture coordinates: C_tsdf->c of its triangle's sensor at its vertex, as one
// lookup gives it, over the texture's size. On the pipeline's grid payload (vertices in the
// order of their edges), and on its mesh payload (by first use) cut into 40 ranges of 40
// sensors (the decoder takes the ranges 32 at a time).
void expect_corner_texels(const DecodedAvatar& d, const CalibrationSet& cal, const EncodedAvatar& e) {
  std::vector<glm::vec2> size(cal.sensors.size(), glm::vec2(0.f));
  for (const EncodedTexture& et : e.textures) size[size_t(et.sensor)] = {float(et.width), float(et.height)};
  size_t checked = 0;
  for (size_t t = 0; t < d.triangles.size(); ++t) {
    const size_t s = d.triangle_sensor[t];
    for (int k = 0; k < 3; ++k) {
      const glm::vec3 p = d.positions[d.triangles[t][k]];
      float h[3];
      sample_points(cal.sensors[s].tsdf_to_c.view(), &p, 1, h, h + 1, h + 2);
      const glm::vec2 want = texel_from_homogeneous(h[0], h[1], h[2], e.texture_scale) * glm::vec2(1.f / size[s].x, 1.f / size[s].y);
      ASSERT_EQ(d.corner_uv[t * 3 + size_t(k)], want) << "triangle " << t << ", corner " << k << ", sensor " << s;
      ++checked;
    }
  }
  EXPECT_EQ(checked, 3 * d.triangles.size());
}

TEST(AvatarCodec, CornersTakeTheirSensorsTexelOfTheirVertex) {
  const Pipeline& p = pipeline();
  ASSERT_TRUE(p.encoded.grid_geometry);
  expect_corner_texels(p.decoded, *p.cal, p.encoded);

  CalibrationSet many;
  constexpr int kSensors = 40;
  for (int s = 0; s < kSensors; ++s) many.sensors.push_back(p.cal->sensors[size_t(s) % p.cal->sensors.size()]);
  AvatarGeometry g = p.geometry;
  canonicalize_vertices(g);
  EncodedAvatar e;
  auto bytes = encode_geometry(g.positions, g.triangles, 1, &e.quantization_box);
  ASSERT_TRUE(bytes.ok()) << bytes.error();
  e.geometry = std::move(*bytes);
  e.vertex_count = uint32_t(g.positions.size());
  e.triangle_count = uint32_t(g.triangles.size());
  e.texture_scale = 1;
  const uint32_t nt = e.triangle_count;
  for (int s = 0; s < kSensors; ++s) {
    EncodedTexture& et = e.textures.emplace_back();
    et.sensor = kSensors - 1 - s;  // (ranges not in sensor order)
    et.width = p.encoded.textures[size_t(et.sensor) % p.encoded.textures.size()].width;
    et.height = p.encoded.textures[size_t(et.sensor) % p.encoded.textures.size()].height;
    et.first_triangle = uint32_t(uint64_t(nt) * uint64_t(s) / kSensors);
    et.triangle_count = uint32_t(uint64_t(nt) * uint64_t(s + 1) / kSensors) - et.first_triangle;
  }
  DecodedAvatar d;
  const Status ok = decode_avatar(e, many, d);
  ASSERT_TRUE(ok.ok()) << ok.message();
  ASSERT_EQ(d.triangles, g.triangles);
  expect_corner_texels(d, many, e);
}

TEST(AvatarCodec, TexturesDecodeWithinJpegTolerance) {
  const Pipeline& p = pipeline();
  double se = 0;
  size_t n = 0;
  for (size_t s = 0; s < p.textured.textures.size(); ++s) {
    const BlendedTexture& t = p.textured.textures[s];
    const ColorImage& d = p.decoded.textures[s];
    ASSERT_EQ(d.width, t.width);
    for (int y = t.box.y0; y < t.box.y1; ++y)
      for (int x = t.box.x0; x < t.box.x1; ++x) {
        if (!t.used[size_t(y) * t.width + x]) continue;
        for (int k = 0; k < 3; ++k) {
          const double e = double(t.image.data[(size_t(y) * t.width + x) * 3 + k]) - double(d.data[(size_t(y) * d.width + x) * 3 + k]);
          se += e * e;
        }
        n += 3;
      }
  }
  ASSERT_GT(n, 30000u);
  const double psnr = 10.0 * std::log10(255.0 * 255.0 / (se / double(n)));
  std::printf("textures: %zu bytes, PSNR %.1f dB over the used texels\n", p.encoded.texture_bytes(), psnr);
  EXPECT_GT(psnr, 35.0);
}

// The decoded avatar's texture at each triangle's centroid against the true surface colour
// there (what every sensor sees before noise).
TEST(AvatarCodec, PreBlendedTextureMatchesTheTrueSurfaceColour) {
  const Pipeline& p = pipeline();
  const SynthScene& scene = p.src->scene();
  const TriMesh& truth = scene.objects()[0].mesh;
  test::MeshDistance dist(truth, 0.02f);
  const DecodedAvatar& d = p.decoded;
  double err = 0;
  size_t n = 0, far = 0;
  for (size_t t = 0; t < d.triangles.size(); ++t) {
    const glm::uvec3 tri = d.triangles[t];
    const glm::vec3 cen = (d.positions[tri.x] + d.positions[tri.y] + d.positions[tri.z]) / 3.f;
    int nearest = -1;
    glm::vec3 q(0.f);
    if (dist(cen, &nearest, &q) > 0.005f || nearest < 0) {
      ++far;
      continue;
    }
    const glm::uvec3 tt = truth.triangles[size_t(nearest)];
    const glm::vec2 bary = test::barycentric(q, truth.positions[tt.x], truth.positions[tt.y], truth.positions[tt.z]);
    const glm::vec3 want = scene.surface_color(0, nearest, bary) * 255.f;
    const ColorImage& img = d.textures[d.triangle_sensor[t]];
    const glm::vec2 uv = (d.corner_uv[t * 3] + d.corner_uv[t * 3 + 1] + d.corner_uv[t * 3 + 2]) / 3.f;
    const int x = std::clamp(int(uv.x * float(img.width)), 0, img.width - 1), y = std::clamp(int(uv.y * float(img.height)), 0, img.height - 1);
    for (int k = 0; k < 3; ++k) err += std::abs(double(img.data[(size_t(y) * img.width + x) * 3 + k]) - want[k]);
    n += 3;
  }
  ASSERT_GT(n, 3 * 20000u);
  const double mae = err / double(n);
  std::printf("pre-blended texture: mean absolute error %.2f / 255 per channel over %zu triangles (%zu off the true surface, %u fallback)\n",
              mae, n / 3, far, p.textured.fallback_triangles);
  EXPECT_LT(mae, 8.0);
}

// Points of a triangle near its corners and edges read texels up to one past those whose
// centres the triangle covers; where the neighbouring triangle went to another sensor, those
// hold no written texel, and without the padded ring (pad_written_texels) they decode as the
// row fill, a colour from anywhere in the row. Nearest-texel samples there: how many read a
// texel that is neither written nor padded, and on the samples that read an unwritten texel,
// the error against the true surface colour with and without the ring.
TEST(AvatarCodec, SamplesNearTriangleEdgesReadThePaddedRing) {
  const Pipeline& p = pipeline();
  CodecParams no_ring;
  no_ring.pad_texels = false;
  EncodedAvatar e;
  DecodedAvatar unpadded;
  ASSERT_TRUE(encode_avatar(p.textured, no_ring, e).ok());
  ASSERT_TRUE(decode_avatar(e, *p.cal, unpadded).ok());
  const SynthScene& scene = p.src->scene();
  const TriMesh& truth = scene.objects()[0].mesh;
  const test::MeshDistance dist(truth, 0.02f);
  const DecodedAvatar& d = p.decoded;
  std::vector<BlendedTexture> padded_textures = p.textured.textures;  // (what the encoder sends: the written texels and the ring)
  for (BlendedTexture& t : padded_textures) pad_written_texels(t);
  const glm::vec3 bary[6] = {{0.9f, 0.05f, 0.05f}, {0.05f, 0.9f, 0.05f}, {0.05f, 0.05f, 0.9f},
                             {0.475f, 0.475f, 0.05f}, {0.05f, 0.475f, 0.475f}, {0.475f, 0.05f, 0.475f}};
  size_t samples = 0, unwritten = 0, unpadded_reads = 0, measured = 0;
  double err_with = 0, err_without = 0;
  for (size_t t = 0; t < d.triangles.size(); ++t) {
    const glm::uvec3 tri = d.triangles[t];
    const size_t s = d.triangle_sensor[t];
    const BlendedTexture &written = p.textured.textures[s], &padded = padded_textures[s];
    for (const glm::vec3& b : bary) {
      const glm::vec2 uv = b.x * d.corner_uv[t * 3] + b.y * d.corner_uv[t * 3 + 1] + b.z * d.corner_uv[t * 3 + 2];
      const int x = std::clamp(int(uv.x * float(written.width)), 0, written.width - 1);
      const int y = std::clamp(int(uv.y * float(written.height)), 0, written.height - 1);
      const size_t i = size_t(y) * written.width + x;
      ++samples;
      unpadded_reads += !padded.used[i];
      if (written.used[i]) continue;
      ++unwritten;
      const glm::vec3 pos = b.x * d.positions[tri.x] + b.y * d.positions[tri.y] + b.z * d.positions[tri.z];
      int nearest = -1;
      glm::vec3 q(0.f);
      if (dist(pos, &nearest, &q) > 0.004f || nearest < 0) continue;
      const glm::uvec3 tt = truth.triangles[size_t(nearest)];
      const glm::vec3 want = scene.surface_color(0, nearest, test::barycentric(q, truth.positions[tt.x], truth.positions[tt.y], truth.positions[tt.z])) * 255.f;
      for (int k = 0; k < 3; ++k) {
        err_with += std::abs(double(d.textures[s].data[i * 3 + k]) - want[k]);
        err_without += std::abs(double(unpadded.textures[s].data[i * 3 + k]) - want[k]);
      }
      measured += 3;
    }
  }
  ASSERT_GT(samples, 6 * 20000u);
  ASSERT_GT(measured, 3 * 500u) << "samples reading an unwritten texel";
  const double mae_with = err_with / double(measured), mae_without = err_without / double(measured);
  std::printf("samples near triangle edges: %.2f %% read an unwritten texel, %.3f %% one neither written nor padded; "
              "error there %.1f / 255 with the ring, %.1f with the row fill only\n",
              100.0 * double(unwritten) / double(samples), 100.0 * double(unpadded_reads) / double(samples), mae_with, mae_without);
  EXPECT_LT(double(unpadded_reads), 0.002 * double(samples));
  EXPECT_LT(mae_with * 1.5, mae_without);
  // The ring makes the encoded box one texel larger than the written texels' tight box.
  for (size_t s = 0; s < p.textured.textures.size(); ++s) {
    const TexelBox &b = p.textured.textures[s].box, &eb = p.encoded.textures[s].box;
    if (b.empty()) continue;
    EXPECT_EQ(eb.x0, std::max(0, b.x0 - 1));
    EXPECT_EQ(eb.y1, std::min(p.textured.textures[s].height, b.y1 + 1));
  }
}

// Triangles no depth map agrees with (most of them filled where no sensor saw: the inner
// sides of arms and hands) take the sensor whose depth map holds the nearest surface in front
// of them; against always the sensor facing them most, which may see past them to the jeans
// behind, their colour at the centroid is nearer the true surface colour.
TEST(AvatarCodec, UnseenTrianglesTakeTheColourOfWhatHidesThem) {
  const Pipeline& p = pipeline();
  std::vector<const SensorMaps*> maps;
  for (size_t s = 0; s < p.src->rig().sensors.size(); ++s) maps.push_back(&p.rec->sensor_maps(s));
  TextureParams facing_only;
  facing_only.fallback_to_hiding = false;
  TexturedAvatar a, b;
  ASSERT_TRUE(TextureBuilder(p.src->rig(), p.cal).build(p.geometry, p.frame, maps, a).ok());
  ASSERT_TRUE(TextureBuilder(p.src->rig(), p.cal, facing_only).build(p.geometry, p.frame, maps, b).ok());
  ASSERT_EQ(a.fallback_triangles, b.fallback_triangles);
  ASSERT_GT(a.fallback_triangles, 200u);
  // The two builds' triangles matched by their corners (both canonical orders come from the
  // same geometry), and the colour of each one's pre-blended texel at its centroid.
  auto corners = [](const AvatarGeometry& g, size_t i) { return test::sorted_corners(g.positions, g.triangles[i]); };
  auto sensor_of = [](const TexturedAvatar& t, size_t i) -> const BlendedTexture& {
    for (const BlendedTexture& x : t.textures)
      if (i >= x.first_triangle && i < x.first_triangle + x.triangle_count) return x;
    return t.textures[0];
  };
  std::map<test::Corners, size_t> in_b;
  for (size_t i = 0; i < b.geometry.triangles.size(); ++i) in_b[corners(b.geometry, i)] = i;
  const SynthScene& scene = p.src->scene();
  const TriMesh& truth = scene.objects()[0].mesh;
  const test::MeshDistance dist(truth, 0.02f);
  auto colour_error = [&](const TexturedAvatar& t, size_t i, glm::vec3 want) {
    const glm::uvec3 tri = t.geometry.triangles[i];
    const BlendedTexture& bt = sensor_of(t, i);
    const glm::vec3 c = (t.geometry.positions[tri.x] + t.geometry.positions[tri.y] + t.geometry.positions[tri.z]) / 3.f;
    const glm::vec2 tc = texel_of(p.cal->sensors[size_t(bt.sensor)].tsdf_to_c.view(), c, t.texture_scale);
    const int x = std::clamp(int(tc.x), 0, bt.width - 1), y = std::clamp(int(tc.y), 0, bt.height - 1);
    const uint8_t* px = &bt.image.data[(size_t(y) * bt.width + x) * 3];
    return (std::abs(px[0] - want.x) + std::abs(px[1] - want.y) + std::abs(px[2] - want.z)) / 3.0;
  };
  double err_a = 0, err_b = 0;
  size_t changed = 0, measured = 0;
  for (size_t i = 0; i < a.geometry.triangles.size(); ++i) {
    const auto it = in_b.find(corners(a.geometry, i));
    ASSERT_TRUE(it != in_b.end()) << "the same triangles in both builds";
    if (sensor_of(a, i).sensor == sensor_of(b, it->second).sensor) continue;
    ++changed;
    const glm::uvec3 tri = a.geometry.triangles[i];
    const glm::vec3 c = (a.geometry.positions[tri.x] + a.geometry.positions[tri.y] + a.geometry.positions[tri.z]) / 3.f;
    int nearest = -1;
    glm::vec3 q(0.f);
    if (dist(c, &nearest, &q) > 0.015f || nearest < 0) continue;
    const glm::uvec3 tt = truth.triangles[size_t(nearest)];
    const glm::vec3 want = scene.surface_color(0, nearest, test::barycentric(q, truth.positions[tt.x], truth.positions[tt.y], truth.positions[tt.z])) * 255.f;
    err_a += colour_error(a, i, want);
    err_b += colour_error(b, it->second, want);
    ++measured;
  }
  ASSERT_GT(measured, 50u);
  std::printf("unseen triangles: %u, %zu of them on another sensor than the one facing them most; colour error at their centroids "
              "%.1f / 255 against %.1f (%zu within 1.5 cm of the true surface)\n",
              a.fallback_triangles, changed, err_a / double(measured), err_b / double(measured), measured);
  EXPECT_LT(err_a * 1.3, err_b);
}

// The fallback rule read directly, one calibration lookup at a time, against the builder's
// vectorized one: with agree_m = 0 no depth map agrees with any triangle, so every triangle of
// a scattered set (inside the figure: hidden by it; in the air around it: hidden by nothing;
// near the volume's corners: outside some colour images) takes its fallback sensor.
TEST(AvatarCodec, FallbackSensorFollowsTheRuleReadDirectly) {
  const Pipeline& p = pipeline();
  const SensorRig& rig = p.src->rig();
  const size_t ns = rig.sensors.size();
  std::vector<const SensorMaps*> maps;
  for (size_t s = 0; s < ns; ++s) maps.push_back(&p.rec->sensor_maps(s));
  AvatarGeometry g;
  std::mt19937 rng(7);
  std::uniform_real_distribution<float> u01(0.f, 1.f), side(-0.004f, 0.004f);
  const Box3& vol = rig.volume;
  for (int i = 0; i < 3000; ++i) {
    const glm::vec3 c = vol.min + glm::vec3(u01(rng), u01(rng), u01(rng)) * vol.size();
    const uint32_t k = uint32_t(g.positions.size());
    for (int j = 0; j < 3; ++j) g.positions.push_back(c + glm::vec3(side(rng), side(rng), side(rng)));
    g.triangles.push_back({k, k + 1, k + 2});
  }
  canonicalize_vertices(g);
  TextureParams never_agree;
  never_agree.agree_m = 0.f;
  TexturedAvatar a;
  ASSERT_TRUE(TextureBuilder(rig, p.cal, never_agree).build(g, p.frame, maps, a).ok());
  ASSERT_EQ(a.fallback_triangles, g.triangles.size());
  std::map<test::Corners, int> sensor_of;
  for (const BlendedTexture& bt : a.textures)
    for (uint32_t i = bt.first_triangle; i < bt.first_triangle + bt.triangle_count; ++i)
      sensor_of[test::sorted_corners(a.geometry.positions, a.geometry.triangles[i])] = bt.sensor;
  size_t hidden = 0, facing = 0, untextured = 0, mismatches = 0;
  for (const glm::uvec3& t : g.triangles) {
    const glm::vec3 p0 = g.positions[t.x], p1 = g.positions[t.y], p2 = g.positions[t.z];
    const glm::vec3 cen = (p0 + p1 + p2) / 3.f, n = glm::cross(p1 - p0, p2 - p0);
    float best_facing = -1e30f, nearest_gap = 1e30f;
    int facing_s = -1, hidden_s = -1;
    for (size_t s = 0; s < ns; ++s) {
      const glm::vec3 hc = lookup_volume_to_pixel(p.cal->sensors[s].tsdf_to_c.view(), cen);
      const ColorImage& img = p.frame.sensors[s].color;
      if (!(hc.z > 1e-4f) || hc.x + 0.5f < 0 || hc.y + 0.5f < 0 || hc.x + 0.5f >= float(img.width) || hc.y + 0.5f >= float(img.height)) continue;
      const float f = glm::dot(n, glm::normalize(rig.sensors[s].position_in_volume() - cen));
      if (f > best_facing) best_facing = f, facing_s = int(s);
      const SensorMaps& m = *maps[s];
      const glm::vec3 hd = lookup_volume_to_pixel(p.cal->sensors[s].tsdf_to_d.view(), cen);
      const float sx = (hd.x + 0.5f) / float(m.scale), sy = (hd.y + 0.5f) / float(m.scale);
      if (!(hd.z > 1e-4f) || !(sx >= 0.f) || !(sy >= 0.f) || sx >= float(m.width) || sy >= float(m.height)) continue;
      const uint32_t code = m.packed[size_t(int(sy)) * size_t(m.width) + size_t(int(sx))] & kPackedFree;
      if (code == 0u || code == kPackedFree) continue;
      const float gap = hd.z - float(code) / kPackedDepthPerMetre;
      if (gap > 0.f && gap < nearest_gap) nearest_gap = gap, hidden_s = int(s);
    }
    const int want = hidden_s >= 0 ? hidden_s : facing_s;
    hidden += hidden_s >= 0;
    facing += hidden_s < 0 && facing_s >= 0;
    untextured += want < 0;
    const auto it = sensor_of.find(test::sorted_corners(g.positions, t));
    ASSERT_TRUE(it != sensor_of.end());
    mismatches += it->second != std::max(want, 0);
  }
  std::printf("fallback: %zu hidden by a surface, %zu by none (the sensor facing them most), %zu in no colour image; %zu differ\n", hidden,
              facing, untextured, mismatches);
  EXPECT_GT(hidden, 100u);
  EXPECT_GT(facing, 100u);
  EXPECT_EQ(a.untextured_triangles, untextured);
  // (a centroid within rounding of an image's edge or two equal candidates may go either way)
  EXPECT_LE(mismatches, 3u);
}

TEST(AvatarCodec, EachTexelBelongsToOneSensorAndBoxesAreTight) {
  const Pipeline& p = pipeline();
  uint64_t used = 0;
  for (const BlendedTexture& t : p.textured.textures) {
    if (t.box.empty()) continue;
    int x0 = t.width, y0 = t.height, x1 = 0, y1 = 0;
    for (int y = 0; y < t.height; ++y)
      for (int x = 0; x < t.width; ++x)
        if (t.used[size_t(y) * t.width + x]) {
          ++used;
          x0 = std::min(x0, x), y0 = std::min(y0, y), x1 = std::max(x1, x + 1), y1 = std::max(y1, y + 1);
        }
    EXPECT_EQ(t.box.x0, x0);
    EXPECT_EQ(t.box.y0, y0);
    EXPECT_EQ(t.box.x1, x1);
    EXPECT_EQ(t.box.y1, y1);
  }
  // Every written texel is one triangle's (shared edges are rasterized once); a few overlaps
  // where folds of the surface project onto the same texels.
  EXPECT_GT(double(used), 0.97 * double(p.textured.texels_written));
  uint64_t tris = 0;
  for (const BlendedTexture& t : p.textured.textures) tris += t.triangle_count;
  EXPECT_EQ(tris, p.textured.geometry.triangles.size());
  // The build's parts are timed, each within the whole.
  const TexturedAvatar::Phases& ph = p.textured.phases;
  for (double part : {ph.weigh, ph.texels, ph.group, ph.raster}) EXPECT_GT(part, 0.0);
  EXPECT_LE(ph.weigh + ph.texels + ph.group + ph.raster, p.textured.ms + 1e-9);
}

// The texture stage keeps vertex projections while the reconstructor keeps its vertices (the
// same capture and bricks): the textures equal a fresh builder's, for other eyes too, and a new
// vertex generation (another capture) starts over.
TEST(AvatarCodec, KeptVertexProjectionsGiveTheSameTextures) {
  const Pipeline& p = pipeline();
  const SensorRig& rig = p.src->rig();
  Reconstructor rec(rig, p.cal);
  std::vector<const SensorMaps*> maps;
  for (size_t s = 0; s < rig.sensors.size(); ++s) maps.push_back(&rec.sensor_maps(s));
  DisplayParams mono;
  mono.eye_separation_m = 0.f;
  auto view = [&](glm::vec3 eye) {
    return make_feedback(1, 0, {user_eyes(0, scene_from_head_look_at(eye, {0, 0, 1}), mono)}, ReconstructionMode::kII);
  };
  TextureBuilder kept(rig, p.cal);
  uint32_t weighed = 0;  // by `kept` in the last expect_as_fresh
  auto expect_as_fresh = [&](const AvatarGeometry& g, const char* what) {
    TexturedAvatar a, b;
    ASSERT_TRUE(kept.build(g, p.frame, maps, a).ok());
    weighed = a.triangles_weighed;
    TextureBuilder fresh(rig, p.cal);
    ASSERT_TRUE(fresh.build(g, p.frame, maps, b).ok());
    EXPECT_EQ(a.geometry.triangles, b.geometry.triangles) << what;
    EXPECT_EQ(a.fallback_triangles, b.fallback_triangles) << what;
    EXPECT_EQ(a.untextured_triangles, b.untextured_triangles) << what;
    ASSERT_EQ(a.textures.size(), b.textures.size());
    for (size_t s = 0; s < a.textures.size(); ++s) {
      EXPECT_EQ(a.textures[s].used, b.textures[s].used) << what << ", sensor " << s;
      EXPECT_EQ(a.textures[s].image.data, b.textures[s].image.data) << what << ", sensor " << s;
    }
  };
  AvatarGeometry g1, g2, g3;
  FrameStats st;
  ASSERT_TRUE(rec.run(p.frame, view({0, -2.5f, 1.5f}), glm::mat4(1.f), {}, g1, st).ok());
  ASSERT_NE(g1.vertex_generation, 0u);
  expect_as_fresh(g1, "first frame");
  ASSERT_TRUE(rec.run(p.frame, view({1.5f, -2.f, 1.5f}), glm::mat4(1.f), {}, g2, st).ok());
  ASSERT_TRUE(st.tsdf_reused);
  EXPECT_EQ(g2.vertex_generation, g1.vertex_generation);
  EXPECT_NE(g2.triangles.size(), g1.triangles.size()) << "other eyes keep other triangles";
  expect_as_fresh(g2, "other eyes, projections kept");
  // Triangles kept from g1 keep their weights: only those new to g2 are weighed, then none.
  EXPECT_GT(weighed, 0u);
  EXPECT_LT(weighed, g2.triangles.size() / 2);
  expect_as_fresh(g2, "the same eyes again");
  EXPECT_EQ(weighed, 0u);
  AvatarGeometry coarse = g2;
  coarse.texture_lod = 0.4f;
  expect_as_fresh(coarse, "another texture level");
  EXPECT_EQ(weighed, coarse.triangles.size());
  AvatarGeometry bad_tri = g2;
  bad_tri.triangle_source.assign(bad_tri.triangles.size(), bad_tri.source_triangles);
  expect_as_fresh(bad_tri, "triangle source ids out of range are not trusted");
  EXPECT_EQ(weighed, bad_tri.triangles.size());
  CaptureFrame other = p.frame;
  other.index += 1;
  ASSERT_TRUE(rec.run(other, view({1.5f, -2.f, 1.5f}), glm::mat4(1.f), {}, g3, st).ok());
  EXPECT_NE(g3.vertex_generation, g1.vertex_generation);
  expect_as_fresh(g3, "another capture");
  AvatarGeometry unknown = g2;
  unknown.vertex_generation = 0;
  expect_as_fresh(unknown, "no generation");
  AvatarGeometry bad = g2;
  bad.vertex_source.assign(bad.positions.size(), bad.source_vertices + 7);
  expect_as_fresh(bad, "source ids out of range are not trusted");
}

// The small triangles' texels blended across texels at once give the bytes of the one-by-one
// blend, with the weights' and the raster's lists compacted by AVX-512 (where the CPU has it)
// or one element at a time: the mode I avatar (front and back) at the full texture level and
// at 0.4.
TEST(AvatarCodec, VectorBlendGivesTheBytesOfTheOneByOneBlend) {
  const Pipeline& p = pipeline();
  const SensorRig& rig = p.src->rig();
  TextureParams one_by_one, plain;
  one_by_one.vector_blend = false;
  plain.simd_compaction = false;
  std::vector<const SensorMaps*> maps;
  for (size_t s = 0; s < rig.sensors.size(); ++s) maps.push_back(&p.rec->sensor_maps(s));
  AvatarGeometry coarse = p.geometry;
  coarse.texture_lod = 0.4f;
  for (const AvatarGeometry* g : std::vector<const AvatarGeometry*>{&p.geometry, &coarse}) {
    TextureBuilder vec(rig, p.cal), vec_plain(rig, p.cal, plain), ref(rig, p.cal, one_by_one);
    TexturedAvatar a, b, c;
    ASSERT_TRUE(vec.build(*g, p.frame, maps, a).ok());
    ASSERT_TRUE(ref.build(*g, p.frame, maps, b).ok());
    ASSERT_TRUE(vec_plain.build(*g, p.frame, maps, c).ok());
    EXPECT_GT(a.texels_written, 10000u);
    for (const TexturedAvatar* x : {&a, &c}) {
      const char* what = x == &a ? "jobs by the widest instructions" : "jobs one texel at a time";
      EXPECT_EQ(x->texels_written, b.texels_written) << what;
      EXPECT_EQ(x->geometry.triangles, b.geometry.triangles) << what;  // (the same sensor for every triangle, in the same order)
      ASSERT_EQ(x->textures.size(), b.textures.size());
      for (size_t s = 0; s < x->textures.size(); ++s) {
        EXPECT_EQ(x->textures[s].box.x0, b.textures[s].box.x0) << "sensor " << s << ", " << what;
        EXPECT_EQ(x->textures[s].box.y1, b.textures[s].box.y1) << "sensor " << s << ", " << what;
        EXPECT_EQ(x->textures[s].used, b.textures[s].used) << "sensor " << s << ", " << what;
        EXPECT_EQ(x->textures[s].image.data, b.textures[s].image.data) << "sensor " << s << ", " << what;
      }
    }
  }
}

// The four sensors' best sensor, normalized weights and blending sensors in one pass give what
// the passes per sensor (any sensor count) give: the same triangles per sensor, texels and bytes.
TEST(AvatarCodec, OnePassWeightsGiveThoseOfThePassesPerSensor) {
  const Pipeline& p = pipeline();
  const SensorRig& rig = p.src->rig();
  ASSERT_EQ(rig.sensors.size(), 4u);
  TextureParams per_sensor;
  per_sensor.one_pass_weights = false;
  std::vector<const SensorMaps*> maps;
  for (size_t s = 0; s < rig.sensors.size(); ++s) maps.push_back(&p.rec->sensor_maps(s));
  TexturedAvatar a, b;
  ASSERT_TRUE(TextureBuilder(rig, p.cal).build(p.geometry, p.frame, maps, a).ok());
  ASSERT_TRUE(TextureBuilder(rig, p.cal, per_sensor).build(p.geometry, p.frame, maps, b).ok());
  EXPECT_GT(a.geometry.triangles.size(), 10000u);
  EXPECT_EQ(a.geometry.triangles, b.geometry.triangles);
  EXPECT_EQ(a.fallback_triangles, b.fallback_triangles);
  EXPECT_EQ(a.texels_written, b.texels_written);
  ASSERT_EQ(a.textures.size(), b.textures.size());
  for (size_t s = 0; s < a.textures.size(); ++s) {
    EXPECT_EQ(a.textures[s].triangle_count, b.textures[s].triangle_count) << "sensor " << s;
    EXPECT_EQ(a.textures[s].image.data, b.textures[s].image.data) << "sensor " << s;
  }
}

// Below texture level 1 the colour is downsampled only where the frame's triangles read it: the
// whole avatar, a part of it textured on its own (its box only) and the part after the whole
// avatar filled a larger box of the same capture give the bytes of the whole image downsampled.
TEST(AvatarCodec, ColourIsDownsampledWhereverTrianglesReadIt) {
  const Pipeline& p = pipeline();
  const SensorRig& rig = p.src->rig();
  std::vector<const SensorMaps*> maps;
  for (size_t s = 0; s < rig.sensors.size(); ++s) maps.push_back(&p.rec->sensor_maps(s));
  AvatarGeometry whole = p.geometry;
  whole.texture_lod = 0.3f;  // texture scale 3
  whole.vertex_generation = 0;
  AvatarGeometry part = whole;
  part.triangles.clear();
  for (const glm::uvec3& t : whole.triangles)
    if ((whole.positions[t.x].z + whole.positions[t.y].z + whole.positions[t.z].z) / 3.f > 1.3f) part.triangles.push_back(t);
  ASSERT_GT(part.triangles.size(), 1000u);
  ASSERT_LT(part.triangles.size(), whole.triangles.size() / 2);
  TextureParams whole_image;
  whole_image.color_where_read = false;
  TextureBuilder alone(rig, p.cal), after(rig, p.cal), ref(rig, p.cal, whole_image);
  TexturedAvatar a, w, b, ref_whole, ref_part;
  ASSERT_TRUE(alone.build(part, p.frame, maps, a).ok());
  ASSERT_TRUE(after.build(whole, p.frame, maps, w).ok());
  ASSERT_TRUE(after.build(part, p.frame, maps, b).ok());
  ASSERT_TRUE(ref.build(whole, p.frame, maps, ref_whole).ok());
  ASSERT_TRUE(ref.build(part, p.frame, maps, ref_part).ok());
  auto same = [](const TexturedAvatar& x, const TexturedAvatar& y, const char* what) {
    EXPECT_EQ(x.texels_written, y.texels_written) << what;
    ASSERT_EQ(x.textures.size(), y.textures.size()) << what;
    for (size_t s = 0; s < x.textures.size(); ++s) {
      EXPECT_EQ(x.textures[s].used, y.textures[s].used) << what << ", sensor " << s;
      EXPECT_EQ(x.textures[s].image.data, y.textures[s].image.data) << what << ", sensor " << s;
    }
  };
  same(w, ref_whole, "whole");
  same(a, ref_part, "part alone");
  same(b, ref_part, "part after the whole");
  for (size_t s = 0; s < a.textures.size(); ++s) EXPECT_EQ(a.textures[s].width, (rig.sensors[s].color.width + 2) / 3) << "sensor " << s;
}

TEST(AvatarCodec, NonCanonicalMeshesAreRefusedUntilCanonicalized) {
  AvatarGeometry g;
  g.positions = {{0, 0, 0}, {1, 0, 0}, {0, 1, 0}, {1, 1, 0}};
  g.triangles = {{1, 2, 3}, {0, 1, 2}};
  EXPECT_FALSE(encode_geometry(g.positions, g.triangles, 3).ok());
  canonicalize_vertices(g);
  auto bytes = encode_geometry(g.positions, g.triangles, 3);
  ASSERT_TRUE(bytes.ok()) << bytes.error();
  std::vector<glm::vec3> pos;
  std::vector<glm::uvec3> tris;
  ASSERT_TRUE(decode_geometry(bytes->data(), bytes->size(), pos, tris).ok());
  EXPECT_EQ(tris, g.triangles);
  EXPECT_EQ(pos, g.positions);  // box corners are exact
}

// A payload with a hand-made body (header + zstd of `raw`).
Bytes payload(uint32_t nv, uint32_t nt, const std::vector<uint8_t>& raw, uint32_t raw_size_field = UINT32_MAX) {
  ByteWriter w;
  w.put(uint32_t(0x32475054));  // "TPG2"
  w.put(nv);
  w.put(nt);
  w.put(raw_size_field == UINT32_MAX ? uint32_t(raw.size()) : raw_size_field);
  w.put(glm::vec3(0.f));
  w.put(glm::vec3(1.f));
  Bytes z = zstd_compress(raw.data(), raw.size(), 1);
  w.put_bytes(z.data(), z.size());
  return w.bytes();
}

// A vertex at NaN or infinity (geometry from a caller, not the reconstructor) is refused by
// the texture builder and the geometry encoder, never sampled or quantized.
TEST(AvatarCodec, NonFiniteVerticesAreRefused) {
  const Pipeline& p = pipeline();
  const SensorRig& rig = p.src->rig();
  std::vector<const SensorMaps*> maps;
  for (size_t s = 0; s < rig.sensors.size(); ++s) maps.push_back(&p.rec->sensor_maps(s));
  for (float bad : {std::nanf(""), INFINITY, -INFINITY}) {
    AvatarGeometry g = p.geometry;
    g.positions[g.positions.size() / 2].y = bad;
    TextureBuilder tb(rig, p.cal);
    TexturedAvatar out;
    const Status st = tb.build(g, p.frame, maps, out);
    EXPECT_FALSE(st.ok());
    EXPECT_NE(st.message().find("non-finite"), std::string::npos) << st.message();
    EXPECT_FALSE(tb.prepare(g, p.frame, maps).ok());
    EXPECT_FALSE(encode_geometry(g.positions, g.triangles, 1).ok());
  }
}

// A corner past the vertices (first, mid-list, last) is refused by the texture builder.
TEST(AvatarCodec, CornersPastTheVerticesAreRefused) {
  const Pipeline& p = pipeline();
  const SensorRig& rig = p.src->rig();
  std::vector<const SensorMaps*> maps;
  for (size_t s = 0; s < rig.sensors.size(); ++s) maps.push_back(&p.rec->sensor_maps(s));
  const size_t nt = p.geometry.triangles.size();
  for (size_t corner : {size_t(0), 3 * nt / 2 + 1, 3 * nt - 1}) {
    for (uint32_t bad : {uint32_t(p.geometry.positions.size()), 0xFFFFFFFFu}) {
      AvatarGeometry g = p.geometry;
      g.triangles[corner / 3][int(corner % 3)] = bad;
      TexturedAvatar out;
      const Status st = TextureBuilder(rig, p.cal).build(g, p.frame, maps, out);
      EXPECT_FALSE(st.ok()) << "corner " << corner;
      EXPECT_NE(st.message().find("out of range"), std::string::npos) << st.message();
    }
  }
}

TEST(AvatarCodec, BadGeometryPayloadsGiveErrors) {
  const Pipeline& p = pipeline();
  std::vector<glm::vec3> pos;
  std::vector<glm::uvec3> tris;
  const Bytes& good = p.encoded.geometry;
  // Truncated anywhere.
  for (size_t cut : {size_t(0), size_t(3), size_t(16), size_t(39), good.size() / 2, good.size() - 1})
    EXPECT_FALSE(decode_geometry(good.data(), cut, pos, tris).ok()) << "cut at " << cut;
  // Corrupt compressed bytes.
  Bytes bad = good;
  for (size_t i = 40; i < bad.size(); i += 97) bad[i] ^= 0x5a;
  EXPECT_FALSE(decode_geometry(bad.data(), bad.size(), pos, tris).ok());
  // Out-of-range index codes: a back reference before the first vertex, a reference to the
  // previous triangle from the first one, too many new vertices.
  std::vector<uint8_t> raw(3 * 6, 0);
  raw.insert(raw.end(), {0, 0, 9});
  EXPECT_FALSE(decode_geometry(payload(3, 1, raw).data(), payload(3, 1, raw).size(), pos, tris).ok());
  raw.resize(18);
  raw.insert(raw.end(), {0, 1, 0});
  EXPECT_FALSE(decode_geometry(payload(3, 1, raw).data(), payload(3, 1, raw).size(), pos, tris).ok());
  raw.resize(18);
  raw.insert(raw.end(), {0, 0, 0, 0, 0, 0});
  EXPECT_FALSE(decode_geometry(payload(3, 2, raw).data(), payload(3, 2, raw).size(), pos, tris).ok());
  // Counts that do not match the body; absurd counts.
  raw.resize(18);
  raw.insert(raw.end(), {0, 0, 0});
  EXPECT_TRUE(decode_geometry(payload(3, 1, raw).data(), payload(3, 1, raw).size(), pos, tris).ok());
  EXPECT_FALSE(decode_geometry(payload(4, 1, raw).data(), payload(4, 1, raw).size(), pos, tris).ok());
  EXPECT_FALSE(decode_geometry(payload(3, 1, raw, 1u << 30).data(), payload(3, 1, raw, 1u << 30).size(), pos, tris).ok());
  EXPECT_FALSE(decode_geometry(payload(0xffffffffu, 0xffffffffu, raw).data(), payload(0xffffffffu, 0xffffffffu, raw).size(), pos, tris).ok());
  // Not a geometry payload at all.
  const uint8_t junk[64] = {1, 2, 3};
  EXPECT_FALSE(decode_geometry(junk, sizeof junk, pos, tris).ok());
}

TEST(AvatarCodec, BadAvatarFramesGiveErrors) {
  const Pipeline& p = pipeline();
  DecodedAvatar d;
  auto expect_error = [&](EncodedAvatar e, const char* what) {
    Status s = decode_avatar(e, *p.cal, d);
    EXPECT_FALSE(s.ok()) << what;
    if (!s.ok()) {
      EXPECT_FALSE(s.message().empty());
    }
  };
  size_t with_box = 0;
  while (with_box < p.encoded.textures.size() && p.encoded.textures[with_box].box.empty()) ++with_box;
  ASSERT_LT(with_box, p.encoded.textures.size());
  EncodedAvatar e = p.encoded;
  e.textures[with_box].box.x1 = e.textures[with_box].width + 5;
  expect_error(e, "box outside the image");
  e = p.encoded;
  e.textures[with_box].jpeg.resize(e.textures[with_box].jpeg.size() / 2);
  expect_error(e, "truncated JPEG");
  e = p.encoded;
  for (size_t i = 20; i < e.textures[with_box].jpeg.size(); i += 31) e.textures[with_box].jpeg[i] ^= 0xff;
  expect_error(e, "corrupt JPEG");
  {  // (the box sent whole)
    CodecParams whole;
    whole.tiles = false;
    ASSERT_TRUE(encode_avatar(p.textured, whole, e).ok());
    e.textures[with_box].box.x1 -= 1;
    expect_error(e, "JPEG size differs from the box");
  }
  e = p.encoded;
  e.textures[0].sensor = 17;
  expect_error(e, "unknown sensor");
  e = p.encoded;
  e.textures[1].sensor = e.textures[0].sensor;
  expect_error(e, "two textures for one sensor");
  e = p.encoded;
  e.textures[0].triangle_count += 1;
  expect_error(e, "triangle ranges overlap or exceed");
  {  // a gap between two ranges; the border between two ranges moved (still valid)
    // Two textures whose non-empty ranges follow each other, the first of at least 2 triangles.
    size_t a = 0, b = 0;
    const auto& tx = p.encoded.textures;
    for (size_t i = 0; i < tx.size() && !b; ++i)
      for (size_t j = 0; j < tx.size(); ++j)
        if (tx[i].triangle_count >= 2 && tx[j].triangle_count > 0 && tx[j].first_triangle == tx[i].first_triangle + tx[i].triangle_count)
          a = i, b = j;
    ASSERT_NE(a, b) << "no two neighbouring ranges";
    e = p.encoded;
    e.textures[a].first_triangle += 1;
    e.textures[a].triangle_count -= 1;
    expect_error(e, "a triangle no range covers");
    // A grid payload fixes each triangle's sensor (its order follows from them): ranges that
    // disagree are an error; a mesh payload takes the ranges as they come.
    ASSERT_TRUE(p.encoded.grid_geometry);
    e = p.encoded;
    e.textures[a].triangle_count -= 1;
    e.textures[b].first_triangle -= 1;
    e.textures[b].triangle_count += 1;
    expect_error(e, "ranges that disagree with the grid payload's sensors");
    CodecParams mesh;
    mesh.grid_geometry = false;
    ASSERT_TRUE(encode_avatar(p.textured, mesh, e).ok());
    ASSERT_FALSE(e.grid_geometry);
    e.textures[a].triangle_count -= 1;
    e.textures[b].first_triangle -= 1;
    e.textures[b].triangle_count += 1;
    EXPECT_TRUE(decode_avatar(e, *p.cal, d).ok()) << "ranges of other lengths that still tile the triangles";
  }
  e = p.encoded;
  e.vertex_count += 1;
  expect_error(e, "vertex count differs");
  e = p.encoded;
  e.texture_scale = 0;
  expect_error(e, "texture scale");
  e = p.encoded;
  e.textures[with_box].width = 0;
  expect_error(e, "texture size");
}

// Tiles: what bilinear sampling around any written texel reads is sent, and decodes exactly as
// if the whole box were sent (squares are JPEG blocks, cut from the box's corner; with 4:2:0
// chroma, closely), for fewer bytes; squares not sent stay black.
TEST(AvatarCodec, TiledTexturesDecodeAsTheWholeBoxAroundWrittenTexels) {
  const Pipeline& p = pipeline();
  // 8 x 8 squares of padded textures, 16 x 16 ones (4:2:0 chroma), and squares widened by a
  // texel around unpadded ones: the three ways the squares are found.
  CodecParams chroma, unpadded;
  chroma.subsample_chroma = true;
  unpadded.pad_texels = false;
  const std::pair<const char*, CodecParams> cases[] = {{"8 x 8", CodecParams{}}, {"16 x 16", chroma}, {"unpadded", unpadded}};
  for (const auto& [what, params] : cases) {
  CodecParams whole = params;
  whole.tiles = false;
  EncodedAvatar ew, et;
  ASSERT_TRUE(encode_avatar(p.textured, whole, ew).ok());
  ASSERT_TRUE(encode_avatar(p.textured, params, et).ok());
  int tiled = 0;
  for (const EncodedTexture& t : et.textures) tiled += t.tile > 0;
  ASSERT_GT(tiled, 0) << what << ": no texture of this view was sent as tiles";
  EXPECT_LT(et.texture_bytes(), ew.texture_bytes()) << what;
  DecodedAvatar dw, dt;
  ASSERT_TRUE(decode_avatar(ew, *p.cal, dw).ok());
  ASSERT_TRUE(decode_avatar(et, *p.cal, dt).ok());
  size_t near = 0, black = 0;
  for (size_t s = 0; s < p.textured.textures.size(); ++s) {
    const BlendedTexture& t = p.textured.textures[s];
    const ColorImage &w = dw.textures[s], &d = dt.textures[s];
    ASSERT_EQ(w.data.size(), d.data.size());
    for (int y = t.box.y0; y < t.box.y1; ++y)
      for (int x = t.box.x0; x < t.box.x1; ++x) {
        bool written_near = false;
        for (int dy = -1; dy <= 1; ++dy)
          for (int dx = -1; dx <= 1; ++dx) {
            const int u = x + dx, v = y + dy;
            if (u >= t.box.x0 && u < t.box.x1 && v >= t.box.y0 && v < t.box.y1 && t.used[size_t(v) * t.width + u]) written_near = true;
          }
        const size_t i = (size_t(y) * t.width + x) * 3;
        bool sent = true;
        if (et.textures[s].tile > 0) {
          const TexelBox& eb = et.textures[s].box;  // (the written texels' box and the ring padded around them)
          const int tx = (x - eb.x0) / et.textures[s].tile, ty = (y - eb.y0) / et.textures[s].tile;
          const int tiles_x = (eb.width() + et.textures[s].tile - 1) / et.textures[s].tile;
          const size_t bit = size_t(ty) * size_t(tiles_x) + size_t(tx);
          sent = et.textures[s].tile_mask[bit / 8] >> (bit % 8) & 1;
        }
        if (written_near) {
          ++near;
          ASSERT_TRUE(sent) << what << ": sensor " << s << " texel " << x << ", " << y << " is in no square sent";
          // (4:2:0: the decoder's chroma upsampling reads the neighbouring blocks, which differ
          // in the atlas: close, not equal)
          if (params.subsample_chroma) {
            for (int c = 0; c < 3; ++c) ASSERT_NEAR(int(w.data[i + c]), int(d.data[i + c]), 40) << what << ": sensor " << s << " texel " << x << ", " << y;
          } else {
            ASSERT_EQ(std::memcmp(&w.data[i], &d.data[i], 3), 0) << what << ": sensor " << s << " texel " << x << ", " << y;
          }
        } else if (!sent) {
          ++black;
          EXPECT_EQ(d.data[i] | d.data[i + 1] | d.data[i + 2], 0) << what;
        }
      }
  }
  EXPECT_GT(near, 30000u) << what;
  EXPECT_GT(black, 0u) << what;
  std::printf("textures (%s): %zu bytes as tiles, %zu as whole boxes\n", what, et.texture_bytes(), ew.texture_bytes());
  }
}

TEST(AvatarCodec, BadTileMasksGiveErrors) {
  const Pipeline& p = pipeline();
  size_t k = 0;
  while (k < p.encoded.textures.size() && p.encoded.textures[k].tile == 0) ++k;
  ASSERT_LT(k, p.encoded.textures.size());
  DecodedAvatar d;
  auto expect_error = [&](const EncodedAvatar& e, const char* what) {
    Status s = decode_avatar(e, *p.cal, d);
    EXPECT_FALSE(s.ok()) << what;
  };
  EncodedAvatar e = p.encoded;
  e.textures[k].tile = 12;
  expect_error(e, "tile size 12");
  e = p.encoded;
  e.textures[k].tile_mask.push_back(0);
  expect_error(e, "mask longer than the box's squares");
  e = p.encoded;
  e.textures[k].tile_mask.pop_back();
  expect_error(e, "mask shorter");
  e = p.encoded;
  std::fill(e.textures[k].tile_mask.begin(), e.textures[k].tile_mask.end(), uint8_t(0));
  expect_error(e, "no square sent");
  e = p.encoded;
  for (uint8_t& m : e.textures[k].tile_mask) m = uint8_t(~m);
  expect_error(e, "atlas size differs from the mask's count");
  e = p.encoded;
  e.textures[k].tile = 0;
  expect_error(e, "a mask without a tile size");
  e = p.encoded;
  {
    const int tile = e.textures[k].tile, tx = (e.textures[k].box.width() + tile - 1) / tile, ty = (e.textures[k].box.height() + tile - 1) / tile;
    const size_t squares = size_t(tx) * size_t(ty);
    if (squares % 8) {
      e.textures[k].tile_mask.back() |= uint8_t(0x80);
      expect_error(e, "a bit past the last square");
    }
  }
}

TEST(AvatarCodec, FramesRoundTripThroughTheWireMessage) {
  const Pipeline& p = pipeline();
  v1::AvatarFrame msg;
  wire::to_proto(p.encoded, &msg);
  EXPECT_EQ(msg.geometry_bytes(), p.encoded.geometry.size());
  EXPECT_EQ(msg.texture_bytes(), p.encoded.texture_bytes());
  v1::AvatarFrame parsed;
  ASSERT_TRUE(parsed.ParseFromString(msg.SerializeAsString()));
  auto e = wire::from_proto(parsed);
  ASSERT_TRUE(e.ok()) << e.error();
  DecodedAvatar d;
  ASSERT_TRUE(decode_avatar(*e, *p.cal, d).ok());
  EXPECT_EQ(d.triangles, p.decoded.triangles);
  EXPECT_EQ(d.positions, p.decoded.positions);
  for (size_t s = 0; s < d.textures.size(); ++s) EXPECT_EQ(d.textures[s].data, p.decoded.textures[s].data);
  // Bad fields are refused before decoding.
  v1::AvatarFrame bad = parsed;
  bad.mutable_textures(0)->mutable_box()->set_width(100000);
  EXPECT_FALSE(wire::from_proto(bad).ok());
  bad = parsed;
  bad.mutable_geometry()->set_encoding(v1::GEOMETRY_RAW_F32);
  EXPECT_FALSE(wire::from_proto(bad).ok());
  bad = parsed;
  bad.set_texture_scale(0);
  EXPECT_FALSE(wire::from_proto(bad).ok());
  bad = parsed;
  bad.mutable_textures(0)->set_tile_size(1000);
  EXPECT_FALSE(wire::from_proto(bad).ok());
}

}  // namespace
}  // namespace tp
