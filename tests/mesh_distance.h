// Distance from points to a triangle mesh (brute force over a uniform grid of triangle bins),
// shared by the tests that compare reconstructions with the true surface.
#pragma once

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <glm/glm.hpp>
#include <unordered_map>
#include <utility>
#include <tuple>
#include <vector>

#include "tp/core/mesh.h"

namespace tp::test {

glm::vec3 closest_on_triangle(glm::vec3 p, glm::vec3 a, glm::vec3 b, glm::vec3 c) {
  // After Ericson, Real-Time Collision Detection, 5.1.5 (Voronoi regions of the triangle).
  const glm::vec3 ab = b - a, ac = c - a, ap = p - a;
  const float d1 = glm::dot(ab, ap), d2 = glm::dot(ac, ap);
  if (d1 <= 0 && d2 <= 0) return a;
  const glm::vec3 bp = p - b;
  const float d3 = glm::dot(ab, bp), d4 = glm::dot(ac, bp);
  if (d3 >= 0 && d4 <= d3) return b;
  const float vc = d1 * d4 - d3 * d2;
  if (vc <= 0 && d1 >= 0 && d3 <= 0) return a + ab * (d1 / (d1 - d3));
  const glm::vec3 cp = p - c;
  const float d5 = glm::dot(ab, cp), d6 = glm::dot(ac, cp);
  if (d6 >= 0 && d5 <= d6) return c;
  const float vb = d5 * d2 - d1 * d6;
  if (vb <= 0 && d2 >= 0 && d6 <= 0) return a + ac * (d2 / (d2 - d6));
  const float va = d3 * d6 - d5 * d4;
  if (va <= 0 && (d4 - d3) >= 0 && (d5 - d6) >= 0) return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)));
  const float denom = 1.f / (va + vb + vc);
  return a + ab * (vb * denom) + ac * (vc * denom);
}

// Distance from points to a mesh, with triangles binned into a uniform grid.
class MeshDistance {
 public:
  MeshDistance(const TriMesh& m, float cell) : m_(m), cell_(cell) {
    for (uint32_t t = 0; t < m.triangles.size(); ++t) {
      glm::vec3 lo = glm::min(glm::min(m.positions[m.triangles[t].x], m.positions[m.triangles[t].y]), m.positions[m.triangles[t].z]);
      glm::vec3 hi = glm::max(glm::max(m.positions[m.triangles[t].x], m.positions[m.triangles[t].y]), m.positions[m.triangles[t].z]);
      glm::ivec3 a = cell_of(lo), b = cell_of(hi);
      for (int z = a.z; z <= b.z; ++z)
        for (int y = a.y; y <= b.y; ++y)
          for (int x = a.x; x <= b.x; ++x) bins_[key({x, y, z})].push_back(t);
    }
  }
  // Distance up to `cell`; beyond that returns `cell`. `triangle` (when given) gets the
  // nearest triangle, -1 beyond `cell`, and `closest` its nearest point.
  float operator()(glm::vec3 p, int* triangle = nullptr, glm::vec3* closest = nullptr) const {
    float best = cell_;
    if (triangle) *triangle = -1;
    const glm::ivec3 c = cell_of(p);
    for (int z = -1; z <= 1; ++z)
      for (int y = -1; y <= 1; ++y)
        for (int x = -1; x <= 1; ++x) {
          auto it = bins_.find(key(c + glm::ivec3(x, y, z)));
          if (it == bins_.end()) continue;
          for (uint32_t t : it->second) {
            const glm::uvec3 tri = m_.triangles[t];
            const glm::vec3 q = closest_on_triangle(p, m_.positions[tri.x], m_.positions[tri.y], m_.positions[tri.z]);
            const float d = glm::length(p - q);
            if (d < best) {
              best = d;
              if (triangle) *triangle = int(t);
              if (closest) *closest = q;
            }
          }
        }
    return best;
  }

 private:
  glm::ivec3 cell_of(glm::vec3 p) const { return glm::ivec3(glm::floor(p / cell_)); }
  static int64_t key(glm::ivec3 c) { return (int64_t(c.x + 1000) * 2048 + (c.y + 1000)) * 2048 + (c.z + 1000); }
  const TriMesh& m_;
  float cell_;
  std::unordered_map<int64_t, std::vector<uint32_t>> bins_;
};


// Barycentric coordinates (of b and c) of point q in triangle (a, b, c).
inline glm::vec2 barycentric(glm::vec3 q, glm::vec3 a, glm::vec3 b, glm::vec3 c) {
  const glm::vec3 v0 = b - a, v1 = c - a, v2 = q - a;
  const float d00 = glm::dot(v0, v0), d01 = glm::dot(v0, v1), d11 = glm::dot(v1, v1);
  const float d20 = glm::dot(v2, v0), d21 = glm::dot(v2, v1);
  const float den = d00 * d11 - d01 * d01;
  if (!(std::abs(den) > 0.f)) return glm::vec2(0.f);
  return glm::vec2((d11 * d20 - d01 * d21) / den, (d00 * d21 - d01 * d20) / den);
}

// Edges of an indexed triangle mesh used by one triangle only (a closed surface has none), as
// vertex pairs (smaller index first).
inline std::vector<std::pair<uint32_t, uint32_t>> open_edges(const std::vector<glm::uvec3>& triangles) {
  std::vector<uint64_t> edges;
  edges.reserve(triangles.size() * 3);
  for (const glm::uvec3& t : triangles)
    for (int e = 0; e < 3; ++e) {
      const uint32_t a = t[e], b = t[(e + 1) % 3];
      edges.push_back(a < b ? (uint64_t(a) << 32 | b) : (uint64_t(b) << 32 | a));
    }
  std::sort(edges.begin(), edges.end());
  std::vector<std::pair<uint32_t, uint32_t>> open;
  for (size_t i = 0; i < edges.size();) {
    size_t j = i;
    while (j < edges.size() && edges[j] == edges[i]) ++j;
    if (j - i == 1) open.push_back({uint32_t(edges[i] >> 32), uint32_t(edges[i])});
    i = j;
  }
  return open;
}

// A triangle as its corner positions in a canonical order (sorted by x, y, z): the same
// triangle of two meshes whose vertices are numbered differently gets the same key.
using Corners = std::array<float, 9>;
inline Corners sorted_corners(const std::vector<glm::vec3>& positions, const glm::uvec3& t) {
  std::array<glm::vec3, 3> v = {positions[t.x], positions[t.y], positions[t.z]};
  std::sort(v.begin(), v.end(), [](const glm::vec3& a, const glm::vec3& b) { return std::tie(a.x, a.y, a.z) < std::tie(b.x, b.y, b.z); });
  return Corners{v[0].x, v[0].y, v[0].z, v[1].x, v[1].y, v[1].z, v[2].x, v[2].y, v[2].z};
}

}  // namespace tp::test
