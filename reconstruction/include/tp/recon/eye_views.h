// The client side of the feedback loop's input: per-eye view and projection matrices of each
// user from a head pose (scene frame z up; head frame as an OpenGL camera: x right, y up,
// looking along -z), and the merged feedback of a collocated group (section 3.2).
#pragma once

#include <vector>

#include "tp/recon/feedback.h"

namespace tp {

struct DisplayParams {
  float vertical_fov_deg = 60.f;
  int viewport_width = 1280;
  int viewport_height = 720;
  float near_m = 0.05f;
  float far_m = 200.f;
  float eye_separation_m = 0.065f;  // 0 = a single (mono) eye
};

// A head at `eye` looking at `target`, with the scene's up direction (+z).
glm::mat4 scene_from_head_look_at(glm::vec3 eye, glm::vec3 target);

// The eyes of one user: two (left, right) or one when eye_separation_m is 0.
std::vector<EyeView> user_eyes(uint32_t user_id, const glm::mat4& scene_from_head, const DisplayParams& display);

// Feedback with the eyes of every given user: one user is individual feedback, several are
// group feedback for one merged avatar.
ViewFeedback make_feedback(uint64_t sequence, int64_t send_time_steady_us, const std::vector<std::vector<EyeView>>& users,
                           ReconstructionMode mode);

}  // namespace tp
