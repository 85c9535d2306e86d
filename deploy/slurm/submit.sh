#!/usr/bin/env bash
# Submits a sharded bake and its walkthrough to Slurm: an array of N shards,
# the merge after all of them, then an array over frame ranges after the
# merge. Prints the three job ids.
#
#   deploy/slurm/submit.sh --bin target/release --scene S.obj --path P.json \
#       --work DIR [--shards N] [--frames-per-task F] [--bake-flags "..."] \
#       [--render-flags "..."] [--sbatch-flags "..."]
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
shards=4 per_task=4 bake_flags="" render_flags="" sbatch_flags=""
bin="" scene="" path="" work=""
while [ $# -gt 0 ]; do
  case "$1" in
    --bin) bin=$2 ;;
    --scene) scene=$2 ;;
    --path) path=$2 ;;
    --work) work=$2 ;;
    --shards) shards=$2 ;;
    --frames-per-task) per_task=$2 ;;
    --bake-flags) bake_flags=$2 ;;
    --render-flags) render_flags=$2 ;;
    --sbatch-flags) sbatch_flags=$2 ;;
    *) echo "submit.sh: unknown argument $1" >&2; exit 2 ;;
  esac
  shift 2
done
for v in bin scene path work; do
  [ -n "${!v}" ] || { echo "submit.sh: --$v is required" >&2; exit 2; }
done
abs() { (cd "$(dirname "$1")" && printf '%s/%s\n' "$(pwd)" "$(basename "$1")"); }
mkdir -p "$work/parts" "$work/frames" "$work/logs"
export LLS_BIN LLS_SCENE LLS_PATH LLS_WORK LLS_BAKE_FLAGS LLS_RENDER_FLAGS LLS_FRAMES LLS_FRAMES_PER_TASK
LLS_BIN=$(cd "$bin" && pwd)
LLS_SCENE=$(abs "$scene")
LLS_PATH=$(abs "$path")
LLS_WORK=$(cd "$work" && pwd)
LLS_BAKE_FLAGS=$bake_flags
LLS_RENDER_FLAGS=$render_flags
LLS_FRAMES_PER_TASK=$per_task
# The walkthrough's frame count (its "frames" key).
LLS_FRAMES=$(python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["frames"])' "$LLS_PATH")
tasks=$(( (LLS_FRAMES + per_task - 1) / per_task ))
# shellcheck disable=SC2086 # sbatch_flags is a list of flags
sb() { sbatch --parsable --chdir="$LLS_WORK/logs" $sbatch_flags "$@"; }
bake_job=$(sb --array="0-$((shards - 1))" "$here/bake-shard.sbatch")
merge_job=$(sb --dependency="afterok:$bake_job" --kill-on-invalid-dep=yes "$here/merge.sbatch")
render_job=$(sb --dependency="afterok:$merge_job" --kill-on-invalid-dep=yes --array="0-$((tasks - 1))" "$here/render-frames.sbatch")
echo "bake $bake_job merge $merge_job render $render_job"
