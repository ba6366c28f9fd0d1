// A procedural articulated human figure: 16 elliptical capsules driven by forward kinematics
// (walking in place, swinging arms, a periodic wave), with a procedural clothing texture
// (striped shirt, skin, hair, denim trousers, shoes) in a 4 x 4 atlas, one cell per part.
#include <algorithm>
#include <cmath>
#include <glm/gtc/matrix_transform.hpp>

#include "tp/capture/subject.h"
#include "tp/core/hash.h"

namespace tp {

namespace {

constexpr int kAtlas = 1024, kCell = 256;

enum class Material { kShirt, kSkin, kHead, kTrousers, kShoes };

struct Part {
  const char* name;
  int parent;           // index, -1 for the root
  glm::vec3 joint;      // joint position in the parent's frame, in units of height
  float length;         // along -z (limbs) or +z (trunk), in units of height
  float r0, r1;         // radius at the joint and at the far end, in units of height
  glm::vec2 squash;     // cross-section scale in x and y
  bool up;              // segment points up (+z) instead of down
  Material material;
};

// Proportions after common anthropometric ratios (hip at 0.53 H, shoulders at 0.82 H).
const Part kParts[] = {
    {"pelvis", -1, {0, 0, 0.50f}, 0.09f, 0.075f, 0.07f, {1.25f, 0.8f}, true, Material::kTrousers},
    {"torso", 0, {0, 0, 0.09f}, 0.22f, 0.072f, 0.085f, {1.3f, 0.75f}, true, Material::kShirt},
    {"neck", 1, {0, 0, 0.22f}, 0.04f, 0.028f, 0.026f, {1, 1}, true, Material::kSkin},
    {"head", 2, {0, 0, 0.04f}, 0.07f, 0.06f, 0.058f, {0.88f, 1.0f}, true, Material::kHead},
    {"arm_l", 1, {-0.118f, 0, 0.19f}, 0.17f, 0.03f, 0.026f, {1, 1}, false, Material::kShirt},
    {"arm_r", 1, {0.118f, 0, 0.19f}, 0.17f, 0.03f, 0.026f, {1, 1}, false, Material::kShirt},
    {"forearm_l", 4, {0, 0, -0.17f}, 0.15f, 0.024f, 0.019f, {1, 1}, false, Material::kSkin},
    {"forearm_r", 5, {0, 0, -0.17f}, 0.15f, 0.024f, 0.019f, {1, 1}, false, Material::kSkin},
    {"hand_l", 6, {0, 0, -0.15f}, 0.075f, 0.02f, 0.017f, {0.6f, 1.1f}, false, Material::kSkin},
    {"hand_r", 7, {0, 0, -0.15f}, 0.075f, 0.02f, 0.017f, {0.6f, 1.1f}, false, Material::kSkin},
    {"thigh_l", 0, {-0.055f, 0, 0.0f}, 0.24f, 0.05f, 0.036f, {1, 1}, false, Material::kTrousers},
    {"thigh_r", 0, {0.055f, 0, 0.0f}, 0.24f, 0.05f, 0.036f, {1, 1}, false, Material::kTrousers},
    {"shin_l", 10, {0, 0, -0.24f}, 0.24f, 0.035f, 0.025f, {1, 1}, false, Material::kTrousers},
    {"shin_r", 11, {0, 0, -0.24f}, 0.24f, 0.035f, 0.025f, {1, 1}, false, Material::kTrousers},
    {"foot_l", 12, {0, 0, -0.24f}, 0.13f, 0.024f, 0.022f, {1.0f, 0.7f}, false, Material::kShoes},
    {"foot_r", 13, {0, 0, -0.24f}, 0.13f, 0.024f, 0.022f, {1.0f, 0.7f}, false, Material::kShoes},
};
constexpr int kPartCount = int(sizeof(kParts) / sizeof(kParts[0]));

float hash_unit(uint32_t a, uint32_t b, uint32_t seed) { return hash_uniform(seed, 0, a, b); }
// Smooth value noise on a grid of `cell` pixels.
float value_noise(float x, float y, float cell, uint32_t seed) {
  float gx = x / cell, gy = y / cell;
  int ix = int(std::floor(gx)), iy = int(std::floor(gy));
  float fx = gx - ix, fy = gy - iy;
  fx = fx * fx * (3 - 2 * fx);
  fy = fy * fy * (3 - 2 * fy);
  auto h = [&](int a, int b) { return hash_unit(uint32_t(a), uint32_t(b), seed); };
  float a = h(ix, iy) + (h(ix + 1, iy) - h(ix, iy)) * fx;
  float b = h(ix, iy + 1) + (h(ix + 1, iy + 1) - h(ix, iy + 1)) * fx;
  return a + (b - a) * fy;
}

glm::vec3 material_color(Material m, float u, float v, float px, float py, uint32_t seed) {
  const float n = value_noise(px, py, 6.f, seed) - 0.5f;
  const float fine = value_noise(px, py, 1.5f, seed + 7) - 0.5f;
  switch (m) {
    case Material::kShirt: {
      // Red shirt with white horizontal stripes and a dark-blue square on the chest front.
      bool stripe = std::fmod(v * 12.f, 1.f) < 0.28f;
      glm::vec3 c = stripe ? glm::vec3(0.92f, 0.9f, 0.86f) : glm::vec3(0.78f, 0.16f, 0.14f);
      float du = std::abs(u - 0.25f), dv = std::abs(v - 0.7f);
      if (du < 0.07f && dv < 0.12f) c = glm::vec3(0.1f, 0.18f, 0.45f);
      return c * (1.f + 0.08f * n + 0.05f * fine);
    }
    case Material::kSkin:
      return glm::vec3(0.87f, 0.66f, 0.53f) * (1.f + 0.05f * n);
    case Material::kHead: {
      glm::vec3 c(0.87f, 0.66f, 0.53f);
      // Hair on the top and the back; eyes and mouth on the front (u = 0.25 faces forward).
      float du = u - 0.25f;
      bool back = std::abs(u - 0.75f) < 0.22f;
      if (v > 0.72f || (back && v > 0.3f)) c = glm::vec3(0.23f, 0.14f, 0.08f);
      if (std::abs(std::abs(du) - 0.045f) < 0.018f && std::abs(v - 0.58f) < 0.03f) c = glm::vec3(0.1f, 0.1f, 0.12f);
      if (std::abs(du) < 0.05f && std::abs(v - 0.38f) < 0.015f) c = glm::vec3(0.6f, 0.2f, 0.2f);
      return c * (1.f + 0.05f * n);
    }
    case Material::kTrousers: {
      float twill = std::fmod((px + py) * 0.25f, 1.f) < 0.5f ? 1.f : 0.9f;
      return glm::vec3(0.2f, 0.28f, 0.48f) * twill * (1.f + 0.12f * n);
    }
    case Material::kShoes:
      return (v < 0.15f ? glm::vec3(0.85f, 0.85f, 0.8f) : glm::vec3(0.16f, 0.13f, 0.12f)) * (1.f + 0.06f * n);
  }
  return glm::vec3(0.5f);
}

std::shared_ptr<ColorImage> make_atlas(uint32_t seed) {
  auto tex = std::make_shared<ColorImage>(kAtlas, kAtlas, 3);
  for (int p = 0; p < kPartCount; ++p) {
    int cx = (p % 4) * kCell, cy = (p / 4) * kCell;
    for (int y = 0; y < kCell; ++y)
      for (int x = 0; x < kCell; ++x) {
        float u = (x + 0.5f) / kCell, v = 1.f - (y + 0.5f) / kCell;
        glm::vec3 c = material_color(kParts[p].material, u, v, float(cx + x), float(cy + y), seed + p);
        for (int k = 0; k < 3; ++k)
          tex->at(cx + x, cy + y, k) = uint8_t(std::lround(std::clamp(c[k], 0.f, 1.f) * 255.f));
      }
  }
  return tex;
}

// An elliptical capsule along the local z axis from 0 to dir * length, with UVs into an atlas
// cell (u around, v along). Written in the part's frame, in metres.
void build_capsule(const Part& part, float H, int cell, TriMesh& out) {
  const int seg = 24, cap_rings = 5, body_rings = 8;
  const float len = part.length * H, r0 = part.r0 * H, r1 = part.r1 * H;
  const float dir = part.up ? 1.f : -1.f;
  // Profile: (axial position, radius) from the far cap's pole to the near cap's pole.
  std::vector<glm::vec2> profile;
  for (int i = 0; i <= cap_rings; ++i) {  // near cap (at the joint): pole first
    float a = float(M_PI) / 2 * (1 - float(i) / cap_rings);
    profile.push_back({-r0 * std::sin(a), r0 * std::cos(a)});
  }
  for (int i = 1; i < body_rings; ++i) {
    float t = float(i) / body_rings;
    profile.push_back({t * len, r0 + (r1 - r0) * t});
  }
  for (int i = 0; i <= cap_rings; ++i) {
    float a = float(M_PI) / 2 * float(i) / cap_rings;
    profile.push_back({len + r1 * std::sin(a), r1 * std::cos(a)});
  }
  const uint32_t base = uint32_t(out.positions.size());
  const float total = profile.back().x - profile.front().x;
  const float cu = float(cell % 4) * kCell, cv = float(cell / 4) * kCell;
  for (size_t r = 0; r < profile.size(); ++r) {
    for (int s = 0; s <= seg; ++s) {
      // Angle 0 faces +x; u = 0.25 faces forward (+y).
      float a = 2.f * float(M_PI) * float(s) / seg;
      glm::vec3 p(std::cos(a) * profile[r].y * part.squash.x, std::sin(a) * profile[r].y * part.squash.y,
                  dir * profile[r].x);
      out.positions.push_back(p);
      float u = float(s) / seg;
      float v = (profile[r].x - profile.front().x) / total;
      if (!part.up) v = 1.f - v;  // v grows upwards on every part
      // Keep half a texel off the cell border so bilinear sampling stays inside the cell.
      float tu = (cu + 0.5f + u * (kCell - 1)) / kAtlas;
      float tv = (cv + 0.5f + (1.f - v) * (kCell - 1)) / kAtlas;
      out.uvs.push_back({tu, tv});
    }
  }
  const int cols = seg + 1;
  for (size_t r = 0; r + 1 < profile.size(); ++r)
    for (int s = 0; s < seg; ++s) {
      uint32_t a = base + uint32_t(r * cols + s), b = a + 1, c = a + cols, d = c + 1;
      // Outward-facing (counter-clockwise seen from outside) for either direction.
      if (part.up) {
        out.triangles.push_back({a, b, d});
        out.triangles.push_back({a, d, c});
      } else {
        out.triangles.push_back({a, d, b});
        out.triangles.push_back({a, c, d});
      }
    }
}

class ProceduralFigure : public Subject {
 public:
  explicit ProceduralFigure(const FigureOptions& o) : o_(o) {
    texture_ = make_atlas(o.seed);
    for (int p = 0; p < kPartCount; ++p) {
      TriMesh m;
      build_capsule(kParts[p], o.height_m, p, m);
      part_vertex_begin_[p] = uint32_t(rest_.positions.size());
      rest_.append(m);
    }
    part_vertex_begin_[kPartCount] = uint32_t(rest_.positions.size());
  }

  std::string description() const override {
    return "procedural figure, " + std::to_string(o_.height_m).substr(0, 4) + " m";
  }

  void pose(double t, TexturedMesh& out) const override {
    const float H = o_.height_m;
    const float phase = float(2 * M_PI * o_.walk_hz * t);
    const float s = std::sin(phase);
    auto rx = [](float deg) { return glm::rotate(glm::mat4(1.f), glm::radians(deg), glm::vec3(1, 0, 0)); };
    auto ry = [](float deg) { return glm::rotate(glm::mat4(1.f), glm::radians(deg), glm::vec3(0, 1, 0)); };
    glm::mat4 anim[kPartCount];
    for (auto& m : anim) m = glm::mat4(1.f);
    // Walking in place.
    anim[10] = rx(22.f * s);
    anim[11] = rx(-22.f * s);
    anim[12] = rx(-40.f * std::max(0.f, -s));
    anim[13] = rx(-40.f * std::max(0.f, s));
    anim[14] = rx(90.f + 10.f * s);  // feet point forward (+y)
    anim[15] = rx(90.f - 10.f * s);
    anim[4] = rx(-18.f * s) * ry(6.f);
    anim[5] = rx(18.f * s) * ry(-6.f);
    anim[6] = rx(20.f + 10.f * std::max(0.f, s));
    anim[7] = rx(20.f + 10.f * std::max(0.f, -s));
    // Every 6 s the right arm waves for 2.5 s.
    double w = std::fmod(t, 6.0);
    if (w > 2.0 && w < 4.5) {
      float raise = float(std::sin(M_PI * (w - 2.0) / 2.5));
      anim[5] = ry(-150.f * raise);
      anim[7] = rx(25.f * raise * float(std::sin(2 * M_PI * 2.0 * w)));
    }
    anim[1] = rx(3.f) * glm::rotate(glm::mat4(1.f), glm::radians(4.f * s), glm::vec3(0, 0, 1));
    anim[3] = rx(-5.f) * glm::rotate(glm::mat4(1.f), glm::radians(10.f * float(std::sin(0.37 * 2 * M_PI * t))),
                                     glm::vec3(0, 0, 1));
    const float yaw = o_.turn_period_s > 0 ? float(2 * M_PI * t / o_.turn_period_s) : 0.f;
    glm::mat4 root = glm::rotate(glm::mat4(1.f), yaw, glm::vec3(0, 0, 1));

    glm::mat4 world[kPartCount];
    for (int p = 0; p < kPartCount; ++p) {
      const Part& part = kParts[p];
      glm::mat4 parent = part.parent < 0 ? root : world[part.parent];
      world[p] = parent * glm::translate(glm::mat4(1.f), part.joint * H) * anim[p];
    }
    out.mesh.positions.resize(rest_.positions.size());
    float lowest = 1e30f;
    for (int p = 0; p < kPartCount; ++p)
      for (uint32_t i = part_vertex_begin_[p]; i < part_vertex_begin_[p + 1]; ++i) {
        out.mesh.positions[i] = glm::vec3(world[p] * glm::vec4(rest_.positions[i], 1.f));
        lowest = std::min(lowest, out.mesh.positions[i].z);
      }
    // Grounding: the lowest point (the standing foot) touches the floor, 5 mm above it.
    for (glm::vec3& q : out.mesh.positions) q.z += 0.005f - lowest;
    out.mesh.uvs = rest_.uvs;
    out.mesh.triangles = rest_.triangles;
    out.mesh.compute_normals();
    out.texture = texture_;
  }

 private:
  FigureOptions o_;
  TriMesh rest_;
  uint32_t part_vertex_begin_[kPartCount + 1];
  std::shared_ptr<const ColorImage> texture_;
};

// A static textured mesh (the analytic test shapes).
class StaticSubject : public Subject {
 public:
  StaticSubject(TexturedMesh mesh, std::string description) : mesh_(std::move(mesh)), description_(std::move(description)) {}
  void pose(double, TexturedMesh& out) const override { out = mesh_; }
  std::string description() const override { return description_; }

 private:
  TexturedMesh mesh_;
  std::string description_;
};

std::shared_ptr<ColorImage> checker_texture() {
  auto tex = std::make_shared<ColorImage>(256, 256, 3);
  for (int y = 0; y < 256; ++y)
    for (int x = 0; x < 256; ++x) {
      bool a = ((x / 16) + (y / 16)) & 1;
      for (int k = 0; k < 3; ++k) tex->at(x, y, k) = a ? uint8_t(200 - 40 * k) : uint8_t(60 + 50 * k);
    }
  return tex;
}

}  // namespace

std::unique_ptr<Subject> make_sphere_subject(glm::vec3 center, float radius, int segments) {
  TexturedMesh m;
  const int rings = std::max(4, segments / 2), seg = std::max(8, segments);
  for (int r = 0; r <= rings; ++r) {
    const float th = float(M_PI) * float(r) / float(rings);
    for (int s = 0; s <= seg; ++s) {
      const float ph = 2.f * float(M_PI) * float(s) / float(seg);
      glm::vec3 n(std::sin(th) * std::cos(ph), std::sin(th) * std::sin(ph), std::cos(th));
      m.mesh.positions.push_back(center + radius * n);
      m.mesh.normals.push_back(n);
      m.mesh.uvs.push_back({float(s) / seg * 4.f, float(r) / rings * 2.f});
    }
  }
  for (int r = 0; r < rings; ++r)
    for (int s = 0; s < seg; ++s) {
      uint32_t a = uint32_t(r * (seg + 1) + s), b = a + 1, c = a + uint32_t(seg + 1), d = c + 1;
      // Outward (counter-clockwise seen from outside).
      m.mesh.triangles.push_back({a, c, b});
      m.mesh.triangles.push_back({b, c, d});
    }
  m.texture = checker_texture();
  return std::make_unique<StaticSubject>(std::move(m), "sphere r=" + std::to_string(radius).substr(0, 5) + " m");
}

std::unique_ptr<Subject> make_box_subject(glm::vec3 center, glm::vec3 half, int sub) {
  TexturedMesh m;
  for (int axis = 0; axis < 3; ++axis)
    for (int sign = -1; sign <= 1; sign += 2) {
      const int a1 = (axis + 1) % 3, a2 = (axis + 2) % 3;
      const uint32_t base = uint32_t(m.mesh.positions.size());
      for (int j = 0; j <= sub; ++j)
        for (int i = 0; i <= sub; ++i) {
          glm::vec3 p(0.f);
          p[axis] = float(sign) * half[axis];
          p[a1] = (2.f * float(i) / float(sub) - 1.f) * half[a1];
          p[a2] = (2.f * float(j) / float(sub) - 1.f) * half[a2];
          m.mesh.positions.push_back(center + p);
          glm::vec3 n(0.f);
          n[axis] = float(sign);
          m.mesh.normals.push_back(n);
          m.mesh.uvs.push_back({float(i) / sub, float(j) / sub});
        }
      for (int j = 0; j < sub; ++j)
        for (int i = 0; i < sub; ++i) {
          uint32_t a = base + uint32_t(j * (sub + 1) + i), b = a + 1, c = a + uint32_t(sub + 1), d = c + 1;
          // (a1, a2, axis) is right-handed, so (a, b, d) is counter-clockwise seen from +axis.
          if (sign > 0) {
            m.mesh.triangles.push_back({a, b, d});
            m.mesh.triangles.push_back({a, d, c});
          } else {
            m.mesh.triangles.push_back({a, d, b});
            m.mesh.triangles.push_back({a, c, d});
          }
        }
    }
  m.texture = checker_texture();
  return std::make_unique<StaticSubject>(std::move(m), "box");
}

std::unique_ptr<Subject> make_procedural_figure(const FigureOptions& options) {
  return std::make_unique<ProceduralFigure>(options);
}

glm::vec3 sample_texture(const ColorImage& tex, glm::vec2 uv) {
  float x = (uv.x - std::floor(uv.x)) * tex.width - 0.5f;
  float y = (uv.y - std::floor(uv.y)) * tex.height - 0.5f;
  int x0 = int(std::floor(x)), y0 = int(std::floor(y));
  float fx = x - x0, fy = y - y0;
  auto wrap = [](int a, int n) { return ((a % n) + n) % n; };
  int xa = wrap(x0, tex.width), xb = wrap(x0 + 1, tex.width);
  int ya = wrap(y0, tex.height), yb = wrap(y0 + 1, tex.height);
  glm::vec3 c;
  for (int k = 0; k < 3; ++k) {
    float a = tex.at(xa, ya, k) + (tex.at(xb, ya, k) - tex.at(xa, ya, k)) * fx;
    float b = tex.at(xa, yb, k) + (tex.at(xb, yb, k) - tex.at(xa, yb, k)) * fx;
    c[k] = (a + (b - a) * fy) / 255.f;
  }
  return c;
}

}  // namespace tp
