// Capture frames decoded into again once no pipeline holds them: a frame's image buffers are
// reused by the decoders (RecordingReader::read_into, wire::decode_sensor_frame), so a frame
// loop allocates nothing and touches no fresh pages.
#pragma once

#include <deque>
#include <memory>

#include "tp/capture/frame.h"

namespace tp {

// take() hands back a kept frame nobody else holds (or a new one); keep() remembers one just
// published (the last `capacity`).
class FrameRecycler {
 public:
  explicit FrameRecycler(size_t capacity = 8) : capacity_(capacity) {}
  std::shared_ptr<CaptureFrame> take();
  void keep(std::shared_ptr<CaptureFrame> frame);

 private:
  size_t capacity_;
  std::deque<std::shared_ptr<CaptureFrame>> kept_;
};

}  // namespace tp
