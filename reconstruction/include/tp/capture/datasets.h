// Readers for the third-party single-view RGBD frames in shared/data (docs/formats.md lists
// them with their intrinsics, taken from each folder's SOURCE.md). Each becomes a one-sensor
// rig whose capture volume (3 x 3 x 2.5 m, z up) stands on the floor in front of the camera,
// plus its frames; depth-only data gets a uniform grey colour image of the depth image's size.
#pragma once

#include <string>
#include <vector>

#include "tp/capture/frame.h"

namespace tp {

struct Dataset {
  std::string name;
  SensorRig rig;
  std::vector<CaptureFrame> frames;
  // Per-frame camera-to-world poses where the data set ships them (Redwood/ICL-NUIM), else empty.
  std::vector<glm::mat4> world_from_camera;
  // Ground plane a x + b y + c z + d = 0 in the camera frame, where known (else all zero).
  glm::vec4 ground_plane_camera{0.f};
};

// A one-sensor rig for a camera `height_m` above the floor whose "up" direction in camera
// coordinates is `up_camera`; the volume's centre lies `distance_m` ahead on the floor.
SensorRig single_view_rig(const CameraIntrinsics& intrinsics, glm::vec3 up_camera, float height_m, float distance_m,
                          float max_depth_m);

Result<Dataset> load_pcl_five_people(const std::string& dir);        // pcl_five_people_kinect
Result<Dataset> load_pcl_image_grabber(const std::string& dir);      // pcl_image_grabber_3frames
Result<Dataset> load_vcl3d_realsense(const std::string& dir);        // vcl3d_realsense_d415_person
Result<Dataset> load_open3d_redwood(const std::string& dir);         // open3d_sample_redwood_rgbd_5
// Picks the reader from the folder's contents.
Result<Dataset> load_dataset(const std::string& dir);

}  // namespace tp
