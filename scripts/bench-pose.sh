#!/usr/bin/env bash
# Speed of the pose step on this machine: one pass of the tune recipe's network (random
# weights; Burn's forward pass against the plain-Rust one, crates/train/examples/pose_speed.rs),
# then `predict-pose` with the shipped checkpoints (the network, the silhouette
# refinement, the tilt reader beside it) over the test frames of a small render-tool set
# of the held-out seed, from one start and from the default four (planner::pose::MultiStart):
# the time a frame from the BOP19 CSV's `time` column (the PNG read included), median,
# 90th percentile and the most.
# usage: scripts/bench-pose.sh [CHECKPOINT] (default checkpoints/pose)
set -euo pipefail
cd "$(dirname "$0")/.."
ck=${1:-checkpoints/pose}
cargo build --release --locked -q -p train --example pose_speed
cargo build --release --locked -q -p toolchain
target/release/examples/pose_speed recipes/pose-cpu-tune.toml
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
target/release/toolchain render-tool --quiet --n 1000 --seed 1042 --out "$tmp/d"
for s in 1 4; do
  target/release/toolchain predict-pose --quiet --checkpoint "$ck" --data "$tmp/d" --split test --starts "$s" \
    --out "$tmp/p$s.json" --csv "$tmp/p$s.csv"
done
python3 - "$tmp" <<'PY'
import csv, statistics, sys
for s in (1, 4):
    t = sorted(1e3 * float(r["time"]) for r in csv.DictReader(open(f"{sys.argv[1]}/p{s}.csv")))
    print(f"predict-pose --starts {s}: {len(t)} frames, mean {statistics.mean(t):6.1f} ms, "
          f"median {statistics.median(t):6.1f} ms, p90 {t[int(0.9 * (len(t) - 1))]:6.1f} ms, most {t[-1]:6.1f} ms")
PY
