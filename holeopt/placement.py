"""Printable orientations: the ways a part can rest on the bed, what each costs to print, and the
choice between them and the holes' gain.

The paper's optimum (holeopt.orientation) minimises the weighted volumetric error (WVE) over every
direction. A user prints a part resting on one of its faces, though, and judges an orientation by
more than its holes: how tall it stands, how much of it touches the bed, how much hangs over air.
This module:

1. lists the resting faces: the part turned so one of its large flat faces (or an axis-aligned
   side) lies on the bed, kept when that face is a real contact — at least MIN_CONTACT_MM2 of
   facets on the bed — and the part's centre of mass lies over the contact's convex hull (it stands
   by itself, as on a face of its convex hull);
2. measures each: WVE, height, flat bed contact, overhang (downward facets steeper than the
   support angle, seen from above);
3. chooses (`choose_placement`): the as-shipped orientation is the reference and wins unless a
   printable candidate lowers the WVE by at least `min_gain` without standing taller than
   `max_height_ratio` × the reference, with at least `min_contact_ratio` of its bed contact and at
   most `max_overhang_ratio` × its overhang + `overhang_slack_mm2`. Candidates whose WVE is within
   `tie` of each other are equal: among equals the as-shipped one wins, then the least overhang,
   then the lowest (the fewest layers, the paper's build-time tie-break; the slicing command
   compares real build times among the equals). A part without counted holes stays as shipped.
   When the as-shipped orientation does not rest stably, the reference is the printable candidate
   with the most bed contact.

Units: mm, mm², mm³, degrees. Frames: part coordinates (the STL's); a rotation R turns the part as
v ↦ R·v, and the build direction is u = Rᵀ·e_z (as in holeopt.orientation).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from holeopt.mesh import Mesh
from holeopt.orientation import angles_for_direction, rotation_for_direction, wve
from holeopt.requirements import format_point

#: facets within this of the lowest point, facing down within CONTACT_DEG, touch the bed, mm
CONTACT_GAP_MM = 0.05
CONTACT_DEG = 1.0
#: a resting face needs at least this much flat contact with the bed, mm²
MIN_CONTACT_MM2 = 4.0
#: the centre of mass must lie this far inside the contact's convex hull, mm
STABILITY_MARGIN_MM = 0.2
#: flat patches of at least this share of the largest one propose resting faces
FACE_AREA_SHARE = 0.02
#: at most this many resting faces are measured (largest flat patches first, after the six sides)
MAX_FACES = 24
#: normals of flat patches closer than this propose one face, degrees
SAME_FACE_DEG = 0.5


@dataclass(frozen=True)
class PlacementParams:
    """When a part leaves its as-shipped orientation (module docstring); ratios are to the reference."""

    min_gain: float = 0.10
    tie: float = 0.01
    max_height_ratio: float = 1.3
    min_contact_ratio: float = 0.5
    max_overhang_ratio: float = 1.2
    overhang_slack_mm2: float = 20.0
    support_angle: float = 45.0  # steepest unsupported overhang, degrees from vertical (Cura's support_angle)
    bed: tuple[float, float, float] | None = None  # printable X, Y, Z, mm; None: any size fits


@dataclass(frozen=True, eq=False)
class Placement:
    """One way to put the part on the bed.

    Attributes:
        label: what it is, in the user's words ("as shipped", "+X side down", "face 3 down").
        rotation: (3, 3), v ↦ R·v. build_direction: (3,) u = Rᵀ·e_z, part coordinates.
        theta_x, theta_y: the paper's angles of `rotation` (Ry(θy)·Rx(θx)), degrees.
        wve: mm³. height: mm. contact_mm2: flat area on the bed. overhang_mm2: area needing support,
        seen from above. stable: rests by itself on real contact. fits: fits the bed (PlacementParams.bed),
        turned about Z as needed.
    """

    label: str
    rotation: np.ndarray
    build_direction: np.ndarray
    theta_x: float
    theta_y: float
    wve: float
    height: float
    contact_mm2: float
    overhang_mm2: float
    stable: bool
    fits: bool = True

    @property
    def as_shipped(self) -> bool:
        return self.label == AS_SHIPPED


AS_SHIPPED = "as shipped"


@dataclass(frozen=True, eq=False)
class PlacementChoice:
    """The chosen placement, the reference it was judged against, every candidate, and why.

    blocked: per candidate (same order), None when it was acceptable, else what stopped it.
    equals: the acceptable placements as good as the chosen one for the holes (within `tie`), the
        chosen first, mirror twins (measuring alike) once: where there are several, the slicer
        compares their real build times. Just the chosen one when it is the reference (as shipped
        wins among equals).
    """

    chosen: Placement
    reference: Placement
    candidates: tuple[Placement, ...]
    blocked: tuple[str | None, ...]
    reason: str
    equals: tuple[Placement, ...] = ()


def resting_placements(mesh: Mesh, coefficients: np.ndarray, layer_thickness: float, objective: str,
                       params: PlacementParams = PlacementParams()) -> list[Placement]:
    """The as-shipped placement, then every resting face (module docstring), measured.

    coefficients: (F,) facet weights of the WVE (holeopt.orientation.facet_coefficients).
    """
    directions = [np.array([0.0, 0.0, 1.0])]
    labels = [AS_SHIPPED]
    for u, label in _face_directions(mesh):
        if all(float(u @ d) < np.cos(np.radians(SAME_FACE_DEG)) for d in directions):
            directions.append(u)
            labels.append(label)
    directions = np.array(directions)
    values = wve(mesh.normals, mesh.areas, coefficients, directions, layer_thickness, objective)
    centre = mass_centre(mesh)
    out = []
    for u, label, value in zip(directions, labels, values):
        rotation = np.eye(3) if label == AS_SHIPPED else _axis_snapped(rotation_for_direction(u))
        measured = measure(mesh, rotation, centre, params)
        a = angles_for_direction(rotation.T @ np.array([0.0, 0.0, 1.0]))
        theta_y = a.theta_y + (180.0 if a.flipped else 0.0)
        out.append(Placement(label, rotation, rotation.T @ np.array([0.0, 0.0, 1.0]), a.theta_x, theta_y,
                             float(value), *measured, fits_bed(mesh, rotation, params.bed)))
    return out


def _face_directions(mesh: Mesh) -> list[tuple[np.ndarray, str]]:
    """Build directions that put a flat side on the bed: the six axis sides, then the outward
    normals of the largest flat patches (reversed: that face down), largest first."""
    sides = [(np.array(v, dtype=np.float64), name) for v, name in (
        ((0, 0, -1), "upside down (top face down)"), ((1, 0, 0), "−X side down"), ((-1, 0, 0), "+X side down"),
        ((0, 1, 0), "−Y side down"), ((0, -1, 0), "+Y side down"))]
    normals, areas = flat_patches(mesh)
    if len(areas) == 0:
        return sides
    keep = np.flatnonzero(areas >= FACE_AREA_SHARE * areas.max())[:MAX_FACES]
    faces = [(-normals[k], f"the {areas[k]:.0f} mm² face facing {format_point(normals[k])} down") for k in keep]
    return sides + faces


def flat_patches(mesh: Mesh, coplanar_deg: float = 0.25) -> tuple[np.ndarray, np.ndarray]:
    """((P, 3) unit area-weighted normals, (P,) areas mm²) of the mesh's flat patches — facets joined
    across edges flatter than coplanar_deg — largest first (ties by normal, deterministic)."""
    from holeopt.features import dihedral_angles
    from holeopt.graph import connected_components

    dihedral = dihedral_angles(mesh)
    join = np.isfinite(dihedral) & (dihedral < coplanar_deg)
    _, labels = connected_components(len(mesh.faces), mesh.edge_faces[join, 0], mesh.edge_faces[join, 1])
    weighted = mesh.normals * mesh.areas[:, None]
    count = labels.max() + 1
    sums = np.column_stack([np.bincount(labels, weighted[:, k], count) for k in range(3)])
    areas = np.bincount(labels, mesh.areas, count)
    length = np.linalg.norm(sums, axis=1)
    ok = length > 0
    normals = sums[ok] / length[ok, None]
    areas = areas[ok]
    order = np.lexsort((normals[:, 2], normals[:, 1], normals[:, 0], -np.round(areas, 6)))
    return normals[order], areas[order]


def _axis_snapped(rotation: np.ndarray) -> np.ndarray:
    """`rotation` with entries within 1e-12 of 0 or ±1 made exact (quarter turns stay exact)."""
    r = np.where(np.abs(rotation) < 1e-12, 0.0, rotation)
    return np.where(np.abs(np.abs(r) - 1.0) < 1e-12, np.sign(r), r) + 0.0


def mass_centre(mesh: Mesh) -> np.ndarray:
    """(3,) centre of mass of the closed mesh as a solid of uniform density, mm (the area centroid of
    the surface where the volume is ~0)."""
    t = mesh.triangles
    six_v = np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2]))
    total = six_v.sum()
    if abs(total) < 1e-12 * max(1.0, mesh.diagonal) ** 3:
        return (mesh.centroids * mesh.areas[:, None]).sum(axis=0) / max(mesh.areas.sum(), 1e-300)
    return (six_v[:, None] * t.sum(axis=1)).sum(axis=0) / (4.0 * total)


def measure(mesh: Mesh, rotation: np.ndarray, centre: np.ndarray, params: PlacementParams) -> tuple[float, float, float, bool]:
    """(height mm, flat bed contact mm², overhang mm² seen from above, stable) of `mesh` turned by
    `rotation` (3, 3) and resting on its lowest point; `centre` (3,) is its centre of mass."""
    z = mesh.vertices @ rotation[2]
    low, height = float(z.min()), float(z.max() - z.min())
    nz = mesh.normals @ rotation[2]
    corner_z = z[mesh.faces]
    on_bed = (nz <= -np.cos(np.radians(CONTACT_DEG))) & (corner_z.max(axis=1) <= low + CONTACT_GAP_MM) & mesh.valid
    contact = float(mesh.areas[on_bed].sum())
    steep = -nz > np.sin(np.radians(params.support_angle))
    hanging = steep & ~on_bed & (corner_z.min(axis=1) > low + CONTACT_GAP_MM)
    overhang = float((mesh.areas[hanging] * -nz[hanging]).sum())
    stable = contact >= MIN_CONTACT_MM2 and _over_contact(mesh, rotation, on_bed, centre)
    return height, contact, overhang, bool(stable)


def fits_bed(mesh: Mesh, rotation: np.ndarray, bed: tuple[float, float, float] | None) -> bool:
    """Does `mesh` turned by `rotation` (3, 3) fit a bed of `bed` = (X, Y, Z) mm, as placed or turned
    a quarter about Z? (None: any size fits.)"""
    if bed is None:
        return True
    size = np.ptp(mesh.vertices @ rotation.T, axis=0)
    x, y, z = (float(v) for v in bed)
    return bool(size[2] <= z and ((size[0] <= x and size[1] <= y) or (size[0] <= y and size[1] <= x)))


def _over_contact(mesh: Mesh, rotation: np.ndarray, on_bed: np.ndarray, centre: np.ndarray) -> bool:
    """Does the centre of mass, seen from above, lie inside the convex hull of the bed contact (less
    STABILITY_MARGIN_MM)?"""
    import shapely

    corners = mesh.vertices[np.unique(mesh.faces[on_bed])] @ rotation[:2].T
    hull = shapely.convex_hull(shapely.multipoints(corners))
    point = shapely.Point(*(rotation[:2] @ centre))
    return bool(hull.buffer(-STABILITY_MARGIN_MM).contains(point))


def choose_placement(candidates: list[Placement], has_holes: bool, params: PlacementParams = PlacementParams()) -> PlacementChoice:
    """The placement to print (module docstring), with the reference it was judged against and why."""
    shipped = candidates[0]
    stable = [c for c in candidates if c.stable and c.fits]
    if (shipped.stable and shipped.fits) or not stable:
        reference = shipped
    else:
        reference = max(stable, key=lambda c: (round(c.contact_mm2, 6), -round(c.overhang_mm2, 6), -round(c.height, 6)))
    blocked = tuple(_blocked(c, reference, params) for c in candidates)
    if not has_holes:
        reason = _kept(reference, "the part has no holes to weigh, so it is not turned for the rest of it")
        return PlacementChoice(reference, reference, tuple(candidates), blocked, reason, (reference,))
    accepted = [c for c, why in zip(candidates, blocked) if why is None]
    if not accepted:
        return PlacementChoice(reference, reference, tuple(candidates), blocked,
                               _kept(reference, _best_refusal(candidates, blocked, reference)), (reference,))
    best = min(c.wve for c in accepted)
    equals = sorted((c for c in accepted if c.wve <= best * (1.0 + params.tie) + 1e-12),
                    key=lambda c: (c is not reference, round(c.overhang_mm2, 3), round(c.height, 3), candidates.index(c)))
    equals = _distinct(equals)
    chosen = equals[0]
    if chosen is reference:
        return PlacementChoice(reference, reference, tuple(candidates), blocked,
                               _kept(reference, _best_refusal(candidates, blocked, reference)), (reference,))
    gain = _gain(chosen, reference)
    reason = (f"turned {chosen.label}: the hole error drops by {gain:.1%} ({reference.wve:.4g} → {chosen.wve:.4g} mm³); "
              f"{_describe(chosen)} (was {_describe(reference)})")
    if len(equals) > 1:
        reason += f"; {len(equals)} placements are within {params.tie:.0%} of its hole error, this one has the least overhang"
    return PlacementChoice(chosen, reference, tuple(candidates), blocked, reason, tuple(equals))


def _distinct(placements: list[Placement]) -> list[Placement]:
    """`placements` less those that measure as one before them (the same WVE, height, bed contact and
    overhang, to 1e-6): a part's mirror twins print alike, so the slicer need not time both."""
    out: list[Placement] = []
    for p in placements:
        key = np.array([p.wve, p.height, p.contact_mm2, p.overhang_mm2])
        if not any(np.allclose(key, [q.wve, q.height, q.contact_mm2, q.overhang_mm2], rtol=1e-6, atol=1e-9) for q in out):
            out.append(p)
    return out


def _gain(candidate: Placement, reference: Placement) -> float:
    """Relative WVE gain of `candidate` over `reference` (0 when the reference has no error)."""
    return (reference.wve - candidate.wve) / reference.wve if reference.wve > 0 else 0.0


def _blocked(c: Placement, reference: Placement, params: PlacementParams) -> str | None:
    """Why `c` may not replace `reference` (None: it may)."""
    if c is reference:
        return None
    if not c.fits:
        return "does not fit the bed"
    if not c.stable:
        return "does not rest on a face by itself" if c.contact_mm2 < MIN_CONTACT_MM2 else "would tip over"
    gain = _gain(c, reference)
    if gain <= 0:
        return "does not lower the hole error" if gain > -1e-9 else f"raises the hole error by {-gain:.1%}"
    if gain < params.min_gain:
        return f"lowers the hole error by only {gain:.1%} (a turn needs {params.min_gain:.0%})"
    if c.height > params.max_height_ratio * reference.height + 1e-9:
        return f"stands {c.height:.1f} mm tall (more than {params.max_height_ratio:g}× {reference.height:.1f} mm)"
    if c.contact_mm2 < params.min_contact_ratio * reference.contact_mm2:
        return f"touches the bed with {c.contact_mm2:.0f} mm² (less than {params.min_contact_ratio:.0%} of {reference.contact_mm2:.0f} mm²)"
    if c.overhang_mm2 > params.max_overhang_ratio * reference.overhang_mm2 + params.overhang_slack_mm2:
        return f"leaves {c.overhang_mm2:.0f} mm² of overhang (was {reference.overhang_mm2:.0f} mm²)"
    return None


def _describe(c: Placement) -> str:
    return f"{c.height:.1f} mm tall, {c.contact_mm2:.0f} mm² on the bed, {c.overhang_mm2:.0f} mm² of overhang"


def _kept(reference: Placement, why: str) -> str:
    if reference.as_shipped:
        return f"kept as shipped: {why}"
    return f"placed {reference.label} (as shipped the part does not rest on the bed or does not fit it): {why}"


def _best_refusal(candidates: list[Placement], blocked: tuple[str | None, ...], reference: Placement) -> str:
    """The most tempting refused candidate (the lowest WVE) and what stopped it, in words."""
    refused = [(c, why) for c, why in zip(candidates, blocked) if why is not None and c.stable]
    if not refused:
        return "no other face gives a stable, printable placement"
    c, why = min(refused, key=lambda item: (item[0].wve, candidates.index(item[0])))
    gain = _gain(c, reference)
    if gain <= 0:
        return f"no other placement lowers the hole error ({reference.wve:.4g} mm³ as it is)"
    if why.startswith("lowers the hole error"):
        return f"turning {c.label} {why}"
    return f"turning {c.label} lowers the hole error by {gain:.1%} but {why}"
