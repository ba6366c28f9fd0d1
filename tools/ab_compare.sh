#!/bin/bash
# ab_compare.sh BASE [ab_main flags]: in-process A/B of this tree's library against commit BASE.
#
# Builds BASE's tp_core (a git worktree under build-ab/, Release, every symbol in namespace
# tpbase through -Dtp=tpbase), this tree's tp_core (build/, configured as in README.md), and
# bench/ab/ab_side.cpp once against each; links both sides with bench/ab/ab_main.cpp and runs
# the result on one core. Needs a Release build/ of this tree, and a BASE with the API the
# driver calls (TexturedAvatar::phases and tp/core/timing.h: commit 5f07441 on). Example:
#   tools/ab_compare.sh HEAD~1 --workload texture --mode 1 --repeats 20
set -euo pipefail
if [ $# -lt 1 ]; then
  echo "usage: tools/ab_compare.sh BASE [--workload recon|images|texture|codec] [--mode 1|4] [--repeats N] [--frames N]" >&2
  exit 2
fi
root=$(git -C "$(dirname "$0")" rev-parse --show-toplevel)
base=$(git -C "$root" rev-parse --short "$1") || { echo "ab_compare: no commit '$1'" >&2; exit 2; }
shift
out=$root/build-ab
src=$out/src-$base lib=$out/lib-$base
mkdir -p "$out"
[ -d "$src" ] || git -C "$root" worktree add --detach "$src" "$base" >/dev/null
[ -f "$lib/build.ninja" ] || cmake -S "$src" -B "$lib" -G Ninja -DCMAKE_BUILD_TYPE=Release -DTP_BUILD_TESTS=OFF \
  -DCMAKE_CXX_FLAGS=-Dtp=tpbase >/dev/null
echo "ab_compare: building $base (namespace tpbase) and this tree" >&2
cmake --build "$lib" --target tp_core >/dev/null
[ -f "$root/build/build.ninja" ] || { echo "ab_compare: configure build/ first (README.md)" >&2; exit 2; }
cmake --build "$root/build" --target tp_core >/dev/null
flags=(-O2 -std=c++20 -fopenmp-simd -fno-trapping-math -fno-math-errno)
inc=(-I"$root/bench" -I"$root/tools")
g++ "${flags[@]}" -DAB_SIDE=new -I"$root/reconstruction/include" "${inc[@]}" -c "$root/bench/ab/ab_side.cpp" -o "$out/side_new.o"
g++ "${flags[@]}" -DAB_SIDE=base -Dtp=tpbase -I"$src/reconstruction/include" "${inc[@]}" -c "$root/bench/ab/ab_side.cpp" -o "$out/side_base.o"
g++ "${flags[@]}" -I"$root/reconstruction/include" "${inc[@]}" -c "$root/bench/ab/ab_main.cpp" -o "$out/main.o"
g++ "${flags[@]}" -I"$root/reconstruction/include" -c "$root/tools/cli.cpp" -o "$out/cli.o"
# (the libraries tp_core links, as reconstruction/CMakeLists.txt names them)
g++ "$out/main.o" "$out/cli.o" "$out/side_new.o" "$out/side_base.o" "$root/build/reconstruction/libtp_core.a" \
  "$lib/reconstruction/libtp_core.a" -lzstd -lturbojpeg -lopencv_imgcodecs -lopencv_imgproc -lopencv_core -lassimp -lpthread \
  -o "$out/ab_$base"
if command -v taskset >/dev/null; then exec taskset -c 1 "$out/ab_$base" "$@"; else exec "$out/ab_$base" "$@"; fi
