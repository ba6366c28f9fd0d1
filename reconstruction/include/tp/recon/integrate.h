// TSDF integration of one brick (section 4.4), the hot loop of the pipeline, as a kernel over
// the brick's eight octants of 5^3 voxels. Per octant and sensor, the homogeneous depth pixel
// C_tsdf->d is trilinear in the voxel position (the caller samples it at the octant's corners:
// exact where the calibration volume's own cells are larger, within 0.06 px at 1 cm voxels on
// the default rig), and along each row of 5 voxels it is a + t_x b: per voxel and sensor 3
// multiply-adds (a and b made once per row), plus the TSDF rule of kernels.h.
//
// The kernel body is one template (src/recon/integrate_kernel.h) instantiated for plain floats
// (portable x86-64, and what a CUDA thread runs per voxel), 8-lane AVX2 and 16-lane AVX-512;
// the best one the CPU supports is picked at run time.
#pragma once

#include "tp/recon/kernels.h"

namespace tp {

constexpr int kMaxBrickSensors = 32;

// A sensor's homogeneous projection over one octant: for channel k (u z, v z, z),
// h_k(t) = c[k] . (1, tx, ty, tz, tx ty, tx tz, ty tz, tx ty tz), t in [0, 1]^3 over the
// octant's voxel-centre box extended by half a voxel (corner to corner).
struct OctantProjection {
  float c[3][8];
};
// From the values at the octant's 8 corners (corner i at (i & 1, i >> 1 & 1, i >> 2 & 1)).
OctantProjection octant_projection(const glm::vec3 corner[8]);

struct BrickIntegration {
  int sensors = 0;
  const SensorDepthView* views[kMaxBrickSensors] = {};
  const OctantProjection* projections = nullptr;  // sensors x 8, octant o = ox + 2 oy + 4 oz
  float limit = 0.03f;
  uint8_t octants = 0xFF;  // bit o: octant o is integrated; the others stay unintegrated
};

// Per octant, bit l of the lane bit set says voxel l is negative (unintegrated counts as
// negative, as its value does) / integrated; bits 125-127 are scratch.
struct OctantBits {
  uint64_t neg[8][2];
  uint64_t valid[8][2];
  uint64_t measured[8][2];  // |value| < limit: a signed distance some sensor measured
};

// Writes the brick's values in the stored order (kBrickStride floats, brick_voxel_offset;
// lanes 125-127 of each octant are scratch) and their sign, validity and measured bits.
using IntegrateFn = void (*)(const BrickIntegration&, float* out, OctantBits& bits);

enum class Isa { kScalar, kAvx2, kAvx512 };
const char* isa_name(Isa isa);
bool isa_supported(Isa isa);  // compiled in and supported by this CPU
Isa best_isa();               // the widest supported one
IntegrateFn integrate_kernel(Isa isa);  // nullptr when not supported

}  // namespace tp
