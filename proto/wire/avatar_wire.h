// AvatarFrame messages <-> the codec's EncodedAvatar. The receiving side checks every field a
// decoder relies on (encodings, sizes, boxes) before any payload is touched.
#pragma once

#include "tp/codec/avatar_codec.h"
#include "tp/v1/avatar.pb.h"

namespace tp::wire {

// Fills the payload fields of `out` (geometry, textures, quantization box, byte counts); the
// caller sets ids, timings and statistics.
void to_proto(const EncodedAvatar& e, v1::AvatarFrame* out);
Result<EncodedAvatar> from_proto(const v1::AvatarFrame& f);

}  // namespace tp::wire
