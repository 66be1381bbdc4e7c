"""Circular holes of a mesh: axis, diameter, depth, centre, arc coverage, steps and facets (paper section 2).

A hole is found by what it is — a concave surface patch whose normals are perpendicular to one axis
and whose vertices lie on one circle about it — not by how an exporter happened to tessellate it
(walls whose facets run along the axis, banded walls whose rings of vertices are each turned by half
a segment, twisted bands between rings of different counts, fine or coarse):

1. Axes. Holes are looked for along X, Y and Z, and along the directions that neighbouring facets
   and vertices vote for: two normals n1, n2 on one cylinder are perpendicular to its axis, so
   n1 × n2 points along it. A direction is kept when its voters face all around it (a fillet's
   meridians vote for directions they contain, from one side).
2. Patches. Along an axis, the curved facets perpendicular to it, joined where the surface turns
   smoothly, form patches; a patch whose normals turn around the axis by a hole's arc may hold walls.
3. Circles. Seen along the axis, a hole wall's facet is a chord of its circle, and the line from the
   chord's midpoint along the facet's normal passes the centre. Centres proposed by facet pairs are
   judged by how many facets point at them; the best is refitted on those (so slot flats, tangent
   flats and crossing walls in the same patch drop out).
4. Walls. A cylinder (axis, centre, radius) is fitted by least squares to the vertices of the facets
   that agree, robustly (the first rows of a fillet or chamfer beside a straight wall are left out);
   its wall is every facet whose corners lie on it and whose normal faces the axis. Pieces of one
   cylinder are one wall where their spans overlap or the axis runs through open space between them.
5. Holes. A wall surrounding its axis by at least `min_coverage_deg` is a hole (a bore cut open by a
   slot, a teardrop's circular part are holes with `coverage_deg` under 360); narrower circular walls
   are reported as unclassified. Coaxial walls of other diameters joined to a hole through open space
   along the axis (a counterbore, a first-layer relief, an insert's chamfer ring) are steps of that
   hole, not holes of their own; the deepest wall is the hole's principal one.

The paper finds holes from closed feature loops; holeopt.features computes those too.
The whole-mesh passes are numpy; the per-patch and per-wall fits work on their own facets.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from holeopt.features import dihedral_angles
from holeopt.graph import connected_components
from holeopt.mesh import Mesh


@dataclass(frozen=True, eq=False)
class HoleStep:
    """A coaxial wall of a hole other than its principal one (a counterbore, a relief ring).

    Attributes:
        axis: (3,) unit, the hole's axis. diameter: mm. depth: axial extent, mm.
        center: (3,) point on the axis at mid-depth, mm.
        coverage_deg: arc of the axis the wall surrounds, degrees (360 for a closed wall).
        facets: (k,) int64 indices into the STL facet order.
        half_angle_deg: 0 for a cylindrical step; a countersink's or chamfer's half angle (its
            diameter is then the wide end's).
    """

    axis: np.ndarray
    diameter: float
    depth: float
    center: np.ndarray
    coverage_deg: float
    facets: np.ndarray
    half_angle_deg: float = 0.0


@dataclass(frozen=True, eq=False)
class Hole:
    """A detected circular hole (a concave cylindrical wall, with any coaxial steps).

    Attributes:
        id: 1-based number in detection order (CH1, CH2, ... in reports).
        name: the name given by a requirements file, or None.
        axis: (3,) unit axis direction, sign normalised so the largest |component| is positive.
        center: (3,) point on the axis at mid-depth of the principal wall, mm.
        diameter: of the principal wall (the deepest of the hole's coaxial walls), mm.
        depth: axial extent of the principal wall, mm.
        facets: (k,) int64 indices into the STL facet order, of all the hole's walls.
        coverage_deg: arc of the axis the principal wall surrounds (under 360 when cut open), degrees.
        steps: the hole's other coaxial walls, in order along the axis.
    """

    id: int
    name: str | None
    axis: np.ndarray
    center: np.ndarray
    diameter: float
    depth: float
    facets: np.ndarray
    coverage_deg: float = 360.0
    steps: tuple[HoleStep, ...] = ()

    @property
    def label(self) -> str:
        return self.name or f"CH{self.id}"

    def walls(self) -> list[HoleStep]:
        """The hole's coaxial walls: the principal one first (with its own facets), then the steps."""
        own = np.setdiff1d(self.facets, np.concatenate([s.facets for s in self.steps])) if self.steps else self.facets
        return [HoleStep(self.axis, self.diameter, self.depth, self.center, self.coverage_deg, own), *self.steps]

    @property
    def is_open(self) -> bool:
        """True when the wall does not close around its axis (a slot cuts it, a teardrop's flats)."""
        return self.coverage_deg < CLOSED_COVERAGE_DEG


#: a wall surrounding its axis by at least this much counts as closed (faceting leaves small gaps)
CLOSED_COVERAGE_DEG = 355.0


@dataclass(frozen=True)
class HoleParams:
    """Tolerances of hole detection.

    min_turn_deg, max_turn_deg: neighbouring facets whose normals turn by this much lie on a curved
        surface, and by at most max_turn_deg on a smooth one (an 8-sided hole turns by 45°).
    radius_tolerance: relative radial deviation allowed for a wall vertex (plus `absolute_tolerance`,
        mm); 0.8 % admits the slightly irregular circles of real CAD exports.
    vertex_smooth_deg: vertex normals vote only where no facet around turns more than this from it.
    max_tilt_deg: a wall facet's normal is perpendicular to the axis within this (banded walls tilt
        their facets by up to about 30° on coarse, finely banded holes).
    facing_deg: a wall facet's normal, seen along the axis, points at the axis within this.
    min_coverage_deg: a wall surrounding its axis by at least this arc is a hole (270°, a
        teardrop's circular part, less rounding); report_coverage_deg: narrower walls down to this
        are reported.
    min_votes: votes an axis direction needs (with its neighbouring bins) to be looked along.
    min_radius: mm; holes smaller than this are not looked for.
    step_gap: mm; coaxial walls whose ends are at most max(step_gap, their smaller radius) apart
        along the axis, with open space between, are one hole.
    """

    min_turn_deg: float = 0.3
    max_turn_deg: float = 50.0
    radius_tolerance: float = 8e-3
    absolute_tolerance: float = 2e-3
    vertex_smooth_deg: float = 30.0
    max_tilt_deg: float = 40.0
    facing_deg: float = 30.0
    min_coverage_deg: float = 269.5
    report_coverage_deg: float = 180.0
    min_votes: int = 6
    min_radius: float = 0.25
    step_gap: float = 1.0


@dataclass(frozen=True, eq=False)
class Wall:
    """One wall of revolution: axis (3,) unit, origin (3,) on the axis, radius mm (a cone's wide end),
    span (lo, hi) mm along the axis from origin, coverage_deg, facets (k,) int64, half_angle_deg (0 for
    a cylinder, a countersink's or chamfer's half angle)."""

    axis: np.ndarray
    origin: np.ndarray
    radius: float
    span: tuple[float, float]
    coverage_deg: float
    facets: np.ndarray
    half_angle_deg: float = 0.0

    @property
    def center(self) -> np.ndarray:
        return self.origin + self.axis * (0.5 * (self.span[0] + self.span[1]))

    @property
    def diameter(self) -> float:
        return 2.0 * self.radius

    @property
    def depth(self) -> float:
        return self.span[1] - self.span[0]


@dataclass(frozen=True, eq=False)
class HoleSearch:
    """What hole detection found: holes, and circular walls it did not count as holes (too narrow an
    arc: fillets, slot ends, half-open pockets)."""

    holes: list[Hole]
    unclassified: list[Wall]

    def unclassified_summary(self, params: HoleParams = HoleParams()) -> str | None:
        """One line on the circular walls not counted as holes, or None when there are none."""
        if not self.unclassified:
            return None
        n = len(self.unclassified)
        arcs = sorted(w.coverage_deg for w in self.unclassified)
        arc = f"{arcs[0]:.0f}°" if n == 1 else f"{arcs[0]:.0f}–{arcs[-1]:.0f}°"
        walls = "wall" if n == 1 else "walls"
        return (
            f"{n} circular {walls} covering {arc} of their axis (under {round(params.min_coverage_deg):.0f}°: "
            f"slot ends, half-open pockets) not counted as holes"
        )


def detect_holes(mesh: Mesh, params: HoleParams = HoleParams()) -> list[Hole]:
    """The circular holes of `mesh`, numbered by their lowest facet index."""
    return find_holes(mesh, params).holes


def find_holes(mesh: Mesh, params: HoleParams = HoleParams()) -> HoleSearch:
    """The holes of `mesh` and the circular walls too narrow to count as holes (module docstring)."""
    claimed = np.zeros(len(mesh.faces), dtype=bool)
    dihedral = dihedral_angles(mesh)
    smooth = smooth_structure(mesh, dihedral, params)
    walls = [w for axis in candidate_axes(mesh, dihedral, params) for w in _walls_along(mesh, axis, smooth, claimed, params)]
    surface = _Surface(mesh)
    walls = _merge_pieces(mesh, surface, walls, params)
    holes = [w for w in walls if w.coverage_deg >= params.min_coverage_deg]
    in_holes = np.zeros(len(mesh.faces), dtype=bool)
    for w in holes:
        in_holes[w.facets] = True
    narrow = [w for w in walls if params.report_coverage_deg <= w.coverage_deg < params.min_coverage_deg
              and not in_holes[w.facets].any()]
    grouped = _group_steps(surface, holes, params)
    grouped.sort(key=lambda group: int(min(w.facets.min() for w in group)))
    for group in grouped:
        cones = _cone_steps(mesh, smooth, group, claimed, params)
        for cone in cones:
            claimed[cone.facets] = True
        group.extend(cones)
    return HoleSearch([_hole(i + 1, group) for i, group in enumerate(grouped)], narrow)


# ------------------------------------------------------------------------------------- axes


@dataclass(frozen=True, eq=False)
class _Smooth:
    """Where the mesh is smooth: curved (F,) bool — facets across one of whose edges the surface turns
    by an angle a cylinder wall takes, and their neighbours (the other half of a wall's quad,
    coplanar with it); and the pairs (k, 2) of curved facets sharing an edge across which the surface
    turns by at most max_turn_deg."""

    curved: np.ndarray
    pairs: np.ndarray


def smooth_structure(mesh: Mesh, dihedral: np.ndarray, params: HoleParams) -> _Smooth:
    """The curved facets and smooth facet pairs of `mesh` (see _Smooth), from its (E,) dihedral
    angles (holeopt.features.dihedral_angles: NaN where an edge is not shared by two valid facets)."""
    f0, f1 = mesh.edge_faces[:, 0], mesh.edge_faces[:, 1]
    e = np.flatnonzero(np.isfinite(dihedral))
    turn = dihedral[e]
    bends = e[(turn >= params.min_turn_deg) & (turn <= params.max_turn_deg)]
    curved = np.zeros(len(mesh.faces), dtype=bool)
    curved[mesh.edge_faces[bends].reshape(-1)] = True
    near = e[curved[f0[e]] | curved[f1[e]]]
    curved[mesh.edge_faces[near].reshape(-1)] = True
    curved &= mesh.valid
    pairs = mesh.edge_faces[e[turn <= params.max_turn_deg]]
    return _Smooth(curved, pairs[curved[pairs[:, 0]] & curved[pairs[:, 1]]])


def candidate_axes(mesh: Mesh, dihedral: np.ndarray, params: HoleParams) -> np.ndarray:
    """(D, 3) unit axis directions to look for holes along: X, Y and Z (where most holes of printed
    parts run), then the peaks of the axis votes of neighbouring surface elements, fullest first,
    each at least AXIS_SEPARATION_DEG from those before it."""
    votes, weights, normals = axis_votes(mesh, dihedral, params)
    axes = list(np.eye(3))
    if len(votes) == 0:
        return np.array(axes)
    keys = _direction_keys(votes)
    uniq, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
    support = np.bincount(inverse, weights, len(uniq))
    pos, hit = _neighbour_direction_bins(uniq)  # (U, 9) each: the 3×3 neighbourhood of every bin
    pooled = np.where(hit, support[pos], 0.0).sum(axis=1)
    pooled_counts = np.where(hit, counts[pos], 0).sum(axis=1)
    peak = (pooled_counts >= params.min_votes) & (pooled >= np.where(hit, pooled[pos], 0.0).max(axis=1))
    cos_sep = np.cos(np.radians(AXIS_SEPARATION_DEG))
    by_bin = np.argsort(inverse, kind="stable")  # the votes of bin k: by_bin[first[k]:first[k + 1]]
    first = np.concatenate([[0], np.cumsum(counts)])
    for b in np.flatnonzero(peak)[np.lexsort((uniq[peak], -pooled[peak]))]:
        members = np.concatenate([by_bin[first[k]:first[k + 1]] for k in pos[b][hit[b]]])
        axis = _unit((votes[members] * weights[members, None]).sum(axis=0))
        # a wall's voters face all around its axis; a fillet's meridians vote for axes they contain
        if (all(abs(axis @ a) < cos_sep for a in axes)
                and _arc_of(normals[members], axis) >= VOTE_SPREAD * params.report_coverage_deg):
            axes.append(axis)
            if len(axes) >= MAX_AXES:
                break
    return np.array(axes)


#: candidate axes closer than this are one (the wall fit finds the exact axis near either)
AXIS_SEPARATION_DEG = 3.0
#: at most this many candidate axes per mesh (X, Y, Z and the fullest vote peaks; on the shared real
#: parts only the first peak ever held a hole)
MAX_AXES = 12


def axis_votes(mesh: Mesh, dihedral: np.ndarray, params: HoleParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """((M, 3) sign-normalised axis directions, (M,) weights, (M, 3) the voters' first normals):
    n1 × n2 of facets sharing an edge that runs along it, and of smooth vertices joined by an edge,
    where the normals turn by an angle a cylinder wall takes and enough to be well conditioned
    (weight: sine of the turn)."""
    f0, f1 = mesh.edge_faces[:, 0], mesh.edge_faces[:, 1]
    e = np.flatnonzero(np.isfinite(dihedral))  # edges shared by two valid facets
    vertex_normal, smooth = _vertex_normals(mesh, params)
    ends = mesh.edges[e]
    shared_edge = _unit_rows(mesh.vertices[ends[:, 1]] - mesh.vertices[ends[:, 0]])
    ends = ends[smooth[ends[:, 0]] & smooth[ends[:, 1]]]
    pairs = ((mesh.normals[f0[e]], mesh.normals[f1[e]], shared_edge), (vertex_normal[ends[:, 0]], vertex_normal[ends[:, 1]], None))
    axes, weights, voters = [], [], []
    for n1, n2, edge in pairs:
        axis = np.cross(n1, n2)
        sine = np.linalg.norm(axis, axis=1)
        ok = (sine >= np.sin(np.radians(VOTE_MIN_TURN_DEG))) & (sine <= np.sin(np.radians(params.max_turn_deg)))
        ok &= np.einsum("ij,ij->i", n1, n2) > 0
        if edge is not None:  # facets of a wall meet along its axis; banded facets meet on slants
            ok &= np.abs(np.einsum("ij,ij->i", edge, axis)) >= np.cos(np.radians(VOTE_EDGE_DEG)) * sine
        axes.append(_sign_normalise(axis[ok] / sine[ok, None]))
        weights.append(sine[ok])
        voters.append(n1[ok])
    return np.concatenate(axes), np.concatenate(weights), np.concatenate(voters)


#: facets vote only where the edge they share runs within this of their n1 × n2, degrees
VOTE_EDGE_DEG = 10.0
#: neighbouring normals turning by less than this give too uncertain an axis to vote (CAD vertex
#: jitter tilts facets by ~0.05°, which a 2° turn turns into ~1.5° of axis)
VOTE_MIN_TURN_DEG = 2.0
#: direction bin: tangent of the angle on a cube face (~1.1°)
DIRECTION_BIN = 0.02


def _vertex_normals(mesh: Mesh, params: HoleParams) -> tuple[np.ndarray, np.ndarray]:
    """((V, 3) area-weighted unit vertex normals, (V,) bool smooth): a vertex is smooth when every
    facet around it turns from its normal by at most vertex_smooth_deg (not on a rim, a chamfer's
    edge or a crease, where the vertex normal would not point at the axis)."""
    n_vertices = len(mesh.vertices)
    faces = mesh.faces[mesh.valid]
    weighted = mesh.normals[mesh.valid] * mesh.areas[mesh.valid, None]
    corners = faces.reshape(-1)
    sums = np.column_stack([np.bincount(corners, np.repeat(weighted[:, k], 3), n_vertices) for k in range(3)])
    length = np.linalg.norm(sums, axis=1)
    normal = np.divide(sums, length[:, None], out=np.zeros_like(sums), where=length[:, None] > 0)
    cosine = np.einsum("ij,ij->i", normal[corners], np.repeat(mesh.normals[mesh.valid], 3, axis=0))
    least = np.full(n_vertices, 1.0)
    np.minimum.at(least, corners, cosine)
    smooth = (length > 0) & (least >= np.cos(np.radians(params.vertex_smooth_deg)))
    return normal, smooth


def _direction_keys(axis: np.ndarray) -> np.ndarray:
    """(N,) int64 bin of each sign-normalised unit axis (N, 3): its cube face and position on it."""
    face = np.abs(axis).argmax(axis=1)
    rows = np.arange(len(axis))
    main = axis[rows, face]
    qa = np.round(axis[rows, (face + 1) % 3] / main / DIRECTION_BIN).astype(np.int64)
    qb = np.round(axis[rows, (face + 2) % 3] / main / DIRECTION_BIN).astype(np.int64)
    span = int(round(1.0 / DIRECTION_BIN)) + 2
    return (face * (2 * span + 1) + qa + span) * (2 * span + 1) + qb + span


def _neighbour_direction_bins(uniq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """((U, 9) indices into `uniq`, (U, 9) bool occupied) of each occupied direction bin's 3×3
    neighbourhood (itself included)."""
    span = int(round(1.0 / DIRECTION_BIN)) + 2
    width = 2 * span + 1
    offsets = np.array([da * width + db for da in (-1, 0, 1) for db in (-1, 0, 1)])
    candidates = uniq[:, None] + offsets[None, :]
    pos = np.searchsorted(uniq, candidates).clip(0, len(uniq) - 1)
    return pos, uniq[pos] == candidates


# ------------------------------------------------------------------------------- circles along an axis


def _walls_along(mesh: Mesh, axis: np.ndarray, smooth: _Smooth, claimed: np.ndarray, params: HoleParams) -> list[Wall]:
    """Walls of holes running along `axis` (3,): the curved facets perpendicular to it form smooth
    patches; those whose normals turn around it by a hole's arc hold circles; each circle is fitted
    and verified. Marks the wall facets in `claimed`."""
    upright = smooth.curved & ~claimed & (np.abs(mesh.normals @ axis) <= np.sin(np.radians(params.max_tilt_deg)))
    walls: list[Wall] = []
    for patch in _wide_patches(mesh, upright, smooth.pairs, axis, params):
        for _ in range(MAX_CIRCLES_PER_PATCH):
            circle = _circle_of_normals(mesh, patch, axis, params)
            if circle is None:
                break
            centre, radius, members = circle
            found = _verify(mesh, members, (axis, centre, radius), claimed, params)
            for wall in found:  # a narrow wall leaves its facets to the other axes (a short arc fits many circles)
                if wall.coverage_deg >= params.min_coverage_deg:
                    claimed[wall.facets] = True
            walls.extend(found)
            patch = patch[~np.isin(patch, members) & ~claimed[patch]]
            if _arc_of_normals(mesh, patch, axis) < VOTE_SPREAD * params.report_coverage_deg:
                break
    return walls


#: a patch with fewer facets holds no hole wall (an 8-sided prism hole has 16)
MIN_PATCH_FACETS = 8
#: a patch holds at most this many circles (a slot joining bores, a dog bone)
MAX_CIRCLES_PER_PATCH = 4
#: a patch (or a circle's facets) is fitted only when its normals turn around the axis by this
#: share of report_coverage_deg
VOTE_SPREAD = 0.8


def _wide_patches(mesh: Mesh, member: np.ndarray, pairs: np.ndarray, axis: np.ndarray, params: HoleParams) -> list[np.ndarray]:
    """The pieces of the facets `member` (F,) bool joined by the smooth facet pairs (k, 2) whose normals,
    seen along `axis`, turn around it by at least VOTE_SPREAD × report_coverage_deg; largest first."""
    joined = pairs[member[pairs[:, 0]] & member[pairs[:, 1]]]
    facets = np.flatnonzero(member)
    index = np.full(len(member), -1, dtype=np.int64)
    index[facets] = np.arange(len(facets))
    _, labels = connected_components(len(facets), index[joined[:, 0]], index[joined[:, 1]])
    u, v = _perpendicular(axis)
    normals = mesh.normals[facets]
    arcs = _arcs_by_label(np.arctan2(normals @ v, normals @ u), labels)
    order = np.argsort(labels, kind="stable")
    splits = np.flatnonzero(np.diff(labels[order])) + 1
    wide_label = np.flatnonzero(np.degrees(arcs) >= VOTE_SPREAD * params.report_coverage_deg)
    groups = np.split(order, splits)
    wide = [facets[groups[k]] for k in wide_label if len(groups[k]) >= MIN_PATCH_FACETS]
    return sorted(wide, key=lambda p: (-float(mesh.areas[p].sum()), int(p[0])))


def _arcs_by_label(angles: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """(L,) for each label 0..L−1 of (N,) `labels`, the arc its (N,) `angles` (radians) span on the
    circle: 2π less their largest gap (0 for a label with one angle)."""
    if len(labels) == 0:
        return np.zeros(0)
    count = int(labels.max()) + 1
    order = np.lexsort((angles, labels))
    a, lab = angles[order], labels[order]
    first = np.flatnonzero(np.concatenate([[True], lab[1:] != lab[:-1]]))
    last = np.concatenate([first[1:], [len(a)]]) - 1
    inner = np.diff(a)
    inner[last[:-1]] = 0.0  # no gap across two labels
    widest = np.maximum.reduceat(np.concatenate([inner, [0.0]]), first)
    wrap = a[first] + 2 * np.pi - a[last]
    arcs = np.zeros(count)
    arcs[lab[first]] = np.where(last > first, 2 * np.pi - np.maximum(widest, wrap), 0.0)
    return arcs


def _arc_of_normals(mesh: Mesh, facets: np.ndarray, axis: np.ndarray) -> float:
    """The arc around `axis` that the normals of `facets` span: 360° less their largest gap, degrees."""
    return _arc_of(mesh.normals[facets], axis)


def _arc_of(directions: np.ndarray, axis: np.ndarray) -> float:
    """The arc around `axis` that `directions` (N, 3) span, seen along it: 360° less their largest
    gap, degrees (0 for fewer than two)."""
    if len(directions) < 2:
        return 0.0
    u, v = _perpendicular(axis)
    angles = np.sort(np.arctan2(directions @ v, directions @ u))
    gaps = np.diff(np.concatenate([angles, angles[:1] + 2 * np.pi]))
    return float(np.degrees(2 * np.pi - gaps.max()))


def _circle_of_normals(mesh: Mesh, facets: np.ndarray, axis: np.ndarray, params: HoleParams):
    """The circle, seen along `axis`, whose centre the most of the normals of `facets` point at:
    (centre (3,), radius, member facets (k,)), or None.

    A hole wall's facet with chord midpoint q and normal m (seen along the axis) satisfies
    q + ρ·m = centre. Candidate centres come from pairs of facets whose normals are about 90° apart
    (where their lines meet); the one most facets agree with is refitted by least squares on them
    and trimmed, so slot walls, flats and crossing bores joined to the wall drop out.
    """
    u, v = _perpendicular(axis)
    middle = _chord_midpoints(mesh.vertices[mesh.faces[facets]], np.broadcast_to(axis, (len(facets), 3)), mesh.normals[facets])
    q = np.column_stack([middle @ u, middle @ v])
    m = np.column_stack([mesh.normals[facets] @ u, mesh.normals[facets] @ v])
    m /= np.maximum(np.linalg.norm(m, axis=1, keepdims=True), 1e-12)
    weight = np.sqrt(mesh.areas[facets])
    best = _best_centre(q, m, weight, params)
    if best is None:
        return None
    cx, cy, rho = best
    for fraction in CIRCLE_TRIM_FRACTIONS:
        miss = np.hypot(q[:, 0] + rho * m[:, 0] - cx, q[:, 1] + rho * m[:, 1] - cy)
        keep = np.flatnonzero(miss <= fraction * rho + params.absolute_tolerance)
        if len(keep) < 3:
            return None
        rows = np.zeros((2 * len(keep), 3))
        rows[0::2, 0], rows[1::2, 1] = 1.0, 1.0
        rows[0::2, 2], rows[1::2, 2] = -m[keep, 0], -m[keep, 1]
        w = np.repeat(weight[keep], 2)
        (cx, cy, rho), *_ = np.linalg.lstsq(rows * w[:, None], q[keep].reshape(-1) * w, rcond=None)
        if not rho > 0.5 * params.min_radius:
            return None  # the normals point away from the centre: a boss
    members = facets[keep]
    if _arc_of_normals(mesh, members, axis) < VOTE_SPREAD * params.report_coverage_deg:
        return None
    corners = mesh.vertices[np.unique(mesh.faces[members])]
    radius = float(np.median(np.hypot(corners @ u - cx, corners @ v - cy)))
    centre = cx * u + cy * v + axis * float(np.median(mesh.centroids[members] @ axis))
    return centre, radius, members


#: at most this many facet pairs propose centres in one patch, and this many facets judge them
CENTRE_CANDIDATES = 64
CENTRE_JUDGES = 1024


def _best_centre(q: np.ndarray, m: np.ndarray, weight: np.ndarray, params: HoleParams):
    """(cx, cy, ρ) of the centre the most facets (chord midpoints q (K, 2), unit normals m (K, 2),
    weights (K,)) point at from about ρ away, among those proposed by facet pairs 90° apart; None
    when no pair proposes a concave one."""
    angle = np.arctan2(m[:, 1], m[:, 0])
    order = np.argsort(angle, kind="stable")
    picks = order[np.unique(np.linspace(0, len(order) - 1, min(len(order), CENTRE_CANDIDATES)).astype(np.int64))]
    target = np.angle(np.exp(1j * (angle[picks] + np.pi / 2)))
    pos = np.searchsorted(angle[order], target) % len(order)
    partner = order[pos]
    i, j = picks, partner
    det = m[i, 0] * (-m[j, 1]) - m[i, 1] * (-m[j, 0])
    ok = np.abs(det) > 0.5  # normals at least 30° apart
    i, j, det = i[ok], j[ok], det[ok]
    if len(i) == 0:
        return None
    w = q[j] - q[i]
    t = (w[:, 0] * (-m[j, 1]) - w[:, 1] * (-m[j, 0])) / det
    s = (m[i, 0] * w[:, 1] - m[i, 1] * w[:, 0]) / det
    good = (t > 0) & (s > 0) & (np.abs(t - s) <= 0.2 * np.maximum(t, s))
    if not good.any():
        return None
    centre = q[i[good]] + t[good, None] * m[i[good]]  # (C, 2)
    rho = 0.5 * (t[good] + s[good])
    judges = np.unique(np.linspace(0, len(q) - 1, min(len(q), CENTRE_JUDGES)).astype(np.int64))
    qj, mj = q[judges], m[judges]
    rel = centre[:, None, :] - qj[None, :, :]  # (C, J, 2)
    along = np.einsum("ckj,kj->ck", rel, mj)
    off = np.abs(rel[..., 0] * mj[None, :, 1] - rel[..., 1] * mj[None, :, 0])
    agree = (off <= 0.03 * rho[:, None] + params.absolute_tolerance) & (np.abs(along - rho[:, None]) <= 0.1 * rho[:, None])
    score = agree @ weight[judges]
    b = int(np.argmax(score))
    agreeing = mj[agree[b]]
    if len(agreeing) < 3:
        return None
    angles = np.sort(np.arctan2(agreeing[:, 1], agreeing[:, 0]))
    gaps = np.diff(np.concatenate([angles, angles[:1] + 2 * np.pi]))
    if np.degrees(2 * np.pi - gaps.max()) < VOTE_SPREAD * params.report_coverage_deg:
        return None  # the best centre has the normals of an arc only behind it: a fillet, a slot end
    return float(centre[b, 0]), float(centre[b, 1]), float(rho[b])


#: trimming of the circle-of-normals fit: facets missing the centre by more than these fractions
#: of ρ are left out of the next fit
CIRCLE_TRIM_FRACTIONS = (0.1, 0.03)


def _chord_midpoints(corners: np.ndarray, axis: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """(M, 3) chord midpoints of facets (M, 3, 3) with `normal` (M, 3) seen along `axis` (M, 3): the
    middle of the two corners farthest apart along the chord direction axis × normal. Seen along the
    axis, a wall facet spans a chord of the circle between those corners (a banded or twisted facet's
    third corner lies between them), and the line from the chord's midpoint along the normal passes
    the centre (the triangle's centroid, a third of the way along the chord, does not)."""
    chord = _unit_rows(np.cross(axis, normal))
    along = np.einsum("ijk,ik->ij", corners, chord)
    rows = np.arange(len(corners))
    return 0.5 * (corners[rows, along.argmin(axis=1)] + corners[rows, along.argmax(axis=1)])


# ----------------------------------------------------------------------------------------- walls


def _verify(mesh: Mesh, seeds: np.ndarray, start, claimed: np.ndarray, params: HoleParams) -> list[Wall]:
    """The wall pieces on the cylinder suggested by `seeds` (facets) and `start` = (axis, point,
    radius): fit robustly to the seeds, collect the facets within a band around the fit, refit on
    the pieces that hold seeds, then collect the facets on it within the tolerance."""
    first = _straight_if_mostly(mesh, seeds, start[0], params)
    fit = _trimmed_fit(mesh.vertices[np.unique(mesh.faces[first])], start, params)
    if fit is None or _coverage_deg(mesh, first, fit[0], fit[1]) < VOTE_SPREAD * params.report_coverage_deg:
        return []  # the seeds on their own cylinder are an arc too short to grow into a wall worth reporting
    for band in ROUGH_BANDS:
        on = _wall_facets(mesh, *fit, params, band * fit[2] + _tolerance(fit[2], params)) & ~claimed
        seeded = [p for p in _pieces(mesh, np.flatnonzero(on)) if np.isin(p, seeds).any()]
        if not seeded:
            return []
        wall = _straight_if_mostly(mesh, np.concatenate(seeded), fit[0], params)
        fit = _trimmed_fit(mesh.vertices[np.unique(mesh.faces[wall])], fit, params)
        if fit is None:
            return []
    axis, origin, radius = fit
    on = np.flatnonzero(_wall_facets(mesh, *fit, params, _tolerance(radius, params)) & ~claimed)
    walls = []
    for piece in _pieces(mesh, _straight_if_mostly(mesh, on, axis, params)):
        if len(piece) < 2:
            continue
        coverage = _coverage_deg(mesh, piece, axis, origin)
        if coverage < MIN_PIECE_DEG and not np.isin(piece, seeds).any():
            continue  # a few facets elsewhere on the cylinder: no part of a wall worth a name
        lo, hi = _axial_span(mesh, piece, axis, origin)
        walls.append(Wall(axis, origin, radius, (lo, hi), coverage, piece))
    return walls


#: pieces of a cylinder away from the seeds are kept when they surround at least this much of it
MIN_PIECE_DEG = 60.0


def _straight_if_mostly(mesh: Mesh, facets: np.ndarray, axis: np.ndarray, params: HoleParams) -> np.ndarray:
    """`facets` of a wall, less the tilted ones when the straight ones (parallel to the axis) alone
    go around it as far: the tilted ones are then the first rows of a fillet or chamfer within the
    band. Banded and twisted walls, whose tilted facets close the gaps, keep them all."""
    straight = np.abs(mesh.normals[facets] @ axis) <= np.sin(np.radians(STRAIGHT_DEG))
    if straight.all() or straight.sum() < 3:
        return facets
    origin = mesh.centroids[facets].mean(axis=0)  # near enough the axis to tell the arcs apart
    start, length = _facet_arcs(mesh, facets, axis, origin)
    both = np.concatenate([np.zeros(len(facets), dtype=np.int64), np.ones(int(straight.sum()), dtype=np.int64)])
    every, alone = _union_lengths(np.concatenate([start, start[straight]]), np.concatenate([length, length[straight]]), both, 2)
    if np.degrees(alone) < np.degrees(every) - STRAIGHT_GAP_DEG:
        return facets  # the tilted facets close gaps: they are wall (banded, twisted)
    return facets[straight]


#: wall facets tilted by at most this are straight (CAD vertex jitter tilts short facets by ~1°)
STRAIGHT_DEG = 1.5
#: the straight facets alone are the wall when they leave at most this much more arc open, degrees
STRAIGHT_GAP_DEG = 2.0
#: half-widths of the bands (fractions of the radius) in which a rough start collects its wall
ROUGH_BANDS = (0.03,)
#: robust fitting: drop vertices farther from the fit than these fractions of the radius, then than
#: twice and once the tolerance
FIT_TRIM_FRACTIONS = (0.1, 0.03)


def _tolerance(radius: float, params: HoleParams) -> float:
    """The radial distance a wall vertex may have from its circle, mm."""
    return params.radius_tolerance * radius + params.absolute_tolerance


def _trimmed_fit(points: np.ndarray, start, params: HoleParams):
    """Cylinder fitted to `points` (N, 3) from `start`, refitted without the points far from it (a
    chamfer's or fillet's ring beside a wall) while the rest hold at least half; None if it fails."""
    fit = _fit_cylinder(points, *start)
    if fit is None:
        return None
    keep = points
    for fraction in (*FIT_TRIM_FRACTIONS, None, None):
        axis, origin, radius = fit
        limit = fraction * radius if fraction is not None else 2 * _tolerance(radius, params)
        residual = np.abs(_distance_to_line(keep, origin[None, :], axis[None, :]) - radius)
        inside = residual <= max(limit, _tolerance(radius, params))
        if inside.all():
            continue
        if inside.sum() < max(5, 0.5 * len(points)):
            return fit if residual.max() <= 2 * _tolerance(radius, params) else None
        keep = keep[inside]
        fit = _fit_cylinder(keep, *fit)
        if fit is None:
            return None
    return fit


def _wall_facets(mesh: Mesh, axis, origin, radius: float, params: HoleParams, tolerance: float) -> np.ndarray:
    """(F,) bool: facets whose corners lie within `tolerance` (mm) of the cylinder, whose normal is
    perpendicular to the axis within max_tilt_deg and faces it within facing_deg."""
    rel = mesh.vertices - origin
    axial = rel @ axis
    radial = rel - axial[:, None] * axis
    distance = np.linalg.norm(radial, axis=1)
    on_vertex = np.abs(distance - radius) <= tolerance
    on = on_vertex[mesh.faces].all(axis=1) & mesh.valid
    idx = np.flatnonzero(on)
    n = mesh.normals[idx]
    along = n @ axis
    across = n - along[:, None] * axis
    towards = -radial[mesh.faces[idx]].mean(axis=1)
    facing = np.einsum("ij,ij->i", across, towards)
    scale = np.linalg.norm(across, axis=1) * np.linalg.norm(towards, axis=1)
    good = (np.abs(along) <= np.sin(np.radians(params.max_tilt_deg))) & (facing >= np.cos(np.radians(params.facing_deg)) * scale)
    on[idx[~good]] = False
    return on


def _pieces(mesh: Mesh, facets: np.ndarray) -> list[np.ndarray]:
    """Connected pieces of the facet set `facets` (k,), joined through shared vertices (robust to
    T-junctions and unwelded seams); each piece sorted, pieces in order of their lowest facet."""
    if len(facets) == 0:
        return []
    corners = mesh.faces[facets]
    verts, inverse = np.unique(corners.reshape(-1), return_inverse=True)
    k = len(facets)
    _, labels = connected_components(k + len(verts), np.repeat(np.arange(k), 3), k + inverse.reshape(-1))
    labels = labels[:k]
    order = np.argsort(labels, kind="stable")
    splits = np.flatnonzero(np.diff(labels[order])) + 1
    return [np.sort(facets[g]) for g in np.split(order, splits)]


def _fit_cylinder(points: np.ndarray, axis, origin, radius: float, iterations: int = 8):
    """Least-squares cylinder (axis (3,), origin (3,), radius) through points (N, 3), from a start;
    None when the fit does not hold (too few points, diverged)."""
    if len(points) < 5:
        return None
    if len(points) > FIT_POINTS:  # evenly spread, deterministic: plenty for five parameters
        points = points[np.linspace(0, len(points) - 1, FIT_POINTS).astype(np.int64)]
    axis = _unit(axis)
    origin = np.asarray(origin, dtype=np.float64)
    radius = float(radius)
    for _ in range(iterations):
        u, v = _perpendicular(axis)
        rel = points - origin
        z = rel @ axis
        origin = origin + axis * z.mean()
        z = z - z.mean()
        x, y = (points - origin) @ u, (points - origin) @ v
        d = np.hypot(x, y)
        if np.any(d == 0):
            return None
        ru, rv = x / d, y / d
        jac = np.column_stack([-ru, -rv, -ru * z, -rv * z, -np.ones_like(d)])
        try:  # normal equations: five unknowns, well scaled (z is centred)
            step = np.linalg.solve(jac.T @ jac + 1e-12 * np.eye(5), -(jac.T @ (d - radius)))
        except np.linalg.LinAlgError:
            step, *_ = np.linalg.lstsq(jac, -(d - radius), rcond=1e-9)
        origin = origin + step[0] * u + step[1] * v
        axis = _unit(axis + step[2] * u + step[3] * v)
        radius += step[4]
        if not np.isfinite(radius) or radius <= 0:
            return None
        if np.abs(step).max() < 1e-10 * (1.0 + radius):
            break
    return _sign_normalise(axis[None, :])[0], origin, float(radius)


#: a cylinder is fitted to at most this many of a wall's vertices
FIT_POINTS = 800


def _axial_span(mesh: Mesh, facets: np.ndarray, axis, origin) -> tuple[float, float]:
    axial = (mesh.vertices[np.unique(mesh.faces[facets])] - origin) @ axis
    return float(axial.min()), float(axial.max())


def _coverage_deg(mesh: Mesh, facets: np.ndarray, axis, origin) -> float:
    """Arc of the axis that the wall of `facets` surrounds, degrees, as a cross-section sees it: at
    heights between the facets' ends (at most COVERAGE_LEVELS), the union of the angular intervals
    of the facets that reach that height; the widest of them (a bore cut open over part of its
    length is closed where it is whole)."""
    start, length = _facet_arcs(mesh, facets, axis, origin)
    axial = (mesh.vertices[mesh.faces[facets]] - origin) @ axis
    low, high = axial.min(axis=1), axial.max(axis=1)
    # the union changes only where a facet starts or ends: look between every two such heights (a
    # ring of vertices a float32 rounding apart is one height)
    ends = np.unique(np.round(np.concatenate([low, high]) / LEVEL_SNAP_MM)) * LEVEL_SNAP_MM
    levels = 0.5 * (ends[1:] + ends[:-1]) if len(ends) > 1 else ends
    if len(levels) > COVERAGE_LEVELS:
        levels = levels[np.linspace(0, len(levels) - 1, COVERAGE_LEVELS).astype(np.int64)]
    reach = (low[None, :] <= levels[:, None] + LEVEL_SNAP_MM) & (high[None, :] >= levels[:, None] - LEVEL_SNAP_MM)
    level, facet = np.nonzero(reach)
    if len(facet) == 0:
        return 0.0
    return float(np.degrees(_union_lengths(start[facet], length[facet], level, len(levels)).max()))


#: at most this many heights at which a wall's coverage is measured (between facet ends), and the
#: distance within which facet ends are one height, mm
COVERAGE_LEVELS = 40
LEVEL_SNAP_MM = 1e-3


def _facet_arcs(mesh: Mesh, facets: np.ndarray, axis, origin) -> tuple[np.ndarray, np.ndarray]:
    """((k,) start angles in [0, 2π), (k,) lengths) of the arcs about the axis through `origin` (3,)
    along `axis` (3,) that the corners of each of `facets` (k,) span, radians."""
    u, v = _perpendicular(axis)
    corners = mesh.vertices[mesh.faces[facets]] - origin  # (k, 3, 3)
    cu, cv = corners @ u, corners @ v
    angle = np.arctan2(cv, cu)  # (k, 3)
    middle = np.arctan2(cv.mean(axis=1), cu.mean(axis=1))
    rel = np.mod(angle - middle[:, None] + np.pi, 2 * np.pi) - np.pi
    return np.mod(middle + rel.min(axis=1), 2 * np.pi), rel.max(axis=1) - rel.min(axis=1)


def _union_lengths(start: np.ndarray, length: np.ndarray, group: np.ndarray, groups: int) -> np.ndarray:
    """(groups,) for each group, the total length of the union of its arcs [start, start + length]
    on a circle of 2π, radians; arcs (N,) with (N,) group labels in 0..groups−1, in one sweep (each
    group laid 4π after the one before, so their arcs never meet)."""
    shift = 4 * np.pi * group
    start = np.concatenate([start + shift, start - 2 * np.pi + shift])  # arcs crossing 0 also seen from below
    length = np.concatenate([length, length])
    group = np.concatenate([group, group])
    order = np.argsort(start, kind="stable")
    start, end, group = start[order], start[order] + length[order], group[order]
    reach = np.maximum.accumulate(end)
    new = np.concatenate([[True], start[1:] > reach[:-1]])
    first = np.flatnonzero(new)
    base = 4 * np.pi * group[first]
    lo = np.clip(start[first] - base, 0.0, 2 * np.pi)
    hi = np.clip(np.maximum.reduceat(end, first) - base, 0.0, 2 * np.pi)
    return np.bincount(group[first], np.clip(hi - lo, 0.0, None), groups)


# --------------------------------------------------------------------------- pieces, steps, holes


def _coaxial(a: Wall, b: Wall, params: HoleParams, same_radius: bool) -> bool:
    if abs(a.axis @ b.axis) < np.cos(np.radians(1.0)):
        return False
    small = min(a.radius, b.radius)
    tolerance = params.radius_tolerance * small + params.absolute_tolerance
    offset = b.origin - a.origin
    if np.linalg.norm(offset - (offset @ a.axis) * a.axis) > max(4 * tolerance, 0.01 * small):
        return False
    equal = abs(a.radius - b.radius) <= 2 * tolerance
    return equal if same_radius else not equal


def _gap(a: Wall, b: Wall) -> tuple[float, float]:
    """(start, end) along a's axis of the gap between a and b (end < start when they overlap)."""
    shift = float((b.origin - a.origin) @ a.axis)
    sign = 1.0 if b.axis @ a.axis > 0 else -1.0
    blo, bhi = sorted((shift + sign * b.span[0], shift + sign * b.span[1]))
    if blo >= a.span[1]:
        return a.span[1], blo
    if a.span[0] >= bhi:
        return bhi, a.span[0]
    return 0.0, -1.0


class _Surface:
    """The mesh's valid facets with their bounding boxes, for segment tests along hole axes."""

    def __init__(self, mesh: Mesh):
        self.triangles = mesh.triangles[mesh.valid]  # (k, 3, 3)
        self.lo, self.hi = self.triangles.min(axis=1), self.triangles.max(axis=1)

    def open_between(self, wall: Wall, gap: tuple[float, float]) -> bool:
        """Does the wall's axis run through open space (no surface) over the gap (start, end) along it?"""
        lo, hi = gap
        if hi <= lo:
            return True
        p, q = wall.origin + wall.axis * lo, wall.origin + wall.axis * hi
        return not self.hits(p, q) and not self.inside(0.5 * (p + q))

    def inside(self, point: np.ndarray) -> bool:
        """Is `point` (3,) inside the solid? (The parity of a ray's crossings, on a skew direction.)"""
        far = point + SKEW_RAY * 2.0 * float(np.linalg.norm(self.hi.max(axis=0) - self.lo.min(axis=0)) + 1.0)
        return self.crossings(point, far) % 2 == 1

    def hits(self, p: np.ndarray, q: np.ndarray) -> bool:
        """Does the segment p–q (3,) cross a facet inside its ends?"""
        return self.crossings(p, q) > 0

    def crossings(self, p: np.ndarray, q: np.ndarray) -> int:
        """How many facets the segment p–q (3,) crosses inside its ends (Möller–Trumbore on the facets
        whose box it meets)."""
        near = np.flatnonzero(np.all(self.lo <= np.maximum(p, q), axis=1) & np.all(self.hi >= np.minimum(p, q), axis=1))
        tri = self.triangles[near]
        d = q - p
        e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
        h = np.cross(d, e2)
        det = np.einsum("ij,ij->i", e1, h)
        ok = np.abs(det) > 1e-18
        inv = np.divide(1.0, det, out=np.zeros_like(det), where=ok)
        s = p - tri[:, 0]
        bu = np.einsum("ij,ij->i", s, h) * inv
        qv = np.cross(s, e1)
        bv = (qv @ d) * inv
        t = np.einsum("ij,ij->i", qv, e2) * inv
        return int(np.count_nonzero(ok & (bu >= 0) & (bv >= 0) & (bu + bv <= 1) & (t > 1e-9) & (t < 1 - 1e-9)))


#: the direction of the rays that tell inside from outside: skew to every axis and facet edge of
#: printed parts, so a ray meets no edge or vertex but by chance
SKEW_RAY = np.array([0.5773502691896258, 0.5773502691896258, 0.5773502691896258]) + np.array([1e-3, -2e-3, 3e-4])


def _coaxial_groups(walls: list[Wall], params: HoleParams, same_radius: bool, joins) -> list[list[int]]:
    """Indices of `walls` in groups linked by coaxial pairs (of the same radius, or of other radii)
    for which joins(a, b, gap) holds (gap: `_gap(a, b)`)."""
    pairs = [(i, j) for i, a in enumerate(walls) for j in range(i + 1, len(walls))
             if _coaxial(a, walls[j], params, same_radius) and joins(a, walls[j], _gap(a, walls[j]))]
    return _union_find_groups(len(walls), pairs)


def _union_find_groups(n: int, pairs: list[tuple[int, int]]) -> list[list[int]]:
    a = np.array([p[0] for p in pairs], dtype=np.int64)
    b = np.array([p[1] for p in pairs], dtype=np.int64)
    _, labels = connected_components(n, a, b)
    groups: dict[int, list[int]] = {}
    for i, label in enumerate(labels):
        groups.setdefault(int(label), []).append(i)
    return list(groups.values())


def _merge_pieces(mesh: Mesh, surface: _Surface, walls: list[Wall], params: HoleParams) -> list[Wall]:
    """Pieces of one cylinder become one wall where their spans overlap or the axis runs through open
    space between them (a bore split by a slot, a groove or a cross bore)."""
    def joins(a: Wall, b: Wall, gap: tuple[float, float]) -> bool:
        if gap[1] <= gap[0]:  # side by side: a wall cut lengthwise
            return True
        # one after the other along the axis, open space between
        return min(a.coverage_deg, b.coverage_deg) >= params.report_coverage_deg and surface.open_between(a, gap)

    merged = []
    for group in _coaxial_groups(walls, params, True, joins):
        if len(group) == 1:
            merged.append(walls[group[0]])
            continue
        members = [walls[k] for k in group]
        base = max(members, key=lambda w: len(w.facets))
        facets = np.unique(np.concatenate([w.facets for w in members]))
        axis, origin, radius = _fit_cylinder(mesh.vertices[np.unique(mesh.faces[facets])], base.axis, base.origin,
                                             base.radius) or (base.axis, base.origin, base.radius)
        span = _axial_span(mesh, facets, axis, origin)
        merged.append(Wall(axis, origin, radius, span, _coverage_deg(mesh, facets, axis, origin), facets))
    return merged


def _group_steps(surface: _Surface, walls: list[Wall], params: HoleParams) -> list[list[Wall]]:
    """Coaxial walls of other radii joined through open space along the axis, within
    max(step_gap, the smaller radius): the steps of one hole. Each group lists its principal
    (deepest) wall first, then the others along the axis."""
    def joins(a: Wall, b: Wall, gap: tuple[float, float]) -> bool:
        return gap[1] - gap[0] <= max(params.step_gap, min(a.radius, b.radius)) and surface.open_between(a, gap)

    groups = []
    for group in _coaxial_groups(walls, params, False, joins):
        members = [walls[k] for k in group]
        principal = max(members, key=lambda w: (round(w.depth, 6), -w.radius))
        others = sorted((w for w in members if w is not principal), key=lambda w: float((w.center - principal.origin) @ principal.axis))
        groups.append([principal, *others])
    return groups


def _cone_steps(mesh: Mesh, smooth: _Smooth, group: list[Wall], claimed: np.ndarray, params: HoleParams) -> list[Wall]:
    """Countersinks and chamfer rings at the ends of a hole's walls: smoothly joined facets touching a
    wall's end ring, facing the axis at a slant (CONE_TILT_DEG), whose vertices' distance from the
    axis grows linearly along it (a cone, within the tolerance) and surround it by a hole's arc.
    Each is a Wall whose radius is the cone's wide end and `half_angle_deg` its half angle."""
    principal = group[0]
    axis, origin = principal.axis, principal.origin
    rel = mesh.vertices - origin
    along = rel @ axis
    rho = np.linalg.norm(rel - along[:, None] * axis, axis=1)
    # a countersink is no wider than CONE_REACH × its hole, and ends within that of the hole's walls
    reach = CONE_REACH * max(w.radius for w in group)
    lo = min(float((w.origin - origin) @ axis) + w.span[0] for w in group) - reach
    hi = max(float((w.origin - origin) @ axis) + w.span[1] for w in group) + reach
    near = (rho <= reach)[mesh.faces].all(axis=1) & ((along >= lo) & (along <= hi))[mesh.faces].all(axis=1)
    near &= mesh.valid & ~claimed
    idx = np.flatnonzero(near)
    n_along = mesh.normals[idx] @ axis
    centre = rel[mesh.faces[idx]].mean(axis=1)
    towards = -np.einsum("ij,ij->i", mesh.normals[idx], centre - (centre @ axis)[:, None] * axis)
    lo_tilt, hi_tilt = (np.sin(np.radians(d)) for d in CONE_TILT_DEG)
    slanted = np.zeros(len(mesh.faces), dtype=bool)
    slanted[idx[(np.abs(n_along) >= lo_tilt) & (np.abs(n_along) <= hi_tilt) & (towards > 0)]] = True
    if not slanted.any():
        return []
    rings = []
    for wall in group:
        verts = np.unique(mesh.faces[wall.facets])
        height = along[verts] - float((wall.origin - origin) @ axis)
        near_end = np.minimum(np.abs(height - wall.span[0]), np.abs(height - wall.span[1])) <= _tolerance(wall.radius, params) + 1e-6
        rings.append(verts[near_end])
    ring = np.concatenate(rings)
    cones = []
    for patch in _wide_patches(mesh, slanted, smooth.pairs, axis, params):
        if np.isin(mesh.faces[patch], ring).any():
            cone = _fit_cone(mesh, patch, axis, origin, along, rho, params)
            if cone is not None:
                cones.append(cone)
    return cones


#: a countersink's or chamfer's facets slant from the axis by this much, degrees
CONE_TILT_DEG = (10.0, 80.0)
#: a countersink or chamfer lies within this many radii of its hole's axis
CONE_REACH = 3.0


def _fit_cone(mesh: Mesh, facets: np.ndarray, axis, origin, along, rho, params: HoleParams) -> Wall | None:
    """The cone step (a Wall) through the vertices of `facets`: ρ = a + b·z by least squares, every
    vertex within the tolerance of it and the facets surrounding the axis by min_coverage_deg;
    None otherwise."""
    verts = np.unique(mesh.faces[facets])
    z, r = along[verts], rho[verts]
    if np.ptp(z) <= 1e-6:
        return None
    design = np.column_stack([np.ones_like(z), z])
    (a, b), *_ = np.linalg.lstsq(design, r, rcond=None)
    if np.abs(r - (a + b * z)).max() > _tolerance(float(r.max()), params):
        return None
    coverage = _coverage_deg(mesh, facets, axis, origin)
    if coverage < params.min_coverage_deg:
        return None
    lo, hi = float(z.min()), float(z.max())
    return Wall(axis, origin, float(r.max()), (lo, hi), coverage, np.sort(facets), float(np.degrees(np.arctan(abs(b)))))


def _hole(number: int, group: list[Wall]) -> Hole:
    principal, *others = group
    steps = tuple(HoleStep(principal.axis, w.diameter, w.depth, w.center, w.coverage_deg, w.facets, w.half_angle_deg)
                  for w in others)
    facets = np.unique(np.concatenate([w.facets for w in group]))
    return Hole(number, None, principal.axis, principal.center, principal.diameter, principal.depth, facets,
                principal.coverage_deg, steps)


# ----------------------------------------------------------------------------------------- geometry


def _distance_to_line(points: np.ndarray, point: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """(N,) distances of points (N, 3) from the lines through point (N, 3) along axis (N, 3)."""
    rel = points - point
    return np.linalg.norm(rel - np.einsum("ij,ij->i", rel, axis)[:, None] * axis, axis=1)


def _unit_rows(v: np.ndarray) -> np.ndarray:
    """Rows of (N, 3) `v` scaled to unit length (zero rows stay zero)."""
    length = np.linalg.norm(v, axis=1, keepdims=True)
    return np.divide(v, length, out=np.zeros_like(v), where=length > 0)


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def _perpendicular(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (u, v) completing `axis` to a right-handed orthonormal frame."""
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
