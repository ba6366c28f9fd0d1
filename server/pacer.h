// Frame pacing for one avatar stream: frames start at most at a rate on average, with a burst
// allowance, and a start that keeps to the rate never waits, whatever its phase.
//
// The generic cell rate algorithm (the virtual-scheduling form of a token bucket): a
// theoretical start time advances by one interval per start; a start may happen once the clock
// is within `tolerance` of it. A fixed grid of start times (the pacing this replaced) locks to
// whatever phase a late frame leaves it in: with feedback arriving at the rate, every later
// frame then waits for the grid, up to a whole interval, for as long as the stream lasts.
#pragma once

#include <algorithm>
#include <chrono>

namespace tp {

class FramePacer {
 public:
  using Clock = std::chrono::steady_clock;

  // At most rate_hz * (1 + slack) starts per second on average (the slack keeps a client
  // whose clock runs a little fast, or that sends at exactly the rate with jitter, from being
  // held to a grid), and up to `burst` starts at once after a pause.
  explicit FramePacer(double rate_hz, double slack = 0.05, double burst = 2.0)
      : interval_(std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(1.0 / (std::max(1e-3, rate_hz) * (1.0 + std::max(0.0, slack)))))),
        tolerance_(std::chrono::duration_cast<Clock::duration>(interval_ * (std::max(1.0, burst) - 1.0))) {}

  // The earliest time the next start may happen (now or earlier: at once).
  Clock::time_point earliest() const { return theoretical_ - tolerance_; }

  // Records a start at `at` (which should not precede earliest()).
  void start(Clock::time_point at) { theoretical_ = std::max(theoretical_, at) + interval_; }

  Clock::duration interval() const { return interval_; }

 private:
  Clock::duration interval_;
  Clock::duration tolerance_;
  Clock::time_point theoretical_{};  // the epoch: the first start is free
};

}  // namespace tp
