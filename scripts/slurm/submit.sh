#!/usr/bin/env bash
# Writes a dataset on a Slurm cluster: N array tasks of scripts/slurm/shard.sbatch, then
# (gen-soles, gen-occlusions) `toolchain merge-shards` once all succeeded.
# usage: scripts/slurm/submit.sh N COMMAND --out DIR ARGS..
#   scripts/slurm/submit.sh 16 gen-soles --out datasets/generated/big --n 100000 --seed 1
set -euo pipefail
cd "$(dirname "$0")/../.."
n=${1:?usage: $0 N COMMAND --out DIR ARGS..}
shift
cmd=${1:?usage: $0 N COMMAND --out DIR ARGS..}
out=
prev=
for a in "$@"; do
  [ "$prev" = "--out" ] && out=$a
  prev=$a
done
[ -n "$out" ] || { echo "error: $cmd needs --out DIR" >&2; exit 2; }
mkdir -p logs
tc=${TOOLCHAIN:-target/release/toolchain}
jid=$(sbatch --parsable --array=0-$((n - 1)) scripts/slurm/shard.sbatch "$@")
echo "submitted $n shards of $cmd to $out: job $jid"
case $cmd in
  gen-soles | gen-occlusions)
    mid=$(sbatch --parsable --dependency=afterok:"$jid" --job-name=sole-merge --output=logs/%x-%j.out \
      --wrap "$tc merge-shards $out")
    echo "merge-shards $out after it: job $mid" ;;
esac
