#!/usr/bin/env python3
"""cmphits.py A.hits B.hits [RAYS]: compares the per-ray results of two tracers.

The files are written by `raybench --rays ... --hits-out A.hits` and
`embree_bench ... --hits-out B.hits`: per ray 12 little-endian bytes, the
closest hit's t (f32, inf on a miss), its triangle (u32, 0xffffffff on a
miss) and the occlusion verdict (u32, 0 or 1). Prints one JSON line with
the counts of rays on which the two disagree, and the first few of them
(with their records when the ray file is given). Standard library only.
"""
import json
import struct
import sys


def load(path):
    with open(path, "rb") as f:
        data = f.read()
    if len(data) % 12:
        sys.exit(f"{path}: not a whole number of 12-byte records")
    return list(struct.iter_unpack("<fII", data))


def main():
    if len(sys.argv) not in (3, 4):
        sys.exit(__doc__)
    a, b = load(sys.argv[1]), load(sys.argv[2])
    if len(a) != len(b):
        sys.exit(f"{len(a)} rays against {len(b)}")
    rays = None
    if len(sys.argv) == 4:
        with open(sys.argv[3], "rb") as f:
            rays = f.read()
    occ, hit, prim, t_rel = [], [], [], []
    for i, ((ta, pa, oa), (tb, pb, ob)) in enumerate(zip(a, b)):
        if oa != ob:
            occ.append(i)
        if (pa == 0xFFFFFFFF) != (pb == 0xFFFFFFFF):
            hit.append(i)
        elif pa != 0xFFFFFFFF:
            if pa != pb:
                prim.append(i)
            if abs(ta - tb) > 1e-4 * max(abs(ta), abs(tb)):
                t_rel.append(i)
    out = {
        "rays": len(a),
        "occluded_differ": len(occ),
        "closest_hit_or_miss_differ": len(hit),
        "closest_triangle_differs": len(prim),
        "closest_t_differs_1e-4": len(t_rel),
    }
    print(json.dumps(out))
    for name, idx in (("occluded", occ), ("closest", hit)):
        for i in idx[:5]:
            line = f"  {name} differs on ray {i}: {a[i]} vs {b[i]}"
            if rays is not None:
                line += " record " + str(struct.unpack_from("<8f", rays, 32 * i))
            print(line)


if __name__ == "__main__":
    main()
