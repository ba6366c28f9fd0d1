// Contact sheets of capture frames for people to look at: per sensor the colour image and the
// depth image in a colour map (missing depth black), written as PNG.
#pragma once

#include <string>

#include "tp/capture/frame.h"

namespace tp {

Status write_frame_preview(const CaptureFrame& frame, const std::string& png_path, int tile_width = 480);

}  // namespace tp
