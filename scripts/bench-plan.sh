#!/usr/bin/env bash
# Planner speed on one core: the template match (class choice included) and the whole
# plan (classic segmentation, reconstruction, match, burrs, paths), from the timings each
# plan.json reports, over the test images of a generated set.
# usage: scripts/bench-plan.sh [N scenes] (default 200, i.e. 20 test scenes, 60 images)
set -euo pipefail
cd "$(dirname "$0")/.."
n=${1:-200}
cargo build --release --locked -q -p toolchain -p plan
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
target/release/toolchain gen-soles --quiet --n "$n" --seed 7 --out "$tmp/d"
for img in "$tmp"/d/images/test/*.png; do
  taskset -c 0 target/release/plan --image "$img" --templates "$tmp/d/templates" --out "$tmp/$(basename "$img" .png).json" 2>/dev/null || true
done
python3 - "$tmp" <<'PY'
import glob, json, statistics, sys
runs = [json.load(open(f))["timings_ms"] for f in glob.glob(sys.argv[1] + "/*.json")]
for key in ["segment", "reconstruct", "match", "path", "total"]:
    v = sorted(r[key] for r in runs)
    print(f"{key:>12}: median {statistics.median(v):6.2f} ms, mean {statistics.mean(v):6.2f} ms, p90 {v[int(0.9 * (len(v) - 1))]:6.2f} ms")
print(f"{len(runs)} images planned on one core")
PY
