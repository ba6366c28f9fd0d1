// Known answers for the image-processing and occupancy stage (section 4.2) on hand-made depth
// images seen by a pinhole sensor looking straight down the volume's y axis.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>

#include "tp/calib/calibration_volumes.h"
#include "tp/calib/default_rig.h"
#include "tp/recon/image_processing.h"

namespace tp {
namespace {

struct Setup {
  SensorRig rig;
  CalibrationSet cal;
};

// One distortion-free sensor 2.5 m in front of the volume centre, level, looking along +y.
const Setup& setup() {
  static Setup* s = [] {
    auto* st = new Setup;
    RingRigOptions o;
    o.sensors = 1;
    o.distortion = false;
    st->rig = make_ring_rig(o);
    st->rig.sensors[0].volume_from_depth = world_from_camera_look_at({0, -2.5f, 1.2f}, {0, 0, 1.2f}, {0, 0, 1});
    st->cal = build_calibration(st->rig);
    return st;
  }();
  return *s;
}

// A wall at depth `far_mm` with a square plate at `near_mm` in the middle.
DepthImage plate(uint16_t near_mm, uint16_t far_mm) {
  const SensorModel& sm = setup().rig.sensors[0];
  DepthImage d(sm.depth.width, sm.depth.height, 1, far_mm);
  for (int y = 200; y < 400; ++y)
    for (int x = 220; x < 420; ++x) d.at(x, y) = near_mm;
  return d;
}

SensorMaps process(const DepthImage& depth, int scale, ImageParams p = {}) {
  const Setup& s = setup();
  PixelRays rays;
  build_pixel_rays(s.cal.sensors[0], depth.width, depth.height, scale, s.rig.volume, p.floor_clip_m, rays);
  SensorMaps m;
  process_depth(depth, s.rig.sensors[0], rays, p, m);
  return m;
}

// The whole-image pass in AVX-512 registers (where the CPU has it) gives the maps of the
// compiler-vectorized pass, bit for bit: on rows whose width is a whole number of vectors and on
// rows with a partial last vector (637 pixels), with depths inside, before and past the volume
// and without a return.
TEST(ImageProcessing, VectorFullPassGivesTheSameMaps) {
  const auto& s = setup();
  for (int width : {640, 637}) {
    const SensorModel& sm = s.rig.sensors[0];
    DepthImage d(width, sm.depth.height, 1, 0);
    uint32_t h = 777u;
    auto next = [&] { return h = h * 1664525u + 1013904223u; };
    for (int y = 0; y < d.height; ++y)
      for (int x = 0; x < d.width; ++x) {
        const uint32_t r = next() >> 8;
        const bool subject = x > 150 && x < 500 && y > 100 && y < 480 && (x - 300) * (x - 300) / 4 + (y - 300) * (y - 300) < 30000;
        d.at(x, y) = r % 11 == 0 ? uint16_t(0) : uint16_t(subject ? 2400 + r % 200 : (r % 3 == 0 ? 800 : 4000 + r % 500));
      }
    PixelRays rays;
    ImageParams p;
    build_pixel_rays(s.cal.sensors[0], d.width, d.height, 1, s.rig.volume, p.floor_clip_m, rays);
    // A fifth of the pixels right on or next to their ray's inside interval's ends.
    for (size_t i = 0; i < d.data.size(); ++i) {
      const uint32_t r = next() >> 8;
      const int lo = rays.inside_lo[i], hi = rays.inside_hi[i];
      if (r % 5 != 0 || lo > hi) continue;
      const int pick[4] = {lo, hi, lo - 1, hi + 1};
      d.data[i] = uint16_t(std::clamp(pick[(r / 5) % 4], 0, 65535));
    }
    // The top rows: background past every interval, or no return (the vector pass takes such
    // runs of 16 without reading their intervals), but for one pixel on its interval's end in
    // some runs, and one pixel each one past the run's largest end or right on it.
    for (int y = 0; y < 80; ++y)
      for (int x = 0; x < d.width; ++x) {
        const size_t i = size_t(y) * d.width + size_t(x);
        const uint32_t r = next() >> 8;
        const int run_hi = rays.inside_hi16[size_t(y) * size_t((d.width + 15) / 16) + size_t(x / 16)];
        d.data[i] = r % 7 == 0 ? uint16_t(0) : uint16_t(std::min(65535, run_hi + 1 + int(r % 500)));
        if (x % 16 == y % 16 && y % 3 == 0) d.data[i] = uint16_t(std::min(65535, run_hi + (y % 2)));
        if (x % 16 == y % 16 && y % 3 == 1 && rays.inside_lo[i] <= rays.inside_hi[i]) d.data[i] = rays.inside_hi[i];
      }
    size_t past_runs = 0;
    for (int y = 0; y < 80; ++y)
      for (int x = 0; x + 16 <= d.width; x += 16) {
        bool past = true;
        for (int k = 0; k < 16; ++k) {
          const uint16_t mm = d.at(x + k, y);
          past = past && (mm == 0 || mm > rays.inside_hi16[size_t(y) * size_t((d.width + 15) / 16) + size_t(x / 16)]);
        }
        past_runs += past;
      }
    ASSERT_GT(past_runs, 500u) << "the rows' runs the vector pass takes at once";
    SensorMaps a, b, c;
    p.simd_full_pass = false;
    process_depth(d, sm, rays, p, a);
    p.simd_full_pass = true;
    process_depth(d, sm, rays, p, b);
    // Rays without the per-16-pixel maxima (not made by build_pixel_rays): every interval read.
    PixelRays bare = rays;
    bare.inside_hi16.clear();
    process_depth(d, sm, bare, p, c);
    EXPECT_EQ(c.packed, b.packed) << width;
    EXPECT_EQ(c.foreground, b.foreground) << width;
    ASSERT_GT(a.foreground_count, 20000) << width;
    EXPECT_EQ(a.foreground_count, b.foreground_count) << width;
    EXPECT_EQ(a.spans, b.spans) << width;
    EXPECT_EQ(a.foreground, b.foreground) << width;
    EXPECT_EQ(a.packed, b.packed) << width;
    EXPECT_EQ(a.fg_depth, b.fg_depth) << width;
    EXPECT_EQ(a.quality, b.quality) << width;
  }
}

TEST(ImageProcessing, DownsamplingNeverMixesForegroundAndBackground) {
  // The plate at 2.5 m (inside the volume), the wall at 4 m (beyond it).
  for (int scale : {2, 3, 4}) {
    SensorMaps m = process(plate(2500, 4000), scale);
    for (size_t i = 0; i < m.depth.size(); ++i) {
      const float z = m.depth[i];
      if (z <= 0) continue;
      EXPECT_TRUE(std::abs(z - 2.5f) < 0.03f || std::abs(z - 4.f) < 0.03f) << "mixed depth " << z << " at scale " << scale;
    }
    // Blocks straddling the plate's edge take the nearer surface.
    const int x = 220 / scale, y = 300 / scale;
    if (220 % scale) {
      EXPECT_NEAR(m.depth[size_t(y) * m.width + x], 2.5f, 0.03f);
    }
  }
}

TEST(ImageProcessing, DownsampledBlocksAreTheMeanOfTheirNearDepths) {
  // Random depths in front of the volume (background with a return, so every block's packed
  // word is its mean), a tenth without a return, and steps of 0.2 m within blocks; scales whose
  // blocks do not tile the 640 x 576 image (partial blocks at the right and bottom), and ones
  // taken by the generic path (above 8).
  const SensorModel& sm = setup().rig.sensors[0];
  DepthImage depth(sm.depth.width, sm.depth.height, 1, 0);
  uint32_t h = 12345u;
  auto next = [&] { return h = h * 1664525u + 1013904223u; };
  for (int y = 0; y < depth.height; ++y)
    for (int x = 0; x < depth.width; ++x) {
      const uint32_t r = next() >> 8;
      depth.at(x, y) = r % 10 == 0 ? uint16_t(0) : uint16_t(600 + (r / 16) % 40 + ((x / 7 + y / 5) % 2) * 200 + (r % 3 == 0) * 25);
    }
  ImageParams p;
  const uint32_t jump = uint32_t(p.silhouette_jump_m * 1000.f);
  for (int s : {2, 3, 5, 7, 9, 13}) {
    SensorMaps m = process(depth, s, p);
    EXPECT_EQ(m.foreground_count, 0);
    int checked = 0;
    for (int by = 0; by < m.height; ++by)
      for (int bx = 0; bx < m.width; ++bx) {
        uint32_t least = 65535u, sum = 0, cnt = 0;
        for (int y = by * s; y < std::min(depth.height, by * s + s); ++y)
          for (int x = bx * s; x < std::min(depth.width, bx * s + s); ++x)
            if (depth.at(x, y)) least = std::min<uint32_t>(least, depth.at(x, y));
        for (int y = by * s; y < std::min(depth.height, by * s + s); ++y)
          for (int x = bx * s; x < std::min(depth.width, bx * s + s); ++x)
            if (depth.at(x, y) && depth.at(x, y) <= least + jump) sum += depth.at(x, y), ++cnt;
        const uint32_t want = cnt ? pack_depth_quality(float(sum) / float(cnt) * 0.001f, 0.f) : kPackedFree;
        const uint32_t got = m.packed[size_t(by) * m.width + bx];
        // (one step of 1/16 mm apart at most: the library may fuse the multiply-add)
        ASSERT_LE(std::abs(int64_t(got) - int64_t(want)), 1) << "block " << bx << "," << by << " at scale " << s;
        ++checked;
      }
    EXPECT_EQ(checked, ((depth.width + s - 1) / s) * ((depth.height + s - 1) / s));
  }
}

// Every pixel's ray starts at the depth camera's centre (lens distortion included), so the
// rays keep one origin; the points are origin + z direction, and pixels of a calibration whose
// rays do not meet keep their own origins.
TEST(ImageProcessing, RaysThroughTheCameraCentreShareItsOrigin) {
  RingRigOptions o;
  o.distortion = true;
  const SensorRig rig = make_ring_rig(o);
  CalibrationSet cal = build_calibration(rig);
  for (size_t s = 0; s < rig.sensors.size(); ++s) {
    PixelRays rays;
    build_pixel_rays(cal.sensors[s], rig.sensors[s].depth.width, rig.sensors[s].depth.height, 1, rig.volume, 0.03f, rays);
    ASSERT_TRUE(rays.has_common_origin) << "sensor " << s;
    EXPECT_TRUE(rays.origin[0].empty());
    const glm::vec3 centre = transform_point(rig.sensors[s].volume_from_depth, glm::vec3(0.f));
    EXPECT_LT(glm::length(rays.common_origin - centre), 1e-5f) << "sensor " << s;
  }
  // Rays shifted sideways by 0.1 mm per node column at every depth: parallel, not meeting.
  const auto& st = setup();
  SensorCalibration shifted = st.cal.sensors[0];
  CalibrationVolume& v = shifted.d_to_tsdf;
  for (int k = 0; k < v.dims.z; ++k)
    for (int j = 0; j < v.dims.y; ++j)
      for (int i = 0; i < v.dims.x; ++i) v.node(i, j, k)[0] += 1e-4f * float(i);
  const DepthImage depth = plate(1800, 3000);
  PixelRays own, common;
  build_pixel_rays(shifted, depth.width, depth.height, 1, st.rig.volume, ImageParams().floor_clip_m, own);
  build_pixel_rays(st.cal.sensors[0], depth.width, depth.height, 1, st.rig.volume, ImageParams().floor_clip_m, common);
  ASSERT_FALSE(own.has_common_origin);
  ASSERT_TRUE(common.has_common_origin);
  SensorMaps a, b;
  process_depth(depth, st.rig.sensors[0], own, ImageParams(), a);
  process_depth(depth, st.rig.sensors[0], common, ImageParams(), b);
  ASSERT_GT(a.foreground_count, 10000);
  int checked = 0;
  for (int y = 0; y < a.height; ++y)
    for (int x = 0; x < a.width; ++x) {
      const size_t i = size_t(y) * a.width + x;
      if (!a.foreground[i] || !b.foreground[i]) continue;
      const float z = a.depth[i];
      const glm::vec3 dir(own.direction[0][i], own.direction[1][i], own.direction[2][i]);
      const glm::vec3 want = glm::vec3(own.origin[0][i], own.origin[1][i], own.origin[2][i]) + z * dir;
      ASSERT_LT(glm::length(a.point(i) - want), 1e-5f) << x << "," << y;
      // (the shift moves the points by 0.1 mm per node column of C_d->tsdf)
      EXPECT_NEAR(a.point(i).x - b.point(i).x, own.origin[0][i] - common.common_origin.x, 1e-5f) << x << "," << y;
      ++checked;
    }
  EXPECT_GT(checked, 10000);
}

// The colour at a texture level is each block's rounded mean per channel, partial blocks at
// the right and bottom included, for the scales with their own code (2-8) and the generic path.
TEST(ImageProcessing, DownsampledColourIsTheRoundedBlockMean) {
  uint32_t h = 777u;
  auto next = [&] { return h = h * 1664525u + 1013904223u; };
  for (glm::ivec2 size : {glm::ivec2(1280, 720), glm::ivec2(37, 23), glm::ivec2(5, 1)}) {
    ColorImage in(size.x, size.y, 3);
    for (uint8_t& v : in.data) v = uint8_t(next() >> 24);
    for (int s : {2, 3, 4, 5, 6, 7, 8, 9, 13}) {
      ColorImage out;
      downsample_color(in, s, out);
      const int w = (size.x + s - 1) / s, hgt = (size.y + s - 1) / s;
      ASSERT_EQ(out.width, w);
      ASSERT_EQ(out.height, hgt);
      ASSERT_EQ(out.channels, 3);
      for (int by = 0; by < hgt; ++by)
        for (int bx = 0; bx < w; ++bx)
          for (int k = 0; k < 3; ++k) {
            uint32_t sum = 0, cnt = 0;
            for (int y = by * s; y < std::min(size.y, by * s + s); ++y)
              for (int x = bx * s; x < std::min(size.x, bx * s + s); ++x) sum += in.data[(size_t(y) * size.x + x) * 3 + k], ++cnt;
            ASSERT_EQ(out.data[(size_t(by) * w + bx) * 3 + k], uint8_t((sum + cnt / 2) / cnt))
                << "block " << bx << "," << by << " channel " << k << " at scale " << s << ", " << size.x << " x " << size.y;
          }
    }
  }
}
TEST(ImageProcessing, ForegroundIsWhatLiesInTheVolume) {
  SensorMaps m = process(plate(2500, 4000), 1);
  const int w = m.width;
  EXPECT_TRUE(m.foreground[size_t(300) * w + 320]);   // plate: 0 m from the centre plane
  EXPECT_FALSE(m.foreground[size_t(100) * w + 100]);  // wall 1.5 m behind the volume
  EXPECT_EQ(m.foreground_count, 200 * 200);
  // A plate 0.8 m from the sensor stands at y = -1.7 m, in front of the volume.
  SensorMaps outside = process(plate(800, 4000), 1);
  EXPECT_EQ(outside.foreground_count, 0);
}

TEST(ImageProcessing, NormalsAndQualityOfAPlaneFacingTheSensor) {
  ImageParams keep;
  keep.store_normals = true;
  SensorMaps m = process(plate(2500, 4000), 1, keep);
  const int w = m.width;
  const size_t c = size_t(300) * w + 320;
  // The plate's normal points back at the sensor: -y in the volume frame.
  EXPECT_NEAR(m.normal(c).y, -1.f, 1e-3f);
  EXPECT_NEAR(m.quality[c], 1.f, 1e-2f);            // head-on, far from any edge
  EXPECT_LT(m.quality[size_t(300) * w + 220], 0.2f); // on the plate's edge
  EXPECT_EQ(m.quality[size_t(100) * w + 100], 0.f);  // background
  // The point lies where the depth says: 2.5 m ahead on the sensor's axis, at y = 0.
  EXPECT_NEAR(m.point(c).y, 0.f, 2e-3f);
}

TEST(ImageProcessing, BilateralFilterSmoothsNoiseButKeepsEdges) {
  DepthImage d = plate(2500, 4000);
  // +-6 mm checkerboard noise on the plate.
  for (int y = 200; y < 400; ++y)
    for (int x = 220; x < 420; ++x) d.at(x, y) = uint16_t(2500 + (((x + y) & 1) ? 6 : -6));
  SensorMaps m = process(d, 1);
  const int w = m.width;
  double sum2 = 0;
  int n = 0;
  for (int y = 210; y < 390; ++y)
    for (int x = 230; x < 410; ++x) {
      const double e = m.depth[size_t(y) * w + x] - 2.5;
      sum2 += e * e;
      ++n;
    }
  EXPECT_LT(std::sqrt(sum2 / n), 0.002);  // from 6 mm to under 2 mm
  // The wall next to the plate keeps its depth (no bleeding across the edge).
  EXPECT_FLOAT_EQ(m.depth[size_t(300) * w + 218], 4.f);
  EXPECT_NEAR(m.depth[size_t(300) * w + 221], 2.5f, 0.01f);
}

TEST(ImageProcessing, DropoutsAndFreeSpace) {
  DepthImage d = plate(2500, 0);  // no wall: nothing behind the plate
  d.at(300, 300) = 0;             // a single dropout inside the plate
  SensorMaps m = process(d, 1);
  const int w = m.width;
  EXPECT_NEAR(m.depth[size_t(300) * w + 300], 2.5f, 0.005f) << "filled from its neighbours";
  EXPECT_EQ(m.packed[size_t(50) * w + 50], kPackedFree) << "no return far from the subject: free space";
  EXPECT_EQ(m.packed[size_t(300) * w + 218], 0u) << "packed as unknown";
  EXPECT_EQ(m.depth[size_t(300) * w + 218], 0.f) << "no return next to the silhouette: unknown";
}

TEST(ImageProcessing, ReusedMapsEqualFreshOnes) {
  // Maps keep buffers from frame to frame and clear only what the last frame set: processing
  // one frame after another must give what a fresh map gives.
  const auto& s = setup();
  // Frame a: the plate; frame b: a slanted subject overlapping part of it, a dropout, and
  // no return where the rest of the plate was.
  DepthImage a = plate(2500, 4000), b = plate(0, 4000);
  for (int y = 150; y < 260; ++y)
    for (int x = 100; x < 300; ++x) b.at(x, y) = uint16_t(2300 + x);
  b.at(200, 200) = 0;
  PixelRays rays;
  build_pixel_rays(s.cal.sensors[0], a.width, a.height, 1, s.rig.volume, ImageParams().floor_clip_m, rays);
  SensorMaps reused, fresh;
  process_depth(a, s.rig.sensors[0], rays, ImageParams(), reused);
  process_depth(b, s.rig.sensors[0], rays, ImageParams(), reused);
  process_depth(b, s.rig.sensors[0], rays, ImageParams(), fresh);
  EXPECT_EQ(reused.foreground_count, fresh.foreground_count);
  EXPECT_EQ(reused.packed, fresh.packed);
  EXPECT_EQ(reused.quality, fresh.quality);
  EXPECT_EQ(reused.spans, fresh.spans);
  EXPECT_EQ(reused.region, fresh.region);
  EXPECT_EQ(reused.foreground, fresh.foreground);
  EXPECT_EQ(reused.fg_depth, fresh.fg_depth);
  // (filtered and row_min are rings of rows, scratch: what they hold past this frame's rows is
  // not read)
  for (int y = 0; y < fresh.height; ++y)
    for (int x = fresh.region[size_t(y)].x; x < fresh.region[size_t(y)].y; ++x) {
      const size_t i = size_t(y) * fresh.width + x;
      ASSERT_EQ(reused.depth[i], fresh.depth[i]) << x << ", " << y;
    }
}

TEST(Occupancy, CountsEveryForegroundPointIntoItsBrick) {
  SensorMaps m = process(plate(2500, 4000), 1);
  BrickGrid g;
  g.origin = setup().rig.volume.min;
  g.voxel = 0.01f;
  g.dims = {30, 30, 25};
  std::vector<uint32_t> counts(size_t(g.count()), 0);
  OccupancyScratch scratch;
  count_occupancy(m, g, 0.f, counts, scratch);
  uint64_t total = 0;
  for (uint32_t c : counts) total += c;
  EXPECT_EQ(total, uint64_t(m.foreground_count));
  // The plate (y = 0) lies on the face between brick rows 14 and 15: with a margin the
  // neighbouring brick row counts too.
  std::vector<uint32_t> with_margin(size_t(g.count()), 0);
  count_occupancy(m, g, 0.03f, with_margin, scratch);
  uint64_t total_margin = 0;
  for (uint32_t c : with_margin) total_margin += c;
  EXPECT_GT(total_margin, total);
}

TEST(Occupancy, RowsCountAsPointByPoint) {
  // A slanted, rippled surface: points cross brick faces along rows and columns.
  DepthImage d = plate(2500, 4000);
  for (int y = 200; y < 400; ++y)
    for (int x = 220; x < 420; ++x) d.at(x, y) = uint16_t(2200 + 2 * x + 40 * ((x / 7 + y / 5) % 3));
  // Gaps inside the rows' spans (no return: background between foreground pixels).
  for (int y = 200; y < 400; y += 3)
    for (int x = 300; x < 330; ++x) d.at(x, y) = 0;
  SensorMaps m = process(d, 1);
  ASSERT_GT(m.foreground_count, 10000);
  // One scratch for every call, as the pipeline keeps it (bricks of two sizes, then the first
  // again: what a call leaves in it must not reach the next).
  OccupancyScratch scratch;
  for (float voxel : {0.01f, 0.025f, 0.01f}) {
    BrickGrid g;
    g.origin = setup().rig.volume.min;
    g.voxel = voxel;
    g.dims = glm::ivec3(glm::ceil(setup().rig.volume.size() / g.brick_side()));
    std::vector<uint32_t> rows(size_t(g.count()), 0), points(size_t(g.count()), 0);
    std::vector<uint8_t> row_octants(size_t(g.count()), 0), point_octants(size_t(g.count()), 0);
    count_occupancy_points(m, g, 0.03f, points, &point_octants);
    // Both ways of tallying the rows: runs of equal codes in vector registers (where the CPU has
    // AVX-512), and point by point.
    for (bool vector_runs : {true, false}) {
      scratch.vector_runs = vector_runs;
      std::fill(rows.begin(), rows.end(), 0u);
      std::fill(row_octants.begin(), row_octants.end(), uint8_t(0));
      count_occupancy(m, g, 0.03f, rows, scratch, nullptr, &row_octants);
      EXPECT_EQ(rows, points) << "voxel " << voxel << ", vector runs " << vector_runs;
      EXPECT_EQ(row_octants, point_octants) << "voxel " << voxel << ", vector runs " << vector_runs;
    }
    // Occupied bricks reach octants, and the rippled plate does not reach all of every brick.
    size_t occupied = 0, full = 0;
    for (size_t b = 0; b < rows.size(); ++b) {
      EXPECT_EQ(rows[b] > 0, row_octants[b] != 0) << "brick " << b;
      occupied += rows[b] > 0;
      full += row_octants[b] == 0xFF;
    }
    EXPECT_LT(full, occupied) << "voxel " << voxel;
  }
}

// Maps holding the given points (volume frame) as the foreground of one row.
SensorMaps point_maps(const std::vector<glm::vec3>& points) {
  SensorMaps m;
  m.width = 64;
  m.height = 2 * kImageBorder + 1;
  const size_t n = size_t(m.width) * m.height;
  for (int c = 0; c < 3; ++c) m.soa[c].assign(n, 0.f);
  m.fg_depth.assign(n, 1e9f);  // (image_processing.cpp's kNotForeground)
  m.foreground.assign(n, 0);
  m.spans.assign(size_t(m.height), glm::ivec2(0));
  const int y = kImageBorder, x0 = 2 * kImageBorder;
  for (size_t i = 0; i < points.size(); ++i) {
    const size_t p = size_t(y) * m.width + x0 + i;
    for (int c = 0; c < 3; ++c) m.soa[c][p] = points[i][c];
    m.fg_depth[p] = 2.f;
    m.foreground[p] = 1;
  }
  m.spans[size_t(y)] = {x0, x0 + int(points.size())};
  m.foreground_count = int(points.size());
  return m;
}

// Ten 10 cm bricks a side from the origin.
BrickGrid ten_bricks() {
  BrickGrid g;
  g.origin = glm::vec3(0.f);
  g.voxel = 0.01f;
  g.dims = {10, 10, 10};
  return g;
}

// A run of equal codes longer than a vector whose points reach different octants: the run's
// tally holds every point's octants and its count, whichever way the rows are tallied.
TEST(Occupancy, LongRunsKeepEveryPointsOctants) {
  const BrickGrid g = ten_bricks();
  const glm::vec3 b = g.brick_min({5, 5, 5});
  const float margin = 0.005f;
  // 16 points along x through one brick (one vector's lanes), off its faces' margins: the same
  // code; the first four reach the lower half in x only, the other twelve the upper half only.
  std::vector<glm::vec3> points;
  for (int i = 0; i < 16; ++i) points.push_back(b + glm::vec3(i < 4 ? 0.01f + 0.01f * float(i) : 0.06f + 0.0025f * float(i - 4), 0.025f, 0.025f));
  const SensorMaps m = point_maps(points);
  std::vector<uint32_t> expect(size_t(g.count()), 0);
  std::vector<uint8_t> expect_octants(size_t(g.count()), 0);
  count_occupancy_points(m, g, margin, expect, &expect_octants);
  const int own = g.index({5, 5, 5});
  ASSERT_EQ(expect[size_t(own)], 16u);
  ASSERT_EQ(int(expect_octants[size_t(own)]), 0x03);
  for (bool vector_runs : {true, false}) {
    OccupancyScratch scratch;
    scratch.vector_runs = vector_runs;
    std::vector<uint32_t> counts(size_t(g.count()), 0);
    std::vector<uint8_t> octants(size_t(g.count()), 0);
    count_occupancy(m, g, margin, counts, scratch, nullptr, &octants);
    EXPECT_EQ(counts, expect) << "vector runs " << vector_runs;
    EXPECT_EQ(octants, expect_octants) << "vector runs " << vector_runs;
  }
}

TEST(Occupancy, OctantsAreThoseThePointsReachWithinTheMargin) {
  // 10 cm bricks, a 1.5 cm margin: a point reaches both halves of an axis within 1.5 cm of the
  // brick's middle, and the neighbour across a face within 1.5 cm of it (only the half there).
  const BrickGrid g = ten_bricks();
  const glm::vec3 b = g.brick_min({5, 5, 5});
  const float margin = 0.015f;
  struct Case {
    glm::vec3 local;  // in the brick, metres
    uint8_t own;
    glm::ivec3 neighbour;
    uint8_t across;
  };
  const Case cases[] = {
      {{0.025f, 0.025f, 0.025f}, 0x01, {0, 0, 0}, 0},                // octant 0 alone
      {{0.050f, 0.025f, 0.025f}, 0x03, {0, 0, 0}, 0},                // on the middle in x: octants 0 and 1
      {{0.075f, 0.060f, 0.025f}, 0x0A, {0, 0, 0}, 0},                // upper x, y within the margin of the middle
      {{0.005f, 0.025f, 0.080f}, 0x10, {-1, 0, 0}, 0x20},            // near the lower x face: (1, 0, 1) of the -x brick
      {{0.095f, 0.095f, 0.025f}, 0x08, {1, 1, 0}, 0x01},             // near the +x +y edge: (0, 0, 0) of that brick
  };
  for (const Case& c : cases) {
    SensorMaps m = point_maps({b + c.local});
    for (bool reference : {false, true}) {
      std::vector<uint32_t> counts(size_t(g.count()), 0);
      OccupancyScratch scratch;
      std::vector<uint8_t> octants(size_t(g.count()), 0);
      if (reference)
        count_occupancy_points(m, g, margin, counts, &octants);
      else
        count_occupancy(m, g, margin, counts, scratch, nullptr, &octants);
      const int own = g.index({5, 5, 5});
      EXPECT_EQ(int(octants[size_t(own)]), int(c.own)) << c.local.x << " " << c.local.y << " " << c.local.z << " ref " << reference;
      if (c.across) {
        const int nb = g.index(glm::ivec3(5) + c.neighbour);
        EXPECT_EQ(int(octants[size_t(nb)]), int(c.across)) << c.local.x << " " << c.local.y << " " << c.local.z << " ref " << reference;
        EXPECT_EQ(counts[size_t(nb)], 1u);
      }
      size_t reached = 0;
      for (uint8_t o : octants) reached += o != 0;
      // The brick, and for the edge case its three neighbours (x, y and both).
      EXPECT_EQ(reached, size_t(c.across ? (c.neighbour == glm::ivec3(1, 1, 0) ? 4 : 2) : 1)) << "ref " << reference;
    }
  }
}

}  // namespace
}  // namespace tp
