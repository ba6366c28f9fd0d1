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

}  // namespace tp
