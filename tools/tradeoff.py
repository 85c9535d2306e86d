#!/usr/bin/env python3
"""Time/error trade-off of lls (issue 5): `make tradeoff`, `make tradeoff-quick`.

Per scene, around a base setting, sweeps one knob at a time (light paths,
cells, cell samples, importance samples, clamp, spp); for each setting it
bakes (only if a bake parameter changed), renders `lls` and `all-vpls` from
the same cache (the same VPLs), and records bake and render figures and the
errors of lls against all-vpls and of both against a converged `path`
reference. Path-tracing points at a few spp give the third method.

Writes (under --out, default results/tradeoff, or results/tradeoff-quick):
  <scene>.csv   one row per (setting, method)
  <scene>.svg   relMSE vs path reference against render time, log-log, with the Pareto front
  summary.md    markdown tables and the "sketch ratios" block

Caches (reused by later runs): results/<scene>/bake_<params>.llsc (+ .json),
keyed by the bake parameters and rebuilt when the bake binary or the scene
changes; results/<scene>/ref_<w>x<h>_<spp>.exr (+ .json), keyed by scene,
camera, size and spp.

Python 3 standard library only. Every command is printed before it runs.
"""

import argparse
import csv
import glob
import hashlib
import json
import math
import os
import resource
import shlex
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import svgplot  # noqa: E402

# ---------------------------------------------------------------------------
# Configuration: one entry per scene. `quick` overrides keys for --quick.
# Sweep lists hold the values tried for one knob, the others at `base`.
# ---------------------------------------------------------------------------

KNOBS = ["light_paths", "cells", "cell_samples", "is_samples", "shadow_rays", "clamp", "spp"]
BAKE_KNOBS = ["light_paths", "cells", "cell_samples"]

# Sizes are chosen so that `make tradeoff` takes about 20 minutes and
# `make tradeoff-quick` about 3 on 2 (shared) cores with the bake as of this
# writing (light sets ~4e-8 s per cell x VPL x sample on the Cornell box,
# ~2e-7 s on the office and Sibenik). When the bake gets faster, grow them.
SCENES = [
    {
        "name": "cornell-box",
        "obj_dirs": ["scenes/cornell-box"],
        "camera": "scenes/cornell-box/camera.json",
        "size": (128, 128),
        "ref_spp": 1024,
        "path_spp": [1, 4, 16, 64],
        "base": {"light_paths": 1024, "cells": 8192, "cell_samples": 25,
                 "is_samples": 0, "shadow_rays": 64, "clamp": 0.05, "spp": 1},
        "sweep": {
            "light_paths": [256, 512, 2048],
            "cells": [2048, 4096, 16384],
            "cell_samples": [9, 16],
            "is_samples": [16, 64, 256],
            "shadow_rays": [0, 4, 16, 256],
            "clamp": [0.0, 0.01, 0.2],
            "spp": [4],
        },
        # Settings that change several render knobs at once (same bake).
        "combos": [{"is_samples": 256, "shadow_rays": 16}, {"is_samples": 512, "shadow_rays": 32}],
        "quick": {
            "size": (96, 96),
            "ref_spp": 256,
            "path_spp": [1, 8],
            "base": {"light_paths": 512, "cells": 4096, "cell_samples": 25,
                     "is_samples": 0, "shadow_rays": 64, "clamp": 0.05, "spp": 1},
            "sweep": {"light_paths": [128, 1024], "cells": [1024], "is_samples": [64],
                      "shadow_rays": [0, 16], "clamp": [0.2], "spp": [4]},
            "combos": [{"is_samples": 256, "shadow_rays": 16}],
        },
    },
    {
        # About 3.5 VPLs per light path: 400 paths give ~1420 VPLs (the sketch's office: 1430).
        "name": "office-floor",
        "obj_dirs": ["scenes/office-floor"],
        "camera": "scenes/office-floor/camera.json",
        "size": (128, 96),
        "ref_spp": 1024,  # path tracing is noisy here (small lights behind doorways)
        "path_spp": [1, 4, 16],
        "base": {"light_paths": 400, "cells": 12500, "cell_samples": 25,
                 "is_samples": 0, "shadow_rays": 64, "clamp": 0.05, "spp": 1},
        "sweep": {
            "light_paths": [100, 200],
            "cells": [3125, 6250],
            "cell_samples": [9],
            "is_samples": [16],
            "shadow_rays": [0, 8, 32, 128],
            "clamp": [0.01],
            "spp": [4],
        },
        "combos": [{"is_samples": 256, "shadow_rays": 32}],
        "quick": {
            "size": (80, 60),
            "ref_spp": 128,
            "path_spp": [1, 8],
            "base": {"light_paths": 100, "cells": 5000, "cell_samples": 25,
                     "is_samples": 0, "shadow_rays": 64, "clamp": 0.05, "spp": 1},
            "sweep": {"light_paths": [200], "cells": [2500], "shadow_rays": [0, 16]},
            "combos": [],
        },
    },
    {
        # About 4.5 VPLs per light path.
        "name": "sibenik-lights",
        "obj_dirs": ["out/sibenik-lights", "scenes/sibenik-lights"],
        "camera": "scenes/sibenik-lights/camera.json",
        "size": (128, 96),
        "ref_spp": 256,
        "path_spp": [1, 4, 16],
        "base": {"light_paths": 200, "cells": 10000, "cell_samples": 25,
                 "is_samples": 0, "shadow_rays": 64, "clamp": 0.05, "spp": 1},
        "sweep": {
            "light_paths": [100],
            "cells": [5000],
            "is_samples": [16],
            "shadow_rays": [0, 16],
            "clamp": [0.01],
        },
        "combos": [],
        "quick": {
            "size": (80, 60),
            "ref_spp": 64,
            "path_spp": [1, 8],
            "base": {"light_paths": 50, "cells": 2500, "cell_samples": 25,
                     "is_samples": 0, "shadow_rays": 64, "clamp": 0.05, "spp": 1},
            "sweep": {"is_samples": [16], "shadow_rays": [0]},
            "combos": [],
        },
    },
]

# The sketch's figures, as extra single runs on the office (full mode only),
# each only if its cost, extrapolated from this run's bakes, fits the budget:
# 17x fewer shadow rays on an office with 1430 VPLs / 50k cells, and 69x
# fewer shadow rays / 45x less render time on a high-occlusion scene with
# ~15k VPLs / 150k cells.
SKETCH_SCENE = "office-floor"
SKETCH_RUNS = [
    {"label": "sketch office 1430 VPLs / 50k cells (17x)", "vpls": 1430, "cells": 50000, "cell_samples": 25},
    {"label": "sketch high occlusion 15k VPLs / 150k cells (69x, 45x)", "vpls": 15000, "cells": 150000,
     "cell_samples": 25},
]

BAKE_SEED = 1
RENDER_SEED = 1
REF_SEED = 7919  # The reference uses other random numbers than the points it judges.


# ---------------------------------------------------------------------------
# Running the binaries.
# ---------------------------------------------------------------------------

class Failure(Exception):
    """A binary failed; the message holds its command and stderr."""


class OverBudget(Exception):
    """A bake is predicted not to fit in the remaining time budget."""


class Runner:
    """Runs commands, printing each command line and a progress line."""

    def __init__(self, bindir, jobs):
        self.bindir = bindir
        self.jobs = jobs
        self.t0 = time.monotonic()
        self.count = 0

    def elapsed(self):
        return time.monotonic() - self.t0

    def run(self, tool, args, label):
        cmd = [os.path.join(self.bindir, tool)] + [str(a) for a in args]
        if self.jobs:
            cmd += ["-j", str(self.jobs)]
        self.count += 1
        print(f"$ {shlex.join(cmd)}", flush=True)
        t = time.monotonic()
        ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        p = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        dt = time.monotonic() - t
        # CPU seconds of the whole process (user + system): less sensitive to other load than wall time.
        p.cpu_s = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
        if p.returncode != 0:
            raise Failure(f"{tool} failed (exit {p.returncode}) after {dt:.1f} s:\n  $ {shlex.join(cmd)}\n"
                          f"--- stderr ---\n{p.stderr.rstrip()}\n--- stdout ---\n{p.stdout.rstrip()}")
        print(f"[{self.elapsed():7.1f} s] run {self.count:3d}: {label}: {dt:.2f} s ({p.cpu_s:.2f} s CPU)",
              flush=True)
        return p


def sha256_file(path, n=16):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()[:n]


def read_json(path):
    with open(path, encoding="utf-8") as f:
        return json.load(f)


def write_json(path, value):
    tmp = path + ".tmp"
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(value, f, indent=1, sort_keys=True)
    os.replace(tmp, path)


def fmt_num(v):
    """Compact numeric formatting for file names: 0.05 -> 0.05, 1024 -> 1024."""
    return f"{v:g}"


class Scene:
    """One scene's sweep: bakes, renders, rows."""

    def __init__(self, cfg, runner, quick, results, fresh_ref, budget):
        self.cfg = cfg
        self.name = cfg["name"]
        self.r = runner
        self.quick = quick
        self.fresh_ref = fresh_ref
        self.dir = os.path.join(results, self.name)
        self.run_dir = os.path.join(self.dir, "runs-quick" if quick else "runs")
        os.makedirs(self.run_dir, exist_ok=True)
        self.w, self.h = cfg["size"]
        self.obj = find_obj(cfg)
        self.camera = cfg["camera"]
        self.scene_sha = scene_hash(self.obj)
        self.bake_sha = sha256_file(os.path.join(runner.bindir, "bake"))
        self.bakes = {}     # bake key -> (cache path, stats)
        self.allvpls = {}   # (bake key, clamp, spp) -> (exr, stats)
        self.lls = {}       # (bake key, clamp, spp, is) -> (stats vs all-vpls, stats vs path)
        self.ref = None     # (exr path, info)
        self.budget = budget  # seconds since the start the run may take
        self.skipped = []   # settings left out because they did not fit

    def predict_bake(self, p):
        """(seconds, VPLs) predicted for a bake, from this scene's measured bakes (None if none yet).

        The light-set phase scales with cells x VPLs x samples per cell; the
        rest with the cells. The measured bake with the largest product is
        the base of the extrapolation.
        """
        if not self.bakes:
            return None
        stats = [b for _, b in self.bakes.values()]
        first = stats[0]
        vpp = first["vpls"] / max(1.0, first.get("light_paths", 0) or self.cfg["base"]["light_paths"])
        vpls = vpp * p["light_paths"]
        best = max(stats, key=lambda b: b["cells"] * b["vpls"])
        work = best["cells"] * best["vpls"] * best.get("samples_per_cell_mean", 25.0)
        rate = best.get("time_lightsets_s", best["time_total_s"]) / max(work, 1.0)
        rest = best["time_total_s"] - best.get("time_lightsets_s", 0.0)
        t = rate * p["cells"] * vpls * p["cell_samples"] + rest * max(1.0, p["cells"] / best["cells"])
        return t, vpls

    # -- bake ---------------------------------------------------------------
    def bake(self, p):
        key = f"lp{p['light_paths']}_c{p['cells']}_k{p['cell_samples']}_s{BAKE_SEED}"
        if key in self.bakes:
            return key
        cache = os.path.join(self.dir, f"bake_{key}.llsc")
        side = cache[:-5] + ".json"
        if os.path.exists(cache) and os.path.exists(side):
            info = read_json(side)
            if info.get("bake_sha") == self.bake_sha and info.get("scene_sha") == self.scene_sha:
                print(f"[{self.r.elapsed():7.1f} s] reuse bake {cache} (same binary and scene; "
                      f"baked in {info['stats'].get('time_total_s', 0):.2f} s)", flush=True)
                self.bakes[key] = (cache, info["stats"])
                return key
        pred = self.predict_bake(p)
        if pred and self.r.elapsed() + pred[0] > self.budget:
            raise OverBudget(f"{self.name} {key}: bake predicted {pred[0]:.0f} s (~{pred[1]:.0f} VPLs), "
                             f"{max(0.0, self.budget - self.r.elapsed()):.0f} s of the budget left")
        stats_path = os.path.join(self.run_dir, f"bake_{key}.stats.json")
        self.r.run("bake", [self.obj, "-o", cache, "--light-paths", p["light_paths"], "--cells", p["cells"],
                            "--cell-samples", p["cell_samples"], "--seed", BAKE_SEED, "--stats", stats_path],
                   f"bake {self.name} {key}")
        stats = read_json(stats_path)
        stats.setdefault("light_paths", p["light_paths"])
        if pred:
            print(f"           (predicted {pred[0]:.1f} s, ~{pred[1]:.0f} VPLs; measured "
                  f"{stats['time_total_s']:.1f} s, {stats['vpls']:.0f} VPLs)", flush=True)
        write_json(side, {"bake_sha": self.bake_sha, "scene_sha": self.scene_sha, "stats": stats})
        self.bakes[key] = (cache, stats)
        return key

    # -- render -------------------------------------------------------------
    def render(self, cache, mode, out, spp, clamp=0.05, is_samples=0, compare=None, seed=RENDER_SEED, label="",
               shadow_rays=0):
        stats_path = out[:-4] + ".stats.json"
        args = [cache, "--camera", self.camera, "-o", out, "--width", self.w, "--height", self.h,
                "--spp", spp, "--mode", mode, "--clamp", fmt_num(clamp), "--is-samples", is_samples,
                "--shadow-rays", shadow_rays,
                "--seed", seed, "--stats", stats_path]
        if compare:
            args += ["--compare", compare]
        p = self.r.run("render", args, f"render {self.name} {mode} {label}")
        stats = read_json(stats_path)
        stats["process_cpu_s"] = p.cpu_s
        return stats

    def reference(self, base):
        spp = self.cfg["ref_spp"]
        exr = os.path.join(self.dir, f"ref_{self.w}x{self.h}_{spp}.exr")
        side = exr[:-4] + ".json"
        want = {"scene_sha": self.scene_sha, "camera_sha": sha256_file(self.camera), "width": self.w,
                "height": self.h, "spp": spp, "seed": REF_SEED}
        if not self.fresh_ref and os.path.exists(exr) and os.path.exists(side):
            info = read_json(side)
            if all(info.get(k) == v for k, v in want.items()):
                print(f"[{self.r.elapsed():7.1f} s] reuse reference {exr} ({spp} spp, rendered in "
                      f"{info['stats']['render_seconds']:.1f} s)", flush=True)
                self.ref = (exr, dict(info, reused=True))
                return
        cache, _ = self.bakes[self.bake(base)]
        stats = self.render(cache, "path", exr, spp, seed=REF_SEED, label=f"reference {spp} spp")
        info = dict(want, stats=stats)
        write_json(side, info)
        self.ref = (exr, dict(info, reused=False))

    # -- one setting ----------------------------------------------------------
    def setting(self, s):
        """Bakes and renders one setting; returns (all-vpls stats, lls-vs-all stats, lls-vs-path stats, bake)."""
        bkey = self.bake(s)
        cache, bstats = self.bakes[bkey]
        tag = f"{bkey}_cl{fmt_num(s['clamp'])}_spp{s['spp']}"
        akey = (bkey, s["clamp"], s["spp"])
        if akey not in self.allvpls:
            exr = os.path.join(self.run_dir, f"allvpls_{tag}.exr")
            st = self.render(cache, "all-vpls", exr, s["spp"], s["clamp"], 0, compare=self.ref[0], label=tag)
            self.allvpls[akey] = (exr, st)
        a_exr, a_st = self.allvpls[akey]
        lkey = akey + (s["is_samples"], s["shadow_rays"])
        if lkey not in self.lls:
            out = os.path.join(self.run_dir, f"lls_{tag}_is{s['is_samples']}_sr{s['shadow_rays']}.exr")
            lab = f"{tag} is={s['is_samples']} sr={s['shadow_rays']}"
            l_vs_a = self.render(cache, "lls", out, s["spp"], s["clamp"], s["is_samples"], compare=a_exr,
                                 label=lab + " (vs all-vpls)", shadow_rays=s["shadow_rays"])
            l_vs_p = self.render(cache, "lls", out, s["spp"], s["clamp"], s["is_samples"], compare=self.ref[0],
                                 label=lab + " (vs reference)", shadow_rays=s["shadow_rays"])
            self.lls[lkey] = (l_vs_a, l_vs_p)
        return a_st, self.lls[lkey][0], self.lls[lkey][1], bstats

    def rows_for(self, sweep, s):
        a, lva, lvp, b = self.setting(s)
        px = self.w * self.h
        common = {"scene": self.name, "sweep": sweep, **{k: s[k] for k in KNOBS}, "width": self.w,
                  "height": self.h, "vpls": b.get("vpls"), "cells_baked": b.get("cells"),
                  "bake_s": b.get("time_total_s"), "bake_lightsets_s": b.get("time_lightsets_s"),
                  "bake_shadow_rays": b.get("shadow_rays"), "cache_bytes": b.get("cache_bytes"),
                  "share_full": b.get("share_full"), "share_partial": b.get("share_partial")}
        # lls is rendered twice (once per --compare reference); its time is the mean of the two.
        t_lls = 0.5 * (lva["render_seconds"] + lvp["render_seconds"])
        lls = dict(common, method="lls", render_s=t_lls, cpu_s=0.5 * (lva["process_cpu_s"] + lvp["process_cpu_s"]), shadow_rays_px=lva["shadow_rays"] / px,
                   vpl_evals_px=lva["vpl_evaluations"] / px, fallback_points=lva["fallback_points"],
                   rel_rmse_vs_allvpls=lva["rel_rmse"], relmse_vs_allvpls=lva["relmse"],
                   mean_ratio_vs_allvpls=lva["mean_ratio"], dark_px_vs_allvpls=lva.get("dark_pixels"),
                   rel_rmse_vs_path=lvp["rel_rmse"], relmse_vs_path=lvp["relmse"],
                   mean_ratio_vs_path=lvp["mean_ratio"])
        allv = dict(common, method="all-vpls", render_s=a["render_seconds"], cpu_s=a["process_cpu_s"], shadow_rays_px=a["shadow_rays"] / px,
                    vpl_evals_px=a["vpl_evaluations"] / px, fallback_points=a["fallback_points"],
                    rel_rmse_vs_path=a["rel_rmse"], relmse_vs_path=a["relmse"], mean_ratio_vs_path=a["mean_ratio"])
        return [lls, allv]

    def path_rows(self, base):
        cache, _ = self.bakes[self.bake(base)]
        rows = []
        px = self.w * self.h
        for spp in self.cfg["path_spp"]:
            out = os.path.join(self.run_dir, f"path_spp{spp}.exr")
            st = self.render(cache, "path", out, spp, compare=self.ref[0], label=f"{spp} spp")
            rows.append({"scene": self.name, "sweep": "path", "method": "path", "spp": spp, "width": self.w,
                         "height": self.h, "render_s": st["render_seconds"], "cpu_s": st["process_cpu_s"],
                         "shadow_rays_px": st["shadow_rays"] / px, "rel_rmse_vs_path": st["rel_rmse"],
                         "relmse_vs_path": st["relmse"], "mean_ratio_vs_path": st["mean_ratio"]})
        return rows


def find_obj(cfg):
    """The scene's OBJ: the first *.obj in its folders (None if there is none)."""
    for d in cfg["obj_dirs"]:
        objs = sorted(glob.glob(os.path.join(d, "*.obj")))
        if objs:
            return objs[0]
    return None


def scene_hash(obj):
    """Hash of the OBJ and the MTL files beside it."""
    h = hashlib.sha256()
    for p in [obj] + sorted(glob.glob(os.path.join(os.path.dirname(obj), "*.mtl"))):
        h.update(sha256_file(p, 64).encode())
    return h.hexdigest()[:16]


def apply_quick(cfg):
    out = dict(cfg)
    for k, v in cfg.get("quick", {}).items():
        out[k] = v
    return out


# ---------------------------------------------------------------------------
# Output: CSV, SVG, summary.
# ---------------------------------------------------------------------------

CSV_COLUMNS = ["scene", "sweep", "method"] + KNOBS + [
    "width", "height", "vpls", "cells_baked", "bake_s", "bake_lightsets_s", "bake_shadow_rays", "cache_bytes",
    "share_full", "share_partial", "render_s", "cpu_s", "shadow_rays_px", "vpl_evals_px", "fallback_points",
    "rel_rmse_vs_allvpls", "relmse_vs_allvpls", "mean_ratio_vs_allvpls", "dark_px_vs_allvpls", "rel_rmse_vs_path", "relmse_vs_path", "mean_ratio_vs_path"]


def write_csv(path, rows):
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=CSV_COLUMNS, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r.get(k) is None else r[k]) for k in CSV_COLUMNS})


def write_svg(path, scene, rows, size):
    series = []
    for method in ["lls", "all-vpls", "path"]:
        pts = [(r["render_s"], r["relmse_vs_path"]) for r in rows if r["method"] == method]
        series.append((method, pts))
    allpts = [p for _, pts in series for p in pts if p[0] > 0 and p[1] > 0]
    svgplot.loglog_plot(path, series, f"{scene}: error vs render time ({size[0]}x{size[1]})",
                        "render time per frame (s, log; bake not included)",
                        "relMSE vs path reference (log)", front=svgplot.pareto_front(allpts),
                        note="front: all methods")


def g(v, spec=".3g"):
    if v is None or v == "":
        return "-"
    if isinstance(v, float) and not math.isfinite(v):
        return "inf"
    return format(v, spec)


def ratios(base_rows, label):
    """The sketch-ratio figures of one (lls, all-vpls) pair at one setting."""
    l = next(r for r in base_rows if r["method"] == "lls")
    a = next(r for r in base_rows if r["method"] == "all-vpls")
    dt = a["render_s"] - l["render_s"]
    return {"label": label, "vpls": l["vpls"], "cells": l["cells_baked"],
            "rays_all": a["shadow_rays_px"], "rays_lls": l["shadow_rays_px"],
            "ray_ratio": a["shadow_rays_px"] / l["shadow_rays_px"] if l["shadow_rays_px"] > 0 else math.inf,
            "t_all": a["render_s"], "t_lls": l["render_s"],
            "time_ratio": a["render_s"] / l["render_s"] if l["render_s"] > 0 else math.inf,
            "cpu_ratio": a["cpu_s"] / l["cpu_s"] if l["cpu_s"] > 0 else math.inf,
            "rel_rmse": l["rel_rmse_vs_allvpls"], "relmse": l["relmse_vs_allvpls"], "bake_s": l["bake_s"],
            "n_star": l["bake_s"] / dt if dt > 0 else math.inf}


def ratio_table(rs):
    lines = ["| scene / setting | VPLs | cells | rays/px all-vpls | rays/px lls | ray ratio | t all-vpls (s) "
             "| t lls (s) | time ratio | CPU ratio | lls vs all-vpls rel_rmse | relMSE | bake (s) | n* frames |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rs:
        if "skipped" in r:
            lines.append(f"| {r['label']} | **SKIPPED**: {r['skipped']} |" + " - |" * 12)
            continue
        lines.append(f"| {r['label']} | {r['vpls']:.0f} | {r['cells']:.0f} | {r['rays_all']:.1f} | "
                     f"{r['rays_lls']:.1f} | {g(r['ray_ratio'], '.1f')}x | {r['t_all']:.3f} | {r['t_lls']:.3f} | "
                     f"{g(r['time_ratio'], '.1f')}x | {g(r['cpu_ratio'], '.1f')}x | {r['rel_rmse']:.4f} | {r['relmse']:.2e} | "
                     f"{r['bake_s']:.2f} | {g(r['n_star'], '.1f')} |")
    return lines


def scene_summary(sc, rows, base):
    cfg = sc.cfg
    lines = [f"## {sc.name}", "",
             f"OBJ `{sc.obj}`, camera `{sc.camera}`, {sc.w}x{sc.h}. Base: "
             + ", ".join(f"{k} {fmt_num(base[k])}" for k in KNOBS) + ".", ""]
    ref_exr, info = sc.ref
    lines.append(f"Reference: `{ref_exr}`, path tracing, {cfg['ref_spp']} spp, seed {REF_SEED}, "
                 f"{info['stats']['render_seconds']:.1f} s"
                 + (" (reused from an earlier run)" if info["reused"] else "") + ".")
    path = [r for r in rows if r["method"] == "path"]
    if path:
        p1 = min(path, key=lambda r: r["spp"])
        # Path relMSE ~ e1/spp + e1/ref_spp: the reference's own noise floor.
        floor = p1["relmse_vs_path"] * p1["spp"] / (cfg["ref_spp"] + p1["spp"])
        lines.append(f"Its own noise floor is about relMSE {floor:.1e} (path at {p1['spp']} spp scaled by "
                     f"spp/ref_spp): errors vs path near it are not resolved.")
    for msg in sc.skipped:
        lines.append(f"**{msg}**")
    lines.append("")
    hdr = ("| value | VPLs | bake (s) | bake rays | cache (MiB) | full/partly % | t lls (s) | t all (s) | "
           "rays/px lls | rays/px all | fallback pts | lls vs all rel_rmse | lls vs all relMSE | lls/all mean | "
           "dark px | "
           "lls vs path relMSE | all vs path relMSE |")
    sep = "|" + "---|" * (hdr.count("|") - 1)
    def row(label, s):
        sel = [r for r in rows if r["method"] in ("lls", "all-vpls") and all(r[k] == s[k] for k in KNOBS)]
        if len(sel) < 2:
            return []
        l = next(r for r in sel if r["method"] == "lls")
        a = next(r for r in sel if r["method"] == "all-vpls")
        return [
            f"| {label} | {l['vpls']:.0f} | {l['bake_s']:.2f} | {l['bake_shadow_rays']:.3g} | "
            f"{l['cache_bytes'] / 2**20:.2f} | {100 * l['share_full']:.1f}/{100 * l['share_partial']:.1f} | "
            f"{l['render_s']:.3f} | {a['render_s']:.3f} | {l['shadow_rays_px']:.1f} | {a['shadow_rays_px']:.1f} | "
            f"{l['fallback_points']} | {l['rel_rmse_vs_allvpls']:.4f} | {l['relmse_vs_allvpls']:.2e} | "
            f"{l['mean_ratio_vs_allvpls']:.4f} | {l['dark_px_vs_allvpls']} | "
            f"{l['relmse_vs_path']:.2e} | {a['relmse_vs_path']:.2e} |"]

    for knob in KNOBS:
        vals = sorted(set([base[knob]] + list(cfg["sweep"].get(knob, []))))
        if len(vals) < 2:
            continue
        lines += [f"### {knob}", "", hdr, sep]
        for v in vals:
            mark = " (base)" if v == base[knob] else ""
            lines += row(f"{fmt_num(v)}{mark}", dict(base, **{knob: v}))
        lines.append("")
    if cfg.get("combos"):
        lines += ["### render knobs combined", "", hdr, sep]
        for combo in cfg["combos"]:
            lines += row(", ".join(f"{k} {fmt_num(v)}" for k, v in combo.items()), dict(base, **combo))
        lines.append("")
    if path:
        lines += ["### path tracing", "", "| spp | t (s) | rays/px | rel_rmse vs ref | relMSE vs ref |",
                  "|---|---|---|---|---|"]
        for r in path:
            lines.append(f"| {r['spp']} | {r['render_s']:.3f} | {r['shadow_rays_px']:.1f} | "
                         f"{r['rel_rmse_vs_path']:.4f} | {r['relmse_vs_path']:.2e} |")
        lines.append("")
    return lines


# ---------------------------------------------------------------------------
# The sketch run: extrapolate, then run if it fits.
# ---------------------------------------------------------------------------

def sketch_plan(sc, rows, base, run):
    """Parameters and predicted cost (bake, renders) of one sketch run; returns (params, seconds, text)."""
    b = sc.bakes[sc.bake(base)][1]
    vpp = b["vpls"] / base["light_paths"]
    lp = max(1, round(run["vpls"] / vpp))
    p = dict(base, light_paths=lp, cells=run["cells"], cell_samples=run["cell_samples"])
    t_bake, vpls = sc.predict_bake(p)
    a = next(r for r in rows if r["method"] == "all-vpls" and r["sweep"] == "base")
    t_all = a["render_s"] * vpls / a["vpls"]
    pred = t_bake + 3 * t_all  # bake, an all-vpls frame and two lls frames (each at most all-vpls)
    text = (f"{run['label']}: {lp} light paths (~{vpls:.0f} VPLs at {vpp:.2f} per path), {run['cells']} cells, "
            f"{run['cell_samples']} samples: predicted bake {t_bake:.0f} s, all-vpls frame {t_all:.1f} s, "
            f"about {pred:.0f} s in all; {max(0.0, sc.budget - sc.r.elapsed()):.0f} s of the budget left")
    return p, pred, text


# ---------------------------------------------------------------------------

def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="small sweep (about 3 minutes)")
    ap.add_argument("--bin", default="target/release", help="folder with the bake and render binaries")
    ap.add_argument("--results", default="results", help="folder for caches and references")
    ap.add_argument("--out", default=None, help="output folder (default results/tradeoff[-quick])")
    ap.add_argument("--scenes", default=None, help="comma-separated subset of scenes")
    ap.add_argument("--jobs", type=int, default=None, help="-j passed to both binaries (default: theirs)")
    ap.add_argument("--budget", type=float, default=None,
                    help="seconds the whole run may take; the sketch run only starts if it fits (default 1200, quick 180)")
    ap.add_argument("--sketch", choices=["auto", "yes", "no"], default="auto",
                    help="the ~15k-VPL / 150k-cell sketch run: auto = full mode if it fits the budget")
    ap.add_argument("--fresh-ref", action="store_true", help="re-render the path references")
    args = ap.parse_args()
    out = args.out or os.path.join(args.results, "tradeoff-quick" if args.quick else "tradeoff")
    budget = args.budget or (180.0 if args.quick else 1200.0)
    os.makedirs(out, exist_ok=True)
    for tool in ("bake", "render"):
        if not os.access(os.path.join(args.bin, tool), os.X_OK):
            sys.exit(f"tradeoff: {os.path.join(args.bin, tool)} missing: run `make build` (or pass --bin)")
    runner = Runner(args.bin, args.jobs)
    wanted = args.scenes.split(",") if args.scenes else None
    summary, ratio_rows, skipped = [], [], []
    sketch_text = []
    done = []  # (Scene, rows) per scene run
    for cfg0 in SCENES:
        if wanted and cfg0["name"] not in wanted:
            continue
        cfg = apply_quick(cfg0) if args.quick else cfg0
        if find_obj(cfg) is None:
            msg = (f"SKIPPED {cfg['name']}: no .obj in {' or '.join(cfg['obj_dirs'])}"
                   + (" (run `make scenes`)" if cfg["name"] == "sibenik-lights" else ""))
            print("\n" + "!" * 78 + f"\n!!! tradeoff: {msg}\n" + "!" * 78 + "\n", flush=True)
            skipped.append(msg)
            ratio_rows.append({"label": cfg["name"], "skipped": f"no .obj in {' or '.join(cfg['obj_dirs'])}"})
            continue
        print(f"\n=== {cfg['name']} ({'quick' if args.quick else 'full'}) ===", flush=True)
        sc = Scene(cfg, runner, args.quick, args.results, args.fresh_ref, budget)
        base = cfg["base"]
        sc.bake(base)
        sc.reference(base)
        rows = sc.rows_for("base", base)
        rows += sc.path_rows(base)
        for knob in KNOBS:
            for v in cfg["sweep"].get(knob, []):
                if v != base[knob]:
                    try:
                        rows += sc.rows_for(knob, dict(base, **{knob: v}))
                    except OverBudget as e:
                        msg = f"{knob} = {fmt_num(v)} NOT RUN (over budget): {e}"
                        print(f"[{runner.elapsed():7.1f} s] !!! {msg}", flush=True)
                        sc.skipped.append(msg)
        for combo in cfg.get("combos", []):
            rows += sc.rows_for("combo", dict(base, **combo))
        ratio_rows.append(ratios([r for r in rows if r["sweep"] == "base"], f"{sc.name} base"))
        done.append((sc, rows))
        write_scene(out, sc, rows)

    # The sketch runs come last, so that they never crowd out the sweeps.
    for sc, rows in done:
        if sc.name != SKETCH_SCENE or args.quick or args.sketch == "no":
            continue
        print(f"\n=== {sc.name}: sketch runs ===", flush=True)
        base = sc.cfg["base"]
        for run in SKETCH_RUNS:
            p, pred, text = sketch_plan(sc, rows, base, run)
            print(f"[{runner.elapsed():7.1f} s] {text}", flush=True)
            if args.sketch == "yes" or runner.elapsed() + pred <= budget:
                if args.sketch == "yes":
                    sc.budget = math.inf
                try:
                    sketch_rows = sc.rows_for("sketch", p)
                except OverBudget as e:
                    sketch_text.append(f"NOT RUN, over budget: {e}.")
                    continue
                rows += sketch_rows
                ratio_rows.append(ratios(sketch_rows, f"{sc.name} {run['label']}"))
                sketch_text.append(f"Run: {text}.")
            else:
                print(f"[{runner.elapsed():7.1f} s] !!! not run: it does not fit in the budget", flush=True)
                sketch_text.append(f"NOT RUN, it does not fit in the budget: {text}.")
        write_scene(out, sc, rows)
    for sc, rows in done:
        summary += scene_summary(sc, rows, sc.cfg["base"])

    total = runner.elapsed()
    head = [f"# lls time/error trade-off ({'quick' if args.quick else 'full'})", "",
            f"Command: `{shlex.join(['python3'] + sys.argv)}`; {runner.count} runs in {total:.0f} s; "
            f"commit {git_rev()}; bake {sha256_file(os.path.join(args.bin, 'bake'), 12)}, "
            f"render {sha256_file(os.path.join(args.bin, 'render'), 12)}; {os.cpu_count()} CPUs"
            + (f", -j {args.jobs}" if args.jobs else "") + ".", "",
            "Times are wall-clock render seconds per frame (cache opening excluded); the CPU ratio uses the "
            "processes' CPU seconds (user + system, cache opening and image writing included), which depend "
            "less on other load on the machine; lls is rendered twice with the same "
            "seed (once per --compare reference) and its time is the mean. relMSE = mean((a-b)^2/(b^2+0.01)). "
            "Errors vs path are against the converged path reference; lls vs all-vpls uses the same cache "
            "(same VPLs); dark px counts its pixels below half of all-vpls' (black dots: a visible VPL filed "
            "invisible). Timings depend on machine load.", ""]
    for s in skipped:
        head += [f"**{s}**", ""]
    block = ["## Sketch ratios", "",
             "Shadow rays per pixel and render time all-vpls / lls at each scene's base setting; n* = bake time / "
             "(t all-vpls - t lls) is the number of frames of a walkthrough that pay for the bake. The sketch: "
             "17x shadow rays on an office with 1430 VPLs / 50k cells; 69x shadow rays and 45x render time on a "
             "high-occlusion scene with ~15k VPLs / 150k cells.", ""] + ratio_table(ratio_rows) + [""]
    block += [f"- {t}" for t in sketch_text] + ([""] if sketch_text else [])
    for s in skipped:
        block += [f"- {s}"]
    text = "\n".join(head + block + [""] + summary) + "\n"
    with open(os.path.join(out, "summary.md"), "w", encoding="utf-8") as f:
        f.write(text)
    print("\n" + "\n".join(block))
    for s in skipped:
        print(f"!!! {s}")
    print(f"\ntradeoff: done in {total:.0f} s ({runner.count} runs): {out}/summary.md, *.csv, *.svg")


def write_scene(out, sc, rows):
    write_csv(os.path.join(out, f"{sc.name}.csv"), rows)
    write_svg(os.path.join(out, f"{sc.name}.svg"), sc.name, rows, sc.cfg["size"])
    print(f"[{sc.r.elapsed():7.1f} s] wrote {out}/{sc.name}.csv and .svg", flush=True)


def git_rev():
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True,
                               text=True).stdout.strip()
        return rev + ("+dirty" if dirty else "") if rev else "unknown"
    except OSError:
        return "unknown"


if __name__ == "__main__":
    try:
        main()
    except Failure as e:
        print(f"\ntradeoff: STOPPED: {e}", file=sys.stderr)
        sys.exit(1)
    except KeyboardInterrupt:
        sys.exit(130)
