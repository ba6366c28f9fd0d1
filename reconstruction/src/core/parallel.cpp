#include "tp/core/parallel.h"

#include <algorithm>
#include <atomic>
#include <condition_variable>
#include <cstdlib>
#include <mutex>
#include <thread>
#include <vector>

namespace tp {

namespace {
thread_local bool t_inside_pool = false;
}

struct ThreadPool::Impl {
  std::mutex mutex;
  std::condition_variable wake;
  std::condition_variable done;
  std::vector<std::thread> workers;
  bool stop = false;
  uint64_t generation = 0;
  // The job being run: chunks are claimed with an atomic counter.
  const std::function<void(int64_t, int64_t)>* body = nullptr;
  int64_t n = 0;
  int64_t chunk = 1;
  std::atomic<int64_t> next{0};
  int active = 0;
  std::mutex job_mutex;  // one job at a time

  void run_chunks() {
    for (;;) {
      int64_t b = next.fetch_add(chunk);
      if (b >= n) break;
      (*body)(b, std::min(n, b + chunk));
    }
  }

  void worker_loop() {
    t_inside_pool = true;
    uint64_t seen = 0;
    for (;;) {
      {
        std::unique_lock<std::mutex> lock(mutex);
        wake.wait(lock, [&] { return stop || generation != seen; });
        if (stop) return;
        seen = generation;
      }
      run_chunks();
      std::lock_guard<std::mutex> lock(mutex);
      if (--active == 0) done.notify_all();
    }
  }
};

ThreadPool::ThreadPool(int threads) : impl_(new Impl) {
  if (threads <= 0) threads = static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  thread_count_ = threads;
  for (int i = 1; i < threads; ++i) impl_->workers.emplace_back([this] { impl_->worker_loop(); });
}

ThreadPool::~ThreadPool() {
  {
    std::lock_guard<std::mutex> lock(impl_->mutex);
    impl_->stop = true;
  }
  impl_->wake.notify_all();
  for (auto& w : impl_->workers) w.join();
  delete impl_;
}

void ThreadPool::parallel_for_chunks(int64_t n, int64_t min_chunk,
                                     const std::function<void(int64_t, int64_t)>& body) {
  if (n <= 0) return;
  min_chunk = std::max<int64_t>(1, min_chunk);
  if (impl_->workers.empty() || t_inside_pool || n <= min_chunk) {
    body(0, n);
    return;
  }
  std::lock_guard<std::mutex> job(impl_->job_mutex);
  // About four chunks per thread balances uneven work without much claiming overhead.
  int64_t chunk = std::max(min_chunk, n / (int64_t(thread_count_) * 4) + 1);
  {
    std::lock_guard<std::mutex> lock(impl_->mutex);
    impl_->body = &body;
    impl_->n = n;
    impl_->chunk = chunk;
    impl_->next.store(0);
    impl_->active = static_cast<int>(impl_->workers.size());
    ++impl_->generation;
  }
  impl_->wake.notify_all();
  t_inside_pool = true;
  impl_->run_chunks();
  t_inside_pool = false;
  std::unique_lock<std::mutex> lock(impl_->mutex);
  impl_->done.wait(lock, [&] { return impl_->active == 0; });
  impl_->body = nullptr;
}

ThreadPool& ThreadPool::global() {
  static ThreadPool pool([] {
    const char* env = std::getenv("TP_THREADS");
    return env ? std::atoi(env) : 0;
  }());
  return pool;
}

}  // namespace tp
