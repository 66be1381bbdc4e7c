"""Travel planning inside the part (combing / avoid crossing perimeters) for the G-code writer.

A travel between two points of one island of the layer stays inside that island: when the straight
move would cross one of its walls (a hole, a notch of the outline), it goes along the island's
boundary shrunk by `inset` — entering at the first crossing of that ring, walking the ring the
shorter way to the last crossing of the same ring, as PrusaSlicer's AvoidCrossingPerimeters does
(CuraEngine's Comb walks its comb boundary likewise) — and the walk is then straightened as far as
the straight pieces stay two thirds of `inset` inside the island (PrusaSlicer's simplify_travel),
off the outer perimeter's bead. A travel that starts or ends outside every
island, or joins two islands, leaves the part: it goes straight (the writer retracts and may hop); so
does one whose combed path would be longer than the straight move by more than `max_detour`
(PrusaSlicer's avoid_crossing_perimeters_max_detour).

All coordinates here are the writer's machine XY (mm); `LayerTravel` takes the layer's islands in
the part frame and the bed offset. Per layer, the islands of all travel ends and the straight moves
that stay inside are found in one vectorised call each; the travels that need combing are combed
together: the walks on one comb piece in one numpy pass over its shrunk rings (built once per
island, and reused by later layers with the same island through a TravelCache), each round of
shortcut tests of all of them in one shapely call, the final check in another.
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


class _Region:
    """A polygon (or multipolygon) prepared for testing many straight segments at once.

    `covers` of a segment that starts in the interior is decided by whether the segment meets the
    region's boundary (a prepared, indexed segment-intersection test): GEOS's `covers` of a line by a
    polygon with holes falls back to a full relate of the whole polygon whenever the line meets its
    boundary, which made rejecting shortcuts most of the cost of combing. The two differ only for a
    segment that touches the boundary without leaving (here: not covered).

    Attributes:
        geometry: the prepared polygonal geometry.
        boundary: its prepared boundary (rings as lines).
    """

    def __init__(self, geometry: BaseGeometry):
        self.geometry = geometry
        shapely.prepare(geometry)
        self.boundary = geometry.boundary
        shapely.prepare(self.boundary)

    def inside(self, points: np.ndarray) -> np.ndarray:
        """(m,) True for each of (m, 2) points in the region's interior (not on its boundary)."""
        return shapely.contains_xy(self.geometry, points[:, 0], points[:, 1])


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
        self._comb: list[tuple[_Region, _Rings]] | None = None
        self._core: _Region | None = None
        self.plans: dict[bytes, Travel] = {}

    @property
    def core(self) -> _Region:
        """The island shrunk by 2/3 of the inset (one extrusion width with PrusaSlicer's inset), with
        its edges: the comb rings lie inside it, so the pieces that straighten a walk keep off the
        outer perimeter's bead."""
        if self._core is None:
            self._core = _Region(self.polygon.buffer(-self.inset / 1.5, quad_segs=QUAD_SEGS))
        return self._core

    @property
    def comb(self) -> list[tuple[_Region, _Rings]]:
        """The island shrunk by `inset` (prepared pieces, each with its rings' edges): a combed travel
        walks their rings."""
        if self._comb is None:
            shrunk = self.polygon.buffer(-self.inset, quad_segs=QUAD_SEGS)
            pieces = [g for g in getattr(shrunk, "geoms", [shrunk]) if isinstance(g, Polygon) and not g.is_empty]
            self._comb = [(_Region(g), _rings_of(g)) for g in pieces]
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
        max_detour: a combed path longer than the straight move by more than this (mm) is not taken:
            the travel goes straight and leaves the part (PrusaSlicer's
            avoid_crossing_perimeters_max_detour); 0 = no cap.
    """

    def __init__(self, islands: list[Polygon], offset: np.ndarray, inset: float, cache: TravelCache | None = None,
                 max_detour: float = 0.0):
        off = np.asarray(offset, dtype=np.float64).reshape(2)
        self.inset = float(inset)
        self.max_detour = float(max_detour)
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
        out: list[Travel | None] = [None] * n
        todo: list[tuple[int, _Island, bytes]] = []  # travels to comb: row, island, plan key
        for k in range(n):
            a, b = starts[k], ends[k]
            if inside[k] or ia[k] < 0 or ia[k] != ib[k]:
                out[k] = _straight(a, b, not inside[k])
                continue
            island = self.islands[int(ia[k])]
            key = a.tobytes() + b.tobytes()
            out[k] = island.plans.get(key)
            if out[k] is None:
                todo.append((k, island, key))
        combed = _comb_paths([(island, starts[k], ends[k]) for k, island, _ in todo])
        for (k, island, key), path in zip(todo, combed):
            found = _straight(starts[k], ends[k], True) if path is None else Travel(path, False, polyline_length(path))
            island.plans[key] = found
            out[k] = found
        if self.max_detour > 0:
            for k, travel in enumerate(out):
                straight = float(np.hypot(*(ends[k] - starts[k])))
                if not travel.leaves_part and travel.length - straight > self.max_detour:
                    out[k] = _straight(starts[k], ends[k], True)
        return out


def _comb_paths(jobs: list[tuple[_Island, np.ndarray, np.ndarray]]) -> list[np.ndarray | None]:
    """Per (island, a (2,), b (2,)) job, the (m, 2) path from a to b inside the island, or None when
    its shrunk boundary cannot join them. The walks are found one by one; their straightening and
    the final check that each path stays in its island are shapely calls for all jobs at once."""
    middles = _comb_middles(jobs)
    valid = [k for k, m in enumerate(middles) if m is not None]
    out: list[np.ndarray | None] = [None] * len(jobs)
    if not valid:
        return out
    straight = _straighten_all([middles[k] for k in valid], [jobs[k][0].core for k in valid])
    for k, middle in zip(valid, straight):
        _, a, b = jobs[k]
        path = np.vstack([a, middle, b])
        out[k] = _distinct(path)
    paths = [out[k] for k in valid]
    lines = shapely.linestrings(np.vstack(paths), indices=np.repeat(np.arange(len(paths)), [len(p) for p in paths]))
    polygons = np.array([jobs[k][0].polygon for k in valid], dtype=object)
    for k, ok in zip(valid, shapely.covers(polygons, lines).tolist()):
        if not ok:
            out[k] = None
    return out


def _comb_middles(jobs: list[tuple[_Island, np.ndarray, np.ndarray]]) -> list[np.ndarray | None]:
    """Per (island, a, b) job, the (m, 2) unstraightened comb path from a's point on the island's comb
    piece to b's (both included; a -> a_in and b_in -> b stay as they are: a, b are often on the outer
    bead), or None when a and b are nearest to different comb pieces. The jobs on one piece are
    walked together."""
    out: list[np.ndarray | None] = [None] * len(jobs)
    groups: dict[tuple[int, int], list[int]] = {}  # (island, piece) -> jobs
    for k, (island, a, b) in enumerate(jobs):
        pieces = island.comb
        if not pieces:
            continue
        pa = 0
        if len(pieces) > 1:
            ends = shapely.points(np.array([a, b]))
            dist = np.array([shapely.distance(piece.geometry, ends) for piece, _ in pieces])  # (pieces, 2)
            pa, pb = int(np.argmin(dist[:, 0])), int(np.argmin(dist[:, 1]))
            if pa != pb:
                continue
        groups.setdefault((id(island), pa), []).append(k)
    for (_, pa), ks in groups.items():
        piece, rings = jobs[ks[0]][0].comb[pa]
        ends = _onto(piece, np.array([[jobs[k][1], jobs[k][2]] for k in ks]).reshape(-1, 2)).reshape(-1, 2, 2)
        for k, (a_in, b_in), walk in zip(ks, ends, _walks(piece, rings, ends[:, 0], ends[:, 1])):
            out[k] = _distinct(np.vstack([a_in, walk, b_in]))
    return out


def _distinct(path: np.ndarray) -> np.ndarray:
    """The (m, 2) path without the points within 1 µm (in x and y) of the one before."""
    keep = np.empty(len(path), dtype=bool)
    keep[0] = True
    np.any(np.abs(path[1:] - path[:-1]) > 1e-6, axis=1, out=keep[1:])
    return path[keep]


def _onto(piece: _Region, points: np.ndarray) -> np.ndarray:
    """(n, 2) points: each of (n, 2) `points` if the piece covers it, else the nearest point of the
    piece's boundary."""
    out = points.copy()
    outside = np.flatnonzero(~shapely.covers(piece.geometry, shapely.points(points)))
    for k in outside.tolist():
        out[k] = nearest_points(piece.boundary, shapely.points(points[k]))[0].coords[0]
    return out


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


def _walks(piece: _Region, rings: _Rings, a: np.ndarray, b: np.ndarray) -> list[np.ndarray]:
    """Per row of (T, 2) `a` and `b` (points of the piece), the (m, 2) points from a to b (both
    excluded) that replace each stretch of the segment outside the piece by a walk along the ring it
    crosses (first to last crossing of that ring, the shorter way). All T segments meet every edge of
    the piece's rings in one vectorised step."""
    d = b - a  # (T, 2)
    dd = np.einsum("ij,ij->i", d, d)
    step = 1e-3 / np.sqrt(np.where(dd < _EPS, 1.0, dd))
    probes = np.vstack([a + step[:, None] * d, b - step[:, None] * d])
    probe_inside = shapely.contains_xy(piece.geometry, probes[:, 0], probes[:, 1])
    starts_inside, ends_inside = probe_inside[:len(a)], probe_inside[len(a):]
    e = rings.end - rings.start  # (E, 2)
    denom = d[:, 0, None] * e[None, :, 1] - d[:, 1, None] * e[None, :, 0]  # (T, E)
    wx = rings.start[None, :, 0] - a[:, 0, None]
    wy = rings.start[None, :, 1] - a[:, 1, None]
    ok = np.abs(denom) > 1e-12
    safe = np.where(ok, denom, 1.0)
    t = (wx * e[None, :, 1] - wy * e[None, :, 0]) / safe  # along a -> b
    u = (wx * d[:, 1, None] - wy * d[:, 0, None]) / safe  # along the edge
    hit = ok & (t >= -1e-9) & (t <= 1 + 1e-9) & (u >= -1e-9) & (u <= 1 + 1e-9)
    hit &= ~(((t < 1e-6) & starts_inside[:, None]) | ((t > 1 - 1e-6) & ends_inside[:, None]))
    hit &= (dd >= _EPS)[:, None]
    edge_length = np.hypot(e[:, 0], e[:, 1])
    return [_walk_spans(rings, a[k], d[k], t[k], u[k], hit[k], edge_length) for k in range(len(a))]


def _walk_spans(rings: _Rings, a: np.ndarray, d: np.ndarray, t: np.ndarray, u: np.ndarray, hit: np.ndarray,
                edge_length: np.ndarray) -> np.ndarray:
    """The walk of one segment a -> a + d (2,) from its crossings `hit` (E,) of the rings' edges at
    parameters `t` (E,) along it and `u` (E,) along the edges (see _walks)."""
    idx = np.flatnonzero(hit)
    if len(idx) < 2:
        return np.zeros((0, 2))
    t_hit = t[idx]
    ring_hit = rings.ring[idx]
    s_hit = rings.arc[idx] + np.clip(u[idx], 0.0, 1.0) * edge_length[idx]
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


def _straighten_all(paths: list[np.ndarray], cores: list[_Region]) -> list[np.ndarray]:
    """Each (m, 2) path with points dropped while the shortcut stays inside its core (string pulling:
    from each kept point, the farthest later point reachable in one straight piece; neighbours always
    are). One shapely call per round tests every candidate shortcut of every path still going."""
    sizes = [len(p) for p in paths]
    flat = np.vstack(paths)
    owner = np.repeat(np.array([c.geometry for c in cores], dtype=object), sizes)
    inside = np.split(shapely.contains_xy(owner, flat[:, 0], flat[:, 1]), np.cumsum(sizes)[:-1])
    kept = [[0] for _ in paths]
    at = [0] * len(paths)
    going = [k for k, n in enumerate(sizes) if n > 2]
    while going:
        asks = []  # (path, candidate indices, farthest first)
        for k in going:
            i = at[k]
            if inside[k][i] and i + 2 < sizes[k]:
                asks.append((k, np.arange(sizes[k] - 1, i + 1, -1)))
            else:
                at[k] = i + 1
        if asks:
            counts = [len(later) for _, later in asks]
            starts = np.repeat(np.array([paths[k][at[k]] for k, _ in asks]), counts, axis=0)
            ends = np.vstack([paths[k][later] for k, later in asks])
            bounds = np.repeat(np.array([cores[k].boundary for k, _ in asks], dtype=object), counts)
            clear = ~shapely.intersects(bounds, shapely.linestrings(np.stack([starts, ends], axis=1)))
            lo = 0
            for (k, later), c in zip(asks, counts):
                ok = np.flatnonzero(clear[lo:lo + c])
                at[k] = int(later[ok[0]]) if len(ok) else at[k] + 1
                lo += c
        for k in going:
            kept[k].append(at[k])
        going = [k for k in going if at[k] < sizes[k] - 1]
    return [p if n <= 2 else p[kp] for p, n, kp in zip(paths, sizes, kept)]


def combing_inset(perimeter_width: float) -> float:
    """How far inside the walls combed travel runs, mm: PrusaSlicer's 1.5 perimeter spacings (with two
    perimeters, about the inner perimeter's middle)."""
    return 1.5 * perimeter_width
