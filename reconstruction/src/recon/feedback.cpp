#include "tp/recon/feedback.h"

#include <cmath>
#include <string>

#include "tp/calib/sensor_model.h"

namespace tp {

PipelineSwitches PipelineSwitches::for_mode(ReconstructionMode m) {
  PipelineSwitches s;
  const int k = int(m);
  s.backface_culling = k >= 2;
  s.frustum_culling = k >= 2;
  s.occlusion_culling = k >= 3;
  s.level_of_detail = k >= 4;
  return s;
}

Status validate_feedback(const ViewFeedback& f) {
  if (f.eyes.empty()) return Status::error("feedback has no eyes");
  if (f.eyes.size() > size_t(kMaxEyes)) return Status::error("feedback has more than 16 eyes");
  if (!std::isfinite(f.lod_alpha) || f.lod_alpha < 0 || f.lod_alpha > 1e3f)
    return Status::error("lod_alpha must be finite and in [0, 1000]");
  for (size_t i = 0; i < f.eyes.size(); ++i) {
    const EyeView& e = f.eyes[i];
    const std::string what = "eye " + std::to_string(i);
    TP_RETURN_IF_ERROR(validate_rigid(e.view, what + " view"));
    for (int c = 0; c < 4; ++c)
      for (int r = 0; r < 4; ++r)
        if (!std::isfinite(e.projection[c][r]) || std::abs(e.projection[c][r]) > 1e7f)
          return Status::error(what + " projection: non-finite or absurd value");
    float det = glm::determinant(e.projection);
    if (!std::isfinite(det) || std::abs(det) < 1e-12f) return Status::error(what + " projection is singular");
    if (e.viewport_width < 1 || e.viewport_height < 1 || e.viewport_width > 16384 || e.viewport_height > 16384)
      return Status::error(what + ": viewport must be 1..16384 pixels");
  }
  return Status::ok_status();
}

}  // namespace tp
