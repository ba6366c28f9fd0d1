#include "tp/recon/mc_table.h"

#include <array>
#include <cassert>
#include <cstdlib>
#include <vector>

namespace tp {

namespace {

glm::vec3 corner_pos(int c) { return glm::vec3(c & 1, (c >> 1) & 1, (c >> 2) & 1); }

int edge_between(int a, int b) {
  for (int e = 0; e < 12; ++e) {
    int c0 = mc_edge_corner(e, 0), c1 = mc_edge_corner(e, 1);
    if ((c0 == a && c1 == b) || (c0 == b && c1 == a)) return e;
  }
  return -1;
}

McTable build() {
  McTable t{};
  // The six faces, each as its four corners in cyclic order.
  std::vector<std::array<int, 4>> faces;
  for (int axis = 0; axis < 3; ++axis)
    for (int side = 0; side < 2; ++side) {
      const int a1 = axis == 0 ? 1 : 0, a2 = axis == 2 ? 1 : 2;
      auto c = [&](int u, int v) { return (side << axis) | (u << a1) | (v << a2); };
      faces.push_back({c(0, 0), c(1, 0), c(1, 1), c(0, 1)});
    }
  for (int mask = 0; mask < 256; ++mask) {
    auto inside = [&](int c) { return (mask >> c) & 1; };
    // Undirected segments between crossing edges, face by face.
    std::vector<std::array<int, 2>> segments;
    uint16_t emask = 0;
    for (const auto& f : faces) {
      int cross[4];  // edge index between f[i] and f[i+1], or -1
      int n = 0;
      for (int i = 0; i < 4; ++i) {
        int a = f[i], b = f[(i + 1) % 4];
        cross[i] = inside(a) != inside(b) ? edge_between(a, b) : -1;
        if (cross[i] >= 0) {
          ++n;
          emask |= uint16_t(1u << cross[i]);
        }
      }
      if (n == 2) {
        int s[2], k = 0;
        for (int i = 0; i < 4; ++i)
          if (cross[i] >= 0) s[k++] = cross[i];
        segments.push_back({s[0], s[1]});
      } else if (n == 4) {
        // Ambiguous face: cut off each inside corner (the edges before and after it).
        for (int i = 0; i < 4; ++i)
          if (inside(f[i])) segments.push_back({cross[(i + 3) % 4], cross[i]});
      }
    }
    t.edge_mask[mask] = emask;
    // Chain the segments into loops (every crossing edge lies on exactly two faces).
    std::vector<bool> used(segments.size(), false);
    int tri = 0;
    for (size_t s0 = 0; s0 < segments.size(); ++s0) {
      if (used[s0]) continue;
      std::vector<int> loop{segments[s0][0], segments[s0][1]};
      used[s0] = true;
      for (;;) {
        int tail = loop.back();
        bool found = false;
        for (size_t s = 0; s < segments.size(); ++s) {
          if (used[s]) continue;
          if (segments[s][0] == tail || segments[s][1] == tail) {
            int next = segments[s][0] == tail ? segments[s][1] : segments[s][0];
            used[s] = true;
            found = true;
            if (next == loop.front()) break;
            loop.push_back(next);
            break;
          }
        }
        if (!found || loop.back() == tail) break;
      }
      // Orientation: the loop's normal must point along the outward gradient (from inside
      // corners to outside corners of its edges).
      auto mid = [&](int e) { return 0.5f * (corner_pos(mc_edge_corner(e, 0)) + corner_pos(mc_edge_corner(e, 1))); };
      glm::vec3 normal(0.f), grad(0.f);
      for (size_t i = 0; i < loop.size(); ++i) {
        glm::vec3 p = mid(loop[i]), q = mid(loop[(i + 1) % loop.size()]);
        normal += glm::vec3((p.y - q.y) * (p.z + q.z), (p.z - q.z) * (p.x + q.x), (p.x - q.x) * (p.y + q.y));
        int c0 = mc_edge_corner(loop[i], 0), c1 = mc_edge_corner(loop[i], 1);
        grad += inside(c0) ? corner_pos(c1) - corner_pos(c0) : corner_pos(c0) - corner_pos(c1);
      }
      const bool flip = glm::dot(normal, grad) < 0;
      for (size_t i = 1; i + 1 < loop.size(); ++i) {
        if (tri >= kMcMaxTriangles) std::abort();  // cannot happen for a cube; guards the table size
        int a = loop[0], b = loop[i], c = loop[i + 1];
        if (flip) std::swap(b, c);
        t.edges[mask][tri * 3 + 0] = int8_t(a);
        t.edges[mask][tri * 3 + 1] = int8_t(b);
        t.edges[mask][tri * 3 + 2] = int8_t(c);
        ++tri;
      }
    }
    t.triangle_count[mask] = uint8_t(tri);
  }
  return t;
}

}  // namespace

const McTable& mc_table() {
  static const McTable table = build();
  return table;
}

}  // namespace tp
