// Command-line helpers shared by the project's binaries: --flag value parsing with clear
// errors, and a progress line for long work.
#pragma once

#include <chrono>
#include <cstdint>
#include <map>
#include <set>
#include <string>
#include <vector>

namespace tp::cli {

class Args {
 public:
  // Parses argv[first..]: "--name value", "--name=value" and bare "--switch" (listed in switches).
  Args(int argc, char** argv, int first, const std::set<std::string>& switches);
  bool ok() const { return error_.empty(); }
  const std::string& error() const { return error_; }
  const std::vector<std::string>& positional() const { return positional_; }
  bool has(const std::string& name) const;
  std::string get(const std::string& name, const std::string& fallback = "") const;
  // Numbers: on a malformed value records an error and returns the fallback.
  double number(const std::string& name, double fallback);
  int64_t integer(const std::string& name, int64_t fallback);
  // Fails when a flag was given that is not in `known` (catches typos).
  bool check_known(const std::set<std::string>& known);

 private:
  std::map<std::string, std::string> values_;
  std::vector<std::string> positional_;
  std::string error_;
};

// A number as a short command-line argument ("%g": 60, 0.8, -1.5).
std::string format_number(double v);

// Prints "label  i/n  ms per item  ETA" in place on a terminal, every 10 % otherwise.
class Progress {
 public:
  Progress(std::string label, int64_t total);
  void update(int64_t done);
  void finish();

 private:
  std::string label_;
  int64_t total_;
  int last_decile_ = -1;
  bool tty_;
  std::chrono::steady_clock::time_point start_;
};

}  // namespace tp::cli
