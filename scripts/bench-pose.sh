#!/usr/bin/env bash
# Speed of the pose step on this machine: one pass of the tune recipe's network (random
# weights; Burn's forward pass against the plain-Rust one, crates/train/examples/pose_speed.rs),
# then `predict-pose` with the shipped checkpoints (the network, the silhouette
# refinement, the tilt reader and the verifier beside it) over the test frames of a small
# render-tool set of the held-out seed, from one start, from four, and from the default
# six (planner::pose::MultiStart), and from six without the verifier:
# the time a frame from the BOP19 CSV's `time` column (the PNG read included), median,
# 90th percentile and the most.
# usage: scripts/bench-pose.sh [CHECKPOINT] (default checkpoints/pose)
set -euo pipefail
cd "$(dirname "$0")/.."
ck=${1:-checkpoints/pose}
cargo build --release --locked -q -p train --example pose_speed
# shellcheck source=scripts/common.sh
source scripts/common.sh
target/release/examples/pose_speed recipes/pose-cpu-tune.toml
target/release/toolchain render-tool --quiet --n 1000 --seed 1042 --out "$tmp/d"
runs=("1" "4" "6" "6 --verify none")
for i in "${!runs[@]}"; do
  # shellcheck disable=SC2086
  target/release/toolchain predict-pose --quiet --checkpoint "$ck" --data "$tmp/d" --split test --starts ${runs[$i]} \
    --out "$tmp/p$i.json" --csv "$tmp/p$i.csv"
done
python3 - "$tmp" "${runs[@]}" <<'PY'
import csv, statistics, sys
for i, s in enumerate(sys.argv[2:]):
    t = sorted(1e3 * float(r["time"]) for r in csv.DictReader(open(f"{sys.argv[1]}/p{i}.csv")))
    print(f"predict-pose --starts {s}: {len(t)} frames, mean {statistics.mean(t):6.1f} ms, "
          f"median {statistics.median(t):6.1f} ms, p90 {t[int(0.9 * (len(t) - 1))]:6.1f} ms, most {t[-1]:6.1f} ms")
PY
