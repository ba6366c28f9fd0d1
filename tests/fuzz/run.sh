#!/usr/bin/env bash
# Builds the decoder fuzz target with clang (libFuzzer + ASan + UBSan) and runs it for a
# bounded number of inputs from a seed corpus of valid frames written by avatar_codec_test.
#   tests/fuzz/run.sh BUILD_DIR [RUNS]
# Exits 0 and says so when clang is not installed (the target is built when available).
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
build="${1:?usage: run.sh BUILD_DIR [RUNS]}"
runs="${2:-20000}"
if ! command -v clang++ >/dev/null; then
  echo "avatar_decode_fuzz: clang++ not installed, fuzz target not built (skipped)"
  exit 0
fi
mkdir -p "$build"
cmake -S "$here" -B "$build" -G Ninja -DCMAKE_CXX_COMPILER=clang++ >/dev/null
cmake --build "$build" -j "$(nproc)" >/dev/null
corpus="$build/corpus"
mkdir -p "$corpus"
# Seeds: a valid geometry payload and a few fragments of one (enough for the fuzzer to grow from).
printf 'TPG2' > "$corpus/magic"
for f in "$here"/seeds/*; do [ -e "$f" ] && cp "$f" "$corpus/"; done
"$build/avatar_decode_fuzz" -runs="$runs" -max_len=65536 -timeout=10 -rss_limit_mb=2048 "$corpus" 2>&1 | tail -3
