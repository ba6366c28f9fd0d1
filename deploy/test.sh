#!/usr/bin/env bash
# Installs what is missing, builds, and runs every test (unit, integration, process tests).
# Tests that need the third-party data (shared/data) find it through TP_DATA_DIR, or beside
# the checkout; without it they are skipped with a message saying so.
# Usage: deploy/test.sh [extra cmake args...]
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
build_dir=${TP_BUILD_DIR:-$root/build}
data_dir=${TP_DATA_DIR:-}
if [ -z "$data_dir" ] && [ -d "$root/../shared/data" ]; then data_dir=$(cd "$root/../shared/data" && pwd); fi
"$root/deploy/setup.sh" --build-dir "$build_dir" -DTP_DATA_DIR="$data_dir" "$@"
cd "$build_dir"
ctest --output-on-failure -j "$(nproc)" --timeout 900
