"""Circular holes of a mesh: axis, diameter, depth, centre and facet set (paper section 2)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class Hole:
    """A detected circular hole (a concave cylindrical wall).

    Attributes:
        id: 1-based number in detection order (CH1, CH2, ... in reports).
        name: the name given by a requirements file, or None.
        axis: (3,) unit axis direction, sign normalised so the largest |component| is positive.
        center: (3,) point on the axis at mid-depth, mm.
        diameter: mm.
        depth: axial extent of the wall facets, mm.
        facets: (k,) int64 indices into the STL facet order.
    """

    id: int
    name: str | None
    axis: np.ndarray
    center: np.ndarray
    diameter: float
    depth: float
    facets: np.ndarray

    @property
    def label(self) -> str:
        return self.name or f"CH{self.id}"


# ---------------------------------------------------------------------------------------------
# Detection
#
# The paper finds holes from closed feature loops (after Qu & Stucker [31]) and takes the facets
# between the loops. Loops alone are ambiguous where rims are rounded (the fillet's loops and the
# wall's coincide with the plane's) and on curved faces, so the hole itself is found from what makes
# a faceted cylinder a cylinder: its concave "ruling" edges are all parallel to the axis, and its
# vertices lie on one circle about that axis. The feature loops of holeopt.features are then matched
# to each hole as its rims (reported, and a cross-check of the depth).
# ---------------------------------------------------------------------------------------------

from dataclasses import field as _field  # noqa: E402

from holeopt.features import dihedral_angles  # noqa: E402
from holeopt.graph import connected_components  # noqa: E402
from holeopt.mesh import Mesh  # noqa: E402


@dataclass(frozen=True)
class HoleParams:
    """Tolerances of hole detection.

    coplanar_deg: facets meeting at less than this dihedral angle belong to one flat patch.
    max_segment_deg: the largest dihedral between two wall segments (a 12-gon has 30°).
    parallel_deg: ruling edges of one wall are parallel within this.
    wall_normal_deg: a wall facet's normal is perpendicular to the axis within this.
    radius_tolerance: relative radial deviation allowed for a wall vertex (plus `absolute_tolerance`);
        0.8 % admits the slightly irregular circles of real CAD exports (the Prusa parts deviate up to
        0.5 %), while polygons of 12 or fewer sides are already excluded by max_segment_deg.
    absolute_tolerance: mm.
    min_coverage_deg: the wall must surround the axis by at least this arc (a hole, not a fillet or
        a slot end).
    """

    coplanar_deg: float = 0.25
    max_segment_deg: float = 31.0
    parallel_deg: float = 0.3
    wall_normal_deg: float = 1.0
    radius_tolerance: float = 8e-3
    absolute_tolerance: float = 1e-3
    min_coverage_deg: float = 300.0


def detect_holes(mesh: Mesh, params: HoleParams = HoleParams()) -> list[Hole]:
    """Find the circular holes of `mesh`; holes are numbered by their lowest facet index."""
    dihedral = dihedral_angles(mesh)
    patch_of = flat_patches(mesh, dihedral, params.coplanar_deg)
    components = wall_components(mesh, dihedral, patch_of, params)
    holes = []
    for facets in components:
        fitted = fit_hole(mesh, facets, params)
        if fitted is not None:
            holes.append(fitted)
    holes = merge_coaxial(holes, params)
    holes.sort(key=lambda hole: int(hole.facets.min()))
    return [Hole(i + 1, None, h.axis, h.center, h.diameter, h.depth, h.facets) for i, h in enumerate(holes)]


def flat_patches(mesh: Mesh, dihedral: np.ndarray, coplanar_deg: float) -> np.ndarray:
    """(F,) label of the flat patch of each facet: facets joined across edges flatter than coplanar_deg."""
    join = np.isfinite(dihedral) & (dihedral < coplanar_deg)
    a, b = mesh.edge_faces[join, 0], mesh.edge_faces[join, 1]
    n = len(mesh.faces)
    _, labels = connected_components(n, a, b)
    return labels


def wall_components(mesh: Mesh, dihedral: np.ndarray, patch_of: np.ndarray, params: HoleParams) -> list[np.ndarray]:
    """Groups of facets that may form one cylindrical wall.

    Candidate ruling edges are concave edges between two flat patches with a dihedral angle of one
    wall segment. Each patch takes the direction of its longest candidate edge; two patches join
    across a candidate edge parallel to both patches' directions. Cones and tori (chamfers, fillets)
    have rulings that are not parallel and do not join; convex cylinders (bosses) have no concave
    rulings.
    """
    f0, f1 = mesh.edge_faces[:, 0], mesh.edge_faces[:, 1]
    finite = np.isfinite(dihedral)
    candidate = finite & (dihedral >= params.coplanar_deg) & (dihedral <= params.max_segment_deg)
    idx = np.flatnonzero(candidate)
    if len(idx) == 0:
        return []
    centroids = mesh.centroids
    concave = np.einsum("ij,ij->i", centroids[f1[idx]] - centroids[f0[idx]], mesh.normals[f0[idx]]) > 0
    idx = idx[concave]
    if len(idx) == 0:
        return []
    ends = mesh.vertices[mesh.edges[idx]]
    vec = ends[:, 1] - ends[:, 0]
    length = np.linalg.norm(vec, axis=1)
    direction = _sign_normalise(vec / length[:, None])

    pa, pb = patch_of[f0[idx]], patch_of[f1[idx]]
    patch = np.concatenate([pa, pb])
    cand = np.concatenate([np.arange(len(idx)), np.arange(len(idx))])
    order = np.lexsort((cand, -np.concatenate([length, length]), patch))
    first = np.ones(len(order), dtype=bool)
    first[1:] = patch[order][1:] != patch[order][:-1]
    patch_direction = np.zeros((patch_of.max() + 1, 3))
    patch_direction[patch[order][first]] = direction[cand[order][first]]

    cos_tol = np.cos(np.radians(params.parallel_deg))
    along_a = np.abs(np.einsum("ij,ij->i", direction, patch_direction[pa])) >= cos_tol
    along_b = np.abs(np.einsum("ij,ij->i", direction, patch_direction[pb])) >= cos_tol
    joined = along_a & along_b
    n_patches = patch_of.max() + 1
    _, component_of_patch = connected_components(n_patches, pa[joined], pb[joined])
    in_wall = np.zeros(n_patches, dtype=bool)
    in_wall[pa[joined]] = True
    in_wall[pb[joined]] = True

    facet_component = component_of_patch[patch_of]
    facet_in_wall = in_wall[patch_of] & mesh.valid
    members = np.flatnonzero(facet_in_wall)
    labels = facet_component[members]
    order = np.argsort(labels, kind="stable")
    members, labels = members[order], labels[order]
    splits = np.flatnonzero(np.diff(labels)) + 1
    return [group for group in np.split(members, splits) if len(group) >= 3]


@dataclass(frozen=True, eq=False)
class _Fit:
    axis: np.ndarray
    center: np.ndarray
    diameter: float
    depth: float
    facets: np.ndarray
    radius: float = _field(default=0.0)
    span: tuple[float, float] = _field(default=(0.0, 0.0))
    origin: np.ndarray = _field(default_factory=lambda: np.zeros(3))


def fit_hole(mesh: Mesh, facets: np.ndarray, params: HoleParams) -> _Fit | None:
    """Fit a concave cylinder to a wall group; None when it is not a hole."""
    normals = mesh.normals[facets]
    weights = mesh.areas[facets]
    tensor = np.einsum("i,ij,ik->jk", weights, normals, normals)
    _, vectors = np.linalg.eigh(tensor)
    axis = _sign_normalise(vectors[:, 0][None, :])[0]
    on_wall = np.abs(normals @ axis) < np.sin(np.radians(params.wall_normal_deg))
    if on_wall.sum() < 3 or weights[on_wall].sum() < 0.5 * weights.sum():
        return None
    if _direction_coverage_deg(normals[on_wall], axis) < params.min_coverage_deg / 2.0:
        # a strip of a fillet or chamfer (its normals barely turn about the axis): growing it adds
        # slivers, never half a circle (hole walls cover 330° or more before growing)
        return None
    facets = facets[on_wall]
    total_area = weights[on_wall].sum()
    for _ in range(3):  # drop facets off the circle (a flat or a fillet that joined the group), refit
        fit = _fit_circle(mesh, facets, axis)
        if fit is None:
            return None
        origin, radius = fit
        off = _off_circle(mesh, facets, axis, origin, radius, params)
        if not off.any():
            break
        facets = facets[~off]
        if mesh.areas[facets].sum() < 0.7 * total_area or len(facets) < 3:
            return None
    facets = grow_wall(mesh, facets, axis, origin, radius, params)
    fit = _fit_circle(mesh, facets, axis)
    if fit is None:
        return None
    origin, radius = fit
    corners = mesh.vertices[mesh.faces[facets]].reshape(-1, 3)
    radial, axial = _cylinder_coordinates(corners, axis, origin)
    tolerance = params.radius_tolerance * radius + params.absolute_tolerance
    if np.abs(np.linalg.norm(radial, axis=1) - radius).max() > tolerance:
        return None
    # a hole's wall faces its axis; a boss's faces away
    facet_radial, _ = _cylinder_coordinates(mesh.vertices[mesh.faces[facets]].mean(axis=1), axis, origin)
    inward = np.einsum("ij,ij->i", -facet_radial, mesh.normals[facets]) > 0
    if not inward.all():
        return None
    if _direction_coverage_deg(radial, axis) < params.min_coverage_deg:
        return None
    lo, hi = float(axial.min()), float(axial.max())
    center = origin + axis * (lo + hi) / 2.0
    return _Fit(axis, center, 2.0 * radius, hi - lo, np.sort(facets), radius, (lo, hi), origin)


def _direction_coverage_deg(vectors: np.ndarray, axis: np.ndarray) -> float:
    """The arc about `axis` that the directions of `vectors` (N, 3) span, degrees (360 less the largest gap)."""
    u, v = _perpendicular(axis)
    angles = np.sort(np.arctan2(vectors @ v, vectors @ u))
    gaps = np.diff(np.concatenate([angles, angles[:1] + 2 * np.pi]))
    return float(np.degrees(2 * np.pi - gaps.max()))


def _off_circle(mesh: Mesh, facets: np.ndarray, axis, origin, radius, params: HoleParams) -> np.ndarray:
    """(k,) bool: facets with a corner farther from the circle than the radial tolerance."""
    corners = mesh.vertices[mesh.faces[facets]].reshape(-1, 3)
    radial, _ = _cylinder_coordinates(corners, axis, origin)
    tolerance = params.radius_tolerance * radius + params.absolute_tolerance
    return (np.abs(np.linalg.norm(radial, axis=1) - radius) > tolerance).reshape(-1, 3).any(axis=1)


def grow_wall(mesh: Mesh, facets: np.ndarray, axis, origin, radius, params: HoleParams) -> np.ndarray:
    """Add neighbouring facets that lie on the fitted cylinder (slivers near intersections).

    Works on index sets (sorted arrays), so a hole costs in proportion to its own facets.
    """
    members = np.unique(facets)
    tolerance = params.radius_tolerance * radius + params.absolute_tolerance
    sin_tol = np.sin(np.radians(params.wall_normal_deg))
    frontier = members
    for _ in range(4):
        edges = mesh.face_edges[frontier].reshape(-1)
        neighbours = np.unique(mesh.edge_faces[edges[edges >= 0]].reshape(-1))
        neighbours = neighbours[neighbours >= 0]
        neighbours = neighbours[~np.isin(neighbours, members, assume_unique=True) & mesh.valid[neighbours]]
        if len(neighbours) == 0:
            break
        corners = mesh.vertices[mesh.faces[neighbours]]
        radial, _ = _cylinder_coordinates(corners.reshape(-1, 3), axis, origin)
        on_circle = (np.abs(np.linalg.norm(radial, axis=1) - radius) <= tolerance).reshape(-1, 3).all(axis=1)
        normals = mesh.normals[neighbours]
        centre_radial, _ = _cylinder_coordinates(corners.mean(axis=1), axis, origin)
        facing = np.einsum("ij,ij->i", -centre_radial, normals) > 0
        frontier = neighbours[on_circle & facing & (np.abs(normals @ axis) < sin_tol)]
        if len(frontier) == 0:
            break
        members = np.union1d(members, frontier)
    return members


def merge_coaxial(holes: list[_Fit], params: HoleParams) -> list[_Fit]:
    """Join wall groups of one hole: same axis line and radius, and axial spans that touch or whose
    gap lies inside another hole (a bore interrupted by a larger cross bore is one hole)."""
    merged: list[_Fit] = []
    axes = np.zeros((len(holes), 3))
    radii = np.zeros(len(holes))
    origins = np.zeros((len(holes), 3))
    for hole in sorted(holes, key=lambda h: int(h.facets.min())):
        n = len(merged)
        # cheap vectorised pre-filter on axis direction and radius before the exact test
        tolerance = params.radius_tolerance * hole.radius + params.absolute_tolerance
        offset = origins[:n] - hole.origin
        off_line = np.linalg.norm(offset - np.outer(offset @ hole.axis, hole.axis), axis=1)
        near = np.flatnonzero((np.abs(axes[:n] @ hole.axis) >= np.cos(np.radians(0.5)))
                              & (np.abs(radii[:n] - hole.radius) <= tolerance) & (off_line <= tolerance))
        for i in near:
            other = merged[i]
            if _same_hole(hole, other, params, holes):
                facets = np.union1d(hole.facets, other.facets)
                lo = min(hole.span[0], _shift(other, hole)[0])
                hi = max(hole.span[1], _shift(other, hole)[1])
                center = hole.origin + hole.axis * (lo + hi) / 2.0
                merged[i] = _Fit(hole.axis, center, hole.diameter, hi - lo, facets, hole.radius, (lo, hi), hole.origin)
                break
        else:
            axes[n], radii[n], origins[n] = hole.axis, hole.radius, hole.origin
            merged.append(hole)
    return merged


def _shift(other: _Fit, hole: _Fit) -> tuple[float, float]:
    """other's axial span in hole's axial coordinate."""
    offset = float((other.origin - hole.origin) @ hole.axis)
    sign = 1.0 if other.axis @ hole.axis > 0 else -1.0
    a, b = sorted((offset + sign * other.span[0], offset + sign * other.span[1]))
    return a, b


def _same_hole(a: _Fit, b: _Fit, params: HoleParams, others: list[_Fit]) -> bool:
    if abs(a.axis @ b.axis) < np.cos(np.radians(0.5)):
        return False
    tolerance = params.radius_tolerance * a.radius + params.absolute_tolerance
    if abs(a.radius - b.radius) > tolerance:
        return False
    offset = b.origin - a.origin
    if np.linalg.norm(offset - (offset @ a.axis) * a.axis) > tolerance:
        return False
    lo, hi = _shift(b, a)
    if lo <= a.span[1] + tolerance and hi >= a.span[0] - tolerance:
        return True
    gap_mid = (max(lo, a.span[0]) + min(hi, a.span[1])) / 2.0
    point = a.origin + a.axis * gap_mid
    return any(_inside(point, h) for h in others if h is not a and h is not b)


def _inside(point: np.ndarray, hole: _Fit) -> bool:
    """Is `point` (3,) inside the cylinder of `hole`?"""
    rel = point - hole.origin
    axial = rel @ hole.axis
    radial = np.linalg.norm(rel - axial * hole.axis)
    return radial < hole.radius and hole.span[0] <= axial <= hole.span[1]


def _fit_circle(mesh: Mesh, facets: np.ndarray, axis: np.ndarray):
    """Least-squares circle of the facets' corners projected along `axis`; (origin (3,), radius)."""
    corners = mesh.vertices[np.unique(mesh.faces[facets])]
    u, v = _perpendicular(axis)
    x, y = corners @ u, corners @ v
    design = np.column_stack([x, y, np.ones_like(x)])
    try:
        (a, b, c), *_ = np.linalg.lstsq(design, x * x + y * y, rcond=None)
    except np.linalg.LinAlgError:
        return None
    cx, cy = a / 2.0, b / 2.0
    r2 = c + cx * cx + cy * cy
    if not np.isfinite(r2) or r2 <= 0:
        return None
    # one Gauss-Newton refinement of the geometric fit
    radius = float(np.sqrt(r2))
    for _ in range(3):
        dx, dy = x - cx, y - cy
        dist = np.hypot(dx, dy)
        jac = np.column_stack([-dx / dist, -dy / dist, -np.ones_like(dist)])
        step, *_ = np.linalg.lstsq(jac, -(dist - radius), rcond=None)
        cx, cy, radius = cx + step[0], cy + step[1], radius + step[2]
    origin = cx * u + cy * v
    return origin, float(radius)


def _cylinder_coordinates(points: np.ndarray, axis: np.ndarray, origin: np.ndarray):
    """(radial vectors (N, 3) from the axis line, axial coordinates (N,))."""
    rel = points - origin
    axial = rel @ axis
    return rel - axial[:, None] * axis, axial


def _perpendicular(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    x, y, z = (float(c) for c in axis)
    if abs(x) <= abs(y) and abs(x) <= abs(z):  # cross with the axis' smallest coordinate direction
        u = np.array([0.0, z, -y])
    elif abs(y) <= abs(z):
        u = np.array([-z, 0.0, x])
    else:
        u = np.array([y, -x, 0.0])
    u /= np.sqrt(u @ u)
    v = np.array([y * u[2] - z * u[1], z * u[0] - x * u[2], x * u[1] - y * u[0]])
    return u, v


def _sign_normalise(vectors: np.ndarray) -> np.ndarray:
    """Flip each row so its largest-magnitude component is positive."""
    pick = np.abs(vectors).argmax(axis=1)
    signs = np.sign(vectors[np.arange(len(vectors)), pick])
    return vectors * signs[:, None]
