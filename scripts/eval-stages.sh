#!/usr/bin/env bash
# Does each refinement stage earn its place (issue 42)? For plan's default pipeline and
# with one stage left out at a time (the edge refinement, the shadow band's trim, the
# colour band's), segm-iou, burr recall / precision (>= 2 mm) and refusals on the
# randomised world's val split (the tuning split: where a stage is chosen) and on the
# test splits of the default and held-out worlds (reported, never chosen on).
# usage: scripts/eval-stages.sh [SEG_CHECKPOINT]
set -euo pipefail
cd "$(dirname "$0")/.."
seg=${1:-checkpoints/seg}
# shellcheck source=scripts/common.sh
source scripts/common.sh
worlds_data
sets=("random val" "default test" "heldout test")
stages=("default|" "no edge refinement|--edges none" "no shadow band|--shadow-band keep" "no colour band|--colour-band keep")
for s in "${sets[@]}"; do
  read -r world split <<< "$s"
  for st in "${stages[@]}"; do
    name=${st%%|*}; args=${st#*|}
    tag="$world-$split-${name// /_}"
    for m in segm-iou burrs; do
      # shellcheck disable=SC2086
      $tc eval --metric "$m" --split "$split" --data "datasets/generated/eval-1000-$world" --checkpoint "$seg" $args --json "$tmp/$tag-$m.json" > /dev/null
    done
  done
done
python3 - "$tmp" "$seg" <<'PY'
import json, sys
d, seg = sys.argv[1:3]
print(f"seg network: {seg}")
print("| split | stages | segm-iou | burr recall / precision | refused |")
print("| --- | --- | --- | --- | --- |")
for world, split in [("random", "val"), ("default", "test"), ("heldout", "test")]:
    for name in ["default", "no edge refinement", "no shadow band", "no colour band"]:
        t = f"{d}/{world}-{split}-{name.replace(' ', '_')}"
        i, b = json.load(open(f"{t}-segm-iou.json")), json.load(open(f"{t}-burrs.json"))
        print(f"| {world} {split} | {name} | {i['value']:.4f} | {b['recall']:.3f} / {b['precision']:.3f} | {b['by']['failed_images']} of {b['n']} |")
PY
