"""Travel planning inside the part (combing / avoid crossing perimeters) for the G-code writer.

A travel between two points of one island of the layer stays inside that island: when the straight
move would cross one of its walls (a hole, a notch of the outline), it goes along the island's
boundary shrunk by `inset` — entering at the first crossing of that ring, walking the ring the
shorter way to the last crossing of the same ring, as PrusaSlicer's AvoidCrossingPerimeters does
(CuraEngine's Comb walks its comb boundary likewise) — and the walk is then straightened as far as
the straight pieces stay two thirds of `inset` inside the island (PrusaSlicer's simplify_travel),
off the outer perimeter's bead. A travel that starts or ends outside every
island, or joins two islands, leaves the part: it goes straight (the writer retracts and may hop).

All coordinates here are the writer's machine XY (mm); `LayerTravel` takes the layer's islands in
the part frame and the bed offset. Per layer, the islands of all travel ends and the straight moves
that stay inside are found in one vectorised call each; a travel that needs combing costs a few
shapely calls and one numpy pass over its island's shrunk rings (built once per island, and reused
by later layers with the same island through a TravelCache).
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import LineString, Polygon
from shapely.ops import nearest_points
from shapely.geometry.base import BaseGeometry

#: segments per quarter circle of the shrunk boundaries' rounded corners
QUAD_SEGS = 2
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


class _Island:
    """One island (machine XY, prepared) and what travel planning derives from it, built when first
    needed: its comb pieces (shrunk by the inset), its core (shrunk by two thirds of it: where the
    straightened pieces run) and the travels planned inside it so far."""

    def __init__(self, polygon: Polygon, inset: float):
        self.polygon = polygon
        shapely.prepare(polygon)
        self.inset = inset
        self._comb: list[tuple[Polygon, _Rings]] | None = None
        self._core: BaseGeometry | None = None
        self.plans: dict[bytes, Travel] = {}

    @property
    def core(self) -> BaseGeometry:
        """The island shrunk by 2/3 of the inset (one extrusion width with PrusaSlicer's inset),
        prepared: the comb rings lie inside it, so the pieces that straighten a walk keep off the
        outer perimeter's bead."""
        if self._core is None:
            self._core = self.polygon.buffer(-self.inset / 1.5, quad_segs=QUAD_SEGS)
            shapely.prepare(self._core)
        return self._core

    @property
    def comb(self) -> list[tuple[Polygon, _Rings]]:
        """The island shrunk by `inset` (prepared pieces, each with its rings' edges): a combed travel
        walks their rings."""
        if self._comb is None:
            shrunk = self.polygon.buffer(-self.inset, quad_segs=QUAD_SEGS)
            pieces = [g for g in getattr(shrunk, "geoms", [shrunk]) if isinstance(g, Polygon) and not g.is_empty]
            for g in pieces:
                shapely.prepare(g)
            self._comb = [(g, _rings_of(g)) for g in pieces]
        return self._comb


class TravelCache:
    """Islands met on recent layers, by their exact geometry (WKB): a layer whose island is the same
    as an earlier layer's (prismatic parts) reuses its shrunk boundaries and planned travels. The
    result is the same as without it; at most `size` islands are kept (least recently used out)."""

    def __init__(self, size: int = 32):
        self.size = size
        self._islands: OrderedDict[bytes, _Island] = OrderedDict()

    def island(self, polygon: Polygon, offset: np.ndarray, inset: float) -> _Island:
        """The _Island of `polygon` (part frame) moved by `offset`."""
        key = shapely.to_wkb(polygon) + offset.tobytes() + np.float64(inset).tobytes()
        found = self._islands.get(key)
        if found is None:
            found = _Island(shapely.transform(polygon, lambda c: c + offset), inset)
            self._islands[key] = found
            if len(self._islands) > self.size:
                self._islands.popitem(last=False)
        else:
            self._islands.move_to_end(key)
        return found


class LayerTravel:
    """Travel planner of one layer.

    Args:
        islands: the layer's islands (shapely polygons, part frame, mm).
        offset: (2,) the bed offset added to part coordinates to give machine XY.
        inset: how far inside its walls a combed travel runs, mm (PrusaSlicer: 1.5 × perimeter spacing).
        cache: a TravelCache shared by the layers of one print (None: this layer's own).
    """

    def __init__(self, islands: list[Polygon], offset: np.ndarray, inset: float, cache: TravelCache | None = None):
        off = np.asarray(offset, dtype=np.float64).reshape(2)
        self.inset = float(inset)
        cache = cache if cache is not None else TravelCache(max(1, len(islands)))
        self.islands = [cache.island(g, off, self.inset) for g in islands]
        self.tree = shapely.STRtree([g.polygon for g in self.islands]) if self.islands else None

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

    def plan(self, a: np.ndarray, b: np.ndarray) -> Travel:
        """The travel from machine XY `a` (2,) to `b` (2,)."""
        return self.plan_all(np.asarray(a, dtype=np.float64)[None, :], np.asarray(b, dtype=np.float64)[None, :])[0]

    def plan_all(self, starts: np.ndarray, ends: np.ndarray) -> list[Travel]:
        """The travels from each of (n, 2) machine XY `starts` to the same row of `ends`: which
        island holds each end and which straight moves stay inside their island are found for all
        of them at once; only the others are combed, one by one."""
        n = len(starts)
        if n == 0:
            return []
        where = self.island_of(np.vstack([starts, ends]))
        ia, ib = where[:n], where[n:]
        same = np.flatnonzero((ia >= 0) & (ia == ib))
        inside = np.zeros(n, dtype=bool)
        if len(same):
            polys = np.array([self.islands[k].polygon for k in ia[same].tolist()], dtype=object)
            inside[same] = shapely.covers(polys, shapely.linestrings(np.stack([starts[same], ends[same]], axis=1)))
        out = []
        for k in range(n):
            a, b = starts[k], ends[k]
            if inside[k] or ia[k] < 0 or ia[k] != ib[k]:
                out.append(_straight(a, b, not inside[k]))
                continue
            island = self.islands[int(ia[k])]
            key = a.tobytes() + b.tobytes()
            found = island.plans.get(key)
            if found is None:
                combed = _comb_path(island, a, b)
                found = _straight(a, b, True) if combed is None else Travel(combed, False, polyline_length(combed))
                island.plans[key] = found
            out.append(found)
        return out


def _comb_path(island: _Island, a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """(m, 2) path from a to b inside the island, or None when its shrunk boundary cannot join them."""
    pieces = island.comb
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
    middle = np.vstack([a_in, walk, b_in])  # a -> a_in and b_in -> b stay as they are (a, b: often on the outer bead)
    keep = np.r_[True, np.any(np.abs(np.diff(middle, axis=0)) > 1e-6, axis=1)]
    path = np.vstack([a, _straighten(middle[keep], island.core), b])
    keep = np.r_[True, np.any(np.abs(np.diff(path, axis=0)) > 1e-6, axis=1)]
    path = path[keep]
    if not island.polygon.covers(LineString(path)):
        return None
    return path


def _onto(piece: Polygon, p: np.ndarray) -> np.ndarray:
    """p if the piece covers it, else the nearest point of the piece's boundary."""
    point = shapely.points(p)
    if piece.covers(point):
        return p
    ring_point = nearest_points(piece.boundary, point)[0]
    return np.array(ring_point.coords[0])


@dataclass(frozen=True)
class _Rings:
    """The rings of a comb piece as flat edge arrays (E edges over all rings, exterior first).

    Attributes:
        start, end: (E, 2) edge end points, mm.
        ring: (E,) ring index of each edge.
        arc: (E,) arc length along its ring at each edge's start, mm.
        coords: per ring, (n, 2) its vertices (not repeated at the end).
        perimeter: per ring, its length, mm.
    """

    start: np.ndarray
    end: np.ndarray
    ring: np.ndarray
    arc: np.ndarray
    coords: list[np.ndarray]
    perimeter: list[float]


def _rings_of(piece: Polygon) -> _Rings:
    starts, ends, ids, arcs, coords, perimeters = [], [], [], [], [], []
    for k, ring in enumerate((piece.exterior, *piece.interiors)):
        c = np.asarray(ring.coords)
        seg = np.hypot(*np.diff(c, axis=0).T)
        starts.append(c[:-1])
        ends.append(c[1:])
        ids.append(np.full(len(seg), k))
        arcs.append(np.r_[0.0, np.cumsum(seg)[:-1]])
        coords.append(c[:-1])
        perimeters.append(float(seg.sum()))
    return _Rings(np.concatenate(starts), np.concatenate(ends), np.concatenate(ids), np.concatenate(arcs), coords,
                  perimeters)


def _ring_walk(rings: _Rings, k: int, s0: float, s1: float) -> np.ndarray:
    """Vertices of ring k strictly between arc lengths s0 and s1, in walking order, the shorter way round."""
    verts = rings.coords[k]
    total = rings.perimeter[k]
    s = rings.arc[rings.ring == k]
    forward = (s1 - s0) % total
    if forward <= total - forward:  # increasing arc length from s0, wrapping
        rel = (s - s0) % total
        pick = (rel > _EPS) & (rel < forward - _EPS)
    else:
        rel = (s0 - s) % total
        pick = (rel > _EPS) & (rel < total - forward - _EPS)
    return verts[pick][np.argsort(rel[pick], kind="stable")]


def _walk(piece: Polygon, rings: _Rings, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(m, 2) points from a to b (both excluded) that replace each stretch of the segment outside the
    piece by a walk along the ring it crosses (first to last crossing of that ring, the shorter way).
    The segment meets every edge of the piece's rings in one vectorised step."""
    d = b - a
    dd = float(d @ d)
    if dd < _EPS:
        return np.zeros((0, 2))
    step = 1e-3 / np.sqrt(dd)
    probes = np.array([a + step * d, b - step * d])
    starts_inside, ends_inside = shapely.contains_xy(piece, probes[:, 0], probes[:, 1]).tolist()
    e = rings.end - rings.start  # (E, 2)
    denom = d[0] * e[:, 1] - d[1] * e[:, 0]
    w = rings.start - a
    ok = np.abs(denom) > 1e-12
    safe = np.where(ok, denom, 1.0)
    t = (w[:, 0] * e[:, 1] - w[:, 1] * e[:, 0]) / safe  # along a -> b
    u = (w[:, 0] * d[1] - w[:, 1] * d[0]) / safe  # along the edge
    hit = ok & (t >= -1e-9) & (t <= 1 + 1e-9) & (u >= -1e-9) & (u <= 1 + 1e-9)
    hit &= ~(((t < 1e-6) & starts_inside) | ((t > 1 - 1e-6) & ends_inside))
    idx = np.flatnonzero(hit)
    if len(idx) < 2:
        return np.zeros((0, 2))
    t_hit = t[idx]
    ring_hit = rings.ring[idx]
    s_hit = rings.arc[idx] + np.clip(u[idx], 0.0, 1.0) * np.hypot(e[idx, 0], e[idx, 1])
    spans = []
    for k in np.unique(ring_hit).tolist():
        mine = np.flatnonzero(ring_hit == k)
        if len(mine) < 2:
            continue
        i0, i1 = mine[np.argmin(t_hit[mine])], mine[np.argmax(t_hit[mine])]
        spans.append((float(t_hit[i0]), float(t_hit[i1]), k, float(s_hit[i0]), float(s_hit[i1])))
    spans.sort(key=lambda sp: sp[0])
    out: list[np.ndarray] = []
    reached = -1.0
    for t0, t1, k, s0, s1 in spans:
        if t0 < reached:  # inside a stretch already walked round
            continue
        out.append((a + t0 * d)[None, :])
        out.append(_ring_walk(rings, k, s0, s1))
        out.append((a + t1 * d)[None, :])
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
