#!/usr/bin/env bash
# Planner speed on one core, per stage, from the timings each plan.json reports, over
# the test images of a generated set: the classic pipeline (Otsu, closing) and the
# default one (the bundled segmentation network and Pix2Pix where checkpoints/ has
# them). The match includes the choice of class among the bundled templates.
# usage: scripts/bench-plan.sh [N scenes] (default 500, i.e. 50 test scenes, 150 images)
set -euo pipefail
cd "$(dirname "$0")/.."
n=${1:-500}
cargo build --release --locked -q -p toolchain -p plan
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
target/release/toolchain gen-soles --quiet --n "$n" --seed 7 --out "$tmp/d"
run() {
  local name=$1; shift
  mkdir -p "$tmp/$name"
  for img in "$tmp"/d/images/test/*.png; do
    taskset -c 0 target/release/plan "$@" --image "$img" --templates "$tmp/d/templates" --out "$tmp/$name/$(basename "$img" .png).json" 2>/dev/null || true
  done
}
run classic --segmenter otsu --reconstruct closing
run default
python3 - "$tmp" <<'PY'
import glob, json, statistics, sys
for name in ["classic", "default"]:
    runs = [json.load(open(f))["timings_ms"] for f in glob.glob(f"{sys.argv[1]}/{name}/*.json")]
    print(f"{name}: {len(runs)} images planned on one core")
    for key in ["segment", "reconstruct", "match", "path", "total"]:
        v = sorted(r[key] for r in runs)
        print(f"  {key:>12}: median {statistics.median(v):6.2f} ms, mean {statistics.mean(v):6.2f} ms, p90 {v[int(0.9 * (len(v) - 1))]:6.2f} ms")
PY
