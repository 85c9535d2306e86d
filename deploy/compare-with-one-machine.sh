#!/usr/bin/env bash
# Checks a sharded run's outputs against the same inputs on one machine: the
# merged cache's sha256 (WORK/cache.llsc.sha256) against a one-machine bake,
# and every frame's (WORK/frames/sha256_*.txt) against a one-machine render.
#
#   deploy/compare-with-one-machine.sh WORK BIN SCENE PATH "BAKE FLAGS" "RENDER FLAGS"
set -euo pipefail
work=$1 bin=$2 scene=$3 path=$4 bake_flags=$5 render_flags=$6
say() { echo "compare: $*"; }
ref=$work/one-machine
rm -rf "$ref"
mkdir -p "$ref"
# shellcheck disable=SC2086 # flag lists
"$bin/bake" "$scene" -o "$ref/cache.llsc" $bake_flags >/dev/null 2>"$ref/bake.log"
# shellcheck disable=SC2086
"$bin/render" "$ref/cache.llsc" --path "$path" --out-dir "$ref/frames" $render_flags \
  >/dev/null 2>"$ref/render.log"
want=$(cd "$ref" && sha256sum cache.llsc)
got=$(cat "$work/cache.llsc.sha256")
say "merged cache   $got"
say "one machine    $want"
[ "$got" = "$want" ] || { say "the merged cache differs from the one-machine bake"; exit 1; }
frames=$(python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["frames"])' "$path")
cat "$work"/frames/sha256_*.txt | sort > "$ref/got.txt"
(cd "$ref/frames" && for f in $(seq 0 $((frames - 1))); do
  sha256sum "$(printf 'frame_%04d.exr' "$f")"
done) | sort > "$ref/want.txt"
[ "$(wc -l < "$ref/got.txt")" = "$frames" ] || { say "expected $frames frame hashes"; exit 1; }
diff "$ref/want.txt" "$ref/got.txt" || { say "frames differ from the one-machine render"; exit 1; }
say "OK: the cache and all $frames frames equal the one-machine run's"
