// Helpers shared by the tests: where the third-party data lives, temporary folders.
#pragma once

#include <gtest/gtest.h>

#include <sys/wait.h>

#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <string>

namespace tp::test {

// shared/data, from TP_DATA_DIR (environment) or the CMake option of the same name; empty
// when neither is set or the folder does not exist.
inline std::string data_dir() {
  const char* env = std::getenv("TP_DATA_DIR");
  std::string dir = env && *env ? env : TP_DATA_DIR_DEFAULT;
  if (dir.empty() || !std::filesystem::is_directory(dir)) return {};
  return dir;
}

// Skips the current test with a message when the data folder (or a sub-folder) is missing.
#define TP_REQUIRE_DATA(sub)                                                                  \
  std::string data_path = ::tp::test::data_dir();                                           \
  if (data_path.empty() || !std::filesystem::exists(data_path + "/" + (sub)))               \
    GTEST_SKIP() << "needs the test data folder " << (sub)                                  \
                 << ": set TP_DATA_DIR (or -DTP_DATA_DIR=) to shared/data";               \
  data_path += "/";                                                                         \
  data_path += (sub)

class TempDir {
 public:
  TempDir() {
    std::string tmpl = (std::filesystem::temp_directory_path() / "tp-test-XXXXXX").string();
    path_ = mkdtemp(tmpl.data()) ? tmpl : std::string();
  }
  ~TempDir() {
    std::error_code ec;
    if (!path_.empty()) std::filesystem::remove_all(path_, ec);
  }
  const std::string& path() const { return path_; }
  std::string file(const std::string& name) const { return path_ + "/" + name; }

 private:
  std::string path_;
};

}  // namespace tp::test

namespace tp::test {

struct CommandResult {
  int exit_code = -1;
  std::string output;  // stdout and stderr together
};

// Runs a shell command with a time limit (seconds) and returns its exit code and output.
inline CommandResult run_command(const std::string& command, int timeout_s = 120) {
  CommandResult r;
  std::string full = "timeout -k 5 " + std::to_string(timeout_s) + " " + command + " 2>&1";
  FILE* p = popen(full.c_str(), "r");
  if (!p) return r;
  char buf[4096];
  size_t n;
  while ((n = fread(buf, 1, sizeof buf, p)) > 0) r.output.append(buf, n);
  int status = pclose(p);
  r.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  return r;
}

}  // namespace tp::test
