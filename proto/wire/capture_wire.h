// Conversions between the core's plain types and the capture messages of tp.v1, with the
// validation every receiver applies to untrusted input (sizes, finite matrices, encodings).
#pragma once

#include "tp/calib/sensor_model.h"
#include "tp/capture/frame.h"
#include "tp/core/status.h"
#include "tp/v1/capture.pb.h"

namespace tp::wire {

// gRPC message limit both ends configure explicitly (the default is 4 MiB).
constexpr int kMaxMessageBytes = 64 << 20;

void to_proto(const glm::mat4& m, v1::Mat4* out);
// Fails unless exactly 16 finite values.
Status from_proto(const v1::Mat4& m, glm::mat4& out, const char* what);
void to_proto(const Box3& b, v1::Box3* out);
Status from_proto(const v1::Box3& b, Box3& out, const char* what);

void to_proto(const SensorRig& rig, v1::SensorRig* out);
Result<SensorRig> from_proto(const v1::SensorRig& rig);  // validated

struct SensorFrameEncoding {
  v1::DepthEncoding depth = v1::DEPTH_ZSTD_U16_LE;
  v1::ColorEncoding color = v1::COLOR_JPEG;
  int zstd_level = 1;
  int jpeg_quality = 92;
};
Status encode_sensor_frame(const SensorImages& images, uint64_t frame_index, uint32_t sensor,
                           const SensorFrameEncoding& enc, v1::SensorFrame* out);
// Decodes and checks the images against the sensor's calibrated sizes.
Status decode_sensor_frame(const v1::SensorFrame& msg, const SensorModel& sensor, SensorImages& out);

}  // namespace tp::wire
