#!/usr/bin/env bash
# Speed of the segmentation network on this machine: inference on one 640x480 photo (the
# seg-cpu recipe's network reads it at half resolution, 320x256 once padded) and
# a training step (forward, backward, Adam) at the CPU recipe's batch, on Burn's flex
# backend with the threads rayon gives it (all cores), and the end-to-end `plan` timings
# (segment = the network, the one-sole clean-up, the edge refinement, the shadow
# band and the colour band) over generated test images.
# usage: scripts/bench-seg.sh [batch] (default 4, the seg-cpu recipe's)
set -euo pipefail
cd "$(dirname "$0")/.."
b=${1:-4}
cargo build --release --locked -q -p train --example seg_speed
# shellcheck source=scripts/common.sh
source scripts/common.sh
cargo build --release --locked -q -p plan
target/release/examples/seg_speed "$b" 256 320
target/release/toolchain gen-soles --quiet --n 100 --seed 7 --out "$tmp/d"
for img in "$tmp"/d/images/test/*.png; do
  target/release/plan --segmenter model --image "$img" --templates "$tmp/d/templates" --out "$tmp/$(basename "$img" .png).json" 2>/dev/null || true
done
python3 - "$tmp" <<'PY'
import glob, json, statistics, sys
runs = [json.load(open(f))["timings_ms"] for f in glob.glob(sys.argv[1] + "/*.json")]
for key in ["segment", "reconstruct", "match", "path", "total"]:
    v = sorted(r[key] for r in runs)
    print(f"plan {key:>12}: median {statistics.median(v):6.2f} ms, p90 {v[int(0.9 * (len(v) - 1))]:6.2f} ms")
print(f"{len(runs)} images planned with the segmentation model")
PY
