// One line per event on stderr, with wall-clock time and the component: what the processes
// log (joins, leaves, rejected input, errors).
#pragma once

#include <chrono>
#include <cstdarg>
#include <cstdio>
#include <ctime>

namespace tp {

#if defined(__GNUC__)
__attribute__((format(printf, 2, 3)))
#endif
inline void log_line(const char* component, const char* format, ...) {
  const auto now = std::chrono::system_clock::now();
  const std::time_t t = std::chrono::system_clock::to_time_t(now);
  const int ms = int(std::chrono::duration_cast<std::chrono::milliseconds>(now.time_since_epoch()).count() % 1000);
  std::tm tm{};
  gmtime_r(&t, &tm);
  char line[2048];
  int n = std::snprintf(line, sizeof line, "%02d:%02d:%02d.%03d [%s] ", tm.tm_hour, tm.tm_min, tm.tm_sec, ms, component);
  va_list args;
  va_start(args, format);
  if (n >= 0 && n < int(sizeof line)) n += std::vsnprintf(line + n, sizeof line - size_t(n), format, args);
  va_end(args);
  std::fprintf(stderr, "%s\n", line);
}

}  // namespace tp
