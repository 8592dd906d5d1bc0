#!/usr/bin/env bash
# Scenes per second of `toolchain gen-soles`, PNG encoding and all file writes included:
# the default world on all cores and on one, then the randomised and held-out worlds on
# all cores with their ratio to the default world's rate in the same run.
# usage: scripts/bench-gen-soles.sh [N] (default 1000 scenes)
set -euo pipefail
cd "$(dirname "$0")/.."
n=${1:-1000}
# shellcheck source=scripts/common.sh
source scripts/common.sh
run() {
  local threads=$1 world=$2 out="$tmp/t$1-$2"
  local t0 t1
  t0=$(date +%s.%N)
  RAYON_NUM_THREADS=$threads target/release/toolchain gen-soles --quiet --n "$n" --seed 1 --out "$out" --world "recipes/world-$world.toml"
  t1=$(date +%s.%N)
  local images
  images=$(find "$out/images" -name '*.png' | wc -l)
  python3 -c "import sys; s=$t1-$t0; print(f'{sys.argv[1]:>8} {sys.argv[2]:>2} threads: {$n} scenes ({$images} images) in {s:.2f} s = {$n/s:.1f} scenes/s, {$images/s:.1f} images/s')" "$world" "$threads"
  python3 -c "print($n / ($t1 - $t0))" > "$tmp/rate-$threads-$world"
  rm -rf "$out"
}
echo "gen-soles benchmark on $(nproc) cores ($(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs))"
run "$(nproc)" default
run 1 default
for w in random heldout; do
  run "$(nproc)" "$w"
  python3 -c "print(f'         {\"$w\"} against default on all cores: {float(open(\"$tmp/rate-$(nproc)-$w\").read()) / float(open(\"$tmp/rate-$(nproc)-default\").read()):.2f}x')"
done
