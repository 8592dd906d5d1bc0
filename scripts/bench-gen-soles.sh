#!/usr/bin/env bash
# Scenes per second of `toolchain gen-soles`, PNG encoding and all file writes included,
# on all cores and on one. usage: scripts/bench-gen-soles.sh [N] (default 1000 scenes)
set -euo pipefail
cd "$(dirname "$0")/.."
n=${1:-1000}
cargo build --release --locked -q -p toolchain
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
run() {
  local threads=$1 out="$tmp/t$1"
  local t0 t1
  t0=$(date +%s.%N)
  RAYON_NUM_THREADS=$threads target/release/toolchain gen-soles --quiet --n "$n" --seed 1 --out "$out"
  t1=$(date +%s.%N)
  local images
  images=$(find "$out/images" -name '*.png' | wc -l)
  python3 -c "import sys; s=$t1-$t0; print(f'{sys.argv[1]:>2} threads: {$n} scenes ({$images} images) in {s:.2f} s = {$n/s:.1f} scenes/s, {$images/s:.1f} images/s')" "$threads"
  rm -rf "$out"
}
echo "gen-soles benchmark on $(nproc) cores ($(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs))"
run "$(nproc)"
run 1
