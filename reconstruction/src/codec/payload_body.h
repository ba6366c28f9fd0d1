// What the mesh payload (TPG2) checks after its header: the quantization box, and the one zstd
// frame that follows, which must decompress to exactly the size the header says.
#pragma once

#include <cmath>
#include <string>

#include "tp/core/file_io.h"
#include "tp/core/status.h"
#include "tp/calib/sensor_model.h"

namespace tp {

// `what` names the payload in the errors ("geometry", "grid geometry").
inline Result<Bytes> payload_body(const uint8_t* data, size_t size, size_t remaining, uint32_t raw_size, const Box3& box, Box3* quantization_box,
                                  const std::string& what) {
  for (int k = 0; k < 3; ++k)
    if (!std::isfinite(box.min[k]) || !std::isfinite(box.max[k]) || box.max[k] < box.min[k])
      return Status::error(what + ": invalid quantization box");
  if (quantization_box) *quantization_box = box;
  auto raw = zstd_decompress(data + (size - remaining), remaining, raw_size, raw_size);
  if (!raw) return Status::error(what + ": " + raw.error());
  if (raw->size() != raw_size) return Status::error(what + ": decompressed size differs from the header");
  return raw;
}

}  // namespace tp
