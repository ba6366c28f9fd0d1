#include "tp/recon/eye_views.h"

#include <glm/gtc/matrix_inverse.hpp>
#include <glm/gtc/matrix_transform.hpp>

namespace tp {

glm::mat4 scene_from_head_look_at(glm::vec3 eye, glm::vec3 target) {
  return glm::affineInverse(glm::lookAt(eye, target, glm::vec3(0, 0, 1)));
}

std::vector<EyeView> user_eyes(uint32_t user_id, const glm::mat4& scene_from_head, const DisplayParams& d) {
  const float aspect = float(d.viewport_width) / float(d.viewport_height);
  const glm::mat4 proj = glm::perspective(glm::radians(d.vertical_fov_deg), aspect, d.near_m, d.far_m);
  std::vector<EyeView> eyes;
  const int n = d.eye_separation_m > 0 ? 2 : 1;
  for (int i = 0; i < n; ++i) {
    float offset = n == 1 ? 0.f : (i == 0 ? -0.5f : 0.5f) * d.eye_separation_m;
    glm::mat4 scene_from_eye = scene_from_head * glm::translate(glm::mat4(1.f), glm::vec3(offset, 0, 0));
    EyeView e;
    e.user_id = user_id;
    e.view = glm::affineInverse(scene_from_eye);
    e.projection = proj;
    e.viewport_width = d.viewport_width;
    e.viewport_height = d.viewport_height;
    eyes.push_back(e);
  }
  return eyes;
}

ViewFeedback make_feedback(uint64_t sequence, int64_t send_time_steady_us, const std::vector<std::vector<EyeView>>& users,
                           ReconstructionMode mode) {
  ViewFeedback f;
  f.sequence = sequence;
  f.send_time_steady_us = send_time_steady_us;
  for (const auto& u : users) f.eyes.insert(f.eyes.end(), u.begin(), u.end());
  f.mode = mode;
  f.switches = PipelineSwitches::for_mode(mode);
  return f;
}

}  // namespace tp
