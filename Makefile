# lls — build, demo, test, lint, benchmarks.
CARGO ?= cargo
BIN := target/release
OUT := out
SCENE := scenes/cornell-box

.PHONY: build demo test lint unit bench bench-embree bake-scale untuned tradeoff tradeoff-quick accuracy accuracy-quick oidn path-ratio native determinism scenes clean cluster-test openjd-test

build:
	$(CARGO) build --release --locked

## Bake the default scene, render one frame and a short walkthrough.
demo: build
	@mkdir -p $(OUT)
	$(BIN)/bake $(SCENE)/cornell.obj -o $(OUT)/cornell.llsc
	$(BIN)/render $(OUT)/cornell.llsc --camera $(SCENE)/camera.json --width 256 --height 256 --spp 4 \
		-o $(OUT)/cornell.exr --png $(OUT)/cornell.png --stats $(OUT)/cornell.json
	$(BIN)/render $(OUT)/cornell.llsc --path $(SCENE)/path.json --out-dir $(OUT)/walk
	@echo
	@echo "demo: image   $(OUT)/cornell.png (linear: $(OUT)/cornell.exr, figures: $(OUT)/cornell.json)"
	@echo "demo: frames  $(OUT)/walk/frame_*.png"

## The whole suite: lint, unit and end-to-end tests.
test: lint unit

unit:
	$(CARGO) test --workspace --locked

lint:
	$(CARGO) fmt --all --check
	$(CARGO) clippy --workspace --all-targets --locked -- -D warnings
	RUSTDOCFLAGS="-D warnings" $(CARGO) doc --workspace --no-deps --locked

## The bake must give the same bytes at any thread count.
determinism: build
	@mkdir -p $(OUT)
	$(BIN)/bake $(SCENE)/cornell.obj -o $(OUT)/det-j1.llsc -j 1 --cells 2048 --light-paths 256
	$(BIN)/bake $(SCENE)/cornell.obj -o $(OUT)/det-j2.llsc -j 2 --cells 2048 --light-paths 256
	@a=$$(sha256sum < $(OUT)/det-j1.llsc); b=$$(sha256sum < $(OUT)/det-j2.llsc); \
	 echo "j1 $$a"; echo "j2 $$b"; [ "$$a" = "$$b" ] || { echo "determinism: caches differ"; exit 1; }

## Sharded bakes on real schedulers (deploy/README.md): a one-node Slurm
## cluster on loopback (installs slurm-wlm and munge if missing; root), and
## `openjd run` of the Open Job Description template (installs openjd-cli).
## Each checks the merged cache and the frames against one machine's.
cluster-test: build
	bash deploy/cluster-test.sh

openjd-test: build
	bash deploy/openjd-test.sh

## Regenerate the project's own scenes, and the Sibenik and Sponza edits (into out/, from ../shared).
scenes:
	$(CARGO) run --release --locked -p lls-scenes -- office-floor --out scenes/office-floor
	$(CARGO) run --release --locked -p lls-scenes -- sibenik-lights --input ../shared/scenes/sibenik/sibenik.obj \
		--out $(OUT)/sibenik-lights --meta scenes/sibenik-lights
	$(CARGO) run --release --locked -p lls-scenes -- sponza-lights --input ../shared/scenes/sponza-dabrovic/sponza.obj \
		--out $(OUT)/sponza-lights --meta scenes/sponza-lights

## The Sponza edit is generated (7.6 MB) rather than committed.
$(OUT)/sponza-lights/sponza-lights.obj:
	$(CARGO) run --release --locked -p lls-scenes -- sponza-lights --input ../shared/scenes/sponza-dabrovic/sponza.obj \
		--out $(OUT)/sponza-lights --meta scenes/sponza-lights

## The Sibenik edit is generated (7 MB) rather than committed.
$(OUT)/sibenik-lights/sibenik-lights.obj:
	$(CARGO) run --release --locked -p lls-scenes -- sibenik-lights --input ../shared/scenes/sibenik/sibenik.obj \
		--out $(OUT)/sibenik-lights --meta scenes/sibenik-lights

## Ray tracing (issue 12): 1M shadow, primary and diffuse rays on the Cornell box
## and on a 1M-triangle terrain, written and traced by lls-core's raybench
## (1 thread; JSON lines in $(OUT)/bench/results.jsonl). bench-embree traces the
## same ray files with Embree 3 too and compares the hits (needs libembree-dev,
## see tools/embree-bench/README.md).
bench:
	bash tools/raybench.sh $(OUT)/bench

bench-embree:
	bash tools/raybench.sh $(OUT)/bench --embree

## Bake growth (light paths x1/x4/x16, cells x1/x4, a 20x20-room floor) and a
## 4-shard bake against the one-machine bake (issue 13; a benchmark, ~13 min).
bake-scale: build
	python3 tools/bake_scale.py --bin target/release --out $(OUT)/bake-scale

## The defaults on scenes of ../shared/scenes they were not tuned on (three
## Cornell boxes, the Sponza atrium with lights added), against 4096-spp
## path-traced references (a benchmark, ~20 min).
untuned: build $(OUT)/sponza-lights/sponza-lights.obj
	bash tools/untuned/run.sh target/release $(OUT)/untuned $(OUT)

## Opt-in: tuned for this CPU (changes float results: caches stop being portable).
native:
	RUSTFLAGS="-C target-cpu=native" $(CARGO) build --release --locked --target-dir target/native

clean:
	rm -rf $(OUT)

## Accuracy against converged path-traced references (issue 10): each knob's
## cost and gain, one at a time from the defaults, on the three scenes
## (results/accuracy/summary.md; about 40 minutes on 2 cores from scratch,
## a few once bakes and references are cached in results/accuracy-cache/).
## accuracy-quick: two scenes at half size (about 15 minutes from scratch).
accuracy: build $(OUT)/sibenik-lights/sibenik-lights.obj
	python3 tools/accuracy.py --bin $(BIN)

accuracy-quick: build
	python3 tools/accuracy.py --bin $(BIN) --quick

## oidn: lls's default frame against the path tracer with and without Intel
## Open Image Denoise at a range of spp, same references
## (results/oidn/summary.md; needs `pip install numpy OpenEXR pyoidn`;
## reuses make accuracy's bakes and references).
oidn: build $(OUT)/sibenik-lights/sibenik-lights.obj
	python3 tools/oidn.py --bin $(BIN)

## path-ratio: the default lls frame against --mode path at equal error, one
## run per scene (issue 10's "1/10 of the path tracer's time"), with the bake's
## time and the break-even frame count (results/path-ratio/summary.md; reuses
## make accuracy's bakes and references; the Cornell box also at 256x256
## against ../shared/reference/cornell-555's Mitsuba 3 image, and Sibenik at
## 256x192 against a 4096-spp reference rendered once, about 9 minutes of
## its own: some 15 minutes with make accuracy's bakes and references
## cached, longer from scratch).
path-ratio: build $(OUT)/sibenik-lights/sibenik-lights.obj
	python3 tools/path_ratio.py --bin $(BIN)

## Time/error trade-off (issue 5): sweeps bake and render knobs per scene, writes
## results/tradeoff/{summary.md,<scene>.csv,<scene>.svg} (about 20 minutes on 2 cores);
## tradeoff-quick is a small version (about 3 minutes, results/tradeoff-quick/).
## Bakes and path references are cached under results/<scene>/ and reused by reruns.
TRADEOFF_FLAGS ?=
tradeoff: build $(OUT)/sibenik-lights/sibenik-lights.obj
	python3 tools/tradeoff.py --bin $(BIN) $(TRADEOFF_FLAGS)

tradeoff-quick: build $(OUT)/sibenik-lights/sibenik-lights.obj
	python3 tools/tradeoff.py --bin $(BIN) --quick $(TRADEOFF_FLAGS)
