#include "tp/core/image_codec.h"

#include <turbojpeg.h>

#include <cstring>
#include <memory>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

namespace tp {

namespace {

struct TjDeleter {
  void operator()(void* h) const { if (h) tjDestroy(h); }
};
using TjHandle = std::unique_ptr<void, TjDeleter>;

// TurboJPEG handles are not thread-safe; one per thread per direction is cheap to keep.
tjhandle compressor() {
  thread_local TjHandle h(tjInitCompress());
  return h.get();
}
TjHandle& decompressor_slot() {
  thread_local TjHandle h(tjInitDecompress());
  return h;
}
tjhandle decompressor() { return decompressor_slot().get(); }
// After a failed decode a handle may keep stale state: start the next decode on a fresh one.
void reset_decompressor() { decompressor_slot().reset(tjInitDecompress()); }

}  // namespace

Result<Bytes> encode_png16(const DepthImage& depth) {
  if (depth.channels != 1 || depth.empty()) return Status::error("encode_png16: need a 1-channel image");
  cv::Mat m(depth.height, depth.width, CV_16UC1, const_cast<uint16_t*>(depth.data.data()));
  std::vector<uint8_t> out;
  // Level 1: depth PNGs are written per frame; size matters less than speed.
  if (!cv::imencode(".png", m, out, {cv::IMWRITE_PNG_COMPRESSION, 1}))
    return Status::error("PNG encoding failed");
  return out;
}

Status decode_png16_into(const uint8_t* data, size_t size, DepthImage& out) {
  if (size < 8 || std::memcmp(data, "\x89PNG\r\n\x1a\n", 8) != 0) return Status::error("not a PNG file");
  cv::Mat buf(1, static_cast<int>(size), CV_8UC1, const_cast<uint8_t*>(data));
  // Into out's own buffer when the size repeats (imdecode keeps a destination of the right
  // size and type): no allocation, no first-touch page faults, no copy.
  cv::Mat m;
  if (out.channels == 1 && !out.empty() && out.data.size() == out.pixel_count()) m = cv::Mat(out.height, out.width, CV_16UC1, out.data.data());
  const uint16_t* own = out.data.data();
  cv::imdecode(buf, cv::IMREAD_UNCHANGED, &m);
  if (m.empty()) return Status::error("corrupt or truncated PNG");
  if (m.type() != CV_16UC1) return Status::error("depth PNG is not 16-bit single-channel");
  if (m.ptr<uint16_t>(0) == own && m.cols == out.width && m.rows == out.height) return Status::ok_status();
  out.resize(m.cols, m.rows, 1);
  for (int y = 0; y < m.rows; ++y) std::memcpy(out.row(y), m.ptr<uint16_t>(y), size_t(m.cols) * 2);
  return Status::ok_status();
}

Result<DepthImage> decode_png16(const uint8_t* data, size_t size) {
  DepthImage d;
  TP_RETURN_IF_ERROR(decode_png16_into(data, size, d));
  return d;
}

Result<Bytes> encode_png_rgb(const ColorImage& color) {
  if (color.channels != 3 || color.empty()) return Status::error("encode_png_rgb: need an RGB image");
  cv::Mat rgb(color.height, color.width, CV_8UC3, const_cast<uint8_t*>(color.data.data()));
  cv::Mat bgr;
  cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
  std::vector<uint8_t> out;
  if (!cv::imencode(".png", bgr, out)) return Status::error("PNG encoding failed");
  return out;
}

Status decode_color_file_into(const std::string& path, ColorImage& out) {
  auto bytes = read_file(path);
  if (!bytes) return bytes.status();
  if (bytes->size() >= 3 && (*bytes)[0] == 0xFF && (*bytes)[1] == 0xD8) return decode_jpeg_into(bytes->data(), bytes->size(), out).with_context(path);
  cv::Mat buf(1, static_cast<int>(bytes->size()), CV_8UC1, bytes->data());
  cv::Mat m = cv::imdecode(buf, cv::IMREAD_COLOR);
  if (m.empty()) return Status::error(path + ": corrupt, truncated or unsupported image");
  cv::Mat rgb;
  cv::cvtColor(m, rgb, cv::COLOR_BGR2RGB);
  out.resize(rgb.cols, rgb.rows, 3);
  for (int y = 0; y < rgb.rows; ++y) std::memcpy(out.row(y), rgb.ptr<uint8_t>(y), size_t(rgb.cols) * 3);
  return Status::ok_status();
}

Result<ColorImage> decode_color_file(const std::string& path) {
  ColorImage c;
  TP_RETURN_IF_ERROR(decode_color_file_into(path, c));
  return c;
}

Status load_depth_png_into(const std::string& path, DepthImage& out) {
  auto bytes = read_file(path);
  if (!bytes) return bytes.status();
  return decode_png16_into(bytes->data(), bytes->size(), out).with_context(path);
}

Result<DepthImage> load_depth_png(const std::string& path) {
  DepthImage d;
  TP_RETURN_IF_ERROR(load_depth_png_into(path, d));
  return d;
}

Status save_depth_png(const std::string& path, const DepthImage& depth) {
  auto png = encode_png16(depth);
  if (!png) return png.status().with_context(path);
  return write_file(path, *png);
}

Status save_png(const std::string& path, const ColorImage& color) {
  auto png = encode_png_rgb(color);
  if (!png) return png.status().with_context(path);
  return write_file(path, *png);
}

Result<Bytes> encode_jpeg(const uint8_t* rgb, int width, int height, int stride_bytes, int quality, bool subsample_chroma) {
  if (width <= 0 || height <= 0) return Status::error("encode_jpeg: empty image");
  if (quality < 1 || quality > 100) return Status::error("encode_jpeg: quality must be 1..100");
  unsigned char* out = nullptr;
  unsigned long size = 0;
  if (tjCompress2(compressor(), rgb, width, stride_bytes, height, TJPF_RGB, &out, &size, subsample_chroma ? TJSAMP_420 : TJSAMP_444,
                  quality, TJFLAG_FASTDCT) != 0) {
    std::string msg = tjGetErrorStr2(compressor());
    tjFree(out);
    return Status::error("JPEG encoding failed: " + msg);
  }
  Bytes bytes(out, out + size);
  tjFree(out);
  return bytes;
}

Status decode_jpeg_into(const uint8_t* data, size_t size, ColorImage& out, int expect_width, int expect_height) {
  int w = 0, h = 0, subsamp = 0, colorspace = 0;
  tjhandle d = decompressor();
  if (size < 4 || tjDecompressHeader3(d, data, static_cast<unsigned long>(size), &w, &h, &subsamp,
                                      &colorspace) != 0) {
    std::string msg = tjGetErrorStr2(d);
    reset_decompressor();
    return Status::error("corrupt JPEG header: " + msg);
  }
  if (w <= 0 || h <= 0 || int64_t(w) * h > (int64_t(1) << 28)) return Status::error("JPEG has absurd size");
  if ((expect_width > 0 && w != expect_width) || (expect_height > 0 && h != expect_height))
    return Status::error("JPEG is " + std::to_string(w) + "x" + std::to_string(h) + ", expected " +
                         std::to_string(expect_width) + "x" + std::to_string(expect_height));
  out.resize(w, h, 3);  // (the same size again: its buffer, untouched until the decoder writes it)
  if (tjDecompress2(d, data, static_cast<unsigned long>(size), out.data.data(), w, w * 3, h, TJPF_RGB,
                    TJFLAG_FASTDCT) != 0) {
    // Warnings (e.g. a few missing bytes at the end) still leave a wrong image: reject them too.
    std::string msg = tjGetErrorStr2(d);
    reset_decompressor();
    return Status::error("corrupt or truncated JPEG: " + msg);
  }
  return Status::ok_status();
}

Result<ColorImage> decode_jpeg(const uint8_t* data, size_t size, int expect_width, int expect_height) {
  ColorImage c;
  TP_RETURN_IF_ERROR(decode_jpeg_into(data, size, c, expect_width, expect_height));
  return c;
}

}  // namespace tp
