#!/usr/bin/env bash
# The figures of checkpoints/pose-base (the first training stage of checkpoints/pose): the
# network and the silhouette refinement from one start, without the tilt reader and the
# verifier (which were trained after it), on the held-out seed 1042's test split
# (eval.json, heldout-bop19.csv) and on the training renders' own test split
# (eval-seed42-test.json), as scripts/eval-pose.sh renders them.
# usage: scripts/eval-pose-base.sh
set -euo pipefail
cd "$(dirname "$0")/.."
ck=checkpoints/pose-base
held=datasets/generated/tool-heldout
same=datasets/generated/tool
# shellcheck source=scripts/common.sh
source scripts/common.sh
[ -f "$held/test/000000/scene_gt.json" ] || $tc render-tool --quiet --n 5000 --seed 1042 --out "$held"
chain=(--checkpoint "$ck" --tilt none --verify none --starts 1)
$tc eval --metric add-s "${chain[@]}" --data "$held" --split test --json "$ck/eval.json"
$tc predict-pose --quiet "${chain[@]}" --data "$held" --split test --out "$tmp/pred.json" --csv "$ck/heldout-bop19.csv"
[ -f "$same/test/000000/scene_gt.json" ] || $tc render-tool --quiet --n 10000 --seed 42 --out "$same"
$tc eval --metric add-s "${chain[@]}" --data "$same" --split test --json "$ck/eval-seed42-test.json"
