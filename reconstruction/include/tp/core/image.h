// Plain images: width x height pixels of `channels` interleaved values, rows top to bottom.
// Kept as plain data so the same buffers feed CPU loops and CUDA kernels.
#pragma once

#include <cstddef>
#include <cstdint>
#include <vector>

namespace tp {

template <class T>
struct Image {
  int width = 0;
  int height = 0;
  int channels = 1;
  std::vector<T> data;

  Image() = default;
  Image(int w, int h, int c = 1, T fill = T{}) : width(w), height(h), channels(c),
      data(static_cast<size_t>(w) * h * c, fill) {}

  void resize(int w, int h, int c = 1) {
    width = w;
    height = h;
    channels = c;
    data.resize(static_cast<size_t>(w) * h * c);
  }
  bool empty() const { return data.empty(); }
  size_t pixel_count() const { return static_cast<size_t>(width) * height; }
  T& at(int x, int y, int c = 0) { return data[(static_cast<size_t>(y) * width + x) * channels + c]; }
  const T& at(int x, int y, int c = 0) const {
    return data[(static_cast<size_t>(y) * width + x) * channels + c];
  }
  T* row(int y) { return data.data() + static_cast<size_t>(y) * width * channels; }
  const T* row(int y) const { return data.data() + static_cast<size_t>(y) * width * channels; }
};

using DepthImage = Image<uint16_t>;  // millimetres, 0 = no measurement
using ColorImage = Image<uint8_t>;   // RGB, 3 channels

}  // namespace tp
