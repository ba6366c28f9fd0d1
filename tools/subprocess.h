// Child processes for tp-session and the integration tests: started with their stdout on a
// pipe (stderr to a file or inherited), lines read with a timeout, stopped with SIGTERM and,
// if they do not exit in time, SIGKILL. The destructor never leaves a child running.
#pragma once

#include <sys/types.h>

#include <chrono>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "tp/core/status.h"

namespace tp {

class Subprocess {
 public:
  // stderr_path empty: the child's stderr is this process's.
  static Result<std::unique_ptr<Subprocess>> start(const std::vector<std::string>& argv, const std::string& stderr_path = "");
  ~Subprocess();

  // Waits for a stdout line starting with `prefix` and returns the rest of it (trimmed).
  Result<std::string> wait_for_line(const std::string& prefix, std::chrono::milliseconds timeout);
  std::string output() const;  // all stdout so far
  bool running();
  void signal(int sig);
  // SIGTERM, then SIGKILL after `grace`; returns the exit code (128 + signal when killed).
  int stop(std::chrono::milliseconds grace = std::chrono::milliseconds(5000));
  // Waits for the child to exit by itself; -1 when it is still running after `timeout`.
  int wait(std::chrono::milliseconds timeout);
  pid_t pid() const { return pid_; }
  const std::string& name() const { return name_; }

 private:
  Subprocess() = default;
  void drain();
  pid_t pid_ = -1;
  int fd_ = -1;
  int exit_code_ = -1;
  bool exited_ = false;
  std::string name_;
  mutable std::mutex mutex_;
  std::string out_;
  size_t consumed_ = 0;
  std::thread reader_;
};

}  // namespace tp
