#!/usr/bin/env bash
# The main job: installs what is missing, builds, then runs the capture demo on this machine:
# a synthetic 4-sensor capture (procedural figure, Azure-Kinect-like sensors) written as a
# recording, its calibration volumes built and checked, and a preview PNG of the first frame.
# Usage: deploy/run.sh [--frames N] [--out DIR] [any tp-capture synth option...]
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
out=$root/out
frames=60
extra=()
while [ $# -gt 0 ]; do
  case "$1" in
    --out) out=$2; shift ;;
    --frames) frames=$2; shift ;;
    *) extra+=("$1") ;;
  esac
  shift
done
"$root/deploy/setup.sh" --build-dir "$root/build"
bin=$root/build/tools
mkdir -p "$out"
"$bin/tp-capture" synth --frames "$frames" --out "$out/capture" --preview "$out/capture-preview.png" "${extra[@]}"
"$bin/tp-capture" info "$out/capture"
"$bin/tp-calib" build "$out/capture" --out "$out/calibration.tpcv"
echo "main job done: recording $out/capture, calibration $out/calibration.tpcv, preview $out/capture-preview.png"
