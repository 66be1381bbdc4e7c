"""Reference hole finder from cross-sections: an independent yardstick for holeopt.holes.

Used only by tests and benchmarks to measure the recall and precision of the hole detector. It
imports nothing from holeopt or gcodegen and reads the STL with numpy-stl.

Sections. The mesh is cut by planes perpendicular to each cutting direction, `spacing` mm apart, at
heights (i + PLANE_PHASE)·spacing: the irrational phase keeps planes off the round numbers CAD
exporters put vertex rings on. Which side of a plane a vertex lies on is decided once, by the integer
index of the last plane at or below it, so both facets of an edge agree on whether it is cut. Only
facets whose range spans a plane are cut. The cut segments are chained into closed loops through the
mesh edges they start and end on (vectorised; no coordinate matching), oriented by the facets'
winding so that material lies on their left: outer boundaries run counter-clockwise seen from
+direction, the boundaries of voids clockwise. The clockwise loops are the interior rings of the
section's polygons (`section_polygons` builds those with shapely; the tests check both agree).

Circles. The corners of a loop are its points that are neither near-duplicates of the previous one
nor collinear with their neighbours. A plane sees a circle

- whole: a clockwise (inner) loop with ≥ MIN_CORNERS corners on one least-squares circle within
  corner_tol (1 % of r + 0.01 mm), none more than MAX_CORNER_STEP_DEG from the next (a hexagonal nut
  trap is no circle);
- interrupted: on any loop, inner or outer, a run of consecutive clockwise-turning corners (void
  inside the circle) on one circle within corner_tol, covering ≥ MIN_ARC_DEG of arc: a bore cut open
  by a slot, a bore opening into a cross bore or out of the part (a U-channel on the outer loop), the
  round part of a teardrop or a D-hole. Runs start from circles through three corners that agree
  from corner to corner: the corner and its neighbours, and, for each scale s of ARC_SCALES (up to
  1/ARC_SCALE_PERIMETERS of the loop), the corner and the corners s mm along the loop either side.
  The scales are for walls whose facets join vertex rings of different tessellations (a ring with
  extra vertices, as CAD exporters write them): the cut points are dense and scattered off the
  circle by a few µm, no three neighbours give the circle, but corners a few tenths of r apart do.
  A run grows along its circle as far as the corners stay on it (corner_tol) and go on clockwise;
  the coverage is the arc between its end corners, trimmed to the cut points on the wall (below).

and in both cases the cut facets are a cylinder's: either all parallel to the axis (within
PARALLEL_DEG: a prism), or the end vertices of the cut edges lie on one circle within vertex_tol
(0.3 % of r + 0.005 mm). That test tells a cylinder from a cone, fillet or sphere slice, and gives the
radius from the vertices, which lie on the true surface even where the wall is tessellated in bands
(rings each turned by half a segment from the last, whose cut points lie inside the circle by up to
r·(1 − cos(π/2n))). The diameter is twice that vertex-circle radius (for a prism its farthest
vertex: vertices a crossing surface adds on the flat sides lie inside). An arc is tested point by
point (`_arc_walls`): a cut point is on the wall when its facet is parallel to the axis or its
edge's end vertices lie on the vertex circle; the arc must start and end on the wall and have at
most MAX_OFF_WALL_SHARE of its sweep off it (a tangent flat's cut edges, the small step where two
faces of one wall meet in the plane). A cone, fillet or sphere slice has no point on the wall.

Walls and bores. Circles on ≥ MIN_SEEN_PLANES consecutive planes with the same centre (0.02 mm +
0.5 % of r) and radius (0.02 mm + 1 % of r) form a wall. A wall grows through the adjacent planes
where part of it is still there (≥ 2 cut points on its circle on wall facets, any coverage): where
it ends on a curved surface or another hole crosses it. Walls of one circle whose planes meet, or
whose gap is all planes where the wall is partly there or its disk is empty space (a bore through a
cavity or a wider cross bore), are one wall; the planes without the circle seen whole or as a ≥ 270°
arc are its `partial_depth`. A wall's depth is the extent of its planes plus one spacing: where it
ends on surfaces perpendicular to the axis this is within one spacing of its true length (each end
falls anywhere between two planes), its centre within half a spacing. Coaxial walls that touch along
the axis (gap ≤ TOUCH_GAP) are the steps of one bore (a counterbore's two diameters, a first-layer
relief ring); the bore's principal step is the deepest.

Directions. X, Y and Z always; with `extra_directions`, also up to MAX_EXTRA_DIRECTIONS found from
the mesh alone (`candidate_directions`: clusters of the cross products of the normals of facets
meeting at a slight angle, which point along the rulings of cylinders whose tessellation has edges
along the axis). A bore found again along an extra direction within 5° of one already found is
dropped.

Not seen: holes on any other axis, among them tilted holes tessellated in bands (no rulings) and
holes within DISTINCT_DIRECTION_DEG of a cut direction but not on it; walls seen on fewer than two
planes (shallower than about 0.2 mm at the default spacing); drafted walls whose vertex radii differ
by more than vertex_tol; arcs under 270° (half-open slots, 180° U-channels, the ends of obround
slots); circles of fewer than 6 corners or steps over 45° (coarser than an octagon); walls whose
vertices are off the cylinder and whose facets are not parallel to its axis; arcs with more than
MAX_OFF_WALL_SHARE of their sweep on other facets.

Speed, measured on this 2-core machine (one process, while other jobs shared it): all 53 parts of
../shared/models, X/Y/Z and the extra directions at the default 0.1 mm: 19.5 s of CPU (20 s wall),
1.2 times as long as without the arc scales; the slowest part, B_Drive_Frame_Lower_x1 (8
directions), 1.8 s. Deterministic: the same mesh gives the same bores in the same order.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np
import shapely
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree
from stl import mesh as stl_mesh

#: planes at heights (i + PLANE_PHASE)·spacing; 1/√5 keeps them ≥ 4.7 µm off multiples of 0.01 mm
PLANE_PHASE = 1.0 / math.sqrt(5.0)
MIN_CORNERS = 6
MIN_ARC_DEG = 270.0
#: arc ends land on vertices, whose angles carry float32 rounding
ARC_SLACK_DEG = 0.5
#: facets this close to parallel to the axis are a prism's sides
PARALLEL_DEG = 0.25
#: the widest angle between consecutive corners of a circle (a hexagonal nut trap has 60°)
MAX_CORNER_STEP_DEG = 45.0
#: distances along a loop (mm) between the corners whose circles find arcs on finely cut walls
ARC_SCALES = tuple(0.3 * 3.0**k for k in range(8))
#: a scale is tried on loops at least this many times as long
ARC_SCALE_PERIMETERS = 12.0
#: at each scale, the circle of one corner per this share of the scale along the loop is tried
ARC_SAMPLE_STEP = 1.0 / 3.0
#: the largest share of an interrupted circle's arc on cut facets that are not its wall's
MAX_OFF_WALL_SHARE = 0.1
#: a wall is a circle seen on at least this many consecutive planes (one is a cone or sphere slice)
MIN_SEEN_PLANES = 2
TOUCH_GAP = 0.3
MAX_EXTRA_DIRECTIONS = 6
MIN_DIRECTION_SUPPORT = 10.0
MAX_CLUSTERS = 30
#: a cluster's facet normals must turn this far about it (not a cone generator, a fillet's ring)
MIN_DIRECTION_AZIMUTH_DEG = 240.0
#: the largest angle between two facets of one tessellated round (a 12-gon has 30°)
MAX_BEND_DEG = 31.0
#: extra directions closer than this to one already cut are not cut again
DISTINCT_DIRECTION_DEG = 2.0
DUPLICATE_TOL = 1e-5
COLLINEAR_TOL = 1e-5
AXES = np.eye(3)


def corner_tol(radius):
    """Largest radial deviation (mm) of a loop corner from its circle: 1 % of r + 0.01 mm."""
    return 0.01 * radius + 0.01


def vertex_tol(radius):
    """Largest spread (mm) of the distances of a wall's vertices from its axis, and largest
    deviation of one vertex from the wall's radius: 0.3 % of r + 0.005 mm."""
    return 0.003 * radius + 0.005


def centre_tol(radius):
    """Largest distance (mm) between the centres of one wall's circles in two planes."""
    return 0.02 + 0.005 * radius


def radius_tol(radius):
    """Largest difference (mm) between the radii of one wall's circles in two planes."""
    return 0.02 + 0.01 * radius


# --------------------------------------------------------------------------------------------------
# results


@dataclass(frozen=True, eq=False)
class RefStep:
    """One cylindrical wall of a bore.

    Attributes:
        axis: (3,) unit cutting direction, sign normalised (largest |component| positive).
        center: (3,) point on the axis at mid-span, mm.
        diameter: twice the mean, over the planes that see it, of the radius of the circle through
            the end vertices of the cut edges (the farthest vertex for a prism: see
            `_vertex_circles`), mm.
        depth: span length = extent of the planes that see it + one spacing, mm.
        span: (lo, hi) of the wall along `axis` (coordinates p·axis), mm; hi − lo = depth.
        coverage_deg: smallest arc seen on the planes where the circle was found (360 for full).
        partial_depth: mm of `depth` on planes where the circle is not seen whole or as a ≥ 270° arc:
            the wall is only partly there (a crossing hole, an end on a curved face) or the bore
            crosses empty space (a cavity, a wider cross bore) between two stretches of wall.
    """

    axis: np.ndarray
    center: np.ndarray
    diameter: float
    depth: float
    span: tuple[float, float]
    coverage_deg: float
    partial_depth: float

    @property
    def radius(self) -> float:
        return self.diameter / 2.0


@dataclass(frozen=True, eq=False)
class RefBore:
    """A bore: coaxial walls that touch along the axis. Its own figures are its principal step's.

    Attributes:
        axis: (3,) unit axis, sign normalised.
        center: (3,) principal step's centre, mm.
        diameter: principal step's diameter, mm.
        depth: principal step's depth, mm.
        span: (lo, hi) along `axis` of all steps together, mm.
        coverage_deg: principal step's coverage.
        steps: the walls, ordered along `axis`; the principal one is the deepest.
    """

    axis: np.ndarray
    center: np.ndarray
    diameter: float
    depth: float
    span: tuple[float, float]
    coverage_deg: float
    steps: tuple[RefStep, ...]

    @property
    def radius(self) -> float:
        return self.diameter / 2.0

    @property
    def principal(self) -> RefStep:
        return max(self.steps, key=lambda s: (s.depth, s.coverage_deg, s.diameter))

    @property
    def seen_depth(self) -> float:
        """The principal step's depth less its partial depth: how deep the bore is seen whole or as
        a ≥ 270° arc, mm."""
        principal = self.principal
        return principal.depth - principal.partial_depth


@dataclass(frozen=True, eq=False)
class Scan:
    """What `scan` found: the bores and the directions it cut ((D, 3) unit, X, Y, Z first)."""

    bores: tuple[RefBore, ...]
    directions: np.ndarray
    spacing: float


def find_holes(path, spacing: float = 0.1, min_depth: float = 0.0) -> list[RefBore]:
    """The bores of the STL at `path` whose principal step is ≥ `min_depth` mm deep (see `scan`)."""
    return list(scan(path, spacing, min_depth).bores)


def scan(source, spacing: float = 0.1, min_depth: float = 0.0, extra_directions: bool = True) -> Scan:
    """Cut the mesh along X, Y, Z (and, with `extra_directions`, the directions of
    `candidate_directions`) every `spacing` mm and return its bores, principal depth ≥ `min_depth` mm.

    Args:
        source: STL path, or (F, 3, 3) triangle corners in mm (closed, consistently wound).
        spacing: distance between cutting planes, mm.
        min_depth: shallower bores are left out, mm.
        extra_directions: also cut along ruling directions found from the facet normals.
    """
    mesh = _Welded.build(_triangles(source))
    directions = [AXES[k] for k in range(3)]
    if extra_directions:
        directions += list(candidate_directions(mesh))
    bores: list[RefBore] = []
    for direction in directions:
        sections = _Sections.cut(mesh, direction, spacing)
        found = [b for b in _bores(_walls(sections), sections) if b.depth >= min_depth]
        bores += [b for b in found if not any(_seen_before(b, other) for other in bores)]
    return Scan(tuple(bores), np.array(directions).reshape(-1, 3), float(spacing))


def _seen_before(bore: RefBore, other: RefBore) -> bool:
    """`bore` (cut along a later direction) is `other` seen again at a slight tilt."""
    if abs(bore.axis @ other.axis) < math.cos(math.radians(5.0)):
        return False
    offset = bore.center - other.center
    along = offset @ other.axis
    off_axis = np.linalg.norm(offset - along * other.axis)
    half = 0.5 * (bore.span[1] - bore.span[0] + other.span[1] - other.span[0])
    return (
        off_axis <= 0.1 + 0.05 * other.radius
        and abs(bore.diameter - other.diameter) <= 2 * radius_tol(other.radius)
        and abs(along) <= half
    )


def read_triangles(path) -> np.ndarray:
    """(F, 3, 3) float64 facet corners of a binary or ASCII STL, mm, read with numpy-stl."""
    data = stl_mesh.Mesh.from_file(os.fspath(path), calculate_normals=False)
    return np.asarray(data.vectors, dtype=np.float64) + 0.0


def _triangles(source) -> np.ndarray:
    if isinstance(source, (str, os.PathLike)):
        return read_triangles(source)
    return np.asarray(source, dtype=np.float64).reshape(-1, 3, 3) + 0.0


def sign_normalise(axis) -> np.ndarray:
    """(3,) unit `axis` with the sign that makes its largest |component| positive."""
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    return (-axis if axis[int(np.argmax(np.abs(axis)))] < 0 else axis) + 0.0


# --------------------------------------------------------------------------------------------------
# mesh topology


@dataclass(frozen=True, eq=False)
class _Welded:
    """A triangle soup welded by exact coordinates.

    vertices (V, 3) mm; corners (F, 3) vertex ids; corner_edges (F, 3) id of edge corner j → j+1;
    edge_vertices (E, 2) vertex ids, lower first; normals (F, 3) unit facet normals from the winding
    (zero for degenerate facets). Winding flipped if the signed volume is negative, so that normals
    point out.
    """

    vertices: np.ndarray
    corners: np.ndarray
    corner_edges: np.ndarray
    edge_vertices: np.ndarray
    normals: np.ndarray

    @staticmethod
    def build(triangles: np.ndarray) -> "_Welded":
        volume = np.einsum("ij,ij->", triangles[:, 0], np.cross(triangles[:, 1], triangles[:, 2]))
        if volume < 0:
            triangles = triangles[:, ::-1]
        vertices, inverse = np.unique(triangles.reshape(-1, 3), axis=0, return_inverse=True)
        corners = inverse.reshape(-1, 3)
        ends = np.stack([corners, np.roll(corners, -1, axis=1)], axis=-1)
        lo, hi = ends.min(axis=-1), ends.max(axis=-1)
        keys, edges = np.unique(lo * len(vertices) + hi, return_inverse=True)
        edge_vertices = np.stack([keys // len(vertices), keys % len(vertices)], axis=1)
        tri = vertices[corners]
        normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        length = np.linalg.norm(normals, axis=1)[:, None]
        normals = np.divide(normals, length, out=np.zeros_like(normals), where=length > 0)
        return _Welded(vertices, corners, edges.reshape(-1, 3), edge_vertices, normals)


def frame(direction) -> np.ndarray:
    """(3, 3) rows e1, e2, d: section coordinates (e1, e2) and height d, with e1 × e2 = d.
    For X, Y, Z: (Y, Z, X), (Z, X, Y), (X, Y, Z)."""
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    k = int(np.argmax(np.abs(d)))
    helper = AXES[(k + 1) % 3]
    e1 = helper - (helper @ d) * d
    e1 /= np.linalg.norm(e1)
    return np.array([e1, np.cross(d, e1), d])


# --------------------------------------------------------------------------------------------------
# sections


@dataclass(frozen=True, eq=False)
class _Sections:
    """All loops of the sections along one direction, ordered by plane.

    points (n, 2) loop points in section coordinates, mm, each loop in order (material on its left);
    end_a, end_b (n, 2) the end vertices of the mesh edge each point lies on; point_plane (n,) plane
    index; loop_start (L + 1,) offsets of the loops in `points`; loop_plane (L,); area (L,) signed
    area, mm² (negative: a void's boundary); point_next (n,) index of the next point of its loop;
    tilt (n,) |n·d| of the facet cut by the segment from each point: sine of its angle to the axis.
    """

    direction: np.ndarray
    basis: np.ndarray
    spacing: float
    points: np.ndarray
    end_a: np.ndarray
    end_b: np.ndarray
    point_plane: np.ndarray
    loop_start: np.ndarray
    loop_plane: np.ndarray
    area: np.ndarray
    point_next: np.ndarray
    tilt: np.ndarray

    def height(self, plane) -> np.ndarray:
        """Height (mm along the direction) of plane index `plane`."""
        return (np.asarray(plane, dtype=np.float64) + PLANE_PHASE) * self.spacing

    def plane_points(self, plane: int) -> slice:
        lo, hi = np.searchsorted(self.point_plane, [plane, plane + 1])
        return slice(int(lo), int(hi))

    @staticmethod
    def cut(mesh: _Welded, direction, spacing: float) -> "_Sections":
        basis = frame(direction)
        height = mesh.vertices @ basis[2]
        flat = mesh.vertices @ basis[:2].T
        # the last plane at or below each vertex: one integer decides every side test
        rank = np.floor(height / spacing - PLANE_PHASE).astype(np.int64)
        facet, plane, start_edge, end_edge = _crossings(rank[mesh.corners], mesh.corner_edges)
        succ = _successors(plane, start_edge, end_edge, len(mesh.edge_vertices))
        order, loop_start = _cycles(succ, plane)
        plane, start_edge, facet = plane[order], start_edge[order], facet[order]
        a, b = mesh.edge_vertices[start_edge].T
        t = ((plane + PLANE_PHASE) * spacing - height[a]) / (height[b] - height[a])
        points = flat[a] + np.clip(t, 0.0, 1.0)[:, None] * (flat[b] - flat[a])
        loop_plane = plane[loop_start[:-1]]
        point_next = _cyclic_next(loop_start)
        return _Sections(
            np.asarray(direction, dtype=np.float64), basis, float(spacing), points, flat[a], flat[b], plane,
            loop_start, loop_plane, _signed_areas(points, loop_start, point_next), point_next,
            np.abs(mesh.normals[facet] @ basis[2]),
        )


def _crossings(facet_rank: np.ndarray, corner_edges: np.ndarray):
    """Every (facet, plane) cut. Plane i cuts a facet when min rank < i ≤ max rank of its corners.

    Returns facet (n,), plane (n,), start_edge (n,), end_edge (n,): the segment runs from the edge
    whose corners go from above to below the plane (walking the facet's winding) to the edge going
    from below to above, which puts the material on the segment's left.
    """
    lo, hi = facet_rank.min(axis=1), facet_rank.max(axis=1)
    count = hi - lo
    facet = np.repeat(np.arange(len(count)), count)
    first = np.cumsum(count) - count
    plane = lo[facet] + 1 + (np.arange(len(facet)) - first[facet])
    below = facet_rank[facet] < plane[:, None]
    below_next = np.roll(below, -1, axis=1)
    up = np.argmax(below & ~below_next, axis=1)
    down = np.argmax(~below & below_next, axis=1)
    return facet, plane, corner_edges[facet, down], corner_edges[facet, up]


def _successors(plane, start_edge, end_edge, n_edges: int) -> np.ndarray:
    """(n,) index of the segment starting where each segment ends (same plane, same edge), −1 if
    none. Where several segments share a point (a non-manifold edge) they are paired in order."""
    base = plane.min() if len(plane) else 0
    start_key = (plane - base) * n_edges + start_edge
    end_key = (plane - base) * n_edges + end_edge
    by_start = np.argsort(start_key)
    starts = start_key[by_start]
    if (np.diff(starts) > 0).all():
        pos = np.minimum(np.searchsorted(starts, end_key), len(starts) - 1)
        succ = by_start[pos]
        succ[starts[pos] != end_key] = -1
        if (np.bincount(succ[succ >= 0], minlength=len(succ)) <= 1).all():
            return succ
    by_end = np.argsort(end_key, kind="stable")
    ends = end_key[by_end]
    rank_in_key = np.arange(len(ends)) - np.searchsorted(ends, ends, side="left")
    pos = np.searchsorted(starts, ends, side="left") + rank_in_key
    found = pos < len(starts)
    found[found] = starts[pos[found]] == ends[found]
    succ = np.full(len(plane), -1, dtype=np.int64)
    succ[by_end[found]] = by_start[pos[found]]
    return succ


def _cycles(succ: np.ndarray, plane: np.ndarray):
    """Order segments along their loops. Returns order (m,) segment indices, loop by loop, each
    from its lowest-numbered segment, loops by (plane, lowest segment); loop_start (L + 1,) offsets.
    Segments on open chains (an open mesh) are left out."""
    n = len(succ)
    idx = np.flatnonzero(_on_cycles(succ))
    if len(idx) == 0:
        return idx, np.zeros(1, dtype=np.int64)
    local = np.full(n, -1, dtype=np.int64)
    local[idx] = np.arange(len(idx))
    jump = local[succ[idx]]
    m = len(idx)
    graph = coo_matrix((np.ones(m, dtype=np.int8), (np.arange(m), jump)), shape=(m, m))
    n_loops, label = connected_components(graph, directed=True, connection="weak")
    root = np.full(n_loops, m, dtype=np.int64)
    np.minimum.at(root, label, np.arange(m))
    length = np.bincount(label, minlength=n_loops)
    jump[root] = root
    steps = np.ones(m, dtype=np.int64)
    steps[root] = 0
    for _ in range(max(1, int(np.ceil(np.log2(length.max() + 1))))):
        steps = steps + steps[jump]
        jump = jump[jump]
    position = (length[label] - steps) % length[label]
    loop_order = np.lexsort((root, plane[idx[root]]))
    loop_rank = np.empty(n_loops, dtype=np.int64)
    loop_rank[loop_order] = np.arange(n_loops)
    loop_start = np.r_[0, np.cumsum(length[loop_order])].astype(np.int64)
    order = np.empty(m, dtype=np.int64)
    order[loop_start[loop_rank[label]] + position] = idx
    return order, loop_start


def _on_cycles(succ: np.ndarray) -> np.ndarray:
    """(n,) bool: segment lies on a closed loop of the successor map."""
    n = len(succ)
    if (succ >= 0).all():
        return np.ones(n, dtype=bool)
    jump = np.r_[np.where(succ >= 0, succ, n), n]
    for _ in range(int(np.ceil(np.log2(n + 1))) + 1):
        jump = jump[jump]
    return jump[:n] != n


def _signed_areas(points: np.ndarray, loop_start: np.ndarray, nxt: np.ndarray) -> np.ndarray:
    """(L,) shoelace areas of the loops (offsets `loop_start`, next point `nxt`), mm²
    (counter-clockwise positive)."""
    if len(loop_start) < 2:
        return np.zeros(0)
    cross = points[:, 0] * points[nxt, 1] - points[nxt, 0] * points[:, 1]
    return 0.5 * np.add.reduceat(cross, loop_start[:-1])


def _length(vectors: np.ndarray) -> np.ndarray:
    """(k,) lengths of (k, 2) vectors."""
    return np.hypot(vectors[:, 0], vectors[:, 1])


def _cyclic_next(starts: np.ndarray) -> np.ndarray:
    """(n,) index of the next element in its group (cyclic); groups given by offsets (G + 1,)."""
    counts = np.diff(starts)
    group = np.repeat(np.arange(len(counts)), counts)
    pos = np.arange(starts[-1]) - starts[group]
    return starts[group] + (pos + 1) % counts[group]


def _cyclic_prev(starts: np.ndarray) -> np.ndarray:
    counts = np.diff(starts)
    group = np.repeat(np.arange(len(counts)), counts)
    pos = np.arange(starts[-1]) - starts[group]
    return starts[group] + (pos - 1) % counts[group]


def section_polygons(source, direction, plane: int, spacing: float = 0.1):
    """The section of the mesh by plane index `plane` (height (plane + PLANE_PHASE)·spacing mm along
    `direction`) as a shapely MultiPolygon in section coordinates (`frame(direction)` rows e1, e2):
    each counter-clockwise loop a shell, each clockwise loop a hole of the smallest shell around it."""
    mesh = _Welded.build(_triangles(source))
    sections = _Sections.cut(mesh, direction, spacing)
    loops = np.flatnonzero(sections.loop_plane == plane)
    rings = [sections.points[sections.loop_start[i] : sections.loop_start[i + 1]] for i in loops]
    shells = [shapely.Polygon(r) for r, i in zip(rings, loops) if sections.area[i] > 0]
    holes: list[list[np.ndarray]] = [[] for _ in shells]
    for ring, i in zip(rings, loops):
        if sections.area[i] < 0:
            inside = [k for k, s in enumerate(shells) if s.contains(shapely.Point(ring[0]))]
            if inside:
                holes[min(inside, key=lambda k: shells[k].area)].append(ring)
    return shapely.MultiPolygon([shapely.Polygon(s.exterior.coords, h) for s, h in zip(shells, holes)])


# --------------------------------------------------------------------------------------------------
# circles in one plane


@dataclass(frozen=True, eq=False)
class _Circles:
    """Circles seen on the planes: plane (k,), centre (k, 2) and radius (k,) of the vertex circle,
    mm, coverage (k,) degrees."""

    plane: np.ndarray
    centre: np.ndarray
    radius: np.ndarray
    coverage: np.ndarray


def _corners(sections: _Sections):
    """Loop points that are corners: neither a near-duplicate of the previous point nor collinear
    with their neighbours. Returns (indices into sections.points, offsets (L + 1,) per loop)."""
    points = sections.points
    prev = np.empty_like(sections.point_next)
    prev[sections.point_next] = np.arange(len(prev))
    distinct = _length(points - points[prev]) > DUPLICATE_TOL
    distinct[sections.loop_start[:-1][np.diff(sections.loop_start) == 1]] = True
    kept = np.flatnonzero(distinct)
    starts = _regroup(sections.loop_start, kept)
    p = points[kept]
    before, after = p[_cyclic_prev(starts)], p[_cyclic_next(starts)]
    chord = after - before
    rel = p - before
    cross = chord[:, 0] * rel[:, 1] - chord[:, 1] * rel[:, 0]
    off_line = np.abs(cross) / np.maximum(_length(chord), 1e-300)
    corner = off_line > COLLINEAR_TOL
    return kept[corner], _regroup(starts, np.flatnonzero(corner))


def _regroup(starts: np.ndarray, kept: np.ndarray) -> np.ndarray:
    """Offsets (G + 1,) of the groups of `starts` after keeping the sorted element indices `kept`."""
    return np.searchsorted(kept, starts).astype(np.int64)


def fit_circles(points: np.ndarray, starts: np.ndarray):
    """Least-squares (Kåsa) circle of each group of points.

    Args:
        points: (n, 2) mm, grouped contiguously.
        starts: (G + 1,) group offsets; every group non-empty.

    Returns:
        centre (G, 2) mm, radius (G,) mm (inf for collinear groups), deviation (G,) largest
        |distance to centre − radius| of the group's points, mm.
    """
    counts = np.diff(starts)
    group = np.repeat(np.arange(len(counts)), counts)
    mean = np.add.reduceat(points, starts[:-1], axis=0) / counts[:, None]
    u = points - mean[group]
    x, y = u[:, 0], u[:, 1]
    z = x * x + y * y

    def total(v):
        return np.add.reduceat(v, starts[:-1])

    sxx, sxy, syy = total(x * x), total(x * y), total(y * y)
    sxz, syz, sz = total(x * z), total(y * z), total(z)
    det = sxx * syy - sxy * sxy
    with np.errstate(divide="ignore", invalid="ignore"):
        cx = 0.5 * (syy * sxz - sxy * syz) / det
        cy = 0.5 * (sxx * syz - sxy * sxz) / det
        radius = np.sqrt(cx * cx + cy * cy + sz / counts)
        centre = np.stack([cx, cy], axis=1)
        distance = _length(u - centre[group])
        deviation = np.maximum.reduceat(np.abs(distance - radius[group]), starts[:-1])
    bad = ~np.isfinite(radius) | ~np.isfinite(deviation)
    radius[bad], deviation[bad] = np.inf, np.inf
    return centre + mean, radius, deviation


def _circles(sections: _Sections) -> _Circles:
    """The full and interrupted circles of every plane (see the module docstring)."""
    corner_idx, corner_start = _corners(sections)
    full_loops, full = _full_circles(sections, corner_idx, corner_start)
    arcs = _arc_circles(sections, corner_idx, corner_start, exclude=full_loops)
    return _Circles(*(np.concatenate([f, a]) for f, a in zip(full, arcs)))


def _full_circles(sections: _Sections, corner_idx, corner_start):
    """Inner loops whose corners and cut-edge vertices lie on circles. Returns (loop indices,
    (plane, centre, radius, coverage))."""
    counts = np.diff(corner_start)
    loops = np.flatnonzero((sections.area < 0) & (counts >= MIN_CORNERS))
    if len(loops) == 0:
        return loops, (loops, np.zeros((0, 2)), np.zeros(0), np.zeros(0))
    idx, starts = _subgroups(corner_start, loops)
    corners = sections.points[corner_idx[idx]]
    centre, radius, deviation = fit_circles(corners, starts)
    ok = (deviation <= corner_tol(radius)) & (_widest_step_deg(corners, starts, centre) <= MAX_CORNER_STEP_DEG)
    loops, centre = loops[ok], centre[ok]
    point_groups = _subgroups(sections.loop_start, loops)
    v_centre, v_radius, v_ok = _vertex_circles(sections, *point_groups)
    ok = v_ok & (_length(v_centre - centre) <= centre_tol(v_radius))
    loops = loops[ok]
    planes = sections.loop_plane[loops]
    return loops, (planes, v_centre[ok], v_radius[ok], np.full(len(loops), 360.0))


def _widest_step_deg(points: np.ndarray, starts: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """(G,) largest angle about its `centre` (G, 2) between consecutive points of each closed group."""
    counts = np.diff(starts)
    rel = points - np.repeat(centre, counts, axis=0)
    angle = np.arctan2(rel[:, 1], rel[:, 0])
    step = np.abs((angle[_cyclic_next(starts)] - angle + np.pi) % (2 * np.pi) - np.pi)
    return np.degrees(np.maximum.reduceat(step, starts[:-1]))


def _subgroups(starts: np.ndarray, groups: np.ndarray):
    """Element indices of the chosen `groups` (offsets `starts`) and their offsets (k + 1,)."""
    counts = np.diff(starts)[groups]
    offsets = np.r_[0, np.cumsum(counts)].astype(np.int64)
    owner = np.repeat(np.arange(len(groups)), counts)
    idx = starts[groups][owner] + (np.arange(offsets[-1]) - offsets[owner])
    return idx.astype(np.int64), offsets


def _vertex_circles(sections: _Sections, point_idx: np.ndarray, starts: np.ndarray):
    """Circle through the end vertices of the edges cut at each group of loop points.

    A group passes when its facets are all parallel to the axis (within PARALLEL_DEG: the section of
    a prism, whose corners were found on a circle; its radius is then the farthest vertex's, as
    vertices added on the flat sides by a crossing surface lie inside the circle), or when its
    vertices' distances from the centre spread by ≤ vertex_tol (radius: least squares).

    Returns centre (G, 2), radius (G,), ok (G,).
    """
    if len(starts) < 2:
        return np.zeros((0, 2)), np.zeros(0), np.zeros(0, dtype=bool)
    ends = np.stack([sections.end_a[point_idx], sections.end_b[point_idx]], axis=1).reshape(-1, 2)
    centre, radius, _ = fit_circles(ends, 2 * starts)
    counts = 2 * np.diff(starts)
    distance = _length(ends - np.repeat(centre, counts, axis=0))
    farthest = np.maximum.reduceat(distance, 2 * starts[:-1])
    spread = farthest - np.minimum.reduceat(distance, 2 * starts[:-1])
    prism = np.maximum.reduceat(sections.tilt[point_idx], starts[:-1]) <= math.sin(math.radians(PARALLEL_DEG))
    return centre, np.where(prism, farthest, radius), prism | (spread <= vertex_tol(radius))


def _arc_circles(sections: _Sections, corner_idx, corner_start, exclude):
    """Interrupted circles on the loops (inner or outer) that are not full circles: runs of corners
    on one circle found from corner circles (`_runs`: through each corner and its neighbours;
    `_scale_runs`: through each corner and the corners ARC_SCALES mm along the loop either side),
    grown along the circle (`_extend_runs`), then checked as a whole: the corners on one circle
    (`_arcs`), the cut facets a cylinder's and the arc ≥ MIN_ARC_DEG (`_arc_walls`). One arc is kept
    per loop and circle. Returns (plane, centre, radius, coverage) arrays."""
    counts = np.diff(corner_start)
    eligible = counts >= MIN_CORNERS
    eligible[exclude] = False
    loops = np.flatnonzero(eligible)
    nothing = [np.zeros(0, dtype=np.int64), np.zeros((0, 2)), np.zeros(0), np.zeros(0)]
    if len(loops) == 0:
        return nothing
    idx, starts = _subgroups(corner_start, loops)
    p = sections.points[corner_idx[idx]]
    nxt, prv = _cyclic_next(starts), _cyclic_prev(starts)
    centre, radius, clockwise = _circles_through(p[prv], p, p[nxt])
    signed = _signed_turns(p[prv], p, p[nxt])
    first, count, group = _runs(_linked(centre, radius, clockwise, nxt), np.abs(signed), starts)
    runs = [(first, count, group, np.ones(len(first), dtype=np.int64))]
    for first, count, group in _scale_runs(p, starts, nxt, signed):
        runs.append((first, count, group, np.zeros(len(first), dtype=np.int64)))
    # the same run found at several scales is grown and checked once
    table = np.unique(np.column_stack([np.concatenate(column) for column in zip(*runs)]), axis=0)
    if len(table) == 0:
        return nothing
    first, count, group, reach = table.T
    run_loops = loops[group]
    lo, n = corner_start[run_loops], counts[run_loops]
    for _ in range(2):
        first, count = _extend_runs(sections, corner_idx, lo, n, first, count, reach)
        reach = np.ones_like(reach)
    corners, run_start = _cyclic_ranges(lo, n, first, count)
    corners = corner_idx[corners]
    centre, _, _, ok = _arcs(sections.points[corners], run_start)
    ends = corners[run_start[:-1]][ok], corners[run_start[1:] - 1][ok]
    run_loops, centre = run_loops[ok], centre[ok]
    if len(run_loops) == 0:
        return nothing
    loop_lo = sections.loop_start[run_loops]
    loop_n = sections.loop_start[run_loops + 1] - loop_lo
    raw_first = ends[0] - loop_lo
    raw_count = (ends[1] - loop_lo - raw_first) % loop_n + 1
    raw, raw_start = _cyclic_ranges(loop_lo, loop_n, raw_first, raw_count)
    v_centre, v_radius, coverage, ok = _arc_walls(sections, raw, raw_start, centre)
    ok &= _length(v_centre - centre) <= centre_tol(v_radius)
    keep = _one_arc_per_circle(run_loops, v_centre, v_radius, coverage, ok)
    return [sections.loop_plane[run_loops[keep]], v_centre[keep], v_radius[keep], np.minimum(coverage[keep], 360.0)]


def _circles_through(before: np.ndarray, at: np.ndarray, after: np.ndarray):
    """Circle through each corner and two others, one before and one after it (k, 2 each). Returns
    centre (k, 2), radius (k,) (inf for collinear points), clockwise (k,) bool: before → at → after
    turns clockwise."""
    a, b = before - at, after - at
    aa, bb = (a * a).sum(axis=1), (b * b).sum(axis=1)
    cross = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        offset = np.stack([b[:, 1] * aa - a[:, 1] * bb, a[:, 0] * bb - b[:, 0] * aa], axis=1) / (2.0 * cross[:, None])
    radius = _length(offset)
    radius[~np.isfinite(radius)] = np.inf
    return at + offset, radius, cross > 0


def _signed_turns(before: np.ndarray, at: np.ndarray, after: np.ndarray) -> np.ndarray:
    """(k,) turning angle of the polyline before → at → after at each corner, rad, counter-clockwise
    positive."""
    incoming, outgoing = at - before, after - at
    cross = incoming[:, 0] * outgoing[:, 1] - incoming[:, 1] * outgoing[:, 0]
    return np.arctan2(cross, (incoming * outgoing).sum(axis=1))


def _linked(centre: np.ndarray, radius: np.ndarray, clockwise: np.ndarray, nxt: np.ndarray,
            at=slice(None)) -> np.ndarray:
    """The corner circles (centre, radius, clockwise: arrays over corners) of each corner `at` and of
    the next one (`nxt`, one per corner `at`) both turn clockwise (void inside) and agree in centre
    and radius within 0.03 mm + 3 % of r."""
    tol = 0.03 + 0.03 * radius[at]
    with np.errstate(invalid="ignore"):
        return (
            clockwise[at] & clockwise[nxt]
            & (_length(centre[at] - centre[nxt]) <= tol)
            & (np.abs(radius[at] - radius[nxt]) <= tol)
        )


def _runs(linked: np.ndarray, turn: np.ndarray, starts: np.ndarray):
    """Candidate arcs from the circles through neighbouring corners: runs of `_linked_runs` long
    enough and turning far enough (`turn` (n,) each corner's turning angle, rad). Returns first (k,)
    position in its group of each run's first corner, count (k,) corners, group (k,)."""
    head, size, group = _linked_runs(linked, starts)
    turned = _cyclic_sum(turn, starts, group, head, size)
    keep = (size >= MIN_CORNERS - 2) & (turned * (size + 1) / size >= math.radians(MIN_ARC_DEG - 30))
    n = np.diff(starts)[group]
    return ((head - 1) % n)[keep], np.minimum(size + 2, n)[keep], group[keep]


def _linked_runs(linked: np.ndarray, starts: np.ndarray):
    """Maximal runs of `linked` elements (linked[i]: element i agrees with the next), cyclic within
    each group (offsets `starts`). Groups linked all round are left out (their loops were tried as
    full circles). Returns head (k,) position in its group of each run's first element, size (k,)
    its elements (≥ 2: elements head … head + size − 1 agree), group (k,)."""
    counts = np.diff(starts)
    group = np.repeat(np.arange(len(counts)), counts)
    pos = np.arange(starts[-1]) - starts[group]
    big = np.iinfo(np.int64).max
    first_break = np.minimum.reduceat(np.where(linked, big, pos), starts[:-1])
    broken = first_break != big
    shift = np.where(broken, first_break + 1, 0)[group]
    rotated = starts[group] + (pos - shift) % counts[group]
    order = np.empty_like(rotated)
    order[rotated] = np.arange(len(rotated))
    link_r, group_r = linked[order], group[order]
    run_start = np.r_[True, ~link_r[:-1]] | np.r_[True, group_r[1:] != group_r[:-1]]
    run = np.cumsum(run_start) - 1
    size = np.bincount(run)
    head = order[run_start] - starts[group_r[run_start]]
    run_group = group_r[run_start]
    keep = broken[run_group] & (size >= 2)
    return head[keep], size[keep], run_group[keep]


def _scale_runs(p: np.ndarray, starts: np.ndarray, nxt: np.ndarray, signed: np.ndarray):
    """Candidate arcs from the circles through corners and the corners `scale` mm along the loop
    either side, for each scale of ARC_SCALES at most 1/ARC_SCALE_PERIMETERS of the loop.

    The circle through a corner and its neighbours is only as good as their spacing allows: where a
    wall's facets join vertex rings of different tessellations (a ring with extra vertices, or one
    turned against the other), the cut points are dense and lie off the circle by a few µm, the
    circles of neighbouring corners scatter and their runs stay short. Corners a few tenths of r
    apart give the circle whatever the spacing (its error is about the points' scatter times
    r / sagitta).

    Only corners on stretches of the loop turning clockwise by ≥ MIN_ARC_DEG − 2·MAX_CORNER_STEP_DEG
    net are tried (an arc's corners turn by its sweep less a step at either end), and at each scale
    only the first of them in every ARC_SAMPLE_STEP·scale mm along the loop. A run is the corners
    from the first to the last middle corner of consecutive linked circles: the corners out to the
    circles' outer ones may lie on the arc too, or past its end (`_extend_runs` decides).

    Args:
        p: (n, 2) corners, grouped by loop (offsets `starts`); nxt: their cyclic successors; signed:
            (n,) their turning angles, rad, counter-clockwise positive.

    Returns a list of (first, count, group) arrays, one per scale that found runs: position in its
    group of each run's first corner, its corner count and its group.
    """
    counts = np.diff(starts)
    group = np.repeat(np.arange(len(counts)), counts)
    step = _length(p[nxt] - p)
    perimeter = np.add.reduceat(step, starts[:-1])
    before = np.cumsum(step) - step
    along = before - before[starts[:-1]][group]
    # a key increasing along every loop and from loop to loop, for searchsorted
    offset = np.r_[0.0, np.cumsum(perimeter + 1.0)[:-1]]
    key = along + offset[group]
    need = math.radians(MIN_ARC_DEG - 2 * MAX_CORNER_STEP_DEG)
    turning = np.flatnonzero(_on_clockwise_stretch(signed, starts, need))
    # the tried corners by loop: their rank among the loop's tried corners, and how many it has
    t_group = group[turning]
    t_count = np.bincount(t_group, minlength=len(counts))
    t_rank = np.arange(len(turning)) - (np.cumsum(t_count) - t_count)[t_group]
    t_pos = turning - starts[t_group]
    gap = np.r_[True, (np.diff(turning) != 1) | (np.diff(t_group) != 0)]
    runs = []
    for scale in ARC_SCALES:
        long = perimeter[t_group] >= ARC_SCALE_PERIMETERS * scale
        if not long.any():
            break
        cell = np.floor(along[turning] / (ARC_SAMPLE_STEP * scale)).astype(np.int64)
        new_cell = gap | np.r_[True, np.diff(cell) != 0]
        pick = np.flatnonzero(long & new_cell)
        if len(pick) < 2:
            continue
        at, g = turning[pick], t_group[pick]
        sample_starts = np.r_[0, np.flatnonzero(np.diff(g)) + 1, len(pick)]
        following = pick[_cyclic_next(sample_starts)]
        # consecutive samples on one unbroken stretch of tried corners
        n_loop, t_loop = counts[g], t_count[g]
        unbroken = (t_rank[following] - t_rank[pick]) % t_loop == (t_pos[following] - t_pos[pick]) % n_loop
        behind = _along_index(key, offset[g], along[at] - scale, perimeter[g], starts[g], starts[g + 1], -1)
        ahead = _along_index(key, offset[g], along[at] + scale, perimeter[g], starts[g], starts[g + 1], 1)
        centre, radius, clockwise = _circles_through(p[behind], p[at], p[ahead])
        linked = unbroken & _linked(centre, radius, clockwise, _cyclic_next(sample_starts))
        head, size, sub_group = _linked_runs(linked, sample_starts)
        if len(head) == 0:
            continue
        s_lo, s_n = sample_starts[sub_group], np.diff(sample_starts)[sub_group]
        first_sample, last_sample = s_lo + head, s_lo + (head + size - 1) % s_n
        run_group = g[first_sample]
        lo, n = starts[run_group], counts[run_group]
        first = at[first_sample] - lo
        count = (at[last_sample] - lo - first) % n + 1
        # net clockwise turning from the first circle's corner behind to the last one's ahead
        span_first = behind[first_sample] - lo
        span = (ahead[last_sample] - lo - span_first) % n + 1
        net = -_cyclic_sum(signed, starts, run_group, (span_first + 1) % n, np.maximum(span - 2, 0))
        keep = (span >= MIN_CORNERS) & (count < n) & (net >= need)
        if keep.any():
            runs.append((first[keep], count[keep], run_group[keep]))
    return runs


def _on_clockwise_stretch(turn: np.ndarray, starts: np.ndarray, need: float) -> np.ndarray:
    """(n,) bool: the corner lies on a stretch of consecutive corners of its loop (offsets `starts`;
    at most twice round) whose turning angles `turn` (counter-clockwise positive) sum to ≤ −need."""
    on = np.zeros(len(turn), dtype=bool)
    loops = np.flatnonzero(np.add.reduceat(np.maximum(-turn, 0.0), starts[:-1]) >= need)
    if len(loops) == 0:
        return on
    counts = np.diff(starts)[loops]
    idx, _ = _cyclic_ranges(starts[loops], counts, np.zeros(len(loops), dtype=np.int64), 2 * counts)
    group = np.repeat(np.arange(len(loops)), 2 * counts)
    clockwise = -turn[idx]
    after = np.cumsum(clockwise)
    before = after - clockwise
    base = before[np.r_[0, np.cumsum(2 * counts)[:-1]]][group]
    after, before = after - base, before - base
    # the most a stretch starting at or before / ending at or after each corner can turn clockwise
    big = 2.0 * (np.abs(clockwise).sum() + 1.0)
    shift = group * big
    from_start = np.maximum.accumulate(shift - before) - shift
    back = (len(loops) - 1 - group) * big
    to_end = np.maximum.accumulate((after + back)[::-1])[::-1] - back
    on[idx[from_start + to_end >= need]] = True
    return on


def _along_index(key, offset, at, perimeter, lo, hi, way: int) -> np.ndarray:
    """Index of the first corner at or after (way 1) or the last at or before (way −1) distance `at`
    along its loop (taken round the loop), `key` the corners' increasing distances along the loops
    plus each loop's `offset`, the loop's corners lo … hi − 1."""
    at = np.where(at >= perimeter, at - perimeter, np.where(at < 0, at + perimeter, at))
    if way > 0:
        found = np.searchsorted(key, offset + at, side="left")
        return np.where(found >= hi, lo, found)
    return np.searchsorted(key, offset + at, side="right") - 1


def _cyclic_sum(values: np.ndarray, starts: np.ndarray, group: np.ndarray, first: np.ndarray, count: np.ndarray):
    """(k,) sums of `count` consecutive `values` from position `first` of each `group` (offsets
    `starts`), wrapping around."""
    counts = np.diff(starts)
    running = np.r_[0.0, np.cumsum(values)]
    total = running[starts[1:]] - running[starts[:-1]]

    def prefix(k):
        n = counts[group]
        return (k // n) * total[group] + running[starts[group] + k % n] - running[starts[group]]

    return prefix(first + count) - prefix(first)


def _extend_runs(sections: _Sections, corner_idx, loop_lo, loop_n, first, count, reach):
    """Grow each run by the corners before and after it that lie on the run's circle (corner_tol)
    and go on clockwise by steps of ≤ MAX_CORNER_STEP_DEG: by at most `reach` corners either way,
    or (reach 0) as far as they do. An arc's end corner on a wall facet cut mid-way by another
    surface links to no corner circle, and the corners near an arc's ends are at the centres of no
    circles of a scale. Returns the new (first, count)."""
    corners, run_start = _cyclic_ranges(loop_lo, loop_n, first, count)
    with np.errstate(invalid="ignore"):
        centre, radius, _ = fit_circles(sections.points[corner_idx[corners]], run_start)
    reach = np.broadcast_to(np.asarray(reach, dtype=np.int64), first.shape)
    unbounded = reach == 0
    step = np.where(unbounded, 8, reach)
    active = np.isfinite(radius)
    while active.any():
        room = np.where(active, loop_n - count, 0)
        after = _continuation(sections, corner_idx, loop_lo, loop_n, centre, radius, first + count - 1,
                              np.minimum(step, room), 1)
        before = _continuation(sections, corner_idx, loop_lo, loop_n, centre, radius, first,
                               np.minimum(step, room - after), -1)
        first, count = (first - before) % loop_n, count + before + after
        active &= unbounded & ((after == step) | (before == step)) & (count < loop_n)
        step = 2 * step
    return first, count


def _continuation(sections: _Sections, corner_idx, loop_lo, loop_n, centre, radius, end, reach, way: int):
    """(k,) how many corners in a row from position `end` of each loop (corner offsets `loop_lo`,
    counts `loop_n`) going `way` (+1 ahead, −1 behind), at most `reach`, continue the arc (see
    `_continues`)."""
    grow = np.zeros(len(end), dtype=np.int64)
    reach = np.broadcast_to(np.asarray(reach, dtype=np.int64), end.shape)
    runs = np.flatnonzero(reach > 0)
    if len(runs) == 0:
        return grow
    offsets = np.r_[0, np.cumsum(reach[runs])]
    owner = np.repeat(np.arange(len(runs)), reach[runs])
    k = np.arange(offsets[-1]) - offsets[owner]
    run = runs[owner]
    near = sections.points[corner_idx[loop_lo[run] + (end[run] + way * k) % loop_n[run]]]
    far = sections.points[corner_idx[loop_lo[run] + (end[run] + way * (k + 1)) % loop_n[run]]]
    earlier, later = (near, far) if way > 0 else (far, near)
    on = _continues(earlier, later, centre[run], radius[run])
    grow[runs] = np.minimum.reduceat(np.where(on, reach[run], k), offsets[:-1])
    return grow


def _continues(p: np.ndarray, q: np.ndarray, centre: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """(k,) the step p → q (k, 2 each) goes clockwise about `centre` by ≤ MAX_CORNER_STEP_DEG and
    both points lie on the circle within corner_tol."""
    on = np.abs(_length(p - centre) - radius) <= corner_tol(radius)
    on &= np.abs(_length(q - centre) - radius) <= corner_tol(radius)
    a = np.arctan2(p[:, 1] - centre[:, 1], p[:, 0] - centre[:, 0])
    b = np.arctan2(q[:, 1] - centre[:, 1], q[:, 0] - centre[:, 0])
    step = (a - b + np.pi) % (2 * np.pi) - np.pi
    return on & (step > 0) & (step <= math.radians(MAX_CORNER_STEP_DEG))


def _cyclic_ranges(group_lo: np.ndarray, group_n: np.ndarray, first: np.ndarray, count: np.ndarray):
    """Indices of `count` consecutive elements from position `first` of each group (offset
    `group_lo`, size `group_n`, wrapping around), concatenated, and their offsets (k + 1,)."""
    offsets = np.r_[0, np.cumsum(count)].astype(np.int64)
    owner = np.repeat(np.arange(len(count)), count)
    step = np.arange(offsets[-1]) - offsets[owner]
    return group_lo[owner] + (first[owner] + step) % group_n[owner], offsets


def _arcs(points: np.ndarray, starts: np.ndarray):
    """Circle and coverage of each group of arc corners (k + 1 offsets). Returns centre (k, 2),
    radius (k,), coverage (k,) degrees swept clockwise, ok (k,): the corners lie on the circle within
    corner_tol, advance clockwise by ≤ MAX_CORNER_STEP_DEG and sweep ≥ MIN_ARC_DEG (less
    ARC_SLACK_DEG)."""
    centre, radius, deviation = fit_circles(points, starts)
    counts = np.diff(starts)
    group = np.repeat(np.arange(len(counts)), counts)
    rel = points - centre[group]
    angle = np.arctan2(rel[:, 1], rel[:, 0])
    step = (angle[:-1] - angle[1:] + np.pi) % (2 * np.pi) - np.pi
    within = group[1:] == group[:-1]
    step = np.where(within, step, 0.0)
    swept = np.bincount(group[1:], weights=step, minlength=len(counts))
    backwards = np.bincount(group[1:], weights=(within & (step <= 0)), minlength=len(counts)) > 0
    coverage = np.degrees(swept)
    widest = np.degrees(np.maximum.reduceat(np.abs(np.r_[step, 0.0]), starts[:-1]))
    ok = (deviation <= corner_tol(radius)) & ~backwards & (coverage >= MIN_ARC_DEG - ARC_SLACK_DEG)
    ok &= widest <= MAX_CORNER_STEP_DEG
    return centre, radius, coverage, ok


def _arc_walls(sections: _Sections, raw: np.ndarray, starts: np.ndarray, centre: np.ndarray):
    """The cylinder behind each arc: groups (offsets `starts`) of the loop points `raw` from one end
    corner of an arc to the other, `centre` (k, 2) the circle of its corners.

    A cut point is on the wall when its facet is parallel to the axis (within PARALLEL_DEG) or both
    end vertices of its edge lie on the vertex circle: within vertex_tol/2 of the radius of the
    least-squares circle through the end vertices within vertex_tol of the median distance from
    `centre`. The arc runs from its first to its last point on the wall, and passes when it sweeps
    ≥ MIN_ARC_DEG (less ARC_SLACK_DEG) with ≤ MAX_OFF_WALL_SHARE of it between points off the wall
    (a tangent flat's edges, a small step where two faces of the wall meet). A cone, fillet or sphere
    slice has no points on the wall. When every facet is parallel to the axis (a prism) the vertex
    circle is the least-squares circle of all end vertices and its radius the farthest vertex's,
    as in `_vertex_circles`.

    Returns centre (k, 2) and radius (k,) of the vertex circle, coverage (k,) degrees, ok (k,).
    """
    counts = np.diff(starts)
    group = np.repeat(np.arange(len(counts)), counts)
    ends = np.stack([sections.end_a[raw], sections.end_b[raw]], axis=1)  # (n, 2, 2)
    parallel = sections.tilt[raw] <= math.sin(math.radians(PARALLEL_DEG))
    prism = np.minimum.reduceat(parallel, starts[:-1]).astype(bool)

    def distances(c):
        return np.linalg.norm(ends - c[group][:, None, :], axis=2)  # (n, 2)

    distance = distances(centre)
    middle = _group_medians(distance.ravel(), np.repeat(group, 2), len(counts))
    tol = vertex_tol(middle)[group]
    near = (np.abs(distance - middle[group][:, None]) <= tol[:, None]).all(axis=1)
    fit_from = np.where(prism[group], True, near)
    v_centre, v_radius = centre.copy(), middle.copy()
    fitted = np.bincount(group[fit_from], minlength=len(counts)) >= 2
    chosen = fit_from & fitted[group]
    if chosen.any():
        kept = np.flatnonzero(chosen)
        sub_starts = np.r_[0, np.cumsum(np.bincount(group[kept], minlength=len(counts))[fitted])]
        c, r, _ = fit_circles(ends[kept].reshape(-1, 2), 2 * sub_starts)
        v_centre[fitted], v_radius[fitted] = c, r
    fitted &= np.isfinite(v_radius)
    v_centre[~fitted], v_radius[~fitted] = centre[~fitted], middle[~fitted]
    distance = distances(v_centre)
    farthest = np.maximum.reduceat(distance.max(axis=1), starts[:-1])
    v_radius = np.where(prism, farthest, v_radius)
    tol = vertex_tol(v_radius)[group]
    on_wall = parallel | (np.abs(distance - v_radius[group][:, None]) <= tol[:, None] / 2).all(axis=1)
    # clockwise steps between consecutive points about the vertex circle's centre
    rel = sections.points[raw] - v_centre[group]
    angle = np.arctan2(rel[:, 1], rel[:, 0])
    step = np.r_[(angle[:-1] - angle[1:] + np.pi) % (2 * np.pi) - np.pi, 0.0]
    pos = np.arange(len(raw)) - starts[group]
    big = np.iinfo(np.int64).max
    first = np.minimum.reduceat(np.where(on_wall, pos, big), starts[:-1])
    last = np.maximum.reduceat(np.where(on_wall, pos, -1), starts[:-1])
    inside = (pos >= first[group]) & (pos < last[group])  # steps from a point to the next, trimmed
    next_on = np.r_[on_wall[1:], False]

    def swept(steps):
        return np.degrees(np.bincount(group, weights=np.where(steps, step, 0.0), minlength=len(counts)))

    coverage, off = swept(inside), swept(inside & ~(on_wall & next_on))
    ok = fitted & (last > first) & (coverage >= MIN_ARC_DEG - ARC_SLACK_DEG) & (off <= MAX_OFF_WALL_SHARE * coverage)
    return v_centre, v_radius, coverage, ok


def _group_medians(values: np.ndarray, group: np.ndarray, n_groups: int) -> np.ndarray:
    """(G,) lower median of the `values` of each group (every group non-empty)."""
    order = np.lexsort((values, group))
    counts = np.bincount(group, minlength=n_groups)
    first = np.r_[0, np.cumsum(counts)[:-1]]
    return values[order][first + (counts - 1) // 2]


def _one_arc_per_circle(loop: np.ndarray, centre: np.ndarray, radius: np.ndarray, coverage: np.ndarray, ok: np.ndarray):
    """Sorted indices of the `ok` arcs to keep: of those on one loop with the same circle (centres
    within centre_tol, radii within radius_tol: two ≥ 270° arcs of one circle overlap, so they are
    one arc found at several scales) the widest, the first on ties."""
    candidates = np.flatnonzero(ok)
    order = candidates[np.lexsort((candidates, -coverage[candidates], loop[candidates]))]
    kept: list[int] = []
    same_loop: list[int] = []
    for i in order:
        if same_loop and loop[same_loop[0]] != loop[i]:
            same_loop = []
        r = radius[i]
        if not any(
            np.linalg.norm(centre[k] - centre[i]) <= centre_tol(max(radius[k], r))
            and abs(radius[k] - r) <= radius_tol(max(radius[k], r))
            for k in same_loop
        ):
            kept.append(int(i))
            same_loop.append(int(i))
    return np.array(sorted(kept), dtype=np.int64)


# --------------------------------------------------------------------------------------------------
# walls and bores


@dataclass(eq=False)
class _Wall:
    """Circles of consecutive planes: planes lo … hi, of which `seen` show the circle (the rest only
    part of the wall), centre (2,) and radius mm, coverage degrees."""

    lo: int
    hi: int
    seen: int
    centre: np.ndarray
    radius: float
    coverage: float


def _walls(sections: _Sections) -> list[_Wall]:
    circles = _circles(sections)
    walls = [w for w in _link_planes(circles) if w.seen >= MIN_SEEN_PLANES]
    for wall in walls:
        _grow(wall, sections)
    return _merge_same_circle(walls, sections)


def _link_planes(circles: _Circles) -> list[_Wall]:
    """Walls: chains of circles in consecutive planes with the same centre and radius."""
    k = len(circles.plane)
    if k == 0:
        return []
    scale = centre_tol(circles.radius.max()) + radius_tol(circles.radius.max())
    coords = np.column_stack([circles.centre / scale, circles.radius / scale, circles.plane * 1.0])
    pairs = cKDTree(coords).query_pairs(1.0 + 1e-9, p=np.inf, output_type="ndarray")
    i, j = pairs[:, 0], pairs[:, 1]
    r = np.maximum(circles.radius[i], circles.radius[j])
    same = (
        (np.abs(circles.plane[i] - circles.plane[j]) == 1)
        & (_length(circles.centre[i] - circles.centre[j]) <= centre_tol(r))
        & (np.abs(circles.radius[i] - circles.radius[j]) <= radius_tol(r))
    )
    graph = coo_matrix((np.ones(same.sum()), (i[same], j[same])), shape=(k, k))
    _, label = connected_components(graph, directed=False)
    walls = []
    for members in _groups(label):
        planes = circles.plane[members]
        walls.append(_Wall(
            int(planes.min()), int(planes.max()), len(np.unique(planes)),
            circles.centre[members].mean(axis=0), float(circles.radius[members].mean()),
            float(circles.coverage[members].min()),
        ))
    walls.sort(key=lambda w: (w.lo, w.radius, w.centre[0], w.centre[1]))
    return walls


def _groups(label: np.ndarray) -> list[np.ndarray]:
    """Indices of each label value, in order of the labels' first appearance."""
    order = np.argsort(label, kind="stable")
    splits = np.flatnonzero(np.diff(label[order])) + 1
    groups = np.split(order, splits)
    groups.sort(key=lambda g: int(g[0]))
    return groups


def _present(sections: _Sections, plane: int, centre: np.ndarray, radius: float) -> bool:
    """Part of the wall is there: the plane has ≥ 2 cut points near the circle (corner_tol) on facets
    parallel to the axis or on edges with both end vertices on the circle (vertex_tol)."""
    window = sections.plane_points(plane)

    def on_circle(points, tol):
        return np.abs(_length(points - centre) - radius) <= tol

    tol = vertex_tol(radius)
    on_wall = sections.tilt[window] <= math.sin(math.radians(PARALLEL_DEG))
    on_wall |= on_circle(sections.end_a[window], tol) & on_circle(sections.end_b[window], tol)
    return int((on_wall & on_circle(sections.points[window], corner_tol(radius))).sum()) >= 2


def _grow(wall: _Wall, sections: _Sections) -> None:
    while _present(sections, wall.lo - 1, wall.centre, wall.radius):
        wall.lo -= 1
    while _present(sections, wall.hi + 1, wall.centre, wall.radius):
        wall.hi += 1


def _same_circle(a: _Wall, b: _Wall) -> bool:
    r = max(a.radius, b.radius)
    return np.linalg.norm(a.centre - b.centre) <= centre_tol(r) and abs(a.radius - b.radius) <= radius_tol(r)


def _void_disk(sections: _Sections, plane: int, centre: np.ndarray, radius: float) -> bool:
    """The circle's disk is empty space on the plane: no section boundary inside it, and its centre
    outside the material (an even number of boundary crossings on a ray from it)."""
    window = sections.plane_points(plane)
    p = sections.points[window]
    if (_length(p - centre) < radius - vertex_tol(radius)).any():
        return False
    q = sections.points[sections.point_next[window]]
    straddles = (p[:, 1] > centre[1]) != (q[:, 1] > centre[1])
    t = (centre[1] - p[straddles, 1]) / (q[straddles, 1] - p[straddles, 1])
    x = p[straddles, 0] + t * (q[straddles, 0] - p[straddles, 0])
    return int((x > centre[0]).sum()) % 2 == 0


def _bridged(sections: _Sections, a: _Wall, b: _Wall) -> bool:
    """Every plane between walls a and b (a below b) cuts part of their wall or crosses the disk in
    empty space: one bore through a crossing or a cavity."""
    centre = (a.centre * a.seen + b.centre * b.seen) / (a.seen + b.seen)
    radius = (a.radius * a.seen + b.radius * b.seen) / (a.seen + b.seen)
    return all(
        _present(sections, plane, centre, radius) or _void_disk(sections, plane, centre, radius)
        for plane in range(a.hi + 1, b.lo)
    )


def _merge_same_circle(walls: list[_Wall], sections: _Sections) -> list[_Wall]:
    """Walls of one circle whose plane ranges overlap, touch or are bridged are one wall."""
    merged: list[_Wall] = []
    for wall in sorted(walls, key=lambda w: (w.lo, w.hi)):
        for other in merged:
            if _same_circle(other, wall) and other.lo <= wall.hi + 1 and (
                wall.lo <= other.hi + 1 or _bridged(sections, other, wall)
            ):
                total = other.seen + wall.seen
                other.centre = (other.centre * other.seen + wall.centre * wall.seen) / total
                other.radius = (other.radius * other.seen + wall.radius * wall.seen) / total
                other.lo, other.hi = min(other.lo, wall.lo), max(other.hi, wall.hi)
                other.seen = total
                other.coverage = min(other.coverage, wall.coverage)
                break
        else:
            merged.append(wall)
    return merged


def _bores(walls: list[_Wall], sections: _Sections) -> list[RefBore]:
    """Group coaxial walls that touch along the axis (gap ≤ TOUCH_GAP) into bores."""
    k = len(walls)
    if k == 0:
        return []
    touch = max(1, int(math.floor(TOUCH_GAP / sections.spacing + 1e-9)))
    centre = np.array([w.centre for w in walls])
    radius = np.array([w.radius for w in walls])
    lo, hi = np.array([w.lo for w in walls]), np.array([w.hi for w in walls])
    coaxial = np.linalg.norm(centre[:, None] - centre[None], axis=2) <= centre_tol(np.maximum.outer(radius, radius))
    touching = (lo[None] - hi[:, None] - 1 <= touch) & (lo[:, None] - hi[None] - 1 <= touch)
    rows, cols = np.nonzero(np.triu(coaxial & touching, 1))
    _, label = connected_components(coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(k, k)), directed=False)
    bores = []
    for members in _groups(label):
        steps = sorted((_step(walls[i], sections) for i in members), key=lambda st: st.span)
        principal = max(steps, key=lambda st: (st.depth, st.coverage_deg, st.diameter))
        span = (min(st.span[0] for st in steps), max(st.span[1] for st in steps))
        bores.append(RefBore(
            principal.axis, principal.center, principal.diameter, principal.depth, span,
            principal.coverage_deg, tuple(steps),
        ))
    return bores


def _step(wall: _Wall, sections: _Sections) -> RefStep:
    s = sections.spacing
    lo, hi = sections.height(wall.lo) - s / 2, sections.height(wall.hi) + s / 2
    e1, e2, d = sections.basis
    centre = wall.centre[0] * e1 + wall.centre[1] * e2 + 0.5 * (lo + hi) * d
    axis = sign_normalise(d)
    along = float(centre @ axis)
    half = 0.5 * (hi - lo)
    centre = centre + 0.0
    for array in (axis, centre):
        array.flags.writeable = False
    return RefStep(
        axis, centre, 2.0 * wall.radius, float(hi - lo), (along - half, along + half),
        wall.coverage, float((wall.hi - wall.lo + 1 - wall.seen) * s),
    )


# --------------------------------------------------------------------------------------------------
# extra directions


def candidate_directions(mesh, max_count: int = MAX_EXTRA_DIRECTIONS) -> np.ndarray:
    """(D, 3) axes of the mesh's rounds that are not X, Y or Z, heaviest first.

    Each edge whose two facets meet at 0.5° … MAX_BEND_DEG gives the direction n1 × n2 of their
    normals (the edge's own direction: a ruling of a cylinder tessellated with edges along its axis),
    weighted by its length. Directions within 2° of the heaviest are a cluster of ≥
    MIN_DIRECTION_SUPPORT mm. Its axis is refined to the direction least aligned with the normals
    of the bent facets nearly perpendicular to it (10°, 3°, then 1°), then with those of the
    cluster's own facets within 3° of perpendicular (the wall's, where it has rulings). It is taken
    when it is ≥ DISTINCT_DIRECTION_DEG from every direction already cut and its own facets' normals
    turn ≥ MIN_DIRECTION_AZIMUTH_DEG about it: not a fillet along a straight edge (a fillet round a
    hole's rim does pass, and costs one needless cut). Walls tessellated in bands have no rulings
    along their axes: their tilted diagonals give clusters that refine back onto the true axis
    (dropped when that is X, Y or Z) or nothing.

    Args:
        mesh: a `_Welded` mesh or (F, 3, 3) triangles, mm.
    """
    if not isinstance(mesh, _Welded):
        mesh = _Welded.build(_triangles(mesh))
    normal = mesh.normals
    f1, f2, edge = _edge_facet_pairs(mesh.corner_edges)
    cosine = np.einsum("ij,ij->i", normal[f1], normal[f2])
    bend = (cosine < math.cos(math.radians(0.5))) & (cosine > math.cos(math.radians(MAX_BEND_DEG)))
    f1, f2, edge = f1[bend], f2[bend], edge[bend]
    ruling = np.cross(normal[f1], normal[f2])
    ruling /= np.linalg.norm(ruling, axis=1)[:, None]
    ends = mesh.vertices[mesh.edge_vertices[edge]]
    weight = np.linalg.norm(ends[:, 1] - ends[:, 0], axis=1)
    ruling *= np.where(ruling[np.arange(len(ruling)), np.argmax(np.abs(ruling), axis=1)] < 0, -1.0, 1.0)[:, None]
    _, cell = np.unique(np.round(ruling / 0.02).astype(np.int64), axis=0, return_inverse=True)
    cell = cell.ravel()
    bent = normal[np.unique(np.r_[f1, f2])]
    used = [AXES[k] for k in range(3)]
    found = []
    pool = np.ones(len(ruling), dtype=bool)
    cos_cluster, cos_same = math.cos(math.radians(2.0)), math.cos(math.radians(DISTINCT_DIRECTION_DEG))
    for _ in range(MAX_CLUSTERS):
        if len(found) == max_count or (weight * pool).sum() < MIN_DIRECTION_SUPPORT:
            break
        peak = _heaviest_direction(ruling, weight * pool, cell)
        member = pool & (np.abs(ruling @ peak) >= cos_cluster)
        pool &= ~member
        if weight[member].sum() < MIN_DIRECTION_SUPPORT:
            break
        axis = _refine_axis(peak, bent)
        if axis is None or any(abs(axis @ u) >= cos_same for u in used):
            continue
        own = normal[np.unique(np.r_[f1[member], f2[member]])]
        own = own[np.abs(own @ axis) <= math.sin(math.radians(3.0))]
        if len(own) >= MIN_CORNERS:
            axis = _least_aligned(own)
        if _azimuth_coverage_deg(own, axis) >= MIN_DIRECTION_AZIMUTH_DEG:
            used.append(axis)
            found.append(axis)
    return np.array(found).reshape(-1, 3)


def _refine_axis(axis: np.ndarray, normals: np.ndarray):
    """The direction least aligned with the `normals` (k, 3) within 10°, 3°, then 1° of
    perpendicular to it, starting from `axis`; None when fewer than MIN_CORNERS normals are left."""
    for degrees in (10.0, 3.0, 1.0):
        facing = normals[np.abs(normals @ axis) <= math.sin(math.radians(degrees))]
        if len(facing) < MIN_CORNERS:
            return None
        axis = _least_aligned(facing)
    return axis


def _edge_facet_pairs(corner_edges: np.ndarray):
    """Facets (f1, f2) on either side of every edge shared by exactly two facets, and the edge id."""
    flat = corner_edges.ravel()
    order = np.argsort(flat, kind="stable")
    edge = flat[order]
    counts = np.bincount(edge)
    first = np.r_[True, edge[1:] != edge[:-1]]
    pick = first & (counts[edge] == 2)
    i = np.flatnonzero(pick)
    return order[i] // 3, order[i + 1] // 3, edge[i]


def _heaviest_direction(directions: np.ndarray, weight: np.ndarray, cell: np.ndarray) -> np.ndarray:
    """Weighted mean of the `directions` (k, 3) in the heaviest grid `cell` (k,) (~1° cells)."""
    best = int(np.argmax(np.bincount(cell, weights=weight)))
    inside = cell == best
    mean = (directions[inside] * weight[inside, None]).sum(axis=0)
    return mean / np.linalg.norm(mean)


def _azimuth_coverage_deg(normals: np.ndarray, axis: np.ndarray) -> float:
    """Arc of directions about `axis` covered by `normals` (k, 3): 360° minus the widest gap."""
    if len(normals) == 0:
        return 0.0
    e1, e2, _ = frame(axis)
    azimuth = np.sort(np.arctan2(normals @ e2, normals @ e1))
    gaps = np.diff(np.r_[azimuth, azimuth[0] + 2 * np.pi])
    return math.degrees(2 * np.pi - gaps.max())


def _least_aligned(normals: np.ndarray) -> np.ndarray:
    """(3,) unit direction minimising the sum of squared dot products with `normals` (k, 3)."""
    _, vectors = np.linalg.eigh(normals.T @ normals)
    return sign_normalise(vectors[:, 0])
