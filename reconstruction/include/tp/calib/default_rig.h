// A rig of Azure-Kinect-like sensors on a ring around the capture volume, looking at its
// centre: the synthetic generator's default, and the tests' reference set-up.
#pragma once

#include "tp/calib/sensor_model.h"

namespace tp {

struct RingRigOptions {
  int sensors = 4;
  Box3 volume = default_capture_volume();
  float radius_m = 2.4f;       // horizontal distance of each sensor from the volume's centre axis
  float height_m = 1.4f;       // sensor height above the floor
  float target_height_m = 0.95f;
  bool color_1440p = false;    // colour 2560x1440 instead of 1280x720
  bool distortion = true;      // realistic lens distortion on both cameras
};

// Depth 640x576 (NFOV unbinned), colour 1280x720 or 2560x1440, with the colour camera about
// 32 mm beside the depth camera and tilted by 6 degrees, as on an Azure Kinect.
SensorRig make_ring_rig(const RingRigOptions& options = {});

}  // namespace tp
