"""Travel planning inside the part (combing / avoid crossing perimeters) for the G-code writer.

A travel between two points of one island of the layer stays inside that island: when the straight
move would cross one of its walls (a hole, a notch of the outline), it goes along the island's
boundary shrunk by `inset` — entering at the first crossing of that ring, walking the ring the
shorter way to the last crossing of the same ring, as PrusaSlicer's AvoidCrossingPerimeters does
(CuraEngine's Comb walks its comb boundary likewise) — and the walk is then straightened as far as
the straight pieces stay `margin` inside the island. A travel that starts or ends outside every
island, or joins two islands, leaves the part: it goes straight (the writer retracts and may hop).

All coordinates here are the writer's machine XY (mm); `LayerTravel` takes the layer's islands in
the part frame and the bed offset. Per layer the cost is a few shapely calls per travel that needs
combing (each island's shrunk boundaries are built once, when a travel first needs them).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import LineString, Polygon
from shapely.ops import nearest_points
from shapely.geometry.base import BaseGeometry

#: shrunk boundaries are simplified to this tolerance, mm (fewer vertices to walk)
SIMPLIFY = 0.05
_EPS = 1e-9


@dataclass(frozen=True)
class Travel:
    """One planned travel.

    Attributes:
        points: (k, 2) machine XY from the start to the end (k ≥ 2), mm.
        leaves_part: True when the move leaves the part (crosses an island's wall or goes over air).
        length: length of the polyline, mm.
    """

    points: np.ndarray
    leaves_part: bool
    length: float


def polyline_length(points: np.ndarray) -> float:
    """Length of a (k, 2) polyline, mm."""
    return float(np.hypot(*np.diff(points, axis=0).T).sum()) if len(points) > 1 else 0.0


def _straight(a: np.ndarray, b: np.ndarray, leaves: bool) -> Travel:
    pts = np.array([a, b], dtype=np.float64)
    return Travel(pts, leaves, float(np.hypot(*(b - a))))


def islands_of(boundaries) -> list[Polygon]:
    """The islands of a LayerPaths.boundaries value (a shapely geometry or a list of (N, 2) rings,
    outer rings counter-clockwise and holes clockwise, as shapely orients them), as polygons."""
    if boundaries is None:
        return []
    if isinstance(boundaries, BaseGeometry):
        if isinstance(boundaries, Polygon):
            return [] if boundaries.is_empty else [boundaries]
        return [g for g in getattr(boundaries, "geoms", []) if isinstance(g, Polygon) and not g.is_empty]
    rings = [np.asarray(r, dtype=np.float64) for r in boundaries if len(r) >= 3]
    area = [0.5 * float(np.sum(r[:, 0] * np.roll(r[:, 1], -1) - np.roll(r[:, 0], -1) * r[:, 1])) for r in rings]
    outers = [Polygon(r) for r, s in zip(rings, area) if s > 0]
    holes = [Polygon(r) for r, s in zip(rings, area) if s < 0]
    out = []
    for outer in outers:
        inside = [h.exterior.coords for h in holes if outer.contains(h.representative_point())]
        out.append(Polygon(outer.exterior.coords, inside))
    return out


class LayerTravel:
    """Travel planner of one layer.

    Args:
        islands: the layer's islands (shapely polygons, part frame, mm).
        offset: (2,) the bed offset added to part coordinates to give machine XY.
        inset: how far inside its walls a combed travel walks, mm (PrusaSlicer: 1.5 × perimeter spacing).
        margin: how far inside its walls the straightened pieces stay, mm (default: inset / 1.5, one
            extrusion width).
    """

    def __init__(self, islands: list[Polygon], offset: np.ndarray, inset: float, margin: float | None = None):
        off = np.asarray(offset, dtype=np.float64).reshape(2)
        self.islands = [shapely.transform(g, lambda c: c + off) for g in islands]
        self.inset = float(inset)
        self.margin = self.inset / 1.5 if margin is None else float(margin)
        for g in self.islands:
            shapely.prepare(g)
        self.tree = shapely.STRtree(self.islands) if self.islands else None
        self._comb: dict[int, list[tuple[Polygon, np.ndarray]]] = {}
        self._core: dict[int, BaseGeometry] = {}

    def island_of(self, points: np.ndarray) -> np.ndarray:
        """(n,) index of the island holding each of (n, 2) points, -1 outside every island."""
        found = np.full(len(points), -1, dtype=np.int64)
        if self.tree is None or len(points) == 0:
            return found
        pairs = self.tree.query(shapely.points(points), predicate="intersects")
        if pairs.shape[1]:
            order = np.lexsort((pairs[1], pairs[0]))
            pairs = pairs[:, order]
            first = np.r_[True, np.diff(pairs[0]) != 0]
            found[pairs[0][first]] = pairs[1][first]
        return found

    def _core_of(self, k: int) -> BaseGeometry:
        """Island k shrunk by `margin` (prepared): where straight travel pieces may run (off the
        outer perimeter's bead)."""
        if k not in self._core:
            core = self.islands[k].buffer(-self.margin, quad_segs=4)
            shapely.prepare(core)
            self._core[k] = core
        return self._core[k]

    def _comb_of(self, k: int) -> list[tuple[Polygon, np.ndarray]]:
        """Island k shrunk by `inset`, simplified: the pieces whose rings a combed travel walks, each
        with the array of its rings (exterior first)."""
        if k not in self._comb:
            shrunk = self.islands[k].buffer(-self.inset, quad_segs=4).simplify(SIMPLIFY)
            pieces = [g for g in getattr(shrunk, "geoms", [shrunk]) if isinstance(g, Polygon) and not g.is_empty]
            self._comb[k] = [(g, np.array([g.exterior, *g.interiors], dtype=object)) for g in pieces]
        return self._comb[k]

    def plan(self, a: np.ndarray, b: np.ndarray, ia: int | None = None, ib: int | None = None) -> Travel:
        """The travel from machine XY `a` (2,) to `b` (2,); `ia`, `ib`: their islands when known
        (from one `island_of` call for many points)."""
        a = np.asarray(a, dtype=np.float64)
        b = np.asarray(b, dtype=np.float64)
        if ia is None or ib is None:
            ia, ib = self.island_of(np.array([a, b])).tolist()
        if ia < 0 or ia != ib:
            return _straight(a, b, True)
        island = self.islands[ia]
        line = LineString([a, b])
        core = self._core_of(ia)
        if core.covers(line) or (island.covers(line) and not (core.covers(shapely.points(a)) and core.covers(shapely.points(b)))):
            return _straight(a, b, False)  # (the second case: a short move near a wall, from or to a point outside the core)
        combed = self._comb_path(ia, a, b)
        if combed is None:
            return _straight(a, b, True)
        return Travel(combed, False, polyline_length(combed))

    def _comb_path(self, k: int, a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
        """(m, 2) path from a to b inside island k, or None when its shrunk boundary cannot join them."""
        pieces = self._comb_of(k)
        if not pieces:
            return None
        if len(pieces) > 1:
            ends = shapely.points(np.array([a, b]))
            dist = np.array([shapely.distance(piece, ends) for piece, _ in pieces])  # (pieces, 2)
            pa, pb = int(np.argmin(dist[:, 0])), int(np.argmin(dist[:, 1]))
            if pa != pb:
                return None
        else:
            pa = 0
        piece, rings = pieces[pa]
        a_in = _onto(piece, a)
        b_in = _onto(piece, b)
        walk = _walk(piece, rings, a_in, b_in)
        path = np.vstack([a, a_in, walk, b_in, b])
        keep = np.r_[True, np.any(np.abs(np.diff(path, axis=0)) > 1e-6, axis=1)]
        path = path[keep]
        path = _straighten(path, self._core_of(k))
        if not self.islands[k].covers(LineString(path)):
            return None
        return path


def _onto(piece: Polygon, p: np.ndarray) -> np.ndarray:
    """p if the piece covers it, else the nearest point of the piece's boundary."""
    point = shapely.points(p)
    if piece.covers(point):
        return p
    ring_point = nearest_points(piece.boundary, point)[0]
    return np.array(ring_point.coords[0])


def _ring_walk(ring: np.ndarray, s0: float, s1: float) -> np.ndarray:
    """Vertices of a closed ring ((n+1, 2), first repeated last) strictly between arc lengths s0 and s1,
    in walking order, the shorter way round."""
    seg = np.hypot(*np.diff(ring, axis=0).T)
    cum = np.r_[0.0, np.cumsum(seg)]  # (n+1,) arc length at each vertex; cum[-1] = perimeter
    total = cum[-1]
    forward = (s1 - s0) % total
    verts = ring[:-1]
    s = cum[:-1]
    if forward <= total - forward:  # increasing arc length from s0, wrapping
        rel = (s - s0) % total
        pick = (rel > _EPS) & (rel < forward - _EPS)
        order = np.argsort(rel[pick], kind="stable")
    else:
        rel = (s0 - s) % total
        pick = (rel > _EPS) & (rel < total - forward - _EPS)
        order = np.argsort(rel[pick], kind="stable")
    return verts[pick][order]


def _walk(piece: Polygon, rings: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(m, 2) points from a to b (both excluded) that replace each stretch of the segment outside the
    piece by a walk along the ring it crosses (first to last crossing of that ring, the shorter way).
    `rings`: the piece's rings as an object array (exterior first)."""
    d = b - a
    dd = float(d @ d)
    if dd < _EPS:
        return np.zeros((0, 2))
    line = LineString([a, b])
    step = 1e-3 / np.sqrt(dd)
    starts_inside = bool(shapely.contains_xy(piece, *(a + step * d)))
    ends_inside = bool(shapely.contains_xy(piece, *(b - step * d)))
    spans = []
    met = rings[shapely.intersects(rings, line)] if len(rings) > 1 else rings
    for ring in met:
        hits = shapely.get_coordinates(line.intersection(ring))
        if len(hits) == 0:
            continue
        t = (hits - a) @ d / dd
        keep = ~(((t < 1e-6) & starts_inside) | ((t > 1 - 1e-6) & ends_inside))
        hits, t = hits[keep], t[keep]
        if len(hits) < 2:
            continue
        i0, i1 = int(np.argmin(t)), int(np.argmax(t))
        coords = np.asarray(ring.coords)
        s0 = ring.project(shapely.points(hits[i0]))
        s1 = ring.project(shapely.points(hits[i1]))
        spans.append((float(t[i0]), float(t[i1]), hits[i0], hits[i1], coords, s0, s1))
    spans.sort(key=lambda sp: sp[0])
    out: list[np.ndarray] = []
    reached = -1.0
    for t0, t1, h0, h1, coords, s0, s1 in spans:
        if t0 < reached:  # inside a stretch already walked round
            continue
        out.append(h0[None, :])
        out.append(_ring_walk(coords, s0, s1))
        out.append(h1[None, :])
        reached = t1
    return np.vstack(out) if out else np.zeros((0, 2))


def _straighten(path: np.ndarray, core: BaseGeometry) -> np.ndarray:
    """Drop points of a (m, 2) path while the shortcut stays inside `core` (string pulling: from each
    kept point, the farthest later point reachable in one straight piece; neighbours always are)."""
    if len(path) <= 2:
        return path
    kept = [0]
    i = 0
    n = len(path)
    while i < n - 1:
        later = np.arange(n - 1, i + 1, -1)
        if len(later):
            pieces = shapely.linestrings(np.stack([np.repeat(path[i][None, :], len(later), axis=0), path[later]], axis=1))
            ok = np.flatnonzero(shapely.covers(core, pieces))
            j = int(later[ok[0]]) if len(ok) else i + 1
        else:
            j = i + 1
        kept.append(j)
        i = j
    return path[kept]


def combing_inset(perimeter_width: float) -> float:
    """How far inside the walls combed travel runs, mm: PrusaSlicer's 1.5 perimeter spacings (with two
    perimeters, about the inner perimeter's middle)."""
    return 1.5 * perimeter_width
