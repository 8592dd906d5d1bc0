#!/usr/bin/env bash
# Planner speed per stage, from the timings each plan.json reports, over the test images
# of a generated set: the classic pipeline (Otsu, closing) and the default one (the
# bundled segmentation network and Pix2Pix where checkpoints/ has them), one `plan
# --image` process a photo on one core; the default one so on both cores; and `plan
# --images` on both cores, the models loaded once and two photos in flight (what a cell
# planning a stream of photos sees: the wall time per photo, and each photo's own
# timings). A photo's first inference in a process costs more than the next (the
# weights and buffers are touched for the first time), which the single-photo runs pay
# every time. The match includes the choice of class among the bundled templates.
# usage: scripts/bench-plan.sh [N scenes] (default 500, i.e. 50 test scenes, 150 images)
set -euo pipefail
cd "$(dirname "$0")/.."
n=${1:-500}
# shellcheck source=scripts/common.sh
source scripts/common.sh
cargo build --release --locked -q -p plan
target/release/toolchain gen-soles --quiet --n "$n" --seed 7 --out "$tmp/d"
run() {
  local name=$1 cores=$2; shift 2
  mkdir -p "$tmp/$name"
  for img in "$tmp"/d/images/test/*.png; do
    taskset -c "$cores" target/release/plan "$@" --image "$img" --templates "$tmp/d/templates" --out "$tmp/$name/$(basename "$img" .png).json" 2>/dev/null || true
  done
}
run classic 0 --segmenter otsu --reconstruct closing
run default 0
run default-2 0,1
mkdir -p "$tmp/batch"
target/release/plan --images "$tmp/d/images/test" --templates "$tmp/d/templates" --out "$tmp/batch" 2>&1 | tail -1
python3 - "$tmp" <<'PY'
import glob, json, statistics, sys
for name, how in [("classic", "one process a photo, one core"), ("default", "one process a photo, one core"),
                  ("default-2", "one process a photo, two cores"), ("batch", "plan --images, two cores")]:
    runs = [json.load(open(f))["timings_ms"] for f in glob.glob(f"{sys.argv[1]}/{name}/*.json")]
    print(f"{name}: {len(runs)} images, {how}")
    for key in ["segment", "reconstruct", "match", "path", "total"]:
        v = sorted(r[key] for r in runs)
        print(f"  {key:>12}: median {statistics.median(v):6.2f} ms, mean {statistics.mean(v):6.2f} ms, p90 {v[int(0.9 * (len(v) - 1))]:6.2f} ms")
PY
