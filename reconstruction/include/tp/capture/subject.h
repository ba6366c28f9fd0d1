// The animated, textured subject of the synthetic capture: a procedural articulated figure
// (no input file needed) or a mesh file loaded through assimp (OBJ, glTF/GLB, FBX, PLY),
// skinned when the file carries a skeletal animation. Subjects stand on the floor (z = 0) at
// the volume's centre, z up, and turn slowly so every side is seen.
#pragma once

#include <memory>
#include <string>
#include <vector>

#include "tp/core/image.h"
#include "tp/core/mesh.h"
#include "tp/core/status.h"

namespace tp {

struct TexturedMesh {
  TriMesh mesh;                               // positions in the capture volume frame, metres
  std::shared_ptr<const ColorImage> texture;  // RGB albedo, sampled at mesh.uvs (wrapping)
};

// Albedo at uv (bilinear, wrapping), in [0, 1].
glm::vec3 sample_texture(const ColorImage& tex, glm::vec2 uv);

class Subject {
 public:
  virtual ~Subject() = default;
  // The subject's surface at time t (seconds). Topology is the same at every t.
  virtual void pose(double t, TexturedMesh& out) const = 0;
  virtual std::string description() const = 0;
};

struct FigureOptions {
  float height_m = 1.75f;        // 1.6 .. 1.9 m
  double turn_period_s = 10.0;   // one full turn about the vertical axis; 0 = no turning
  double walk_hz = 0.9;          // walking-in-place cycle
  uint32_t seed = 1;             // texture detail
};
std::unique_ptr<Subject> make_procedural_figure(const FigureOptions& options = {});

// Analytic test subjects (static, finely tessellated, checker-textured): a sphere, and an
// axis-aligned box with subdivided faces.
std::unique_ptr<Subject> make_sphere_subject(glm::vec3 center, float radius, int segments = 256);
std::unique_ptr<Subject> make_box_subject(glm::vec3 center, glm::vec3 half_size, int subdivisions = 32);

struct MeshSubjectOptions {
  float height_m = 1.75f;            // scaled to this height in its rest pose
  double turn_period_s = 10.0;
  char up_axis = 'y';                // the file's up axis after its node transforms: 'y' or 'z'
  std::string part;                  // keep only meshes whose name contains this (e.g. "body")
  bool animate = true;               // play the file's first skeletal animation when present
};
Result<std::unique_ptr<Subject>> load_mesh_subject(const std::string& path, const MeshSubjectOptions& options = {});

}  // namespace tp
