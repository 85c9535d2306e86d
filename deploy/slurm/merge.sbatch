#!/usr/bin/env bash
# The merge of a sharded bake, after every shard (--dependency=afterok).
# Writes $LLS_WORK/cache.llsc and its sha256 beside it.
#SBATCH --job-name=lls-merge
#SBATCH --cpus-per-task=1
#SBATCH --output=%x-%j.out
set -euo pipefail
: "${LLS_BIN:?}" "${LLS_WORK:?}"
"$LLS_BIN/bake" merge "$LLS_WORK"/parts/part-*.part -o "$LLS_WORK/cache.llsc" \
  --stats "$LLS_WORK/merge.json"
(cd "$LLS_WORK" && sha256sum cache.llsc > cache.llsc.sha256)
cat "$LLS_WORK/cache.llsc.sha256"
