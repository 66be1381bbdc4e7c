"""Build orientation that minimises the weighted volumetric error (paper section 3.1, eqs. 8–23).

The staircase volumetric error of facet j at build direction u (eq. 15) is d·|n_j·u|/2·A_j; the
weighted volumetric error (eq. 22) weighs each facet with c_j = σ1·ω_i on the facets of hole i and
σ2 = 1 − σ1 on the rest (RM):

    WVE(u) = Σ_j c_j · d·|n_j·u|/2 · A_j                                          (objective "seed")

The paper turns the part by Tr = Ry(θy)·Rx(θx) (eqs. 18–20); the build direction in part coordinates
is u = Trᵀ·e_z = (−sin θy, sin θx·cos θy, cos θx·cos θy), so the paper's range [0°, 180°]² covers
exactly the half-sphere u_x ≤ 0 (every axis once, up to its sign). WVE(u) = WVE(−u).

Objective "flat-aware" (the default) drops the facets lying within 1° of horizontal at u
(|n̂_j·u| ≥ cos 1°): a flat face on a layer boundary has no staircase, and the hole-aware layer table
(holeopt.layers) puts a boundary at each flat face. Without this, the seed objective stands plates
on edge to avoid their big top and bottom faces, which print perfectly when lying flat.

Searches
--------
"exact" (default): branch-and-bound on the sphere that returns the certified global minimum.
  f(u) = Σ_k w_k |n_k·u| (normals merged up to sign, w_k = Σ c_j A_j |n_j| of the merged facets)
  is convex, positively homogeneous and linear on every cell of the arrangement of the great circles
  n_k⊥, so its minimum over the sphere lies at an arrangement vertex u ∝ n_i × n_k (the farthest
  point of the polytope {f ≤ 1} is one of its vertices; when the normals do not span 3-space the
  null direction is added). Enumerating all O(K²) vertices at O(K) each is O(K³), so instead:

  Cells. The sphere (up to sign) is covered by the cube-map faces +X, +Y, +Z, each a quadtree of
  gnomonic squares; a cell has centre c and circumscribed cap radius r. A term whose great circle
  misses the cap (|n̂_k·c| > sin r) keeps one sign on the cell and joins one linear term g·u; the
  others stay "active". Lower bound on the cell: min over the cap of g·u = |g|·cos(∠(g, c) + r),
  clipped at 0 since active terms are ≥ 0. It is at least as tight as the Lipschitz bound
  f(c) − (Σ_k w_k)·r·d/2 on f's d/2-scaled WVE, and tight to first order in the linear part.
  A cell whose bound cannot beat the incumbent (the exact value at the centres of the four most
  promising cells of each level, and every enumerated vertex) is dropped; a cell crossed by at most
  96 great circles (and 16 small circles, below) is a leaf: every arrangement vertex inside it
  (pairs of its active circles) is evaluated exactly; other cells are split in four. Many circles
  through one point (e.g. every vertical wall of a part passes through ±Z) stop a cell count from
  falling as cells shrink; such tiny cells (< 1e-6 rad) are enumerated with up to 1500 circles
  (their vertices coincide and are evaluated once). Below 1e-9 rad a cell is not split: its bound
  goes into error_bound.

  Small cells, many circles. Real meshes meet at one point hundreds of great circles (the vertical
  walls of a curved part all pass through ±Z, or within float32 noise of it), so the cells there
  stay crossed by hundreds of circles down to the radius floor, and enumerating their O(K²)
  vertices costs O(K³). A cell of radius r ≤ 1e-3 crossed by more than 96 great circles and no
  1° circle is instead solved as the convex problem it is in the tangent plane at its centre c:
  with u = (c + x)/|c + x|, H(x) = f(c + x) is convex and piecewise linear in x and the cell is a
  quadrilateral, so a walk from vertex to vertex along the lines (each step to the minimum along
  one ray, O(K log K)) ends at the minimum of H, proven where no ray along a line through it (nor
  any of 8 directions 45° apart) descends. Since 1 ≤ |c + x| ≤ sec r, the cell's minimum of f lies
  between H_min·cos r and the value at the walk's point, and closer when H rises steeply from its
  minimum (_planar_leaf). The cell is settled when that gap is within the search's tie tolerance
  1e-12·Σ w_k, when its lower bound cannot beat the incumbent, or when r ≤ 1e-6 (the gap is then
  at most 5e-13 of the value); the gap goes into error_bound. Otherwise it is split.

  Normals tree. Each level would reclassify every active term of every cell; with 10⁵ distinct
  normals (curved surfaces, float32 noise) that dominates. So the merged normals are sorted by the
  Morton code of their own cube-map position into a compressed quadtree (built lazily, only where
  the search looks): a node holds the terms within `delta` of its centre, their weight W and
  weighted sum S = Σ w_k n_k. A node whose whole band misses the cell (|n_b·c| > sin(r + δ))
  adds sign·S to g exactly; a node wider than the cell is opened. Terms far from a cell stay far
  from its children, so each level only reclassifies the parent's active nodes. The same tree
  evaluates f exactly at a batch of points (the GA's populations, the incumbents).

  When every cell is dropped or enumerated the result is the exact minimum; error_bound = WVE(u) −
  (a proven lower bound of the minimum) covers the cells left at the radius floor, normal merging and
  the 1° nudge below; certified=True when the search finished within its work budget and
  error_bound ≤ 1e-6·WVE + 1e-8·d/2·Σ_j c_j A_j |n_j|. Otherwise (budget spent) the best found is
  returned with certified=False and its error_bound.

  Flat-aware: f_fa(u) = Σ_k w_k |n_k·u|·[|n̂_k·u| < cos 1°] is piecewise linear on the arrangement
  of the great circles n_k⊥ and the small circles of radius 1° around ±n_k (closed caps: on the
  circle the facet already counts as flat, so f_fa is lower semicontinuous and its minimum exists).
  A linear piece g·u that is ≥ 0 has its minimum over a region at a corner (great∩great,
  great∩small, small∩small) or at the point of a small-circle arc nearest to −g (on great-circle
  arcs g·u is a concave sinusoid where ≥ 0, so arcs' interiors never win). The enumeration in each
  leaf takes all of these, plus u = ±n_k (a facet laid exactly flat); arcs are cut at every
  breakpoint and at the cell's edges, and each arc's g is taken at its midpoint. In the bound, a
  term whose cap may touch the cell counts 0; a term whose cap holds the whole cell is 0 there.
  "Exact up to the 1° tolerance" means: the global minimum of f_fa with the 1° caps closed, where
  points on a cap's boundary are taken a hair (4× the normal-merging shift, ≥ 1e-10 rad) inside
  the cap, so that evaluating the returned direction with `wve` reproduces the value; facets whose
  angle to the returned u is within that hair of 1° may count either way.

  Merging: facet normals are rounded to `merge_tolerance` (1e-9 by default) and antipodal ones
  folded together; a normal alone in its group keeps its own direction. This changes the seed
  objective by at most Σ_j c_j A_j |n_j|·(shift), included in error_bound. Merged normals are
  sorted, so the facet order does not matter (up to rounding in sums of merged weights).

"ga": the paper's genetic algorithm (population 50, 200 generations, crossover probability 0.8,
  mutation probability 0.02) over (θx, θy) ∈ [0°, 180°]², on the merged normals; each generation's
  population is evaluated in one vectorised pass (the normals tree, exact). Real-coded: each individual is (θx, θy); binary tournament selection; the 2 best
  individuals are copied unchanged (elitism); BLX-0.5 blend crossover on each pair of parents with
  probability 0.8; each gene is mutated with probability 0.02 by a Gaussian step of σ = 18°
  (a tenth of the range); genes are clipped to [0°, 180°]. The initial population is uniform. Seeded
  numpy Generator, so the same seed gives the same result. No optimality certificate
  (certified=False, error_bound=inf).

Alternatives: every candidate whose WVE is within `alternatives_tolerance` (relative, default 0.1 %)
of the optimum, one per axis up to the sign of u, merged when within 0.5°, at most 32. They are
sorted by WVE (ties within 1e-9 relative broken by (θx, θy)); the first one is the returned
orientation. Note the paper's gearbox optima (90°, 0°) and (90°, 180°) are u = +Y and u = −Y: one
axis, two signs (they differ in supports, not in WVE), so here they are one alternative with
`antipode_angles` set. Every axis has one sign in [0°, 180]² (u_x ≤ 0); the other sign, needed to
compare supports, is `rotation_for_direction(-u)`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple, Sequence

import numpy as np

from holeopt.errors import UserError

__all__ = [
    "FLAT_TOLERANCE_DEG",
    "Alternative",
    "Angles",
    "Orientation",
    "angles_for_direction",
    "direction_for_angles",
    "facet_coefficients",
    "optimize_orientation",
    "per_group_ve",
    "rotation_for_direction",
    "rotation_matrix",
    "wve",
]

#: facets within this angle of horizontal count zero in the flat-aware objective, degrees
FLAT_TOLERANCE_DEG = 1.0
_RHO = math.radians(FLAT_TOLERANCE_DEG)
_COS_FLAT = math.cos(_RHO)

OBJECTIVES = ("flat-aware", "seed")
SEARCHES = ("exact", "ga")

#: facet normals are rounded to this before merging equal and antipodal ones
MERGE_TOLERANCE = 1e-9
#: alternatives closer than this (up to sign) are one alternative, degrees
ALTERNATIVE_MERGE_DEG = 0.5
MAX_ALTERNATIVES = 32
#: certified: the search finished and error_bound ≤ CERTIFY_RTOL·WVE + CERTIFY_ATOL·d/2·Σ c_j A_j |n_j|
CERTIFY_RTOL = 1e-6
CERTIFY_ATOL = 1e-8

# The paper's GA (section 3.1): population, generations, crossover and mutation probabilities.
GA_POPULATION = 50
GA_GENERATIONS = 200
GA_CROSSOVER = 0.8
GA_MUTATION = 0.02
GA_ELITES = 2
GA_BLX_ALPHA = 0.5
GA_MUTATION_SIGMA = 18.0

# Branch-and-bound tuning.
_ROOT_SPLIT = 2  # root cells per cube face side: 3 faces × 2 × 2 = 12 cells, r ≈ 35°
_LEAF_GREAT = 96  # enumerate a cell when at most this many great circles cross it ...
_LEAF_SMALL = 16  # ... and at most this many 1° circles
_LEAF_GREAT_TINY = 1500  # ... or, below _TINY_RADIUS, this many (many circles through one point)
_PAIR_BLOCK = 200_000  # circle pairs per block when enumerating vertices
_LEAF_EVALUATIONS = 5_000_000  # (candidate, term) evaluations allowed in one cell before splitting it
_TINY_RADIUS = 1e-6
_MIN_RADIUS = 1e-9  # cells are not split below this radius, rad (their bound goes into error_bound)
_PLANAR_RADIUS = 1e-3  # cells this small crossed only by great circles are solved in the tangent plane
_PLANAR_STEPS = 400  # steps of that walk before the cell is enumerated or split instead
_PLANAR_TIGHT = 1e-15  # lines this close to the walk's point (rad) count as through it
_COMPASS = np.array([[math.cos(k * math.pi / 4), math.sin(k * math.pi / 4)] for k in range(8)])
_ALT_MIN_RADIUS = math.radians(0.25)  # cells that can only hold alternatives are not split below
_WORK_BUDGET = 5_000_000  # work units before giving up certification (~ 2 s on a 2-core machine):
_LEAF_WORK_DIVISOR = 64  # a (cell, node) classification is 1 unit, 64 (vertex, term) products are 1
_LEAF_OVERHEAD = 750  # units per enumerated cell, and per 1° circle in it (numpy call overhead)
_CHUNK = 1 << 20  # elements per (directions × facets) block in vectorised evaluations
_FACET_BLOCK = 8192  # facets per block


# ---------------------------------------------------------------------------------------------
# Rotation convention (eqs. 18–21)
# ---------------------------------------------------------------------------------------------


class Angles(NamedTuple):
    """(θx, θy) in degrees, both in [0°, 180°], and whether they give −u instead of u.

    flipped=False: rotation_matrix(θx, θy)ᵀ·e_z = u. flipped=True: u has u_x > 0, which no angles
    in [0°, 180°]² reach; the angles give −u (same WVE, other way up).
    """

    theta_x: float
    theta_y: float
    flipped: bool


def rotation_matrix(theta_x: float, theta_y: float) -> np.ndarray:
    """(3, 3) Tr = Ry(θy)·Rx(θx) (eqs. 18–20), angles in degrees.

    Tr turns the part: a part-frame vector v becomes Tr·v, so the build direction in part coordinates
    is u = Trᵀ·e_z and Tr·u = e_z.
    """
    ax, ay = math.radians(theta_x), math.radians(theta_y)
    cx, sx, cy, sy = math.cos(ax), math.sin(ax), math.cos(ay), math.sin(ay)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cx, -sx], [0.0, sx, cx]])
    ry = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
    return ry @ rx


def direction_for_angles(theta_x, theta_y) -> np.ndarray:
    """Build directions u = Trᵀ·e_z = (−sin θy, sin θx·cos θy, cos θx·cos θy) for angles in degrees.

    Scalars give (3,); arrays of shape (N,) give (N, 3).
    """
    ax, ay = np.radians(theta_x), np.radians(theta_y)
    cy = np.cos(ay)
    return np.stack([-np.sin(ay), np.sin(ax) * cy, np.cos(ax) * cy], axis=-1) + 0.0  # + 0.0: no −0.0


def _unit(u) -> np.ndarray:
    u = np.asarray(u, dtype=np.float64).reshape(3)
    norm = float(np.linalg.norm(u))
    if not np.isfinite(norm) or norm == 0.0:
        raise ValueError(f"build direction must be a non-zero finite 3-vector, got {u.tolist()}")
    return u / norm


def angles_for_direction(u) -> Angles:
    """(θx, θy) ∈ [0°, 180°]² with Trᵀ·e_z = u, or = −u when u_x > 0 (then flipped=True).

    [0°, 180°]² reaches exactly the half-sphere u_x ≤ 0 (|u_x| ≤ 1e-12 counts as 0, so both signs of
    an axis in the YZ plane are reachable, like the paper's gearbox (90°, 0°) = +Y and
    (90°, 180°) = −Y). Choices where the angles are not unique: at u = ∓X (θy = 90°, gimbal lock)
    θx = 0°; when u_y = 0, θx ∈ {0°, 180°} with cos θy ≥ 0 (so −Z gives (180°, 0°)).
    """
    v = _unit(u)
    flipped = bool(v[0] > 1e-12)
    if flipped:
        v = -v
    v = v + 0.0  # no −0.0: atan2 tells them apart
    ux = min(float(v[0]), 0.0)
    uy, uz = float(v[1]), float(v[2])
    cy_mag = math.hypot(uy, uz)
    if cy_mag < 1e-12:
        return Angles(0.0, 90.0, flipped)
    sign = 1.0 if uy >= 0.0 else -1.0
    cy = sign * cy_mag
    theta_y = math.degrees(math.atan2(-ux + 0.0, cy))  # + 0.0: atan2(−0.0, −1) would be −180°
    theta_x = math.degrees(math.atan2(uy / cy, uz / cy))
    theta_x = min(max(theta_x, 0.0), 180.0) + 0.0  # + 0.0: no −0.0
    theta_y = min(max(theta_y, 0.0), 180.0) + 0.0
    return Angles(theta_x, theta_y, flipped)


def rotation_for_direction(u) -> np.ndarray:
    """(3, 3) rotation R with R·u = e_z (to rounding), of the paper's form Ry(θy)·Rx(θx).

    With (θx, θy, flipped) = angles_for_direction(u): R = rotation_matrix(θx, θy) when not flipped;
    when flipped (u_x > 0), R = rotation_matrix(θx, θy + 180°) = Ry(180°)·rotation_matrix(θx, θy),
    i.e. the paper's orientation for −u turned upside down about Y. Pass −u for the other way up.
    """
    v = _unit(u)
    a = angles_for_direction(v)
    return rotation_matrix(a.theta_x, a.theta_y + (180.0 if a.flipped else 0.0))


# ---------------------------------------------------------------------------------------------
# The objective (eqs. 15, 16, 22)
# ---------------------------------------------------------------------------------------------


def facet_coefficients(
    n_facets: int, hole_facets: Sequence[np.ndarray], omegas: Sequence[float], sigma1: float
) -> np.ndarray:
    """(F,) eq. 22 coefficients: σ1·ω_i on the facets of hole i, σ2 = 1 − σ1 on the rest (RM).

    A facet listed in several holes gets the largest of their σ1·ω_i (it is as important as its most
    important hole). Holes are not compared with σ2: a hole facet with σ1·ω_i < σ2 keeps σ1·ω_i, as
    in the paper.
    """
    if not 0.0 <= sigma1 <= 1.0 or not math.isfinite(sigma1):
        raise UserError(f"sigma1 = {sigma1} is outside [0, 1]; give the holes' weight as a fraction, e.g. 0.8")
    if len(hole_facets) != len(omegas):
        raise ValueError(f"{len(hole_facets)} hole facet sets but {len(omegas)} weights")
    coefficients = np.full(int(n_facets), 1.0 - sigma1)
    hole_value = np.full(int(n_facets), -np.inf)
    for facets, omega in zip(hole_facets, omegas):
        omega = float(omega)
        if not omega >= 0.0 or not math.isfinite(omega):
            raise ValueError(f"hole weight {omega} must be finite and ≥ 0")
        facets = np.asarray(facets, dtype=np.int64).reshape(-1)
        if facets.size and (facets.min() < 0 or facets.max() >= n_facets):
            raise ValueError(f"hole facet index out of range [0, {n_facets})")
        np.maximum.at(hole_value, facets, sigma1 * omega)
    in_hole = np.isfinite(hole_value)
    coefficients[in_hole] = hole_value[in_hole]
    return coefficients


def _check_objective(objective: str) -> bool:
    if objective not in OBJECTIVES:
        raise UserError(f"unknown objective {objective!r}; use one of {', '.join(OBJECTIVES)}")
    return objective == "flat-aware"


def _check_thickness(layer_thickness: float) -> float:
    d = float(layer_thickness)
    if not d > 0.0 or not math.isfinite(d):
        raise UserError(f"layer thickness {layer_thickness} must be a positive number of mm, e.g. 0.1")
    return d


def _unit_terms(normals, areas, coefficients) -> tuple[np.ndarray, np.ndarray]:
    """(unit normals (F, 3), weights c_j·A_j·|n_j| (F,)); zero normals get weight 0."""
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    a = np.asarray(areas, dtype=np.float64).reshape(-1)
    c = np.asarray(coefficients, dtype=np.float64).reshape(-1)
    if not (len(n) == len(a) == len(c)):
        raise ValueError(f"normals ({len(n)}), areas ({len(a)}) and coefficients ({len(c)}) differ in length")
    norm = np.sqrt(np.einsum("ij,ij->i", n, n))
    ok = np.isfinite(norm) & (norm > 0.0)
    if ok.all():
        unit = n / norm[:, None]
    else:
        unit = np.zeros_like(n)
        unit[ok] = n[ok] / norm[ok, None]
    with np.errstate(invalid="ignore"):
        weight = c * a * norm
    weight = np.where(ok & np.isfinite(weight), weight, 0.0)
    return unit, weight


def _objective(unit: np.ndarray, weight: np.ndarray, directions: np.ndarray, flat: bool) -> np.ndarray:
    """(K,) Σ_j w_j |n̂_j·u_k| (·[|n̂_j·u_k| < cos 1°] when flat) for unit directions (K, 3).

    Blocks of directions × facets small enough to stay in cache; same values as one big product."""
    k, f = len(directions), len(unit)
    out = np.zeros(k)
    if f == 0 or k == 0:
        return out
    cols = min(f, _FACET_BLOCK)
    rows = max(1, min(k, _CHUNK // cols))
    buf = np.empty((rows, cols))
    for r0 in range(0, k, rows):
        u = directions[r0 : r0 + rows]
        for c0 in range(0, f, cols):
            b = buf[: len(u), : min(cols, f - c0)]
            np.matmul(u, unit[c0 : c0 + cols].T, out=b)
            np.abs(b, out=b)
            if flat:
                b[b >= _COS_FLAT] = 0.0
            out[r0 : r0 + rows] += b @ weight[c0 : c0 + cols]
    return out


def _directions(directions) -> np.ndarray:
    u = np.asarray(directions, dtype=np.float64)
    u = u.reshape(-1, 3)
    norm = np.linalg.norm(u, axis=1)
    if not np.all(np.isfinite(norm) & (norm > 0.0)):
        raise ValueError("build directions must be non-zero finite 3-vectors")
    return u / norm[:, None]


def wve(normals, areas, coefficients, directions, layer_thickness: float, objective: str = "flat-aware") -> np.ndarray:
    """(K,) weighted volumetric error (eq. 22), mm³, at each build direction of `directions` (K, 3).

    WVE(u) = Σ_j c_j · d·|n_j·u|/2 · A_j with normals (F, 3) (unit, or zero for degenerate facets),
    areas (F,) mm², coefficients (F,) from facet_coefficients; directions need not be unit.
    objective "flat-aware": facets with |n̂_j·u| ≥ cos 1° count zero. Evaluated in blocks of
    directions so memory stays bounded.
    """
    flat = _check_objective(objective)
    d = _check_thickness(layer_thickness)
    unit, weight = _unit_terms(normals, areas, coefficients)
    return 0.5 * d * _objective(unit, weight, _directions(directions), flat)


def per_group_ve(normals, areas, groups: Sequence[np.ndarray], direction, layer_thickness: float, objective: str = "flat-aware") -> list[float]:
    """Unweighted VE (eq. 16 restricted to each group, mm³) of each facet group at one build direction.

    groups: facet index arrays (e.g. each hole's facets); a facet listed twice in a group counts once.
    """
    flat = _check_objective(objective)
    d = _check_thickness(layer_thickness)
    unit, weight = _unit_terms(normals, areas, np.ones(len(np.asarray(areas).reshape(-1))))
    u = _unit(direction)
    dots = np.abs(unit @ u)
    if flat:
        dots[dots >= _COS_FLAT] = 0.0
    per_facet = 0.5 * d * weight * dots
    out = []
    for g in groups:
        idx = np.unique(np.asarray(g, dtype=np.int64).reshape(-1))
        out.append(float(per_facet[idx].sum()) if idx.size else 0.0)
    return out


# ---------------------------------------------------------------------------------------------
# Results
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Alternative:
    """An orientation whose WVE is within the tolerance of the optimum.

    theta_x, theta_y: degrees in [0°, 180°]; build_direction: (3,) = Trᵀ·e_z (u_x ≤ 0);
    wve: mm³; antipode_angles: (θx, θy) giving −build_direction when that is also in [0°, 180°]²
    (axes in the YZ plane, like the paper's gearbox pair), else None.
    """

    theta_x: float
    theta_y: float
    build_direction: np.ndarray
    wve: float
    antipode_angles: tuple[float, float] | None = None


@dataclass(frozen=True, eq=False)
class Orientation:
    """The chosen build orientation.

    theta_x, theta_y: degrees (Tr = Ry(θy)·Rx(θx)); rotation: (3, 3) Tr, apply as v ↦ Tr·v;
    build_direction: (3,) u = Trᵀ·e_z in part coordinates; wve: WVE at u, mm³; wve_original: at
    u = e_z; search: "exact" | "ga" | "fixed"; objective: "flat-aware" | "seed"; layer_thickness: d,
    mm; sigma1: σ1 as given (recorded; the coefficients already hold it); alternatives: near-optimal
    orientations, the first being this one; certified: the exact search closed its bound;
    error_bound: mm³, WVE at u minus a proven lower bound of the global minimum (inf when unknown).
    """

    theta_x: float
    theta_y: float
    rotation: np.ndarray
    build_direction: np.ndarray
    wve: float
    wve_original: float
    search: str
    objective: str
    layer_thickness: float
    sigma1: float
    alternatives: tuple[Alternative, ...]
    certified: bool
    error_bound: float


# ---------------------------------------------------------------------------------------------
# Merging equal and antipodal normals
# ---------------------------------------------------------------------------------------------


def _merge(unit: np.ndarray, weight: np.ndarray, tolerance: float) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Merge equal and antipodal normals (rounded to `tolerance`; 0: only exactly equal ones).

    Returns (directions (K, 3) unit, sorted, first non-zero component > 0; weights (K,);
    Σ_j w_j·|n̂_j − rep_j| (a bound on how much merging changes the seed objective);
    the largest |n̂_j − rep_j|).
    """
    keep = weight > 0.0
    if not keep.all():
        unit, weight = unit[keep], weight[keep]
    if len(unit) == 0:
        return np.zeros((0, 3)), np.zeros(0), 0.0, 0.0
    q = np.rint(unit * (1.0 / tolerance)) if tolerance > 0.0 else unit.copy()
    q0, q1, q2 = q[:, 0], q[:, 1], q[:, 2]
    sign = np.where(q0 != 0.0, np.sign(q0), np.where(q1 != 0.0, np.sign(q1), np.where(q2 != 0.0, np.sign(q2), 1.0)))
    q *= sign[:, None]
    if tolerance >= 2.0**-29:  # integers below 2**29: sort one packed int64 key, then ties by the third
        qi = q.astype(np.int64)
        k1 = ((qi[:, 0] + (1 << 30)) << 31) | (qi[:, 1] + (1 << 30))
        k2 = qi[:, 2]
        order = np.argsort(k1)
        k1s = k1[order]
        k2s = k2[order]
        same = k1s[1:] == k1s[:-1]
        mixed = same & (k2s[1:] != k2s[:-1])
        if mixed.any():  # runs of one packed key holding several third keys: sort those runs
            run = np.concatenate([[0], np.cumsum(~same)])
            at = np.nonzero(np.isin(run, run[1:][mixed]))[0]
            order[at] = order[at][np.lexsort((k2s[at], k1s[at]))]
            k2s = k2[order]
        new = np.ones(len(order), dtype=bool)
        new[1:] = (k1s[1:] != k1s[:-1]) | (k2s[1:] != k2s[:-1])
    else:
        order = np.lexsort((q2, q1, q0))
        qs = q[order]
        new = np.ones(len(qs), dtype=bool)
        new[1:] = np.any(qs[1:] != qs[:-1], axis=1)
    first = np.nonzero(new)[0]
    size = np.diff(np.append(first, len(order)))
    signed = (unit * sign[:, None])[order]
    # a normal merged with no other keeps its own direction; merged ones take their grid point
    reps = signed[first]
    multi = size > 1
    merge_error, max_shift = 0.0, 0.0
    w_sorted = weight[order]
    merged = np.add.reduceat(w_sorted, first)
    if multi.any():
        grid = q[order[first[multi]]]
        reps[multi] = grid / np.sqrt(np.einsum("ij,ij->i", grid, grid))[:, None]
        group = np.repeat(np.arange(len(first)), size)
        members = np.nonzero(multi[group])[0]
        diff = signed[members] - reps[group[members]]
        shift = np.sqrt(np.einsum("ij,ij->i", diff, diff))
        merge_error, max_shift = float(shift @ w_sorted[members]), float(shift.max())
    return reps, merged, merge_error, max_shift


# ---------------------------------------------------------------------------------------------
# Exact search: branch-and-bound over cube-map cells
# ---------------------------------------------------------------------------------------------

# For cube face f: (a, p, q) = (axis of the face, axis of s, axis of t); u ∝ e_a + s·e_p + t·e_q.
_FACES = np.array([[0, 1, 2], [1, 2, 0], [2, 0, 1]])


def _face_points(face: np.ndarray, s: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(M, 3) unit vectors of gnomonic coordinates (s, t) on cube faces `face` (M,)."""
    axes = _FACES[face]
    v = np.zeros((len(face), 3))
    rows = np.arange(len(face))
    v[rows, axes[:, 0]] = 1.0
    v[rows, axes[:, 1]] = s
    v[rows, axes[:, 2]] = t
    return v / np.linalg.norm(v, axis=1)[:, None]


def _cell_geometry(face, s0, t0, h) -> tuple[np.ndarray, np.ndarray]:
    """Centres (M, 3) and circumscribed cap radii (M,) (slightly inflated) of gnomonic squares."""
    centre = _face_points(face, s0 + 0.5 * h, t0 + 0.5 * h)
    r = np.zeros(len(face))
    for ds, dt in ((0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)):
        corner = _face_points(face, s0 + ds * h, t0 + dt * h)
        chord = np.linalg.norm(corner - centre, axis=1)
        r = np.maximum(r, 2.0 * np.arcsin(np.minimum(1.0, 0.5 * chord)))
    return centre, r * (1.0 + 1e-9) + 1e-15


def _cap_min_linear(g: np.ndarray, c: np.ndarray, r: np.ndarray) -> np.ndarray:
    """(M,) min over the cap (c, r) of g·u, for g, c (M, 3)."""
    gc = np.einsum("ij,ij->i", g, c)
    gx = np.linalg.norm(np.cross(g, c), axis=1)
    gnorm = np.hypot(gc, gx)
    beta = np.arctan2(gx, gc)
    return np.where(beta + r >= np.pi, -gnorm, gc * np.cos(r) - gx * np.sin(r))


def _inside_cell(points: np.ndarray, face: int, s0: float, t0: float, h: float, tol: float = 1e-12) -> np.ndarray:
    a, p, q = _FACES[face]
    va = points[:, a]
    ok = va > 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        s = points[:, p] / va
        t = points[:, q] / va
    return ok & (s >= s0 - tol) & (s <= s0 + h + tol) & (t >= t0 - tol) & (t <= t0 + h + tol)


def _edge_normals(face: int, s0: float, t0: float, h: float) -> np.ndarray:
    """(4, 3) unit normals of the great circles bounding a cell."""
    a, p, q = _FACES[face]
    out = np.zeros((4, 3))
    for i, (axis, value) in enumerate(((p, s0), (p, s0 + h), (q, t0), (q, t0 + h))):
        out[i, axis] = 1.0
        out[i, a] = -value
    return out / np.linalg.norm(out, axis=1)[:, None]


def _small_great(m: np.ndarray, n: np.ndarray, c0: float) -> tuple[np.ndarray, np.ndarray]:
    """Intersections of small circles {u·m_i = c0} (I, 3) with great circles {u·n_k = 0} (K, 3).

    Returns points (I, K, 2, 3) and a validity mask (I, K).
    """
    mn = m @ n.T  # (I, K)
    mp = m[:, None, :] - mn[:, :, None] * n[None, :, :]
    s2 = np.maximum(1.0 - mn * mn, 0.0)
    valid = s2 > c0 * c0 + 1e-15
    s2safe = np.where(valid, s2, 1.0)
    base = (c0 / s2safe)[:, :, None] * mp
    side = np.cross(np.broadcast_to(n[None, :, :], mp.shape), mp) / np.sqrt(s2safe)[:, :, None]
    t = np.sqrt(np.maximum(1.0 - c0 * c0 / s2safe, 0.0))[:, :, None]
    pts = np.stack([base + t * side, base - t * side], axis=2)
    return pts, valid


def _small_small(m: np.ndarray, c0: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Intersections of pairs of small circles {u·m_i = c0}: (i, k, points (P, 2, 3), valid (P,))."""
    i, k = np.triu_indices(len(m), 1)
    gamma = np.einsum("ij,ij->i", m[i], m[k])
    denom = 1.0 - gamma * gamma
    num = 1.0 - 2.0 * c0 * c0 / np.maximum(1.0 + gamma, 1e-300)
    valid = (denom > 1e-15) & (num >= 0.0)
    t = np.sqrt(np.where(valid, num / np.where(valid, denom, 1.0), 0.0))[:, None]
    base = (c0 / np.maximum(1.0 + gamma, 1e-300))[:, None] * (m[i] + m[k])
    side = np.cross(m[i], m[k])
    pts = np.stack([base + t * side, base - t * side], axis=1)
    return i, k, pts, valid


class _Problem:
    """Merged terms of one objective, Σ_k w_k |n_k·u| (flat: ·[|n_k·u| < cos 1°]), and a quadtree
    over their directions.

    The tree: each direction is signed onto the cube face of its largest component (so the three
    faces +X, +Y, +Z hold every axis once) and sorted by the Morton code of its gnomonic position.
    A node is a run of that order sharing a code prefix: its terms lie within `delta` of `centre`,
    carry total weight W and weighted vector sum S = Σ w_k n_k (all on one face, so no two cancel).
    When every term of a node keeps one sign on a cell, the node adds sign·S·u exactly.
    """

    MAX_LEVEL = 30
    _FIELDS = (("start", np.int64, ()), ("count", np.int64, ()), ("centre", np.float64, (3,)), ("delta", np.float64, ()),
               ("s", np.float64, (3,)), ("child_first", np.int64, ()), ("child_count", np.int64, ()),
               ("terminal", bool, ()), ("built", bool, ()))

    def __init__(self, dirs: np.ndarray, weights: np.ndarray, flat: bool, nudge: float):
        self.flat = flat
        self.total = float(weights.sum())
        # points of a 1° circle are placed this much inside the cap (see module docstring)
        self.rho_in = _RHO - nudge
        k = len(dirs)
        rows = np.arange(k)
        face = np.argmax(np.abs(dirs), axis=1)
        v = dirs * np.sign(dirs[rows, face])[:, None]
        axes = _FACES[face]
        va = v[rows, axes[:, 0]]
        L = self.MAX_LEVEL
        side = 1 << L
        cs = np.clip(np.floor((v[rows, axes[:, 1]] / va + 1.0) * 0.5 * side), 0, side - 1).astype(np.uint64)
        ct = np.clip(np.floor((v[rows, axes[:, 2]] / va + 1.0) * 0.5 * side), 0, side - 1).astype(np.uint64)
        key = (face.astype(np.uint64) << np.uint64(2 * L)) | (_spread_bits(cs) << np.uint64(1)) | _spread_bits(ct)
        order = np.argsort(key, kind="stable")
        self.dirs = np.ascontiguousarray(v[order])
        self.w = weights[order]
        self.key = key[order]
        self._wv = self.dirs * self.w[:, None]
        self._n = 0
        self._cap = 0
        for name, dtype, shape in self._FIELDS:
            setattr(self, "node_" + name, np.zeros((0,) + shape, dtype=dtype))
        # the roots: the children of a virtual root holding every term (or that root itself)
        whole_start, whole_count = np.array([0]), np.array([k])
        if k > 1 and self.key[0] != self.key[-1]:
            c_start, c_count, _ = self._split(whole_start, whole_count)
            self.roots = self._add(c_start, c_count)
        else:
            self.roots = self._add(whole_start, whole_count)

    def _split(self, g_start: np.ndarray, g_count: np.ndarray):
        """Children of runs: sub-runs sharing the key up to the first base-4 digit where the run's
        first and last keys differ (so chains of single children are skipped).
        Returns (child starts, child counts, number of children per run)."""
        key = self.key
        x = key[g_start] ^ key[g_start + g_count - 1]
        shift = (2 * ((_bit_length(x) - 1) // 2)).astype(np.uint64)
        ends = np.cumsum(g_count)
        idx = np.repeat(g_start - (ends - g_count), g_count) + np.arange(ends[-1])
        prefix = key[idx] >> np.repeat(shift, g_count)
        brk = np.ones(len(idx), dtype=bool)
        brk[1:] = prefix[1:] != prefix[:-1]
        brk[ends[:-1]] = True
        first = np.nonzero(brk)[0]
        group = np.searchsorted(ends, first, side="right")
        return idx[first], np.diff(np.append(first, len(idx))), np.bincount(group, minlength=len(g_start))

    def _add(self, start: np.ndarray, count: np.ndarray) -> np.ndarray:
        """Append nodes for the runs (start, count) of the sorted terms; returns their ids."""
        ends = np.cumsum(count)
        idx = np.repeat(start - (ends - count), count) + np.arange(ends[-1])
        seg = ends - count
        s_node = np.add.reduceat(self._wv[idx], seg, axis=0)
        centre = s_node / np.linalg.norm(s_node, axis=1)[:, None]
        single = count == 1
        centre[single] = self.dirs[start[single]]
        chord = np.linalg.norm(self.dirs[idx] - np.repeat(centre, count, axis=0), axis=1)
        delta = 2.0 * np.arcsin(np.minimum(1.0, 0.5 * np.maximum.reduceat(chord, seg)))
        delta = np.where(single, 0.0, delta * (1.0 + 1e-9) + 1e-15)
        terminal = single | (self.key[start] == self.key[start + count - 1])
        n, m = self._n, len(start)
        if n + m > self._cap:
            self._cap = max(2 * self._cap, n + m, 1024)
            for name, dtype, shape in self._FIELDS:
                old = getattr(self, "node_" + name)
                new = np.zeros((self._cap,) + shape, dtype=dtype)
                new[:n] = old[:n]
                setattr(self, "node_" + name, new)
        for name, value in (("start", start), ("count", count), ("centre", centre), ("delta", delta),
                            ("s", s_node), ("terminal", terminal)):
            getattr(self, "node_" + name)[n : n + m] = value
        self._n = n + m
        return np.arange(n, n + m)

    def node_sides(self, nodes: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For tree nodes (k,) at directions u (k, 3): (whole, zero) bool masks — `whole`: every term of
        the node keeps one sign (and, flat-aware, stays outside its 1° cap) at u, so the node adds |S·u|;
        `zero`: flat-aware, every term is inside its cap at u and adds nothing. The rest need splitting."""
        ad = np.abs(np.einsum("ij,ij->i", self.node_centre[nodes], u))
        delta = self.node_delta[nodes]
        whole = ad > np.sin(np.minimum(delta, 0.5 * np.pi))
        zero = np.zeros(len(nodes), dtype=bool)
        if self.flat:
            zero = (delta < _RHO) & (ad >= np.cos(np.maximum(_RHO - delta, 0.0)))
            whole &= ad < np.cos(np.minimum(_RHO + delta, np.pi))
        return whole, zero

    def open(self, nodes: np.ndarray) -> None:
        """Build the children of the (non-terminal) nodes that do not have them yet."""
        todo = np.unique(nodes[~self.node_built[nodes]])
        if not len(todo):
            return
        c_start, c_count, n_children = self._split(self.node_start[todo], self.node_count[todo])
        ids = self._add(c_start, c_count)
        self.node_child_first[todo] = ids[0] + np.concatenate([[0], np.cumsum(n_children)[:-1]])
        self.node_child_count[todo] = n_children
        self.node_built[todo] = True

    def values(self, directions: np.ndarray) -> np.ndarray:
        """(N,) exact objective at unit directions (N, 3), by descending the tree: a node whose
        terms keep one sign (and one side of their 1° caps) at u adds |S·u|; the others are opened,
        and the terms of terminal ones summed one by one."""
        m = len(directions)
        if m * len(self.dirs) <= 1 << 16:
            return _objective(self.dirs, self.w, directions, self.flat)
        out = np.zeros(m)
        pts = np.repeat(np.arange(m), len(self.roots))
        nodes = np.tile(self.roots, m)
        while len(nodes):
            u = directions[pts]
            whole, zero = self.node_sides(nodes, u)
            if whole.any():
                val = np.abs(np.einsum("ij,ij->i", self.node_s[nodes[whole]], u[whole]))
                out += np.bincount(pts[whole], weights=val, minlength=m)
            rest = ~whole & ~zero
            nodes, pts = nodes[rest], pts[rest]
            term = self.node_terminal[nodes]
            if term.any():
                tn, tp = nodes[term], pts[term]
                cnt = self.node_count[tn]
                e = np.cumsum(cnt)
                tm = np.repeat(self.node_start[tn] - (e - cnt), cnt) + np.arange(e[-1])
                tq = np.repeat(tp, cnt)
                dots = np.abs(np.einsum("ij,ij->i", self.dirs[tm], directions[tq]))
                if self.flat:
                    dots[dots >= _COS_FLAT] = 0.0
                out += np.bincount(tq, weights=self.w[tm] * dots, minlength=m)
            nodes, pts = nodes[~term], pts[~term]
            if not len(nodes):
                break
            self.open(nodes)
            cnt = self.node_child_count[nodes]
            e = np.cumsum(cnt)
            pts = np.repeat(pts, cnt)
            nodes = np.repeat(self.node_child_first[nodes] - (e - cnt), cnt) + np.arange(e[-1])
        return out


def _bit_length(x: np.ndarray) -> np.ndarray:
    """Number of significant bits of each uint64 (0 for 0)."""
    x = x.copy()
    n = np.zeros(len(x), dtype=np.int64)
    for step in (32, 16, 8, 4, 2, 1):
        big = (x >> np.uint64(step)) != 0
        n += big * step
        x = np.where(big, x >> np.uint64(step), x)
    return n + (x != 0)


def _spread_bits(x: np.ndarray) -> np.ndarray:
    """Interleave zeros between the low 32 bits of x (uint64): bit i goes to bit 2i."""
    x = x & np.uint64(0x00000000FFFFFFFF)
    x = (x | (x << np.uint64(16))) & np.uint64(0x0000FFFF0000FFFF)
    x = (x | (x << np.uint64(8))) & np.uint64(0x00FF00FF00FF00FF)
    x = (x | (x << np.uint64(4))) & np.uint64(0x0F0F0F0F0F0F0F0F)
    x = (x | (x << np.uint64(2))) & np.uint64(0x3333333333333333)
    x = (x | (x << np.uint64(1))) & np.uint64(0x5555555555555555)
    return x


def _local_values(points, gfar, nd, wt, flat) -> np.ndarray:
    """Objective at points inside a cell from its linear far part and its active terms."""
    dots = np.abs(points @ nd.T)
    if flat:
        dots[dots >= _COS_FLAT] = 0.0
    return points @ gfar + dots @ wt


def _classify_terms(nd, wt, c, r, flat):
    """Split a cell's terms (N, 3), (N,) exactly: (far linear sum (3,), active mask (N,))."""
    d = nd @ c
    ad = np.abs(d)
    cross = ad <= math.sin(r)
    if flat:
        near = ad >= math.cos(_RHO + r)
        inside = ad >= (math.cos(_RHO - r) if r < _RHO else 2.0)
        far = ~(cross | near)
        active = cross | (near & ~inside)
    else:
        far = ~cross
        active = cross
    gfar = (np.sign(d[far]) * wt[far]) @ nd[far] if far.any() else np.zeros(3)
    return gfar, active


def _leaf_candidates(nd, wt, flat, rho_in, face, s0, t0, h, c, r, gfar) -> np.ndarray | None:
    """(N, 3) every point where the minimum over the cell can be (see module docstring), inside it;
    None when there are too many to evaluate (the cell must be split instead).

    nd (N, 3), wt (N,): the cell's active terms; gfar (3,): the linear sum of all the others."""
    d = nd @ c
    ad = np.abs(d)
    if flat:
        small = ad >= math.cos(_RHO + r) - 1e-12
    else:
        small = np.zeros(len(nd), dtype=bool)
    great = nd[~small]
    out = []
    if len(great) >= 2:
        i, k = np.triu_indices(len(great), 1)
        kept = []
        for start in range(0, len(i), _PAIR_BLOCK):  # blocks bound the memory of many circles
            v = np.cross(great[i[start : start + _PAIR_BLOCK]], great[k[start : start + _PAIR_BLOCK]])
            nv = np.sqrt(np.einsum("ij,ij->i", v, v))
            ok = nv > 1e-13
            v = v[ok] / nv[ok, None]
            v *= np.where(v @ c < 0.0, -1.0, 1.0)[:, None]
            kept.append(v[_inside_cell(v, face, s0, t0, h)])
        v = np.vstack(kept)
        if len(v) > 1024:  # many circles through few points: evaluate each point once
            q = np.round(v, 13)
            o = np.lexsort((q[:, 2], q[:, 1], q[:, 0]))
            q = q[o]
            first = np.ones(len(q), dtype=bool)
            first[1:] = np.any(q[1:] != q[:-1], axis=1)
            v = v[o[first]]
        if len(v) * len(nd) > _LEAF_EVALUATIONS:
            return None
        out.append(v)
    if flat and small.any():
        m = np.sign(d[small])[:, None] * nd[small]
        c0, s0r = math.cos(rho_in), math.sin(rho_in)
        out.append(m)
        edges = _edge_normals(face, s0, t0, h)
        cut = np.vstack([great, edges]) if len(great) else edges
        gs, gs_ok = _small_great(m, cut, c0)  # (S, G+4, 2, 3)
        n_great = len(great)
        out.append(gs[:, :n_great][gs_ok[:, :n_great]].reshape(-1, 3))
        si, sk, ss, ss_ok = _small_small(m, c0)
        out.append(ss[ss_ok].reshape(-1, 3))
        # stationary points of the arcs of each small circle, one per arc between breakpoints
        for j in range(len(m)):
            mj = m[j]
            a = np.cross(mj, [1.0, 0.0, 0.0] if abs(mj[0]) < 0.9 else [0.0, 1.0, 0.0])
            a /= np.linalg.norm(a)
            b = np.cross(mj, a)
            sel = (si == j) | (sk == j)
            bp = np.vstack([gs[j][gs_ok[j]].reshape(-1, 3), ss[sel][ss_ok[sel]].reshape(-1, 3)])
            if len(bp):
                phi = np.sort(np.arctan2(bp @ b, bp @ a))
                mids = 0.5 * (phi + np.append(phi[1:], phi[0] + 2.0 * np.pi))
            else:
                mids = np.array([0.0])
            samples = c0 * mj + s0r * (np.cos(mids)[:, None] * a + np.sin(mids)[:, None] * b)
            samples = samples[_inside_cell(samples, face, s0, t0, h)]
            if not len(samples):
                continue
            dots = samples @ nd.T
            active = np.abs(dots) < _COS_FLAT
            grad = gfar + (np.sign(dots) * active * wt) @ nd
            tang = grad - np.outer(grad @ mj, mj)
            tn = np.linalg.norm(tang, axis=1)
            ok = tn > 1e-300
            out.append(c0 * mj - s0r * tang[ok] / tn[ok, None])
    if not out:
        return np.zeros((0, 3))
    pts = np.vstack(out)
    pts = pts / np.linalg.norm(pts, axis=1)[:, None]
    flip = pts @ c < 0.0
    pts[flip] *= -1.0
    return pts[_inside_cell(pts, face, s0, t0, h)]


def _abs_sums(v: np.ndarray, d: np.ndarray) -> np.ndarray:
    """(R,) Σ_k |v_k·d_r| for plane vectors v (T, 2) and directions d (R, 2), in O((T + R) log T).

    Folded to one half-plane (|v·d| does not see v's sign) and sorted by angle ψ ∈ [0, π), the v_k
    with v_k·d > 0 are those on one side of ψ = β, β = (angle of d + π/2) mod π, so the sum is
    |(2·Σ_{ψ_k < β} v_k − Σ_k v_k)·d|."""
    if len(v) <= 32:
        return np.abs(d @ v.T).sum(axis=1) if len(v) else np.zeros(len(d))
    v = np.where(((v[:, 1] < 0.0) | ((v[:, 1] == 0.0) & (v[:, 0] < 0.0)))[:, None], -v, v)
    psi = np.arctan2(v[:, 1], v[:, 0])
    order = np.argsort(psi, kind="stable")
    prefix = np.vstack([np.zeros((1, 2)), np.cumsum(v[order], axis=0)])
    beta = np.mod(np.arctan2(d[:, 1], d[:, 0]) + 0.5 * np.pi, np.pi)
    side = 2.0 * prefix[np.searchsorted(psi[order], beta)] - prefix[-1]
    return np.abs(np.einsum("ij,ij->i", side, d))


def _planar_leaf(nd, wt, gfar, c, r, face, s0, t0, h):
    """Minimum over a small cell of h(u) = gfar·u + Σ_k wt_k |nd_k·u| ≥ 0 (its terms (N, 3), (N,)
    all great circles: no 1° circle touches the cell), by a walk in the tangent plane at c.

    With u = (c + x)/|c + x|, x = x1·e1 + x2·e2 ⊥ c: H(x) = h(c + x) is convex and piecewise linear
    (its kinks are the lines nd_k·(c + x) = 0), the cell is a convex quadrilateral P (great circles
    are lines), and h(u) = H(x)/|c + x| with 1 ≤ |c + x| ≤ sec r. The walk goes from x = 0 along the
    ray of steepest descent among: both ways along every line through x (the cell's edges too) and
    8 fixed directions 45° apart; on each ray to the minimum of H (the breakpoint where the
    derivative turns ≥ 0, or P's edge). It stops at an x where no such ray descends: H is linear on
    each sector between consecutive rays, so x is then the minimum of H over P (up to 1e-12 of H's
    slope per unit length, and lines closer than _PLANAR_TIGHT to x taken as through it, both in the
    bound). Every u in the cell has h(u) ≥ min_P H·cos r, and u* = (c + x)/|c + x| has h(u*) ≤ H(x).
    Sharper: when H rises from x at least at rate κ > 0 in every direction (the smallest derivative
    over the rays: between two rays ≤ 45° apart it is at least the smaller end's), a point v of the
    cell with h(v) < h(u*) ≤ H(x) has H(v) ≤ h(v)·sec r < H(x)·sec r, so |v − x| < ρ =
    H(x)(sec r − 1)/κ, and h(v) ≥ H(x)/√(1 + (|x| + ρ)²): for a sharp minimum the bound is within
    ~|x|·ρ ≈ r³·H/κ of h(u*), far below the search's tie tolerance.

    Returns (u* (3,), a lower bound of h over the cell, steps), or None when the walk does not end
    within _PLANAR_STEPS steps (the cell is then enumerated or split instead).
    """
    helper = np.array([1.0, 0.0, 0.0]) if abs(c[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(c, helper)
    e1 /= np.linalg.norm(e1)
    frame = np.stack([e1, np.cross(c, e1)], axis=1)  # (3, 2)
    a, b = nd @ c, nd @ frame  # H(x) = gfar·c + gam·x + Σ w |a + b·x|
    bn = np.sqrt(np.einsum("ij,ij->i", b, b))
    gam = gfar @ frame
    edges = _edge_normals(face, s0, t0, h) * np.array([1.0, -1.0, 1.0, -1.0])[:, None]  # inside: ≥ 0
    ea, eb = edges @ c, edges @ frame
    ebn = np.sqrt(np.einsum("ij,ij->i", eb, eb))
    tol = 1e-12 * (math.hypot(gam[0], gam[1]) + float(wt @ bn))
    x = np.zeros(2)
    for step in range(_PLANAR_STEPS):
        alpha = a + b @ x
        tight = np.abs(alpha) <= _PLANAR_TIGHT * bn
        ev = ea + eb @ x
        etight = ev <= _PLANAR_TIGHT * ebn
        ln = np.vstack([b[tight] / bn[tight, None], eb[etight] / ebn[etight, None]])
        along = np.stack([-ln[:, 1], ln[:, 0]], axis=1)
        rays = np.vstack([along, -along, _COMPASS])
        n_line = 2 * len(along)
        # H'(x; d) = (gam + Σ_{not tight} w sign(α) b)·d + Σ_{tight} w |b·d|
        deriv = rays @ (gam + (wt * np.where(tight, 0.0, np.sign(alpha))) @ b) + _abs_sums(wt[tight, None] * b[tight], rays)
        if etight.any():  # rays leaving the cell do not count
            deriv[np.any(rays @ eb[etight].T < -1e-12 * ebn[etight], axis=1)] = np.inf
        j = int(np.argmin(deriv[:n_line])) if n_line else 0
        if not (n_line and deriv[j] < -tol):  # prefer moving along a line (to a vertex)
            j = int(np.argmin(deriv))
            if deriv[j] >= -tol:
                break
        d = rays[j]
        beta = b @ d
        ahead = ~tight & (alpha * beta < 0.0)
        tau = -alpha[ahead] / beta[ahead]
        order = np.argsort(tau, kind="stable")
        slope = deriv[j] + np.cumsum(2.0 * wt[ahead][order] * np.abs(beta[ahead][order]))
        k = int(np.searchsorted(slope, 0.0, side="left"))
        t = float(tau[order[k]]) if k < len(order) else math.inf
        ebd = eb @ d
        out = (ebd < 0.0) & ~etight  # the rays kept run along the tight edges (to 1e-12)
        if out.any():
            t = min(t, float(np.min(ev[out] / -ebd[out])))
        if not (0.0 < t < math.inf):
            return None
        x = x + t * d
    else:
        return None
    p = c + frame @ x
    value = float(gfar @ p + wt @ np.abs(nd @ p))
    slack = 2.0 * _PLANAR_TIGHT * float(wt[tight] @ bn[tight]) + 1.1 * tol * 2.0 * math.tan(r)
    lower = value - slack  # min over P of H; h = H/|c + x| ≥ it·cos r when it is ≥ 0 (h ≥ 0: f's terms)
    if lower <= 0.0:
        return _snapped(p / np.linalg.norm(p)), lower, step
    lower *= math.cos(r)
    kappa = float(np.min(deriv)) - tol  # H rises at least this fast from x, in every direction into P
    if kappa > 0.0:  # a point beating u* has H(v) < value·sec r, so |v − x| < rho
        rho = (value * (1.0 / math.cos(r) - 1.0) + slack) / kappa
        reach = min(math.hypot(x[0], x[1]) + rho, math.tan(r))
        lower = max(lower, (value - slack) / math.sqrt(1.0 + reach * reach))
    return _snapped(p / np.linalg.norm(p)), lower, step


def _snapped(u: np.ndarray) -> np.ndarray:
    """Unit u with components below 1e-15 set to 0: a point the walk reaches at an axis (a cell
    corner) comes out as that axis exactly, whose (θx, θy) do not depend on the sign of rounding."""
    small = np.abs(u) < 1e-15
    if not small.any():
        return u
    u = np.where(small, 0.0, u)
    return u / np.linalg.norm(u)


def _classify_nodes(prob: _Problem, cell_of, nodes, c, r, m):
    """Classify (cell, node) pairs, opening nodes wider than their cell.

    Returns (linear far sums (m, 3), kept pairs (cells, nodes) sorted by cell, per-cell upper
    bounds of the active terms crossing by a great circle / by a 1° circle, pairs classified)."""
    flat = prob.flat
    gfar = np.zeros((m, 3))
    kept_cell, kept_node, kept_great = [], [], []
    work = 0
    while len(nodes):
        work += len(nodes)
        ctr = prob.node_centre[nodes]
        cc = c[cell_of]
        d = ctr[:, 0] * cc[:, 0] + ctr[:, 1] * cc[:, 1] + ctr[:, 2] * cc[:, 2]
        ad = np.abs(d)
        rr = r[cell_of]
        R = rr + prob.node_delta[nodes]
        great = (R >= 0.5 * np.pi) | (ad <= np.sin(np.minimum(R, 0.5 * np.pi)))
        far = ~great
        if flat:
            far &= (R + _RHO < np.pi) & (ad < np.cos(np.minimum(R + _RHO, np.pi)))
            inside = (R < _RHO) & (ad >= np.cos(np.maximum(_RHO - R, 0.0)))
            active = ~far & ~inside
        else:
            active = great
        if far.any():
            fcell = cell_of[far]
            fs = np.sign(d[far])[:, None] * prob.node_s[nodes[far]]
            for axis in range(3):
                gfar[:, axis] += np.bincount(fcell, weights=fs[:, axis], minlength=m)
        nd_act = nodes[active]
        opening = ~prob.node_terminal[nd_act] & (prob.node_delta[nd_act] > rr[active])
        keep = ~opening
        kept_cell.append(cell_of[active][keep])
        kept_node.append(nd_act[keep])
        kept_great.append(great[active][keep])
        op_nodes = nd_act[opening]
        if not len(op_nodes):
            break
        prob.open(op_nodes)
        cnt = prob.node_child_count[op_nodes]
        cell_of = np.repeat(cell_of[active][opening], cnt)
        first = np.repeat(prob.node_child_first[op_nodes], cnt)
        ends = np.cumsum(cnt)
        nodes = first + np.arange(ends[-1]) - np.repeat(ends - cnt, cnt)
    cells = np.concatenate(kept_cell)
    nodes = np.concatenate(kept_node)
    great = np.concatenate(kept_great)
    order = np.argsort(cells, kind="stable")
    cells, nodes, great = cells[order], nodes[order], great[order]
    tc = prob.node_count[nodes].astype(np.float64)
    n_great = np.bincount(cells, weights=tc * great, minlength=m)
    n_small = np.bincount(cells, weights=tc * ~great, minlength=m)
    return gfar, cells, nodes, n_great, n_small, work


def _centre_values(prob: _Problem, idx, c, gfar, nodes, off) -> np.ndarray:
    """Exact objective at the centres of cells `idx`, from their linear part and active nodes.

    A node whose terms all keep one sign (and one side of their 1° caps) at the centre adds |S·c|;
    the others are summed term by term."""
    lengths = off[idx + 1] - off[idx]
    ends = np.cumsum(lengths)
    pos = np.repeat(off[idx] - (ends - lengths), lengths) + np.arange(ends[-1] if len(ends) else 0)
    nn = nodes[pos]
    which = np.repeat(np.arange(len(idx)), lengths)
    cc = c[idx][which]
    whole, zero = prob.node_sides(nn, cc)
    value = np.where(whole, np.abs(np.einsum("ij,ij->i", prob.node_s[nn], cc)), 0.0)
    out = np.einsum("ij,ij->i", gfar[idx], c[idx]) + np.bincount(which, weights=value, minlength=len(idx))
    split = ~whole & ~zero
    if split.any():
        sn = nn[split]
        cnt = prob.node_count[sn]
        e = np.cumsum(cnt)
        tm = np.repeat(prob.node_start[sn] - (e - cnt), cnt) + np.arange(e[-1])
        tw = np.repeat(which[split], cnt)
        dots = np.abs(np.einsum("ij,ij->i", prob.dirs[tm], c[idx][tw]))
        if prob.flat:
            dots[dots >= _COS_FLAT] = 0.0
        out += np.bincount(tw, weights=prob.w[tm] * dots, minlength=len(idx))
    return out


@dataclass
class _SearchResult:
    best_value: float
    best_direction: np.ndarray
    lower: float  # proven lower bound of the merged objective's global minimum
    complete: bool  # False when the work budget ran out
    cand_dirs: np.ndarray
    cand_vals: np.ndarray
    cells: int
    leaves: int
    work: int


def _seed_candidates(prob: _Problem) -> np.ndarray:
    """A few directions to start the incumbent: axes, the heaviest normals and their crossings,
    and the null directions when the normals do not span 3-space."""
    dirs, w = prob.dirs, prob.w
    cands = [np.eye(3)]
    top = np.argsort(-w, kind="stable")[:8]
    cands.append(dirs[top])
    if len(top) >= 2:
        i, k = np.triu_indices(len(top), 1)
        v = np.cross(dirs[top[i]], dirs[top[k]])
        nv = np.linalg.norm(v, axis=1)
        cands.append(v[nv > 1e-9] / nv[nv > 1e-9, None])
    gram = dirs.T @ (dirs * w[:, None])
    vals, vecs = np.linalg.eigh(gram)
    if vals[0] <= 1e-12 * max(vals[2], 1e-300):
        cands.append(vecs[:, :1].T)
        if vals[1] <= 1e-12 * max(vals[2], 1e-300):
            cands.append(vecs[:, 1:2].T)
            cands.append(((vecs[:, 0] + vecs[:, 1]) / math.sqrt(2.0))[None, :])
    return np.vstack(cands)


def _exact_search(prob: _Problem, alt_tol: float) -> _SearchResult:
    flat = prob.flat
    eps = 1e-12 * prob.total
    alt_rad = math.radians(ALTERNATIVE_MERGE_DEG)
    cos_alt = math.cos(alt_rad)

    seeds = _seed_candidates(prob)
    # a few dozen directions: one dense pass is cheaper than building the tree's nodes for them
    dense = len(seeds) * len(prob.dirs) <= 4 * _CHUNK
    seed_vals = _objective(prob.dirs, prob.w, seeds, flat) if dense else prob.values(seeds)
    i0 = int(np.argmin(seed_vals))
    best, best_dir = float(seed_vals[i0]), seeds[i0].copy()
    cand_dirs, cand_vals = [seeds], [seed_vals]

    def threshold():
        return best * (1.0 + alt_tol) + eps

    n0 = _ROOT_SPLIT
    grid = np.arange(n0) * (2.0 / n0) - 1.0
    face = np.repeat(np.arange(3), n0 * n0)
    s0 = np.tile(np.repeat(grid, n0), 3)
    t0 = np.tile(np.tile(grid, n0), 3)
    h = np.full(len(face), 2.0 / n0)
    parent_gfar = np.zeros((len(face), 3))
    parent_great = np.full(len(face), np.inf)
    pair_cells = np.repeat(np.arange(len(face)), len(prob.roots))
    pair_nodes = np.tile(prob.roots, len(face))

    unresolved_lower = math.inf
    complete = True
    n_cells = n_leaves = work = 0
    reps = np.zeros((0, 3))

    while len(face):
        m = len(face)
        n_cells += m
        c, r = _cell_geometry(face, s0, t0, h)
        gfar, cells, nodes, n_great, n_small, w_level = _classify_nodes(prob, pair_cells, pair_nodes, c, r, m)
        work += w_level
        gfar += parent_gfar
        off = np.concatenate([[0], np.cumsum(np.bincount(cells, minlength=m))])
        lb = np.maximum(_cap_min_linear(gfar, c, r), 0.0)

        # incumbent: the exact value at the centres of the most promising cells
        probe = np.argsort(lb, kind="stable")[:4]
        probe_vals = _centre_values(prob, probe, c, gfar, nodes, off)
        j = int(np.argmin(probe_vals))
        if probe_vals[j] < best:
            best, best_dir = float(probe_vals[j]), c[probe[j]].copy()
        cand_dirs.append(c[probe])
        cand_vals.append(probe_vals)

        thr = threshold()
        live = lb < best - eps
        alt = ~live & (lb <= thr)
        if len(reps) >= MAX_ALTERNATIVES:
            alt[:] = False
        if alt.any() and len(reps):
            idx = np.nonzero(alt)[0]
            close = np.max(np.abs(c[idx] @ reps.T), axis=1)
            covered = (r[idx] < alt_rad) & (close >= np.cos(np.maximum(alt_rad - r[idx], 0.0)))
            alt[idx[covered]] = False
        # many great circles through (almost) one point: their count stops falling as cells shrink,
        # and their vertices coincide, so enumerating them is cheap after all
        concurrent = (r < _TINY_RADIUS) & (n_great >= 0.9 * parent_great) & (n_great <= _LEAF_GREAT_TINY)
        # or, this small, solved as a convex problem in the tangent plane (_planar_leaf)
        planar = (r <= _PLANAR_RADIUS) & (n_great > _LEAF_GREAT)
        leafable = ((n_great <= _LEAF_GREAT) | concurrent | planar) & (n_small <= _LEAF_SMALL)
        to_leaf = (live | alt) & leafable
        stuck = live & ~leafable & (r < _MIN_RADIUS)
        if stuck.any():
            unresolved_lower = min(unresolved_lower, float(lb[stuck].min()))
        dropped_alt = alt & ~leafable & (r < _ALT_MIN_RADIUS)
        if dropped_alt.any():  # too small to split for an alternative: its centre stands for it
            idx = np.nonzero(dropped_alt)[0]
            cand_dirs.append(c[idx])
            cand_vals.append(_centre_values(prob, idx, c, gfar, nodes, off))
        split = (live & ~leafable & ~stuck) | (alt & ~leafable & ~dropped_alt)

        leaves = np.nonzero(to_leaf)[0]
        leaves = leaves[np.argsort(lb[leaves], kind="stable")]  # most promising first
        out_of_budget = False
        for pos, i in enumerate(leaves):
            if work > _WORK_BUDGET:  # the rest stay unresolved
                rest = leaves[pos:]
                rest = rest[live[rest]]
                if len(rest):
                    complete = False
                    unresolved_lower = min(unresolved_lower, float(lb[rest].min()))
                out_of_budget = True
                break
            n_leaves += 1
            nn = nodes[off[i] : off[i + 1]]
            cnt = prob.node_count[nn]
            ends = np.cumsum(cnt)
            tm = np.repeat(prob.node_start[nn], cnt) + np.arange(ends[-1] if len(ends) else 0) - np.repeat(ends - cnt, cnt)
            nd, wt = prob.dirs[tm], prob.w[tm]
            g_extra, act = _classify_terms(nd, wt, c[i], r[i], flat)
            g_leaf = gfar[i] + g_extra
            nd, wt = nd[act], wt[act]
            pts = solved = None
            if planar[i] and len(nd) > _LEAF_GREAT and not (flat and np.any(np.abs(nd @ c[i]) >= math.cos(_RHO + r[i]) - 1e-12)):
                solved = _planar_leaf(nd, wt, g_leaf, c[i], r[i], int(face[i]), s0[i], t0[i], h[i])
                if solved is not None:
                    work += _LEAF_OVERHEAD + (solved[2] + 1) * len(nd) // 4
                    gap = float(_local_values(solved[0][None, :], g_leaf, nd, wt, flat)[0]) - solved[1]
                    if r[i] <= _TINY_RADIUS or gap <= eps or solved[1] >= best - eps:  # else: split it
                        pts = solved[0][None, :]
                        # the cell's minimum is known to within the gap: it goes into error_bound
                        unresolved_lower = min(unresolved_lower, max(float(lb[i]), solved[1]))
                    else:
                        solved = None
            if pts is None and (concurrent[i] or n_great[i] <= _LEAF_GREAT):
                pts = _leaf_candidates(nd, wt, flat, prob.rho_in, int(face[i]), s0[i], t0[i], h[i], c[i], r[i], g_leaf)
            if pts is None:  # too many vertices inside: split it after all (or give up below the radius floor)
                if r[i] >= _MIN_RADIUS:
                    split[i] = True
                elif live[i]:
                    unresolved_lower = min(unresolved_lower, float(lb[i]))
                continue
            if not len(pts):
                continue
            vals = _local_values(pts, g_leaf, nd, wt, flat)
            if solved is None:
                work += _LEAF_OVERHEAD + len(nd) * (len(nd) // 2 + len(pts)) // _LEAF_WORK_DIVISOR
            if flat and solved is None:  # each 1° circle costs a few more numpy calls
                work += _LEAF_OVERHEAD * int(np.count_nonzero(np.abs(nd @ c[i]) >= math.cos(_RHO + r[i])))
            k = int(np.argmin(vals))
            if vals[k] < best:
                best, best_dir = float(vals[k]), pts[k].copy()
            if r[i] < 0.5 * alt_rad:  # a small cell holds one alternative at most: its best point
                if vals[k] <= threshold():
                    cand_dirs.append(pts[k : k + 1])
                    cand_vals.append(vals[k : k + 1])
            else:
                good = vals <= threshold()
                if good.any():
                    kd, kv = _thin(pts[good], vals[good], 0.5 * alt_rad)
                    cand_dirs.append(kd)
                    cand_vals.append(kv)

        # alternatives found so far (one per 0.5°, the best ones), to stop exploring around them
        reps, rep_vals = _cluster(np.vstack(cand_dirs), np.concatenate(cand_vals), threshold(), cos_alt, 4 * MAX_ALTERNATIVES)
        cand_dirs, cand_vals = [reps], [rep_vals]

        # split the rest, re-checked against the incumbent the leaves may have improved
        split &= (lb < best - eps) | ((lb <= threshold()) & ~dropped_alt)
        sel = np.nonzero(split)[0]
        if out_of_budget:
            live_left = sel[lb[sel] < best - eps]
            if len(live_left):
                complete = False
                unresolved_lower = min(unresolved_lower, float(lb[live_left].min()))
            break
        if not len(sel):
            break
        lengths = off[sel + 1] - off[sel]
        if work + 4 * int(lengths.sum()) > _WORK_BUDGET:
            live_left = sel[lb[sel] < best - eps]
            if len(live_left):
                complete = False
                unresolved_lower = min(unresolved_lower, float(lb[live_left].min()))
            break

        # children: 4 per cell, each inheriting its parent's active nodes and linear part
        hh = np.repeat(0.5 * h[sel], 4)
        face = np.repeat(face[sel], 4)
        s0 = np.repeat(s0[sel], 4) + np.tile([0.0, 1.0, 0.0, 1.0], len(sel)) * hh
        t0 = np.repeat(t0[sel], 4) + np.tile([0.0, 0.0, 1.0, 1.0], len(sel)) * hh
        h = hh
        parent_gfar = np.repeat(gfar[sel], 4, axis=0)
        parent_great = np.repeat(n_great[sel], 4)
        child_len = np.repeat(lengths, 4)
        src_start = np.repeat(off[sel], 4)
        ends = np.cumsum(child_len)
        gather = np.repeat(src_start - (ends - child_len), child_len) + np.arange(ends[-1] if len(ends) else 0)
        pair_nodes = nodes[gather]
        pair_cells = np.repeat(np.arange(len(face)), child_len)

    return _SearchResult(
        best_value=best,
        best_direction=best_dir,
        lower=min(best, unresolved_lower),
        complete=complete,
        cand_dirs=np.vstack(cand_dirs),
        cand_vals=np.concatenate(cand_vals),
        cells=n_cells,
        leaves=n_leaves,
        work=work,
    )


def _thin(dirs: np.ndarray, vals: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """The best candidate of each grid box of side `step` (directions up to sign)."""
    if len(dirs) <= 1:
        return dirs, vals
    big = np.argmax(np.abs(dirs), axis=1)
    signed = dirs * np.sign(dirs[np.arange(len(dirs)), big])[:, None]
    key = np.floor(signed / step).astype(np.int64)
    order = np.lexsort((vals, key[:, 2], key[:, 1], key[:, 0]))
    ks = key[order]
    first = np.ones(len(order), dtype=bool)
    first[1:] = np.any(ks[1:] != ks[:-1], axis=1)
    keep = order[first]
    return dirs[keep], vals[keep]


def _cluster(dirs: np.ndarray, vals: np.ndarray, thr: float, cos_merge: float, limit: int) -> tuple[np.ndarray, np.ndarray]:
    """Greedy clustering up to sign: the best candidate ≤ thr, then the best one farther than the
    merge angle from all kept ones, ...; at most `limit`. Returns (directions (R, 3), values (R,))."""
    good = vals <= thr
    dirs, vals = dirs[good], vals[good]
    if len(dirs) > 16 * limit:  # keep the cost O(limit · N) small: one per quarter merge angle first
        dirs, vals = _thin(dirs, vals, 0.5 * math.acos(min(1.0, cos_merge)))
    order = np.lexsort((dirs[:, 2], dirs[:, 1], dirs[:, 0], vals))
    dirs, vals = dirs[order], vals[order]
    kept = []
    alive = np.ones(len(dirs), dtype=bool)
    start = 0
    while len(kept) < limit:
        rest = np.nonzero(alive[start:])[0]
        if not len(rest):
            break
        i = start + int(rest[0])
        kept.append(i)
        alive[i] = False
        alive[i + 1 :] &= np.abs(dirs[i + 1 :] @ dirs[i]) < cos_merge
        start = i + 1
    return dirs[kept], vals[kept]


# ---------------------------------------------------------------------------------------------
# The paper's GA
# ---------------------------------------------------------------------------------------------


def _ga_search(prob: _Problem, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Run the GA; returns (every evaluated (θx, θy) (N, 2), their objective values (N,))."""
    pop = GA_POPULATION

    def evaluate(x):
        return prob.values(direction_for_angles(x[:, 0], x[:, 1]))

    x = rng.uniform(0.0, 180.0, size=(pop, 2))
    x[0] = 0.0  # the part as given is one individual, so the GA never returns worse than no turn at all
    f = evaluate(x)
    seen_x, seen_f = [x], [f]
    n_children = pop - GA_ELITES
    n_pairs = (n_children + 1) // 2
    for _ in range(GA_GENERATIONS):
        order = np.argsort(f, kind="stable")
        elites, elite_f = x[order[:GA_ELITES]], f[order[:GA_ELITES]]
        contenders = rng.integers(0, pop, size=(2 * n_pairs, 2))
        winners = contenders[np.arange(2 * n_pairs), np.argmin(f[contenders], axis=1)]
        p1, p2 = x[winners[0::2]], x[winners[1::2]]
        lo, hi = np.minimum(p1, p2), np.maximum(p1, p2)
        span = hi - lo
        c1 = rng.uniform(lo - GA_BLX_ALPHA * span, hi + GA_BLX_ALPHA * span)
        c2 = rng.uniform(lo - GA_BLX_ALPHA * span, hi + GA_BLX_ALPHA * span)
        cross = (rng.random(n_pairs) < GA_CROSSOVER)[:, None]
        children = np.vstack([np.where(cross, c1, p1), np.where(cross, c2, p2)])[:n_children]
        mutate = rng.random(children.shape) < GA_MUTATION
        children = children + mutate * rng.normal(0.0, GA_MUTATION_SIGMA, size=children.shape)
        children = np.clip(children, 0.0, 180.0)
        child_f = evaluate(children)
        x = np.vstack([elites, children])
        f = np.concatenate([elite_f, child_f])
        seen_x.append(children)
        seen_f.append(child_f)
    return np.vstack(seen_x), np.concatenate(seen_f)


# ---------------------------------------------------------------------------------------------
# Driver
# ---------------------------------------------------------------------------------------------


def _alternative(direction: np.ndarray, value: float) -> Alternative:
    """The Alternative of an axis: of ±direction, the sign whose (θx, θy) ∈ [0°, 180°]² is
    lexicographically smallest (so +Z gives (0°, 0°), and ±Y gives (90°, 0°) with (90°, 180°) as
    antipode_angles)."""
    reachable = sorted(
        (a for a in (angles_for_direction(direction), angles_for_direction(-np.asarray(direction))) if not a.flipped),
        key=lambda a: (a.theta_x, a.theta_y),
    )
    main = reachable[0]
    antipode = (reachable[1].theta_x, reachable[1].theta_y) if len(reachable) == 2 else None
    u = direction_for_angles(main.theta_x, main.theta_y)
    return Alternative(main.theta_x, main.theta_y, u, float(value), antipode)


def _alternatives(unit, weight, flat, half_d, dirs, vals, thr, alt_tol) -> tuple[list[Alternative], float]:
    """Cluster candidate directions, re-evaluate them on the facets, sort deterministically.

    Returns (alternatives, WVE at the original orientation u = e_z), both from one evaluation."""
    reps, _ = _cluster(dirs, vals, thr, math.cos(math.radians(ALTERNATIVE_MERGE_DEG)), MAX_ALTERNATIVES)
    alts = [_alternative(v, 0.0) for v in reps]
    us = np.array([a.build_direction for a in alts] + [[0.0, 0.0, 1.0]])
    true = half_d * _objective(unit, weight, us, flat)
    original = float(true[-1])
    true = true[:-1]
    best = float(true.min())
    floor = 1e-12 * half_d * float(weight.sum())
    keep = true <= best * (1.0 + alt_tol) + floor
    key = np.round((true - best) / (1e-9 * best + floor + 1e-300))  # ties: equal to ~1e-9
    thx = np.array([a.theta_x for a in alts])
    thy = np.array([a.theta_y for a in alts])
    order = [i for i in np.lexsort((thy, thx, key)) if keep[i]]
    alts = [Alternative(alts[i].theta_x, alts[i].theta_y, alts[i].build_direction, float(true[i]), alts[i].antipode_angles) for i in order]
    return alts, original


def optimize_orientation(
    normals,
    areas,
    coefficients,
    layer_thickness: float = 0.1,
    search: str = "exact",
    objective: str = "flat-aware",
    seed: int = 0,
    sigma1: float = 0.8,
    alternatives_tolerance: float = 1e-3,
    fixed: tuple[float, float] | None = None,
    merge_tolerance: float = MERGE_TOLERANCE,
) -> Orientation:
    """The build orientation minimising WVE (eq. 22/23) over all directions.

    normals (F, 3), areas (F,), coefficients (F,) (facet_coefficients); layer_thickness d, mm;
    search "exact" (certified branch-and-bound) or "ga" (the paper's GA, seeded by `seed`);
    objective "flat-aware" or "seed" (module docstring); sigma1 is recorded only;
    alternatives_tolerance: relative WVE margin of the reported alternatives; fixed: (θx, θy) in
    degrees to evaluate a given orientation instead of searching (search = "fixed", no alternatives,
    error_bound inf); merge_tolerance: normals equal after rounding to it are merged (0: only equal
    ones). Raises UserError for unknown search/objective names and bad d, σ1 or angles.
    """
    flat = _check_objective(objective)
    d = _check_thickness(layer_thickness)
    if search not in SEARCHES:
        raise UserError(f"unknown orientation search {search!r}; use one of {', '.join(SEARCHES)}")
    if not alternatives_tolerance >= 0.0:
        raise UserError(f"alternatives tolerance {alternatives_tolerance} must be ≥ 0")
    half_d = 0.5 * d
    unit, weight = _unit_terms(normals, areas, coefficients)

    def result(alts, wve_original, search_name, certified, error_bound):
        a0 = alts[0]
        return Orientation(
            theta_x=a0.theta_x,
            theta_y=a0.theta_y,
            rotation=rotation_matrix(a0.theta_x, a0.theta_y),
            build_direction=a0.build_direction,
            wve=a0.wve,
            wve_original=wve_original,
            search=search_name,
            objective=objective,
            layer_thickness=d,
            sigma1=float(sigma1),
            alternatives=tuple(alts),
            certified=certified,
            error_bound=error_bound,
        )

    if fixed is not None:
        tx, ty = (float(v) for v in fixed)
        if not (0.0 <= tx <= 180.0 and 0.0 <= ty <= 180.0):
            raise UserError(f"orientation ({tx}, {ty}) is outside [0°, 180°]²; give θx and θy in degrees")
        u = direction_for_angles(tx, ty)
        value, original = half_d * _objective(unit, weight, np.array([u, [0.0, 0.0, 1.0]]), flat)
        return result([Alternative(tx, ty, u, float(value))], float(original), "fixed", False, math.inf)

    dirs, merged, merge_error, max_shift = _merge(unit, weight, merge_tolerance)
    if len(dirs) == 0:  # nothing weighs: every orientation is optimal, keep the original
        return result([_alternative(np.array([0.0, 0.0, 1.0]), 0.0)], 0.0, search, True, 0.0)
    prob = _Problem(dirs, merged, flat, nudge=max(1e-10, 4.0 * max_shift))
    eps = 1e-12 * prob.total

    if search == "ga":
        angles, vals = _ga_search(prob, np.random.default_rng(seed))
        cand = direction_for_angles(angles[:, 0], angles[:, 1])
        thr = float(vals.min()) * (1.0 + alternatives_tolerance) + eps
        alts, original = _alternatives(unit, weight, flat, half_d, cand, vals, thr, alternatives_tolerance)
        return result(alts, original, "ga", False, math.inf)

    res = _exact_search(prob, alternatives_tolerance)
    thr = res.best_value * (1.0 + alternatives_tolerance) + eps
    alts, original = _alternatives(unit, weight, flat, half_d, res.cand_dirs, res.cand_vals, thr, alternatives_tolerance)
    # error bound: WVE(u) − a proven lower bound of the true minimum. Merging moves the seed objective
    # by at most merge_error; a point nudged into a 1° cap moves by at most total·nudge.
    slack = merge_error + prob.total * (_RHO - prob.rho_in if flat else 0.0) + eps
    error_bound = min(alts[0].wve, max(0.0, alts[0].wve - half_d * (res.lower - slack)))  # WVE ≥ 0
    closed = error_bound <= CERTIFY_RTOL * alts[0].wve + CERTIFY_ATOL * half_d * prob.total
    return result(alts, original, "exact", bool(res.complete and closed), float(error_bound))
