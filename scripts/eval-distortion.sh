#!/usr/bin/env bash
# Lens distortion end to end (issue 43): the test split of `gen-soles --n 100 --seed 100`
# (30 photos) drawn through the sample camera with and without barrel distortion (k1 -0.3,
# k2 0.1), planned by the learned and the classic pipeline, and the distorted photos
# planned as if the lens were ideal (what skipping the undistortion costs): mask IoU,
# burr recall / precision (>= 2 mm), path error and refusals.
# usage: scripts/eval-distortion.sh
set -euo pipefail
cd "$(dirname "$0")/.."
# shellcheck source=scripts/common.sh
source scripts/common.sh
python3 - datasets/samples/sole/camera.json "$tmp/distorted.json" <<'PY'
import json, sys
c = json.load(open(sys.argv[1])); c["dist"] = [-0.3, 0.1, 0.0, 0.0, 0.0]
json.dump(c, open(sys.argv[2], "w"), indent=2)
PY
$tc gen-soles --quiet --n 100 --seed 100 --out "$tmp/ideal"
$tc gen-soles --quiet --n 100 --seed 100 --camera "$tmp/distorted.json" --out "$tmp/distorted"
# The distorted photos with the ideal camera.json: everything else the same files.
mkdir "$tmp/as-ideal"
for f in annotations images masks templates truth dataset.json; do ln -s "$tmp/distorted/$f" "$tmp/as-ideal/$f"; done
cp datasets/samples/sole/camera.json "$tmp/as-ideal/camera.json"
echo "| photos | camera the planner is given | pipeline | mask IoU | burr recall / precision | path error mm | refused |"
echo "| --- | --- | --- | --- | --- | --- | --- |"
for row in "ideal|ideal|learned|" "ideal|ideal|classic|--segmenter otsu --reconstruct closing" \
           "distorted|distorted|learned|" "distorted|distorted|classic|--segmenter otsu --reconstruct closing" \
           "as-ideal|ideal (distortion ignored)|learned|"; do
  IFS='|' read -r set given name args <<< "$row"
  for m in segm-iou burrs path-error; do
    # shellcheck disable=SC2086
    $tc eval --metric $m --data "$tmp/$set" $args --json "$tmp/$set-$name-$m.json" > /dev/null
  done
  python3 - "$tmp/$set-$name" "$set" "$given" "$name" <<'PY'
import json, sys
t, photos, given, name = sys.argv[1:5]
i, b, p = (json.load(open(f"{t}-{m}.json")) for m in ("segm-iou", "burrs", "path-error"))
photos = "distorted" if photos == "as-ideal" else photos
print(f"| {photos} | {given} | {name} | {i['value']:.4f} | {b['recall']:.3f} / {b['precision']:.3f} | {p['value']:.2f} | {b['by']['failed_images']} of {b['n']} |")
PY
done
