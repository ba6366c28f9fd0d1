// Known answers for the grid geometry payload (TPM4): the reconstructor's mesh sent as its
// grid's bits, rebuilt by the decoder's own marching cubes: the same indices and sensors, the
// positions within half a 16-bit step of the mesh's box, in every mode and below level 1; a
// mesh its grid does not give is refused (and encode_avatar sends the mesh instead); bad
// payloads give errors.
#include <gtest/gtest.h>

#include <cstring>
#include <glm/gtc/matrix_transform.hpp>

#include "tp/capture/synth.h"
#include "tp/codec/avatar_codec.h"
#include "tp/core/bytes.h"
#include "tp/recon/eye_views.h"
#include "tp/recon/mc_cubes.h"

#include <random>

namespace tp {
namespace {

struct Capture {
  std::unique_ptr<SynthSource> src;
  std::shared_ptr<CalibrationSet> cal;
  CaptureFrame frame;
};

const Capture& capture() {
  static Capture* c = [] {
    auto* q = new Capture;
    auto src = SynthSource::create(SynthOptions{});
    EXPECT_TRUE(src.ok());
    q->src = std::move(*src);
    EXPECT_TRUE(q->src->render(0, q->frame).ok());
    q->cal = std::make_shared<CalibrationSet>(build_calibration(q->src->rig()));
    return q;
  }();
  return *c;
}

// The textured avatar of one viewer at `eye` in `mode`.
TexturedAvatar textured(glm::vec3 eye, ReconstructionMode mode, FrameStats* stats = nullptr) {
  const Capture& c = capture();
  Reconstructor rec(c.src->rig(), c.cal);
  DisplayParams mono;
  mono.eye_separation_m = 0.f;
  const ViewFeedback f = make_feedback(1, 0, {user_eyes(0, scene_from_head_look_at(eye, {0, 0, 1}), mono)}, mode);
  AvatarGeometry g;
  FrameStats st;
  EXPECT_TRUE(rec.run(c.frame, f, glm::mat4(1.f), {}, g, st).ok());
  if (stats) *stats = st;
  std::vector<const SensorMaps*> maps;
  for (size_t s = 0; s < c.src->rig().sensors.size(); ++s) maps.push_back(&rec.sensor_maps(s));
  TexturedAvatar t;
  EXPECT_TRUE(TextureBuilder(c.src->rig(), c.cal).build(g, c.frame, maps, t).ok());
  return t;
}

std::vector<uint8_t> sensors_of(const TexturedAvatar& t) {
  std::vector<uint8_t> s;
  triangle_sensors(t, s);
  return s;
}

TEST(GridCodec, RoundTripsInEveryModeAndBelowLevelOne) {
  struct Case {
    const char* what;
    glm::vec3 eye;
    ReconstructionMode mode;
  } cases[] = {{"mode I", {0, -2.5f, 1.5f}, ReconstructionMode::kI},
               {"mode IV in view", {0.8f, -2.2f, 1.6f}, ReconstructionMode::kIV},
               {"mode IV at 10 m", {0, -10.f, 1.5f}, ReconstructionMode::kIV}};
  for (const Case& k : cases) {
    FrameStats st;
    TexturedAvatar t = textured(k.eye, k.mode, &st);
    const AvatarGeometry& g = t.geometry;
    ASSERT_TRUE(g.grid) << k.what;
    ASSERT_GT(g.triangles.size(), 1000u) << k.what;
    Box3 box;
    auto bytes = encode_grid_geometry(g, sensors_of(t), 1, &box);
    ASSERT_TRUE(bytes.ok()) << k.what << ": " << bytes.error();
    ASSERT_TRUE(is_grid_geometry(bytes->data(), bytes->size()));
    std::vector<glm::vec3> pos;
    std::vector<glm::uvec3> tris;
    std::vector<uint8_t> sensor;
    Box3 decoded_box;
    Status s = decode_geometry(bytes->data(), bytes->size(), pos, tris, &decoded_box, &sensor);
    ASSERT_TRUE(s.ok()) << k.what << ": " << s.message();
    EXPECT_EQ(tris, g.triangles) << k.what << ": indices identical";
    EXPECT_EQ(sensor, sensors_of(t)) << k.what << ": sensors identical";
    ASSERT_EQ(pos.size(), g.positions.size());
    const glm::vec3 half_step = (box.max - box.min) / 65535.f * 0.5f;
    float worst = 0.f;
    for (size_t i = 0; i < pos.size(); ++i)
      for (int a = 0; a < 3; ++a) {
        ASSERT_LE(std::abs(pos[i][a] - g.positions[i][a]), half_step[a] + 1e-7f) << k.what << ", vertex " << i << ", axis " << a;
        worst = std::max(worst, std::abs(pos[i][a] - g.positions[i][a]) / half_step[a]);
      }
    // The encoder without the cube pass (by the vertices' sources) and with it give the same bytes,
    ASSERT_EQ(g.vertex_source.size(), g.positions.size()) << k.what << ": the texture builder keeps the vertices' sources";
    auto checked = encode_grid_geometry(g, sensors_of(t), 1, nullptr, true);
    ASSERT_TRUE(checked.ok()) << k.what << ": " << checked.error();
    EXPECT_EQ(*checked, *bytes) << k.what;
    // ... and so do the vertices' edges the reconstructor gives and those found from the masks.
    ASSERT_TRUE(g.grid->edge_key) << k.what;
    ASSERT_EQ(g.grid->edge_key->size(), g.source_vertices) << k.what << ": the reconstructor gives every vertex's edge";
    AvatarGeometry found = g;
    auto keyless = std::make_shared<SurfaceGrid>(*g.grid);
    keyless->edge_key.reset();
    found.grid = keyless;
    auto from_masks = encode_grid_geometry(found, sensors_of(t), 1);
    ASSERT_TRUE(from_masks.ok()) << k.what << ": " << from_masks.error();
    EXPECT_EQ(*from_masks, *bytes) << k.what;
    const double bits = 8.0 * double(bytes->size()) / double(g.triangles.size());
    AvatarGeometry canon = g;  // (the mesh payload numbers the vertices by first use)
    canonicalize_vertices(canon);
    auto mesh = encode_geometry(canon.positions, canon.triangles, 1);
    ASSERT_TRUE(mesh.ok());
    std::printf("%s: l = %.2f, %zu triangles, grid payload %zu bytes (%.1f bits per triangle) against the mesh's %zu; worst error %.2f of half a step\n",
                k.what, st.geometry_lod, g.triangles.size(), bytes->size(), bits, mesh->size(), worst);
    EXPECT_LT(bytes->size() * 2, mesh->size()) << k.what;
  }
}

// encode_avatar sends the grid where the geometry is its grid's canonical mesh, and the mesh
// where it is not (here one triangle's corners turned): both decode to the avatar's mesh.
TEST(GridCodec, AMeshTheGridDoesNotGiveIsSentAsTheMesh) {
  TexturedAvatar t = textured({0, -2.5f, 1.5f}, ReconstructionMode::kIV);
  const CalibrationSet& cal = *capture().cal;
  EncodedAvatar e;
  TexturedAvatar a = t;
  ASSERT_TRUE(encode_avatar(a, CodecParams{}, e).ok());
  EXPECT_TRUE(e.grid_geometry);
  DecodedAvatar d;
  ASSERT_TRUE(decode_avatar(e, cal, d).ok());
  EXPECT_EQ(d.triangles, t.geometry.triangles);

  // Corners turned are seen by the cube pass (check_mesh); the sources alone do not see them.
  TexturedAvatar b = t;
  glm::uvec3& tri = b.geometry.triangles[b.geometry.triangles.size() / 2];
  std::swap(tri.y, tri.z);
  EXPECT_FALSE(encode_grid_geometry(b.geometry, sensors_of(b), 1, nullptr, true).ok());
  CodecParams checking;
  checking.check_grid_mesh = true;
  ASSERT_TRUE(encode_avatar(b, checking, e).ok());
  EXPECT_FALSE(e.grid_geometry);
  ASSERT_TRUE(decode_avatar(e, cal, d).ok());
  AvatarGeometry canon = b.geometry;  // (the mesh payload's vertices come by first use)
  canonicalize_vertices(canon);
  EXPECT_EQ(d.triangles, canon.triangles);
  ASSERT_EQ(d.positions.size(), canon.positions.size());
  const glm::vec3 half_step = (e.quantization_box.max - e.quantization_box.min) / 65535.f * 0.5f;
  for (size_t i = 0; i < d.positions.size(); ++i)
    for (int k = 0; k < 3; ++k) ASSERT_LE(std::abs(d.positions[i][k] - canon.positions[i][k]), half_step[k] + 1e-7f) << "vertex " << i;

  TexturedAvatar c = t;
  c.geometry.positions[10].x += 0.004f;  // off its edge (a quarter voxel across it)
  EXPECT_FALSE(encode_grid_geometry(c.geometry, sensors_of(c), 1).ok());
  EXPECT_FALSE(encode_grid_geometry(c.geometry, sensors_of(c), 1, nullptr, true).ok());
  c.geometry.grid.reset();
  EXPECT_FALSE(encode_grid_geometry(c.geometry, sensors_of(c), 1).ok());
  // The last vertex (a vector's tail) two voxels along every axis: past its edge's end.
  TexturedAvatar f = t;
  f.geometry.positions.back() += glm::vec3(0.02f);
  EXPECT_FALSE(encode_grid_geometry(f.geometry, sensors_of(f), 1).ok());
}

// What the encoder checks without the cube pass, each broken once on a real avatar: the
// triangles' order (by sensor, then candidate), the vertices' order (that of their edges, no
// corner past them), and the vertices' sources (in the grid, distinct) and the edges the
// reconstructor gives them. Each gives an error; the avatar as made encodes. (A vertex no
// triangle uses is the decoder's to refuse.)
TEST(GridCodec, TheOrderIsCheckedWithoutTheCubePass) {
  const TexturedAvatar t = textured({0, -2.5f, 1.5f}, ReconstructionMode::kIV);
  ASSERT_TRUE(encode_grid_geometry(t.geometry, sensors_of(t), 1).ok());
  const size_t nt = t.geometry.triangles.size();
  ASSERT_GT(nt, 100u);
  {
    TexturedAvatar a = t;  // two triangles of one sensor swapped: out of candidate order
    std::swap(a.geometry.triangles[1], a.geometry.triangles[2]);
    std::swap(a.geometry.triangle_source[1], a.geometry.triangle_source[2]);
    auto r = encode_grid_geometry(a.geometry, sensors_of(a), 1);
    ASSERT_FALSE(r.ok());
    EXPECT_NE(r.error().find("candidate order"), std::string::npos) << r.error();
  }
  {
    TexturedAvatar a = t;  // the first and last vertices swapped: not in the order of their edges
    const uint32_t last = uint32_t(t.geometry.positions.size() - 1);
    for (glm::uvec3& tri : a.geometry.triangles)
      for (int j = 0; j < 3; ++j) tri[j] = tri[j] == 0 ? last : tri[j] == last ? 0 : tri[j];
    std::swap(a.geometry.positions[0], a.geometry.positions[last]);
    std::swap(a.geometry.vertex_source[0], a.geometry.vertex_source[last]);
    auto r = encode_grid_geometry(a.geometry, sensors_of(a), 1);
    ASSERT_FALSE(r.ok());
    EXPECT_NE(r.error().find("order of their edges"), std::string::npos) << r.error();
    // A corner past every vertex, at the first vector's last lane and the next one's first,
    // mid-list and at the very end (the vectorized check's lanes and tail); and one past 2^31.
    for (size_t corner : {size_t(15), size_t(16), 3 * nt / 2, 3 * nt - 1}) {
      for (const uint32_t bad : {uint32_t(t.geometry.positions.size() + 5), uint32_t(t.geometry.positions.size()), 0x80000005u}) {
        TexturedAvatar b = t;
        b.geometry.triangles[corner / 3][int(corner % 3)] = bad;
        auto rb = encode_grid_geometry(b.geometry, sensors_of(b), 1);
        ASSERT_FALSE(rb.ok()) << "corner " << corner;
        EXPECT_NE(rb.error().find("out of range"), std::string::npos) << rb.error();
      }
    }
    // A vertex no triangle uses (the one triangle of a vertex of the border left out), which
    // the encoder does not look for: the decoder refuses the payload.
    TexturedAvatar c = t;
    std::vector<uint32_t> uses(c.geometry.positions.size(), 0);
    for (const glm::uvec3& tri : c.geometry.triangles) ++uses[tri.x], ++uses[tri.y], ++uses[tri.z];
    size_t lone = 0;
    while (lone < nt && uses[c.geometry.triangles[lone].x] != 1 && uses[c.geometry.triangles[lone].y] != 1 && uses[c.geometry.triangles[lone].z] != 1) ++lone;
    ASSERT_LT(lone, nt) << "a triangle with a vertex of its own";
    std::vector<uint8_t> sensors = sensors_of(c);
    c.geometry.triangles.erase(c.geometry.triangles.begin() + ptrdiff_t(lone));
    c.geometry.triangle_source.erase(c.geometry.triangle_source.begin() + ptrdiff_t(lone));
    sensors.erase(sensors.begin() + ptrdiff_t(lone));
    auto rc = encode_grid_geometry(c.geometry, sensors, 1);
    ASSERT_TRUE(rc.ok()) << rc.error();
    {
      std::vector<glm::vec3> pos;
      std::vector<glm::uvec3> tris;
      const Status ds = decode_geometry(rc->data(), rc->size(), pos, tris);
      ASSERT_FALSE(ds.ok());
      EXPECT_NE(ds.message().find("number of vertices"), std::string::npos) << ds.message();
    }
  }
  {
    TexturedAvatar a = t;  // two vertices from one edge
    a.geometry.vertex_source[5] = a.geometry.vertex_source[4];
    EXPECT_FALSE(encode_grid_geometry(a.geometry, sensors_of(a), 1).ok());
    a.geometry.vertex_source[5] = 0xFFFFFFF0u;  // not an edge vertex of the grid
    EXPECT_FALSE(encode_grid_geometry(a.geometry, sensors_of(a), 1).ok());
  }
  {
    // The edges the reconstructor gives: one outside the bricks, one moved to another axis of
    // its voxel (the vertex then lies off it).
    const uint32_t src = t.geometry.vertex_source[7];
    for (const bool outside : {true, false}) {
      TexturedAvatar a = t;
      auto grid = std::make_shared<SurfaceGrid>(*t.geometry.grid);
      auto keys = std::make_shared<std::vector<uint32_t>>(*grid->edge_key);
      grid->edge_key = keys;
      uint32_t& key = (*keys)[src];
      key = outside ? uint32_t(grid->bricks.size() * kBrickEdges) : (key % 3 == 2 ? key - 1 : key + 1);
      a.geometry.grid = grid;
      auto r = encode_grid_geometry(a.geometry, sensors_of(a), 1);
      ASSERT_FALSE(r.ok()) << outside;
      EXPECT_NE(r.error().find(outside ? "outside the bricks" : "off its edge"), std::string::npos) << r.error();
    }
  }
}

// A grid the caller holds keeps its vertices' edges while the reconstructor runs other captures
// (its edges' buffer is never written again), and still encodes to the same bytes.
TEST(GridCodec, AHeldGridKeepsItsEdges) {
  const Capture& c = capture();
  CaptureFrame other;
  ASSERT_TRUE(c.src->render(1, other).ok());
  ReconstructionParams rp;
  rp.reuse_images = false;
  Reconstructor rec(c.src->rig(), c.cal, rp);
  DisplayParams mono;
  mono.eye_separation_m = 0.f;
  const ViewFeedback f = make_feedback(1, 0, {user_eyes(0, scene_from_head_look_at({0, -2.5f, 1.5f}, {0, 0, 1}), mono)}, ReconstructionMode::kIV);
  AvatarGeometry held, g;
  FrameStats st;
  ASSERT_TRUE(rec.run(c.frame, f, glm::mat4(1.f), {}, held, st).ok());
  ASSERT_TRUE(held.grid && held.grid->edge_key);
  const std::vector<uint32_t> edges = *held.grid->edge_key;
  for (int k = 0; k < 4; ++k) {
    ASSERT_TRUE(rec.run(k % 2 ? c.frame : other, f, glm::mat4(1.f), {}, g, st).ok());
    ASSERT_TRUE(g.grid && g.grid->edge_key);
    EXPECT_NE(g.grid->edge_key.get(), held.grid->edge_key.get()) << k;
  }
  EXPECT_EQ(*held.grid->edge_key, edges) << "a held grid's edges were written";
}

// A viewer looking away from the avatar: no brick visible, no triangle; the grid payload of
// nothing round-trips through the whole avatar frame.
TEST(GridCodec, NothingVisibleRoundTrips) {
  const Capture& c = capture();
  Reconstructor rec(c.src->rig(), c.cal);
  DisplayParams mono;
  mono.eye_separation_m = 0.f;
  // Eye at 2.5 m in front, looking away from the avatar.
  const ViewFeedback f = make_feedback(1, 0, {user_eyes(0, scene_from_head_look_at({0, -2.5f, 1.5f}, {0, -6.f, 1.5f}), mono)},
                                       ReconstructionMode::kIV);
  AvatarGeometry g;
  FrameStats st;
  ASSERT_TRUE(rec.run(c.frame, f, glm::mat4(1.f), {}, g, st).ok());
  ASSERT_EQ(g.triangles.size(), 0u);
  ASSERT_TRUE(g.grid);
  std::vector<const SensorMaps*> maps;
  for (size_t s = 0; s < c.src->rig().sensors.size(); ++s) maps.push_back(&rec.sensor_maps(s));
  TexturedAvatar empty;
  ASSERT_TRUE(TextureBuilder(c.src->rig(), c.cal).build(g, c.frame, maps, empty).ok());
  EncodedAvatar e;
  ASSERT_TRUE(encode_avatar(empty, CodecParams{}, e).ok());
  EXPECT_TRUE(e.grid_geometry);
  DecodedAvatar d;
  Status s = decode_avatar(e, *c.cal, d);
  ASSERT_TRUE(s.ok()) << s.message();
  EXPECT_TRUE(d.triangles.empty());
  EXPECT_TRUE(d.positions.empty());
}

// The header's fields and the body's sections, rewritten one at a time: every one gives an
// error, never a crash (the fuzz target runs arbitrary bytes, under sanitizers).
// The crossing cubes listed in vector registers (AVX-512, where the CPU has it) are those of the
// row-by-row list, in its order with the same cases, on random bricks with few and with many
// crossings and unintegrated voxels.
TEST(GridCodec, VectorCubeListIsTheRowByRowList) {
  std::mt19937 rng(11);
  for (int trial = 0; trial < 200; ++trial) {
    RowMasks m;
    const uint32_t keep = trial % 4 == 0 ? 0u : (trial % 4 == 1 ? 0x7FFu : uint32_t(rng()));
    for (int y = 0; y <= kBrickSide; ++y)
      for (int z = 0; z <= kBrickSide; ++z) {
        m.neg[y][z] = (uint32_t(rng()) & 0x7FFu) ^ keep;
        m.valid[y][z] = trial % 3 == 0 ? 0x7FFu : (uint32_t(rng()) | uint32_t(rng())) & 0x7FFu;
      }
    uint32_t crossing[kBrickSide][kBrickSide], artificial = 0;
    const uint32_t count = crossing_cubes(m, crossing, artificial);
    std::vector<uint32_t> plain(kBrickVoxels + 16), vec(kBrickVoxels + 16);
    const uint32_t np = list_crossing_cubes(m, crossing, plain.data(), false);
    const uint32_t nv = list_crossing_cubes(m, crossing, vec.data(), true);
    ASSERT_EQ(np, count) << trial;
    ASSERT_EQ(nv, count) << trial;
    plain.resize(np), vec.resize(nv);
    EXPECT_EQ(vec, plain) << trial;
  }
}

TEST(GridCodec, BadPayloadsGiveErrors) {
  TexturedAvatar t = textured({0, -2.5f, 1.5f}, ReconstructionMode::kIV);
  auto good = encode_grid_geometry(t.geometry, sensors_of(t), 1);
  ASSERT_TRUE(good.ok());
  // magic, 5 counts, dims, origin, voxel, steps, box, sensor bits, the two frames' sizes
  constexpr size_t kHeader = 92, kSensorBits = 80, kFrames = 84;
  uint32_t nv = 0, nt = 0, nc = 0, slots = 0, bricks_bytes = 0, sensor_bits = 0, edge_steps = 0, frame[2] = {};
  std::memcpy(&nv, good->data() + 4, 4);
  std::memcpy(&nt, good->data() + 8, 4);
  std::memcpy(&nc, good->data() + 12, 4);
  std::memcpy(&slots, good->data() + 16, 4);
  std::memcpy(&bricks_bytes, good->data() + 20, 4);
  std::memcpy(&edge_steps, good->data() + 52, 4);
  std::memcpy(&sensor_bits, good->data() + kSensorBits, 4);
  std::memcpy(frame, good->data() + kFrames, 8);
  ASSERT_LT(nt, nc) << "mode IV keeps only some candidates";
  ASSERT_EQ(sensor_bits, 2u) << "four sensors";
  ASSERT_GE(edge_steps, 2048u) << "4 more bits a step: the front half of the avatar is thin along y";
  ASSERT_LT(edge_steps, 4096u);
  const size_t high_size = (size_t(nv) * 4 + 7) / 8;
  ASSERT_EQ(good->size(), kHeader + frame[0] + frame[1] + high_size + nv);
  // The frames (grid, sensors) decompressed, and the steps' high parts (packed, as they are),
  // then their low bytes.
  std::vector<uint8_t> body[3];
  const size_t sizes[2] = {size_t(bricks_bytes) + size_t(slots) * 400 + (nc + 7) / 8, (size_t(nt) * 2 + 7) / 8};
  for (size_t k = 0, at = kHeader; k < 2; at += frame[k], ++k) {
    auto f = zstd_decompress(good->data() + at, frame[k], sizes[k], sizes[k]);
    ASSERT_TRUE(f.ok()) << k;
    body[k] = *f;
  }
  body[2].assign(good->end() - ptrdiff_t(nv + high_size), good->end() - ptrdiff_t(nv));
  const std::vector<uint8_t> low(good->end() - ptrdiff_t(nv), good->end());
  std::vector<glm::vec3> pos;
  std::vector<glm::uvec3> tris;
  std::vector<uint8_t> sensor;
  auto decodes = [&](const Bytes& b) { return decode_geometry(b.data(), b.size(), pos, tris, nullptr, &sensor).ok(); };
  // The payload from frames' contents, a header field set, the frames' sizes as they come out.
  struct Field {
    const char* what;
    size_t at;
    uint32_t value;
  };
  auto rebuilt = [&](const std::vector<uint8_t>* parts, std::initializer_list<Field> fields = {}) {
    Bytes b(good->begin(), good->begin() + kHeader);
    Bytes z[2];
    for (int k = 0; k < 2; ++k) {
      if (!parts[k].empty()) z[k] = zstd_compress(parts[k].data(), parts[k].size(), 1);
      const uint32_t n = uint32_t(z[k].size());
      std::memcpy(b.data() + kFrames + 4 * k, &n, 4);
    }
    for (const Field& f : fields) std::memcpy(b.data() + f.at, &f.value, 4);
    for (const Bytes& zk : z) b.insert(b.end(), zk.begin(), zk.end());
    b.insert(b.end(), parts[2].begin(), parts[2].end());
    b.insert(b.end(), low.begin(), low.end());
    return b;
  };
  ASSERT_TRUE(decodes(rebuilt(body))) << "the rebuilt payload itself decodes";
  for (size_t cut : {size_t(0), size_t(3), size_t(40), kHeader, good->size() / 2, good->size() - 1})
    EXPECT_FALSE(decodes(Bytes(good->begin(), good->begin() + ptrdiff_t(cut)))) << "cut at " << cut;
  const Field fields[] = {{"vertex count + 1", 4, nv + 1},     {"triangle count + 1", 8, nt + 1}, {"candidates + 1", 12, nc + 1},
                          {"candidates - 1", 12, nc - 1},      {"bricks + 1", 16, slots + 1},     {"bricks 2^20", 16, 1u << 20},
                          {"brick bytes 0", 20, 0},            {"dims x 0", 24, 0},               {"dims x 2^16", 24, 1u << 16},
                          {"voxel NaN", 48, 0x7fc00000u},      {"voxel 0", 48, 0},                {"edge steps 0", 52, 0},
                          {"edge steps 2^16", 52, 1u << 16},   {"edge steps 255", 52, 255},       {"vertex count - 1", 4, nv - 1},
                          {"sensor bits 3", kSensorBits, 3},   {"sensor bits 4", kSensorBits, 4}, {"box min NaN", 56, 0x7fc00000u},
                          {"grid frame + 1", kFrames, frame[0] + 1}, {"sensors frame - 1", kFrames + 4, frame[1] - 1},
                          {"edge steps 4096 (8 high bits a step)", 52, 4096}};
  for (const Field& f : fields) EXPECT_FALSE(decodes(rebuilt(body, {f}))) << f.what;
  {
    // The sensors repacked at 8 bits decode the same; one of them 255 does not; bits set past the
    // last triangle in the packed byte do not.
    std::vector<uint8_t> parts[3] = {body[0], std::vector<uint8_t>(nt), body[2]};
    for (uint32_t i = 0; i < nt; ++i) parts[1][i] = uint8_t((body[1][i / 4] >> (2 * (i % 4))) & 3u);
    EXPECT_TRUE(decodes(rebuilt(parts, {{"sensor bits 8", kSensorBits, 8}}))) << "sensors at 8 bits";
    parts[1][nt / 2] = 255;
    EXPECT_FALSE(decodes(rebuilt(parts, {{"sensor bits 8", kSensorBits, 8}}))) << "sensor 255";
    ASSERT_NE(nt % 4, 0u) << "the packed sensors end inside a byte";
    std::vector<uint8_t> past[3] = {body[0], body[1], body[2]};
    past[1].back() |= 0x80;
    EXPECT_FALSE(decodes(rebuilt(past))) << "sensor bits past the triangles";
  }
  {
    // The brick list decoded, changed and encoded again (the header's sizes to match).
    std::vector<int32_t> bricks;
    const uint8_t* q = body[0].data();
    int32_t prev = 0;
    for (uint32_t i = 0; i < slots; ++i) {
      uint32_t z = 0;
      ASSERT_TRUE(get_varint(q, body[0].data() + bricks_bytes, z));
      prev += int32_t(z >> 1) ^ -int32_t(z & 1);
      bricks.push_back(prev);
    }
    auto with_bricks = [&](const std::vector<int32_t>& list) {
      std::vector<uint8_t> parts[3] = {{}, body[1], body[2]};
      int32_t last = 0;
      for (int32_t b : list) {
        const int32_t d = b - last;
        last = b;
        put_varint(parts[0], (uint32_t(d) << 1) ^ uint32_t(d >> 31));
      }
      const uint32_t n = uint32_t(parts[0].size());
      parts[0].insert(parts[0].end(), body[0].begin() + bricks_bytes, body[0].end());
      return rebuilt(parts, {{"brick bytes", 20, n}});
    };
    EXPECT_TRUE(decodes(with_bricks(bricks))) << "the same list encoded again";
    std::vector<int32_t> twice = bricks;
    twice[1] = twice[0];
    EXPECT_FALSE(decodes(with_bricks(twice))) << "a brick twice";
    std::vector<int32_t> outside = bricks;
    outside[0] = -1;
    EXPECT_FALSE(decodes(with_bricks(outside))) << "a brick before the grid";
    outside[0] = 1 << 24;
    EXPECT_FALSE(decodes(with_bricks(outside))) << "a brick past the grid";
  }
  const size_t masks = bricks_bytes, kept_bits = masks + size_t(slots) * 400;
  auto with_grid = [&](const std::vector<uint8_t>& grid) {
    std::vector<uint8_t> parts[3] = {grid, body[1], body[2]};
    return rebuilt(parts);
  };
  {
    std::vector<uint8_t> b = body[0];
    size_t i = kept_bits;
    while (b[i] == 0) ++i;
    b[i] = uint8_t(b[i] & (b[i] - 1));
    EXPECT_FALSE(decodes(with_grid(b))) << "a kept bit cleared";
  }
  {
    std::vector<uint8_t> parts[3] = {body[0], body[1], body[2]};
    parts[2][nv / 4] = 255;  // (two high parts of 15: past the steps)
    EXPECT_FALSE(decodes(rebuilt(parts))) << "a vertex past its edge";
    if (nv % 2) {
      parts[2] = body[2];
      parts[2].back() |= 0x10;
      EXPECT_FALSE(decodes(rebuilt(parts))) << "step bits past the vertices";
    }
  }
  {
    std::vector<uint8_t> b = body[0];
    // A bit past x = 9 in a row of integrated bits (the high byte plane of the second array):
    // a voxel of the next brick, which may not be sent (the fuzzer's find).
    b[masks + size_t(slots) * 300] |= 0x04;
    EXPECT_FALSE(decodes(with_grid(b))) << "a mask bit past the brick";
  }
  {
    std::vector<uint8_t> b = body[0];
    // Every integrated bit of the masks cleared: no triangle at all, against the header's.
    std::fill(b.begin() + ptrdiff_t(masks + size_t(slots) * 200), b.begin() + ptrdiff_t(kept_bits), 0);
    EXPECT_FALSE(decodes(with_grid(b))) << "masks that make other triangles";
  }
}

}  // namespace
}  // namespace tp
