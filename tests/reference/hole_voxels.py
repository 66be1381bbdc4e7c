"""Reference measure of printed holes: an independent yardstick for twin.fidelity.

Imports nothing from holeopt, gcodegen or twin: its own G-code reader, its own bead solid, its own
measures; numpy and scipy only. Brute force by design — exact along scan lines, dense across them.

G-code. Marlin semantics: G90/G91 (XYZ and E), M82/M83 (E), G92, G0/G1 with X Y Z E (arcs are not
read: none of the slicers compared here writes them). A move extrudes when E grows and XY moves. The
layer of a move is its z (to 1e-4 mm); the layer's height is the ``;HEIGHT:`` that follows
``;LAYER_CHANGE``/``;Z:``, else the gap to the layer below. A move's width is the last ``;WIDTH:``, else
the width whose stadium holds its filament: E·A_f / length = h·(w − h·(1 − π/4)).

Bead solid. Every extrusion move is a bead of the stadium cross-section (PrusaSlicer's rounded
rectangle, the model `gcodegen.bead` documents): at height ζ from the layer's mid-height it reaches
ρ(ζ) = (w − h)/2 + √((h/2)² − ζ²) from the path (round ends), the same through the slab's height
otherwise. Each bead is its own solid (grooves between neighbouring beads are kept), the union of all
beads is the print.

Sections. A hole (centre c, unit axis a, radius r, depth L) is cut by planes ⊥ a at stations t: for a
vertical axis `sublevels` planes per layer inside the depth (midpoints in ζ), else every `dt` mm over
|t| ≤ L/2 − w/2 (the outer walls' rounding at the hole's ends is not the hole's). Each plane is scanned
by lines along the horizontal e1 ⊥ a, `dv` mm apart in e2 = a × e1; a line has one z, so it lies in one
layer at one ζ, and its material is the exact union of the intervals it cuts from the beads' capsules
(a segment dilated by ρ(ζ)) — closed form per bead.

Measures, inside the disc of radius R = r + annulus about the axis, integrated over the depth:
(a) material inside the design circle; (b) free space in r < ρ < R connected to the hole's free space
(neighbouring lines' free intervals overlapping inside R connect); (c) the rest of the free space in the
annulus (sealed); the pin diameter: twice the largest Euclidean distance transform value (grid dv) of
the space free in every cut (the shadow along the axis), on the free piece that reaches the circle.
"""

from __future__ import annotations

import math
import re

import numpy as np

_ROUNDING = 1.0 - math.pi / 4.0


def read_beads(text: str, filament_diameter: float = 1.75) -> dict:
    """Extrusion moves of G-code `text`: dict of p0, p1 (N, 2), z, w, h (N,) and layers (tops (L,), heights (L,))."""
    area_f = math.pi * filament_diameter ** 2 / 4.0
    x = y = z = e = 0.0
    rel_xyz = rel_e = False
    width = height = float("nan")
    header = False
    rows = []
    for raw in text.splitlines():
        line = raw.strip()
        if not line:
            continue
        if line[0] == ";":
            if line.startswith(";WIDTH:"):
                width = float(line[7:])
            elif line.startswith(";HEIGHT:") and header:
                height = float(line[8:])
                header = False
            elif line.startswith(";LAYER_CHANGE"):
                header = True
            elif not line.startswith(";Z:"):
                header = False
            continue
        code = line.split(";", 1)[0].upper()
        if code.startswith(("G0 ", "G1 ", "G0\t", "G1\t")) or code in ("G0", "G1"):
            words = {k: float(v) for k, v in re.findall(r"([XYZE])\s*([-+]?\d*\.?\d+)", code)}
            nx = (x + words["X"] if rel_xyz else words["X"]) if "X" in words else x
            ny = (y + words["Y"] if rel_xyz else words["Y"]) if "Y" in words else y
            nz = (z + words["Z"] if rel_xyz else words["Z"]) if "Z" in words else z
            ne = (e + words["E"] if rel_e else words["E"]) if "E" in words else e
            if ne - e > 1e-9 and (abs(nx - x) > 1e-6 or abs(ny - y) > 1e-6):
                rows.append((x, y, nx, ny, nz, ne - e, width, height))
            x, y, z, e = nx, ny, nz, ne
        elif code.startswith("G92"):
            words = {k: float(v) for k, v in re.findall(r"([XYZE])\s*([-+]?\d*\.?\d+)", code)}
            x, y, z, e = words.get("X", x), words.get("Y", y), words.get("Z", z), words.get("E", e)
        elif code.startswith("G90"):
            rel_xyz = rel_e = False
        elif code.startswith("G91"):
            rel_xyz = rel_e = True
        elif code.startswith("M82"):
            rel_e = False
        elif code.startswith("M83"):
            rel_e = True
    a = np.array(rows, dtype=np.float64).reshape(-1, 8)
    zkey = np.round(a[:, 4], 4)
    tops, layer = np.unique(zkey, return_inverse=True)
    heights = np.diff(np.concatenate([[0.0], tops]))
    for i in range(len(tops)):
        given = a[layer == i, 7]
        given = given[np.isfinite(given)]
        if len(given):
            heights[i] = float(np.median(given))
    h = heights[layer]
    length = np.hypot(a[:, 2] - a[:, 0], a[:, 3] - a[:, 1])
    w_from_e = a[:, 5] * area_f / length / h + h * _ROUNDING
    w = np.where(np.isfinite(a[:, 6]), a[:, 6], w_from_e)
    return {"p0": a[:, 0:2], "p1": a[:, 2:4], "layer": layer, "w": w, "h": h, "tops": tops, "heights": heights}


def _union(lo: np.ndarray, hi: np.ndarray, bound: float) -> list:
    """Per line (row) the union of its intervals clipped to [−bound, bound]: list of (k, 2) arrays."""
    lo, hi = np.clip(lo, -bound, bound), np.clip(hi, -bound, bound)
    line, col = np.nonzero(hi > lo)
    span = 4.0 * bound + 1.0  # lines laid end to end on one axis, so one sort and one running max do all
    a = line * span + lo[line, col]
    b = line * span + hi[line, col]
    order = np.argsort(a, kind="stable")
    a, b, line = a[order], np.maximum.accumulate(b[order]), line[order]
    start = np.concatenate([[True], a[1:] > b[:-1]]) if len(a) else np.zeros(0, dtype=bool)
    first = np.flatnonzero(start)
    last = np.concatenate([first[1:] - 1, [len(a) - 1]]) if len(first) else first
    u0, u1, which = a[first] - line[first] * span, b[last] - line[first] * span, line[first]
    cuts = np.searchsorted(which, np.arange(len(lo) + 1))
    return [np.stack([u0[i:j], u1[i:j]], axis=1) for i, j in zip(cuts[:-1], cuts[1:])]


def _frame(axis):
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    horizontal = math.hypot(a[0], a[1])
    if horizontal < 1e-9:
        return a, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    e1 = np.array([-a[1], a[0], 0.0]) / horizontal
    return a, e1, np.cross(a, e1)


def scan_material(beads: dict, c, a, e1, e2, ts, vs, R: float) -> list:
    """Per station t (S,) and scan line v (V,): (k, 2) material intervals in u (clipped to ±R), exact per bead."""
    tops, heights = beads["tops"], beads["heights"]
    bottoms = tops - heights
    # every (station, line): its start point (u = 0), its z, the layer and ζ there
    starts = c[None, None, :] + ts[:, None, None] * a + vs[None, :, None] * e2  # (S, V, 3)
    z = starts[..., 2]
    layer = np.searchsorted(tops - 1e-9, z)  # the layer whose slab holds z
    valid = (layer < len(tops))
    layer = np.minimum(layer, len(tops) - 1)
    valid &= z > bottoms[layer]
    zeta = z - (tops[layer] - heights[layer] / 2.0)
    material = [[np.zeros((0, 2)) for _ in vs] for _ in ts]
    reach = R + 1.0
    d = e1[:2]
    normal = np.array([-d[1], d[0]])
    cache = {}
    for li in np.unique(layer[valid]):
        sel = valid & (layer == li)
        si, vi = np.nonzero(sel)
        o = starts[si, vi, :2]
        lo_xy, hi_xy = o.min(axis=0) - reach, o.max(axis=0) + reach
        moves = np.flatnonzero(beads["layer"] == li)
        pm = np.minimum(beads["p0"][moves], beads["p1"][moves])
        pM = np.maximum(beads["p0"][moves], beads["p1"][moves])
        moves = moves[((pM >= lo_xy) & (pm <= hi_xy)).all(axis=1)]
        if not len(moves):
            continue
        h = heights[li]
        p0, p1, w = beads["p0"][moves], beads["p1"][moves], beads["w"][moves]
        key_moves = hash((np.round(np.concatenate([p0, p1], axis=1), 6).tobytes(), np.round(w, 6).tobytes(), round(float(h), 6)))
        rho_max = float(w.max()) / 2.0
        across = o @ normal  # each line's offset across the scan direction
        m_lo = np.minimum(p0 @ normal, p1 @ normal) - rho_max
        m_hi = np.maximum(p0 @ normal, p1 @ normal) + rho_max
        zt_all = zeta[si, vi]
        order = np.lexsort((np.round(zt_all, 9), np.round(across, 9)))
        for chunk in np.array_split(order, max(1, len(order) // 64)):
            keys = [(key_moves, round(float(across[k]), 9), round(float(o[k] @ d), 9), round(float(zt_all[k]), 9)) for k in chunk]
            todo = [k for k, kk in zip(chunk, keys) if kk not in cache]
            if todo:
                todo = np.array(todo)
                near = (m_hi >= across[todo].min()) & (m_lo <= across[todo].max())
                if near.any():
                    zt = zt_all[todo]
                    rho = (w[near][None, :] - h) / 2.0 + np.sqrt(np.maximum(h * h / 4.0 - zt[:, None] ** 2, 0.0))
                    lo, hi = capsule_intervals(o[todo], d, p0[near], p1[near], np.maximum(rho, 0.0))
                    got = _union(lo, hi, R)
                else:
                    got = [np.zeros((0, 2)) for _ in todo]
                for k, iv in zip(todo, got):
                    cache[(key_moves, round(float(across[k]), 9), round(float(o[k] @ d), 9), round(float(zt_all[k]), 9))] = iv
            for k, kk in zip(chunk, keys):
                material[si[k]][vi[k]] = cache[kk]
    return material


def measure_hole(beads: dict, center, axis, diameter: float, depth: float, annulus: float = 0.5,
                 dv: float = 0.0025, dt: float = 0.1, sublevels: int = 24) -> dict:
    """The reference measures of one hole (module doc): dict of inside, open, sealed, error (mm³), pin (mm), cuts."""
    from scipy import ndimage
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    a, e1, e2 = _frame(axis)
    c = np.asarray(center, dtype=np.float64)
    r = diameter / 2.0
    R = r + annulus
    tops, heights = beads["tops"], beads["heights"]
    bottoms = tops - heights
    width = float(np.median(beads["w"]))
    if abs(a[2]) > 1 - 1e-9:
        lo_z, hi_z = c[2] - depth / 2.0, c[2] + depth / 2.0
        ts, weights = [], []
        for b, t, h in zip(bottoms, tops, heights):
            zlo, zhi = max(b, lo_z), min(t, hi_z)
            if zhi <= zlo + 1e-9:
                continue
            zs = b + (np.arange(sublevels) + 0.5) / sublevels * h
            ws = np.clip(np.minimum(zs + h / sublevels / 2, zhi) - np.maximum(zs - h / sublevels / 2, zlo), 0.0, None)
            ts += list(zs[ws > 0] - c[2])
            weights += list(ws[ws > 0])
        ts, weights = np.array(ts), np.array(weights)
    else:
        inset = min(width / 2.0, depth / 4.0)
        n = max(3, int(math.ceil((depth - 2 * inset) / dt)) + 1)
        ts = np.linspace(-depth / 2.0 + inset, depth / 2.0 - inset, n)
        edges = np.concatenate([[-depth / 2.0], (ts[1:] + ts[:-1]) / 2.0, [depth / 2.0]])
        weights = np.diff(edges)
    vs = (np.arange(int(math.ceil(2 * R / dv))) + 0.5) * dv - R  # scan lines
    material = scan_material(beads, c, a, e1, e2, ts, vs, R)
    inside = np.zeros(len(ts))
    opened = np.zeros(len(ts))
    sealed = np.zeros(len(ts))
    chord_r = np.sqrt(np.maximum(r * r - vs ** 2, 0.0))
    chord_R = np.sqrt(np.maximum(R * R - vs ** 2, 0.0))
    memo = {}
    for k in range(len(ts)):
        key = tuple(id(iv) for iv in material[k])  # alike cuts (the same cached lines) measure alike
        if key not in memo:
            memo[key] = _cut_areas(material[k], chord_r, chord_R, dv)
        inside[k], opened[k], sealed[k] = memo[key]
    # the pin: the space free in every cut, rasterised on the scan grid
    us = vs
    distinct = {}
    for k in range(len(ts)):
        distinct.setdefault(tuple(id(iv) for iv in material[k]), k)
    cover = np.zeros((len(vs), len(us) + 1), dtype=np.int64)  # +1 at an interval's first cell, −1 past its last
    for k in distinct.values():
        counts = np.array([len(iv) for iv in material[k]])
        if not counts.sum():
            continue
        line = np.repeat(np.arange(len(vs)), counts)
        iv = np.concatenate(material[k])
        np.add.at(cover, (line, np.searchsorted(us, iv[:, 0])), 1)
        np.add.at(cover, (line, np.searchsorted(us, iv[:, 1], side="right")), -1)
    blocked = np.cumsum(cover, axis=1)[:, :-1] > 0
    inside_R = (vs[:, None] ** 2 + us[None, :] ** 2) <= R * R
    free = inside_R & ~blocked
    labels, _ = ndimage.label(free)
    core = (vs[:, None] ** 2 + us[None, :] ** 2) <= r * r
    reach_labels = np.unique(labels[core & free])
    reach_labels = reach_labels[reach_labels > 0]
    dist = ndimage.distance_transform_edt(np.pad(free, 1), sampling=dv)[1:-1, 1:-1]
    pin = 2.0 * float(dist[np.isin(labels, reach_labels)].max()) if len(reach_labels) else 0.0
    return {
        "inside": float(inside @ weights),
        "open": float(opened @ weights),
        "sealed": float(sealed @ weights),
        "error": float((inside + opened) @ weights),
        "pin": pin,
        "cuts": int(len(ts)),
    }


def _cut_areas(lines: list, chord_r: np.ndarray, chord_R: np.ndarray, dv: float) -> tuple[float, float, float]:
    """(a) inside, (b) open, (c) sealed areas of one cut from its scan lines' material intervals (module doc)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    counts = np.array([len(iv) for iv in lines])
    line = np.repeat(np.arange(len(lines)), counts)
    mat = np.concatenate(lines) if counts.sum() else np.zeros((0, 2))
    m0 = np.maximum(mat[:, 0], -chord_R[line])
    m1 = np.minimum(mat[:, 1], chord_R[line])
    keep = m1 > m0
    m0, m1, line = m0[keep], m1[keep], line[keep]
    inside = float(np.clip(np.minimum(m1, chord_r[line]) - np.maximum(m0, -chord_r[line]), 0.0, None).sum() * dv)
    n_lines = len(lines)
    every = np.arange(n_lines)
    # free intervals: per line, from −chord (or a material end) to the next material start (or +chord)
    f_line = np.concatenate([every, line])
    f0 = np.concatenate([-chord_R, m1])
    e_line = np.concatenate([line, every])
    e1 = np.concatenate([m0, chord_R])
    o0 = np.lexsort((f0, f_line))
    o1 = np.lexsort((e1, e_line))
    f_line, f0, e1 = f_line[o0], f0[o0], e1[o1]
    ok = e1 > f0 + 1e-12
    f_line, f0, f1 = f_line[ok], f0[ok], e1[ok]
    if not len(f0):
        return inside, 0.0, 0.0
    in_r = np.clip(np.minimum(f1, chord_r[f_line]) - np.maximum(f0, -chord_r[f_line]), 0.0, None)
    beyond = (f1 - f0 - in_r) * dv
    span = 4.0 * float(chord_R.max()) + 1.0
    key0 = f_line * span + f0
    key1 = f_line * span + f1
    nxt = f_line + 1
    lo = np.searchsorted(key1, nxt * span + f0, side="right")  # first interval of the next line ending after our start
    hi = np.searchsorted(key0, nxt * span + f1, side="left")  # past the last one starting before our end
    count = np.maximum(hi - lo, 0)
    src = np.repeat(np.arange(len(f0)), count)
    dst = np.repeat(lo, count) + (np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count))
    n = len(f0)
    _, label = connected_components(coo_matrix((np.ones(len(src)), (src, dst)), shape=(n, n)), directed=False)
    is_open = np.isin(label, label[in_r > 1e-12])
    return inside, float(beyond[is_open].sum()), float(beyond[~is_open].sum())


def capsule_intervals(origin, direction, p0, p1, rho):
    """Intervals [s0, s1] (n, m) of the lines origin (n, 2) + s·direction (2,) inside the capsules of radius
    rho (n, m) (per line and move) around the segments p0→p1 (m, 2); s0 > s1 where a line misses one.
    The capsule is convex, so its cut is the hull of the cuts of its two end discs and its rectangle."""
    d = np.asarray(direction, dtype=np.float64)
    lo = np.full(rho.shape, np.inf)
    hi = np.full(rho.shape, -np.inf)
    for p in (p0, p1):
        q = p[None, :, :] - origin[:, None, :]
        along = q @ d
        perp2 = np.einsum("nmk,nmk->nm", q, q) - along ** 2
        ok = perp2 <= rho ** 2
        half = np.sqrt(np.maximum(rho ** 2 - perp2, 0.0))
        lo = np.where(ok, np.minimum(lo, along - half), lo)
        hi = np.where(ok, np.maximum(hi, along + half), hi)
    seg = p1 - p0
    length = np.hypot(seg[:, 0], seg[:, 1])
    t = seg / np.maximum(length, 1e-12)[:, None]
    n = np.stack([-t[:, 1], t[:, 0]], axis=1)
    q = origin[:, None, :] - p0[None, :, :]
    s_lo = np.full(rho.shape, -np.inf)
    s_hi = np.full(rho.shape, np.inf)
    for axis_vec, a_lo, a_hi in ((t, np.zeros_like(rho), np.broadcast_to(length, rho.shape)), (n, -rho, rho)):
        base = np.einsum("nmk,mk->nm", q, axis_vec)
        rate = np.broadcast_to(axis_vec @ d, rho.shape)
        flat = np.abs(rate) < 1e-12
        with np.errstate(divide="ignore", invalid="ignore"):
            c1 = (a_lo - base) / rate
            c2 = (a_hi - base) / rate
        inside = (base >= a_lo) & (base <= a_hi)
        s_lo = np.maximum(s_lo, np.where(flat, np.where(inside, -np.inf, np.inf), np.minimum(c1, c2)))
        s_hi = np.minimum(s_hi, np.where(flat, np.where(inside, np.inf, -np.inf), np.maximum(c1, c2)))
    rect = s_hi >= s_lo
    return np.where(rect, np.minimum(lo, s_lo), lo), np.where(rect, np.maximum(hi, s_hi), hi)
