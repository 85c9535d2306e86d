#!/usr/bin/env python3
"""Small scenes of kinds the defaults were not tuned on, for `make
untuned` (tools/untuned/run.sh): written into OUT (default out/untuned).

  ground-lamp   an open scene: a 20 m ground, two blocks and a back wall
                under one small lamp (0.6 m square, Ke 40) 3.5 m up, so
                most light leaves the scene for good;
  lit-ceiling   a closed 4 x 3 x 5 m room whose whole ceiling emits
                (Ke 1.5, Kd 0.7), with a table on four legs: an emitter
                as large as a wall, close to every corner;
  fine-lamps    a closed 6 x 3 x 4 m room lit by finely tessellated
                emitters: a 1 m ceiling panel as 32 x 32 squares (2,048
                triangles) and a glass-less globe lamp on a table, a
                sphere of 1,280 triangles: far more emitter triangles
                than the bake leaves VPLs on lights;
  window        a 5 x 3 x 4 m room lit only through a 2 x 1.2 m window
                in a 0.2 m thick wall, by a 7 x 4 m sky panel 3 m
                outside over a ground: most light paths never enter, and
                what a room receives depends on where a path leaves the
                light and in which direction at once;
  cove          a 6 x 3 x 4 m room lit by a strip on a ledge that faces
                the ceiling, hidden behind a lip: no surface the camera
                sees but the ceiling band is lit directly.

All five are this project's own (public domain, like the code). Python 3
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


# The materials Mesh.room's faces take by default.
ROOM_MTL = (
    "newmtl floor\nKd 0.5 0.5 0.5\nnewmtl white\nKd 0.75 0.75 0.75\n"
    "newmtl red\nKd 0.7 0.15 0.1\n"
)


class Mesh:
    def __init__(self):
        self.verts, self.faces = [], []

    def quad(self, a, b, c, d, m):
        i = len(self.verts) + 1
        self.verts.extend([a, b, c, d])
        self.faces.append((m, (i, i + 1, i + 2, i + 3)))

    def room(self, w, h, d, floor="floor", ceiling="white", left="red", right="white", front="white"):
        """The inner faces of a w x h x d room on the origin: floor, ceiling,
        the back wall (z = 0), the left (x = 0), the right (x = w) and, unless
        `front` is None, the front (z = d). ROOM_MTL defines the default
        materials."""
        self.quad((0, 0, 0), (w, 0, 0), (w, 0, d), (0, 0, d), floor)
        self.quad((w, h, 0), (w, h, d), (0, h, d), (0, h, 0), ceiling)
        self.quad((0, 0, 0), (0, h, 0), (w, h, 0), (w, 0, 0), "white")
        self.quad((0, 0, 0), (0, 0, d), (0, h, d), (0, h, 0), left)
        self.quad((w, 0, 0), (w, h, 0), (w, h, d), (w, 0, d), right)
        if front is not None:
            self.quad((0, 0, d), (w, 0, d), (w, h, d), (0, h, d), front)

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
    # The ceiling emits, its front side down into the room.
    r.room(w, h, d, ceiling="light", right="green")
    r.box(1.0, 0.7, 1.5, 3.0, 0.75, 3.0, "white")
    for x0, z0 in [(1.1, 1.6), (2.8, 1.6), (1.1, 2.8), (2.8, 2.8)]:
        r.box(x0, 0, z0, x0 + 0.1, 0.7, z0 + 0.1, "white")
    mtl = ROOM_MTL + (
        "newmtl green\nKd 0.15 0.6 0.15\n"
        "newmtl light\nKd 0.7 0.7 0.7\nKe 1.5 1.5 1.5\n"
    )
    write(out, "lit-ceiling", mtl, r.faces, r.verts)


def sphere(m, centre, radius, level, mat):
    """An icosphere (20 * 4**level triangles), its front sides outward."""
    t = (1 + 5 ** 0.5) / 2
    v = [(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t),
         (0, -1, -t), (0, 1, -t), (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)]
    f = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9),
         (5, 11, 4), (11, 10, 2), (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2),
         (3, 2, 6), (3, 6, 8), (3, 8, 9), (4, 9, 5), (2, 4, 11), (6, 2, 10),
         (8, 6, 7), (9, 8, 1)]
    norm = lambda p: tuple(x / sum(y * y for y in p) ** 0.5 for x in p)
    v = [norm(p) for p in v]
    for _ in range(level):
        mid, nf = {}, []
        def half(a, b):
            k = (min(a, b), max(a, b))
            if k not in mid:
                v.append(norm(tuple((x + y) / 2 for x, y in zip(v[a], v[b]))))
                mid[k] = len(v) - 1
            return mid[k]
        for a, b, c in f:
            ab, bc, ca = half(a, b), half(b, c), half(c, a)
            nf += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        f = nf
    base = len(m.verts) + 1
    m.verts.extend(tuple(c + radius * x for c, x in zip(centre, p)) for p in v)
    for a, b, c in f:
        m.faces.append((mat, (base + a, base + b, base + c)))


def fine_lamps(out):
    w, h, d = 6.0, 3.0, 4.0
    r = Mesh()
    r.room(w, h, d)
    # The panel just below the ceiling, front side down, as n x n squares.
    n, x0, z0, side, y = 32, 1.0, 1.5, 1.0, h - 0.01
    for j in range(n):
        for i in range(n):
            xa, xb = x0 + side * i / n, x0 + side * (i + 1) / n
            za, zb = z0 + side * j / n, z0 + side * (j + 1) / n
            r.quad((xa, y, za), (xb, y, za), (xb, y, zb), (xa, y, zb), "panel")
    # A table with a globe lamp on it.
    r.box(4.0, 0.7, 0.6, 5.2, 0.75, 1.6, "white")
    for xa, za in [(4.05, 0.65), (5.05, 0.65), (4.05, 1.45), (5.05, 1.45)]:
        r.box(xa, 0, za, xa + 0.1, 0.7, za + 0.1, "white")
    sphere(r, (4.6, 1.0, 1.1), 0.2, 3, "globe")
    mtl = ROOM_MTL + (
        "newmtl panel\nKd 0.7 0.7 0.7\nKe 6 6 6\n"
        "newmtl globe\nKd 0.7 0.7 0.7\nKe 8 6 3\n"
    )
    write(out, "fine-lamps", mtl, r.faces, r.verts)


def window(out):
    w, h, d = 5.0, 3.0, 4.0
    r = Mesh()
    r.room(w, h, d, front=None)
    # The wall at z = d, 0.2 thick, around a window x 1.5..3.5, y 1.0..2.2:
    # four pieces, each an inner and an outer face.
    for x0, y0, x1, y1 in [(0, 0, w, 1.0), (0, 2.2, w, h), (0, 1.0, 1.5, 2.2), (3.5, 1.0, w, 2.2)]:
        r.quad((x0, y0, d), (x1, y0, d), (x1, y1, d), (x0, y1, d), "white")
        r.quad((x0, y0, d + 0.2), (x0, y1, d + 0.2), (x1, y1, d + 0.2), (x1, y0, d + 0.2), "white")
    # The window's reveals.
    r.quad((1.5, 1.0, d), (1.5, 1.0, d + 0.2), (3.5, 1.0, d + 0.2), (3.5, 1.0, d), "white")
    r.quad((1.5, 2.2, d), (3.5, 2.2, d), (3.5, 2.2, d + 0.2), (1.5, 2.2, d + 0.2), "white")
    r.quad((1.5, 1.0, d), (1.5, 2.2, d), (1.5, 2.2, d + 0.2), (1.5, 1.0, d + 0.2), "white")
    r.quad((3.5, 1.0, d), (3.5, 1.0, d + 0.2), (3.5, 2.2, d + 0.2), (3.5, 2.2, d), "white")
    # The ground outside, and the sky panel facing -z, toward the window.
    r.quad((-3, 0, d + 0.2), (w + 3, 0, d + 0.2), (w + 3, 0, d + 6), (-3, 0, d + 6), "ground")
    r.quad((-1, 0.5, d + 3), (-1, 4.5, d + 3), (w + 1, 4.5, d + 3), (w + 1, 0.5, d + 3), "sky")
    mtl = ROOM_MTL + (
        "newmtl ground\nKd 0.4 0.4 0.3\n"
        "newmtl sky\nKd 0 0 0\nKe 8 8 9\n"
    )
    write(out, "window", mtl, r.faces, r.verts)


def cove(out):
    w, h, d = 6.0, 3.0, 4.0
    r = Mesh()
    r.room(w, h, d)
    # A ledge along the back wall (z = 0), 0.35 deep at y = 2.4, with a lip.
    r.box(0.0, 2.35, 0.0, w, 2.4, 0.35, "white")
    r.box(0.0, 2.4, 0.3, w, 2.55, 0.35, "white")
    # The strip on the ledge, its front side up.
    r.quad((0.2, 2.41, 0.05), (0.2, 2.41, 0.25), (w - 0.2, 2.41, 0.25), (w - 0.2, 2.41, 0.05), "strip")
    r.box(2.0, 0, 1.5, 3.0, 0.8, 2.5, "white")
    mtl = ROOM_MTL + (
        "newmtl strip\nKd 0 0 0\nKe 20 18 15\n"
    )
    write(out, "cove", mtl, r.faces, r.verts)


def main():
    out = sys.argv[1] if len(sys.argv) > 1 else "out/untuned"
    os.makedirs(out, exist_ok=True)
    ground_lamp(out)
    lit_ceiling(out)
    fine_lamps(out)
    window(out)
    cove(out)


if __name__ == "__main__":
    main()
