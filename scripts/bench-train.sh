#!/usr/bin/env bash
# Training throughput of Burn's flex backend against libtorch (`--device tch`, built by
# scripts/setup-tch.sh) in one run: `toolchain train` of the shipped CPU recipes for a few
# log intervals each, the backends interleaved (flex, tch, flex, tch), the images/s of the
# last log line of each run (data loading and augmentation counted, warm-up not), and the
# ratio tch / flex.
# usage: scripts/bench-train.sh [MODEL...]   (default: pose seg; needs the recipes' datasets:
#   render-tool --n 10000 --seed 42 for pose, gen-soles --n 2000 --seed 1 for seg)
set -euo pipefail
cd "$(dirname "$0")/.."
# shellcheck source=scripts/common.sh
source scripts/common.sh
tch_bin=target/tch/release/toolchain
[ -x "$tch_bin" ] || { echo "no $tch_bin: run scripts/setup-tch.sh first" >&2; exit 1; }
export LD_LIBRARY_PATH="$PWD/target/libtorch/lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
models=("$@")
[ ${#models[@]} -gt 0 ] || models=(pose seg)
for model in "${models[@]}"; do
  case $model in
    pose) recipe=recipes/pose-cpu.toml steps=75 ;;
    seg) recipe=recipes/seg-cpu.toml steps=40 ;;
    *) echo "bench-train.sh: no benchmark for '$model' (pose, seg)" >&2; exit 1 ;;
  esac
  for round in 1 2; do
    for backend in flex tch; do
      bin=$tc; [ "$backend" = tch ] && bin=$tch_bin
      run=$tmp/$model-$backend-$round
      "$bin" train "$model" --recipe "$recipe" --device "$backend" --stop-after "$steps" \
        --runs "$run/runs" --out "$run/out" --quiet > /dev/null
      tail -n 1 "$run/runs/$model/log.jsonl" > "$tmp/$model-$backend-$round.json"
    done
  done
done
python3 - "$tmp" "${models[@]}" <<'PY'
import json, statistics, sys
d, models = sys.argv[1], sys.argv[2:]
for m in models:
    rate = {b: [json.load(open(f"{d}/{m}-{b}-{r}.json"))["images_per_s"] for r in (1, 2)] for b in ("flex", "tch")}
    f, t = statistics.mean(rate["flex"]), statistics.mean(rate["tch"])
    print(f"train {m}: flex {f:6.2f} images/s ({rate['flex'][0]:.2f}, {rate['flex'][1]:.2f}), "
          f"tch {t:6.2f} images/s ({rate['tch'][0]:.2f}, {rate['tch'][1]:.2f}); tch / flex = {t / f:.2f}")
PY
