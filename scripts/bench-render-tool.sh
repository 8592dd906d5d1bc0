#!/usr/bin/env bash
# Frames per second of `toolchain render-tool` at 640x480, PNG writing (RGB, two masks,
# 16-bit depth) and the background pool included, on all cores and on one.
# usage: scripts/bench-render-tool.sh [N] (default 1000 frames)
set -euo pipefail
cd "$(dirname "$0")/.."
n=${1:-1000}
# shellcheck source=scripts/common.sh
source scripts/common.sh
for threads in "$(nproc)" 1; do
  t0=$(date +%s.%N)
  RAYON_NUM_THREADS=$threads target/release/toolchain render-tool --quiet --n "$n" --seed 1 --out "$tmp/t$threads"
  t1=$(date +%s.%N)
  python3 -c "import sys; s=$t1-$t0; print(f'{sys.argv[1]:>2} threads: {$n} frames in {s:.2f} s = {$n/s:.1f} frames/s')" "$threads"
  rm -rf "$tmp/t$threads"
done
