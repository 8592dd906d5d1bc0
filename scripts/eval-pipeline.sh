#!/usr/bin/env bash
# The whole pipeline against the classic one (issue 10), on the 100-scene test split
# of scripts/eval-planner.sh (gen-soles --n 1000 --seed 100: clamps and all three
# lights): burr precision / recall / pixel IoU for burrs >= 2 mm (a false detection
# lower than 2 mm not counted, as COCO leaves out detections outside an area range;
# strictly, every one) and the path error
# (Table III), with the bundled checkpoints (segmentation network, Pix2Pix: what `plan`
# uses by default) and with Otsu and no reconstruction; all images, then with and
# without clamps; and the angle of the waypoints' local frames from the true ones
# (that of R_TCP = R_burr R' from the truth, whatever R').
# usage: scripts/eval-pipeline.sh [DATASET_DIR] (default datasets/generated/eval-1000, generated there if missing)
set -euo pipefail
cd "$(dirname "$0")/.."
# shellcheck source=scripts/common.sh
source scripts/common.sh
eval_data "${1:-}"
ev() { local name=$1; shift; target/release/toolchain eval --data "$data" --json "$tmp/$name.json" "$@" > /dev/null; }
for sel in all with without; do
  c=(); [ "$sel" = all ] || c=(--clamps "$sel")
  for m in burrs path-error; do
    ev "$m-full-$sel" --metric "$m" "${c[@]}"
    ev "$m-classic-$sel" --metric "$m" --segmenter otsu --reconstruct none "${c[@]}"
  done
done
python3 - "$tmp" <<'PY'
import json, sys
d = sys.argv[1]
j = lambda n: json.load(open(f"{d}/{n}.json"))
print("burrs >= 2 mm: precision (strict: every false detection counted) / recall / pixel IoU; path error mm; waypoint frames' angle from the true ones, deg (= R_TCP's); template IoU; images planned")
for sel, label in [("all", "all test images"), ("with", "clamped scenes"), ("without", "unclamped scenes")]:
    for p, name in [("full", "learned (model, pix2pix)"), ("classic", "classic (Otsu, none)")]:
        b, e = j(f"burrs-{p}-{sel}"), j(f"path-error-{p}-{sel}")
        print(f"  {label:<17} {name:<26} {b['precision']:.3f} ({b['by']['precision_strict']:.3f}) / {b['recall']:.3f} / {b['pixel_iou']:.3f}   {e['value']:5.2f}   {e['by']['frame_error_deg']:4.2f}   {b['by']['template_iou_mean']:.4f}  (n {b['n']})")
PY
