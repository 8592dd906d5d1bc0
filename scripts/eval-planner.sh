#!/usr/bin/env bash
# The planner's figures on a 100-scene test split (gen-soles --n 1000 --seed 100):
# Table II segmentation IoU for the classic segmenters, burr precision/recall and the
# path error (Table III), with Otsu masks and with the true masks (a perfect segmenter).
# usage: scripts/eval-planner.sh [DATASET_DIR] (default datasets/generated/eval-1000, generated there if missing)
set -euo pipefail
cd "$(dirname "$0")/.."
# shellcheck source=scripts/common.sh
source scripts/common.sh
eval_data "${1:-}"
# The classic pipeline of issue 4 (Otsu, closing), whatever checkpoints are bundled.
ev() { local name=$1; shift; target/release/toolchain eval --data "$data" --json "$tmp/$name.json" --reconstruct closing "$@" > /dev/null; }
for s in simple otsu adaptive; do ev "segm-$s" --metric segm-iou --segmenter "$s"; done
ev burrs-otsu-clean --metric burrs --clamps without --lighting standard --segmenter otsu
ev path-otsu-clean --metric path-error --clamps without --lighting standard --segmenter otsu
ev burrs-truth-clean --metric burrs --clamps without --lighting standard --segmenter truth
ev path-truth-clean --metric path-error --clamps without --lighting standard --segmenter truth
ev burrs-otsu-clamped --metric burrs --clamps with --lighting standard --segmenter otsu
ev path-otsu-clamped --metric path-error --clamps with --lighting standard --segmenter otsu
ev burrs-truth-clamped --metric burrs --clamps with --lighting standard --segmenter truth
ev burrs-otsu-all --metric burrs --segmenter otsu
ev path-otsu-all --metric path-error --segmenter otsu
python3 - "$tmp" <<'PY'
import json, sys
d = sys.argv[1]
j = lambda n: json.load(open(f"{d}/{n}.json"))
print("segmentation IoU (Table II)      standard brighter darker")
for s in ["simple", "otsu", "adaptive"]:
    b = j(f"segm-{s}")["by"]
    print(f"  {s:<30} {b['standard']:.4f}   {b['brighter']:.4f}   {b['darker']:.4f}")
print("burrs >= 2 mm (precision (strict) / recall / pixel IoU), path error mm, template IoU")
for name, label in [("otsu-clean", "Otsu, no clamps, standard"), ("truth-clean", "true masks, no clamps, standard"),
                    ("otsu-clamped", "Otsu, clamps, standard"), ("truth-clamped", "true masks, clamps, standard"), ("otsu-all", "Otsu, all test images")]:
    b = j(f"burrs-{name}")
    try:
        p = f"{j('path-' + name)['value']:.2f}"
    except FileNotFoundError:
        p = "-"
    print(f"  {label:<34} {b['precision']:.3f} ({b['by']['precision_strict']:.3f}) / {b['recall']:.3f} / {b['pixel_iou']:.3f}   {p:>5}   {b['by']['template_iou_mean']:.4f}  (n {b['n']})")
PY
