#include "tp/calib/camera_model.h"

#include <algorithm>
#include <cmath>

namespace tp {

void finalize_intrinsics(CameraIntrinsics& c) {
  c.max_radius2 = 1e30f;
  if (!has_distortion(c)) return;
  auto radial_r = [&](double r) {  // distorted radius of an undistorted radius, radial terms only
    double r2 = r * r, r4 = r2 * r2, r6 = r4 * r2;
    double num = 1 + c.k[0] * r2 + c.k[1] * r4 + c.k[4] * r6;
    double den = 1 + c.k[5] * r2 + c.k[6] * r4 + c.k[7] * r6;
    return den > 0 ? r * num / den : -1.0;
  };
  // Distorted normalized radius of the farthest image corner.
  double rd_corner = 0;
  for (double u : {-0.5, c.width - 0.5})
    for (double v : {-0.5, c.height - 0.5})
      rd_corner = std::max(rd_corner, std::hypot((u - c.cx) / c.fx, (v - c.cy) / c.fy));
  // Walk outwards while the radial mapping stays increasing.
  const double step = 1e-3;
  double r = 0, prev = 0, r_corner = -1, r_mono = 10.0;
  while (r < 10.0) {
    r += step;
    double d = radial_r(r);
    if (d <= prev) {
      r_mono = r - step;
      break;
    }
    if (r_corner < 0 && d >= rd_corner) r_corner = r;
    prev = d;
  }
  if (r_corner < 0) r_corner = r_mono;
  double r_max = std::min(r_mono, std::max(1.3 * r_corner, r_corner + 0.1));
  c.max_radius2 = static_cast<float>(r_max * r_max);
}

}  // namespace tp
