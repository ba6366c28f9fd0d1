// Counter-based random numbers: a number is an integer hash of the draw's coordinates (seed,
// frame, stream, element), so results never depend on thread count or order.
#pragma once

#include <cstdint>

#include "tp/core/hd.h"

namespace tp {

// A 32-bit integer finalizer (xor-shift-multiply rounds).
TP_HD uint32_t mix32(uint32_t x) {
  x ^= x >> 16;
  x *= 0x21f0aaadU;
  x ^= x >> 15;
  x *= 0x735a2d97U;
  x ^= x >> 15;
  return x;
}

// A uniform number in (0, 1) from four coordinates.
TP_HD float hash_uniform(uint32_t a, uint32_t b, uint32_t c, uint32_t d) {
  const uint32_t h = mix32(a ^ mix32(b * 0x9E3779B9u ^ mix32(c * 0x85EBCA6Bu ^ mix32(d + 0x27d4eb2fu))));
  return (float(h >> 8) + 0.5f) * (1.f / 16777216.f);
}

}  // namespace tp
