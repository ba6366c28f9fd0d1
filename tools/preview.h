// Contact sheets of capture frames for people to look at: per sensor the colour image and the
// depth image in a colour map (missing depth black), written as PNG.
#pragma once

#include <string>

#include <vector>

#include "tp/capture/frame.h"
#include "tp/codec/avatar_codec.h"

namespace tp {

Status write_frame_preview(const CaptureFrame& frame, const std::string& png_path, int tile_width = 480);

// A shaded rendering of a mesh (capture-volume frame) seen through an OpenGL-style camera
// (view = eye_from_volume, projection = clip_from_eye), z-buffered on the CPU, written as PNG.
Status write_mesh_render(const std::vector<glm::vec3>& positions, const std::vector<glm::uvec3>& triangles,
                         const glm::mat4& view, const glm::mat4& projection, int width, int height,
                         const std::string& png_path);

// The decoded avatar as a client would show it: each fragment takes its triangle's sensor
// texture at the interpolated texture coordinate (no lighting: the textures carry it).
Status write_avatar_render(const DecodedAvatar& avatar, const glm::mat4& view, const glm::mat4& projection, int width, int height,
                           const std::string& png_path);

}  // namespace tp
