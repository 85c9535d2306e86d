#!/usr/bin/env python3
"""Two small scenes of kinds the defaults were not tuned on, for `make
untuned` (tools/untuned/run.sh): written into OUT (default out/untuned).

  ground-lamp   an open scene: a 20 m ground, two blocks and a back wall
                under one small lamp (0.6 m square, Ke 40) 3.5 m up, so
                most light leaves the scene for good;
  lit-ceiling   a closed 4 x 3 x 5 m room whose whole ceiling emits
                (Ke 1.5, Kd 0.7), with a table on four legs: an emitter
                as large as a wall, close to every corner.

Both are this project's own (public domain, like the code). Python 3
standard library only.

  tools/untuned/probes.py [OUT]
"""

import os
import sys


def write(out, name, mtl, faces, verts):
    with open(os.path.join(out, name + ".mtl"), "w") as f:
        f.write(mtl)
    with open(os.path.join(out, name + ".obj"), "w") as f:
        f.write("mtllib %s.mtl\n" % name)
        for v in verts:
            f.write("v %g %g %g\n" % v)
        cur = None
        for m, idx in faces:
            if m != cur:
                f.write("usemtl %s\n" % m)
                cur = m
            f.write("f %s\n" % " ".join(str(i) for i in idx))


class Mesh:
    def __init__(self):
        self.verts, self.faces = [], []

    def quad(self, a, b, c, d, m):
        i = len(self.verts) + 1
        self.verts.extend([a, b, c, d])
        self.faces.append((m, (i, i + 1, i + 2, i + 3)))

    def box(self, x0, y0, z0, x1, y1, z1, m):
        self.quad((x0, y1, z0), (x0, y1, z1), (x1, y1, z1), (x1, y1, z0), m)
        self.quad((x0, y0, z0), (x1, y0, z0), (x1, y0, z1), (x0, y0, z1), m)
        self.quad((x0, y0, z0), (x0, y1, z0), (x1, y1, z0), (x1, y0, z0), m)
        self.quad((x0, y0, z1), (x1, y0, z1), (x1, y1, z1), (x0, y1, z1), m)
        self.quad((x0, y0, z0), (x0, y0, z1), (x0, y1, z1), (x0, y1, z0), m)
        self.quad((x1, y0, z0), (x1, y1, z0), (x1, y1, z1), (x1, y0, z1), m)


def ground_lamp(out):
    g = Mesh()
    g.quad((-10, 0, -10), (-10, 0, 10), (10, 0, 10), (10, 0, -10), "ground")
    g.box(-1.5, 0, -0.5, -0.5, 1.0, 0.5, "red")
    g.box(0.5, 0, -1.0, 1.5, 2.0, 0.0, "white")
    g.box(-4, 0, -4, 4, 3, -3.8, "white")
    # Front (counter-clockwise) side down, toward the ground.
    g.quad((-0.3, 3.5, 0.7), (0.3, 3.5, 0.7), (0.3, 3.5, 1.3), (-0.3, 3.5, 1.3), "light")
    mtl = (
        "newmtl ground\nKd 0.6 0.6 0.6\nnewmtl red\nKd 0.7 0.15 0.1\n"
        "newmtl white\nKd 0.75 0.75 0.75\nnewmtl light\nKd 0 0 0\nKe 40 40 40\n"
    )
    write(out, "ground-lamp", mtl, g.faces, g.verts)


def lit_ceiling(out):
    w, h, d = 4.0, 3.0, 5.0
    r = Mesh()
    r.quad((0, 0, 0), (w, 0, 0), (w, 0, d), (0, 0, d), "floor")
    # The ceiling, its front side down into the room.
    r.quad((w, h, 0), (w, h, d), (0, h, d), (0, h, 0), "light")
    r.quad((0, 0, 0), (0, h, 0), (w, h, 0), (w, 0, 0), "white")
    r.quad((0, 0, 0), (0, 0, d), (0, h, d), (0, h, 0), "red")
    r.quad((w, 0, 0), (w, h, 0), (w, h, d), (w, 0, d), "green")
    r.quad((0, 0, d), (w, 0, d), (w, h, d), (0, h, d), "white")
    r.box(1.0, 0.7, 1.5, 3.0, 0.75, 3.0, "white")
    for x0, z0 in [(1.1, 1.6), (2.8, 1.6), (1.1, 2.8), (2.8, 2.8)]:
        r.box(x0, 0, z0, x0 + 0.1, 0.7, z0 + 0.1, "white")
    mtl = (
        "newmtl floor\nKd 0.5 0.5 0.5\nnewmtl white\nKd 0.75 0.75 0.75\n"
        "newmtl red\nKd 0.7 0.15 0.1\nnewmtl green\nKd 0.15 0.6 0.15\n"
        "newmtl light\nKd 0.7 0.7 0.7\nKe 1.5 1.5 1.5\n"
    )
    write(out, "lit-ceiling", mtl, r.faces, r.verts)


def main():
    out = sys.argv[1] if len(sys.argv) > 1 else "out/untuned"
    os.makedirs(out, exist_ok=True)
    ground_lamp(out)
    lit_ceiling(out)


if __name__ == "__main__":
    main()
