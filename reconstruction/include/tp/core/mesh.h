// An indexed triangle mesh with optional per-vertex normals and texture coordinates.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "tp/core/hd.h"
#include "tp/core/status.h"

namespace tp {

struct TriMesh {
  std::vector<glm::vec3> positions;
  std::vector<glm::vec3> normals;  // empty or one per vertex
  std::vector<glm::vec2> uvs;      // empty or one per vertex; v = 0 at the texture's top row
  std::vector<glm::uvec3> triangles;

  void clear() {
    positions.clear();
    normals.clear();
    uvs.clear();
    triangles.clear();
  }
  // Appends another mesh (indices shifted).
  void append(const TriMesh& other);
  // Area-weighted vertex normals from the triangles.
  void compute_normals();
  void bounds(glm::vec3& lo, glm::vec3& hi) const;
};

// Binary little-endian PLY with positions (and normals when present).
Status save_ply(const std::string& path, const TriMesh& mesh);

// The largest of c[0, n) (0 for none): of a mesh's corners, vectorized (unsigned maxima need
// more than baseline x86-64: a clone per instruction set).
uint32_t largest_corner(const uint32_t* c, size_t n);

// Whether the vertices [0, nv) of triangles tris[0, nt) are numbered in order of first use,
// every one used.
inline bool numbered_by_first_use(const glm::uvec3* tris, size_t nt, size_t nv) {
  int64_t most = -1;
  for (size_t t = 0; t < nt; ++t)
    for (int j = 0; j < 3; ++j) {
      const int64_t v = int64_t(tris[t][j]);
      if (v > most + 1) return false;
      most = v > most ? v : most;
    }
  return most + 1 == int64_t(nv);
}

// Numbers the vertices of triangles tris[0, nt) in order of first use, in place: new_id[v] (one
// entry per old id, UINT32_MAX everywhere before) becomes each old id's new one, and
// keep(new, old) is called at every corner, so the caller stores what the new vertex takes
// from the old one: the store at `new` is kept only at the id's first use (the next new id
// writes there otherwise), so what it writes needs room for one past the last. Without a
// branch: whether a corner is its vertex's first use is a coin toss to the predictor. Returns
// the number of vertices used.
template <class Keep>
inline uint32_t number_by_first_use(glm::uvec3* tris, size_t nt, uint32_t* new_id, Keep&& keep) {
  uint32_t used = 0;
  for (size_t t = 0; t < nt; ++t) {
    glm::uvec3 tri = tris[t];
    for (int j = 0; j < 3; ++j) {
      const uint32_t v = tri[j], m = new_id[v];
      const bool fresh = m == UINT32_MAX;
      const uint32_t n = fresh ? used : m;
      new_id[v] = n;
      keep(used, v);
      used += fresh;
      tri[j] = n;
    }
    tris[t] = tri;
  }
  return used;
}

}  // namespace tp
