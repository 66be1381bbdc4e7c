"""An independent yardstick of print quality: the beads a G-code lays, rasterised against the true slice.

Imports nothing from holeopt, gcodegen or twin. Any slicer's G-code (ours, PrusaSlicer, CuraEngine) is read
with a small reader of its own (G0/G1 X Y Z E, G92 E, M82/M83, ;TYPE: comments); each extrusion move is a
bead whose width comes from its E alone, the same way for every slicer: the extruded volume
E · π d²/4 over the move's length is a stadium cross-section of the layer's height h (a w × h rectangle
with semicircular ends, area (w − h)·h + π h²/4), so w = A/h + h (1 − π/4). ;WIDTH: comments are not
used (Cura writes none). Beads are stadiums (capsules) in the plane: every pixel centre within w/2 of
the move's segment is covered by it.

The true slice is the STL's section at the layer's mid height (the STL resting on z = 0, in the STL's
own orientation: slice every slicer's G-code of the same STL with `--orient keep`), shifted in XY so
that the centre of its bounding box meets the centre of the bounding box of the G-code's extrusions
(every slicer centres the part on the bed).

Measures per G-code (summed over the layers compared):

* must-be-solid area: the slice within `band` (0.85 mm: two perimeters) of its boundary, plus the
  regions narrower than 1.8 mm (the slice minus its opening by 0.9 mm), plus the skins (where the slice
  is not covered by every slice within `top` above or `bottom` below it);
* gap: the fraction of the must-be-solid area no bead covers, overall, in the narrow regions, and
  in the band (0.85 mm into the material) around holes under 5 mm across;
* over-fill: bead area outside the slice, and area covered by two or more paths (a path's own
  segments count once), both as a fraction of the slice area.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field

import numpy as np
import shapely
from stl import mesh as stl_mesh

GRID = 0.025  # mm per pixel
BAND = 0.85  # mm, two perimeters
NARROW = 1.8  # mm, regions narrower than this
SMALL_HOLE = 5.0  # mm, holes under this across
EDGE_TOLERANCE = 0.001  # mm a bead's edge may be short of a pixel centre (G-code's 3 decimals, E's 5)
SKIP_TYPES = ("skirt", "brim", "custom")  # ;TYPE: names (lower case, any part) that are not the part

_WORD = re.compile(r"([GMXYZEF])(-?\d*\.?\d+)")


@dataclass
class Beads:
    """The extrusion moves of one layer: (S, 2, 2) segments, (S,) widths, (S,) path ids."""

    z: float
    height: float
    segments: np.ndarray
    widths: np.ndarray
    path: np.ndarray


def read_gcode(path, filament_diameter: float = 1.75) -> list[Beads]:
    """The layers of a G-code file as Beads (layers by the Z their extrusions print at; skirt, brim and
    what comes before the first layer marker (;LAYER_CHANGE or ;LAYER:) left out). Absolute XY assumed (G90), E relative or absolute (M83 / M82, G92 E resets)."""
    area_f = math.pi * filament_diameter**2 / 4.0
    x = y = z = e = 0.0
    relative_e = False
    skip = True  # the start G-code (purge lines) until the first layer marker
    path_id = 0
    extruding = False
    rows: list[tuple[float, float, float, float, float, float, int]] = []  # z, x0, y0, x1, y1, de, path
    with open(path, encoding="utf-8", errors="replace") as handle:
        for raw in handle:
            if raw.startswith(";"):
                if raw.startswith((";LAYER_CHANGE", ";LAYER:")) and path_id == 0:
                    skip = False
                    path_id = 1
                elif raw.startswith(";TYPE:") and path_id:
                    name = raw[6:].strip().lower()
                    skip = any(t in name for t in SKIP_TYPES)
                    path_id += 1
                continue
            code = raw.split(";", 1)[0]
            if not code:
                continue
            head = code[:4]
            if head.startswith(("G1 ", "G0 ", "G1\t", "G0\t")):
                words = dict(_WORD.findall(code[2:]))
                nx = float(words["X"]) if "X" in words else x
                ny = float(words["Y"]) if "Y" in words else y
                if "Z" in words:
                    z = float(words["Z"])
                de = 0.0
                if "E" in words:
                    ev = float(words["E"])
                    de = ev if relative_e else ev - e
                    e = e + ev if relative_e else ev
                moved = nx != x or ny != y
                if de > 0 and moved:
                    if not extruding:
                        path_id += 1
                    extruding = True
                    if not skip:
                        rows.append((z, x, y, nx, ny, de, path_id))
                elif moved:
                    extruding = False
                x, y = nx, ny
            elif head.startswith("G92"):
                words = dict(_WORD.findall(code[3:]))
                if "E" in words:
                    e = float(words["E"])
            elif head.startswith("M83"):
                relative_e = True
            elif head.startswith("M82"):
                relative_e = False
    if not rows:
        return []
    data = np.array(rows)
    zs = np.round(data[:, 0], 4)
    levels = np.unique(zs)
    heights = np.diff(np.r_[0.0, levels])
    seg = data[:, 1:5].reshape(-1, 2, 2)
    length = np.hypot(*(seg[:, 1] - seg[:, 0]).T)
    layer = np.searchsorted(levels, zs)
    h = heights[layer]
    area = data[:, 5] * area_f / np.maximum(length, 1e-9)
    width = area / h + h * (1.0 - math.pi / 4.0)
    out = []
    for k, level in enumerate(levels):
        sel = layer == k
        out.append(Beads(float(level), float(heights[k]), seg[sel], width[sel], data[sel, 6].astype(np.int64)))
    return out


def read_triangles(path) -> np.ndarray:
    """(F, 3, 3) facet corners of an STL, resting on z = 0, mm."""
    tris = np.asarray(stl_mesh.Mesh.from_file(os.fspath(path), calculate_normals=False).vectors, dtype=np.float64)
    tris = tris - np.array([0.0, 0.0, tris[:, :, 2].min()])
    return tris


def section(tris: np.ndarray, z: float):
    """The (Multi)Polygon of the section of triangles (F, 3, 3) by the plane at height z (even-odd)."""
    d = tris[:, :, 2] - z
    if np.any(d == 0.0):
        return section(tris, z + 1e-7)
    below = d < 0
    cut = below.any(axis=1) & ~below.all(axis=1)
    t = tris[cut]
    b = below[cut]
    points = []
    for i, j in ((0, 1), (1, 2), (2, 0)):
        cross = b[:, i] != b[:, j]
        a, c = t[cross, i], t[cross, j]
        lo = np.where((a[:, 2] < c[:, 2])[:, None], a, c)  # canonical: from the lower end, so shared edges agree
        hi = np.where((a[:, 2] < c[:, 2])[:, None], c, a)
        s = (z - lo[:, 2]) / (hi[:, 2] - lo[:, 2])
        p = lo[:, :2] + s[:, None] * (hi[:, :2] - lo[:, :2])
        full = np.full((len(t), 2), np.nan)
        full[cross] = p
        points.append(full)
    stacked = np.stack(points, axis=1)  # (n, 3, 2), one nan row each
    ok = ~np.isnan(stacked[:, :, 0])
    pairs = stacked[ok].reshape(-1, 2, 2)
    lines = shapely.multilinestrings(pairs)
    return shapely.make_valid(shapely.build_area(shapely.node(lines)))


def _grid_origin(lo: float, grid: float) -> float:
    """First pixel centre, 1 mm below `lo`, half a pixel off the grid's multiples: walls at round
    coordinates (most parts' flat faces) would otherwise run through a row of pixel centres, and a
    bead whose edge is on the wall would cover them or not by its E's last digit."""
    return math.floor((lo - 1.0) / grid) * grid + grid / 2.0


def _mask(geom, x0: float, y0: float, nx: int, ny: int, grid: float = GRID) -> np.ndarray:
    """(ny, nx) bool: pixel centres (x0 + i·grid, y0 + j·grid) inside `geom` (even-odd scanline fill of all
    its rings at once)."""
    out = np.zeros((ny, nx), dtype=bool)
    if geom is None or geom.is_empty:
        return out
    rings = shapely.get_rings(shapely.get_parts(geom))
    coords, index = shapely.get_coordinates(rings, return_index=True)
    same = index[1:] == index[:-1]
    a, b = coords[:-1][same], coords[1:][same]
    ya, yb = (a[:, 1] - y0) / grid, (b[:, 1] - y0) / grid
    lo, hi = np.minimum(ya, yb), np.maximum(ya, yb)
    first = np.ceil(lo).astype(np.int64)
    last = np.ceil(hi).astype(np.int64) - 1  # half-open rows
    n = np.maximum(last - first + 1, 0)
    if n.sum() == 0:
        return out
    edge = np.repeat(np.arange(len(a)), n)
    row = first[edge] + np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)
    t = (row - ya[edge]) / (yb[edge] - ya[edge])
    x = ((a[edge, 0] + t * (b[edge, 0] - a[edge, 0])) - x0) / grid
    order = np.lexsort((x, row))
    row, x = row[order], x[order]
    start, stop = row[0::2], row[1::2]
    assert np.array_equal(start, stop), "odd crossings"
    c0 = np.clip(np.ceil(x[0::2]), 0, nx).astype(np.int64)
    c1 = np.clip(np.floor(x[1::2]) + 1, 0, nx).astype(np.int64)
    ok = (start >= 0) & (start < ny) & (c1 > c0)
    diff = np.zeros((ny, nx + 1), dtype=np.int32)
    np.add.at(diff, (start[ok], c0[ok]), 1)
    np.add.at(diff, (start[ok], c1[ok]), -1)
    return np.cumsum(diff[:, :nx], axis=1) > 0


def coverage(beads: Beads, x0: float, y0: float, nx: int, ny: int, grid: float = GRID,
             chunk: int = 4_000_000) -> np.ndarray:
    """(ny, nx) int: 0 where no bead covers a pixel centre (x0 + i·grid, y0 + j·grid), 1 where beads of one
    path do, 2 where beads of two or more paths do."""
    seg, r = beads.segments, beads.widths / 2.0
    keep = np.isfinite(r) & (r > 0)
    seg, r, pid = seg[keep], r[keep], beads.path[keep]
    lo = np.minimum(seg[:, 0], seg[:, 1]) - r[:, None]
    hi = np.maximum(seg[:, 0], seg[:, 1]) + r[:, None]
    i0 = np.clip(np.ceil((lo[:, 0] - x0) / grid), 0, nx).astype(np.int64)
    i1 = np.clip(np.floor((hi[:, 0] - x0) / grid), -1, nx - 1).astype(np.int64)
    j0 = np.clip(np.ceil((lo[:, 1] - y0) / grid), 0, ny).astype(np.int64)
    j1 = np.clip(np.floor((hi[:, 1] - y0) / grid), -1, ny - 1).astype(np.int64)
    wx, wy = np.maximum(i1 - i0 + 1, 0), np.maximum(j1 - j0 + 1, 0)
    count = wx * wy
    lowest = np.full(nx * ny, np.iinfo(np.int64).max)
    highest = np.full(nx * ny, -1)
    bounds = np.r_[0, np.cumsum(count)]
    start = 0
    while start < len(seg):
        stop = int(np.searchsorted(bounds, bounds[start] + chunk, side="right")) - 1
        stop = max(stop, start + 1)
        sel = slice(start, stop)
        c = count[sel]
        total = int(c.sum())
        if total:
            k = np.repeat(np.arange(start, stop), c)
            local = np.arange(total) - np.repeat(bounds[start:stop] - bounds[start], c)
            ix = i0[k] + local % wx[k]
            iy = j0[k] + local // wx[k]
            px, py = x0 + ix * grid, y0 + iy * grid
            a, b = seg[k, 0], seg[k, 1]
            ab = b - a
            ll = (ab**2).sum(axis=1)
            t = np.clip(((px - a[:, 0]) * ab[:, 0] + (py - a[:, 1]) * ab[:, 1]) / np.maximum(ll, 1e-18), 0.0, 1.0)
            dx, dy = px - (a[:, 0] + t * ab[:, 0]), py - (a[:, 1] + t * ab[:, 1])
            inside = dx * dx + dy * dy <= (r[k] + EDGE_TOLERANCE) ** 2
            pixel, owner = iy[inside] * nx + ix[inside], pid[k][inside]
            # path ids never decrease along the segments (file order), so the last write is the highest
            # id and the last write of the reversed arrays the lowest (no ufunc.at, 10x faster)
            highest[pixel] = owner
            first = np.full(nx * ny, np.iinfo(np.int64).max)
            first[pixel[::-1]] = owner[::-1]
            np.minimum(lowest, first, out=lowest)
        start = stop
    count = (highest >= 0).astype(np.int32) + (highest > lowest)
    return count.reshape(ny, nx)


def small_hole_band(geom, band: float = BAND, small: float = SMALL_HOLE):
    """The material within `band` of the holes of `geom` whose bounding box is under `small` across."""
    rings = []
    for poly in getattr(geom, "geoms", [geom]):
        if poly.geom_type != "Polygon":
            continue
        for ring in poly.interiors:
            x0, y0, x1, y1 = ring.bounds
            if max(x1 - x0, y1 - y0) < small:
                rings.append(shapely.Polygon(ring))
    if not rings:
        return shapely.Polygon()
    holes = shapely.union_all(rings)
    return shapely.intersection(shapely.difference(holes.buffer(band), holes), geom)


@dataclass
class Tally:
    """Pixel counts summed over layers (each pixel GRID² mm²)."""

    slice_px: int = 0
    solid_px: int = 0
    solid_gap: int = 0
    narrow_px: int = 0
    narrow_gap: int = 0
    hole_px: int = 0
    hole_gap: int = 0
    outside_px: int = 0
    double_px: int = 0
    layers: int = 0
    per_layer: list = field(default_factory=list)

    def add(self, other: "Tally") -> None:
        for name in ("slice_px", "solid_px", "solid_gap", "narrow_px", "narrow_gap", "hole_px", "hole_gap",
                     "outside_px", "double_px", "layers"):
            setattr(self, name, getattr(self, name) + getattr(other, name))

    def summary(self) -> dict:
        def frac(a, b):
            return a / b if b else float("nan")

        return {
            "layers": self.layers,
            "slice_mm2": self.slice_px * GRID**2,
            "gap_solid": frac(self.solid_gap, self.solid_px),
            "gap_narrow": frac(self.narrow_gap, self.narrow_px),
            "gap_holes": frac(self.hole_gap, self.hole_px),
            "narrow_mm2": self.narrow_px * GRID**2,
            "hole_band_mm2": self.hole_px * GRID**2,
            "outside": frac(self.outside_px, self.slice_px),
            "double": frac(self.double_px, self.slice_px),
        }


def compare_layer(beads: Beads, outline, skin, shift: np.ndarray, grid: float = GRID) -> Tally:
    """Tally of one layer: `outline` the true slice, `skin` its skin part (both in STL XY); beads
    are moved by -shift into the STL frame."""
    moved = Beads(beads.z, beads.height, beads.segments - shift, beads.widths, beads.path)
    x0, y0, x1, y1 = outline.bounds
    x0, y0 = _grid_origin(x0, grid), _grid_origin(y0, grid)
    nx, ny = int((x1 + 1.0 - x0) / grid) + 1, int((y1 + 1.0 - y0) / grid) + 1
    count = coverage(moved, x0, y0, nx, ny, grid)
    inside = _mask(outline, x0, y0, nx, ny, grid)
    narrow_geom = shapely.difference(outline, outline.buffer(-NARROW / 2.0).buffer(NARROW / 2.0))
    band_geom = shapely.difference(outline, outline.buffer(-BAND))
    solid_geom = shapely.union_all([band_geom, narrow_geom, skin])
    solid = _mask(solid_geom, x0, y0, nx, ny, grid) & inside
    narrow = _mask(narrow_geom, x0, y0, nx, ny, grid) & inside
    holes = _mask(small_hole_band(outline), x0, y0, nx, ny, grid) & inside
    empty = count == 0
    return Tally(
        slice_px=int(inside.sum()), solid_px=int(solid.sum()), solid_gap=int((solid & empty).sum()),
        narrow_px=int(narrow.sum()), narrow_gap=int((narrow & empty).sum()),
        hole_px=int(holes.sum()), hole_gap=int((holes & empty).sum()),
        outside_px=int((~inside & ~empty).sum()), double_px=int((count >= 2).sum()), layers=1,
    )


def register(layers: list[Beads], tris: np.ndarray, mids: np.ndarray, shift: np.ndarray, grid: float = GRID,
             reach: float = 0.3) -> np.ndarray:
    """The XY shift (2,) of the G-code against the STL, refined from `shift` (the bounding-box centres'):
    the offset within ±`reach` mm that puts the least bead area outside the slice, on the layers at a
    quarter, half and three quarters of the height: whole pixels first (the bead raster moved over
    the slice's), then each axis to a quarter pixel (the beads rasterised again). (A slicer's
    extrusions need not be symmetric about the part's centre: gap fill on one side only moves their
    bounding box.)"""
    n = int(round(reach / grid))
    scores = np.zeros((2 * n + 1, 2 * n + 1))
    frames = []
    for k in sorted({len(layers) // 4, len(layers) // 2, (3 * len(layers)) // 4}):
        outline = section(tris, float(mids[k]))
        if outline.is_empty:
            continue
        x0, y0, x1, y1 = outline.bounds
        x0, y0 = _grid_origin(x0, grid), _grid_origin(y0, grid)
        nx, ny = int((x1 + 1.0 - x0) / grid) + 1, int((y1 + 1.0 - y0) / grid) + 1
        outside = ~_mask(outline, x0, y0, nx, ny, grid)
        frames.append((layers[k], outside, x0, y0, nx, ny))
        moved = Beads(0.0, 0.0, layers[k].segments - shift, layers[k].widths, layers[k].path)
        beads = coverage(moved, x0, y0, nx, ny, grid) > 0
        for a in range(-n, n + 1):  # bead raster moved by (a, b) pixels: beads[j - b, i - a]
            for b in range(-n, n + 1):
                src = beads[max(0, -b): ny - max(0, b), max(0, -a): nx - max(0, a)]
                dst = outside[max(0, b): ny - max(0, -b), max(0, a): nx - max(0, -a)]
                scores[b + n, a + n] += np.count_nonzero(src & dst)
    b, a = np.unravel_index(int(np.argmin(scores)), scores.shape)
    best = shift - grid * np.array([a - n, b - n])

    def outside_area(candidate: np.ndarray) -> int:
        total = 0
        for beads, outside, x0, y0, nx, ny in frames:
            moved = Beads(0.0, 0.0, beads.segments - candidate, beads.widths, beads.path)
            total += int(np.count_nonzero((coverage(moved, x0, y0, nx, ny, grid) > 0) & outside))
        return total

    for axis in (0, 1):
        step = np.zeros(2)
        step[axis] = grid / 4.0
        trials = [best + k * step for k in (-2, -1, 0, 1, 2)]
        best = trials[int(np.argmin([outside_area(t) for t in trials]))]
    return best


def evaluate(gcode_path, stl_path, top: float = 0.8, bottom: float = 0.6, layer_step: int = 1,
             filament_diameter: float = 1.75, grid: float = GRID) -> dict:
    """The measures (see the module docstring) of one G-code against its STL, every `layer_step`-th layer."""
    layers = read_gcode(gcode_path, filament_diameter)
    if not layers:
        raise ValueError(f"{gcode_path}: no extrusions")
    tris = read_triangles(stl_path)
    stl_lo, stl_hi = tris.reshape(-1, 3).min(axis=0), tris.reshape(-1, 3).max(axis=0)
    every = np.concatenate([b.segments.reshape(-1, 2) for b in layers[1:] or layers])  # no purge lines
    shift = (every.min(axis=0) + every.max(axis=0)) / 2.0 - (stl_lo[:2] + stl_hi[:2]) / 2.0
    mids = np.array([b.z - b.height / 2.0 for b in layers])
    shift = register(layers, tris, mids, shift, grid)
    cache: dict[int, object] = {}

    def outline(k: int):
        if k not in cache:
            cache[k] = section(tris, float(mids[k]))
        return cache[k]

    tally = Tally()
    for k in range(0, len(layers), layer_step):
        here = outline(k)
        if here.is_empty:
            continue
        z = mids[k]
        near = [j for j in range(len(layers)) if j != k and (z - bottom - 1e-6 <= mids[j] <= z + top + 1e-6)]
        above = [j for j in near if mids[j] > z]
        below = [j for j in near if mids[j] < z]
        need_up = z + top <= stl_hi[2] - 1e-6
        need_down = z - bottom >= 0.0
        cover = here
        for j in above:
            cover = shapely.intersection(cover, outline(j))
        for j in below:
            cover = shapely.intersection(cover, outline(j))
        if not need_up or not need_down:
            cover = shapely.Polygon()
        skin = shapely.difference(here, cover)
        t = compare_layer(layers[k], here, skin, shift, grid)
        tally.add(t)
        tally.per_layer.append((float(layers[k].z), t.summary()))
    out = tally.summary()
    out["per_layer"] = tally.per_layer
    return out
