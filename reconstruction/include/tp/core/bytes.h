// Little-endian byte buffers: a writer, a bounds-checked reader for untrusted data, and
// byte-plane shuffling (all first bytes, then all second bytes, ...) that lets zstd find
// the redundancy in arrays of smooth multi-byte values.
#pragma once

#include <cstdint>
#include <cstring>
#include <string>
#include <vector>

namespace tp {

class ByteWriter {
 public:
  template <class T>
  void put(const T& v) {
    const auto* p = reinterpret_cast<const uint8_t*>(&v);
    bytes_.insert(bytes_.end(), p, p + sizeof(T));
  }
  void put_bytes(const void* data, size_t n) {
    const auto* p = static_cast<const uint8_t*>(data);
    bytes_.insert(bytes_.end(), p, p + n);
  }
  std::vector<uint8_t>& bytes() { return bytes_; }

 private:
  std::vector<uint8_t> bytes_;
};

// Every read checks the remaining size; after the first failure all reads fail.
class ByteReader {
 public:
  ByteReader(const uint8_t* data, size_t size) : p_(data), end_(data + size) {}
  template <class T>
  bool get(T& v) {
    if (failed_ || size_t(end_ - p_) < sizeof(T)) return fail();
    std::memcpy(&v, p_, sizeof(T));
    p_ += sizeof(T);
    return true;
  }
  bool get_bytes(void* out, size_t n) {
    if (failed_ || size_t(end_ - p_) < n) return fail();
    std::memcpy(out, p_, n);
    p_ += n;
    return true;
  }
  const uint8_t* skip(size_t n) {
    if (failed_ || size_t(end_ - p_) < n) {
      fail();
      return nullptr;
    }
    const uint8_t* at = p_;
    p_ += n;
    return at;
  }
  size_t remaining() const { return size_t(end_ - p_); }
  bool failed() const { return failed_; }

 private:
  bool fail() {
    failed_ = true;
    return false;
  }
  const uint8_t* p_;
  const uint8_t* end_;
  bool failed_ = false;
};

// LEB128: 7 bits a byte, least significant first, high bit set on all but the last.
inline void put_varint(std::vector<uint8_t>& out, uint32_t v) {
  while (v >= 0x80) {
    out.push_back(uint8_t(v | 0x80));
    v >>= 7;
  }
  out.push_back(uint8_t(v));
}
// Reads one from [p, end) (advancing p); false when it runs past end or past 32 bits.
inline bool get_varint(const uint8_t*& p, const uint8_t* end, uint32_t& v) {
  v = 0;
  for (int shift = 0; shift < 35; shift += 7) {
    if (p == end) return false;
    const uint8_t b = *p++;
    v |= uint32_t(b & 0x7f) << shift;
    if (!(b & 0x80)) return true;
  }
  return false;
}

// out[b * count + i] = in[i * width + b]
inline void shuffle_bytes(const uint8_t* in, size_t count, size_t width, uint8_t* out) {
  for (size_t i = 0; i < count; ++i)
    for (size_t b = 0; b < width; ++b) out[b * count + i] = in[i * width + b];
}
inline void unshuffle_bytes(const uint8_t* in, size_t count, size_t width, uint8_t* out) {
  for (size_t b = 0; b < width; ++b)
    for (size_t i = 0; i < count; ++i) out[i * width + b] = in[b * count + i];
}

// Second-order differences along rows of `row_length` elements of `channels` interleaved
// uint32 values (wrapping arithmetic, so exactly reversible); near-linear rows become small.
inline void delta2_encode_rows(uint32_t* v, size_t row_length, size_t rows, int channels) {
  for (size_t r = 0; r < rows; ++r)
    for (int c = 0; c < channels; ++c) {
      uint32_t* p = v + r * row_length * channels + c;
      uint32_t prev = 0, prev_delta = 0;
      for (size_t i = 0; i < row_length; ++i) {
        uint32_t x = p[i * channels];
        uint32_t delta = x - prev;
        p[i * channels] = delta - prev_delta;
        prev = x;
        prev_delta = delta;
      }
    }
}
inline void delta2_decode_rows(uint32_t* v, size_t row_length, size_t rows, int channels) {
  for (size_t r = 0; r < rows; ++r)
    for (int c = 0; c < channels; ++c) {
      uint32_t* p = v + r * row_length * channels + c;
      uint32_t prev = 0, prev_delta = 0;
      for (size_t i = 0; i < row_length; ++i) {
        uint32_t delta = p[i * channels] + prev_delta;
        uint32_t x = prev + delta;
        p[i * channels] = x;
        prev = x;
        prev_delta = delta;
      }
    }
}

}  // namespace tp
