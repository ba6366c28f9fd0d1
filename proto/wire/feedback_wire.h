// Feedback messages <-> the core's ViewFeedback, validated (a site server never feeds NaN or
// absurd matrices into its pipeline).
#pragma once

#include "tp/recon/feedback.h"
#include "tp/v1/avatar.pb.h"

namespace tp::wire {

void to_proto(const ViewFeedback& f, v1::Feedback* out);
Result<ViewFeedback> from_proto(const v1::Feedback& f);

}  // namespace tp::wire
