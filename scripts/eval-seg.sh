#!/usr/bin/env bash
# The figures of checkpoints/seg: Table II (segm-iou per lighting) for the model and the
# classic segmenters, and Table I (segm-ap, checked by pycocotools), on a gen-soles test
# split of a seed the model never saw (100 scenes, 300 images). Writes
# checkpoints/seg/eval.json (segm-iou of the model) and checkpoints/seg/eval-segm-ap.json.
# usage: scripts/eval-seg.sh [CHECKPOINT] (default checkpoints/seg)
set -euo pipefail
cd "$(dirname "$0")/.."
ck=${1:-checkpoints/seg}
# shellcheck source=scripts/common.sh
source scripts/common.sh
eval_data
$tc eval --metric segm-iou --segmenter model --checkpoint "$ck" --data "$data" --json "$ck/eval.json"
for s in otsu adaptive simple; do
  echo "--segmenter $s"
  $tc eval --metric segm-iou --segmenter "$s" --data "$data"
done
$tc eval --metric segm-ap --checkpoint "$ck" --data "$data" --predictions-out "$tmp/pred.json" --json "$ck/eval-segm-ap.json"
py=target/pyenv/bin/python
[ -x "$py" ] || py=python3
$py scripts/check_segm_ap.py "$data" test "$tmp/pred.json" "$ck/eval-segm-ap.json"
