"""Hole fidelity of a printed solid: how well each designed hole came out of the printer.

For a hole (axis point c, unit axis a, design radius r, depth L, all in machine coordinates) the twin
cuts the printed solid with planes perpendicular to a at stations c + t·a, |t| < L/2, densely:

- a vertical hole (axis within float noise of z): one section per stadium slice of each layer the hole's
  depth meets, weighted by the part of the slice inside the depth — exact for the sliced layers (layers
  printed alike are measured once);
- any other hole: `stations` sections at most, placed adaptively — a coarse grid, then intervals whose
  two ends differ by more than 2 % of the largest error area (or in their material) are halved, down to
  0.01 mm — and integrated over the cells between the midpoints of neighbouring stations; the ends are inset by 1e-3 mm.

Each cut is the exact section of the stacked layer prisms: with e1 horizontal and e2 = a × e1 (rising,
e2·z = s = sin of the axis tilt from vertical), the plane point (u, v) has z = c_z + v·s, so layer i fills
the band of v over its slab and, inside it, the pre-image of its XY region. A vertical hole's cut is one
layer's region; a horizontal hole's cut is a stack of rectangles (the staircase).

The bead model is `gcodegen.bead`'s stadium (see twin.printed): volumes and the pin are measured on the
layers' stadium slices (thin prisms following the beads' rounded sides: a vertical hole gets one cut per
slice of every layer), the radial deviation on the full-width `regions` (the beads' bulge).

Measured about the design axis (the origin of each cut), inside the disc of radius R = r + annulus:

- ``vol_inside`` (a): material inside the design cylinder, mm³.
- ``vol_open`` (b): void between r and R connected (in the cut) to the hole's free space — wall
  material missing, open to the hole, mm³. ``vol_error`` = (a) + (b), the hole's error.
- ``vol_sealed`` (c): void between r and R not connected to the hole (sparse-infill cells, gaps behind
  the wall, space outside a wall thinner than the annulus) — reported apart, not hole error.
- ``pin_diameter``: the largest pin (cylinder along the axis) that passes: twice the radius of the
  largest circle in the disc R free of the material of every cut (the material's shadow along the axis).
- ``d_inscribed``: 2 × the smallest distance from the axis to material over the cuts (a pin on the axis).
- ``dev_max`` / ``dev_mean`` / ``dev_mean_abs``: radial deviation ρ(θ) − r along `rays` rays of up to 16
  cuts, on the material closed by a disc of a quarter bead width (slits narrower than half a bead —
  gaps between bridge beads — are not wall); rays reaching R are "open" (``open_fraction``) and left out.
- ``d_fit`` / ``fit_offset``: least-squares (Kåsa) circle through the ray hits, mean over those cuts.
- ``floor``: the same error (a) + (b) of the STL's own faceted wall, when the model is given
  (`faceting_floor`): no print of that STL can do better.
- ``ve_wve``: the paper's eq. 16/22 prediction for the same hole with the layers actually printed,
  2·r·s·h·L (h the mean layer height over the cuts); ``ve_summary``: the value the analysis reported.
- ``layer_min`` / ``layer_max``: the printed layer heights over the hole's depth, mm.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import shapely
from shapely import affinity

from twin.printed import SLICE_EDGES, SLICES, PrintedSolid


@dataclass
class HoleFidelity:
    """One hole's measurements (see the module docstring); lengths in mm, volumes in mm³."""

    name: str
    diameter: float
    depth: float
    tilt_deg: float
    stations: int
    pin_diameter: float
    d_inscribed: float
    d_fit: float
    fit_offset: float
    dev_max: float
    dev_mean: float
    dev_mean_abs: float
    vol_inside: float
    vol_open: float
    vol_sealed: float
    vol_error: float
    floor: float | None
    ve_wve: float
    ve_summary: float | None
    open_fraction: float
    layer_min: float
    layer_max: float
    station_t: list
    error_area_per_station: list

    @property
    def vol_void(self) -> float:
        """The void part of the error, (b) (the name of earlier reports)."""
        return self.vol_open

    def as_dict(self) -> dict:
        out = asdict(self)
        for key, value in out.items():
            if isinstance(value, float):
                out[key] = round(value, 6) if np.isfinite(value) else None  # JSON has no NaN
            elif isinstance(value, list):
                out[key] = [round(float(v), 6) if np.isfinite(v) else None for v in value]
        return out


def plane_basis(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """(e1, e2, s) for unit `axis`: e1 horizontal ⊥ axis, e2 = ±axis × e1 with e2·z = s ≥ 0."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    s = float(np.hypot(a[0], a[1]))
    if s < 1e-9:
        return np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]), 0.0
    e1 = np.array([-a[1], a[0], 0.0]) / s
    e2 = np.cross(a, e1)
    if e2[2] < 0:
        e2 = -e2
    return e1, e2, float(e2[2])


def slabs(solid: PrintedSolid, li: int, sliced: bool) -> list:
    """[(z_lo, z_hi, region)] of layer li: the whole slab with its full-width region, or (sliced) the
    SLICES thin slabs that follow the stadium's rounded sides (PrintedSolid.slice_region)."""
    b, h = float(solid.bottoms[li]), float(solid.heights[li])
    if not sliced:
        return [(b, b + h, solid.regions[li])]
    return [(b + SLICE_EDGES[k] * h, b + SLICE_EDGES[k + 1] * h, solid.slice_region(li, k)) for k in range(SLICES)]


def section(solid: PrintedSolid, point: np.ndarray, axis: np.ndarray, radius: float, sliced: bool = False):
    """Printed material in the plane through `point` ⊥ `axis`, in plane coordinates (u, v), within |u|, |v| ≤ radius.

    sliced: cut the layers' stadium slices (volumes) instead of their full-width `regions` (the bulge).
    Returns (geometry, mean height of the layers met).
    """
    p = np.asarray(point, dtype=np.float64)
    e1, e2, s = plane_basis(axis)
    if radius * s < 1e-4:  # within float noise of vertical: the plane stays inside one layer
        li = solid.layer_at(p[2])
        if li < 0:
            return shapely.Polygon(), float("nan")
        region = next((g for z0, z1, g in slabs(solid, li, sliced) if z0 < p[2] <= z1 + 1e-12), solid.regions[li])
        g = shapely.clip_by_rect(region, p[0] - radius, p[1] - radius, p[0] + radius, p[1] + radius)
        return affinity.translate(g, -p[0], -p[1]), float(solid.heights[li])
    layers = solid.layers_between(p[2] - radius * s, p[2] + radius * s)
    pieces, hs = [], []
    m = np.array([[e1[0], e2[0]], [e1[1], e2[1]]])
    det = np.linalg.det(m)
    for li in layers:
        hs.append(solid.heights[li])
        for z0, z1, region in slabs(solid, li, sliced):
            v_lo = max(-radius, (z0 - p[2]) / s)
            v_hi = min(radius, (z1 - p[2]) / s)
            if v_hi <= v_lo or region.is_empty:
                continue
            corners = np.array([[u, v] for u in (-radius, radius) for v in (v_lo, v_hi)])
            xy = p[:2] + corners @ m.T
            region = shapely.clip_by_rect(region, *xy.min(axis=0) - 1e-6, *xy.max(axis=0) + 1e-6)
            if region.is_empty:
                continue
            if abs(det) > 1e-6:
                inv = np.linalg.inv(m)
                t = -inv @ p[:2]
                g = affinity.affine_transform(region, [inv[0, 0], inv[0, 1], inv[1, 0], inv[1, 1], t[0], t[1]])
                pieces.append(shapely.intersection(g, shapely.box(-radius, v_lo, radius, v_hi)))
            else:  # horizontal axis: the plane meets the slab along one XY line; material = intervals × band
                line = shapely.LineString([p[:2] - radius * e1[:2], p[:2] + radius * e1[:2]])
                parts = shapely.get_parts(shapely.intersection(line, region))
                parts = parts[(shapely.get_type_id(parts) == 1) & ~shapely.is_empty(parts)]
                if not len(parts):
                    continue
                cs, which = shapely.get_coordinates(parts, return_index=True)
                u = (cs - p[:2]) @ e1[:2]
                u0 = np.full(len(parts), np.inf)
                u1 = np.full(len(parts), -np.inf)
                np.minimum.at(u0, which, u)
                np.maximum.at(u1, which, u)
                pieces.extend(shapely.box(u0, v_lo, u1, v_hi))
    geom = shapely.union_all(pieces) if pieces else shapely.Polygon()
    return geom, float(np.mean(hs)) if hs else float("nan")


def _discs(radius: float, outer: float):
    origin = shapely.Point(0.0, 0.0)
    return origin.buffer(radius, quad_segs=128), origin.buffer(outer, quad_segs=128)


def error_areas(material, disc_r, disc_o) -> tuple[float, float, float]:
    """(a) material inside the hole, (b) void open to it, (c) sealed void, mm², of one cut's `material`.

    The free space is disc_o minus the material; its pieces touching the design disc are open to the
    hole, the others sealed (connectivity within the cut)."""
    material = shapely.intersection(material, disc_o) if not material.is_empty else shapely.Polygon()
    inside = shapely.intersection(material, disc_r).area if not material.is_empty else 0.0
    free = shapely.difference(disc_o, material) if not material.is_empty else disc_o
    parts = shapely.get_parts(free)
    parts = parts[shapely.area(parts) > 1e-12]
    if not len(parts):
        return inside, 0.0, 0.0
    core = shapely.buffer(disc_r, -1e-6)
    opened = shapely.intersects(parts, core)
    beyond = shapely.area(shapely.difference(parts, disc_r))
    return inside, float(beyond[opened].sum()), float(beyond[~opened].sum())


def radial_profile(material, outer: float, rays: int, close: float):
    """(rho (rays,), theta (rays,)): distance from the origin to the first material along each ray, NaN
    for a ray reaching `outer` free; the material is first closed by a disc of radius `close` (slits
    narrower than 2·close are not wall)."""
    theta = (np.arange(rays) + 0.5) * 2 * np.pi / rays
    if material.is_empty:
        return np.full(rays, np.nan), theta
    if close > 0:
        material = shapely.buffer(shapely.buffer(material, close, quad_segs=4), -close, quad_segs=4)
    coords = np.zeros((rays, 2, 2))
    coords[:, 1] = np.stack([outer * np.cos(theta), outer * np.sin(theta)], axis=1)
    hits = shapely.intersection(shapely.linestrings(coords), material)
    rho = shapely.distance(shapely.Point(0.0, 0.0), hits)
    return np.where(shapely.is_empty(hits), np.nan, rho), theta


def pin_diameter(shadow, disc_r, disc_o) -> float:
    """Diameter of the largest circle in `disc_o` free of `shadow` (the union of every cut's material),
    among the free pieces that reach the design disc; 0 when none does."""
    free = shapely.difference(disc_o, shadow) if not shadow.is_empty else disc_o
    parts = shapely.get_parts(free)
    parts = parts[shapely.intersects(parts, disc_r) & (shapely.area(parts) > 1e-9)]
    if not len(parts):
        return 0.0
    return float(max(2.0 * shapely.length(shapely.maximum_inscribed_circle(g, 1e-3)) for g in parts))


def fit_circle(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float]:
    """Kåsa least-squares circle through points: (cx, cy, radius); NaNs with fewer than 3 points."""
    if len(x) < 3:
        return float("nan"), float("nan"), float("nan")
    a = np.stack([x, y, np.ones_like(x)], axis=1)
    b = x * x + y * y
    sol, *_ = np.linalg.lstsq(a, b, rcond=None)
    cx, cy = sol[0] / 2, sol[1] / 2
    return float(cx), float(cy), float(np.sqrt(max(sol[2] + cx * cx + cy * cy, 0.0)))


def _vertical_stations(solid: PrintedSolid, cz: float, depth: float):
    """(t (S,), weight (S,), layer (S,), slice (S,)) — one cut per stadium slice of every layer the depth
    meets, at the slice's mid-height (t from the centre), weighted by the part of the slice inside the depth."""
    lo, hi = cz - depth / 2.0, cz + depth / 2.0
    layers = solid.layers_between(lo, hi)
    b = solid.bottoms[layers][:, None] + SLICE_EDGES[None, :-1] * solid.heights[layers][:, None]
    t = solid.bottoms[layers][:, None] + SLICE_EDGES[None, 1:] * solid.heights[layers][:, None]
    weight = np.minimum(t, hi) - np.maximum(b, lo)
    keep = weight > 1e-9
    mid = np.clip((b + t) / 2.0, lo, hi)
    layer = np.broadcast_to(layers[:, None], b.shape)
    piece = np.broadcast_to(np.arange(SLICES)[None, :], b.shape)
    return mid[keep] - cz, weight[keep], layer[keep], piece[keep]


def _adaptive_stations(cut_errors, depth: float, budget: int, inset: float, resolution: float = 0.01):
    """Stations t in [−L/2 + inset, L/2 − inset] and their cut results, refined where the cuts change (module doc).

    cut_errors(ts (n,)) → per t (error area, material area, result); returns (t (S,), results in t order)."""
    inset = min(inset, depth / 4.0)
    coarse = max(3, min(budget // 3, int(np.ceil(depth / 0.5)) + 1))
    ts = np.linspace(-depth / 2.0 + inset, depth / 2.0 - inset, coarse)
    done = dict(zip(ts.tolist(), cut_errors(ts)))
    while len(done) < budget:
        order = sorted(done)
        err = np.array([done[t][0] for t in order])
        mat = np.array([done[t][1] for t in order])
        scale = max(float(err.max()), 1e-6)
        gap = np.diff(order)
        change = np.maximum(np.abs(np.diff(err)), np.abs(np.diff(mat))) / scale
        todo = np.flatnonzero((change > 0.02) & (gap > 2 * resolution))
        if not len(todo):
            break
        todo = todo[np.argsort(-change[todo] * gap[todo], kind="stable")][: budget - len(done)]
        new = (np.asarray(order)[todo] + np.asarray(order)[todo + 1]) / 2.0
        done.update(zip(new.tolist(), cut_errors(new)))
    order = sorted(done)
    return np.array(order), [done[t][2] for t in order]


def _trapezoid_weights(t: np.ndarray, depth: float) -> np.ndarray:
    """(S,) weights over [−L/2, L/2]: each station holds the cell between the midpoints to its neighbours."""
    edges = np.concatenate([[-depth / 2.0], (t[1:] + t[:-1]) / 2.0, [depth / 2.0]])
    return np.diff(edges)


class HorizontalCutter:
    """Cuts of a horizontal hole (axis ⊥ z), on whole arrays: each layer met by the disc of radius R is a
    band [v0, v1] of the cut (v = z − c_z) — or, sliced, SLICES thin bands following the stadium's rounded
    sides — and its material along the cut's line a set of intervals in u, so a cut is boxes (K, 4)
    [u0, v0, u1, v1]: the staircase, exactly.

    bands: (B, 2) v ranges of the sliced bands (the ones the volumes and the free space use); heights (L,)
    the heights of the layers met.
    """

    def __init__(self, solid: PrintedSolid, center, axis, radius: float, depth: float):
        self.center = np.asarray(center, dtype=np.float64)
        self.axis = np.asarray(axis, dtype=np.float64)
        self.e1, _, _ = plane_basis(self.axis)
        self.radius = float(radius)
        cz = self.center[2]
        layers = solid.layers_between(cz - radius, cz + radius)
        self.heights = solid.heights[layers]
        ends = self.center[:2] + np.array([-1.0, 1.0])[:, None] * (depth / 2.0) * self.axis[None, :2]
        lo = ends.min(axis=0) - radius - 1e-3
        hi = ends.max(axis=0) + radius + 1e-3
        self._pieces = {}
        for kind, sliced in (("full", False), ("sliced", True)):
            pieces = []
            for li in layers:
                for z0, z1, region in slabs(solid, li, sliced):
                    v0, v1 = max(z0 - cz, -radius), min(z1 - cz, radius)
                    if v1 > v0 + 1e-9:
                        pieces.append((v0, v1, shapely.clip_by_rect(region, lo[0], lo[1], hi[0], hi[1])))
            self._pieces[kind] = [(v0, v1, self._segments(region)) for v0, v1, region in pieces]
        self.bands = np.array([(v0, v1) for v0, v1, _ in self._pieces["sliced"]], dtype=np.float64).reshape(-1, 2)

    def _segments(self, region) -> np.ndarray:
        """(M, 4) boundary segments [t0, u0, t1, u1] of a region in the cutter's frame (t along the axis, u along e1)."""
        rings = shapely.get_rings(shapely.get_parts(region)) if not region.is_empty else []
        if not len(rings):
            return np.zeros((0, 4))
        xy, ring = shapely.get_coordinates(rings, return_index=True)
        same = ring[1:] == ring[:-1]
        d = xy - self.center[:2]
        t, u = d @ self.axis[:2], d @ self.e1[:2]
        return np.stack([t[:-1][same], u[:-1][same], t[1:][same], u[1:][same]], axis=1)

    def cuts(self, ts, kind: str) -> list:
        """Per station t (S,): (K, 4) boxes [u0, v0, u1, v1] of the `kind` material: "sliced" (the stadium
        slices: volumes, free space, the pin) or "full" (the beads' bulge through the layer: rays).

        The cut's line at t meets each slab's region where it crosses the region's boundary: the crossings
        (half-open in t, so a vertex is met once) sorted along u pair up into the inside intervals."""
        ts = np.asarray(ts, dtype=np.float64)
        R = self.radius
        rows, owner = [], []
        for v0, v1, seg in self._pieces[kind]:
            if not len(seg):
                continue
            t0, u0, t1, u1 = seg[:, 0][None, :], seg[:, 1][None, :], seg[:, 2][None, :], seg[:, 3][None, :]
            tt = ts[:, None]
            hit = (t0 <= tt) != (t1 <= tt)
            station, which = np.nonzero(hit)
            if not len(station):
                continue
            f = (ts[station] - seg[which, 0]) / (seg[which, 2] - seg[which, 0])
            u = seg[which, 1] + f * (seg[which, 3] - seg[which, 1])
            order = np.lexsort((u, station))
            station, u = station[order], u[order]
            a, b = u[0::2], u[1::2]
            st = station[0::2]
            a, b = np.clip(a, -R, R), np.clip(b, -R, R)
            keep = b > a + 1e-12
            rows.append(np.stack([a[keep], np.full(keep.sum(), v0), b[keep], np.full(keep.sum(), v1)], axis=1))
            owner.append(st[keep])
        if not rows:
            return [np.zeros((0, 4)) for _ in ts]
        rows, owner = np.concatenate(rows), np.concatenate(owner)
        order = np.argsort(owner, kind="stable")
        cuts = np.searchsorted(owner[order], np.arange(len(ts) + 1))
        rows = rows[order]
        return [rows[i:j] for i, j in zip(cuts[:-1], cuts[1:])]

    def free_boxes(self, boxes: np.ndarray) -> np.ndarray:
        """(M, 5) free boxes [u0, v0, u1, v1, band] of a cut, ordered by band then u: each band's complement
        of its material (disjoint intervals) in [−R, R]."""
        R, nb = self.radius, len(self.bands)
        band = np.clip(np.searchsorted(self.bands[:, 0], boxes[:, 1] - 1e-9), 0, max(nb - 1, 0))
        every = np.arange(nb)
        start_band = np.concatenate([every, band])
        starts = np.concatenate([np.full(nb, -R), np.clip(boxes[:, 2], -R, R)])
        end_band = np.concatenate([band, every])
        ends = np.concatenate([np.clip(boxes[:, 0], -R, R), np.full(nb, R)])
        o0, o1 = np.lexsort((starts, start_band)), np.lexsort((ends, end_band))
        fb, f0, f1 = start_band[o0], starts[o0], ends[o1]
        ok = f1 > f0 + 1e-9
        fb, f0, f1 = fb[ok], f0[ok], f1[ok]
        return np.stack([f0, self.bands[fb, 0], f1, self.bands[fb, 1], fb], axis=1)


def _quadrant_area(radius: float, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Signed area of the disc of `radius` (at the origin) within [0, x] × [0, y] (x, y may be negative)."""
    sx, sy = np.sign(x), np.sign(y)
    x, y = np.minimum(np.abs(x), radius), np.minimum(np.abs(y), radius)
    xs = np.sqrt(np.maximum(radius * radius - y * y, 0.0))  # beyond xs the circle is below y
    flat = np.minimum(x, xs)
    area = y * flat + np.where(x > xs, _half_chord_integral(radius, x) - _half_chord_integral(radius, xs), 0.0)
    return sx * sy * area


def _box_areas(boxes: np.ndarray, disc) -> np.ndarray:
    """(K,) areas of boxes (K, ≥4) [u0, v0, u1, v1, …] inside the disc about the origin (exact circle of the
    disc's radius)."""
    if not len(boxes):
        return np.zeros(0)
    R = disc.bounds[2]
    u0, v0, u1, v1 = boxes[:, 0], boxes[:, 1], boxes[:, 2], boxes[:, 3]
    return (_quadrant_area(R, u1, v1) - _quadrant_area(R, u0, v1) - _quadrant_area(R, u1, v0) + _quadrant_area(R, u0, v0))


def box_error_areas(cutter: HorizontalCutter, boxes: np.ndarray, disc_r, disc_o) -> tuple[float, float, float]:
    """`error_areas` of a staircase cut given as boxes: (a) in the hole, (b) free space open to it, (c) sealed, mm².

    Free boxes of neighbouring bands connect where their u ranges overlap inside the disc R (at the shared v)."""
    inside = float(_box_areas(boxes, disc_r).sum())
    free = cutter.free_boxes(boxes)
    if not len(free):
        return inside, 0.0, 0.0
    in_o, in_r = _box_areas(free, disc_o), _box_areas(free, disc_r)
    R = cutter.radius
    band = free[:, 4].astype(np.int64)
    # the free boxes of the band above: those ending after our start and starting before our end, inside
    # the chord of the disc R at the shared edge (bands laid end to end on one axis: two searchsorted)
    span = 4.0 * R + 1.0
    key0, key1 = band * span + free[:, 0], band * span + free[:, 2]
    chord = np.sqrt(np.maximum(R * R - free[:, 3] ** 2, 0.0))
    lo_u, hi_u = np.maximum(free[:, 0], -chord), np.minimum(free[:, 2], chord)
    nxt = band + 1
    first = np.searchsorted(key1, nxt * span + lo_u, side="right")
    last = np.searchsorted(key0, nxt * span + hi_u, side="left")
    count = np.where(hi_u > lo_u + 1e-9, np.maximum(last - first, 0), 0)
    src = np.repeat(np.arange(len(free)), count)
    dst = np.repeat(first, count) + (np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count))
    if len(src):  # only bands that meet (a gap in z between two layers cuts the free space)
        meet = np.abs(cutter.bands[band[dst], 0] - cutter.bands[band[src], 1]) < 1e-9
        src, dst = src[meet], dst[meet]
    label = _components(len(free), src, dst)
    opened = np.isin(label, np.unique(label[in_r > 1e-12]))
    beyond = in_o - in_r
    return inside, float(beyond[opened].sum()), float(beyond[~opened].sum())


def _components(n: int, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """(n,) component label of each node of the undirected graph with edges src–dst (label propagation)."""
    label = np.arange(n)
    while len(src):
        low = np.minimum(label[src], label[dst])
        new = label.copy()
        np.minimum.at(new, src, low)
        np.minimum.at(new, dst, low)
        new = new[new]  # jump to the label's label
        if np.array_equal(new, label):
            break
        label = new
    return label


def box_rays(boxes: np.ndarray, outer: float, rays: int, close: float):
    """`radial_profile` of boxes: gaps narrower than 2·close between boxes of one band are closed first;
    the first hit of each ray by the slab method. Returns (rho (rays,), theta (rays,))."""
    theta = (np.arange(rays) + 0.5) * 2 * np.pi / rays
    if not len(boxes):
        return np.full(rays, np.nan), theta
    order = np.lexsort((boxes[:, 0], boxes[:, 1]))
    b = boxes[order].copy()
    same = (np.abs(b[1:, 1] - b[:-1, 1]) < 1e-9) & (b[1:, 0] - b[:-1, 2] < 2 * close)
    b[:-1, 2] = np.where(same, np.maximum(b[:-1, 2], b[1:, 0]), b[:-1, 2])  # bridge the slit to the next box
    d = np.stack([np.cos(theta), np.sin(theta)], axis=1)[:, None, :]  # (rays, 1, 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = b[None, :, 0:2] / d
        t2 = b[None, :, 2:4] / d
    near = np.nanmax(np.minimum(t1, t2), axis=2)
    far = np.nanmin(np.maximum(t1, t2), axis=2)
    hit = (far >= np.maximum(near, 0.0)) & (np.maximum(near, 0.0) <= outer)
    rho = np.where(hit, np.maximum(near, 0.0), np.inf).min(axis=1)
    return np.where(np.isfinite(rho), rho, np.nan), theta


def boxes_geometry(boxes: np.ndarray):
    """The union of boxes (K, ≥4) [u0, v0, u1, v1, …] as one geometry."""
    if not len(boxes):
        return shapely.Polygon()
    return shapely.union_all(shapely.box(boxes[:, 0], boxes[:, 1], boxes[:, 2], boxes[:, 3]))


def shadow_boxes(cuts: list) -> np.ndarray:
    """Per band the 1-D union of every cut's intervals: the material a pin along the axis meets, (K, 4)."""
    allb = np.concatenate([c for c in cuts if len(c)]) if any(len(c) for c in cuts) else np.zeros((0, 4))
    out = []
    for v0 in np.unique(np.round(allb[:, 1], 9)):
        band = allb[np.abs(allb[:, 1] - v0) < 1e-9]
        band = band[np.argsort(band[:, 0], kind="stable")]
        start, end, v1 = band[0, 0], band[0, 2], band[0, 3]
        for u0, _, u1, _ in band[1:]:
            if u0 > end + 1e-9:
                out.append((start, v0, end, v1))
                start, end = u0, u1
            else:
                end = max(end, u1)
        out.append((start, v0, end, v1))
    return np.array(out, dtype=np.float64).reshape(-1, 4)


#: an axis whose ends differ in height by less than this (mm) over the hole's depth is measured as
#: horizontal (exact staircase boxes) rather than by the far slower tilted sections
HORIZONTAL_DRIFT = 1e-3


def measure_holes(solid: PrintedSolid, centers, axes, diameters, depths, names=None, ve_summary=None,
                  stations: int = 128, rays: int = 180, annulus: float = 0.5, floors=None) -> list[HoleFidelity]:
    """Fidelity of each hole; centers, axes (H, 3), diameters, depths (H,) in machine coordinates (module doc).

    stations: most cuts per non-vertical hole (vertical holes: one per layer); floors: optional (H,) faceting
    floors (mm³, `faceting_floor`) carried into the result.
    """
    centers = np.atleast_2d(np.asarray(centers, dtype=np.float64))
    axes = np.atleast_2d(np.asarray(axes, dtype=np.float64))
    diameters = np.atleast_1d(np.asarray(diameters, dtype=np.float64))
    depths = np.atleast_1d(np.asarray(depths, dtype=np.float64))
    width = float(np.median(solid.widths)) if len(solid.widths) else 0.45
    out = []
    for i in range(len(centers)):
        a = axes[i] / np.linalg.norm(axes[i])
        r, depth = diameters[i] / 2.0, depths[i]
        outer = r + annulus
        _, _, s = plane_basis(a)
        disc_r, disc_o = _discs(r, outer)
        if outer * s < 1e-4:
            cuts = _vertical_cuts(solid, centers[i], depth, disc_r, disc_o, rays, width)
        elif abs(a[2]) * depth < HORIZONTAL_DRIFT:  # a fitted axis is never exactly level
            level = np.array([a[0], a[1], 0.0]) / np.hypot(a[0], a[1])
            cuts = _horizontal_cuts(solid, centers[i], level, depth, disc_r, disc_o, rays, width, stations)
        else:
            cuts = _tilted_cuts(solid, centers[i], a, depth, disc_r, disc_o, rays, width, stations)
        out.append(_summarise(str(names[i]) if names is not None else f"H{i + 1}", diameters[i], depth, s, cuts,
                              None if ve_summary is None or ve_summary[i] is None else float(ve_summary[i]),
                              None if floors is None or floors[i] is None else float(floors[i])))
    return out


class _Cuts(dict):
    """What the three cut paths hand to `_summarise`: arrays t, weight, inside, opened, sealed, height (S,);
    d_axis (float), pin (float); rho (P, rays), theta (rays,) of the picked cuts."""


def _picks(err: np.ndarray) -> np.ndarray:
    """Indices of up to 16 evenly spread cuts and the 4 worst, for the radial profiles."""
    picks = np.unique(np.linspace(0, len(err) - 1, min(16, len(err))).round().astype(int))
    return np.union1d(picks, np.argsort(-err, kind="stable")[:4])


def _polygon_cuts(ts, weights, results, disc_r, disc_o, rays, width) -> _Cuts:
    """_Cuts of the polygon paths: results per station (inside, opened, sealed, full material, height)."""
    outer = disc_o.bounds[2]
    arr = np.array([x[:3] for x in results], dtype=np.float64).reshape(-1, 3)
    fulls = [shapely.intersection(x[3], disc_o) for x in results]
    origin = shapely.Point(0.0, 0.0)
    d_axis = [2.0 * float(shapely.distance(origin, g)) for g in fulls if not g.is_empty]
    err = arr[:, 0] + arr[:, 1]
    unique = {}  # alike cuts (layers printed alike) measured once
    for k, g in enumerate(fulls):
        unique.setdefault(shapely.to_wkb(g), k)
    profiles, done = [], {}
    for k in _picks(err) if len(ts) else []:
        key = shapely.to_wkb(fulls[k])
        if key not in done:
            done[key] = radial_profile(shapely.simplify(fulls[k], 1e-4), outer, rays, width / 4.0)
        profiles.append(done[key])
    # the pin meets the stadium slices where the cuts have them (tilted), else the bulge (vertical: exact)
    pins = [shapely.intersection(results[k][5], disc_o) if len(results[k]) > 5 else fulls[k] for k in unique.values()]
    return _Cuts(t=np.asarray(ts), weight=np.asarray(weights), inside=arr[:, 0], opened=arr[:, 1], sealed=arr[:, 2],
                 height=np.array([x[4] for x in results], dtype=np.float64),
                 d_axis=min(d_axis) if d_axis else float("nan"),
                 pin=pin_diameter(shapely.union_all(pins), disc_r, disc_o) if len(ts) else float("nan"),
                 rho=np.array([p[0] for p in profiles]).reshape(-1, rays), theta=(np.arange(rays) + 0.5) * 2 * np.pi / rays)


def _vertical_cuts(solid, center, depth, disc_r, disc_o, rays, width) -> _Cuts:
    """One cut per stadium slice of every layer the depth meets (module doc): each layer's region is clipped
    to the disc's box once, and layers printed alike (same material in the box, same height) are measured
    once per slice."""
    outer = disc_o.bounds[2]
    ts, weights, layers, pieces = _vertical_stations(solid, float(center[2]), depth)
    x, y = float(center[0]), float(center[1])
    bounds = (x - outer, y - outer, x + outer, y + outer)
    fulls = {}
    for li in np.unique(layers).tolist():
        full = affinity.translate(shapely.clip_by_rect(solid.regions[li], *bounds), -x, -y)
        fulls[li] = (full, shapely.to_wkb(full), float(solid.heights[li]))
    results, seen = [], {}
    for li, k in zip(layers.tolist(), pieces.tolist()):
        full, wkb, h = fulls[li]
        key = (wkb, h, k)
        if key not in seen:
            sliced = affinity.translate(solid.slice_region_in(li, k, bounds), -x, -y)
            seen[key] = (*error_areas(sliced, disc_r, disc_o), full, h)
        results.append(seen[key])
    return _polygon_cuts(ts, weights, results, disc_r, disc_o, rays, width)


def _tilted_cuts(solid, center, a, depth, disc_r, disc_o, rays, width, stations) -> _Cuts:
    """Adaptive cuts of a tilted hole (neither vertical nor horizontal), each an exact polygon section."""
    outer = disc_o.bounds[2]

    def cut_errors(ts):
        out = []
        for t in ts:
            point = center + t * a
            sliced, h = section(solid, point, a, outer, sliced=True)
            full, _ = section(solid, point, a, outer)
            inside, opened, sealed = error_areas(sliced, disc_r, disc_o)
            out.append((inside + opened, sliced.area, (inside, opened, sealed, full, h, sliced)))
        return out

    ts, results = _adaptive_stations(cut_errors, depth, max(int(stations), 3), width / 2.0)
    return _polygon_cuts(ts, _trapezoid_weights(ts, depth), results, disc_r, disc_o, rays, width)


def _horizontal_cuts(solid, center, a, depth, disc_r, disc_o, rays, width, stations) -> _Cuts:
    """Adaptive cuts of a horizontal hole as boxes (HorizontalCutter)."""
    outer = disc_o.bounds[2]
    cutter = HorizontalCutter(solid, center, a, outer, depth)
    h_mean = float(np.mean(cutter.heights)) if len(cutter.heights) else float("nan")

    def cut_errors(ts):
        out = []
        for boxes in cutter.cuts(ts, "sliced"):
            inside, opened, sealed = box_error_areas(cutter, boxes, disc_r, disc_o)
            area = float(np.sum((boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])))
            out.append((inside + opened, area, (inside, opened, sealed, boxes)))
        return out

    ts, results = _adaptive_stations(cut_errors, depth, max(int(stations), 3), width / 2.0)
    arr = np.array([x[:3] for x in results], dtype=np.float64).reshape(-1, 3)
    sliced = [x[3] for x in results]
    fulls = cutter.cuts(ts, "full")
    err = arr[:, 0] + arr[:, 1]
    profiles = [box_rays(fulls[k], outer, rays, width / 4.0) for k in _picks(err)]
    nearest = [_box_distance(f) for f in fulls if len(f)]
    return _Cuts(t=ts, weight=_trapezoid_weights(ts, depth), inside=arr[:, 0], opened=arr[:, 1], sealed=arr[:, 2],
                 height=np.full(len(ts), h_mean), layer_range=(float(cutter.heights.min()), float(cutter.heights.max()))
                 if len(cutter.heights) else (float("nan"),) * 2, d_axis=2.0 * min(nearest) if nearest else float("nan"),
                 pin=pin_diameter(boxes_geometry(shadow_boxes(sliced)), disc_r, disc_o),
                 rho=np.array([p[0] for p in profiles]).reshape(-1, rays), theta=(np.arange(rays) + 0.5) * 2 * np.pi / rays)


def _box_distance(boxes: np.ndarray) -> float:
    """Distance from the origin to the nearest of the boxes (K, 4)."""
    du = np.maximum(np.maximum(boxes[:, 0], -boxes[:, 2]), 0.0)
    dv = np.maximum(np.maximum(boxes[:, 1], -boxes[:, 3]), 0.0)
    return float(np.hypot(du, dv).min())


def _summarise(name, diameter, depth, s, cuts: _Cuts, ve_summary, floor) -> HoleFidelity:
    """A HoleFidelity from a hole's cuts."""
    r = diameter / 2.0
    nan = float("nan")
    tilt = float(np.degrees(np.arcsin(min(s, 1.0))))
    ts, w = cuts["t"], cuts["weight"]
    if not len(ts):
        return HoleFidelity(name, float(diameter), float(depth), tilt, 0, nan, nan, nan, nan,
                            nan, nan, nan, 0.0, 0.0, 0.0, 0.0, floor, 0.0, ve_summary, nan, nan, nan, [], [])
    err = cuts["inside"] + cuts["opened"]
    rho, theta = cuts["rho"], cuts["theta"]
    devs, fits, offs = [], [], []
    for row in rho:
        ok = ~np.isnan(row)
        devs.append(row[ok] - r)
        cx, cy, rr = fit_circle(row[ok] * np.cos(theta[ok]), row[ok] * np.sin(theta[ok]))
        fits.append(2 * rr)
        offs.append(np.hypot(cx, cy))
    dv = np.concatenate(devs) if devs else np.zeros(0)
    hs = cuts["height"]
    ok_h = np.isfinite(hs)
    h_mean = float(np.average(hs[ok_h], weights=w[ok_h])) if ok_h.any() and w[ok_h].sum() > 0 else nan
    return HoleFidelity(
        name=name,
        diameter=float(diameter),
        depth=float(depth),
        tilt_deg=tilt,
        stations=int(len(ts)),
        pin_diameter=float(cuts["pin"]),
        d_inscribed=float(cuts["d_axis"]),
        d_fit=float(np.nanmean(fits)) if np.isfinite(fits).any() else nan,
        fit_offset=float(np.nanmean(offs)) if np.isfinite(offs).any() else nan,
        dev_max=float(np.max(np.abs(dv))) if len(dv) else nan,
        dev_mean=float(np.mean(dv)) if len(dv) else nan,
        dev_mean_abs=float(np.mean(np.abs(dv))) if len(dv) else nan,
        vol_inside=float(cuts["inside"] @ w),
        vol_open=float(cuts["opened"] @ w),
        vol_sealed=float(cuts["sealed"] @ w),
        vol_error=float(err @ w),
        floor=floor,
        ve_wve=float(2.0 * r * s * depth * h_mean) if s > 0 and np.isfinite(h_mean) else 0.0,
        ve_summary=ve_summary,
        open_fraction=float(np.isnan(rho).mean()) if rho.size else nan,
        layer_min=cuts["layer_range"][0] if "layer_range" in cuts else (float(hs[ok_h].min()) if ok_h.any() else nan),
        layer_max=cuts["layer_range"][1] if "layer_range" in cuts else (float(hs[ok_h].max()) if ok_h.any() else nan),
        station_t=[float(t) for t in ts],
        error_area_per_station=[float(e) for e in err],
    )


def faceting_floor(triangles, center, axis, diameter: float, depth: float, annulus: float = 0.5, cuts: int = 5) -> float:
    """Error (a) + (b) of the model's own wall, mm³: the faceted STL (triangles (F, 3, 3), same frame as the
    hole) cut at the midpoints of `cuts` equal cells of the depth (5: at ±0.4, ±0.2, 0 × L), measured like a
    print (error_areas) and integrated over the depth (midpoint rule). A polygon inscribed in the circle
    gives ≈ (π r² − n/2·r²·sin(2π/n))·L; a hole that crosses open space (a slot, a bearing pocket) needs
    cuts about a layer apart to see how much of its depth is open."""
    tri = np.asarray(triangles, dtype=np.float64)
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    e1, e2, _ = plane_basis(a)
    if abs(a[2]) > 0.999:
        e1, e2 = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    r = diameter / 2.0
    disc_r, disc_o = _discs(r, r + annulus)
    total = []
    for t in np.linspace(-0.5 + 0.5 / cuts, 0.5 - 0.5 / cuts, cuts) * depth + 1e-4 * math.pi:  # off the round numbers vertex rings lie on
        p = np.asarray(center, dtype=np.float64) + t * a
        g = mesh_section(tri, p, a, e1, e2)
        inside, opened, _ = error_areas(g, disc_r, disc_o)
        total.append(inside + opened)
    return float(np.mean(total) * depth)


def mesh_section(triangles: np.ndarray, point, normal, e1, e2):
    """The solid's cut by the plane through `point` ⊥ `normal`, in its (e1, e2) coordinates (even–odd of the
    closed loops of the cut segments); triangles (F, 3, 3)."""
    d = (triangles - point) @ normal
    above = d > 0
    n_above = above.sum(axis=1)
    cross = (n_above == 1) | (n_above == 2)
    tri, dd, ab = triangles[cross], d[cross], above[cross]
    # the lone vertex (the one on its own side) and the two others, in order
    lone = np.where(ab.sum(axis=1) == 1, np.argmax(ab, axis=1), np.argmin(ab, axis=1))
    rows = np.arange(len(tri))
    pts = []
    for k in (1, 2):
        j = (lone + k) % 3
        # each crossing edge interpolated from its lower end to its upper one, so that the two facets of
        # an edge compute the same point to the bit (the loops close)
        up = np.where(ab[rows, lone], lone, j)
        dn = np.where(ab[rows, lone], j, lone)
        f = dd[rows, dn] / (dd[rows, dn] - dd[rows, up])
        pts.append(tri[rows, dn] + f[:, None] * (tri[rows, up] - tri[rows, dn]))
    seg = np.stack(pts, axis=1) - point  # (K, 2, 3)
    uv = np.stack([seg @ e1, seg @ e2], axis=2)
    lines = shapely.linestrings(uv)
    faces = shapely.get_parts(shapely.polygonize(shapely.get_parts(shapely.union_all(lines))))
    if not len(faces):
        return shapely.Polygon()
    loops = shapely.polygons(shapely.get_exterior_ring(faces))
    out = loops[0]
    for g in loops[1:]:
        out = shapely.symmetric_difference(out, g)
    return out


def _half_chord_integral(radius: float, x):
    """∫_0^x √(r² − y²) dy for arrays x (held at ±π r²/4 beyond ±r)."""
    x = np.clip(np.asarray(x, dtype=np.float64), -radius, radius)
    return (x * np.sqrt(np.maximum(radius * radius - x * x, 0.0)) + radius * radius * np.arcsin(x / radius)) / 2.0


def staircase_error_area(radius: float, bottoms, tops, center_z: float, recess=None) -> float:
    """Closed-form error area per unit length of a horizontal cylinder hole printed on layers (mm²).

    Slicer model (PrusaSlicer's and ours): each layer's outline is the model sliced at the layer's
    mid-height z_m, held through the slab; the design half-width at height z is w(z) = √(r² − (z − z_c)²)
    (0 outside the circle). The printed void's half-width through the slab is w(z_m) + ρ, ρ the free
    wall's recess (`recess`: None — the stadium bead's mean recess (h/2)(1 − π/4) of each layer, as the twin;
    0 — the paper's prism bead; or (L,) per layer); a layer whose mid-height misses the circle is solid.
    The error is Σ_layers ∫_slab 2|w(z) − c| dz, c the printed half-width, in closed form with
    W(x) = ∫_0^x √(r² − y²) dy = (x√(r² − x²) + r² asin(x/r))/2, split where w(z) = c (z − z_c = ±√(r² − c²)).
    """
    b = np.asarray(bottoms, dtype=np.float64) - center_z
    t = np.asarray(tops, dtype=np.float64) - center_z
    h = t - b
    rho = h / 2.0 * (1.0 - np.pi / 4.0) if recess is None else np.broadcast_to(np.asarray(recess, dtype=np.float64), b.shape)
    m = (b + t) / 2.0
    c = np.where(np.abs(m) < radius, np.sqrt(np.maximum(radius * radius - m * m, 0.0)) + rho, 0.0)
    xs = np.sqrt(np.maximum(radius * radius - c * c, 0.0))  # w ≥ c on |x| ≤ xs (none when c ≥ r)
    lo, hi = np.maximum(b, -xs), np.minimum(t, xs)
    wide_len = np.maximum(hi - lo, 0.0)
    wide_w = np.where(hi > lo, _half_chord_integral(radius, hi) - _half_chord_integral(radius, lo), 0.0)
    total_w = _half_chord_integral(radius, t) - _half_chord_integral(radius, b)
    wide = wide_w - c * wide_len  # ∫ (w − c) where the design is wider than the print
    narrow = c * (h - wide_len) - (total_w - wide_w)  # ∫ (c − w) elsewhere in the slab
    total = float(np.sum(wide + narrow))
    return 2.0 * total
