#!/usr/bin/env bash
# The figures of checkpoints/pix2pix on the clamped scenes of a gen-soles test split of a
# seed no model saw (100 scenes, 300 images, 153 of them clamped), after the bundled
# segmentation network (real clamp occlusions after segmentation, as the paper tested):
# - recon-ap for --reconstruct pix2pix (checkpoints/pix2pix/eval.json), closing and none
#   (eval-recon-closing.json, eval-recon-none.json beside it);
# - downstream: burrs and path-error of the whole planner on clamped and on unclamped
#   scenes, with each reconstruction (eval-downstream.json);
# - the reconstruction's time per mask (median over the clamped test masks).
# usage: scripts/eval-pix2pix.sh [CHECKPOINT] (default checkpoints/pix2pix)
set -euo pipefail
cd "$(dirname "$0")/.."
ck=${1:-checkpoints/pix2pix}
# (two commands: with --example, cargo builds the example alone)
# shellcheck source=scripts/common.sh
source scripts/common.sh
cargo build --release --locked -q -p planner --example recon_speed
eval_data
$tc eval --metric recon-ap --data "$data" --reconstruct pix2pix --checkpoint "$ck" --json "$ck/eval.json"
for r in closing none; do
  echo "--reconstruct $r"
  $tc eval --metric recon-ap --data "$data" --reconstruct "$r" --json "$ck/eval-recon-$r.json"
done
for r in pix2pix closing none; do
  for c in with without; do
    for m in burrs path-error; do
      $tc eval --metric "$m" --data "$data" --clamps "$c" --reconstruct "$r" --checkpoints "$(dirname "$ck")" \
        --json "$tmp/$m-$c-$r.json" > /dev/null
    done
    echo "$r, clamps $c: burr recall $(jq .recall "$tmp/burrs-$c-$r.json"), precision $(jq .precision "$tmp/burrs-$c-$r.json"), path error $(jq .value "$tmp/path-error-$c-$r.json") mm"
  done
done
jq -n --slurpfile x <(for f in "$tmp"/*.json; do jq -c --arg f "$(basename "$f" .json)" '{($f): {value, n, precision, recall}}' "$f"; done) \
  '$x | add' > "$ck/eval-downstream.json"
target/release/examples/recon_speed "$ck" "$data" 50
