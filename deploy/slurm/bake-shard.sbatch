#!/usr/bin/env bash
# One shard of a sharded bake: array task I of N runs `bake --shard I/N`.
# Submitted by deploy/slurm/submit.sh as `sbatch --array=0-(N-1)`; reads
# LLS_BIN, LLS_SCENE, LLS_WORK and LLS_BAKE_FLAGS from the environment
# (sbatch exports the submitter's environment by default).
#SBATCH --job-name=lls-bake
#SBATCH --cpus-per-task=1
#SBATCH --output=%x-%A_%a.out
set -euo pipefail
: "${LLS_BIN:?}" "${LLS_SCENE:?}" "${LLS_WORK:?}"
i=${SLURM_ARRAY_TASK_ID:?not an array task}
n=${SLURM_ARRAY_TASK_COUNT:?not an array task}
# -j defaults to the CPUs Slurm allotted (the task's affinity).
# shellcheck disable=SC2086 # LLS_BAKE_FLAGS is a list of flags
"$LLS_BIN/bake" "$LLS_SCENE" -o "$LLS_WORK/parts/part-$i.part" --shard "$i/$n" \
  --stats "$LLS_WORK/parts/part-$i.json" ${LLS_BAKE_FLAGS:-}
sha256sum "$LLS_WORK/parts/part-$i.part"
