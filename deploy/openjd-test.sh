#!/usr/bin/env bash
# `make openjd-test`: runs deploy/openjd/lls-sharded-bake.template.yaml with
# `openjd run` (openjd-cli, installed from PyPI if missing): the shards, the
# merge and the frame ranges, then checks the merged cache and the frames
# against a one-machine bake and render. About 20 s on 2 cores.
#
#   deploy/openjd-test.sh [--bin DIR] [--shards N] [--keep]
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
bin=$root/target/release
shards=3
keep=0
while [ $# -gt 0 ]; do
  case "$1" in
    --bin) bin=$2; shift 2 ;;
    --shards) shards=$2; shift 2 ;;
    --keep) keep=1; shift ;;
    *) echo "openjd-test: unknown argument $1" >&2; exit 2 ;;
  esac
done
scene=$root/scenes/cornell-box/cornell.obj
path=$root/scenes/cornell-box/path.json
bake_flags="--light-paths 256 --cells 2048"
render_flags="--width 64 --height 64"
say() { echo "openjd-test: $*"; }

[ -x "$bin/bake" ] && [ -x "$bin/render" ] || (cd "$root" && cargo build --release --locked)
if ! command -v openjd >/dev/null; then
  say "installing openjd-cli"
  if ! python3 -m pip --version >/dev/null 2>&1; then
    apt-get update -qq && apt-get install -y -qq python3-pip >/dev/null
  fi
  python3 -m pip install -q openjd-cli 2>/dev/null \
    || python3 -m pip install -q --break-system-packages openjd-cli
fi
work=$(mktemp -d /tmp/lls-openjd.XXXXXX)
cleanup() {
  local rc=$?
  if [ "$rc" != 0 ]; then
    say "FAILED (exit $rc)"
    tail -n 30 "$work/openjd.log" 2>/dev/null || true
  fi
  if [ "$keep" = 1 ]; then say "kept $work"; else rm -rf "$work"; fi
  exit "$rc"
}
trap cleanup EXIT INT TERM
frames=$(python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["frames"])' "$path")
t0=$(date +%s)
openjd run "$root/deploy/openjd/lls-sharded-bake.template.yaml" --step Render --run-dependencies \
  -p "LlsBin=$bin" -p "Scene=$scene" -p "CameraPath=$path" -p "Frames=$frames" \
  -p "WorkDir=$work" -p "Shards=$shards" -p FramesPerTask=3 \
  -p "BakeFlags=$bake_flags" -p "RenderFlags=$render_flags" > "$work/openjd.log" 2>&1
grep -q "Session ended successfully" "$work/openjd.log" || { say "the session did not succeed"; exit 1; }
say "openjd run: $shards shards, merge, frames in $(( $(date +%s) - t0 )) s"
"$root/deploy/compare-with-one-machine.sh" "$work" "$bin" "$scene" "$path" "$bake_flags" "$render_flags"
