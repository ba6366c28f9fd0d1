// The synthetic capture generator: N virtual RGBD sensors (Azure-Kinect-like by default)
// around the capture volume, rendering an animated, textured subject and optionally a floor
// and walls, with depth noise after Nguyen, Izadi and Lovell (3DIMPVT 2012): axial
// sigma(z, theta) = 1.2 mm + 1.9 mm/m^2 (z - 0.4 m)^2 + 0.1 mm/sqrt(z/m) * theta^2 / (pi/2 - theta)^2,
// missing pixels at grazing angles, at depth edges and at random, and mild colour noise.
// Every random draw is a hash of (seed, frame, sensor, pixel): deterministic for a seed,
// whatever the thread count.
#pragma once

#include <memory>
#include <string>
#include <vector>

#include "tp/calib/default_rig.h"
#include "tp/capture/frame.h"
#include "tp/capture/subject.h"

namespace tp {

struct DepthNoiseOptions {
  bool enabled = true;
  float grazing_start_deg = 72.f;  // above this incidence angle pixels start to go missing
  float grazing_end_deg = 86.f;    // ... and all are missing from here on
  float edge_jump_m = 0.04f;       // a neighbour this much nearer or farther marks a depth edge
  float edge_drop_probability = 0.7f;
  float random_drop_probability = 0.002f;
};

struct SynthOptions {
  RingRigOptions rig;                // sensors, placement, colour resolution
  double frame_rate_hz = 30.0;
  int64_t frames = 300;              // -1 = endless
  uint32_t seed = 1;
  bool background = true;            // floor and four walls
  DepthNoiseOptions depth_noise;
  float color_noise_sigma = 1.5f;    // in 8-bit levels; 0 = none
  int64_t sensor_sync_offset_us = 160;  // exposure offset between consecutive sensors
  std::string mesh_path;             // empty = procedural figure
  MeshSubjectOptions mesh;
  FigureOptions figure;
};

// What a pixel of a synthetic image shows: the object (0 = subject, then background
// objects), its triangle and perspective-correct barycentric weights of vertices 1 and 2.
struct Fragment {
  int32_t object = -1;
  int32_t triangle = -1;
  glm::vec2 bary{0.f};
  float z = 0.f;  // noiseless depth along the optical axis, metres
};

// The posed scene of one instant: the subject first, then the background objects.
class SynthScene {
 public:
  SynthScene(std::unique_ptr<Subject> subject, bool background, uint32_t seed);
  void set_time(double t);
  const std::vector<TexturedMesh>& objects() const { return objects_; }
  const Subject& subject() const { return *subject_; }
  // The view-independent (Lambertian, fixed lights) colour of a surface point, in [0, 1]:
  // what every sensor sees there before noise.
  glm::vec3 surface_color(int object, int triangle, glm::vec2 bary) const;
  glm::vec3 surface_point(int object, int triangle, glm::vec2 bary) const;

 private:
  std::unique_ptr<Subject> subject_;
  std::vector<TexturedMesh> objects_;
};

// Renders one sensor (its depth and colour cameras) exactly through the lens model: each
// pixel samples the scene along its own undistorted ray.
class SensorRenderer {
 public:
  explicit SensorRenderer(const SensorModel& sensor);
  void render(const SynthScene& scene, const SynthOptions& options, uint64_t frame, uint32_t sensor_index,
              SensorImages& out);
  // Ground truth of the last render.
  const std::vector<Fragment>& depth_fragments() const { return depth_frags_; }
  const std::vector<Fragment>& color_fragments() const { return color_frags_; }

 private:
  SensorModel sensor_;
  std::vector<glm::vec2> depth_rays_, color_rays_;  // undistorted normalized coordinates per pixel
  std::vector<Fragment> depth_frags_, color_frags_;
};

class SynthSource : public CaptureSource {
 public:
  static Result<std::unique_ptr<SynthSource>> create(const SynthOptions& options);
  // With a given subject and, when it has sensors, a given rig instead of the ring.
  static Result<std::unique_ptr<SynthSource>> create(const SynthOptions& options, std::unique_ptr<Subject> subject,
                                                     const SensorRig& rig);
  const SensorRig& rig() const override { return rig_; }
  double frame_rate_hz() const override { return options_.frame_rate_hz; }
  int64_t frame_count() const override { return options_.frames; }
  Result<bool> next(CaptureFrame& frame) override;
  // Renders frame `index` (any order).
  Status render(uint64_t index, CaptureFrame& frame);
  const SynthScene& scene() const { return *scene_; }
  const SensorRenderer& renderer(size_t sensor) const { return *renderers_[sensor]; }
  const SynthOptions& options() const { return options_; }

 private:
  SynthOptions options_;
  SensorRig rig_;
  std::unique_ptr<SynthScene> scene_;
  std::vector<std::unique_ptr<SensorRenderer>> renderers_;
  uint64_t next_index_ = 0;
};

}  // namespace tp
