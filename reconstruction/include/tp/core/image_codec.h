// Image encodings used on disk and on the wire: 16-bit PNG for depth (OpenCV), JPEG for
// colour (libjpeg-turbo's TurboJPEG API), with clear errors for corrupt or mismatched data.
#pragma once

#include <string>

#include "tp/core/file_io.h"
#include "tp/core/image.h"
#include "tp/core/status.h"

namespace tp {

Result<Bytes> encode_png16(const DepthImage& depth);
Result<DepthImage> decode_png16(const uint8_t* data, size_t size);
// The *_into forms decode into `out`, reusing its buffer when the size repeats (a frame loop
// then allocates nothing and touches no fresh pages); on an error `out` is unspecified.
Status decode_png16_into(const uint8_t* data, size_t size, DepthImage& out);
Result<Bytes> encode_png_rgb(const ColorImage& color);
// Decodes a PNG or JPEG (any bit depth OpenCV reads) into 8-bit RGB.
Result<ColorImage> decode_color_file(const std::string& path);
Status decode_color_file_into(const std::string& path, ColorImage& out);
Result<DepthImage> load_depth_png(const std::string& path);
Status load_depth_png_into(const std::string& path, DepthImage& out);
Status save_depth_png(const std::string& path, const DepthImage& depth);
Status save_png(const std::string& path, const ColorImage& color);

// TurboJPEG, RGB, 4:2:0 chroma subsampling (or 4:4:4); quality 1..100.
Result<Bytes> encode_jpeg(const uint8_t* rgb, int width, int height, int stride_bytes, int quality, bool subsample_chroma = true);
inline Result<Bytes> encode_jpeg(const ColorImage& c, int quality) {
  return encode_jpeg(c.data.data(), c.width, c.height, c.width * 3, quality);
}
// Fails on corrupt data; when expect_width/height are > 0 the image must have that size.
Result<ColorImage> decode_jpeg(const uint8_t* data, size_t size, int expect_width = 0,
                               int expect_height = 0);
Status decode_jpeg_into(const uint8_t* data, size_t size, ColorImage& out, int expect_width = 0, int expect_height = 0);

}  // namespace tp
