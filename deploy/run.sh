#!/usr/bin/env bash
# The main job: installs what is missing, builds, then hosts a whole session on this machine:
# the scene server, one site server capturing "alice" with the embedded synthetic 4-sensor
# capture, and two clients watching her (bob alone, carol+dan as a collocated group), each a
# separate process talking gRPC over loopback, with the monitor's table refreshed in place.
# After --duration seconds (or Ctrl-C) everything stops; out/session/ keeps the logs, the
# clients' summaries, the monitor's CSV and the newest avatar each client received (PLY and a
# PNG rendering).
# Usage: deploy/run.sh [--duration 30] [--session FILE] [--out DIR] [--mode I|II|III|IV]
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
out=$root/out/session
duration=30
session=$root/deploy/sessions/one-to-two.json
extra=()
while [ $# -gt 0 ]; do
  case "$1" in
    --out) out=$2; shift ;;
    --duration) duration=$2; shift ;;
    --session) session=$2; shift ;;
    *) extra+=("$1") ;;
  esac
  shift
done
"$root/deploy/setup.sh" --build-dir "$root/build"
mkdir -p "$out"
"$root/build/tools/tp-session" "$session" --duration "$duration" --out "$out" "${extra[@]}"
echo "main job done: logs, client summaries, monitor.csv and the received avatars (*.png, *.ply) in $out"
