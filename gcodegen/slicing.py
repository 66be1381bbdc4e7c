"""Slice an oriented mesh into per-layer polygons.

The method is PrusaSlicer's TriangleMeshSlicer, vectorised over all facets and planes at once:

1. Vertex heights are read once. Each facet's z-range picks, by `np.searchsorted` on the sorted
   planes, exactly the planes that cut it; facets are cut only there (one row per facet × plane).
2. A cut facet crosses two of its edges. The segment runs from the edge the winding takes
   downward through the plane to the edge it takes upward, so the solid lies on the segment's left:
   outer contours come out counter-clockwise, hole contours clockwise (seen from +z), straight from
   the facet winding (= the facet normals). The intersection point is computed from the mesh edge
   in its canonical direction (lower vertex id first), so both facets of an edge give the same
   point bit for bit.
3. Segments carry the ids of the mesh edges they cross (`mesh.face_edges`). In a plane, the
   segment that ends on edge e is followed by the one that starts on edge e: chaining is by
   topology, never by comparing float coordinates. The successor table is turned into ordered
   loops without a Python loop over segments, by pointer jumping (list ranking).
4. Chains left open (holes in the mesh, flipped facets, non-manifold edges) are joined end to
   start, nearest first, when the gap is at most `max_gap` (reversing a chain when that closes
   it); chains that still cannot be closed are dropped and counted.
5. The loops of a plane are unioned with the non-zero winding rule (pyclipper), which turns
   counter-clockwise contours and the clockwise holes inside them into polygons with holes.

Vertices exactly on a plane. A vertex whose height equals a plane's counts as *above* it. This is
a symbolic perturbation: the plane is lowered by an infinitesimal ε, as CuraEngine's `>=` tests do
and as slicers that nudge planes by a tiny epsilon intend, but with no numeric ε that could
itself land on a vertex. Every facet is then cut at exactly zero or two edges, the two facets of
an edge always agree on whether it is cut, and chaining never sees a vertex-only touch. A plane
through a horizontal face gives the section just below that face (a plane at a part's top face
gives the full face, a plane at its bottom face gives nothing); degenerate zero-length segments at
a touched vertex are removed when loops are built.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pyclipper
import shapely
from shapely.geometry import MultiPolygon, Polygon

from gcodegen.parallel import imap_chunks, layer_chunks
from holeopt.mesh import Mesh

#: integer clipper units per mm (1 nm): rounding moves a point by at most 0.5 nm
CLIPPER_SCALE = 1e6
#: open chain ends closer than this are joined (2 × a 0.4 mm nozzle-scale tolerance), mm
DEFAULT_MAX_GAP = 0.8
#: loops enclosing less than this (mm², absolute) are dropped as numerical dust
MIN_LOOP_AREA = 1e-9


@dataclass(frozen=True, eq=False)
class SliceLoops:
    """Raw closed loops per plane, before the union into polygons.

    Attributes:
        z: (L,) float64 the plane heights, in the caller's order.
        loops: L lists of (N, 2) float64 closed loops (first point not repeated), contours
            counter-clockwise and holes clockwise when the mesh is wound outward.
        gaps_closed: how many open-chain joins the gap closing made (0 on a closed manifold).
        chains_dropped: open chains that could not be closed within `max_gap`, dropped.
        warnings: human-readable notes about the two counts above.
    """

    z: np.ndarray
    loops: list[list[np.ndarray]]
    gaps_closed: int = 0
    chains_dropped: int = 0
    warnings: tuple[str, ...] = field(default=())


#: slice in worker processes when facets × planes reach this (below it a pool costs more than it saves)
PARALLEL_SLICE_WORK = 1_000_000


def slice_mesh(mesh: Mesh, z_planes: np.ndarray, max_gap: float = DEFAULT_MAX_GAP, jobs: int = 1) -> list[MultiPolygon]:
    """Cross-sections of `mesh` at heights `z_planes`.

    Args:
        mesh: the oriented mesh (part frame after rotation, resting on z = 0).
        z_planes: (L,) plane heights, mm; normally layer mid-heights `tops - heights / 2`.
        max_gap: open chains whose ends are at most this far apart are joined, mm.
        jobs: worker processes (gcodegen.parallel) for large meshes; every plane is cut on its own,
            so the result does not depend on it.

    Returns:
        L shapely MultiPolygons (possibly empty), one per plane, in the order of `z_planes`.
    """
    z_planes = np.asarray(z_planes, dtype=np.float64).reshape(-1)
    n = len(z_planes)
    chunks = layer_chunks(n) if jobs > 1 and len(mesh.faces) * n >= PARALLEL_SLICE_WORK else [(0, n)]
    out: list[MultiPolygon] = []
    for part in imap_chunks(_slice_chunk, (mesh, z_planes, max_gap), chunks, jobs):
        out.extend(part)
    return out


def _slice_chunk(shared: tuple[Mesh, np.ndarray, float], lo: int, hi: int) -> list[MultiPolygon]:
    mesh, z_planes, max_gap = shared
    return [loops_to_polygons(loops) for loops in slice_loops(mesh, z_planes[lo:hi], max_gap=max_gap).loops]


def slice_loops(mesh: Mesh, z_planes: np.ndarray, max_gap: float = DEFAULT_MAX_GAP) -> SliceLoops:
    """Closed loops of `mesh` at heights `z_planes` (see the module docstring for the method)."""
    z_planes = np.asarray(z_planes, dtype=np.float64).reshape(-1)
    n_planes = len(z_planes)
    if n_planes == 0:
        return SliceLoops(z=z_planes, loops=[])
    plane_order = np.argsort(z_planes, kind="stable")
    z_sorted = z_planes[plane_order]

    segments = _cut_facets(mesh, z_sorted)
    loops_sorted, open_sorted = _chain_segments(*segments, n_planes=n_planes)

    gaps_closed = 0
    dropped = 0
    for plane, chains in open_sorted.items():
        closed, joins, lost = close_gaps(chains, max_gap)
        loops_sorted[plane].extend(closed)
        gaps_closed += joins
        dropped += lost

    loops: list[list[np.ndarray]] = [[] for _ in range(n_planes)]
    for sorted_index, original_index in enumerate(plane_order):
        loops[original_index] = [loop for loop in map(_clean_loop, loops_sorted[sorted_index]) if loop is not None]

    warnings = []
    if gaps_closed:
        warnings.append(f"slicing closed {gaps_closed} gaps in open contours (the mesh has holes or flipped facets)")
    if dropped:
        warnings.append(f"slicing dropped {dropped} open contour pieces that could not be closed within {max_gap} mm")
    return SliceLoops(
        z=z_planes, loops=loops, gaps_closed=gaps_closed, chains_dropped=dropped, warnings=tuple(warnings)
    )


def _cut_facets(mesh: Mesh, z_sorted: np.ndarray):
    """Cut every facet at the planes its z-range spans.

    Returns (plane (S,) int64 index into z_sorted, start (S, 2), end (S, 2), start_edge (S,),
    end_edge (S,)) with segments ordered by plane.
    """
    face_ids = np.flatnonzero(mesh.face_edges[:, 0] >= 0)
    faces = mesh.faces[face_ids]
    face_edges = mesh.face_edges[face_ids]
    vz = mesh.vertices[:, 2]
    fz = vz[faces]  # (F, 3)
    # planes p with zmin < p <= zmax cut the facet (a vertex on p counts as above p)
    first = np.searchsorted(z_sorted, fz.min(axis=1), side="right")
    stop = np.searchsorted(z_sorted, fz.max(axis=1), side="right")
    count = stop - first
    total = int(count.sum())
    if total == 0:
        empty = np.zeros(0, dtype=np.int64)
        return empty, np.zeros((0, 2)), np.zeros((0, 2)), empty, empty
    seg_face = np.repeat(np.arange(len(faces)), count)
    offsets = np.cumsum(count) - count
    seg_plane = np.repeat(first, count) + (np.arange(total) - np.repeat(offsets, count))
    # one row per (facet, plane), grouped by plane (stable: facet order within a plane)
    order = np.argsort(seg_plane, kind="stable")
    seg_face = seg_face[order]
    seg_plane = seg_plane[order]

    p = z_sorted[seg_plane]
    above = fz[seg_face] >= p[:, None]  # (S, 3)
    above_next = np.roll(above, -1, axis=1)  # vertex k+1 of edge k = (v_k, v_k+1)
    k_up = np.argmax(~above & above_next, axis=1)
    k_down = np.argmax(above & ~above_next, axis=1)
    e_up = face_edges[seg_face, k_up]
    e_down = face_edges[seg_face, k_down]
    start = _edge_points(mesh, e_down, p)
    end = _edge_points(mesh, e_up, p)
    return seg_plane.astype(np.int64), start, end, e_down.astype(np.int64), e_up.astype(np.int64)


def _edge_points(mesh: Mesh, edge_ids: np.ndarray, p: np.ndarray) -> np.ndarray:
    """(S, 2) XY where mesh edges `edge_ids` cross heights `p`, computed in canonical edge direction."""
    ends = mesh.edges[edge_ids]  # sorted vertex pairs
    a = mesh.vertices[ends[:, 0]]
    b = mesh.vertices[ends[:, 1]]
    t = (p - a[:, 2]) / (b[:, 2] - a[:, 2])
    t = np.clip(t, 0.0, 1.0)
    return a[:, :2] + t[:, None] * (b[:, :2] - a[:, :2])


def _chain_segments(plane, start, end, start_edge, end_edge, n_planes: int):
    """Chain segments into loops by shared edge ids.

    Returns (loops per sorted plane: list of lists of (N, 2) arrays, {plane: [open chains (N, 2)]}).
    """
    loops: list[list[np.ndarray]] = [[] for _ in range(n_planes)]
    n_seg = len(plane)
    if n_seg == 0:
        return loops, {}
    n_edges = int(max(start_edge.max(), end_edge.max())) + 1
    key_start = plane * n_edges + start_edge
    key_end = plane * n_edges + end_edge
    by_start = np.argsort(key_start, kind="stable")
    sorted_start = key_start[by_start]
    pos = np.searchsorted(sorted_start, key_end)
    pos_c = np.minimum(pos, n_seg - 1)
    found = sorted_start[pos_c] == key_end
    nxt = np.where(found, by_start[pos_c], -1)
    nxt[nxt == np.arange(n_seg)] = -1
    # keep the successor relation injective (non-manifold edges): first claimant wins
    claimed = np.flatnonzero(nxt >= 0)
    if len(claimed):
        targets = nxt[claimed]
        _, first_claim = np.unique(targets, return_index=True)
        keep = np.zeros(len(claimed), dtype=bool)
        keep[first_claim] = True
        nxt[claimed[~keep]] = -1

    max_per_plane = int(np.bincount(plane, minlength=n_planes).max())
    rounds = max(1, int(np.ceil(np.log2(max_per_plane + 1))) + 1)
    ids = np.arange(n_seg)

    # which segments lie on cycles (never reach a chain end), and each cycle's smallest id
    ptr = np.where(nxt >= 0, nxt, ids)
    reaches_end = nxt < 0
    label = ids.copy()
    for _ in range(rounds):
        reaches_end = reaches_end | reaches_end[ptr]
        label = np.minimum(label, label[ptr])
        ptr = ptr[ptr]
    on_cycle = ~reaches_end
    # open each cycle just before its smallest id, so every piece is a path
    cut = on_cycle & (nxt == label)
    path_next = nxt.copy()
    path_next[cut] = -1

    # list ranking: distance to the path's last segment, and that last segment's id
    ptr = np.where(path_next >= 0, path_next, ids)
    dist = (path_next >= 0).astype(np.int64)
    for _ in range(rounds):
        dist = dist + dist[ptr]
        ptr = ptr[ptr]
    root = ptr

    order = np.lexsort((-dist, root, plane))
    root_sorted = root[order]
    breaks = np.flatnonzero(np.diff(root_sorted)) + 1
    groups = np.split(order, breaks)
    open_chains: dict[int, list[np.ndarray]] = {}
    for group in groups:
        k = int(plane[group[0]])
        pts = start[group]
        if on_cycle[group[0]]:
            loops[k].append(pts)
        else:
            open_chains.setdefault(k, []).append(np.vstack([pts, end[group[-1]][None, :]]))
    return loops, open_chains


def close_gaps(chains: list[np.ndarray], max_gap: float) -> tuple[list[np.ndarray], int, int]:
    """Join open chains (each (N, 2)) end to start into closed loops, nearest first.

    A chain's end joins its own start or another chain's start (or end, that chain reversed) when the
    gap is at most `max_gap`; joins repeat until the chain closes on itself or nothing is near.
    Returns (closed loops, number of joins made, number of chains dropped).
    """
    pending = [np.asarray(c, dtype=np.float64) for c in chains]
    closed: list[np.ndarray] = []
    joins = 0
    dropped = 0
    while pending:
        current = pending.pop(0)
        while True:
            tail = current[-1]
            best = (np.hypot(*(current[0] - tail)) if len(current) >= 3 else np.inf, -1, False)
            for index, other in enumerate(pending):
                d_start = float(np.hypot(*(other[0] - tail)))
                d_end = float(np.hypot(*(other[-1] - tail)))
                if d_start < best[0]:
                    best = (d_start, index, False)
                if d_end < best[0]:
                    best = (d_end, index, True)
            gap, index, reverse = best
            if gap > max_gap:
                dropped += 1
                break
            joins += 1
            if index < 0:
                closed.append(current)
                break
            other = pending.pop(index)
            if reverse:
                other = other[::-1]
            current = np.vstack([current, other[1:] if np.array_equal(other[0], tail) else other])
    return closed, joins, dropped


def _clean_loop(loop: np.ndarray) -> np.ndarray | None:
    """Drop repeated consecutive points (zero-length segments at touched vertices); None if degenerate."""
    if len(loop) < 3:
        return None
    step = np.roll(loop, -1, axis=0) - loop
    keep = (step != 0.0).any(axis=1)
    loop = loop[keep]
    if len(loop) < 3 or abs(signed_area(loop)) < MIN_LOOP_AREA:
        return None
    return loop


def signed_area(loop: np.ndarray) -> float:
    """Shoelace area of a closed (N, 2) loop, positive when counter-clockwise."""
    x, y = loop[:, 0], loop[:, 1]
    wrap = x[-1] * y[0] - x[0] * y[-1]  # the closing edge, without np.roll's copies
    return 0.5 * float(np.dot(x[:-1], y[1:]) - np.dot(x[1:], y[:-1]) + wrap)


def loops_to_polygons(loops: list[np.ndarray]) -> MultiPolygon:
    """Union oriented loops with the non-zero winding rule into a MultiPolygon with holes."""
    if not loops:
        return MultiPolygon()
    return clipper_polygons([np.round(loop * CLIPPER_SCALE).astype(np.int64) for loop in loops])


def clipper_polygons(subject, clip=None, operation: int = pyclipper.CT_UNION, clean: float = 0.0) -> MultiPolygon:
    """`operation` (union by default) of integer clipper paths (non-zero rule) as a valid MultiPolygon.

    Clipper may output rings that touch themselves, which GEOS rejects; when the fast result is not
    valid the operation is redone with StrictlySimple (several times slower, so only then). With
    `clean` > 0 (mm), output vertices within that distance of a neighbour or of the line through
    their neighbours are dropped (pyclipper.CleanPolygon).
    """
    result = MultiPolygon()
    for strict in (False, True):
        clipper = pyclipper.Pyclipper()
        clipper.StrictlySimple = strict
        clipper.AddPaths(subject, pyclipper.PT_SUBJECT, True)
        if clip:
            clipper.AddPaths(clip, pyclipper.PT_CLIP, True)
        tree = clipper.Execute2(operation, pyclipper.PFT_NONZERO, pyclipper.PFT_NONZERO)
        result = polytree_to_multipolygon(tree, CLIPPER_SCALE, clean)
        if result.is_valid:
            return result
    fixed = shapely.make_valid(result)
    return MultiPolygon([g for g in getattr(fixed, "geoms", [fixed]) if isinstance(g, Polygon)])


def polytree_to_multipolygon(tree, scale: float = CLIPPER_SCALE, clean: float = 0.0) -> MultiPolygon:
    """A pyclipper PolyTree (outer / hole nesting) as a shapely MultiPolygon, coordinates / `scale`.

    Polygons come in a deterministic order (clipper's output order); exteriors counter-clockwise,
    holes clockwise. `clean` (mm) > 0 drops near-duplicate and near-collinear vertices.
    """

    def ring(contour):
        if clean > 0:
            contour = pyclipper.CleanPolygon(contour, clean * scale)
        return np.asarray(contour, dtype=np.float64).reshape(-1, 2) / scale

    polygons = []
    stack = list(tree.Childs)
    while stack:
        node = stack.pop(0)
        shell = ring(node.Contour)
        holes = []
        for child in node.Childs:
            hole = ring(child.Contour)
            if len(hole) >= 3:
                holes.append(hole)
            stack.extend(child.Childs)
        if len(shell) >= 3:
            polygons.append(shapely.orient_polygons(Polygon(shell, holes)))
    return MultiPolygon(polygons)
