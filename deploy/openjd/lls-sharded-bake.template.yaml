# A sharded lls bake and its walkthrough as an Open Job Description job:
# step Bake runs one task per shard (`bake --shard I/N`), Merge runs after
# all of them (`bake merge`), Render after the merge, one task per range of
# frames (`render --frames A..B`). Frames are byte-reproducible, so each
# task records the sha256 of what it wrote.
#
# Locally (openjd-cli from PyPI):
#   openjd run deploy/openjd/lls-sharded-bake.template.yaml --step Render \
#     --run-dependencies -p LlsBin=$PWD/target/release \
#     -p Scene=$PWD/scenes/cornell-box/cornell.obj \
#     -p CameraPath=$PWD/scenes/cornell-box/path.json -p Frames=8 \
#     -p WorkDir=/tmp/lls-job -p Shards=3
specificationVersion: 'jobtemplate-2023-09'
name: lls sharded bake
parameterDefinitions:
  - name: LlsBin
    type: PATH
    objectType: DIRECTORY
    dataFlow: IN
    description: The folder with the bake and render binaries.
  - name: Scene
    type: PATH
    objectType: FILE
    dataFlow: IN
    description: The scene (OBJ, with its MTL files beside it).
  - name: CameraPath
    type: PATH
    objectType: FILE
    dataFlow: IN
    description: The walkthrough JSON.
  - name: Frames
    type: INT
    minValue: 1
    description: The walkthrough's frame count (its "frames" key).
  - name: WorkDir
    type: PATH
    objectType: DIRECTORY
    dataFlow: OUT
    description: Where the parts, the cache and the frames go.
  - name: Shards
    type: INT
    default: 4
    minValue: 1
    maxValue: 65536
  - name: FramesPerTask
    type: INT
    default: 4
    minValue: 1
  - name: BakeFlags
    type: STRING
    default: "--light-paths 256 --cells 2048"
    description: The bake's flags (the same for every shard).
  - name: RenderFlags
    type: STRING
    default: ""
    description: The render's flags.
steps:
  - name: Bake
    parameterSpace:
      taskParameterDefinitions:
        - name: Shard
          type: INT
          range: "1-{{Param.Shards}}"
    script:
      actions:
        onRun:
          command: bash
          args: ["{{Task.File.Run}}"]
      embeddedFiles:
        - name: Run
          type: TEXT
          data: |
            set -euo pipefail
            i=$(( {{Task.Param.Shard}} - 1 ))
            work="{{Param.WorkDir}}"
            mkdir -p "$work/parts"
            "{{Param.LlsBin}}/bake" "{{Param.Scene}}" -o "$work/parts/part-$i.part" \
              --shard "$i/{{Param.Shards}}" {{Param.BakeFlags}}
            sha256sum "$work/parts/part-$i.part"
  - name: Merge
    dependencies:
      - dependsOn: Bake
    script:
      actions:
        onRun:
          command: bash
          args: ["{{Task.File.Run}}"]
      embeddedFiles:
        - name: Run
          type: TEXT
          data: |
            set -euo pipefail
            work="{{Param.WorkDir}}"
            "{{Param.LlsBin}}/bake" merge "$work"/parts/part-*.part -o "$work/cache.llsc"
            (cd "$work" && sha256sum cache.llsc > cache.llsc.sha256)
            cat "$work/cache.llsc.sha256"
  - name: Render
    dependencies:
      - dependsOn: Merge
    parameterSpace:
      taskParameterDefinitions:
        - name: FrameStart
          type: INT
          range: "0-{{Param.Frames}}:{{Param.FramesPerTask}}"
    script:
      actions:
        onRun:
          command: bash
          args: ["{{Task.File.Run}}"]
      embeddedFiles:
        - name: Run
          type: TEXT
          data: |
            set -euo pipefail
            work="{{Param.WorkDir}}"
            a={{Task.Param.FrameStart}}
            n={{Param.Frames}}
            # The range's last start may be the frame count itself.
            if [ "$a" -ge "$n" ]; then exit 0; fi
            b=$(( a + {{Param.FramesPerTask}} ))
            if [ "$b" -gt "$n" ]; then b=$n; fi
            "{{Param.LlsBin}}/render" "$work/cache.llsc" --path "{{Param.CameraPath}}" \
              --out-dir "$work/frames" --frames "$a..$b" {{Param.RenderFlags}}
            (cd "$work/frames" && for f in $(seq "$a" $((b - 1))); do
              sha256sum "$(printf 'frame_%04d.exr' "$f")"
            done) > "$work/frames/sha256_$(printf '%04d_%04d' "$a" "$b").txt"
