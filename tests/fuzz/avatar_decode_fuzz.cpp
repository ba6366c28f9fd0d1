// libFuzzer target: arbitrary bytes as a geometry payload, as the body of a grid geometry
// payload, and as a whole avatar frame (counts,
// texture boxes, sizes, sensor ids, tile sizes and masks and JPEG data taken from the input), decoded against a
// small calibration. Any input must give a result or an error, never a crash, a hang or an
// out-of-bounds access (built with AddressSanitizer and UBSan).
#include <cstdint>
#include <cstring>
#include <memory>

#include "tp/calib/default_rig.h"
#include "tp/codec/avatar_codec.h"
#include "tp/core/bytes.h"
#include "tp/core/file_io.h"

namespace {

const tp::CalibrationSet& calibration() {
  static const tp::CalibrationSet* cal = [] {
    tp::RingRigOptions o;
    o.sensors = 2;
    tp::CalibrationResolution r;
    r.volume_cell_m = 0.25f;
    r.depth_pixel_step = 64;
    r.depth_nodes = 8;
    return new tp::CalibrationSet(tp::build_calibration(tp::make_ring_rig(o), r));
  }();
  return *cal;
}

template <class T>
T take(const uint8_t*& p, size_t& n) {
  T v{};
  const size_t k = n < sizeof(T) ? n : sizeof(T);
  std::memcpy(&v, p, k);
  p += k;
  n -= k;
  return v;
}

// The bytes as the body of a grid payload (TPM4), behind a header made to match its sizes:
// mutations of a zstd frame's bytes rarely decompress, so this is how the fuzzer reaches the
// brick list, masks, kept bits, packed sensors and steps.
void grid_body(const uint8_t* data, size_t size) {
  const uint8_t* p = data;
  size_t n = size;
  const uint32_t slots = 1u + take<uint8_t>(p, n) % 4u;
  const uint32_t bricks_bytes = slots + take<uint8_t>(p, n) % (4u * slots + 1u);
  const uint32_t nc = take<uint16_t>(p, n) % 20000u;
  const uint32_t nt = nc ? take<uint16_t>(p, n) % (nc + 1u) : 0u;
  const uint32_t nv = nt ? take<uint16_t>(p, n) % (3u * nt + 1u) : 0u;
  const uint32_t steps = 1u + take<uint16_t>(p, n) % 65535u;
  const uint32_t sensor_bits = 1u << (take<uint8_t>(p, n) % 4u);
  const glm::ivec3 dims(1 + take<uint8_t>(p, n) % 4, 1 + take<uint8_t>(p, n) % 4, 1 + take<uint8_t>(p, n) % 4);
  const uint32_t h = steps >> 8, high_bits = h == 0 ? 0 : h < 2 ? 1 : h < 4 ? 2 : h < 16 ? 4 : 8;
  // The grid frame's and the sensor frame's contents, the steps' high parts and low bytes, from the input.
  const size_t sizes[4] = {size_t(bricks_bytes) + size_t(slots) * 400 + (nt < nc ? (nc + 7) / 8 : 0), (size_t(nt) * sensor_bits + 7) / 8,
                           (size_t(nv) * high_bits + 7) / 8, nv};
  std::vector<uint8_t> part[4];
  for (int k = 0; k < 4; ++k) {
    part[k].assign(sizes[k], 0);
    const size_t used = n < sizes[k] ? n : sizes[k];
    if (used) std::memcpy(part[k].data(), p, used);  // (no null pointer to memcpy, even for 0 bytes)
    p += used;
    n -= used;
  }
  const tp::Bytes grid = part[0].empty() ? tp::Bytes() : tp::zstd_compress(part[0].data(), part[0].size(), 1);
  const tp::Bytes sensors_frame = part[1].empty() ? tp::Bytes() : tp::zstd_compress(part[1].data(), part[1].size(), 1);
  tp::ByteWriter w;
  w.put(uint32_t(0x344d5054));  // "TPM4"
  w.put(nv);
  w.put(nt);
  w.put(nc);
  w.put(slots);
  w.put(bricks_bytes);
  w.put(dims);
  w.put(glm::vec3(0.f));
  w.put(0.01f);
  w.put(steps);
  w.put(glm::vec3(0.f));
  w.put(glm::vec3(1.f));
  w.put(sensor_bits);
  w.put(uint32_t(grid.size()));
  w.put(uint32_t(sensors_frame.size()));
  w.put_bytes(grid.data(), grid.size());
  w.put_bytes(sensors_frame.data(), sensors_frame.size());
  w.put_bytes(part[2].data(), part[2].size());
  w.put_bytes(part[3].data(), part[3].size());
  std::vector<glm::vec3> positions;
  std::vector<glm::uvec3> triangles;
  std::vector<uint8_t> sensors;
  (void)tp::decode_geometry(w.bytes().data(), w.bytes().size(), positions, triangles, nullptr, &sensors);
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  std::vector<glm::vec3> positions;
  std::vector<glm::uvec3> triangles;
  (void)tp::decode_geometry(data, size, positions, triangles);

  // The same bytes as a frame: a header of counts and boxes, then geometry and two textures.
  const uint8_t* p = data;
  size_t n = size;
  tp::EncodedAvatar e;
  e.vertex_count = take<uint16_t>(p, n);
  e.triangle_count = take<uint16_t>(p, n);
  e.texture_scale = take<uint8_t>(p, n);
  const uint16_t geometry_size = take<uint16_t>(p, n);
  const size_t g = geometry_size < n ? geometry_size : n;
  e.geometry.assign(p, p + g);
  p += g;
  n -= g;
  for (int t = 0; t < 2 && n > 0; ++t) {
    tp::EncodedTexture et;
    et.sensor = take<int8_t>(p, n);
    et.width = take<int16_t>(p, n);
    et.height = take<int16_t>(p, n);
    et.box.x0 = take<int16_t>(p, n);
    et.box.y0 = take<int16_t>(p, n);
    et.box.x1 = take<int16_t>(p, n);
    et.box.y1 = take<int16_t>(p, n);
    et.first_triangle = take<uint16_t>(p, n);
    et.triangle_count = take<uint16_t>(p, n);
    // Tiles: a size (0, 8 and 16 are the valid ones) and a mask.
    const uint8_t tile = take<uint8_t>(p, n);
    et.tile = tile % 3 == 0 ? 0 : tile % 3 == 1 ? 8 : int(tile);
    const uint8_t mask_size = take<uint8_t>(p, n);
    const size_t m = mask_size < n ? mask_size : n;
    et.tile_mask.assign(p, p + m);
    p += m;
    n -= m;
    const uint16_t jpeg_size = take<uint16_t>(p, n);
    const size_t j = jpeg_size < n ? jpeg_size : n;
    et.jpeg.assign(p, p + j);
    p += j;
    n -= j;
    e.textures.push_back(std::move(et));
  }
  tp::DecodedAvatar d;
  (void)tp::decode_avatar(e, calibration(), d);
  grid_body(data, size);
  return 0;
}
