#include "frame_recycler.h"

#include <atomic>

namespace tp {

std::shared_ptr<CaptureFrame> FrameRecycler::take() {
  for (auto it = kept_.begin(); it != kept_.end(); ++it)
    if (it->use_count() == 1) {
      // Only this recycler holds it, and nobody can take a new reference: the last holder's
      // release (of its reads of the frame) happens before the writes into it that follow.
      std::atomic_thread_fence(std::memory_order_acquire);
      std::shared_ptr<CaptureFrame> f = std::move(*it);
      kept_.erase(it);
      return f;
    }
  return std::make_shared<CaptureFrame>();
}

void FrameRecycler::keep(std::shared_ptr<CaptureFrame> frame) {
  kept_.push_back(std::move(frame));
  while (kept_.size() > capacity_) kept_.pop_front();
}

}  // namespace tp
