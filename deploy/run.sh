#!/usr/bin/env bash
# The main job: installs what is missing, builds, then runs the capture and reconstruction demo
# on this machine: a synthetic 4-sensor capture (procedural figure, Azure-Kinect-like sensors)
# written as a recording, its calibration volumes built and checked, a preview PNG of the first
# frame, and the output-sensitive reconstruction of the recording for a viewer 2 m away (mode IV)
# and 10 m away, with a table per frame and PNG renderings of the avatars.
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
echo "reconstruction, mode IV, viewer at 2 m:"
"$bin/tp-recon" --recording "$out/capture" --frames "$frames" --mode IV --eye 0,-2,1.6 --out "$out/avatar-2m"
echo "reconstruction, mode IV, viewer at 10 m (level of detail):"
"$bin/tp-recon" --recording "$out/capture" --frames "$frames" --mode IV --eye 0,-10,1.6 --out "$out/avatar-10m"
echo "main job done: recording $out/capture, calibration $out/calibration.tpcv, preview $out/capture-preview.png,"
echo "  avatar renderings $out/avatar-2m/avatar_000000.png and $out/avatar-10m/avatar_000000.png"
