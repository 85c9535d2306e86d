#!/usr/bin/env python3
"""How lls buys accuracy (issue 10): `make accuracy`, `make accuracy-quick`.

For each scene, against a converged path-traced reference (rendered once
and cached), measures what each knob costs and buys, one knob at a time
from the defaults:

  bake   --light-paths (auto, then x2 and x4 the auto count), --direct vpls
  render --spp, --clamp-scale, --light-samples, --shadow-rays
  path   the project's path tracer at a few spp (what users would
         otherwise run), for the same images

Every row gives the bake's time and VPLs, the frame's render time and
shadow rays per pixel, and the error against the reference: block
rel_rmse (4x4-block means, emitter blocks left out: the measure reference
noise and single pixels do not dominate), the mean ratio (lls / truth)
and the dark pixels (below half of the reference: black dots).

Writes results/accuracy[-quick]/summary.md and rows.csv; bakes and
references are cached under results/accuracy-cache/ (keyed by the binary,
the scene files and the flags) and reused by reruns. Python 3 standard
library only; every command is printed before it runs.
"""

import argparse
import csv
import hashlib
import json
import os
import shlex
import subprocess
import sys
import time

SCENES = [
    {"name": "cornell-box", "obj": "scenes/cornell-box/cornell.obj",
     "camera": "scenes/cornell-box/camera.json", "size": (128, 128), "ref_spp": 4096},
    {"name": "office-floor", "obj": "scenes/office-floor/office-floor.obj",
     "camera": "scenes/office-floor/camera.json", "size": (128, 96), "ref_spp": 16384},
    {"name": "sibenik-lights", "obj": "out/sibenik-lights/sibenik-lights.obj",
     "camera": "scenes/sibenik-lights/camera.json", "size": (128, 96), "ref_spp": 4096},
]

# Render settings tried on the default bake, one knob at a time.
RENDER_SWEEP = [
    ("defaults (4 spp)", []),
    ("--spp 16", ["--spp", "16"]),
    ("--spp 64", ["--spp", "64"]),
    ("--spp 64 --clamp-scale 2", ["--spp", "64", "--clamp-scale", "2"]),
    ("--clamp-scale 1", ["--clamp-scale", "1"]),
    ("--clamp-scale 4", ["--clamp-scale", "4"]),
    ("--fixed-clamp-scale", ["--fixed-clamp-scale"]),
    ("--sampler random", ["--sampler", "random"]),
    ("--light-samples 1", ["--light-samples", "1"]),
    ("--light-samples 16", ["--light-samples", "16"]),
    ("--shadow-rays 64", ["--shadow-rays", "64"]),
    ("--test-every-emitter", ["--test-every-emitter"]),
    ("--no-compensation", ["--no-compensation"]),
]
BASE_SPP = "4"
PATH_SPP = [16, 64, 256]
QUICK = {"scenes": ["cornell-box", "office-floor"], "size_div": 2, "ref_div": 4,
         "render": ["defaults (4 spp)", "--spp 16", "--clamp-scale 1", "--light-samples 1"],
         "light_paths": [2], "path_spp": [16, 64]}


def sha(path, extra=""):
    h = hashlib.sha256(extra.encode())
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()[:16]


class Run:
    def __init__(self, bindir, cache_dir):
        self.bindir = bindir
        self.cache_dir = cache_dir
        self.t0 = time.monotonic()
        os.makedirs(cache_dir, exist_ok=True)
        self.bake_sha = sha(os.path.join(bindir, "bake"))

    def cmd(self, tool, args):
        c = [os.path.join(self.bindir, tool)] + [str(a) for a in args]
        print(f"[{time.monotonic() - self.t0:7.1f} s] $ {shlex.join(c)}", flush=True)
        p = subprocess.run(c, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        if p.returncode != 0:
            sys.exit(f"{tool} failed (exit {p.returncode}):\n{p.stderr.strip()}")
        return p

    def bake(self, scene, flags):
        key = hashlib.sha256((self.bake_sha + sha(scene["obj"]) + " ".join(flags)).encode()).hexdigest()[:16]
        out = os.path.join(self.cache_dir, f"{scene['name']}_{key}.llsc")
        stats = out + ".json"
        if not (os.path.exists(out) and os.path.exists(stats)):
            self.cmd("bake", [scene["obj"], "-o", out, "--stats", stats] + flags)
        with open(stats) as f:
            return out, json.load(f)

    def render(self, cache, scene, size, args, compare=None, out=None):
        out = out or os.path.join(self.cache_dir, "frame.exr")
        st = out[:-4] + ".stats.json"
        a = [cache, "--camera", scene["camera"], "--width", size[0], "--height", size[1], "-o", out,
             "--stats", st] + args
        if compare:
            a += ["--compare", compare]
        self.cmd("render", a)
        with open(st) as f:
            return json.load(f)

    def ref_path(self, scene, size, spp):
        key = hashlib.sha256((sha(scene["obj"]) + sha(scene["camera"]) + f"{size}{spp}").encode()).hexdigest()[:16]
        return os.path.join(self.cache_dir, f"{scene['name']}_ref_{key}.exr")

    def reference(self, cache, scene, size, spp):
        out = self.ref_path(scene, size, spp)
        if not os.path.exists(out):
            tmp = out[:-4] + ".tmp.exr"
            self.render(cache, scene, size, ["--mode", "path", "--spp", spp, "--seed", "7919"], out=tmp)
            os.replace(tmp, out)
        return out

    def reference_noise(self, cache, scene, size, spp, ref):
        """The reference's own block noise: an independent path render at a
        quarter of its samples differs from it by sqrt(1 + 4) times the
        reference's noise. It adds in quadrature to every error measured."""
        probe = self.ref_path(scene, size, spp)[:-4] + ".probe.json"
        if not os.path.exists(probe):
            st = self.render(cache, scene, size, ["--mode", "path", "--spp", max(1, spp // 4), "--seed", "7920"],
                             compare=ref)
            with open(probe, "w") as f:
                json.dump(st, f)
        with open(probe) as f:
            return json.load(f)["block_rel_rmse"] / 5 ** 0.5


def write_results(tool, out_dir, rows, md, first_field):
    """Writes `rows` (dicts of one shape) to OUT_DIR/rows.csv and the
    markdown lines `md` to OUT_DIR/summary.md, prints the summary and where
    both are; `first_field` heads an empty CSV."""
    os.makedirs(out_dir, exist_ok=True)
    with open(os.path.join(out_dir, "rows.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0].keys()) if rows else [first_field])
        w.writeheader()
        w.writerows(rows)
    with open(os.path.join(out_dir, "summary.md"), "w") as f:
        f.write("\n".join(md) + "\n")
    print("\n".join(md))
    print(f"{tool}: {out_dir}/summary.md, {out_dir}/rows.csv")


def row(label, bake, st, px):
    return {"setting": label, "vpls": int(bake.get("vpls", 0)), "light_paths": int(bake.get("light_paths", 0)),
            "bake_s": bake.get("time_total_s", float("nan")), "render_s": st["render_seconds"],
            "rays_px": st["shadow_rays"] / px, "block_rel_rmse": st["block_rel_rmse"],
            "mean_ratio": st["block_mean_ratio"], "dark_pixels": st.get("dark_pixels", -1)}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bin", default="target/release")
    ap.add_argument("--quick", action="store_true", help="two scenes, half size, fewer settings (~15 min from scratch)")
    ap.add_argument("--scenes", nargs="*", help="only these scenes")
    ap.add_argument("--more", action="store_true", help="also bake 4x the auto light paths")
    ap.add_argument("--print-ref-names", action="store_true",
                    help="print where each scene's reference is cached, and exit")
    a = ap.parse_args()
    out_dir = "results/accuracy-quick" if a.quick else "results/accuracy"
    os.makedirs(out_dir, exist_ok=True)
    run = Run(a.bin, "results/accuracy-cache")
    rows = []
    md = ["# How lls buys accuracy", "",
          f"`{'make accuracy-quick' if a.quick else 'make accuracy'}` ({time.strftime('%Y-%m-%d')}, "
          f"{os.cpu_count()} CPUs). Error against a converged path-traced reference: block rel_rmse "
          "(4x4-block means, emitter blocks excluded) and mean ratio (lls / reference). One knob at a "
          "time from the defaults (bake: auto light paths; render: 4 spp).", ""]
    for scene in SCENES:
        if a.scenes and scene["name"] not in a.scenes:
            continue
        if a.quick and scene["name"] not in QUICK["scenes"]:
            continue
        if not os.path.exists(scene["obj"]):
            sys.exit(f"{scene['obj']}: missing (make scenes)")
        size = scene["size"]
        ref_spp = scene["ref_spp"]
        if a.quick:
            size = (size[0] // QUICK["size_div"], size[1] // QUICK["size_div"])
            ref_spp //= QUICK["ref_div"]
        px = size[0] * size[1]
        if a.print_ref_names:
            print(scene["name"], run.ref_path(scene, size, ref_spp))
            continue
        cache, bstats = run.bake(scene, [])
        ref = run.reference(cache, scene, size, ref_spp)
        noise = run.reference_noise(cache, scene, size, ref_spp, ref)
        rs = []
        sweep = [s for s in RENDER_SWEEP if not a.quick or s[0] in QUICK["render"]]
        for label, args in sweep:
            spp = [] if "--spp" in args else ["--spp", BASE_SPP]
            st = run.render(cache, scene, size, spp + args, compare=ref)
            rs.append(row(label, bstats, st, px))
        if not a.quick:
            # The strong baseline: every VPL, with the same sampled budget
            # of shadow rays (what the light sets buy apart from sampling).
            st = run.render(cache, scene, size, ["--spp", BASE_SPP, "--mode", "all-vpls", "--shadow-rays", "16"],
                            compare=ref)
            rs.append(row("--mode all-vpls --shadow-rays 16", bstats, st, px))
        auto = int(bstats["light_paths"])
        for m in (QUICK["light_paths"] if a.quick else [2, 4] if a.more else [2]):
            c, b = run.bake(scene, ["--light-paths", str(auto * m)])
            st = run.render(c, scene, size, ["--spp", BASE_SPP], compare=ref)
            rs.append(row(f"bake --light-paths {auto * m} (x{m})", b, st, px))
            if not a.quick:
                for extra in (["--spp", "64"], ["--spp", "64", "--clamp-scale", "2"]):
                    st = run.render(c, scene, size, extra, compare=ref)
                    rs.append(row(f"x{m} light paths, {' '.join(extra)}", b, st, px))
        if not a.quick:
            c, b = run.bake(scene, ["--direct", "vpls"])
            st = run.render(c, scene, size, ["--spp", BASE_SPP], compare=ref)
            rs.append(row("bake --direct vpls (pure VPLs)", b, st, px))
        for spp in (QUICK["path_spp"] if a.quick else PATH_SPP):
            st = run.render(cache, scene, size, ["--mode", "path", "--spp", str(spp)], compare=ref)
            r = row(f"--mode path --spp {spp}", {}, st, px)
            r["bake_s"] = 0.0
            rs.append(r)
        for r in rs:
            r["scene"] = scene["name"]
        rows += rs
        md += [f"## {scene['name']} ({size[0]}x{size[1]}; reference {ref_spp} spp path tracing, "
               f"its own block noise {noise:.4f}: an error e measured here is sqrt(e^2 - {noise:.4f}^2) "
               "against the exact image)", "",
               "| setting | VPLs | bake (s) | render (s) | shadow rays/px | block rel_rmse | mean ratio | dark px |",
               "|---|--:|--:|--:|--:|--:|--:|--:|"]
        for r in rs:
            md.append(f"| {r['setting']} | {r['vpls'] or '—'} | {r['bake_s']:.1f} | {r['render_s']:.2f} | "
                      f"{r['rays_px']:.1f} | {r['block_rel_rmse']:.4f} | {r['mean_ratio']:.4f} | "
                      f"{r['dark_pixels']} |")
        md.append("")
    if a.print_ref_names:
        return
    write_results("accuracy", out_dir, rows, md, "setting")


if __name__ == "__main__":
    main()
