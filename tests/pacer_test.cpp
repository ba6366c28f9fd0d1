// Known-answer tests of the site server's frame pacing (server/pacer.h), on a simulated clock.
#include <gtest/gtest.h>

#include <chrono>

#include "pacer.h"

namespace tp {
namespace {

using Clock = FramePacer::Clock;
using std::chrono::microseconds;

// Runs requests at the given times through the pacer: each starts at max(request, earliest).
// Returns the start times.
std::vector<Clock::time_point> serve(FramePacer& p, const std::vector<Clock::time_point>& requests) {
  std::vector<Clock::time_point> starts;
  for (Clock::time_point r : requests) {
    const Clock::time_point s = std::max(r, p.earliest());
    p.start(s);
    starts.push_back(s);
  }
  return starts;
}

TEST(FramePacer, RequestsAtTheRateNeverWaitWhateverTheirPhase) {
  const Clock::time_point t0 = Clock::time_point() + std::chrono::hours(1);
  const microseconds period(16667);
  for (int phase_us : {0, 3000, 9000, 16000}) {
    FramePacer p(60.0);
    std::vector<Clock::time_point> req;
    for (int k = 0; k < 600; ++k) req.push_back(t0 + microseconds(phase_us) + period * k);
    // One frame in the middle starts 12 ms late (the pipeline was busy): the ones after it
    // must still start on request (the grid pacing this replaced waited 12 ms every frame).
    std::vector<Clock::time_point> starts;
    for (size_t k = 0; k < req.size(); ++k) {
      Clock::time_point s = std::max(req[k], p.earliest());
      if (k == 300) s += microseconds(12000);
      p.start(s);
      starts.push_back(s);
    }
    for (size_t k = 0; k < req.size(); ++k) {
      if (k == 300) continue;
      EXPECT_EQ(starts[k], req[k]) << "phase " << phase_us << " us, frame " << k;
    }
  }
}

TEST(FramePacer, JitteredRequestsAtTheRateDoNotWait) {
  const Clock::time_point t0 = Clock::time_point() + std::chrono::hours(1);
  FramePacer p(60.0);
  std::vector<Clock::time_point> req;
  for (int k = 0; k < 600; ++k) req.push_back(t0 + microseconds(16667 * k + (k % 3 == 0 ? 2500 : -1500)));
  const std::vector<Clock::time_point> starts = serve(p, req);
  for (size_t k = 0; k < req.size(); ++k) EXPECT_EQ(starts[k], req[k]) << k;
}

TEST(FramePacer, FasterRequestsAreHeldToTheRateOnAverage) {
  const Clock::time_point t0 = Clock::time_point() + std::chrono::hours(1);
  FramePacer p(60.0, 0.05, 2.0);
  std::vector<Clock::time_point> req;
  for (int k = 0; k < 2400; ++k) req.push_back(t0 + microseconds(4167 * k));  // 240 Hz for 10 s
  const std::vector<Clock::time_point> starts = serve(p, req);
  // Starts are the requests' own times or later; count those within the 10 s.
  int within = 0;
  for (Clock::time_point s : starts) within += s < t0 + std::chrono::seconds(10);
  EXPECT_GE(within, 600);             // 60 Hz
  EXPECT_LE(within, 60 * 1.05 * 10 + 2);  // at most the rate with its slack, plus the burst
  for (size_t k = 1; k < starts.size(); ++k) EXPECT_GE(starts[k], starts[k - 1]);
}

TEST(FramePacer, APauseAllowsAtMostTheBurst) {
  const Clock::time_point t0 = Clock::time_point() + std::chrono::hours(1);
  FramePacer p(60.0, 0.0, 3.0);
  p.start(t0);
  // Ten requests at once after a second of silence: three start at once, then one per interval.
  std::vector<Clock::time_point> req(10, t0 + std::chrono::seconds(1));
  const std::vector<Clock::time_point> starts = serve(p, req);
  for (int k = 0; k < 3; ++k) EXPECT_EQ(starts[size_t(k)], req[0]) << k;
  for (size_t k = 3; k < starts.size(); ++k) EXPECT_EQ(starts[k] - starts[k - 1], p.interval()) << k;
}

}  // namespace
}  // namespace tp
