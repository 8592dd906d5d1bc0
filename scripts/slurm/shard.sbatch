#!/usr/bin/env bash
#SBATCH --job-name=sole-shard
#SBATCH --cpus-per-task=4
#SBATCH --mem=8G
#SBATCH --time=02:00:00
#SBATCH --output=logs/%x-%A_%a.out
# One shard of a dataset as one task of a Slurm job array: the task's index among the
# array's tasks becomes `--shard I/N`. Run from the repository's root (the binary is
# target/release/toolchain unless $TOOLCHAIN names another):
#   sbatch --array=0-15 scripts/slurm/shard.sbatch gen-soles --out datasets/generated/big --n 100000 --seed 1
# then `toolchain merge-shards DIR` once every task is done (scripts/slurm/submit.sh
# chains both). gen-soles, gen-occlusions and render-tool take --shard alike.
set -euo pipefail
tc=${TOOLCHAIN:-target/release/toolchain}
: "${SLURM_ARRAY_TASK_ID:?run as a job array: sbatch --array=0-(N-1) $0 COMMAND ARGS..}"
: "${SLURM_ARRAY_TASK_COUNT:?run as a job array: sbatch --array=0-(N-1) $0 COMMAND ARGS..}"
i=$((SLURM_ARRAY_TASK_ID - ${SLURM_ARRAY_TASK_MIN:-0}))
exec "$tc" "$@" --shard "$i/$SLURM_ARRAY_TASK_COUNT"
