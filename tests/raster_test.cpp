// The batch coverage of small triangles against the general rasterizer, and shared edges.
#include <gtest/gtest.h>

#include <random>
#include <set>

#include "tp/core/raster.h"
#include "tp/core/raster_batch.h"

using namespace tp;

namespace {

glm::vec2 centre(int x, int y) { return glm::vec2(float(x) + 0.5f, float(y) + 0.5f); }

}  // namespace

TEST(Raster, SmallTriangleBatchCoversAsTheRasterizer) {
  // Random triangles of up to ~3 texels a side, either winding, some degenerate, some with
  // corners exactly on texel centres (the top-left rule decides those).
  std::mt19937 rng(7);
  std::uniform_real_distribution<float> pos(2.f, 30.f), step(-3.f, 3.f);
  std::uniform_int_distribution<int> snap(0, 3);
  int compared = 0, covered_total = 0;
  for (int round = 0; round < 200; ++round) {
    CoverBatch cb;
    glm::vec2 tri[kCoverBatch][3];
    PixelBox boxes[kCoverBatch];
    int n = 0;
    while (n < kCoverBatch) {
      glm::vec2 a(pos(rng), pos(rng));
      glm::vec2 b = a + glm::vec2(step(rng), step(rng)), c = a + glm::vec2(step(rng), step(rng));
      if (snap(rng) == 0) a = glm::floor(a) + 0.5f, b = glm::floor(b) + 0.5f, c = glm::floor(c) + 0.5f;  // on centres
      if (snap(rng) == 1) c = b;                                                                       // degenerate
      PixelBox box;
      if (!triangle_pixel_box(a - 0.5f, b - 0.5f, c - 0.5f, 64, 64, box)) continue;
      if (box.x1 - box.x0 >= 4 || box.y1 - box.y0 >= 4) continue;
      tri[n][0] = a, tri[n][1] = b, tri[n][2] = c;
      boxes[n] = box;
      cb.ax[n] = a.x, cb.ay[n] = a.y, cb.bx[n] = b.x, cb.by[n] = b.y, cb.cx[n] = c.x, cb.cy[n] = c.y;
      cb.x0[n] = box.x0, cb.y0[n] = box.y0, cb.x1[n] = box.x1, cb.y1[n] = box.y1;
      ++n;
    }
    cover_small_triangles(cb, n);
    for (int j = 0; j < n; ++j) {
      std::set<std::pair<int, int>> expected;
      rasterize_triangle(tri[j][0], tri[j][1], tri[j][2], boxes[j], centre, [&](int x, int y, float l0, float l1, float l2) {
        expected.insert({x, y});
        const int k = (y - boxes[j].y0) * 4 + (x - boxes[j].x0);
        EXPECT_NEAR(cb.l0[k][j], l0, 1e-4f);
        EXPECT_NEAR(cb.l1[k][j], l1, 1e-4f);
        EXPECT_NEAR(cb.l2[k][j], l2, 1e-4f);
      });
      std::set<std::pair<int, int>> got;
      for (uint32_t m = cb.mask[j]; m; m &= m - 1) {
        const int k = __builtin_ctz(m);
        got.insert({boxes[j].x0 + (k & 3), boxes[j].y0 + (k >> 2)});
      }
      EXPECT_EQ(got, expected) << "triangle " << j << " of round " << round;
      covered_total += int(got.size());
      ++compared;
    }
  }
  EXPECT_EQ(compared, 200 * kCoverBatch);
  EXPECT_GT(covered_total, 10000);  // the comparison is not vacuous
}

TEST(Raster, SharedEdgeThroughTexelCentresCoversEachTexelOnce) {
  // A 4 x 4 texel square split along its diagonal, corners on texel centres: the diagonal and
  // the square's edges pass through centres. Both halves together cover each centre once and
  // the square's edge centres by edge_owns: with y down, its right and bottom edges own theirs,
  // its left and top ones do not (a neighbouring square takes those), so texels 1..3 on each
  // axis (9), none twice.
  CoverBatch cb;
  const glm::vec2 p00(0.5f, 0.5f), p30(3.5f, 0.5f), p03(0.5f, 3.5f), p33(3.5f, 3.5f);
  const glm::vec2 tris[2][3] = {{p00, p30, p33}, {p00, p33, p03}};
  for (int j = 0; j < 2; ++j) {
    cb.ax[j] = tris[j][0].x, cb.ay[j] = tris[j][0].y, cb.bx[j] = tris[j][1].x, cb.by[j] = tris[j][1].y;
    cb.cx[j] = tris[j][2].x, cb.cy[j] = tris[j][2].y;
    cb.x0[j] = 0, cb.y0[j] = 0, cb.x1[j] = 3, cb.y1[j] = 3;
  }
  cover_small_triangles(cb, 2);
  EXPECT_EQ(cb.mask[0] & cb.mask[1], 0u) << "a texel covered by both halves";
  int count[4][4] = {};
  for (int j = 0; j < 2; ++j)
    for (int k = 0; k < 16; ++k)
      if ((cb.mask[j] >> k) & 1u) ++count[k >> 2][k & 3];
  for (int y = 0; y < 4; ++y)
    for (int x = 0; x < 4; ++x) EXPECT_EQ(count[y][x], x >= 1 && y >= 1 ? 1 : 0) << x << ", " << y;
}
