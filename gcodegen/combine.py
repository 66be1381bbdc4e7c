"""Fine layers only where the holes need them: the rest of a run of thin layers printed every k layers.

A near-vertical hole is printed at d_min over its whole depth (holeopt.layers.fine_hole_indices), and a
layer is a whole-part layer: the outer walls far from the hole would print at 0.07 mm for nothing. Here,
consecutive thin layers whose heights add up to at most printer.max_layer_height form a *group* (k layers:
three 0.07 mm layers on the MK3S's 0.25; thin layers of different heights too, as the cusp rule gives a
horizontal hole's sides):

- the paths that touch a hole's *zone* — the hull of the hole's wall (holeopt.layers.LayerReport.hole_points)
  grown by the perimeters' band, `perimeters · extrusion_width` — print on every layer as planned: the hole's
  own loops, and any bead near its wall (a thin wall between the hole and an edge);
- every other path prints only on the group's top layer, k layers tall (`toolpath.Path.height`: the writer
  extrudes k× per mm and writes ``;HEIGHT:``; the twin models the bead from the group's top down).

This is PrusaSlicer's `infill_every_layers` / Cura's `infill_sparse_thickness`, for everything that is not a
hole's wall. Groups are taken from the bottom of a run of thin layers, never on the first layer, where the
group's layers are together no thicker than printer.max_layer_height and at least one hole's zone meets them.
What must print on every layer joins the group's zone, grown by `CombinePlan.grow` (the perimeters' band
and one bead more, so that no tall bead stands on a lower layer's wall):

- where the k slices differ by bands wider than the cusp threshold δ (a sloped or stepped wall: a tall bead
  there would stand over air or over a lower layer's wall; a slope whose slices move by at most δ across the
  group keeps its cusp ≤ δ and is combined, see `plan_groups`);
- where a layer holds a path that is not `COMBINABLE`: top and bottom surfaces, bridges, overhangs, support;
- where a lower layer's internal solid infill is not under the top layer's (k solid layers become one k
  layers tall where the top layer is solid there too).

So a group is combined in the part's core, away from its holes and its changes of section, and the rest
of each layer prints as planned.

`print.combine_every_layers` (profiles/README.md): 1 = off (the old G-code, byte for byte), 0 = as many
layers as fit printer.max_layer_height (0.07 mm → 3 on the MK3S's 0.25), n ≥ 2 = at most n.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, replace

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from gcodegen.toolpath import LayerPaths, Path

#: kinds that may print once for a group (k layers tall) outside the holes' zones
COMBINABLE = ("perimeter", "external_perimeter", "thin_wall", "gap_fill", "internal_infill")
#: internal solid infill may too, where the group's top layer lays solid infill over all of the lower layers'
#: (k solid layers become one k layers tall: the same solid thickness; a top surface or bridge never is)
SOLID = "solid_infill"
#: every kind a group may print once (SOLID only where the top layer's covers the lower layers')
MAY_COMBINE = COMBINABLE + (SOLID,)
#: solid infill of a lower layer left uncovered by the top layer's, mm² (line ends and bead corners), at most
SOLID_UNCOVERED_AREA = 0.5
#: with the rest of the part planned at d_max (holeopt.layers rest="max"), a group's slices may differ outside
#: the zones by bands at most this wide, mm, whatever the holes' own cusp threshold (AnalyzeOptions.cusp's default)
REST_SLICE_TOL = 0.1
#: without a cusp threshold, a group's slices may differ outside the zones by bands at most this wide, mm
#: (a vertical wall: 0; a wall 85° steep over three 0.07 mm layers: 0.018)
SAME_SLICE_TOL = 0.01


@dataclass(frozen=True, eq=False)
class CombinePlan:
    """Where groups may start, before the paths are known.

    candidates: {first layer index: (k, zone)} — layers first .. first + k − 1 add up to at most the thickest layer and a hole's
        zone (shapely geometry, oriented frame) meets them. Candidates overlap; `combine_layers` takes them
        from the bottom, asking `start` (the zone with the slices' differences) only of those it reaches.
    outlines: the L slices; slope_tol: see `plan_groups`.
    grow: mm, how far the zone reaches beyond what must print on every layer (a path's bead, a slice's change).
    """

    candidates: dict
    outlines: list = ()
    slope_tol: float = 0.0
    grow: float = 0.0

    @property
    def empty(self) -> bool:
        return not self.candidates

    def start(self, first: int) -> tuple[int, BaseGeometry] | None:
        """(k, zone) of a group starting at layer `first`: the holes' zone and where its slices differ
        (`changed_outside`, grown by `grow`); None where no group starts there."""
        if first not in self.candidates:
            return None
        k, zone = self.candidates[first]
        changed = changed_outside(self.outlines[first : first + k], zone, self.slope_tol)
        return k, grown_into(zone, changed, self.grow)


def group_size(heights, max_layer_height: float, setting: int) -> int:
    """How many of the consecutive layers `heights` (a height, mm, or the (n,) heights from the group's first
    layer up) print as one outside the holes: `setting` 0 = as many as fit together in `max_layer_height`
    (mm), 1 = none combined, n ≥ 2 = at most n (and as many as fit)."""
    h = np.asarray(heights, dtype=np.float64).reshape(-1)
    if setting == 1 or not len(h) or not h[0] > 0:
        return 1
    if len(h) == 1:  # one height: as many layers of it as fit
        fit = int(math.floor((max_layer_height + 1e-9) / h[0]))
    else:
        fit = int(np.searchsorted(np.cumsum(h), max_layer_height + 1e-9, side="right"))
    return max(1, fit if setting <= 0 else min(fit, int(setting)))


def hole_zones(hole_points, hole_ranges, band: float) -> list[tuple[BaseGeometry, float, float]]:
    """(zone, z_lo, z_hi) per hole with a wall: the convex hull of its wall's vertices' XY (M, 2), grown by
    `band` mm, and its z-range, mm (holeopt.layers.LayerReport.hole_points / hole_ranges)."""
    out = []
    for xy, (lo, hi) in zip(hole_points, np.asarray(hole_ranges, dtype=np.float64).reshape(-1, 2)):
        if len(xy) == 0 or not (np.isfinite(lo) and np.isfinite(hi)):
            continue
        hull = shapely.MultiPoint(np.asarray(xy, dtype=np.float64)).convex_hull
        out.append((shapely.buffer(hull, band, quad_segs=8), float(lo), float(hi)))
    return out


def plan_groups(outlines: list, tops: np.ndarray, heights: np.ndarray, zones: list, max_layer_height: float,
                setting: int, slope_tol: float = SAME_SLICE_TOL, grow: float = 0.0) -> CombinePlan:
    """The groups that may be combined (see `CombinePlan`, `grow` mm), from the slices (L geometries), the
    layer table (tops, heights: (L,), mm) and the holes' zones (`hole_zones`); the slices are compared when
    `combine_layers` reaches a candidate.

    slope_tol: the widest band, mm, by which a group's slices may differ outside the zones. Given the cusp
    threshold δ, a sloped wall outside the zones is combined where the cusp rule allows its k·h layer: a
    wall whose slices move by b across the group has a cusp b·|n_xy| ≤ b on it, so b ≤ δ keeps it ≤ δ."""
    tops = np.asarray(tops, dtype=np.float64)
    heights = np.asarray(heights, dtype=np.float64)
    candidates = {}
    if setting == 1 or not zones:
        return CombinePlan(candidates)
    bottoms = tops - heights
    reach = max(2, int(math.ceil(max_layer_height / max(float(heights[1:].min()), 1e-3)))) if len(heights) > 1 else 2
    for first in range(1, len(tops)):
        k = group_size(heights[first : first + reach], max_layer_height, setting)
        last = first + k - 1
        if k < 2 or last >= len(tops):
            continue
        lo, hi, margin = float(bottoms[first]), float(tops[last]), float(heights[first : last + 1].max())
        near = [z for z, zlo, zhi in zones if zlo < hi + margin and zhi > lo - margin]
        if not near:
            continue
        candidates[first] = (k, shapely.union_all(near))
    return CombinePlan(candidates, list(outlines), float(slope_tol), float(grow))


def grown_into(zone: BaseGeometry, region: BaseGeometry, grow: float) -> BaseGeometry:
    """`zone` with `region` grown by `grow` mm added (`zone` itself where `region` is empty)."""
    return zone if region.is_empty else shapely.union(zone, shapely.buffer(region, grow, quad_segs=4))


def changed_outside(slices: list, zone: BaseGeometry, tol: float) -> BaseGeometry:
    """Where, outside `zone`, a lower slice differs from the top one (the last) by a band wider than
    `tol` mm (narrower slivers are dropped); empty where they agree."""
    top = slices[-1]
    changed = []
    for other in slices[:-1]:
        if shapely.equals_exact(other, top, 1e-9):  # vertical walls cut at two heights: the same points
            continue
        diff = shapely.difference(shapely.symmetric_difference(other, top), zone)
        if not diff.is_empty:
            changed.append(shapely.buffer(shapely.buffer(diff, -tol / 2.0), tol / 2.0))
    return shapely.union_all(changed) if changed else shapely.Polygon()


def combine_layers(layers: Iterable[LayerPaths], plan: CombinePlan) -> Iterator[LayerPaths]:
    """The layer stream with the plan's groups combined where their paths allow (see the module docstring);
    every other layer passes as it is. Layers must come in index order."""
    if plan.empty:
        yield from layers
        return
    source = iter(layers)
    held: deque[LayerPaths] = deque()

    def fill(n: int) -> bool:
        while len(held) < n:
            nxt = next(source, None)
            if nxt is None:
                return False
            held.append(nxt)
        return True

    while fill(1):
        first = held[0].index
        start = plan.start(first) if first in plan.candidates else None
        if start is not None:
            k, zone = start
            if fill(k) and all(held[j].index == first + j for j in range(k)):
                group = combined_group([held[j] for j in range(k)], zone, plan.grow)
                if group is not None:
                    for _ in range(k):
                        held.popleft()
                    yield from group
                    continue
        yield held.popleft()


def combined_group(group: list[LayerPaths], zone: BaseGeometry, grow: float = 0.0) -> list[LayerPaths] | None:
    """The k layers of `group` with what lies outside `zone` printed once, on the top layer, k layers tall;
    None when nothing would be (all of it must print on every layer).

    What must print on every layer joins the zone, grown by `grow` mm (`must_print_every_layer`). A
    COMBINABLE path that crosses the zone's edge is cut there (at SPLIT_STEP resolution): its pieces in the
    zone print on every layer, the rest with the group's top layer."""
    top = group[-1]
    tall = float(top.z_top - group[0].z_top + group[0].height)
    zone = grown_into(zone, must_print_every_layer(group, zone), grow)
    out, combined = [], False
    for lay in group:
        kept = []
        where = _where(lay.paths, zone)
        across = [path for path, w in zip(lay.paths, where) if w == _ACROSS and path.kind in MAY_COMBINE]
        split = iter(split_all_at_zone(across, zone))
        for path, w in zip(lay.paths, where):
            if w == _IN or path.kind not in MAY_COMBINE:
                kept.append(path)
            elif w == _OUT:
                if lay is top:
                    kept.append(replace(path, height=tall))
                combined = True
            else:
                for piece, near in next(split):
                    if near:
                        kept.append(piece)
                    elif lay is top:
                        kept.append(replace(piece, height=tall))
                        combined = True
        out.append(replace(lay, paths=kept))
    return out if combined else None


def _bead_area(paths: list[Path], zone: BaseGeometry) -> BaseGeometry:
    """The area the `paths` lay outside `zone` (each line as wide as its bead)."""
    if not paths:
        return shapely.Polygon()
    lines, _ = _lines(paths)
    beads = shapely.buffer(lines, np.array([p.width / 2.0 for p in paths]), cap_style="flat", quad_segs=2)
    return shapely.difference(shapely.union_all(beads), zone)


def must_print_every_layer(group: list[LayerPaths], zone: BaseGeometry) -> BaseGeometry:
    """Where, outside `zone`, the group's layers must print as planned: the beads of paths that are not
    COMBINABLE (any layer's), and a lower layer's solid infill that the top layer's does not cover (but
    for pieces under SOLID_UNCOVERED_AREA mm²: line ends and bead corners)."""
    fixed = [p for lay in group for p in lay.paths if p.kind not in MAY_COMBINE]
    areas = [_bead_area(fixed, zone)]
    lower = [_bead_area([p for p in lay.paths if p.kind == SOLID], zone) for lay in group[:-1]]
    if any(not a.is_empty for a in lower):
        top_solid = _bead_area([p for p in group[-1].paths if p.kind == SOLID], zone)
        top_solid = shapely.buffer(top_solid, 0.1, quad_segs=2)  # a line's shift between layers
        for a in lower:
            uncovered = shapely.get_parts(shapely.difference(a, top_solid))
            areas.extend(uncovered[shapely.area(uncovered) > SOLID_UNCOVERED_AREA])
    areas = [a for a in areas if not a.is_empty]
    return shapely.union_all(areas) if areas else shapely.Polygon()


#: a path crossing a zone's edge is cut at its segments' ends after cutting them this short, mm
SPLIT_STEP = 0.2
_OUT, _IN, _ACROSS = 0, 1, 2


def _lines(paths: list[Path]) -> tuple[np.ndarray, list[np.ndarray]]:
    """(P,) shapely LineStrings of the paths (loops closed; a one-point path: a point) and their (N, 2) points."""
    pieces = [np.asarray(p.points, dtype=np.float64).reshape(-1, 2) for p in paths]
    pieces = [np.vstack([q, q[:1]]) if p.closed and len(q) > 2 else q for p, q in zip(paths, pieces)]
    sizes = np.array([len(q) for q in pieces])
    lines = np.empty(len(paths), dtype=object)
    long = np.flatnonzero(sizes >= 2)
    if len(long):
        coords = np.concatenate([pieces[i] for i in long])
        lines[long] = shapely.linestrings(coords, indices=np.repeat(np.arange(len(long)), sizes[long]))
    for i in np.flatnonzero(sizes < 2):
        lines[i] = shapely.Point(pieces[i][0]) if sizes[i] else shapely.Point()
    return lines, pieces


def _where(paths: list[Path], zone: BaseGeometry) -> np.ndarray:
    """(P,) _IN (the path lies in `zone`), _OUT (it does not meet it) or _ACROSS, per path."""
    if not paths:
        return np.zeros(0, dtype=np.int8)
    lines, _ = _lines(paths)
    shapely.prepare(zone)
    meets = shapely.intersects(lines, zone)
    inside = shapely.covered_by(lines, zone)
    return np.where(inside, _IN, np.where(meets, _ACROSS, _OUT)).astype(np.int8)


def split_at_zone(path: Path, zone: BaseGeometry) -> list[tuple[Path, bool]]:
    """`path` cut into open pieces along its course, each (piece, meets the zone): its segments, cut at most
    SPLIT_STEP long (widths interpolated), grouped in runs of the same answer. A loop's pieces start where a
    run does. A path that is all one answer comes back whole."""
    return split_all_at_zone([path], zone)[0]


def split_all_at_zone(paths: list[Path], zone: BaseGeometry) -> list[list[tuple[Path, bool]]]:
    """`split_at_zone` of each of `paths`, the zone asked once for all of their segments and once for all
    of their cut segments' probe points."""
    if not paths:
        return []
    courses = [_course(path) for path in paths]
    offsets = np.cumsum([0] + [len(pts) - 1 for pts, _ in courses])  # path k's segments: offsets[k]..offsets[k + 1]
    segments = np.stack([np.concatenate([pts[:-1] for pts, _ in courses]),
                         np.concatenate([pts[1:] for pts, _ in courses])], axis=1)
    meets_all = shapely.intersects(shapely.linestrings(segments), zone)
    cut = [_cut_course(pts, widths, meets_all[a:b]) for (pts, widths), a, b in zip(courses, offsets[:-1], offsets[1:])]
    # a cut segment (≤ SPLIT_STEP) meets the zone where one of its ends or its middle lies in it (a zone's
    # corner thinner than that between them is missed: a bead's worth, harmless); points are cheap to test
    probes = np.concatenate([c[4] for c in cut])
    inside = shapely.contains_xy(zone, probes[:, 0], probes[:, 1])
    out, at = [], 0
    for path, (dense, dense_w, original, check, probe) in zip(paths, cut):
        near = np.zeros(len(dense) - 1, dtype=bool)
        near[check] = inside[at : at + len(probe)].reshape(3, -1).any(axis=0)
        at += len(probe)
        out.append(_pieces(path, dense, dense_w, original, near))
    return out


def _course(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """(points (N, 2), widths (N,) or None) along `path`, a loop's first point repeated at its end."""
    pts = np.asarray(path.points, dtype=np.float64).reshape(-1, 2)
    widths = None if path.widths is None else np.asarray(path.widths, dtype=np.float64).reshape(-1)
    if path.closed:
        pts = np.concatenate([pts, pts[:1]])
        widths = None if widths is None else np.concatenate([widths, widths[:1]])
    return pts, widths


def _cut_course(pts: np.ndarray, widths: np.ndarray | None, meets: np.ndarray):
    """The course `pts` (N, 2) with the segments that `meets` (N − 1,) the zone cut at most SPLIT_STEP long:
    (dense points (M, 2), their widths or None, (M,) which are the path's own points, the cut segments to test
    (K,) and their probe points (3K, 2): starts, ends, middles)."""
    seg = np.hypot(*np.diff(pts, axis=0).T)
    cuts = np.where(meets, np.maximum(1, np.ceil(seg / SPLIT_STEP)), 1).astype(np.int64)
    # the dense points: each segment's start and its cuts, then the last point
    first_cut = np.cumsum(cuts) - cuts
    t = np.append((np.arange(int(cuts.sum())) - np.repeat(first_cut, cuts)) / np.repeat(cuts, cuts), 1.0)
    base = np.append(np.repeat(np.arange(len(seg)), cuts), len(seg) - 1)
    after = np.minimum(base + 1, len(pts) - 1)
    dense = pts[base] + (pts[after] - pts[base]) * t[:, None]
    dense_w = None if widths is None else widths[base] + (widths[after] - widths[base]) * t
    original = t == 0.0  # the path's own points (the cuts between them are dropped again where no run ends)
    original[-1] = True
    check = np.flatnonzero(np.repeat(meets, cuts))
    probes = np.concatenate([dense[check], dense[check + 1], 0.5 * (dense[check] + dense[check + 1])])
    return dense, dense_w, original, check, probes


def _pieces(path: Path, dense: np.ndarray, dense_w: np.ndarray | None, original: np.ndarray,
            near: np.ndarray) -> list[tuple[Path, bool]]:
    """`path` as its runs of cut segments (`near`: (M − 1,) each meets the zone) of the same answer."""
    if near.all() or not near.any():
        return [(path, bool(near[0]))]
    if path.closed:  # start at a run's first segment so that no run is cut by the seam
        n = len(near)
        order = (np.arange(n) + int(np.flatnonzero(near != np.roll(near, 1))[0])) % n
        near = near[order]
        dense = np.concatenate([dense[:-1][order], dense[:-1][order[:1]]])
        original = np.append(original[:-1][order], True)
        dense_w = None if dense_w is None else np.concatenate([dense_w[:-1][order], dense_w[:-1][order[:1]]])
    bounds = np.concatenate([[0], np.flatnonzero(np.diff(near.astype(np.int8))) + 1, [len(near)]]).tolist()
    out = []
    for a, b in zip(bounds[:-1], bounds[1:]):
        kept = original[a : b + 1].copy()
        kept[0] = kept[-1] = True
        keep = a + np.flatnonzero(kept)
        piece_w = None if dense_w is None else dense_w[keep]
        width = path.width if piece_w is None else float(piece_w.mean())
        out.append((replace(path, points=dense[keep], closed=False, widths=piece_w, width=width), bool(near[a])))
    return out
