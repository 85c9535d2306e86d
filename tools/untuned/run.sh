#!/bin/bash
# Defaults on scenes they were not tuned on (BENCHMARKS.md, "Scenes the
# defaults were not tuned on"): seven of ../shared/scenes/CornellBox (their
# glossy, mirror and glass materials read as diffuse Kd, as the project's
# and the reference renderer's scene model has them), the
# Sponza atrium with lights added (`make scenes`' sponza-lights edit, which
# OUT_SCENES holds) and five scenes of other kinds that probes.py writes (an
# open ground under one lamp; a room whose whole ceiling emits; a room lit
# by finely tessellated lamps; a room lit through a window; a room lit by a
# cove light), each baked with the defaults and rendered at its
# camera's size (Cornell 128x128, Sponza 160x120) and 4 spp with three seeds
# against a 4096-spp path-traced reference of each (cached in OUT).
#   tools/untuned/run.sh [BIN] [OUT] [OUT_SCENES]
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
bin=${1:-$here/../../target/release}
out=${2:-$here/../../out/untuned}
scenes=${3:-$here/../../out}
src=$here/../../../shared/scenes/CornellBox
[ -d "$src" ] || { echo "untuned: $src not found (the shared scenes sit beside the project)" >&2; exit 1; }
sponza=$scenes/sponza-lights/sponza-lights.obj
[ -f "$sponza" ] || { echo "untuned: $sponza not found (make scenes writes it)" >&2; exit 1; }
mkdir -p "$out"
python3 "$here/probes.py" "$out"
for n in CornellBox-Original CornellBox-Sphere CornellBox-Empty-Squashed CornellBox-Water CornellBox-Glossy CornellBox-Empty-RG CornellBox-Empty-White; do
  cp -n "$src/$n.obj" "$src/$n.mtl" "$out/"
done
# name:OBJ:camera (a camera JSON beside this script)
for entry in \
    CornellBox-Original:$out/CornellBox-Original.obj:open-side \
    CornellBox-Original:$out/CornellBox-Original.obj:corner \
    CornellBox-Sphere:$out/CornellBox-Sphere.obj:open-side \
    CornellBox-Empty-Squashed:$out/CornellBox-Empty-Squashed.obj:open-side \
    CornellBox-Water:$out/CornellBox-Water.obj:open-side \
    CornellBox-Glossy:$out/CornellBox-Glossy.obj:open-side \
    CornellBox-Empty-RG:$out/CornellBox-Empty-RG.obj:open-side \
    CornellBox-Empty-White:$out/CornellBox-Empty-White.obj:open-side \
    sponza-lights:$sponza:sponza-court \
    sponza-lights:$sponza:sponza-arcade \
    ground-lamp:$out/ground-lamp.obj:ground-lamp \
    lit-ceiling:$out/lit-ceiling.obj:lit-ceiling \
    fine-lamps:$out/fine-lamps.obj:fine-lamps \
    window:$out/window.obj:window \
    cove:$out/cove.obj:cove; do
  n=${entry%%:*}; rest=${entry#*:}; obj=${rest%:*}; cam=${rest##*:}
  # Baked anew when missing or older than the bake binary (a new build may
  # write another cache format, which render refuses to read).
  [ -f "$out/$n.llsc" ] && [ "$out/$n.llsc" -nt "$bin/bake" ] || "$bin/bake" "$obj" -o "$out/$n.llsc" > "$out/$n.bake.log" 2>&1
  ref=$out/$n-$cam-ref.exr
  [ -f "$ref" ] || "$bin/render" "$out/$n.llsc" --camera "$here/$cam.json" --mode path --spp 4096 -o "$ref" > "$out/$n-$cam-ref.log" 2>&1
  for s in 1 2 3; do
    "$bin/render" "$out/$n.llsc" --camera "$here/$cam.json" --spp 4 --seed $s -o "$out/$n-$cam.exr" \
      --stats "$out/$n-$cam.json" --compare "$ref" > "$out/$n-$cam.log" 2>&1
    python3 -c "import json,sys; d=json.load(open(sys.argv[1])); print(sys.argv[2], 'seed', sys.argv[3], 'block rel_rmse %.4f mean %.4f in %.2f s' % (d['block_rel_rmse'], d['block_mean_ratio'], d['render_seconds']))" "$out/$n-$cam.json" "$n $cam" $s
  done
done
