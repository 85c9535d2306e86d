"""Hand-written SVG scatter plots on log-log axes (Python 3 standard library only).

One public function, `loglog_plot`, draws point series (one colour and marker
per series), an optional front drawn as a line, labelled decade ticks with
unlabelled minor ticks at 2..9, axis labels, a legend and a title.
"""

import math
from xml.sax.saxutils import escape

# Plot geometry in SVG user units (pixels).
WIDTH, HEIGHT = 720, 480
LEFT, RIGHT, TOP, BOTTOM = 80, 170, 40, 60

PALETTE = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b"]
MARKERS = ["circle", "square", "triangle", "diamond"]


def _fmt_tick(v):
    """Formats a tick value compactly: 0.001, 0.5, 20, 1e6."""
    if v == 0:
        return "0"
    e = math.floor(math.log10(abs(v)) + 1e-9)
    if -3 <= e <= 4:
        s = f"{v:.{max(0, -e)}f}"
        return s
    m = v / 10**e
    return f"{m:g}e{e}" if abs(m - 1) > 1e-9 else f"1e{e}"


def _log_range(values):
    """Returns (lo, hi) decade-padded bounds, in log10, covering `values` (all > 0)."""
    lo = math.log10(min(values))
    hi = math.log10(max(values))
    if hi - lo < 1e-9:
        lo -= 0.5
        hi += 0.5
    pad = 0.05 * (hi - lo)
    return lo - pad, hi + pad


def _ticks(lo, hi):
    """Major (labelled) and minor tick values within [10**lo, 10**hi].

    Decades are labelled; if fewer than two decades fall inside the range,
    2 and 5 times each decade are labelled too.
    """
    major, minor = [], []
    for e in range(math.floor(lo), math.ceil(hi) + 1):
        for m in range(1, 10):
            v = m * 10.0**e
            lv = math.log10(v)
            if lo <= lv <= hi:
                (major if m == 1 else minor).append(v)
    if len(major) < 2:
        extra = [v for v in minor if round(v / 10 ** math.floor(math.log10(v) + 1e-9)) in (2, 5)]
        major = sorted(major + extra)
        minor = [v for v in minor if v not in extra]
    return major, minor


def _marker(shape, x, y, colour, r=4.5):
    """One SVG marker element centred on (x, y)."""
    if shape == "square":
        return (f'<rect x="{x - r:.1f}" y="{y - r:.1f}" width="{2 * r:.1f}" height="{2 * r:.1f}" '
                f'fill="{colour}" fill-opacity="0.75" stroke="{colour}"/>')
    if shape == "triangle":
        pts = f"{x:.1f},{y - r * 1.2:.1f} {x - r * 1.1:.1f},{y + r * 0.8:.1f} {x + r * 1.1:.1f},{y + r * 0.8:.1f}"
        return f'<polygon points="{pts}" fill="{colour}" fill-opacity="0.75" stroke="{colour}"/>'
    if shape == "diamond":
        pts = f"{x:.1f},{y - r * 1.3:.1f} {x + r:.1f},{y:.1f} {x:.1f},{y + r * 1.3:.1f} {x - r:.1f},{y:.1f}"
        return f'<polygon points="{pts}" fill="{colour}" fill-opacity="0.75" stroke="{colour}"/>'
    return f'<circle cx="{x:.1f}" cy="{y:.1f}" r="{r:.1f}" fill="{colour}" fill-opacity="0.75" stroke="{colour}"/>'


def pareto_front(points):
    """The points (x, y) not dominated by another (smaller or equal x and y), sorted by x."""
    front = []
    for x, y in sorted(points, key=lambda p: (p[0], p[1])):
        if not front or y < front[-1][1]:
            front.append((x, y))
    return front


def loglog_plot(path, series, title, xlabel, ylabel, front=None, front_label="Pareto front", note=None):
    """Writes a log-log scatter plot as SVG.

    series: list of (label, [(x, y), ...]); points with x <= 0 or y <= 0 (or
    not finite) cannot be drawn on log axes and are left out (counted in a
    footnote). front: optional list of (x, y) drawn as a staircase line (a
    point's error is reachable at any larger time). Returns the number of
    points drawn.
    """
    def ok(p):
        return all(isinstance(v, (int, float)) and math.isfinite(v) and v > 0 for v in p)

    clean = [(label, [p for p in pts if ok(p)]) for label, pts in series]
    dropped = sum(len(pts) for _, pts in series) - sum(len(pts) for _, pts in clean)
    allpts = [p for _, pts in clean for p in pts]
    if not allpts:
        allpts = [(1.0, 1.0)]
    xlo, xhi = _log_range([p[0] for p in allpts])
    ylo, yhi = _log_range([p[1] for p in allpts])
    pw, ph = WIDTH - LEFT - RIGHT, HEIGHT - TOP - BOTTOM

    def sx(v):
        return LEFT + (math.log10(v) - xlo) / (xhi - xlo) * pw

    def sy(v):
        return TOP + (yhi - math.log10(v)) / (yhi - ylo) * ph

    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{WIDTH}" height="{HEIGHT}" '
           f'viewBox="0 0 {WIDTH} {HEIGHT}" font-family="sans-serif" font-size="12">',
           f'<rect width="{WIDTH}" height="{HEIGHT}" fill="white"/>',
           f'<text x="{LEFT + pw / 2:.1f}" y="{TOP - 15}" text-anchor="middle" font-size="15" '
           f'font-weight="bold">{escape(title)}</text>']
    # Grid and ticks.
    for axis, (lo, hi) in (("x", (xlo, xhi)), ("y", (ylo, yhi))):
        major, minor = _ticks(lo, hi)
        for v, is_major in [(v, True) for v in major] + [(v, False) for v in minor]:
            grid = "#dddddd" if is_major else "#f0f0f0"
            tick = 6 if is_major else 3
            if axis == "x":
                x = sx(v)
                out.append(f'<line x1="{x:.1f}" y1="{TOP}" x2="{x:.1f}" y2="{TOP + ph}" stroke="{grid}"/>')
                out.append(f'<line x1="{x:.1f}" y1="{TOP + ph}" x2="{x:.1f}" y2="{TOP + ph + tick}" stroke="black"/>')
                if is_major:
                    out.append(f'<text x="{x:.1f}" y="{TOP + ph + 20}" text-anchor="middle">{_fmt_tick(v)}</text>')
            else:
                y = sy(v)
                out.append(f'<line x1="{LEFT}" y1="{y:.1f}" x2="{LEFT + pw}" y2="{y:.1f}" stroke="{grid}"/>')
                out.append(f'<line x1="{LEFT - tick}" y1="{y:.1f}" x2="{LEFT}" y2="{y:.1f}" stroke="black"/>')
                if is_major:
                    out.append(f'<text x="{LEFT - 9}" y="{y + 4:.1f}" text-anchor="end">{_fmt_tick(v)}</text>')
    out.append(f'<rect x="{LEFT}" y="{TOP}" width="{pw}" height="{ph}" fill="none" stroke="black"/>')
    out.append(f'<text x="{LEFT + pw / 2:.1f}" y="{HEIGHT - 15}" text-anchor="middle">{escape(xlabel)}</text>')
    out.append(f'<text transform="translate(20,{TOP + ph / 2:.1f}) rotate(-90)" text-anchor="middle">'
               f'{escape(ylabel)}</text>')
    # Front as a staircase: from each front point right to the next point's x, then down.
    legend = []
    if front:
        fr = [p for p in front if ok(p)]
        if fr:
            d = [f"M{sx(fr[0][0]):.1f},{sy(fr[0][1]):.1f}"]
            for (x0, y0), (x1, y1) in zip(fr, fr[1:]):
                d.append(f"H{sx(x1):.1f}V{sy(y1):.1f}")
            d.append(f"H{LEFT + pw:.1f}")
            out.append(f'<path d="{"".join(d)}" fill="none" stroke="#444444" stroke-width="1.5" '
                       f'stroke-dasharray="5,3"/>')
            legend.append(("line", front_label, "#444444"))
    for i, (label, pts) in enumerate(clean):
        colour = PALETTE[i % len(PALETTE)]
        shape = MARKERS[i % len(MARKERS)]
        for x, y in pts:
            out.append(_marker(shape, sx(x), sy(y), colour))
        legend.append((shape, f"{label} ({len(pts)})", colour))
    # Legend, right of the plot.
    lx, ly = LEFT + pw + 15, TOP + 10
    for j, (shape, label, colour) in enumerate(legend):
        y = ly + 20 * j
        if shape == "line":
            out.append(f'<line x1="{lx}" y1="{y}" x2="{lx + 18}" y2="{y}" stroke="{colour}" '
                       f'stroke-width="1.5" stroke-dasharray="5,3"/>')
        else:
            out.append(_marker(shape, lx + 9, y, colour))
        out.append(f'<text x="{lx + 25}" y="{y + 4}">{escape(label)}</text>')
    notes = []
    if dropped:
        notes.append(f"{dropped} point(s) with a non-positive value not drawn")
    if note:
        notes.append(note)
    for j, n in enumerate(notes):
        out.append(f'<text x="{lx}" y="{ly + 20 * len(legend) + 10 + 15 * j}" font-size="10" '
                   f'fill="#555555">{escape(n)}</text>')
    out.append("</svg>")
    with open(path, "w", encoding="utf-8") as f:
        f.write("\n".join(out) + "\n")
    return len(allpts) if any(pts for _, pts in clean) else 0


if __name__ == "__main__":
    # Self-check: the front of a small set, and a plot written to /tmp.
    pts = [(1, 5), (2, 3), (3, 4), (4, 1), (0.5, 9), (4, 2)]
    assert pareto_front(pts) == [(0.5, 9), (1, 5), (2, 3), (4, 1)], pareto_front(pts)
    assert _ticks(0, 2)[0] == [1.0, 10.0, 100.0]
    assert _fmt_tick(0.001) == "0.001" and _fmt_tick(20.0) == "20" and _fmt_tick(1e6) == "1e6"
    n = loglog_plot("/tmp/svgplot-selftest.svg", [("a", pts), ("b", [(3, 0.2), (0, 1)])], "self test",
                    "time (s)", "error", front=pareto_front(pts + [(3, 0.2)]))
    print(f"svgplot: self test ok, {n} points, /tmp/svgplot-selftest.svg")
