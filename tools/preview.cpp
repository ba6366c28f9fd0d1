#include "preview.h"

#include <functional>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "tp/core/raster.h"

namespace tp {

Status write_frame_preview(const CaptureFrame& frame, const std::string& png_path, int tile_width) {
  if (frame.sensors.empty()) return Status::error("preview: frame has no sensors");
  std::vector<cv::Mat> columns;
  for (const SensorImages& s : frame.sensors) {
    cv::Mat rgb(s.color.height, s.color.width, CV_8UC3, const_cast<uint8_t*>(s.color.data.data()));
    cv::Mat color;
    cv::cvtColor(rgb, color, cv::COLOR_RGB2BGR);
    cv::resize(color, color, cv::Size(tile_width, tile_width * s.color.height / s.color.width), 0, 0, cv::INTER_AREA);
    cv::Mat d16(s.depth.height, s.depth.width, CV_16UC1, const_cast<uint16_t*>(s.depth.data.data()));
    // 0.5 .. 4.5 m onto the colour map; missing pixels black.
    cv::Mat d8;
    d16.convertTo(d8, CV_8UC1, 255.0 / 4000.0, -500.0 * 255.0 / 4000.0);
    cv::Mat depth;
    cv::applyColorMap(d8, depth, cv::COLORMAP_TURBO);
    depth.setTo(cv::Scalar(0, 0, 0), d16 == 0);
    cv::resize(depth, depth, cv::Size(tile_width, tile_width * s.depth.height / s.depth.width), 0, 0, cv::INTER_NEAREST);
    cv::Mat col;
    cv::vconcat(color, depth, col);
    columns.push_back(col);
  }
  int h = 0;
  for (auto& c : columns) h = std::max(h, c.rows);
  for (auto& c : columns)
    if (c.rows < h) cv::copyMakeBorder(c, c, 0, h - c.rows, 0, 0, cv::BORDER_CONSTANT);
  cv::Mat sheet;
  cv::hconcat(columns, sheet);
  if (!cv::imwrite(png_path, sheet)) return Status::error("cannot write " + png_path);
  return Status::ok_status();
}

namespace {

// The z-buffered CPU rasterizer both renderings share; `shade_fragment` gives a fragment's
// colour from its triangle, perspective-correct barycentrics, facing and diffuse shade.
using FragmentColor = std::function<cv::Vec3b(uint32_t triangle, glm::vec3 bary, bool front, float shade)>;

Status render(const std::vector<glm::vec3>& positions, const std::vector<glm::uvec3>& triangles, const glm::mat4& view,
              const glm::mat4& projection, int width, int height, const FragmentColor& shade_fragment, const std::string& png_path) {
  if (width < 1 || height < 1 || width > 8192 || height > 8192) return Status::error("render size must be 1..8192");
  cv::Mat img(height, width, CV_8UC3, cv::Scalar(48, 40, 36));
  std::vector<float> zbuf(size_t(width) * height, 1e30f);
  const glm::mat4 clip_from_volume = projection * view;
  const glm::vec3 light = glm::normalize(glm::vec3(0.3f, 0.5f, 1.f));
  const glm::vec3 eye = glm::vec3(glm::inverse(view)[3]);
  for (uint32_t ti = 0; ti < triangles.size(); ++ti) {
    const glm::uvec3 t = triangles[ti];
    if (t.x >= positions.size() || t.y >= positions.size() || t.z >= positions.size()) return Status::error("render: index out of range");
    glm::vec2 s[3];
    float z[3];
    bool ok = true;
    for (int k = 0; k < 3; ++k) {
      const glm::vec4 q = clip_from_volume * glm::vec4(positions[t[k]], 1.f);
      if (q.w <= 1e-3f) ok = false;
      // Window coordinates with y down (image rows).
      s[k] = glm::vec2((q.x / q.w * 0.5f + 0.5f) * width - 0.5f, (0.5f - q.y / q.w * 0.5f) * height - 0.5f);
      z[k] = q.w;
    }
    if (!ok) continue;
    PixelBox box;
    if (!triangle_pixel_box(s[0], s[1], s[2], width, height, box)) continue;
    const glm::vec3 a = positions[t.x], b = positions[t.y], c = positions[t.z];
    glm::vec3 n = glm::cross(b - a, c - a);
    const float len = glm::length(n);
    if (!(len > 0)) continue;
    n /= len;
    const bool front = glm::dot(n, eye - a) > 0;
    const float shade = 0.25f + 0.75f * std::abs(glm::dot(n, light));
    rasterize_triangle(s[0], s[1], s[2], box, [](int x, int y) { return glm::vec2(x, y); },
                       [&](int x, int y, float l0, float l1, float l2) {
                         const float depth = 1.f / (l0 / z[0] + l1 / z[1] + l2 / z[2]);
                         float& zb = zbuf[size_t(y) * width + x];
                         if (depth >= zb) return;
                         zb = depth;
                         const glm::vec3 bary = glm::vec3(l0 / z[0], l1 / z[1], l2 / z[2]) * depth;
                         img.at<cv::Vec3b>(y, x) = shade_fragment(ti, bary, front, shade);
                       });
  }
  if (!cv::imwrite(png_path, img)) return Status::error("cannot write " + png_path);
  return Status::ok_status();
}

}  // namespace

Status write_mesh_render(const std::vector<glm::vec3>& positions, const std::vector<glm::uvec3>& triangles,
                         const glm::mat4& view, const glm::mat4& projection, int width, int height,
                         const std::string& png_path) {
  return render(positions, triangles, view, projection, width, height,
                [](uint32_t, glm::vec3, bool front, float shade) {
                  return front ? cv::Vec3b(uint8_t(200 * shade), uint8_t(215 * shade), uint8_t(235 * shade))
                               : cv::Vec3b(uint8_t(60 * shade), uint8_t(60 * shade), uint8_t(170 * shade));
                },
                png_path);
}

Status write_avatar_render(const DecodedAvatar& a, const glm::mat4& view, const glm::mat4& projection, int width, int height,
                           const std::string& png_path) {
  if (a.corner_uv.size() != a.triangles.size() * 3 || a.triangle_sensor.size() != a.triangles.size())
    return Status::error("render: avatar without texture coordinates");
  for (uint8_t s : a.triangle_sensor)
    if (s >= a.textures.size() || a.textures[s].width < 1) return Status::error("render: triangle without its texture");
  return render(a.positions, a.triangles, view, projection, width, height,
                [&](uint32_t t, glm::vec3 bary, bool, float) {
                  const ColorImage& img = a.textures[a.triangle_sensor[t]];
                  const glm::vec2 uv = bary.x * a.corner_uv[size_t(t) * 3] + bary.y * a.corner_uv[size_t(t) * 3 + 1] +
                                       bary.z * a.corner_uv[size_t(t) * 3 + 2];
                  const int x = std::clamp(int(uv.x * float(img.width)), 0, img.width - 1);
                  const int y = std::clamp(int(uv.y * float(img.height)), 0, img.height - 1);
                  const uint8_t* p = &img.data[(size_t(y) * img.width + x) * 3];
                  return cv::Vec3b(p[2], p[1], p[0]);  // OpenCV writes BGR
                },
                png_path);
}

}  // namespace tp
