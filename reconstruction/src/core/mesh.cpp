#include "tp/core/mesh.h"

#include <cstdio>

#include "tp/core/bytes.h"
#include "tp/core/file_io.h"
#include "tp/core/vectorize.h"

namespace tp {

TP_CLONES uint32_t largest_corner(const uint32_t* c, size_t n) {
  uint32_t m = 0;
#pragma omp simd reduction(max : m)
  for (size_t i = 0; i < n; ++i) m = m > c[i] ? m : c[i];
  return m;
}

void TriMesh::append(const TriMesh& o) {
  const uint32_t base = uint32_t(positions.size());
  const bool had_normals = !normals.empty() || positions.empty();
  const bool had_uvs = !uvs.empty() || positions.empty();
  positions.insert(positions.end(), o.positions.begin(), o.positions.end());
  if (had_normals && !o.normals.empty()) normals.insert(normals.end(), o.normals.begin(), o.normals.end());
  else normals.clear();
  if (had_uvs && !o.uvs.empty()) uvs.insert(uvs.end(), o.uvs.begin(), o.uvs.end());
  else uvs.clear();
  for (const glm::uvec3& t : o.triangles) triangles.push_back(t + glm::uvec3(base));
}

void TriMesh::compute_normals() {
  normals.assign(positions.size(), glm::vec3(0.f));
  for (const glm::uvec3& t : triangles) {
    glm::vec3 n = glm::cross(positions[t.y] - positions[t.x], positions[t.z] - positions[t.x]);
    normals[t.x] += n;
    normals[t.y] += n;
    normals[t.z] += n;
  }
  for (glm::vec3& n : normals) {
    float l = glm::length(n);
    n = l > 0 ? n / l : glm::vec3(0, 0, 1);
  }
}

void TriMesh::bounds(glm::vec3& lo, glm::vec3& hi) const {
  lo = glm::vec3(1e30f);
  hi = glm::vec3(-1e30f);
  for (const glm::vec3& p : positions) {
    lo = glm::min(lo, p);
    hi = glm::max(hi, p);
  }
}

Status save_ply(const std::string& path, const TriMesh& mesh) {
  const bool with_normals = mesh.normals.size() == mesh.positions.size() && !mesh.normals.empty();
  std::string header = "ply\nformat binary_little_endian 1.0\ncomment written by telepresence\n";
  header += "element vertex " + std::to_string(mesh.positions.size()) + "\n";
  header += "property float x\nproperty float y\nproperty float z\n";
  if (with_normals) header += "property float nx\nproperty float ny\nproperty float nz\n";
  header += "element face " + std::to_string(mesh.triangles.size()) + "\n";
  header += "property list uchar uint vertex_indices\nend_header\n";
  ByteWriter w;
  w.put_bytes(header.data(), header.size());
  for (size_t i = 0; i < mesh.positions.size(); ++i) {
    w.put(mesh.positions[i]);
    if (with_normals) w.put(mesh.normals[i]);
  }
  for (const glm::uvec3& t : mesh.triangles) {
    w.put(uint8_t(3));
    w.put(t);
  }
  return write_file(path, w.bytes());
}

}  // namespace tp
