// The viewers the benchmarks reconstruct for: one user, two eyes 6.5 cm apart, 1280x720 per
// eye, 60 degrees vertical field of view, looking from `eye` at `target` (scene frame).
#pragma once

#include "tp/recon/eye_views.h"
#include "tp/recon/feedback.h"

namespace tp::bench {

inline ViewFeedback stereo_viewer(glm::vec3 eye, glm::vec3 target, ReconstructionMode mode = ReconstructionMode::kIV) {
  return make_feedback(1, 0, {user_eyes(0, scene_from_head_look_at(eye, target), DisplayParams{})}, mode);
}

// The codec and stage benchmarks' viewer: 2 m in front of the avatar.
inline ViewFeedback viewer_at_2m(ReconstructionMode mode) { return stereo_viewer({0, -2, 1.6f}, {0, 0, 1.f}, mode); }

}  // namespace tp::bench
