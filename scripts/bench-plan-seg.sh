#!/usr/bin/env bash
# plan's time a photo with two segmentation checkpoints, interleaved in one run: one
# `plan --image` process a photo on 2 cores, loading counted (the process's wall time),
# the other shipped models the same. Prints median and p90 of each and their ratio.
# usage: scripts/bench-plan-seg.sh OLD_SEG NEW_SEG [N scenes] (default 300: 90 test photos)
set -euo pipefail
cd "$(dirname "$0")/.."
old=$1 new=$2 n=${3:-300}
# shellcheck source=scripts/common.sh
source scripts/common.sh
cargo build --release --locked -q -p plan
target/release/toolchain gen-soles --quiet --n "$n" --seed 7 --out "$tmp/d"
for k in old new; do
  mkdir -p "$tmp/ck-$k"
  for f in checkpoints/*; do [ "$(basename "$f")" = seg ] || ln -s "$PWD/$f" "$tmp/ck-$k/"; done
done
ln -s "$(realpath "$old")" "$tmp/ck-old/seg"
ln -s "$(realpath "$new")" "$tmp/ck-new/seg"
for img in "$tmp"/d/images/test/*.png; do
  for k in old new; do
    s=$(date +%s%N)
    target/release/plan --checkpoints "$tmp/ck-$k" --image "$img" --templates "$tmp/d/templates" -q > /dev/null 2>&1 || true
    echo "$k $(( ($(date +%s%N) - s) / 1000 ))" >> "$tmp/times"
  done
done
python3 - "$tmp/times" "$old" "$new" <<'PY'
import statistics, sys
t = {"old": [], "new": []}
for line in open(sys.argv[1]):
    k, us = line.split()
    t[k].append(int(us) / 1000)
q = lambda v: (statistics.median(v), sorted(v)[int(0.9 * (len(v) - 1))])
(mo, po), (mn, pn) = q(t["old"]), q(t["new"])
print(f"plan --image, loading counted, {len(t['old'])} photos each, interleaved")
print(f"old {sys.argv[2]}: median {mo:.1f} ms, p90 {po:.1f} ms")
print(f"new {sys.argv[3]}: median {mn:.1f} ms, p90 {pn:.1f} ms  (ratio new/old: median {mn / mo:.2f}, p90 {pn / po:.2f})")
PY
