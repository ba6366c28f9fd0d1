#include "feedback_wire.h"

#include "capture_wire.h"

namespace tp::wire {

void to_proto(const ViewFeedback& f, v1::Feedback* out) {
  out->Clear();
  out->set_sequence(f.sequence);
  out->set_send_time_steady_us(f.send_time_steady_us);
  for (const EyeView& e : f.eyes) {
    v1::EyeView* m = out->add_eyes();
    m->set_user_id(e.user_id);
    to_proto(e.view, m->mutable_view());
    to_proto(e.projection, m->mutable_projection());
    m->set_viewport_width(uint32_t(e.viewport_width));
    m->set_viewport_height(uint32_t(e.viewport_height));
  }
  out->set_mode(v1::ReconstructionMode(int(f.mode)));
  out->mutable_switches()->set_backface_culling(f.switches.backface_culling);
  out->mutable_switches()->set_frustum_culling(f.switches.frustum_culling);
  out->mutable_switches()->set_occlusion_culling(f.switches.occlusion_culling);
  out->mutable_switches()->set_level_of_detail(f.switches.level_of_detail);
  out->set_lod_alpha(f.lod_alpha);
}

Result<ViewFeedback> from_proto(const v1::Feedback& in) {
  ViewFeedback f;
  f.sequence = in.sequence();
  f.send_time_steady_us = in.send_time_steady_us();
  if (in.eyes_size() == 0 || in.eyes_size() > kMaxEyes) return Status::error("feedback needs 1..16 eyes");
  for (int i = 0; i < in.eyes_size(); ++i) {
    const v1::EyeView& m = in.eyes(i);
    EyeView e;
    e.user_id = m.user_id();
    TP_RETURN_IF_ERROR(from_proto(m.view(), e.view, "eye view"));
    TP_RETURN_IF_ERROR(from_proto(m.projection(), e.projection, "eye projection"));
    if (m.viewport_width() > 16384 || m.viewport_height() > 16384)
      return Status::error("eye viewport larger than 16384 pixels");
    e.viewport_width = int(m.viewport_width());
    e.viewport_height = int(m.viewport_height());
    f.eyes.push_back(e);
  }
  switch (in.mode()) {
    case v1::RECONSTRUCTION_MODE_UNSPECIFIED: f.mode = ReconstructionMode::kIV; break;
    case v1::MODE_I: case v1::MODE_II: case v1::MODE_III: case v1::MODE_IV: case v1::MODE_CUSTOM:
      f.mode = ReconstructionMode(int(in.mode()));
      break;
    default:
      return Status::error("unknown reconstruction mode " + std::to_string(int(in.mode())));
  }
  if (f.mode == ReconstructionMode::kCustom) {
    f.switches.backface_culling = in.switches().backface_culling();
    f.switches.frustum_culling = in.switches().frustum_culling();
    f.switches.occlusion_culling = in.switches().occlusion_culling();
    f.switches.level_of_detail = in.switches().level_of_detail();
  } else {
    f.switches = PipelineSwitches::for_mode(f.mode);
  }
  f.lod_alpha = in.lod_alpha();
  TP_RETURN_IF_ERROR(validate_feedback(f));
  return f;
}

}  // namespace tp::wire
