// Whole-file reads and writes with clear errors, and zstd (de)compression of byte buffers.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "tp/core/status.h"

namespace tp {

using Bytes = std::vector<uint8_t>;

Result<Bytes> read_file(const std::string& path);
Status write_file(const std::string& path, const void* data, size_t size);
inline Status write_file(const std::string& path, const Bytes& bytes) {
  return write_file(path, bytes.data(), bytes.size());
}
// Creates a folder and its parents (like mkdir -p).
Status make_dirs(const std::string& path);

Bytes zstd_compress(const void* data, size_t size, int level);
// Fails on corrupt data, or when the frame does not hold exactly expected_size bytes
// (expected_size = SIZE_MAX accepts any size up to max_size).
Result<Bytes> zstd_decompress(const void* data, size_t size, size_t expected_size,
                              size_t max_size = size_t(1) << 31);
// The same into out[0, out_size): the frame must hold exactly out_size bytes.
Status zstd_decompress_into(const void* data, size_t size, void* out, size_t out_size);

}  // namespace tp
