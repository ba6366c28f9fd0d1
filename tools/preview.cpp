#include "preview.h"

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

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

}  // namespace tp
