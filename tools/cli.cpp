#include "cli.h"

#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>

namespace tp::cli {

Args::Args(int argc, char** argv, int first, const std::set<std::string>& switches) {
  for (int i = first; i < argc; ++i) {
    std::string a = argv[i];
    if (a.rfind("--", 0) != 0 || a == "--") {
      positional_.push_back(a);
      continue;
    }
    std::string name = a.substr(2), value;
    size_t eq = name.find('=');
    if (eq != std::string::npos) {
      value = name.substr(eq + 1);
      name = name.substr(0, eq);
    } else if (switches.count(name)) {
      value = "1";
    } else if (i + 1 < argc) {
      value = argv[++i];
    } else {
      error_ = "--" + name + " needs a value";
      return;
    }
    values_[name] = value;
  }
}

bool Args::has(const std::string& name) const { return values_.count(name) > 0; }

std::string Args::get(const std::string& name, const std::string& fallback) const {
  auto it = values_.find(name);
  return it == values_.end() ? fallback : it->second;
}

double Args::number(const std::string& name, double fallback) {
  auto it = values_.find(name);
  if (it == values_.end()) return fallback;
  char* end = nullptr;
  double v = std::strtod(it->second.c_str(), &end);
  if (end == it->second.c_str() || *end != 0 || !std::isfinite(v)) {
    if (error_.empty()) error_ = "--" + name + ": not a number: " + it->second;
    return fallback;
  }
  return v;
}

int64_t Args::integer(const std::string& name, int64_t fallback) {
  auto it = values_.find(name);
  if (it == values_.end()) return fallback;
  char* end = nullptr;
  long long v = std::strtoll(it->second.c_str(), &end, 10);
  if (end == it->second.c_str() || *end != 0) {
    if (error_.empty()) error_ = "--" + name + ": not an integer: " + it->second;
    return fallback;
  }
  return v;
}

bool Args::check_known(const std::set<std::string>& known) {
  for (const auto& [k, v] : values_)
    if (!known.count(k)) {
      if (error_.empty()) error_ = "unknown option --" + k;
      return false;
    }
  return ok();
}

Progress::Progress(std::string label, int64_t total)
    : label_(std::move(label)), total_(total), tty_(isatty(2)), start_(std::chrono::steady_clock::now()) {}

void Progress::update(int64_t done) {
  double elapsed = std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count();
  double per = done > 0 ? elapsed / double(done) : 0;
  int decile = total_ > 0 ? int(10 * done / total_) : 0;
  if (!tty_ && decile == last_decile_ && done != total_) return;
  last_decile_ = decile;
  if (total_ > 0)
    std::fprintf(stderr, "%s%s %lld/%lld (%3.0f%%)  %.1f ms each  ETA %.0f s%s", tty_ ? "\r" : "", label_.c_str(),
                 (long long)done, (long long)total_, 100.0 * double(done) / double(total_), per * 1e3,
                 per * double(total_ - done), tty_ ? "   " : "\n");
  else
    std::fprintf(stderr, "%s%s %lld  %.1f ms each%s", tty_ ? "\r" : "", label_.c_str(), (long long)done, per * 1e3,
                 tty_ ? "   " : "\n");
}

void Progress::finish() {
  if (tty_) std::fprintf(stderr, "\n");
}

std::string format_number(double v) {
  char b[64];
  std::snprintf(b, sizeof b, "%g", v);
  return b;
}

}  // namespace tp::cli
