// Compiles the shared per-element kernels as CUDA device code: the same functions the CPU
// backend runs (calibration lookups, the TSDF rule, brick culling, marching-cubes helpers,
// back-face test) called from __global__ kernels. Built when a CUDA compiler is available;
// the kernels here integrate and test single voxels and bricks, a CUDA backend's building blocks.
#include "tp/recon/kernels.h"
#include "tp/recon/mc_table.h"

namespace tp {

__global__ void fuse_voxels_kernel(const SensorDepthView* sensors, int count, const glm::vec3* points, int n, float limit,
                                   float* out) {
  const int i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i < n) out[i] = fuse_voxel(sensors, count, points[i], limit);
}

__global__ void cull_bricks_kernel(glm::mat4 clip_from_volume, OccluderView occluder, const glm::vec3* lo, int n, float side,
                                   uint8_t* visible) {
  const int i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i >= n) return;
  const glm::vec3 hi = lo[i] + glm::vec3(side);
  visible[i] = box_in_frustum(clip_from_volume, lo[i], hi) && !box_occluded(occluder, lo[i], hi);
}

__global__ void crossings_kernel(const float* values, const glm::vec3* p, int n, glm::vec3* out, const glm::vec3* eyes,
                                 int eye_count, uint8_t* front) {
  const int i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i >= n) return;
  out[i] = edge_crossing(p[2 * i], p[2 * i + 1], values[2 * i], values[2 * i + 1]);
  front[i] = front_faces_any(p[3 * i], p[3 * i + 1], p[3 * i + 2], eyes, eye_count) ? 1 : 0;
  (void)mc_edge_corner(i % 12, i & 1);
}

}  // namespace tp
