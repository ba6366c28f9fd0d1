// Digests of pipeline outputs (FNV-1a over their bytes), so two builds can be checked for the
// same meshes, maps and textures: stage_bench prints them, the A/B driver compares them.
#pragma once

#include <cstdint>
#include <cstdio>
#include <string>
#include <vector>

#include "tp/recon/image_processing.h"
#include "tp/recon/reconstructor.h"
#include "tp/recon/texture.h"

namespace tp::bench {

struct Digest {
  uint64_t h = 1469598103934665603ull;
  void add(const void* p, size_t n) {
    const auto* b = static_cast<const uint8_t*>(p);
    for (size_t i = 0; i < n; ++i) h = (h ^ b[i]) * 1099511628211ull;
  }
  template <class T>
  void add_vector(const std::vector<T>& v) { add(v.data(), v.size() * sizeof(T)); }
  std::string hex() const {
    char buf[20];
    std::snprintf(buf, sizeof buf, "%016llx", static_cast<unsigned long long>(h));
    return buf;
  }
};

inline Digest mesh_digest(const AvatarGeometry& g) {
  Digest d;
  d.add_vector(g.positions);
  d.add_vector(g.triangles);
  return d;
}
inline std::string digest_of(const AvatarGeometry& g) { return mesh_digest(g).hex(); }

// The canonical mesh, and every texture's box, triangle range and written texels.
inline Digest textured_digest(const TexturedAvatar& a) {
  Digest d = mesh_digest(a.geometry);
  for (const BlendedTexture& t : a.textures) {
    const int box[6] = {t.box.x0, t.box.y0, t.box.x1, t.box.y1, int(t.first_triangle), int(t.triangle_count)};
    d.add(box, sizeof box);
    for (int y = t.box.y0; y < t.box.y1; ++y)
      for (int x = t.box.x0; x < t.box.x1; ++x) {
        const size_t i = size_t(y) * size_t(t.width) + size_t(x);
        d.add(&t.used[i], 1);
        if (t.used[i]) d.add(&t.image.data[3 * i], 3);
      }
  }
  return d;
}
inline std::string digest_of(const TexturedAvatar& a) { return textured_digest(a).hex(); }

// The maps integration and occupancy read: packed words, foreground, points and quality on it.
inline Digest maps_digest(const std::vector<SensorMaps>& maps) {
  Digest d;
  for (const SensorMaps& m : maps) {
    d.add_vector(m.packed);
    d.add_vector(m.foreground);
    for (size_t i = 0; i < m.foreground.size(); ++i)
      if (m.foreground[i]) {
        const float v[4] = {m.soa[0][i], m.soa[1][i], m.soa[2][i], m.quality[i]};
        d.add(v, sizeof v);
      }
  }
  return d;
}
inline std::string digest_of(const std::vector<SensorMaps>& maps) { return maps_digest(maps).hex(); }

}  // namespace tp::bench
