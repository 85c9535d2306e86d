#!/usr/bin/env python3
"""lls against what users would pick instead: `make oidn`.

For each scene of tools/accuracy.py, at the same resolution and against
the same converged reference: the default lls frame (4 spp) and the
project's path tracer at a range of spp, each path frame also denoised by
Intel Open Image Denoise (pyoidn from PyPI, colour only, HDR, quality
"high"). Every row gives the frame's render time (plus the denoiser's),
the block rel_rmse and the mean ratio, so the table answers: at the time
of the default lls frame, which is closer to the truth?

The error is computed here, the same way for every row: 4x4-block means
of the RGB mean, blocks holding an emitter pixel or its neighbour left
out (emitters are their own radiance in every mode; where primary rays
see them is read off an emission-only frame, `--mode path --max-depth
0`), rel_rmse over the remaining blocks
divided by their mean. The lls row also prints `render --compare`'s own
block figure beside it, as a check of this metric.

Needs numpy, OpenEXR and pyoidn (`pip install numpy OpenEXR pyoidn`).
Reuses results/accuracy-cache/ (bakes and references; `make accuracy`
makes them). Writes results/oidn/summary.md.
"""

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import accuracy as A  # noqa: E402

try:
    import Imath
    import numpy as np
    import OpenEXR
    import pyoidn
except ImportError as e:
    sys.exit(f"tools/oidn.py: {e.name} is missing: pip install numpy OpenEXR pyoidn")

PATH_SPP = [4, 8, 16, 32, 64, 128]


def read_exr(path):
    f = OpenEXR.InputFile(path)
    dw = f.header()["dataWindow"]
    w, h = dw.max.x - dw.min.x + 1, dw.max.y - dw.min.y + 1
    pt = Imath.PixelType(Imath.PixelType.FLOAT)
    return np.stack([np.frombuffer(f.channel(c, pt), np.float32).reshape(h, w) for c in "RGB"], -1)


def block_error(img, ref, emitters):
    h, w = ref.shape[:2]
    hb, wb = h // 4, w // 4

    def blocks(x):
        return x[: hb * 4, : wb * 4].reshape(hb, 4, wb, 4, -1).mean((1, 3))

    # The emitter pixels grown by one pixel, as `render --compare` does:
    # edge pixels are partly covered, and whether a few samples saw the
    # emitter differs between images.
    grown = emitters.copy()
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            grown |= np.roll(np.roll(emitters, dy, 0), dx, 1)
    emit = grown[: hb * 4, : wb * 4].reshape(hb, 4, wb, 4).any((1, 3))
    a, b = blocks(img)[~emit], blocks(ref)[~emit]
    return float(np.sqrt(((a - b) ** 2).mean()) / b.mean()), float(a.mean() / b.mean())


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bin", default="target/release")
    ap.add_argument("--scenes", nargs="*", help="only these scenes")
    a = ap.parse_args()
    run = A.Run(a.bin, "results/accuracy-cache")
    os.makedirs("results/oidn", exist_ok=True)
    md = ["# lls against path tracing + Open Image Denoise", "",
          f"`make oidn` ({time.strftime('%Y-%m-%d')}, {os.cpu_count()} CPUs): block rel_rmse (4x4 blocks, "
          "emitter blocks out) and mean ratio against the converged reference; time = render "
          "(+ denoise) seconds of one frame; Open Image Denoise through pyoidn, colour only, HDR, "
          "quality high.", ""]
    for scene in A.SCENES:
        if a.scenes and scene["name"] not in a.scenes:
            continue
        size = scene["size"]
        cache, _ = run.bake(scene, [])
        ref_path = run.reference(cache, scene, size, scene["ref_spp"])
        ref = read_exr(ref_path)
        out = os.path.join(run.cache_dir, "oidn_frame.exr")
        # Where primary rays see emitters: an emission-only frame (no
        # bounce), 16 spp so that partly covered pixels show.
        run.render(cache, scene, size, ["--mode", "path", "--max-depth", "0", "--spp", "16"], out=out)
        emitters = read_exr(out).max(-1) > 0
        rows = []
        st = run.render(cache, scene, size, ["--spp", A.BASE_SPP], compare=ref_path, out=out)
        e, m = block_error(read_exr(out), ref, emitters)
        rows.append(("lls defaults (4 spp)", st["render_seconds"], e, m,
                     f" (render --compare: {st['block_rel_rmse']:.4f})"))
        lls_time = st["render_seconds"]
        for spp in PATH_SPP:
            st = run.render(cache, scene, size, ["--mode", "path", "--spp", str(spp)], out=out)
            img = read_exr(out)
            e, m = block_error(img, ref, emitters)
            rows.append((f"path {spp} spp", st["render_seconds"], e, m, ""))
            t0 = time.monotonic()
            den = pyoidn.denoise(np.ascontiguousarray(img), hdr=True, quality="high")
            dt = time.monotonic() - t0
            e, m = block_error(den, ref, emitters)
            rows.append((f"path {spp} spp + OIDN", st["render_seconds"] + dt, e, m, ""))
        md += [f"## {scene['name']} ({size[0]}x{size[1]})", "",
               "| frame | time (s) | block rel_rmse | mean ratio |", "|---|--:|--:|--:|"]
        for label, t, e, m, note in rows:
            md.append(f"| {label} | {t:.2f} | {e:.4f}{note} | {m:.4f} |")
        # The path frame that fits in the lls frame's time, with and
        # without the denoiser.
        fit = [r for r in rows[1:] if r[1] <= lls_time]
        best = min(fit, key=lambda r: r[2]) if fit else None
        md += ["", f"At the lls frame's {lls_time:.2f} s: "
               + (f"best path frame within that time: {best[0]}, {best[2]:.4f} against lls's {rows[0][2]:.4f}."
                  if best else "no path frame fits in that time."), ""]
        print("\n".join(md[-(len(rows) + 6):]), flush=True)
    with open("results/oidn/summary.md", "w") as f:
        f.write("\n".join(md) + "\n")
    print("oidn: results/oidn/summary.md")


if __name__ == "__main__":
    main()
