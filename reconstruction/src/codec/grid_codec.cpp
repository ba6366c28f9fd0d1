// The grid geometry payload (docs/formats.md, "Avatar grid geometry payload"): instead of the
// mesh, what it was made from. The reconstructor's mesh is marching cubes over the visible
// bricks' "negative" and "integrated" bits, so those bits give every candidate triangle and its
// corners as edges of the grid; the payload adds which candidates passed the back-face test,
// each kept triangle's sensor (which fixes the canonical order: grouped by sensor, vertices in
// the order of their edges), and each vertex's place along its edge. On the default capture
// that is 9 bits per triangle in mode I and 12.6 in mode IV against 26.6-28.2 for the mesh
// (docs/measuring.md, session 14).
#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>

#include "tp/codec/avatar_codec.h"
#include "tp/core/bytes.h"
#include "tp/core/mesh.h"
#include "tp/core/vectorize.h"
#include "tp/recon/mc_cubes.h"

namespace tp {

namespace {

constexpr uint32_t kGridMagic = 0x344d5054;  // "TPM4"
constexpr uint32_t kMaxTriangles = 1u << 24;
constexpr uint8_t kNotKept = 255;
constexpr int kMaxGridDim = 4096;
constexpr int64_t kMaxGridCells = 1 << 20;  // bricks of the grid
constexpr float kSteps = 65535.f;

// Three vertex ids, not zeroed when made (the candidates are sized to a bound, then written).
struct Tri3 {
  uint32_t v[3];
  Tri3() {}
  Tri3(uint32_t a, uint32_t b, uint32_t c) : v{a, b, c} {}
};

struct GridScratch {
  std::vector<int32_t> slot_of;         // per grid brick: its slot, -1 when not sent (-1 everywhere between calls)
  std::vector<RowMasks> masks;          // per slot: its extended rows
  std::vector<std::array<int32_t, 8>> nb;  // per slot: its 2 x 2 x 2 neighbourhood as slots
  std::vector<RowEdges> edges;          // per slot: its own crossing edges
  std::vector<uint32_t> vertex_offset;  // per slot: the id of its first edge's vertex
  std::vector<glm::vec3> first_voxel;   // per slot: its first voxel's centre
  std::vector<uint32_t> edge_key;       // per edge vertex of the bricks: slot * kBrickEdges + ((z * 10 + y) * 10 + x) * 3 + axis
  std::vector<Tri3> candidates;         // one brick's candidate triangles, as edge vertex ids
  std::vector<uint32_t> vertex_id;      // per edge vertex: its number in the canonical mesh
  std::vector<uint8_t> sensor_of;       // per candidate: its sensor, kNotKept
  std::vector<uint32_t> vertex_key;     // per vertex of the canonical mesh: its edge (as edge_key)
  std::vector<uint32_t> steps;          // the decoder's: per vertex, its step along its edge
  SurfaceGrid grid;                     // the decoder's
};

BrickGrid brick_grid(const SurfaceGrid& g) {
  BrickGrid b;
  b.origin = g.origin;
  b.voxel = g.voxel;
  b.dims = g.dims;
  return b;
}

Status check_grid_shape(glm::ivec3 dims, float voxel, glm::vec3 origin, size_t bricks) {
  for (int k = 0; k < 3; ++k)
    if (dims[k] < 1 || dims[k] > kMaxGridDim || !std::isfinite(origin[k])) return Status::error("grid geometry: grid out of range");
  if (int64_t(dims.x) * dims.y * dims.z > kMaxGridCells) return Status::error("grid geometry: grid out of range");
  if (!(voxel > 0.f) || !(voxel < 100.f)) return Status::error("grid geometry: voxel size out of range");
  if (bricks > size_t(kMaxGridBricks) || int64_t(bricks) > int64_t(dims.x) * dims.y * dims.z)
    return Status::error("grid geometry: too many bricks");
  return Status::ok_status();
}

// The edge vertices of g's bricks: each brick's extended rows, 2 x 2 x 2 neighbourhood, owned
// crossing edges and first voxel centre, and per edge vertex (numbered as the reconstructor
// numbers its vertices: brick by brick, then rows, axes, x) its edge (slot * kBrickEdges +
// ((z * 10 + y) * 10 + x) * 3 + axis) in sc.edge_key. An error for a brick outside the grid or
// sent twice.
Status grid_edges(const SurfaceGrid& g, GridScratch& sc) {
  const BrickGrid grid = brick_grid(g);
  const int cells = grid.count();
  const size_t slots = g.bricks.size();
  if (g.neg.size() != slots * kBrickRows || g.valid.size() != slots * kBrickRows) return Status::error("grid geometry: masks do not match the bricks");
  if (sc.slot_of.size() < size_t(cells)) sc.slot_of.resize(size_t(cells), -1);
  Status status = Status::ok_status();
  size_t placed = 0;
  for (; placed < slots; ++placed) {
    const int32_t b = g.bricks[placed];
    if (b < 0 || b >= cells) {
      status = Status::error("grid geometry: brick outside the grid");
      break;
    }
    if (sc.slot_of[size_t(b)] >= 0) {
      status = Status::error("grid geometry: a brick sent twice");
      break;
    }
    sc.slot_of[size_t(b)] = int32_t(placed);
  }
  if (status.ok()) {
    sc.masks.resize(slots);
    sc.nb.resize(slots);
    sc.edges.resize(slots);
    sc.vertex_offset.resize(slots + 1);
    sc.first_voxel.resize(slots);
    uint32_t vertices = 0;
    for (size_t s = 0; s < slots; ++s) {
      const glm::ivec3 bc = grid.coord(g.bricks[s]);
      sc.first_voxel[s] = grid.voxel_center(bc, glm::ivec3(0));
      for (int k = 0; k < 8; ++k) {
        const glm::ivec3 c = bc + glm::ivec3(k & 1, (k >> 1) & 1, (k >> 2) & 1);
        sc.nb[s][size_t(k)] = grid.contains(c) ? sc.slot_of[size_t(grid.index(c))] : -1;
      }
      extend_row_masks(g.neg.data(), g.valid.data(), sc.nb[s].data(), sc.masks[s]);
      sc.vertex_offset[s] = vertices;
      vertices += owned_edges(sc.masks[s], sc.edges[s]);
    }
    sc.vertex_offset[slots] = vertices;
    // Each edge vertex's place, in the order of the ids (rows, then axes, then x): one store a
    // vertex (the cube pass writing it at every look-up was a store per corner of a cube).
    sc.edge_key.resize(vertices);
    uint32_t* key = sc.edge_key.data();
    for (size_t s = 0; s < slots; ++s) {
      const RowEdges& e = sc.edges[s];
      uint32_t* k = key + sc.vertex_offset[s];
      const uint32_t first = uint32_t(s) * uint32_t(kBrickEdges);
      for (int h = 0; h < 2; ++h)
        for (uint64_t rows = e.rows[h]; rows; rows &= rows - 1) {  // (the rows with any)
          const int r = h * 64 + __builtin_ctzll(rows);
          for (int a = 0; a < 3; ++a)
            for (uint32_t bits = e.bits[r][a]; bits; bits &= bits - 1) *k++ = first + uint32_t((r * kBrickSide + __builtin_ctz(bits)) * 3 + a);
        }
    }
  }
  for (size_t s = 0; s < placed; ++s) sc.slot_of[size_t(g.bricks[s])] = -1;
  return status;
}

// The canonical mesh of g's kept candidates. The candidates are every triangle the crossing
// cubes of g's bricks make, in the reconstructor's order (candidate c: the c-th), by the
// reconstructor's own passes (brick_vertices' owned_edges, brick_triangles' cube_triangles);
// candidate c is kept with sensor sc.sensor_of[c] (kNotKept: not kept; nc entries). The kept
// ones, grouped by sensor (stable), are the triangles; the edge vertices they use are the
// vertices, in edge order (as grid_edges numbers them), and each one's edge goes to
// sc.vertex_key. A brick's triangles are made into a buffer of its own and the kept ones moved
// to their group at once (a cube without a kept triangle is only counted). An error unless the
// bricks make exactly nc candidates.
Status grid_mesh(const SurfaceGrid& g, uint64_t nc, GridScratch& sc, std::vector<glm::uvec3>& triangles, std::vector<uint8_t>& sensor) {
  if (sc.sensor_of.size() != nc) return Status::error("grid geometry: no sensor per candidate");
  TP_RETURN_IF_ERROR(grid_edges(g, sc));
  const size_t slots = g.bricks.size();
  // Each group's first place (the kept triangles per sensor, counted first).
  uint32_t next[256] = {};
  {
    // (four histograms, summed after: runs of one sensor would chain every increment to the
    // last one's store)
    uint32_t count[257] = {}, part[3][256] = {};
    const uint8_t* so = sc.sensor_of.data();
    uint64_t c = 0;
    for (; c + 4 <= nc; c += 4) ++count[size_t(so[c]) + 1], ++part[0][so[c + 1]], ++part[1][so[c + 2]], ++part[2][so[c + 3]];
    for (; c < nc; ++c) ++count[size_t(so[c]) + 1];
    for (int k = 0; k < 256; ++k) count[k + 1] += part[0][k] + part[1][k] + part[2][k];
    for (int k = 0; k < 255; ++k) next[k + 1] = next[k] + count[k + 1];
    const size_t nt = size_t(next[254]) + count[255];
    triangles.resize(nt);
    sensor.resize(nt);
    for (int k = 0; k < 255; ++k) std::fill_n(sensor.begin() + next[k], count[k + 1], uint8_t(k));
  }
  sc.candidates.resize(size_t(kBrickVoxels) * kMcMaxTriangles);
  const uint8_t* sensor_of = sc.sensor_of.data();
  uint64_t at = 0;  // the brick's first candidate
  for (size_t s = 0; s < slots; ++s) {
    uint32_t crossing[kBrickSide][kBrickSide], artificial = 0;
    crossing_cubes(sc.masks[s], crossing, artificial);
    // (the candidates past nc are never made: the count check below fails)
    auto want = [&](uint32_t k, int n) {
      for (uint64_t c = at + k; c < at + k + uint64_t(n) && c < nc; ++c)
        if (sensor_of[c] != kNotKept) return true;
      return false;
    };
    const uint32_t made = cube_triangles(sc.masks[s], crossing, sc.nb[s].data(), sc.edges.data(), sc.vertex_offset.data(),
                                         sc.candidates.data(), want);
    if (at + made > nc) return Status::error("grid geometry: more triangles than the header says");
    for (uint32_t t = 0; t < made; ++t) {
      const uint8_t k = sensor_of[at + t];
      if (k == kNotKept) continue;
      const Tri3& c = sc.candidates[t];
      triangles[next[k]++] = {c.v[0], c.v[1], c.v[2]};
    }
    at += made;
  }
  if (at != nc) return Status::error("grid geometry: the grid makes another number of triangles than the header says");
  // The edge vertices the triangles use, numbered in edge order (one flag per corner, then a
  // running count over the edges: no chain from corner to corner), and the corners renamed.
  const size_t ne = sc.edge_key.size();
  sc.vertex_id.assign(ne, 0u);
  uint32_t* id = sc.vertex_id.data();
  for (const glm::uvec3& t : triangles) id[t.x] = id[t.y] = id[t.z] = 1u;
  sc.vertex_key.resize(ne + 1);  // (+1: the store past the last vertex below)
  uint32_t* vertex_key = sc.vertex_key.data();
  const uint32_t* key = sc.edge_key.data();
  uint32_t n = 0;
  for (size_t e = 0; e < ne; ++e) {
    const uint32_t used = id[e];
    id[e] = n;
    vertex_key[n] = key[e];
    n += used;
  }
  sc.vertex_key.resize(n);
  for (glm::uvec3& t : triangles) t = {id[t.x], id[t.y], id[t.z]};
  return Status::ok_status();
}

// An edge key's axis and start: its voxel centre, the brick's first voxel centre plus whole
// voxels (as brick_vertices places its vertices); for the vectorized passes below (inlined: the
// brick's first voxel gathered, the divisions by constants as multiplies).
inline void edge_start(uint32_t key, const float* first_voxel, float voxel, float& x, float& y, float& z, uint32_t& axis) {
  const uint32_t slot = key / uint32_t(kBrickEdges), local = key % uint32_t(kBrickEdges);
  const uint32_t v = local / 3u;
  axis = local % 3u;
  x = first_voxel[3 * slot] + float(int(v % 10u)) * voxel;
  y = first_voxel[3 * slot + 1] + float(int((v / 10u) % 10u)) * voxel;
  z = first_voxel[3 * slot + 2] + float(int(v / 100u)) * voxel;
}

// Each vertex's step along its edge (key: as edge_key), of `steps` over the voxel, rounded half
// away from zero (as lround); false when a vertex lies off its edge (more than a thousandth of
// the voxel across it, or past its ends). Vectorized across vertices, as place_vertices, and
// without fused multiply-adds, so every machine sends the same steps.
TP_CLONES TP_NO_FP_CONTRACT bool vertex_steps(const uint32_t* key, const float* pos, const float* first_voxel, float voxel, uint32_t steps, int n,
                                          uint16_t* q) {
#if defined(__clang__)
#pragma clang fp contract(off)
#endif
  const float off_edge = 1e-3f * voxel, fsteps = float(steps);
  int off = 0;
#pragma omp simd reduction(| : off)
  for (int i = 0; i < n; ++i) {
    float sx, sy, sz;
    uint32_t axis;
    edge_start(key[i], first_voxel, voxel, sx, sy, sz, axis);
    const float dx = pos[3 * i] - sx, dy = pos[3 * i + 1] - sy, dz = pos[3 * i + 2] - sz;
    const float along = axis == 0u ? dx : (axis == 1u ? dy : dz);
    const float ax = axis == 0u ? 0.f : std::abs(dx), ay = axis == 1u ? 0.f : std::abs(dy), az = axis == 2u ? 0.f : std::abs(dz);
    const float across = std::max(ax, std::max(ay, az));
    const float t = along / voxel;
    off |= int(!(across <= off_edge)) | int(!(t > -1e-3f)) | int(!(t < 1.001f));
    const float x = (t > 0.f ? (t < 1.f ? t : 1.f) : 0.f) * fsteps;  // (NaN: flagged above, 0 here)
    const int whole = int(x);
    q[i] = uint16_t(whole + int(x - float(whole) >= 0.5f));  // (x >= 0: lround, the fraction exact)
  }
  return !off;
}

// The vertices from their edges and steps, vectorized across vertices: the edge's start plus
// the step along the edge's axis.
TP_CLONES void place_vertices(const uint32_t* key, const uint32_t* step, const float* first_voxel, float voxel, float step_m, int n, float* out) {
#pragma omp simd
  for (int i = 0; i < n; ++i) {
    float x, y, z;
    uint32_t axis;
    edge_start(key[i], first_voxel, voxel, x, y, z, axis);
    const float d = float(int(step[i])) * step_m;
    out[3 * i] = x + (axis == 0u ? d : 0.f);
    out[3 * i + 1] = y + (axis == 1u ? d : 0.f);
    out[3 * i + 2] = z + (axis == 2u ? d : 0.f);
  }
}

// Steps along an edge: fine enough that a vertex moves by at most 0.8 of half a 16-bit step
// of the box along any axis (as precise as the mesh payload, TPG2).
uint32_t edge_steps(const SurfaceGrid& g, const Box3& box) {
  float least = 0.f;
  for (int k = 0; k < 3; ++k) {
    const float e = box.max[k] - box.min[k];
    if (e > 0.f && (least == 0.f || e < least)) least = e;
  }
  if (!(least > 0.f)) return 1;
  return uint32_t(std::clamp(std::ceil(1.25 * double(g.voxel) * double(kSteps) / double(least)), 1.0, 65535.0));
}

// Whether v[0, n) grows strictly (vectorized: unsigned comparisons need more than baseline
// x86-64, so a clone per instruction set).
TP_CLONES bool strictly_growing(const uint32_t* v, size_t n) {
  int falls = 0;
#pragma omp simd reduction(| : falls)
  for (size_t i = 1; i < n; ++i) falls |= int(v[i] <= v[i - 1]);
  return !falls;
}

// Whether (sensor, source) of triangles [0, n) grows strictly, as one key (sources below 2^24,
// sensors below 255): grouped by sensor, in candidate order within a group.
TP_CLONES bool grouped_in_order(const uint8_t* sensor, const uint32_t* source, size_t n) {
  int falls = 0;
#pragma omp simd reduction(| : falls)
  for (size_t k = 1; k < n; ++k) falls |= int(((uint32_t(sensor[k]) << 24) | source[k]) <= ((uint32_t(sensor[k - 1]) << 24) | source[k - 1]));
  return !falls;
}

// Without the cube pass: each vertex's edge from its id among the grid's edge vertices
// (geometry.vertex_source), and the order the decoder's canonical mesh has, checked on the
// mesh itself: triangles grouped by sensor, in candidate order within a group (the sources
// are distinct candidates: checked by the caller), vertices in the order of their edges (as
// the reconstructor gives them), each a distinct edge vertex. Not looked at again here: that
// a candidate's corners are the edges its cube gives (the reconstructor's own cube pass,
// mc_cubes.h: ~1 ms in mode I; check_mesh runs it), that every vertex is a corner (the decoder
// refuses a payload whose triangles use another number of vertices than it holds), and the
// edges the reconstructor gives its vertices (SurfaceGrid::edge_key) beyond lying in the
// bricks: vertex_steps then checks that each vertex lies on its edge.
Status canonical_order(const AvatarGeometry& geometry, const std::vector<uint8_t>& sensor, const SurfaceGrid& g, GridScratch& sc) {
  // The edges from the reconstructor where it gives them (one per source vertex), else from
  // the masks (grid_edges: ~0.4 ms in mode I).
  const bool given = g.edge_key && g.edge_key->size() == geometry.source_vertices;
  if (given) {
    const BrickGrid grid = brick_grid(g);
    const size_t slots = g.bricks.size();
    if (g.neg.size() != slots * kBrickRows || g.valid.size() != slots * kBrickRows) return Status::error("grid geometry: masks do not match the bricks");
    sc.first_voxel.resize(slots);
    for (size_t s = 0; s < slots; ++s) {
      if (g.bricks[s] < 0 || g.bricks[s] >= grid.count()) return Status::error("grid geometry: brick outside the grid");
      sc.first_voxel[s] = grid.voxel_center(grid.coord(g.bricks[s]), glm::ivec3(0));
    }
  } else {
    TP_RETURN_IF_ERROR(grid_edges(g, sc));
  }
  const std::vector<uint32_t>& edge_key = given ? *g.edge_key : sc.edge_key;
  const size_t nt = geometry.triangles.size(), nv = geometry.positions.size();
  // (sensor, source) as one key that must grow: sources are below 2^24 (the caller checks them
  // against the candidates), sensors below 255.
  if (!grouped_in_order(sensor.data(), geometry.triangle_source.data(), nt))
    return Status::error("grid geometry: triangles not grouped by sensor in candidate order");
  // In edge order exactly when the vertices' sources grow (each then a distinct edge vertex);
  // no corner past the last vertex. (That every vertex is a corner is the corners' matter, as
  // above: a flag stored at every corner to check it cost 0.09 ms in mode I.)
  const size_t ne = edge_key.size();
  const uint32_t* vs = geometry.vertex_source.data();
  if (!strictly_growing(vs, nv) || (nv && vs[nv - 1] >= ne))
    return Status::error("grid geometry: vertices not in the order of their edges (vertex sources not growing, or past the grid's edges)");
  if (nt && largest_corner(&geometry.triangles[0].x, 3 * nt) >= nv) return Status::error("grid geometry: triangle index out of range");
  const uint32_t keys = uint32_t(g.bricks.size() * size_t(kBrickEdges));
  sc.vertex_key.resize(nv);
  for (size_t v = 0; v < nv; ++v) {
    const uint32_t e = vs[v];
    if (edge_key[e] >= keys) return Status::error("grid geometry: an edge outside the bricks");
    sc.vertex_key[v] = edge_key[e];
  }
  return Status::ok_status();
}

// Values (each below 2^bits, bits 1, 2, 4 or 8) packed bits at a time, least significant first,
// in place; the bits past the last one zero.
void pack_bits(std::vector<uint8_t>& v, uint32_t bits) {
  if (bits == 8) return;
  const size_t n = v.size(), per = 8 / bits;
  for (size_t i = 0; i < (n + per - 1) / per; ++i) {
    uint8_t b = 0;
    for (size_t k = 0; k < per && i * per + k < n; ++k) b = uint8_t(b | v[i * per + k] << (k * bits));
    v[i] = b;  // (byte i reads entries i * per on: none written yet)
  }
  v.resize((n + per - 1) / per);
}

// Value i of values packed at `bits` (pack_bits; log_per: log2 of 8 / bits).
inline uint32_t packed_value(const uint8_t* p, uint32_t i, uint32_t bits, uint32_t log_per) {
  return (uint32_t(p[i >> log_per]) >> ((i & ((1u << log_per) - 1u)) * bits)) & ((1u << bits) - 1u);
}
inline uint32_t log_per_byte(uint32_t bits) { return bits == 1 ? 3 : bits == 2 ? 2 : bits == 4 ? 1 : 0; }

// Whether the bits of the last byte of n values packed at `bits` past the last value are zero.
inline bool packed_tail_clear(const uint8_t* p, uint32_t n, uint32_t bits) {
  const uint32_t per = 8 / bits;
  return n % per == 0 || (p[n / per] >> ((n % per) * bits)) == 0;
}

// The bits of a step's high part for steps along an edge: 0 when a byte holds every step, else
// the fewest of 1, 2, 4 or 8 that hold steps >> 8.
inline uint32_t high_bits(uint32_t steps) {
  const uint32_t h = steps >> 8;
  return h == 0 ? 0 : h < 2 ? 1 : h < 4 ? 2 : h < 16 ? 4 : 8;
}

// One of the payload's frames, of `stored` bytes at p, decompressed into out: exactly `expected`
// bytes (none stored for none).
Status grid_frame(const uint8_t* p, uint32_t stored, size_t expected, std::vector<uint8_t>& out, const char* what) {
  out.resize(expected);
  if (expected == 0) {
    if (stored != 0) return Status::error(std::string("grid geometry: a ") + what + " frame where none belongs");
    return Status::ok_status();
  }
  const Status s = zstd_decompress_into(p, stored, out.data(), expected);
  if (!s.ok()) return Status::error(std::string("grid geometry: ") + what + ": " + s.message());
  return Status::ok_status();
}

}  // namespace

bool is_grid_geometry(const uint8_t* data, size_t size) {
  uint32_t magic = 0;
  if (size < sizeof magic) return false;
  std::memcpy(&magic, data, sizeof magic);
  return magic == kGridMagic;
}

Result<Bytes> encode_grid_geometry(const AvatarGeometry& geometry, const std::vector<uint8_t>& triangle_sensor, int zstd_level,
                                   Box3* quantization_box, bool check_mesh) {
  if (!geometry.grid) return Status::error("grid geometry: the mesh has no grid");
  const SurfaceGrid& g = *geometry.grid;
  const size_t nt = geometry.triangles.size(), nv = geometry.positions.size();
  TP_RETURN_IF_ERROR(check_grid_shape(g.dims, g.voxel, g.origin, g.bricks.size()));
  if (nt > kMaxTriangles || g.candidates > kMaxTriangles) return Status::error("grid geometry: too many triangles");
  if (geometry.triangle_source.size() != nt || triangle_sensor.size() != nt) return Status::error("grid geometry: no source or sensor per triangle");
  thread_local GridScratch sc;
  // Each candidate's sensor first: the cube pass makes only the cubes with a kept triangle.
  const size_t nc = g.candidates;
  sc.sensor_of.assign(nc, kNotKept);
  for (size_t k = 0; k < nt; ++k) {
    const uint32_t src = geometry.triangle_source[k];
    if (src >= nc || sc.sensor_of[src] != kNotKept || triangle_sensor[k] == kNotKept) return Status::error("grid geometry: bad triangle source");
    sc.sensor_of[src] = triangle_sensor[k];
  }
  thread_local std::vector<uint8_t> kept;
  kept.assign(nt < nc ? (nc + 7) / 8 : 0, 0);
  if (nt < nc)
    for (size_t c = 0; c < nc; ++c) kept[c / 8] |= uint8_t(uint32_t(sc.sensor_of[c] != kNotKept) << (c % 8));
  if (check_mesh || geometry.vertex_source.size() != nv) {
    // The decoder's cube pass, compared with the mesh.
    thread_local std::vector<glm::uvec3> tris;
    thread_local std::vector<uint8_t> sens;
    TP_RETURN_IF_ERROR(grid_mesh(g, nc, sc, tris, sens));
    if (tris != geometry.triangles || sc.vertex_key.size() != nv || sens != triangle_sensor)
      return Status::error("grid geometry: the mesh is not the grid's canonical mesh");
  } else {
    TP_RETURN_IF_ERROR(canonical_order(geometry, triangle_sensor, g, sc));
  }
  Box3 box;
  if (!finite_box(geometry.positions.data(), nv, box)) return Status::error("grid geometry: non-finite position");
  if (quantization_box) *quantization_box = box;
  const uint32_t steps = edge_steps(g, box);
  // Two zstd frames, each compressed on its own (one frame of all took 1.1 times as long for
  // more bytes): the grid (bricks as zigzag deltas in varints, the masks: negative, then
  // integrated, 16 bits a row, byte planes; the kept bits, only when some candidate is not
  // kept), and the kept triangles' sensors in candidate order packed at the fewest bits of 1,
  // 2, 4 or 8 that hold them. Then the steps as they are (zstd took 0.12 ms in mode I to make
  // them a fifth smaller): their high parts (when the steps need them) packed as the sensors,
  // and their low bytes.
  thread_local std::vector<uint8_t> raw, sensors, high;
  raw.clear();
  const size_t slots = g.bricks.size();
  int32_t prev = 0;
  for (int32_t b : g.bricks) {
    const int32_t d = b - prev;
    prev = b;
    put_varint(raw, (uint32_t(d) << 1) ^ uint32_t(d >> 31));
  }
  const uint32_t bricks_bytes = uint32_t(raw.size());
  const size_t rows = slots * kBrickRows;
  raw.resize(raw.size() + rows * 4);
  shuffle_bytes(reinterpret_cast<const uint8_t*>(g.neg.data()), rows, 2, raw.data() + bricks_bytes);
  shuffle_bytes(reinterpret_cast<const uint8_t*>(g.valid.data()), rows, 2, raw.data() + bricks_bytes + rows * 2);
  raw.insert(raw.end(), kept.begin(), kept.end());
  sensors.resize(nt + 1);  // (the compaction writes one past the kept ones)
  {
    uint8_t* out = sensors.data();
    size_t k = 0;
    for (size_t c = 0; c < nc; ++c) {  // (without a branch)
      out[k] = sc.sensor_of[c];
      k += size_t(sc.sensor_of[c] != kNotKept);
    }
    sensors.resize(nt);  // (k == nt: the sources are distinct kept candidates)
  }
  uint8_t most_sensor = 0;
  for (uint8_t v : sensors) most_sensor = std::max(most_sensor, v);
  const uint32_t sensor_bits = most_sensor < 2 ? 1 : most_sensor < 4 ? 2 : most_sensor < 16 ? 4 : 8;
  pack_bits(sensors, sensor_bits);
  thread_local std::vector<uint16_t> q;
  q.resize(nv);
  if (nv && !vertex_steps(sc.vertex_key.data(), &geometry.positions[0].x, &sc.first_voxel[0].x, g.voxel, steps, int(nv), q.data()))
    return Status::error("grid geometry: a vertex off its edge");
  thread_local std::vector<uint8_t> low;
  low.resize(nv);
  const uint32_t hb = high_bits(steps);
  high.resize(hb ? nv : 0);
  if (hb) {
    for (size_t v = 0; v < nv; ++v) low[v] = uint8_t(q[v]), high[v] = uint8_t(q[v] >> 8);
    pack_bits(high, hb);
  } else {
    for (size_t v = 0; v < nv; ++v) low[v] = uint8_t(q[v]);
  }
  const Bytes za = raw.empty() ? Bytes() : zstd_compress(raw.data(), raw.size(), zstd_level);
  const Bytes zb = sensors.empty() ? Bytes() : zstd_compress(sensors.data(), sensors.size(), zstd_level);
  if (za.empty() != raw.empty() || zb.empty() != sensors.empty()) return Status::error("grid geometry: zstd failed");
  ByteWriter w;
  w.put(kGridMagic);
  w.put(uint32_t(nv));
  w.put(uint32_t(nt));
  w.put(uint32_t(nc));
  w.put(uint32_t(slots));
  w.put(bricks_bytes);
  w.put(g.dims);
  w.put(g.origin);
  w.put(g.voxel);
  w.put(steps);
  w.put(box.min);
  w.put(box.max);
  w.put(sensor_bits);
  w.put(uint32_t(za.size()));
  w.put(uint32_t(zb.size()));
  w.put_bytes(za.data(), za.size());
  w.put_bytes(zb.data(), zb.size());
  w.put_bytes(high.data(), high.size());
  w.put_bytes(low.data(), low.size());
  return std::move(w.bytes());
}

Status decode_grid_geometry(const uint8_t* data, size_t size, std::vector<glm::vec3>& positions, std::vector<glm::uvec3>& triangles,
                            std::vector<uint8_t>& triangle_sensor, Box3* quantization_box) {
  ByteReader r(data, size);
  uint32_t magic = 0, nv = 0, nt = 0, nc = 0, slots = 0, bricks_bytes = 0, steps = 0, sensor_bits = 0, za = 0, zb = 0;
  glm::ivec3 dims(0);
  glm::vec3 origin(0.f);
  float voxel = 0.f;
  Box3 box;
  if (!r.get(magic) || !r.get(nv) || !r.get(nt) || !r.get(nc) || !r.get(slots) || !r.get(bricks_bytes) || !r.get(dims) || !r.get(origin) ||
      !r.get(voxel) || !r.get(steps) || !r.get(box.min) || !r.get(box.max) || !r.get(sensor_bits) || !r.get(za) || !r.get(zb))
    return Status::error("grid geometry: truncated header");
  if (magic != kGridMagic) return Status::error("grid geometry: not a TPM4 payload");
  TP_RETURN_IF_ERROR(check_grid_shape(dims, voxel, origin, slots));
  if (nc > kMaxTriangles || uint64_t(nc) > uint64_t(slots) * kBrickVoxels * kMcMaxTriangles || nt > nc || nv > 3ull * nt)
    return Status::error("grid geometry: vertex/triangle counts out of range");
  if (steps < 1 || steps > 65535) return Status::error("grid geometry: edge steps out of range");
  if (bricks_bytes < slots || bricks_bytes > 5ull * slots) return Status::error("grid geometry: brick list size out of range");
  if (sensor_bits != 1 && sensor_bits != 2 && sensor_bits != 4 && sensor_bits != 8) return Status::error("grid geometry: sensor bits not 1, 2, 4 or 8");
  for (int k = 0; k < 3; ++k)
    if (!std::isfinite(box.min[k]) || !std::isfinite(box.max[k]) || box.max[k] < box.min[k]) return Status::error("grid geometry: invalid quantization box");
  if (quantization_box) *quantization_box = box;
  const uint32_t hb = high_bits(steps);
  const uint64_t high_size = (uint64_t(nv) * hb + 7) / 8;
  // (the frames, then the steps' high parts and low bytes)
  if (uint64_t(r.remaining()) != uint64_t(za) + zb + high_size + nv) return Status::error("grid geometry: payload size does not match the frames and counts");
  const uint8_t* at = data + (size - r.remaining());
  const uint8_t* high = at + za + zb;
  const uint8_t* low = data + (size - nv);
  if (hb && !packed_tail_clear(high, nv, hb)) return Status::error("grid geometry: step bits past the vertices");
  thread_local std::vector<uint8_t> raw, packed;
  TP_RETURN_IF_ERROR(grid_frame(at, za, size_t(bricks_bytes) + size_t(slots) * kBrickRows * 4 + (nt < nc ? (size_t(nc) + 7) / 8 : 0), raw, "grid"));
  TP_RETURN_IF_ERROR(grid_frame(at + za, zb, (uint64_t(nt) * sensor_bits + 7) / 8, packed, "sensors"));
  thread_local GridScratch sc;
  SurfaceGrid& g = sc.grid;
  g.origin = origin;
  g.voxel = voxel;
  g.dims = dims;
  g.candidates = nc;
  const uint8_t* p = raw.data();
  const uint8_t* end = p + bricks_bytes;
  g.bricks.resize(slots);
  int32_t prev = 0;
  for (uint32_t s = 0; s < slots; ++s) {
    uint32_t z = 0;
    if (!get_varint(p, end, z)) return Status::error("grid geometry: truncated brick list");
    prev = int32_t(uint32_t(prev) + uint32_t(int32_t(z >> 1) ^ -int32_t(z & 1)));
    g.bricks[s] = prev;
  }
  if (p != end) return Status::error("grid geometry: trailing bytes after the brick list");
  const size_t rows = size_t(slots) * kBrickRows;
  g.neg.resize(rows);
  g.valid.resize(rows);
  unshuffle_bytes(p, rows, 2, reinterpret_cast<uint8_t*>(g.neg.data()));
  unshuffle_bytes(p + rows * 2, rows, 2, reinterpret_cast<uint8_t*>(g.valid.data()));
  p += rows * 4;
  // (a bit past x = 9 would stand for a voxel of the next brick, which may not be sent)
  uint16_t stray = 0;
  for (size_t i = 0; i < rows; ++i) stray |= uint16_t((g.neg[i] | g.valid[i]) & ~kRowBits);
  if (stray) return Status::error("grid geometry: mask rows with bits past the brick");
  // The kept bits (checked) and the sensors, into each candidate's sensor; then the cube pass,
  // which makes only the cubes with a kept triangle.
  sc.sensor_of.assign(nc, 0);
  if (nt < nc) {
    uint32_t count = 0;
    for (uint32_t c = 0; c < nc; ++c) {
      const bool k = (p[c / 8] >> (c % 8)) & 1u;
      sc.sensor_of[c] = k ? 0 : kNotKept;
      count += k;
    }
    if (nc % 8 && (p[nc / 8] >> (nc % 8)) != 0) return Status::error("grid geometry: kept bits past the candidates");
    if (count != nt) return Status::error("grid geometry: kept bits do not match the triangle count");
    p += (nc + 7) / 8;
  }
  if (nt && !packed_tail_clear(packed.data(), nt, sensor_bits)) return Status::error("grid geometry: sensor bits past the triangles");
  const uint32_t sensor_log = log_per_byte(sensor_bits);
  for (uint32_t c = 0, i = 0; c < nc; ++c) {
    if (sc.sensor_of[c] == kNotKept) continue;
    const uint32_t v = packed_value(packed.data(), i++, sensor_bits, sensor_log);
    if (v == kNotKept) return Status::error("grid geometry: sensor out of range");
    sc.sensor_of[c] = uint8_t(v);
  }
  TP_RETURN_IF_ERROR(grid_mesh(g, nc, sc, triangles, triangle_sensor));
  if (sc.vertex_key.size() != nv) return Status::error("grid geometry: the triangles use another number of vertices than the header says");
  positions.resize(nv);
  sc.steps.resize(nv);
  uint32_t most = 0;
  const uint32_t high_log = log_per_byte(hb);
  for (uint32_t v = 0; v < nv; ++v) {
    const uint32_t q = hb ? uint32_t(low[v]) | packed_value(high, v, hb, high_log) << 8 : low[v];
    sc.steps[v] = q;
    most = std::max(most, q);
  }
  if (most > steps) return Status::error("grid geometry: a vertex past its edge");
  if (nv) place_vertices(sc.vertex_key.data(), sc.steps.data(), &sc.first_voxel[0].x, voxel, voxel / float(steps), int(nv), &positions[0].x);
  return Status::ok_status();
}

}  // namespace tp
