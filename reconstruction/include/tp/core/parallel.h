// The CPU backend's parallel-for seam: a fixed pool of worker threads that runs a body over
// an index range in contiguous chunks. No allocation per call; nested calls run inline.
#pragma once

#include <cstdint>
#include <functional>

namespace tp {

class ThreadPool {
 public:
  // threads = 0 means one per hardware thread. The calling thread works too.
  explicit ThreadPool(int threads = 0);
  ~ThreadPool();
  ThreadPool(const ThreadPool&) = delete;
  ThreadPool& operator=(const ThreadPool&) = delete;

  int thread_count() const { return thread_count_; }

  // Calls body(begin, end) over disjoint chunks covering [0, n); returns when all are done.
  void parallel_for_chunks(int64_t n, int64_t min_chunk,
                           const std::function<void(int64_t, int64_t)>& body);

  // The process-wide pool, sized by TP_THREADS (environment) or the hardware.
  static ThreadPool& global();

 private:
  struct Impl;
  Impl* impl_;
  int thread_count_;
};

// Runs body(i) for every i in [0, n) on the global pool.
template <class Body>
void parallel_for(int64_t n, Body&& body, int64_t min_chunk = 1) {
  ThreadPool::global().parallel_for_chunks(n, min_chunk, [&](int64_t b, int64_t e) {
    for (int64_t i = b; i < e; ++i) body(i);
  });
}

}  // namespace tp
