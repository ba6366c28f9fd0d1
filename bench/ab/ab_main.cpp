// ab_main: runs the base and the new side of an A/B comparison (ab_side.cpp) in turns, frame by
// frame, in one process, and prints per column the medians of both and the median of the
// paired ratios new / base: the machine's drift (1.1-2.2x within minutes on the shared
// development VMs) falls on both sides alike. Digests of every frame's output are compared:
// a speed-only change must leave them equal (exit status 3 when they differ).
//   ab_main [--workload recon|images|texture|codec] [--mode 1|4] [--repeats 30] [--frames 4]
#include <algorithm>
#include <cstdio>
#include <cstdint>
#include <cstring>
#include <string>
#include <vector>

#include "cli.h"
#include "tp/core/memory.h"

extern "C" void* ab_setup_base(const char* workload, int mode, int frames);
extern "C" const char* const* ab_columns_base(void* side);
extern "C" uint64_t ab_run_base(void* side, double* ms);
extern "C" void ab_free_base(void* side);
extern "C" void* ab_setup_new(const char* workload, int mode, int frames);
extern "C" const char* const* ab_columns_new(void* side);
extern "C" uint64_t ab_run_new(void* side, double* ms);
extern "C" void ab_free_new(void* side);

namespace {
double median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}
}  // namespace

int main(int argc, char** argv) {
  tp::tune_allocator_for_frames();
  tp::cli::Args a(argc, argv, 1, {});
  if (!a.check_known({"workload", "mode", "repeats", "frames"})) {
    std::fprintf(stderr, "ab_main: %s\n", a.error().c_str());
    return 2;
  }
  const std::string workload = a.get("workload", "recon");
  const int mode = int(a.integer("mode", 4)), repeats = int(a.integer("repeats", 30)), frames = int(a.integer("frames", 4));
  if (!a.ok() || (mode != 1 && mode != 4) || repeats < 1 || frames < 1 || frames > 64) {
    std::fprintf(stderr, "ab_main: %s\n", a.ok() ? "--mode is 1 or 4; --repeats >= 1; --frames in 1..64" : a.error().c_str());
    return 2;
  }
  std::fprintf(stderr, "ab_main: rendering %d captures per side\n", frames);
  void* base = ab_setup_base(workload.c_str(), mode, frames);
  void* nw = ab_setup_new(workload.c_str(), mode, frames);
  if (!base || !nw) {
    std::fprintf(stderr, "ab_main: cannot set up workload '%s' (images, recon, texture or codec)\n", workload.c_str());
    if (base) ab_free_base(base);
    if (nw) ab_free_new(nw);
    return 2;
  }
  std::vector<std::string> names;
  for (const char* const* c = ab_columns_new(nw); *c; ++c) names.push_back(*c);
  const size_t nc = names.size();
  std::vector<std::vector<double>> tb(nc), tn(nc), ratio(nc);
  int differ = 0, failed = 0;
  tp::cli::Progress progress("ab_main: frames", int64_t(repeats) * frames);
  for (int r = 0; r < repeats; ++r) {
    for (int f = 0; f < frames; ++f) {
      double mb[16] = {}, mn[16] = {};
      // (alternating which side goes first, so neither always runs after the other's traffic)
      const bool base_first = (r + f) % 2 == 0;
      uint64_t db = 0, dn = 0;
      if (base_first) db = ab_run_base(base, mb), dn = ab_run_new(nw, mn);
      else dn = ab_run_new(nw, mn), db = ab_run_base(base, mb);
      failed += db == 0 || dn == 0;
      differ += db != dn;
      for (size_t k = 0; k < nc; ++k) {
        tb[k].push_back(mb[k]);
        tn[k].push_back(mn[k]);
        if (mb[k] > 0) ratio[k].push_back(mn[k] / mb[k]);
      }
      progress.update(int64_t(r) * frames + f + 1);
    }
  }
  progress.finish();
  std::printf("workload %s, mode %s, %d frames x %d repeats, sides in turns; ms (medians)\n\n", workload.c_str(), mode == 1 ? "I" : "IV",
              frames, repeats);
  std::printf("%-14s %9s %9s %10s\n", "column", "base", "new", "new/base");
  for (size_t k = 0; k < nc; ++k)
    std::printf("%-14s %9.3f %9.3f %10.3f\n", names[k].c_str(), median(tb[k]), median(tn[k]), median(ratio[k]));
  std::printf("\noutputs: %s\n", differ ? "DIFFER (digests of some frames are not equal)" : "equal (every frame's digest)");
  if (failed) std::printf("%d frames failed a stage\n", failed);
  ab_free_base(base);
  ab_free_new(nw);
  return failed ? 1 : (differ ? 3 : 0);
}
