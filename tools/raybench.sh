#!/bin/bash
# raybench.sh OUT_DIR [--embree] [--count N] [--threads T]
#
# The ray-tracing benchmark of issue 12 (`make bench`, `make bench-embree`):
# writes 1M (--count) shadow, primary and diffuse rays on the Cornell box and
# on a 1M-triangle terrain with lls-core's raybench example, and traces them
# with lls-core's BVH (1 thread, --threads). With --embree, also traces the
# same files with Embree 3 (tools/embree-bench, needs libembree-dev) and
# compares the two tracers' per-ray results (tools/embree-bench/cmphits.py).
# Every JSON line goes to stdout and to OUT_DIR/results.jsonl.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:?usage: raybench.sh OUT_DIR [--embree] [--count N] [--threads T]}
shift
EMBREE=0; COUNT=1000000; THREADS=1
while [ $# -gt 0 ]; do
  case $1 in
    --embree) EMBREE=1;;
    --count) COUNT=$2; shift;;
    --threads) THREADS=$2; shift;;
    *) echo "raybench.sh: unknown option $1" >&2; exit 2;;
  esac
  shift
done
CARGO=${CARGO:-cargo}
$CARGO build --release --locked -p lls-core --example raybench
RB=target/release/examples/raybench
if [ $EMBREE = 1 ]; then
  make -s -C tools/embree-bench OUT="$PWD/$OUT"
  EB=$OUT/embree_bench
fi
mkdir -p "$OUT"
: > "$OUT/results.jsonl"
TERRAIN=$OUT/terrain-1m.obj
[ -f "$TERRAIN" ] || $RB --make-terrain 1000000 "$TERRAIN"
for scene in cornell terrain; do
  case $scene in
    cornell) obj=scenes/cornell-box/cornell.obj; cam="--camera scenes/cornell-box/camera.json";;
    terrain) obj=$TERRAIN; cam="";;
  esac
  for kind in shadow primary diffuse; do
    rays=$OUT/$scene-$kind.rays
    extra=""; [ $kind = primary ] && extra=$cam
    $RB "$obj" --write-rays "$rays" --kind $kind --count "$COUNT" --seed 1 $extra
    tag="\"scene\": \"$scene\", \"kind\": \"$kind\""
    $RB "$obj" --rays "$rays" --threads "$THREADS" --hits-out "$OUT/$scene-$kind.lls.hits" \
      | sed "s/^{/{$tag, /" | tee -a "$OUT/results.jsonl"
    if [ $EMBREE = 1 ]; then
      "$EB" "$obj" "$rays" -t "$THREADS" --hits-out "$OUT/$scene-$kind.embree.hits" \
        | sed "s/^{/{$tag, /" | tee -a "$OUT/results.jsonl"
      python3 tools/embree-bench/cmphits.py "$OUT/$scene-$kind.lls.hits" \
        "$OUT/$scene-$kind.embree.hits" "$rays" | sed "s/^{/{$tag, \"compare\": \"lls-embree\", /" \
        | tee -a "$OUT/results.jsonl"
    fi
  done
done
