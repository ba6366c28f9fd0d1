// One synchronized capture frame of N RGBD sensors, and the interface every capture source
// (synthetic generator, recording playback, a network stream) implements.
#pragma once

#include <cstdint>
#include <vector>

#include "tp/calib/sensor_model.h"
#include "tp/core/image.h"
#include "tp/core/status.h"

namespace tp {

struct SensorImages {
  int64_t timestamp_us = 0;  // exposure time of this sensor, capture clock
  DepthImage depth;          // uint16 millimetres (z along the optical axis), 0 = none
  ColorImage color;          // RGB8
};

struct CaptureFrame {
  uint64_t index = 0;
  int64_t timestamp_us = 0;  // the frame's nominal capture time
  std::vector<SensorImages> sensors;
};

// Checks that a frame matches its rig: one entry per sensor, image sizes as calibrated.
Status validate_frame(const CaptureFrame& frame, const SensorRig& rig);

class CaptureSource {
 public:
  virtual ~CaptureSource() = default;
  virtual const SensorRig& rig() const = 0;
  virtual double frame_rate_hz() const = 0;
  // Total frames, or -1 for an endless or unknown-length source.
  virtual int64_t frame_count() const { return -1; }
  // Produces the next frame: true when one was produced, false at the end of the stream.
  virtual Result<bool> next(CaptureFrame& frame) = 0;
};

}  // namespace tp
