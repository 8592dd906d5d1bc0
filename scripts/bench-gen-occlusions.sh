#!/usr/bin/env bash
# End-to-end time of `toolchain gen-occlusions` with the paper's defaults (10000 pairs,
# S = 256: drawing, PNG encoding, writing), on all cores and on one, best of 3 runs.
# usage: scripts/bench-gen-occlusions.sh [extra gen-occlusions flags]
set -euo pipefail
cd "$(dirname "$0")/.."
# shellcheck source=scripts/common.sh
source scripts/common.sh
bench() {
  local threads=$1 best=""
  for _ in 1 2 3; do
    rm -rf "$tmp/occ"
    local t0 t1
    t0=$(date +%s.%N)
    RAYON_NUM_THREADS=$threads target/release/toolchain gen-occlusions --quiet --out "$tmp/occ" "${@:2}"
    t1=$(date +%s.%N)
    best=$(python3 -c "import sys; t=$t1-$t0; b=sys.argv[1]; print(t if not b else min(t, float(b)))" "$best")
  done
  local n
  n=$(wc -l < "$tmp/occ/pairs.jsonl")
  python3 -c "import sys; print(f'{sys.argv[1]:>2} threads: {$n} pairs in {$best:.3f} s = {$n/$best:.0f} pairs/s')" "$threads"
}
echo "gen-occlusions benchmark on $(nproc) cores ($(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs))"
bench "$(nproc)" "$@"
bench 1 "$@"
