#include "tp/capture/frame.h"

#include <string>

namespace tp {

Status validate_frame(const CaptureFrame& frame, const SensorRig& rig) {
  if (frame.sensors.size() != rig.sensors.size())
    return Status::error("frame has " + std::to_string(frame.sensors.size()) + " sensors, rig has " +
                         std::to_string(rig.sensors.size()));
  for (size_t s = 0; s < rig.sensors.size(); ++s) {
    const SensorImages& im = frame.sensors[s];
    const SensorModel& m = rig.sensors[s];
    std::string what = "sensor " + std::to_string(s);
    if (im.depth.width != m.depth.width || im.depth.height != m.depth.height || im.depth.channels != 1 ||
        im.depth.data.size() != im.depth.pixel_count())
      return Status::error(what + ": depth is " + std::to_string(im.depth.width) + "x" +
                           std::to_string(im.depth.height) + ", calibrated " + std::to_string(m.depth.width) +
                           "x" + std::to_string(m.depth.height));
    if (im.color.width != m.color.width || im.color.height != m.color.height || im.color.channels != 3 ||
        im.color.data.size() != im.color.pixel_count() * 3)
      return Status::error(what + ": color is " + std::to_string(im.color.width) + "x" +
                           std::to_string(im.color.height) + ", calibrated " + std::to_string(m.color.width) +
                           "x" + std::to_string(m.color.height));
  }
  return Status::ok_status();
}

}  // namespace tp
