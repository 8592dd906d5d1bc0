#!/usr/bin/env bash
# The figures of checkpoints/pose: ADD(-S) and ADD recall at 0.1 d, mean rotation and
# translation errors, by distance and by visible fraction, on the test split of a
# render-tool dataset of a seed the model never saw (--seed 1042; the training renders
# are --seed 42), and the same on the training renders' own test split beside it.
# Writes checkpoints/pose/eval.json (held-out seed; the pose network, the silhouette
# refinement and the tilt reader of checkpoints/tilt beside it, also copied to
# checkpoints/tilt/eval.json and, with the verifier of checkpoints/verify beside it,
# checkpoints/verify/eval.json), eval-no-tilt.json (the same without the reader),
# eval-no-verify.json (the same without the verifier) and
# eval-seed42-test.json (rendering the training renders, --seed 42 --n 10000, where they
# are missing), and the BOP19 CSV of the held-out predictions to
# checkpoints/pose/heldout-bop19.csv for bop_toolkit.
# usage: scripts/eval-pose.sh [CHECKPOINT] (default checkpoints/pose)
set -euo pipefail
cd "$(dirname "$0")/.."
ck=${1:-checkpoints/pose}
held=datasets/generated/tool-heldout
same=datasets/generated/tool
# shellcheck source=scripts/common.sh
source scripts/common.sh
[ -f "$held/test/000000/scene_gt.json" ] || $tc render-tool --quiet --n 5000 --seed 1042 --out "$held"
$tc eval --metric add-s --checkpoint "$ck" --data "$held" --split test --json "$ck/eval.json"
tilt=$(dirname "$ck")/tilt
if [ -f "$tilt/config.json" ]; then
  cp "$ck/eval.json" "$tilt/eval.json"
  $tc eval --metric add-s --checkpoint "$ck" --tilt none --data "$held" --split test --json "$ck/eval-no-tilt.json"
fi
verify=$(dirname "$ck")/verify
if [ -f "$verify/config.json" ]; then
  cp "$ck/eval.json" "$verify/eval.json"
  $tc eval --metric add-s --checkpoint "$ck" --verify none --data "$held" --split test --json "$ck/eval-no-verify.json"
fi
$tc predict-pose --quiet --checkpoint "$ck" --data "$held" --split test --out "$tmp/pred.json" --csv "$ck/heldout-bop19.csv"
[ -f "$same/test/000000/scene_gt.json" ] || $tc render-tool --quiet --n 10000 --seed 42 --out "$same"
$tc eval --metric add-s --checkpoint "$ck" --data "$same" --split test --json "$ck/eval-seed42-test.json"
