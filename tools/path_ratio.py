#!/usr/bin/env python3
"""lls against the path tracer at equal error (issue 10): `make path-ratio`.

For each scene, in one run on the same machine: the default lls frame
(default bake, 4 spp) at render seeds 1..N, and `--mode path` at two
sample counts (64 and 256 spp by default), all against one converged
reference, interleaved (lls, path, lls, path, lls) so that a change of
the machine's load falls on both. From the two path frames:

  * the path tracer's error is taken as a power law of its samples,
    e(spp) = c spp^-k, with k fitted through the two frames (1/2 for pure
    noise; less where the reference's own noise shows);
  * its time as linear in its samples, t(spp) = t0 + t1 spp, through the
    same two frames (t0: opening the cache, the frame's fixed costs);

so the path tracer reaches an lls frame's error e at spp* = 64 (e64 /
e)^(1/k), in t(spp*) seconds, and the ratio is t(spp*) / (the lls frame's
time). Times are `seconds` of `render --stats` (opening the cache
included, for both), after one untimed frame of each kind (so that the
cache's pages are in memory, as for every frame of a walkthrough but the
first). Beside it: the bake's time and the break-even frame
count, bake / (t(spp*) - lls frame), at that resolution.

Scenes: `make accuracy`'s three at its resolutions and references (bakes
and references shared with it through results/accuracy-cache/), and the
Cornell box at 256x256 against the independent Mitsuba 3 reference of
../shared/reference/cornell-555 (20480 spp), where that folder exists,
and Sibenik at 256x192 against a 4096-spp path reference of its own
(rendered once, about 10 minutes on 2 cores, and cached).

Writes results/path-ratio/summary.md and rows.csv. Python 3 standard
library only; every command is printed before it runs.
"""

import argparse
import json
import math
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from accuracy import SCENES, Run, write_results  # noqa: E402

MITSUBA = "../shared/reference/cornell-555"
EXTRA = [
    {"name": "cornell-box", "label": "cornell-box vs Mitsuba", "obj": "scenes/cornell-box/cornell.obj",
     "camera": f"{MITSUBA}/camera.json", "size": (256, 256),
     "ref": f"{MITSUBA}/cornell_ref_d-1_spp20480.exr", "key": "cornell-mitsuba"},
    {"name": "sibenik-lights", "label": "sibenik-lights at 256x192", "obj": "out/sibenik-lights/sibenik-lights.obj",
     "camera": "scenes/sibenik-lights/camera.json", "size": (256, 192), "ref_spp": 4096, "key": "sibenik-256"},
]


def fit(path_rows):
    """(k, c, t0, t1) of e = c spp^-k and t = t0 + t1 spp through two frames."""
    (s0, e0, t0), (s1, e1, t1) = [(r["spp"], r["err"], r["seconds"]) for r in path_rows]
    k = math.log(e0 / e1) / math.log(s1 / s0)
    c = e0 * s0 ** k
    slope = (t1 - t0) / (s1 - s0)
    return k, c, t0 - slope * s0, slope


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bin", default="target/release")
    ap.add_argument("--scenes", nargs="*", help="only these (cornell-box, office-floor, sibenik-lights, "
                                                 "cornell-mitsuba, sibenik-256)")
    ap.add_argument("--seeds", type=int, default=3, help="lls render seeds (default 3)")
    ap.add_argument("--path-spp", type=int, nargs=2, default=[64, 256], metavar=("LOW", "HIGH"))
    ap.add_argument("--cache", action="append", default=[], metavar="SCENE=FILE",
                    help="use this cache for a scene instead of make accuracy's default bake")
    a = ap.parse_args()
    given = dict(c.split("=", 1) for c in a.cache)
    run = Run(a.bin, "results/accuracy-cache")
    jobs = []
    for s in SCENES:
        jobs.append(dict(s, label=s["name"], key=s["name"]))
    for s in EXTRA:
        if "ref" not in s or os.path.exists(s["ref"]):
            jobs.append(s)
        else:
            print(f"path-ratio: {s['ref']} missing, {s['label']} left out", file=sys.stderr)
    rows = []
    md = ["# lls against the path tracer at equal error", "",
          f"`make path-ratio` ({time.strftime('%Y-%m-%d %H:%M')}, {os.cpu_count()} CPUs). lls: default bake, "
          f"4 spp, seeds 1–{a.seeds}; path: `--mode path` at {a.path_spp[0]} and {a.path_spp[1]} spp, "
          "interleaved with them. Error: block rel_rmse (4x4 blocks, emitters excluded) against the "
          "reference; times: `seconds` of `--stats` (cache opening included). spp*: the samples the path "
          "tracer needs for the lls frame's error (its error a power law through its two frames, exponent k); "
          "t*: its time there (linear in spp through the two frames).", "",
          "| scene | size | lls error / mean | lls s | path k | spp* | t* (s) | ratio | bake (s) | break-even frames |",
          "|---|---|---|--:|--:|--:|--:|--:|--:|--:|"]
    for job in jobs:
        if a.scenes and job["key"] not in a.scenes:
            continue
        if not os.path.exists(job["obj"]):
            sys.exit(f"{job['obj']}: missing (make scenes)")
        size = job["size"]
        if job["name"] in given:
            cache = given[job["name"]]
            bstats = {}
            stats_file = cache + ".json"
            if os.path.exists(stats_file):
                with open(stats_file) as f:
                    bstats = json.load(f)
        else:
            cache, bstats = run.bake(job, [])
        ref = job.get("ref") or run.reference(cache, job, size, job["ref_spp"])
        # One untimed frame of each kind first: the measured ones then find
        # the cache's pages in memory, as every frame of a walkthrough but
        # the first does (a cold page cache made the first lls frame up to
        # 1.6x slower).
        run.render(cache, job, (16, 16), ["--spp", "1"])
        run.render(cache, job, (16, 16), ["--mode", "path", "--spp", "1"])
        lls, path = [], []
        order = []
        for i in range(a.seeds):
            order.append(("lls", i + 1))
            if i < 2:
                order.append(("path", a.path_spp[i]))
        for kind, x in order:
            if kind == "lls":
                st = run.render(cache, job, size, ["--spp", "4", "--seed", str(x)], compare=ref)
                lls.append({"seed": x, "err": st["block_rel_rmse"], "mean": st["block_mean_ratio"],
                            "seconds": st["seconds"]})
            else:
                st = run.render(cache, job, size, ["--mode", "path", "--spp", str(x), "--seed", "1"], compare=ref)
                path.append({"spp": x, "err": st["block_rel_rmse"], "mean": st["block_mean_ratio"],
                             "seconds": st["seconds"]})
        k, c, t0, t1 = fit(path)
        bake_s = bstats.get("time_total_s", float("nan"))
        for r in lls:
            spp = (c / r["err"]) ** (1.0 / k)
            t = t0 + t1 * spp
            gain = t - r["seconds"]
            r.update(scene=job["label"], size=f"{size[0]}x{size[1]}", path_k=k, spp_star=spp, t_star=t,
                     ratio=t / r["seconds"], bake_s=bake_s,
                     break_even=bake_s / gain if gain > 0 else float("inf"))
            rows.append(r)
            md.append(f"| {r['scene']} | {r['size']} | {r['err']:.4f} / {r['mean']:.4f} | {r['seconds']:.3f} | "
                      f"{k:.2f} | {spp:.0f} | {t:.2f} | **{r['ratio']:.1f}x** | {bake_s:.0f} | "
                      f"{r['break_even']:.0f} |")
        for p in path:
            md.append(f"| {job['label']}: path {p['spp']} spp | {size[0]}x{size[1]} | {p['err']:.4f} / "
                      f"{p['mean']:.4f} | {p['seconds']:.3f} | | | | | | |")
    write_results("path-ratio", "results/path-ratio", rows, md, "scene")


if __name__ == "__main__":
    main()
