// tp-calib: build the four calibration volume types of a sensor rig, and check their accuracy.
//   tp-calib build (RIG.json | RECORDING_DIR) --out FILE [--cell 0.04] [--pixel-step 8] [--depth-nodes 48]
//   tp-calib check FILE (RIG.json | RECORDING_DIR) [--samples 20000]
#include <chrono>
#include <cstdio>
#include <filesystem>

#include "cli.h"
#include "tp/calib/calibration_volumes.h"
#include "tp/core/timing.h"

using namespace tp;

namespace {

int fail(const std::string& msg) {
  std::fprintf(stderr, "tp-calib: %s\n", msg.c_str());
  return 2;
}

Result<SensorRig> load_rig(const std::string& path) {
  if (std::filesystem::is_directory(path)) return load_rig_json(path + "/rig.json");
  return load_rig_json(path);
}

void print_accuracy(const SensorRig& rig, const CalibrationSet& set, int samples) {
  auto acc = measure_calibration_accuracy(rig, set, samples);
  std::printf("%-8s %-22s %10s %10s %10s %10s %8s\n", "sensor", "volume", "max px", "mean px", "max mm", "mean mm",
              "samples");
  for (size_t s = 0; s < acc.size(); ++s) {
    const std::pair<const char*, const VolumeAccuracy*> rows[] = {{"C_d->tsdf", &acc[s].d_to_tsdf},
                                                                  {"C_d->c", &acc[s].d_to_c},
                                                                  {"C_tsdf->d", &acc[s].tsdf_to_d},
                                                                  {"C_tsdf->c", &acc[s].tsdf_to_c},
                                                                  {"C_tsdf->d(C_d->tsdf)", &acc[s].inverse}};
    for (const auto& [name, v] : rows)
      std::printf("%-8zu %-22s %10.4f %10.4f %10.4f %10.4f %8d\n", s, name, v->max_px, v->mean_px, v->max_mm,
                  v->mean_mm, v->samples);
  }
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 3) {
    std::fprintf(stderr,
                 "usage: tp-calib build (RIG.json | RECORDING_DIR) --out FILE [--cell 0.04] [--pixel-step 8] "
                 "[--depth-nodes 48]\n       tp-calib check FILE (RIG.json | RECORDING_DIR) [--samples 20000]\n");
    return 2;
  }
  std::string cmd = argv[1];
  cli::Args a(argc, argv, 2, {});
  if (!a.ok()) return fail(a.error());
  if (cmd == "build") {
    if (!a.check_known({"out", "cell", "pixel-step", "depth-nodes"})) return fail(a.error());
    if (a.positional().size() != 1 || !a.has("out")) return fail("build needs a rig and --out FILE");
    CalibrationResolution res;
    res.volume_cell_m = float(a.number("cell", res.volume_cell_m));
    res.depth_pixel_step = int(a.integer("pixel-step", res.depth_pixel_step));
    res.depth_nodes = int(a.integer("depth-nodes", res.depth_nodes));
    if (!a.ok()) return fail(a.error());
    if (!(res.volume_cell_m >= 0.005f && res.volume_cell_m <= 0.5f)) return fail("--cell must be 0.005..0.5 m");
    if (res.depth_pixel_step < 1 || res.depth_pixel_step > 64) return fail("--pixel-step must be 1..64");
    if (res.depth_nodes < 2 || res.depth_nodes > 1024) return fail("--depth-nodes must be 2..1024");
    auto rig = load_rig(a.positional()[0]);
    if (!rig) return fail(rig.error());
    auto t0 = Clock::now();
    CalibrationSet set = build_calibration(*rig, res);
    double ms = ms_since(t0);
    Status st = save_calibration(a.get("out"), set);
    if (!st.ok()) return fail(st.message());
    std::printf("built calibration volumes of %zu sensors in %.0f ms: %s (%.1f MB)\n", rig->sensors.size(), ms,
                a.get("out").c_str(), std::filesystem::file_size(a.get("out")) / 1e6);
    print_accuracy(*rig, set, 20000);
    return 0;
  }
  if (cmd == "check") {
    if (!a.check_known({"samples"})) return fail(a.error());
    if (a.positional().size() != 2) return fail("check needs FILE and a rig");
    int samples = int(a.integer("samples", 20000));
    if (!a.ok()) return fail(a.error());
    auto set = load_calibration(a.positional()[0]);
    if (!set) return fail(set.error());
    auto rig = load_rig(a.positional()[1]);
    if (!rig) return fail(rig.error());
    if (rig->sensors.size() != set->sensors.size()) return fail("the rig and the calibration file differ in sensors");
    print_accuracy(*rig, *set, samples);
    return 0;
  }
  return fail("unknown command '" + cmd + "'");
}
