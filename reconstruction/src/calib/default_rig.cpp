#include "tp/calib/default_rig.h"

#include <cmath>
#include <glm/gtc/matrix_transform.hpp>

namespace tp {

SensorRig make_ring_rig(const RingRigOptions& o) {
  SensorRig rig;
  rig.volume = o.volume;
  const glm::vec3 c = o.volume.center();
  for (int i = 0; i < o.sensors; ++i) {
    SensorModel s;
    s.name = "sensor" + std::to_string(i);
    s.serial = "synthetic-" + std::to_string(i);
    // Intrinsics close to a factory-calibrated Azure Kinect (NFOV unbinned, 720p colour).
    s.depth.width = 640, s.depth.height = 576;
    s.depth.fx = 504.2f, s.depth.fy = 504.4f, s.depth.cx = 321.3f, s.depth.cy = 329.1f;
    const float cs = o.color_1440p ? 2.f : 1.f;
    s.color.width = int(1280 * cs), s.color.height = int(720 * cs);
    s.color.fx = 607.8f * cs, s.color.fy = 607.6f * cs;
    s.color.cx = 639.2f * cs, s.color.cy = 365.4f * cs;
    if (o.distortion) {
      const float dk[5] = {-0.042f, 0.018f, 0.0004f, -0.0003f, -0.004f};
      const float ck[5] = {0.081f, -0.061f, 0.0006f, 0.0002f, 0.011f};
      for (int k = 0; k < 5; ++k) s.depth.k[k] = dk[k], s.color.k[k] = ck[k];
    }
    finalize_intrinsics(s.depth);
    finalize_intrinsics(s.color);
    s.min_depth_m = 0.5f;
    s.max_depth_m = 3.86f;
    // Depth camera on the ring, spaced evenly, starting on the diagonal (a corner of the volume).
    float a = float(M_PI) / 4.f + 2.f * float(M_PI) * float(i) / float(o.sensors);
    glm::vec3 eye(c.x + o.radius_m * std::cos(a), c.y + o.radius_m * std::sin(a), o.height_m);
    s.volume_from_depth = world_from_camera_look_at(eye, glm::vec3(c.x, c.y, o.target_height_m), {0, 0, 1});
    // colour_from_depth: 32 mm to the side, 6 degrees of tilt about the camera's x axis.
    glm::mat4 r = glm::rotate(glm::mat4(1.f), glm::radians(-6.f), glm::vec3(1, 0, 0));
    s.color_from_depth = glm::translate(glm::mat4(1.f), glm::vec3(-0.032f, -0.002f, 0.004f)) * r;
    rig.sensors.push_back(s);
  }
  return rig;
}

}  // namespace tp
