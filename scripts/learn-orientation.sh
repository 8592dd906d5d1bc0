#!/usr/bin/env bash
# checkpoints/orientation.json: R' learned (Sec. V-2, eq. 6 and Markley's mean) from the
# bundled pose model's poses of the demonstrations of `gen-demos --seed 42` (3 videos x
# 116 frames), and checkpoints/orientation.eval.json, its angle to the demonstrator's
# true R'. Beside them, the same learned from the true per-frame poses
# (orientation.truth.json and orientation.truth.eval.json): the vision module's and the
# averaging's share of the error, without the pose model's.
# usage: scripts/learn-orientation.sh [POSE_CHECKPOINT] (default checkpoints/pose)
set -euo pipefail
cd "$(dirname "$0")/.."
ck=${1:-checkpoints/pose}
demos=datasets/generated/demos
# shellcheck source=scripts/common.sh
source scripts/common.sh
[ -f "$demos/demos.json" ] || $tc gen-demos --quiet --seed 42 --out "$demos"
$tc learn-orientation --demos "$demos" --pose "$ck" --out checkpoints/orientation.json
$tc eval --metric orientation --demos "$demos" --orientation checkpoints/orientation.json \
  --json checkpoints/orientation.eval.json
$tc learn-orientation --demos "$demos" --poses truth --out checkpoints/orientation.truth.json
$tc eval --metric orientation --demos "$demos" --orientation checkpoints/orientation.truth.json \
  --json checkpoints/orientation.truth.eval.json
