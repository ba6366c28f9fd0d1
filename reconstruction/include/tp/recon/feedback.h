// Viewing feedback (section 3.2): the eyes of one user (individual feedback) or of all users
// of a collocated group (group feedback), with the reconstruction mode switches of section 5.3.
// Matrices follow OpenGL: view = eye_from_scene, projection = clip_from_eye (NDC in [-1, 1]).
#pragma once

#include <cstdint>
#include <vector>

#include "tp/core/hd.h"
#include "tp/core/status.h"

namespace tp {

struct EyeView {
  uint32_t user_id = 0;
  glm::mat4 view{1.f};
  glm::mat4 projection{1.f};
  int viewport_width = 0;
  int viewport_height = 0;
};

enum class ReconstructionMode : int { kI = 1, kII = 2, kIII = 3, kIV = 4, kCustom = 5 };

struct PipelineSwitches {
  bool backface_culling = true;
  bool frustum_culling = true;
  bool occlusion_culling = true;
  bool level_of_detail = true;
  static PipelineSwitches for_mode(ReconstructionMode m);
};

struct ViewFeedback {
  uint64_t sequence = 0;
  int64_t send_time_steady_us = 0;
  std::vector<EyeView> eyes;
  ReconstructionMode mode = ReconstructionMode::kIV;
  PipelineSwitches switches;   // the effective switches (mode's preset unless kCustom)
  float lod_alpha = 0.f;       // 0 = the server's default
};

constexpr int kMaxEyes = 16;

// Checks what the pipeline relies on: 1..16 eyes, finite rigid views, finite invertible
// projections, viewports of 1..16384 pixels, a non-negative finite alpha.
Status validate_feedback(const ViewFeedback& f);

}  // namespace tp
