"""Infill patterns: small generator classes that turn a region into extrusion lines.

Each pattern (in the style of pyslm's hatchers) is a frozen dataclass with a few properties and one
method, `fill(region, layer_index, z, spacing) -> list[(N, 2) float64 polylines]`, whose lines are
the centrelines of the extrusions, already clipped to `region` (the caller passes the region the
centrelines may reach, i.e. with the half-width and the perimeter overlap already accounted for).

`spacing` means the same for every pattern: the region area per unit length of line, so a pattern
filled at `spacing = width / density` covers the fraction `density` of the area whatever its
geometry (rectilinear: the line pitch; grid: two directions at pitch 2·spacing; triangles: three
at 3·spacing; gyroid: the period chosen to give that line length per area).

Lines sit on a global lattice (anchored at the origin of the part frame), so the lines of
successive layers stack on each other, which sparse infill needs to carry the layers above.
Clipping is one vectorised shapely intersection of the whole line set with the prepared region.
Rectilinear lines are joined into zig-zags: a straight link where it stays inside the region, else
a link along the region's boundary when that is short (as PrusaSlicer links infill along the
perimeter); grid, triangles and gyroid lines are left as clipped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

#: line length per unit area of a gyroid slice of period 2π, averaged over z (numerical integral;
#: it varies by about ±15 % with z)
GYROID_LENGTH_PER_AREA = 0.39137
#: clipped pieces shorter than this are dropped as numerical dust, mm
MIN_LINE_LENGTH = 1e-6
#: a bridge line's end within this of the layer below is anchored, mm
ANCHOR_TOLERANCE = 0.01


def _as_region(region: BaseGeometry) -> BaseGeometry | None:
    if region is None or region.is_empty:
        return None
    return region


def _line_pieces(lines: np.ndarray, region: BaseGeometry) -> tuple[list[np.ndarray], np.ndarray]:
    """Clip straight or polyline sample sets to `region`.

    Args:
        lines: (n, m, 2) n polylines of m points each.
        region: the clipping area.

    Returns:
        (pieces: list of (k, 2) arrays, source (len(pieces),) index of the input polyline of each piece).
    """
    if len(lines) == 0:
        return [], np.zeros(0, dtype=np.int64)
    geoms = shapely.linestrings(lines)
    shapely.prepare(region)
    clipped = shapely.intersection(geoms, region)
    parts, source = shapely.get_parts(clipped, return_index=True)
    if len(parts) == 0:
        return [], np.zeros(0, dtype=np.int64)
    # intersections may contain points (tangencies) and merged multi-part lines
    kinds = shapely.get_type_id(parts)
    flat, flat_source = [], []
    for part, src, kind in zip(parts, source, kinds):
        if kind == 1:  # LineString
            flat.append(part)
            flat_source.append(src)
        elif kind in (5, 7):  # MultiLineString, GeometryCollection
            for sub in shapely.get_parts(part):
                if shapely.get_type_id(sub) == 1:
                    flat.append(sub)
                    flat_source.append(src)
    if not flat:
        return [], np.zeros(0, dtype=np.int64)
    flat_arr = np.array(flat, dtype=object)
    lengths = shapely.length(flat_arr)
    keep = lengths > MIN_LINE_LENGTH
    coords, index = shapely.get_coordinates(flat_arr[keep], return_index=True)
    splits = np.flatnonzero(np.diff(index)) + 1
    pieces = np.split(coords, splits) if len(coords) else []
    return list(pieces), np.asarray(flat_source, dtype=np.int64)[keep]


def _rotation(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]])


class _Rings:
    """The rings (exteriors and holes) of a region, each with its arc-length table.

    Attributes:
        coords: per ring, (K + 1, 2) closed coordinates (first point repeated last), mm.
        cum: per ring, (K + 1,) arc length from the first point to each point, mm.
        edges: (E, 2, 2) every edge of every ring.
        edge_ring: (E,) ring index of each edge.
        edge_arc: (E,) arc length of each edge's start point on its ring, mm.
    """

    def __init__(self, region: BaseGeometry):
        rings = shapely.get_rings(shapely.get_parts(region))
        coords, index = shapely.get_coordinates(rings, return_index=True)
        same = index[1:] == index[:-1]  # consecutive points of one ring form an edge
        arc = np.r_[0.0, np.cumsum(np.where(same, np.hypot(*np.diff(coords, axis=0).T), 0.0))]  # over all rings
        splits = np.flatnonzero(~same) + 1  # where each ring after the first begins
        ring_start = arc[np.r_[0, splits]] if len(coords) else np.zeros(0)
        self.coords = np.split(coords, splits) if len(coords) else []
        self.cum = [a - a[0] for a in np.split(arc, splits)] if len(coords) else []
        self.edges = np.stack([coords[:-1][same], coords[1:][same]], axis=1)
        self.edge_ring = index[:-1][same]
        self.edge_arc = arc[:-1][same] - ring_start[self.edge_ring]


@dataclass
class ScanLines:
    """Lattice lines clipped to a region, with where each end meets the region's boundary.

    Attributes:
        segments: (n, 2, 2) each segment's start and end, running in +direction of its line.
        lattice: (n,) lattice index k of each segment's line.
        ring: (n, 2) index (in `rings`) of the ring each end lies on.
        arc: (n, 2) arc-length position of each end on that ring, mm.
        rings: the region's rings.
    """

    segments: np.ndarray
    lattice: np.ndarray
    ring: np.ndarray
    arc: np.ndarray
    rings: _Rings


def scan_lines(region: BaseGeometry, angle: float, pitch: float, rings: _Rings | None = None) -> ScanLines:
    """Lines at `angle` (radians, from +x) on the global lattice `k · pitch`, clipped to `region`.

    A scanline pass over all ring edges at once: in the frame where the lines are horizontal, each
    edge crosses the lattice lines its half-open y-range [y_lo, y_hi) spans; crossings sorted by
    (line, x) pair up inside / outside (even-odd, exact for valid polygons with holes). Each
    crossing keeps its edge, so a segment end knows its ring and arc position without a search.
    """
    rings = _Rings(region) if rings is None else rings  # (several angles over one region share them)
    rot = _rotation(angle)
    edges = rings.edges @ rot  # row-vector form of rot.T @ p, per endpoint
    empty = ScanLines(np.zeros((0, 2, 2)), np.zeros(0, dtype=np.int64), np.zeros((0, 2), dtype=np.int64),
                      np.zeros((0, 2)), rings)
    if len(edges) == 0:
        return empty
    y_a, y_b = edges[:, 0, 1], edges[:, 1, 1]
    lo, hi = np.minimum(y_a, y_b), np.maximum(y_a, y_b)
    k_first = np.ceil(lo / pitch).astype(np.int64)
    k_last = np.ceil(hi / pitch).astype(np.int64) - 1  # half-open: a line through the top vertex is not crossed
    count = np.maximum(k_last - k_first + 1, 0)
    if count.sum() == 0:
        return empty
    edge = np.repeat(np.arange(len(edges)), count)
    k = k_first[edge] + (np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count))
    y = k * pitch
    a, b = edges[edge, 0], edges[edge, 1]
    x = a[:, 0] + (y - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    order = np.lexsort((x, k))
    k, x, y, edge = k[order], x[order], y[order], edge[order]
    # pair crossings 0-1, 2-3, ... of each line (every line has an even number of crossings)
    starts = np.flatnonzero(np.r_[True, k[1:] != k[:-1]])
    rank = np.arange(len(k)) - np.repeat(starts, np.diff(np.r_[starts, len(k)]))
    first = np.flatnonzero(rank % 2 == 0)
    first = first[(first + 1 < len(k))]
    first = first[k[first + 1] == k[first]]
    first = first[(x[first + 1] - x[first]) > MIN_LINE_LENGTH]
    ends = np.stack([first, first + 1], axis=1)  # (n, 2) crossing index of each end
    local = np.stack([x[ends], y[ends]], axis=2)  # (n, 2, 2)
    segments = local @ rot.T  # back to the region's frame; x increases along +direction
    end_edge = edge[ends]
    along = np.hypot(*(local - edges[end_edge, 0]).transpose(2, 0, 1))  # rotation keeps lengths
    return ScanLines(segments, k[first], rings.edge_ring[end_edge], rings.edge_arc[end_edge] + along, rings)



def _layer_scan(region: BaseGeometry, angle_deg: float, alternate: bool, layer_index: int, spacing: float) -> ScanLines:
    """Scan lines of a rectilinear fill (`Rectilinear`, `Monotonic`) on layer `layer_index`: at `angle_deg`
    from +x, turned by 90° on odd layers when `alternate`, `spacing` mm apart."""
    angle = angle_deg + (90.0 if alternate and layer_index % 2 else 0.0)
    return scan_lines(region, math.radians(angle), spacing)

def parallel_lines(region: BaseGeometry, angle: float, pitch: float) -> tuple[list[np.ndarray], np.ndarray]:
    """The segments of `scan_lines` ((2, 2) each, running in +direction of the line) and their lattice indices."""
    scan = scan_lines(region, angle, pitch)
    return list(scan.segments), scan.lattice


def _boundary_path(rings: _Rings, ring: int, sa: float, sb: float, a: np.ndarray, b: np.ndarray,
                   max_length: float, tol: float = 1e-6) -> np.ndarray | None:
    """Points from `a` (arc position `sa`) to `b` (`sb`) along ring `ring`, the shorter way; None if
    longer than `max_length`."""
    cum, coords = rings.cum[ring], rings.coords[ring]
    length = cum[-1]
    ahead = (sb - sa) % length
    behind = length - ahead
    if min(ahead, behind) > max_length:
        return None
    cum, coords = cum[:-1], coords[:-1]
    if ahead <= behind:
        rel = (cum - sa) % length
        inner = np.flatnonzero((rel > tol) & (rel < ahead - tol))
    else:
        rel = (sa - cum) % length
        inner = np.flatnonzero((rel > tol) & (rel < behind - tol))
    inner = inner[np.argsort(rel[inner])]
    return np.vstack([a, coords[inner], b])


def connect_zigzag(
    scan: ScanLines, region: BaseGeometry, pitch: float,
    max_link: float | None = None, max_boundary_link: float | None = None,
) -> list[np.ndarray]:
    """Join parallel segments of adjacent lattice lines into zig-zag polylines.

    From the end of a segment on line k, the link goes to the nearest same-side end of an unused
    segment on line k + 1: straight when that is at most `max_link` long (default 2 · pitch) and
    inside `region`, else along the ring both ends lie on when that way is at most
    `max_boundary_link` (default 3 · pitch), as PrusaSlicer links its infill along the perimeter.
    That segment is then run backwards. Deterministic (segments taken by lattice index, then by
    position along the line). The straight links the walk is likely to test (`_likely_links`) are
    tested in one vectorised call beforehand; any other is tested when met.
    """
    segments, lattice = scan.segments, scan.lattice
    if len(segments) == 0:
        return []
    max_link = 2.0 * pitch if max_link is None else max_link
    max_boundary_link = 3.0 * pitch if max_boundary_link is None else max_boundary_link
    direction = segments[0][1] - segments[0][0]
    direction = direction / max(np.linalg.norm(direction), 1e-300)
    pos = segments[:, 0] @ direction
    order = np.lexsort((pos, lattice))
    lines, first = np.unique(lattice[order], return_index=True)
    by_line = dict(zip(lines.tolist(), np.split(order, first[1:])))  # line -> its segments along +direction
    with np.errstate(divide="ignore", invalid="ignore"):  # GEOS warns on zero-length sliver edges; the result is valid
        tolerant = region.buffer(1e-6, join_style="mitre")
    shapely.prepare(tolerant)
    inside = _likely_links(segments, lattice, order, direction, tolerant, max_link)
    used = np.zeros(len(segments), dtype=bool)
    nowhere = np.zeros(0, dtype=np.int64)
    result = []
    for seed in order.tolist():
        if used[seed]:
            continue
        used[seed] = True
        line = int(lattice[seed])
        points = [segments[seed][0], segments[seed][1]]
        tail_end = (seed, 1)  # (segment, end) the polyline currently ends at
        forward = True  # the polyline currently runs along +direction
        while True:
            on_next = by_line.get(line + 1, nowhere)
            candidates = on_next[~used[on_next]]
            if not len(candidates):
                break
            tail = points[-1]
            # entering the next line at the end on the same side, then running the other way
            side = 1 if forward else 0
            entry = segments[candidates, side]
            gaps = np.hypot(*(entry - tail).T)
            best = int(np.argmin(gaps))
            if gaps[best] > max(max_link, max_boundary_link):
                break
            chosen = int(candidates[best])
            link = None
            if gaps[best] <= max_link:
                straight = inside.get((tail_end[0], chosen, side))
                if straight is None:
                    straight = tolerant.covers(shapely.linestrings(np.array([tail, entry[best]])))
                if straight:
                    link = [entry[best]]
            if link is None and scan.ring[tail_end] == scan.ring[chosen, side]:
                arc = _boundary_path(scan.rings, int(scan.ring[tail_end]), float(scan.arc[tail_end]),
                                     float(scan.arc[chosen, side]), tail, entry[best], max_boundary_link)
                if arc is not None:
                    link = list(arc[1:])
            if link is None:
                break
            used[chosen] = True
            seg = segments[chosen]
            points.extend(link[:-1])
            points.extend([seg[1], seg[0]] if forward else [seg[0], seg[1]])
            tail_end = (chosen, 0 if forward else 1)
            forward = not forward
            line += 1
        result.append(np.array(points))
    return result


def _likely_links(segments: np.ndarray, lattice: np.ndarray, order: np.ndarray, direction: np.ndarray,
                  tolerant: BaseGeometry, max_link: float) -> dict[tuple[int, int, int], bool]:
    """{(segment, next segment, side): whether the straight link between their `side` ends (0 start,
    1 end) lies in `tolerant`} for every segment and side, to the one or two segments of the next
    lattice line whose same-side ends are beside it along the line, where the link is at most
    `max_link` long: the links `connect_zigzag` meets, in one vectorised covers call.

    Args:
        segments: (n, 2, 2) scan segments; lattice: (n,) their lines; order: (n,) segments sorted by
        line, then along `direction` (2,), the unit line direction.
    """
    out: dict[tuple[int, int, int], bool] = {}
    for side in (0, 1):
        ends = segments[:, side]
        along = ends @ direction
        keys = lattice[order] + 1j * along[order]  # complex keys sort by line, then along it
        ranked = np.argsort(keys, kind="stable")
        keys, ranked = keys[ranked], order[ranked]
        at = np.searchsorted(keys, (lattice + 1) + 1j * along)
        for step in (-1, 0):
            nb = at + step
            ok = (nb >= 0) & (nb < len(keys))
            source = np.flatnonzero(ok)
            target = ranked[nb[ok]]
            beside = lattice[target] == lattice[source] + 1
            source, target = source[beside], target[beside]
            short = np.hypot(*(ends[target] - ends[source]).T) <= max_link
            source, target = source[short], target[short]
            if len(source):
                held = shapely.covers(tolerant, shapely.linestrings(np.stack([ends[source], ends[target]], axis=1)))
                out.update(zip(zip(source.tolist(), target.tolist(), [side] * len(source)), held.tolist()))
    return out


@dataclass(frozen=True)
class Rectilinear:
    """Parallel lines at `angle` degrees, turned by 90° on odd layers when `alternate` (±45° by default).

    Attributes:
        angle: line direction on even layers, degrees from +x.
        alternate: turn the lines by 90° on odd layer indices.
        connect: join adjacent lines into zig-zags where the link stays inside the region.
    """

    angle: float = 45.0
    alternate: bool = True
    connect: bool = True

    def fill(self, region: BaseGeometry, layer_index: int, z: float, spacing: float) -> list[np.ndarray]:
        region = _as_region(region)
        if region is None or spacing <= 0:
            return []
        scan = _layer_scan(region, self.angle, self.alternate, layer_index, spacing)
        if self.connect:
            return connect_zigzag(scan, region, spacing)
        return list(scan.segments)


@dataclass(frozen=True)
class Monotonic:
    """Rectilinear lines printed in order across the surface (PrusaSlicer's monotonic fill): every
    line after the ones beside it on its lower side, so no line is laid against an edge already
    printed on its other side and the surface shows one sweep.

    The lines are cut into *monotonic regions* (`_monotonic_chains`, PrusaSlicer's MonotonicRegion):
    runs of segments on consecutive lattice lines where each overlaps just the one before it, so a
    hole or a notch splits the sweep into a run on each side of it instead of zig-zagging across it.
    A run's segments go alternately forwards and backwards, joined along the region's boundary where
    that is at most MONOTONIC_MAX_LINK pitches long (as connect_zigzag links its zig-zags), else by a
    straight link of at most two pitches inside the region. Runs come by their first line, then along
    it: every line still follows its lower neighbours. The order of the returned lines is the print order (the caller may
    reverse the whole sequence, never reorder it).

    Attributes:
        angle: line direction on even layers, degrees from +x.
        alternate: turn the lines by 90° on odd layer indices.
    """

    angle: float = 45.0
    alternate: bool = True
    ordered: ClassVar[bool] = True

    def fill(self, region: BaseGeometry, layer_index: int, z: float, spacing: float) -> list[np.ndarray]:
        region = _as_region(region)
        if region is None or spacing <= 0:
            return []
        scan = _layer_scan(region, self.angle, self.alternate, layer_index, spacing)
        if len(scan.segments) == 0:
            return []
        with np.errstate(divide="ignore", invalid="ignore"):
            tolerant = region.buffer(1e-6, join_style="mitre")
        shapely.prepare(tolerant)
        out = []
        for chain in _monotonic_chains(scan):
            out.extend(_linked_run(scan, chain, tolerant, 2.0 * spacing, MONOTONIC_MAX_LINK * spacing))
        return out


#: a monotonic run's segments are joined along the region's boundary up to this many pitches: lines that
#: meet the boundary at 14.5° or more (PrusaSlicer's own G-code links its monotonic lines 1.5 mm, 3.7 pitches,
#: apart along a hexagon's side; on the shared parts 4, 5 and 7 pitches gave the same gaps, 3 more)
MONOTONIC_MAX_LINK = 4.0


def _monotonic_chains(scan: ScanLines) -> list[np.ndarray]:
    """The scan's segments as runs (index arrays into scan.segments) on consecutive lattice lines, each
    segment overlapping (along the lines) only its run's previous one on the line below and that one
    only it; runs ordered by their first segment's line, then its position along the line. A run that
    starts on the line after the previous run's last segment, beside it, continues that run (as
    PrusaSlicer links a monotonic region to the next one it overlaps)."""
    segments, lattice = scan.segments, scan.lattice
    direction = segments[0, 1] - segments[0, 0]
    direction = direction / max(float(np.hypot(*direction)), 1e-300)
    ends = segments @ direction  # (n, 2) positions along the line (start ≤ end)
    lo, hi = ends.min(axis=1), ends.max(axis=1)
    order = np.lexsort((lo, lattice))
    lo, hi, line = lo[order], hi[order], lattice[order].astype(np.float64)
    # one sorted key per line and position, so the overlapping segments of the next line are a range
    base, span = float(lo.min()), float(hi.max() - lo.min()) + 1.0
    key_lo, key_hi = line * span + (lo - base), line * span + (hi - base)
    first = np.searchsorted(key_hi, (line + 1) * span + (lo - base), side="right")
    last = np.searchsorted(key_lo, (line + 1) * span + (hi - base), side="left") - 1
    successors = np.maximum(last - first + 1, 0)
    ranges = np.flatnonzero(successors > 0)
    cover = np.zeros(len(order) + 1, dtype=np.int64)
    np.add.at(cover, first[ranges], 1)
    np.add.at(cover, last[ranges] + 1, -1)
    predecessors = np.cumsum(cover[:-1])
    nxt = np.full(len(order), -1)
    one = ranges[successors[ranges] == 1]
    one = one[predecessors[first[one]] == 1]
    nxt[one] = first[one]
    has_prev = np.zeros(len(order), dtype=bool)
    has_prev[nxt[one]] = True
    chains: list[list[int]] = []
    for start in np.flatnonzero(~has_prev).tolist():
        run = [start]
        while nxt[run[-1]] >= 0:
            run.append(int(nxt[run[-1]]))
        before = chains[-1][-1] if chains else -1  # the previous run's last segment
        if before >= 0 and line[start] == line[before] + 1 and lo[start] < hi[before] and hi[start] > lo[before]:
            chains[-1].extend(run)  # the next run starts beside where this one ends: one sweep on, linkable
        else:
            chains.append(run)
    return [order[np.array(run)] for run in chains]


def _linked_run(scan: ScanLines, run: np.ndarray, tolerant: BaseGeometry, max_straight: float,
                max_boundary: float) -> list[np.ndarray]:
    """The segments `run` (indices into scan.segments, one per consecutive line) run alternately forwards
    and backwards, as polylines: two segments are one polyline where their facing ends are joined along
    the ring both lie on (at most `max_boundary` mm) or by a straight link (at most `max_straight` mm)
    that `tolerant` covers."""
    pieces: list[list[np.ndarray]] = []
    previous_end = None
    for n, index in enumerate(run.tolist()):
        seg = scan.segments[index]
        start_side = 1 if n % 2 else 0  # odd segments of a run go backwards
        start, end = seg[start_side], seg[1 - start_side]
        link = None
        if previous_end is not None:
            last, last_side = previous_end
            tail = scan.segments[last, last_side]
            if scan.ring[last, last_side] == scan.ring[index, start_side]:
                link = _boundary_path(scan.rings, int(scan.ring[last, last_side]), float(scan.arc[last, last_side]),
                                      float(scan.arc[index, start_side]), tail, start, max_boundary)
                link = None if link is None else list(link[1:-1])
            if link is None and float(np.hypot(*(start - tail))) <= max_straight:
                if tolerant.covers(shapely.linestrings(np.array([tail, start]))):
                    link = []
        if link is None:
            pieces.append([start, end])
        else:
            pieces[-1].extend(link + [start, end])
        previous_end = (index, 1 - start_side)
    return [np.array(p) for p in pieces]


def bridge_angle(region: BaseGeometry, anchors: BaseGeometry, spacing: float, step: float = 5.0) -> float:
    """The direction (degrees, 0–180) of bridge lines over `region` anchored in `anchors` (the layer
    below), as PrusaSlicer's BridgeDetector: lines at every 3 · `step` degrees, then at every `step`
    around the best of those, clipped to the region; a line is anchored when both its ends lie in
    `anchors`. The angle with the largest anchored share of its line length wins; of those within
    2 % of it, the one with the shortest mean anchored line (across the span, not along it). Ties:
    the smaller angle."""
    region = _as_region(region)
    if region is None or anchors is None or anchors.is_empty:
        return 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        grown = anchors.buffer(ANCHOR_TOLERANCE)
    shapely.prepare(grown)
    rings = _Rings(region)

    def score(angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        share, mean = np.zeros(len(angles)), np.full(len(angles), np.inf)
        for k, angle in enumerate(angles):
            segments = scan_lines(region, math.radians(angle), spacing, rings).segments
            if len(segments) == 0:
                continue
            length = np.hypot(*(segments[:, 1] - segments[:, 0]).T)
            ends = segments.reshape(-1, 2)
            held = shapely.contains_xy(grown, ends[:, 0], ends[:, 1]).reshape(-1, 2).all(axis=1)
            share[k] = length[held].sum() / length.sum()
            if held.any():
                mean[k] = length[held].mean()
        return share, mean

    def best(angles, share, mean) -> float:
        good = share >= share.max() - 0.02
        if not np.isfinite(mean[good]).any():
            return float(angles[int(np.argmax(share))])
        return float(angles[np.flatnonzero(good)[np.argmin(mean[good])]])

    coarse = np.arange(0.0, 180.0, 3.0 * step)  # then the best one's neighbourhood at `step`
    first = best(coarse, *score(coarse))
    fine = np.sort(np.mod(first + step * np.array([-2.0, -1.0, 0.0, 1.0, 2.0]), 180.0))
    return best(fine, *score(fine))


@dataclass(frozen=True)
class _LineFamilies:
    """Several straight line families through common lattice points, on every layer; with n families
    each is n · spacing apart, so the total line length per area is that of one family at `spacing`.

    Attributes:
        angle: direction of the first family, degrees.
    """

    angle: float = 45.0
    FAMILIES: ClassVar[tuple[float, ...]] = ()  # directions of the families relative to `angle`, degrees

    def fill(self, region: BaseGeometry, layer_index: int, z: float, spacing: float) -> list[np.ndarray]:
        region = _as_region(region)
        if region is None or spacing <= 0:
            return []
        out: list[np.ndarray] = []
        for extra in self.FAMILIES:
            segments, _ = parallel_lines(region, math.radians(self.angle + extra), len(self.FAMILIES) * spacing)
            out.extend(segments)
        return out


@dataclass(frozen=True)
class Grid(_LineFamilies):
    """Two crossing line families, `angle` and `angle` + 90°, on every layer (pitch 2 · spacing)."""

    FAMILIES: ClassVar[tuple[float, ...]] = (0.0, 90.0)


@dataclass(frozen=True)
class Triangles(_LineFamilies):
    """Three line families 60° apart through common lattice points (pitch 3 · spacing): a triangular
    grid (families through the origin with normals 60° apart meet three at a time, n0 − n1 + n2 = 0)."""

    FAMILIES: ClassVar[tuple[float, ...]] = (0.0, 60.0, 120.0)


@dataclass(frozen=True)
class Gyroid:
    """Slices of the gyroid sin x cos y + sin y cos z + sin z cos x = 0, a 3D pattern.

    The period is set so the slice has 1 / spacing of line per unit area on average. In each slice
    the curve is solved in closed form: y(x) where |cos z| >= |sin z| and x(y) elsewhere, which keeps
    the solution continuous (a cos y + b sin y = c has a solution wherever it is used).

    Attributes:
        resolution: sampling step along the curves, mm.
    """

    resolution: float = 0.2

    def fill(self, region: BaseGeometry, layer_index: int, z: float, spacing: float) -> list[np.ndarray]:
        region = _as_region(region)
        if region is None or spacing <= 0:
            return []
        omega = 1.0 / (GYROID_LENGTH_PER_AREA * spacing)  # scaled coordinate = omega · mm
        period = 2.0 * math.pi / omega
        (x0, y0, x1, y1) = region.bounds
        zs = omega * z
        swap = abs(math.cos(zs)) < abs(math.sin(zs))
        # run along u (x, or y when swapped); curves repeat every period in v
        u0, u1, v0, v1 = (y0, y1, x0, x1) if swap else (x0, x1, y0, y1)
        step = min(self.resolution, period / 16.0)
        n = max(2, int(math.ceil((u1 - u0) / step)) + 1)
        u = np.linspace(u0 - step, u1 + step, n + 2)
        us = omega * u
        if swap:  # cos(y) sin(x) + sin(z) cos(x) = -sin(y) cos(z), solved for x
            a, b, c = np.cos(us), math.sin(zs), -np.sin(us) * math.cos(zs)
            phi = np.arctan2(a, b)
        else:  # sin(x) cos(y) + cos(z) sin(y) = -sin(z) cos(x), solved for y
            a, b, c = np.sin(us), math.cos(zs), -math.sin(zs) * np.cos(us)
            phi = np.arctan2(b, a)
        phi = np.unwrap(phi)  # atan2 may jump by 2π where its first argument changes sign
        radius = np.hypot(a, b)
        spread = np.arccos(np.clip(c / radius, -1.0, 1.0))
        curves = []
        for branch in (phi + spread, phi - spread):
            lo = math.floor((omega * v0 - branch.max()) / (2 * math.pi)) - 1
            hi = math.ceil((omega * v1 - branch.min()) / (2 * math.pi)) + 1
            for k in range(lo, hi + 1):
                v = (branch + 2 * math.pi * k) / omega
                curves.append(np.column_stack([v, u]) if swap else np.column_stack([u, v]))
        pieces, _ = _line_pieces(np.array(curves), region)
        return pieces


PATTERNS = {"rectilinear": Rectilinear, "grid": Grid, "triangles": Triangles, "gyroid": Gyroid}


def make_pattern(name: str, angle: float = 45.0, connect: bool = True):
    """The pattern generator for `name` (one of PATTERNS) at `angle` degrees (rectilinear: `connect` zig-zags)."""
    if name == "gyroid":
        return Gyroid()
    if name == "rectilinear":
        return Rectilinear(angle=angle, connect=connect)
    return PATTERNS[name](angle=angle)


def total_length(lines: list[np.ndarray]) -> float:
    """Summed length of polylines, mm."""
    return float(sum(np.hypot(*np.diff(line, axis=0).T).sum() for line in lines))
