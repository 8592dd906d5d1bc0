#!/usr/bin/env bash
# The cross-world matrix (issue 42): the learned pipeline (plan's default stages and the
# shipped checkpoints) and the classic one (Otsu, the same edge refinement and bands,
# closing for the clamps; no network) on the 300 test photos of gen-soles --n 1000
# --seed 100 in each world: today's (default), the randomised one, and the held-out one
# nobody tunes on. The same scenes and truth in all three; only the photos differ.
# Prints segm-iou per light, mask AP@0.975/0.99 and the network's class accuracy
# (segm-ap), the planned class's accuracy, burr recall and precision (>= 2 mm, eval
# --metric burrs' top-level figures), the path error (mm) and the photos plan refuses.
# usage: scripts/eval-worlds.sh [SEG_CHECKPOINT] [JSON_OUT]
#   SEG_CHECKPOINT: the segmentation network to score (default: checkpoints/seg)
set -euo pipefail
cd "$(dirname "$0")/.."
seg=${1:-checkpoints/seg}
json_out=${2:-}
# shellcheck source=scripts/common.sh
source scripts/common.sh
worlds_data
for world in default random heldout; do
  data=datasets/generated/eval-1000-$world
  for p in learned classic; do
    if [ "$p" = learned ]; then args=(--checkpoint "$seg"); else args=(--segmenter otsu --reconstruct closing); fi
    for m in segm-iou burrs path-error; do
      $tc eval --metric "$m" --data "$data" --json "$tmp/$world-$p-$m.json" "${args[@]}" > /dev/null
    done
  done
  $tc eval --metric segm-ap --data "$data" --json "$tmp/$world-learned-segm-ap.json" --checkpoint "$seg" > /dev/null
done
python3 - "$tmp" "$seg" "$json_out" <<'PY'
import json, sys
d, seg, json_out = sys.argv[1:4]
j = lambda n: json.load(open(f"{d}/{n}.json"))
rows, table = [], {}
print(f"seg network: {seg}; 300 photos a world (gen-soles --n 1000 --seed 100, test split)")
print("| world | pipeline | segm-iou standard / brighter / darker | mask AP@0.975 / @0.99 | class (network / planned) | burr recall / precision | path error mm | refused |")
print("| --- | --- | --- | --- | --- | --- | --- | --- |")
for world in ["default", "random", "heldout"]:
    for p in ["learned", "classic"]:
        iou, b, e = j(f"{world}-{p}-segm-iou"), j(f"{world}-{p}-burrs"), j(f"{world}-{p}-path-error")
        by = iou["by"]
        r = {"segm_iou": {k: by[k]["iou"] if isinstance(by[k], dict) else by[k] for k in ["standard", "brighter", "darker"]},
             "recall": b["recall"], "precision": b["precision"], "class_planned": b["by"]["class_accuracy"],
             "refused": b["by"]["failed_images"], "path_error_mm": e["value"], "n": b["n"]}
        ap = "-"
        net_class = "-"
        if p == "learned":
            a = j(f"{world}-learned-segm-ap")
            r["mask_ap"] = [a["by"]["mask_ap_975"], a["by"]["mask_ap_99"]]
            r["class_network"] = a["by"]["class_accuracy"]
            ap = f"{100 * r['mask_ap'][0]:.1f} / {100 * r['mask_ap'][1]:.1f}"
            net_class = f"{r['class_network']:.3f}"
        s = r["segm_iou"]
        print(f"| {world} | {p} | {s['standard']:.4f} / {s['brighter']:.4f} / {s['darker']:.4f} | {ap} | {net_class} / {r['class_planned']:.3f} | {r['recall']:.3f} / {r['precision']:.3f} | {r['path_error_mm']:.2f} | {r['refused']} of {r['n']} |")
        table[f"{world}/{p}"] = r
if json_out:
    json.dump({"seg": seg, "worlds": table}, open(json_out, "w"), indent=1)
PY
