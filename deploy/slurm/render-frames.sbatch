#!/usr/bin/env bash
# Array task K renders frames K*LLS_FRAMES_PER_TASK .. (K+1)*LLS_FRAMES_PER_TASK
# (the last one up to LLS_FRAMES) of the walkthrough LLS_PATH from the merged
# cache, after the merge (--dependency=afterok); frames are byte-reproducible,
# so each task writes the sha256 of its EXRs.
#SBATCH --job-name=lls-render
#SBATCH --cpus-per-task=1
#SBATCH --output=%x-%A_%a.out
set -euo pipefail
: "${LLS_BIN:?}" "${LLS_WORK:?}" "${LLS_PATH:?}" "${LLS_FRAMES:?}" "${LLS_FRAMES_PER_TASK:?}"
k=${SLURM_ARRAY_TASK_ID:?not an array task}
a=$((k * LLS_FRAMES_PER_TASK))
b=$((a + LLS_FRAMES_PER_TASK))
if [ "$b" -gt "$LLS_FRAMES" ]; then b=$LLS_FRAMES; fi
# shellcheck disable=SC2086 # LLS_RENDER_FLAGS is a list of flags
"$LLS_BIN/render" "$LLS_WORK/cache.llsc" --path "$LLS_PATH" --out-dir "$LLS_WORK/frames" \
  --frames "$a..$b" ${LLS_RENDER_FLAGS:-}
(cd "$LLS_WORK/frames" && for f in $(seq "$a" $((b - 1))); do
  sha256sum "$(printf 'frame_%04d.exr' "$f")"
done) > "$LLS_WORK/frames/sha256_$(printf '%04d_%04d' "$a" "$b").txt"
