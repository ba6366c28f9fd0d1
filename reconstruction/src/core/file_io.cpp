#include "tp/core/file_io.h"

#include <zstd.h>

#include <cerrno>
#include <cstdio>
#include <cstring>
#include <filesystem>

namespace tp {

Result<Bytes> read_file(const std::string& path) {
  FILE* f = std::fopen(path.c_str(), "rb");
  if (!f) return Status::error("cannot open " + path + ": " + std::strerror(errno));
  Bytes bytes;
  if (std::fseek(f, 0, SEEK_END) == 0) {
    long size = std::ftell(f);
    if (size > 0) bytes.reserve(static_cast<size_t>(size));
    std::fseek(f, 0, SEEK_SET);
  }
  uint8_t buffer[1 << 16];
  size_t n;
  while ((n = std::fread(buffer, 1, sizeof buffer, f)) > 0) bytes.insert(bytes.end(), buffer, buffer + n);
  bool failed = std::ferror(f);
  std::fclose(f);
  if (failed) return Status::error("read error on " + path);
  return bytes;
}

Status write_file(const std::string& path, const void* data, size_t size) {
  // Write to a temporary name and rename, so a reader never sees half a file.
  std::string tmp = path + ".tmp";
  FILE* f = std::fopen(tmp.c_str(), "wb");
  if (!f) return Status::error("cannot create " + path + ": " + std::strerror(errno));
  bool ok = size == 0 || std::fwrite(data, 1, size, f) == size;
  ok = (std::fclose(f) == 0) && ok;
  if (!ok) {
    std::remove(tmp.c_str());
    return Status::error("write error on " + path);
  }
  if (std::rename(tmp.c_str(), path.c_str()) != 0)
    return Status::error("cannot rename " + tmp + ": " + std::strerror(errno));
  return Status::ok_status();
}

Status make_dirs(const std::string& path) {
  std::error_code ec;
  std::filesystem::create_directories(path, ec);
  if (ec) return Status::error("cannot create folder " + path + ": " + ec.message());
  return Status::ok_status();
}

Bytes zstd_compress(const void* data, size_t size, int level) {
  Bytes out(ZSTD_compressBound(size));
  size_t n = ZSTD_compress(out.data(), out.size(), data, size, level);
  out.resize(ZSTD_isError(n) ? 0 : n);
  return out;
}

namespace {

// The frame's content size, checked against expected_size (SIZE_MAX: any up to max_size).
Result<size_t> zstd_content_size(const void* data, size_t size, size_t expected_size, size_t max_size) {
  unsigned long long content = ZSTD_getFrameContentSize(data, size);
  if (content == ZSTD_CONTENTSIZE_ERROR) return Status::error("corrupt zstd data (bad frame header)");
  if (content == ZSTD_CONTENTSIZE_UNKNOWN) return Status::error("zstd frame without content size");
  if (expected_size != SIZE_MAX && content != expected_size)
    return Status::error("zstd frame holds " + std::to_string(content) + " bytes, expected " +
                         std::to_string(expected_size));
  if (content > max_size) return Status::error("zstd frame too large: " + std::to_string(content));
  return size_t(content);
}

// Decompresses a frame whose content size is known to be out_size.
Status decompress_checked(const void* data, size_t size, void* out, size_t out_size) {
  size_t n = ZSTD_decompress(out, out_size, data, size);
  if (ZSTD_isError(n)) return Status::error(std::string("corrupt zstd data: ") + ZSTD_getErrorName(n));
  if (n != out_size) return Status::error("zstd data truncated");
  return Status::ok_status();
}

}  // namespace

Status zstd_decompress_into(const void* data, size_t size, void* out, size_t out_size) {
  auto content = zstd_content_size(data, size, out_size, out_size);
  if (!content) return content.status();
  return decompress_checked(data, size, out, out_size);
}

Result<Bytes> zstd_decompress(const void* data, size_t size, size_t expected_size, size_t max_size) {
  auto content = zstd_content_size(data, size, expected_size, max_size);
  if (!content) return content.status();
  Bytes out(*content);
  TP_RETURN_IF_ERROR(decompress_checked(data, size, out.data(), out.size()));
  return out;
}

}  // namespace tp
