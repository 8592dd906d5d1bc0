#!/usr/bin/env bash
# Fine-tuning on a cell's own photos (issue 43), shown on a look the shipped network never
# saw (recipes/world-cell.toml): 40 labelled photos exported as COCO only (30 to train, 10
# to validate) and 60 held out, imported with `toolchain import coco` (the truth files
# gen-soles also writes are never read), scored by mask IoU and AP@0.975 before and after
# `train seg --recipe recipes/seg-finetune.toml`, with the minutes it took.
# usage: scripts/finetune-demo.sh [OUT_CHECKPOINT] (default runs/seg-cell)
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-runs/seg-cell}
# shellcheck source=scripts/common.sh
source scripts/common.sh
g=datasets/generated
[ -f $g/cell-train/annotations/train.json ] ||
  $tc gen-soles --quiet --n 50 --seed 7 --world recipes/world-cell.toml --out $g/cell-train
[ -f $g/cell-photos/annotations/test.json ] ||
  $tc gen-soles --quiet --n 200 --seed 8 --world recipes/world-cell.toml --out $g/cell-photos
$tc import coco --images $g/cell-train/images/train --annotations $g/cell-train/annotations/train.json \
  --out $g/cell-finetune --val-frac 0.25 --seed 1 --overwrite
$tc import coco --images $g/cell-photos/images/test --annotations $g/cell-photos/annotations/test.json \
  --out $g/cell-test --val-frac 1 --overwrite
score() { # $1 tag, $2 checkpoint
  for m in segm-iou segm-ap; do
    $tc eval --metric $m --split val --data $g/cell-test --checkpoint "$2" --json "$tmp/$1-$m.json" > /dev/null
  done
}
score before checkpoints/seg
start=$(date +%s)
$tc train seg --quiet --recipe recipes/seg-finetune.toml --data $g/cell-finetune --runs "$tmp/runs" --out "$out" --overwrite
secs=$(( $(date +%s) - start ))
score after "$out"
python3 - "$tmp" "$secs" "$out" <<'PY'
import json, sys
d, secs, out = sys.argv[1], int(sys.argv[2]), sys.argv[3]
print("| network | mask IoU | mask AP@0.975 | AP@0.99 | class accuracy | tip px median |")
print("| --- | --- | --- | --- | --- | --- |")
for tag, name in [("before", "checkpoints/seg"), ("after", out)]:
    i, a = json.load(open(f"{d}/{tag}-segm-iou.json")), json.load(open(f"{d}/{tag}-segm-ap.json"))
    b = a["by"]
    print(f"| {name} | {i['value']:.4f} | {100 * b['mask_ap_975']:.1f} | {100 * b['mask_ap_99']:.1f} | {b['class_accuracy']:.3f} | {b['tip_px_median']:.1f} |")
print(f"fine-tuning: {secs / 60:.1f} minutes ({i['n']} held-out photos)")
PY
