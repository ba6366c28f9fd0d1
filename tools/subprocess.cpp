#include "subprocess.h"

#include <fcntl.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstring>

namespace tp {

Result<std::unique_ptr<Subprocess>> Subprocess::start(const std::vector<std::string>& argv, const std::string& stderr_path) {
  if (argv.empty()) return Status::error("subprocess: no command");
  int pipefd[2];
  if (pipe2(pipefd, O_CLOEXEC) != 0) return Status::error(std::string("subprocess: pipe: ") + std::strerror(errno));
  int err_fd = -1;
  if (!stderr_path.empty()) {
    err_fd = open(stderr_path.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
    if (err_fd < 0) {
      close(pipefd[0]);
      close(pipefd[1]);
      return Status::error("subprocess: cannot write " + stderr_path);
    }
  }
  std::vector<char*> args;
  for (const std::string& a : argv) args.push_back(const_cast<char*>(a.c_str()));
  args.push_back(nullptr);
  const pid_t pid = fork();
  if (pid < 0) return Status::error(std::string("subprocess: fork: ") + std::strerror(errno));
  if (pid == 0) {
    dup2(pipefd[1], 1);
    if (err_fd >= 0) dup2(err_fd, 2);
    execv(args[0], args.data());
    std::fprintf(stderr, "cannot run %s: %s\n", args[0], std::strerror(errno));
    _exit(127);
  }
  close(pipefd[1]);
  if (err_fd >= 0) close(err_fd);
  std::unique_ptr<Subprocess> p(new Subprocess);
  p->pid_ = pid;
  p->fd_ = pipefd[0];
  p->name_ = argv[0].substr(argv[0].rfind('/') + 1);
  p->reader_ = std::thread([q = p.get()] { q->drain(); });
  return p;
}

void Subprocess::drain() {
  char buf[4096];
  for (;;) {
    const ssize_t n = read(fd_, buf, sizeof buf);
    if (n <= 0) break;
    std::lock_guard<std::mutex> lock(mutex_);
    out_.append(buf, size_t(n));
  }
}

Subprocess::~Subprocess() {
  if (running()) stop(std::chrono::milliseconds(3000));
  if (reader_.joinable()) reader_.join();
  if (fd_ >= 0) close(fd_);
}

Result<std::string> Subprocess::wait_for_line(const std::string& prefix, std::chrono::milliseconds timeout) {
  const auto end = std::chrono::steady_clock::now() + timeout;
  for (;;) {
    {
      std::lock_guard<std::mutex> lock(mutex_);
      size_t pos = 0;
      while (pos < out_.size()) {
        const size_t nl = out_.find('\n', pos);
        if (nl == std::string::npos) break;
        const std::string line = out_.substr(pos, nl - pos);
        if (line.rfind(prefix, 0) == 0) {
          std::string rest = line.substr(prefix.size());
          while (!rest.empty() && (rest.front() == ' ' || rest.front() == '\t')) rest.erase(rest.begin());
          while (!rest.empty() && (rest.back() == '\r' || rest.back() == ' ')) rest.pop_back();
          return rest;
        }
        pos = nl + 1;
      }
    }
    if (!running()) return Status::error(name_ + " exited (code " + std::to_string(exit_code_) + ") before printing " + prefix);
    if (std::chrono::steady_clock::now() > end) return Status::error(name_ + " did not print " + prefix + " in time");
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
}

std::string Subprocess::output() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return out_;
}

bool Subprocess::running() {
  if (exited_) return false;
  int status = 0;
  const pid_t r = waitpid(pid_, &status, WNOHANG);
  if (r == pid_) {
    exited_ = true;
    exit_code_ = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
    return false;
  }
  return r == 0;
}

void Subprocess::signal(int sig) {
  if (running()) ::kill(pid_, sig);
}

int Subprocess::wait(std::chrono::milliseconds timeout) {
  const auto end = std::chrono::steady_clock::now() + timeout;
  while (running()) {
    if (std::chrono::steady_clock::now() > end) return -1;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  return exit_code_;
}

int Subprocess::stop(std::chrono::milliseconds grace) {
  signal(SIGTERM);
  if (wait(grace) < 0) {
    signal(SIGKILL);
    wait(std::chrono::milliseconds(5000));
  }
  return exit_code_;
}

}  // namespace tp
