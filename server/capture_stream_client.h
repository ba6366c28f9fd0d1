// The capture process's side of tp.v1.CaptureIngest: streams a capture source (a recording
// played back at its rate, the synthetic generator, ...) to a site server.
#pragma once

#include <functional>
#include <string>

#include "tp/capture/frame.h"
#include "tp/v1/capture.pb.h"
#include "wire/capture_wire.h"

namespace tp {

struct CaptureStreamOptions {
  std::string site = "capture";
  wire::SensorFrameEncoding encoding;
  int64_t max_frames = -1;  // -1 = until the source ends
  int connect_timeout_ms = 5000;
};

Result<v1::CaptureSummary> stream_capture(const std::string& target, CaptureSource& source,
                                          const CaptureStreamOptions& options,
                                          const std::function<void(int64_t)>& on_frame = {});

}  // namespace tp
