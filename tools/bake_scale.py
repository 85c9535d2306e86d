#!/usr/bin/env python3
"""How the bake grows, and what sharding it costs (issue 13; a benchmark).

    python3 tools/bake_scale.py [--bin target/release] [--out results/bake-scale]
                                [--quick] [--skip-growth] [--skip-shards]

Growth: office-floor bakes at light paths P x 1, 4, 16 and cells C x 1, 4
(P = 1024, C = 2048; --quick: P = 256, C = 1024), and the same density on a
generated floor of 20 x 20 rooms (4x the area: 4P paths, 4C cells), each
with its VPLs, pairs, visible pairs and time per visible pair, from `bake
--stats`.

Shards: one office bake (--light-paths 2061) against the same bake in 4
shards run one after another (each with every CPU) and two at a time (each
with half), then `bake merge`: total CPU (user + system), wall time, merge
time and peak memory (from /usr/bin/time or resource usage), and whether the
merged cache is byte-identical to the one-machine one.

Prints markdown tables; writes them and the raw figures (JSON) to --out.
"""

import argparse
import hashlib
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def run(cmd, **kw):
    """Runs cmd; returns (wall seconds, cpu seconds, the largest child's
    peak RSS so far in bytes)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.monotonic()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, **kw)
    wall = time.monotonic() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    # ru_maxrss is the largest child so far (KiB): good enough when the
    # calls grow, and the peak of each is in the bake's own stats too.
    return wall, cpu, after.ru_maxrss * 1024


def sha(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def bake(binp, scene, out, flags, stats):
    wall, cpu, _ = run([str(binp / "bake"), str(scene), "-o", str(out), "--stats", str(stats)] + flags)
    s = json.loads(Path(stats).read_text())
    s["wall_s"] = wall
    s["cpu_s"] = cpu
    return s


def growth(binp, out, quick):
    p0, c0 = (256, 1024) if quick else (1024, 2048)
    office = ROOT / "scenes/office-floor/office-floor.obj"
    big_dir = out / "office-20x20"
    big = big_dir / "office-floor.obj"
    if not big.exists():
        subprocess.run(
            [str(binp / "lls-scenegen"), "office-floor", "--out", str(big_dir), "--nx", "20", "--nz", "20"],
            check=True,
            stdout=subprocess.DEVNULL,
        )
    rows = []
    configs = [("office 10x10", office, p0 * k, c0 * m) for m in (1, 4) for k in (1, 4, 16)]
    configs.append(("office 20x20", big, 4 * p0, 4 * c0))
    for name, scene, paths, cells in configs:
        tag = f"{name.replace(' ', '-')}-{paths}-{cells}"
        s = bake(
            binp,
            scene,
            out / f"{tag}.llsc",
            ["--light-paths", str(paths), "--cells", str(cells)],
            out / f"{tag}.json",
        )
        (out / f"{tag}.llsc").unlink()
        pairs = s["vpls"] * s["cells"]
        visible = pairs * (s["share_full"] + s["share_partial"])
        t = s["time_lightsets_s"]
        rows.append(
            {
                "scene": name,
                "light_paths": paths,
                "vpls": int(s["vpls"]),
                "cells": int(s["cells"]),
                "pairs": pairs,
                "visible_pairs": visible,
                "light_sets_s": t,
                "total_s": s["time_total_s"],
                "us_per_visible_pair": 1e6 * t * s["threads"] / visible,
                "ns_per_pair": 1e9 * t * s["threads"] / pairs,
                "cache_mib": s["cache_bytes"] / 2**20,
                "peak_mib": s["peak_resident_bytes"] / 2**20,
            }
        )
        r = rows[-1]
        print(
            f"  {name} {paths} paths {cells} cells: {r['light_sets_s']:.1f} s, "
            f"{r['us_per_visible_pair']:.2f} us per visible pair",
            file=sys.stderr,
        )
    lines = [
        "| scene | light paths | VPLs | cells | pairs | visible pairs | light sets (s) | thread-µs per visible pair | thread-ns per pair | cache (MiB) | peak (MiB) |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['scene']} | {r['light_paths']} | {r['vpls']:,} | {r['cells']:,} | {r['pairs']:.3g} | "
            f"{r['visible_pairs']:.3g} | {r['light_sets_s']:.1f} | {r['us_per_visible_pair']:.2f} | "
            f"{r['ns_per_pair']:.1f} | {r['cache_mib']:.1f} | {r['peak_mib']:.0f} |"
        )
    return rows, "\n".join(lines)


def shards(binp, out, n=4, paths=2061):
    office = ROOT / "scenes/office-floor/office-floor.obj"
    flags = ["--light-paths", str(paths)]
    cpus = os.cpu_count() or 1
    one = out / "one.llsc"
    w1, c1, m1 = run([str(binp / "bake"), str(office), "-o", str(one)] + flags)
    res = {"one_machine": {"wall_s": w1, "cpu_s": c1}}
    parts = [out / f"part-{i}.part" for i in range(n)]
    # One after another, each with every CPU.
    t0 = time.monotonic()
    cpu = 0.0
    for i, p in enumerate(parts):
        _, c, _ = run([str(binp / "bake"), str(office), "-o", str(p), "--shard", f"{i}/{n}"] + flags)
        cpu += c
    res["serial"] = {"wall_s": time.monotonic() - t0, "cpu_s": cpu}
    # Two at a time, each with half the CPUs.
    half = str(max(1, cpus // 2))
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.monotonic()
    for k in range(0, n, 2):
        procs = [
            subprocess.Popen(
                [str(binp / "bake"), str(office), "-o", str(parts[i]), "--shard", f"{i}/{n}", "-j", half] + flags,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
            for i in range(k, min(k + 2, n))
        ]
        for p in procs:
            if p.wait() != 0:
                sys.exit(f"shard failed: {p.args}")
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    res["two_at_a_time"] = {
        "wall_s": time.monotonic() - t0,
        "cpu_s": (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime),
    }
    merged = out / "merged.llsc"
    # The merge's peak memory: /usr/bin/time's, where it exists.
    cmd = [str(binp / "bake"), "merge"] + [str(p) for p in parts] + ["-o", str(merged)]
    peak = None
    if Path("/usr/bin/time").exists():
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.monotonic()
        r = subprocess.run(["/usr/bin/time", "-f", "%M"] + cmd, check=True, capture_output=True, text=True)
        wm = time.monotonic() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cm = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
        peak = int(r.stderr.strip().splitlines()[-1]) * 1024
    else:
        wm, cm, _ = run(cmd)
    res["merge"] = {"wall_s": wm, "cpu_s": cm, "peak_bytes": peak}
    res["identical"] = sha(merged) == sha(one)
    res["part_bytes"] = sum(p.stat().st_size for p in parts)
    res["cache_bytes"] = one.stat().st_size
    for p in parts + [one, merged]:
        p.unlink()
    o = res["one_machine"]
    lines = [
        f"office floor, `--light-paths {paths}`, {n} shards, {cpus} CPUs; merged cache "
        + ("**byte-identical**" if res["identical"] else "**DIFFERENT**")
        + " to the one-machine bake's",
        "",
        "| run | wall (s) | CPU (s) | CPU vs one machine |",
        "|---|---:|---:|---:|",
        f"| one machine | {o['wall_s']:.1f} | {o['cpu_s']:.1f} | 1.00x |",
    ]
    for key, label in [("serial", f"{n} shards one after another"), ("two_at_a_time", f"{n} shards two at a time (`-j {half}` each)")]:
        r = res[key]
        lines.append(f"| {label} | {r['wall_s']:.1f} | {r['cpu_s']:.1f} | {r['cpu_s'] / o['cpu_s']:.2f}x |")
    m = res["merge"]
    merge_cpu = "" if m["cpu_s"] is None else f"{m['cpu_s']:.1f}"
    lines.append(f"| merge | {m['wall_s']:.1f} | {merge_cpu} | {m['wall_s'] / o['wall_s']:.1%} of the bake's wall time |")
    if peak:
        lines.append("")
        lines.append(
            f"Merge peak memory {peak / 2**20:.0f} MiB; parts {res['part_bytes'] / 2**20:.1f} MiB in all, "
            f"cache {res['cache_bytes'] / 2**20:.1f} MiB."
        )
    return res, "\n".join(lines)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bin", default=str(ROOT / "target/release"))
    ap.add_argument("--out", default=str(ROOT / "results/bake-scale"))
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--skip-growth", action="store_true")
    ap.add_argument("--skip-shards", action="store_true")
    a = ap.parse_args()
    binp, out = Path(a.bin), Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    raw, md = {}, []
    if not a.skip_growth:
        raw["growth"], table = growth(binp, out, a.quick)
        md += ["### How the bake grows", "", table, ""]
    if not a.skip_shards:
        raw["shards"], table = shards(binp, out)
        md += ["### Sharded bake", "", table, ""]
    text = "\n".join(md)
    print(text)
    (out / "bake-scale.md").write_text(text + "\n")
    (out / "bake-scale.json").write_text(json.dumps(raw, indent=1) + "\n")


if __name__ == "__main__":
    main()
