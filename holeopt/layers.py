"""Hole-aware layer table: thin layers where a hole's wall needs them, thick layers elsewhere.

Paper section 4 (eqs. 30–33) on the oriented mesh (part resting on z = 0, build direction +z):

* Inside the z-range [z_CH,min, z_CH,max] of each hole the layer height is the largest d with
  d · max|n_z| ≤ δmax over that hole's facets cut by the layer (eqs. 8, 31), clamped to
  [d_min, d_max] (eq. 32). Where holes overlap along z the smallest height wins (eq. 33); since
  min_i δ/max(F_i) = δ / max(∪F_i) this is the same rule applied to the union of the holes' facets.
* Every hole's z_min and z_max is a layer boundary: a layer that would cross one is cut to it
  (paper fig. 6). A zone's last layer thinner than d_min is redistributed over the last layers.
* The rest of the part is printed at d_max (rest="max", the paper) or by the same cusp rule over
  all facets (rest="cusp").
* Optionally every flat-face height is a layer boundary too (the flat-aware objective).

Conventions used throughout (documented once here):

* "Facets cut by a layer [z0, z1]": facets whose open z-range overlaps the open layer, by more than
  ``Z_EPS`` (a facet only touching the layer's bottom or top plane is not cut).
* Facets within ``FLAT_ANGLE_DEG`` (1°) of horizontal are ignored by the cusp rule and by
  `cusp_heights`: a flat facet is a layer boundary (a blind-hole bottom, a rim, a flat face), not a
  staircase, and would otherwise force d_min on every layer that touches it.
* The first layer has a fixed height (default ``DEFAULT_FIRST_LAYER`` = 0.2 mm clamped to
  [d_min, d_max]) for bed adhesion; it is exempt from the cusp rule and from [d_min, d_max].
* Zero-area facets (``mesh.valid`` False) are ignored.

How a layer height is found (exact, no iteration): per facet set the z-axis is cut into elementary
intervals at the facets' z endpoints and each interval keeps the largest |n_z| of the facets
covering it (built once with a vectorised segment tree). For a layer starting at p, an interval k
starting at e_k is cut by a layer of height d iff e_k < p + d, so the interval allows any
d ≤ max(e_k − p, δ/f_k); the largest admissible height is the minimum of that over the intervals in
[p, p + d_max] — the fixed point of "start at d_max and shrink until the facets in [p, p+d] pass".
(The e_k − p term is taken Z_EPS short, so a layer stopped by a facet ends on the facet's own z.)
The march is a Python loop over layers; each step is two searchsorted calls and one short slice.

How boundaries are met: the required boundaries (first-layer top, hole range ends, flat heights,
the part top) cut the part into zones, each marched greedily from its bottom. The greedy march
reaches the farthest point in the fewest layers, and from any start the layer tops reachable in k
layers form the interval [zs + k·d_min, G_k] (G_k = greedy), so a zone is feasible with heights in
[d_min, d_max] iff zs + k·d_min ≤ ze for the smallest k with G_k ≥ ze. If the greedy remainder is
below d_min, the last m+1 layers are re-split evenly (smallest m that passes the cusp check) or, as
a fallback, the layers are capped so that the tail is made of d_min layers. When a zone is
infeasible (two boundaries closer than d_min, or a zone whose layers are all forced to d_min and
whose length is not reachable) the lower-priority boundary is dropped — priority: the part's
ends and the first-layer top (never dropped) > flat heights (larger area first) > hole range ends
— and the zones on both sides merge. Dropping a hole range end loses nothing in accuracy: a
merged zone still applies the holes' cusp rule to every layer. Dropped flat heights are returned as
misalignments ``(z_wanted, z_got, area)``. A zone whose layers are all d_min (a fine hole's range) and whose
length is no multiple of d_min is made feasible by merging its last m + 1 layers into m (m ≤ 16): layers up
to FINE_STRETCH (1/16) thicker than d_min, on the fine holes' walls only, so that a blind hole's end or a flat
face stays a boundary instead of falling inside a layer (the bridge over a blind hole's end then no longer
prints up to a layer into the hole).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple, Sequence

import numpy as np

from holeopt.errors import UserError
from holeopt.mesh import Mesh

#: facets within this angle of horizontal are flat: layer boundaries, ignored by the cusp rule
FLAT_ANGLE_DEG = 1.0
#: flat facets closer than this in z are one flat height; boundaries closer than this are met
FLAT_CLUSTER_TOL = 1e-4
#: a facet is cut by a layer only if it overlaps it by more than this, mm
Z_EPS = 1e-6
#: uniform_layers merges a last layer thinner than this into the one below, mm
MIN_LAYER_EPSILON = 1e-3
#: default first layer height before clamping to [d_min, d_max], mm (the usual slicer default)
DEFAULT_FIRST_LAYER = 0.2
#: tolerance on layer heights and zone ends, mm
_TOL = 1e-9
#: how many last layers of a zone an even re-split may span before the capped fallback
_MAX_RESPLIT = 16
#: a fine hole's layers (d_min) may be this much thicker where a run of them must end on a boundary that is
#: no multiple of d_min away (_merged_tail: m + 1 layers as m, m ≤ _MAX_RESPLIT): 0.07 → at most 0.0744 mm
FINE_STRETCH = 1.0 / _MAX_RESPLIT
#: a layer table may have at most this many layers (part height / smallest layer height, checked before
#: planning): more is an STL in the wrong units or a layer height no printer makes, and would run for hours
MAX_LAYERS = 100_000


# --------------------------------------------------------------------------------------------
# data


@dataclass(frozen=True, eq=False)
class LayerReport:
    """What `hole_aware_layers` could not do, and what it worked from.

    Attributes:
        misaligned: ((z_wanted, z_got, area), ...) flat heights that are not a layer boundary (more than
            FLAT_CLUSTER_TOL from one): z_got is the nearest boundary, area the flat area (mm²) there.
        misaligned_hole_bounds: ((z_wanted, z_got, hole_index), ...) hole range ends that are not a
            boundary (dropped for a higher-priority boundary closer than d_min, or below the first layer).
        hole_ranges: (H, 2) [z_min, z_max] per hole (NaN rows for holes with no valid facet).
        exceptions: messages for the rare unavoidable breaks of the rules (see `hole_aware_layers`).
        first_layer_height: the first layer height used, mm.
        hole_points: per hole, (M, 2) XY of its wall's vertices (valid facets, oriented frame, mm): with
            `hole_ranges`, where each hole's walls are (gcodegen.combine keeps the layers whole there).
        cusp: the cusp height threshold δ the table was planned with, mm.
        rest: how the part away from the holes was planned: "max" (at d_max, whatever its slopes) or "cusp".
    """

    misaligned: tuple = ()
    misaligned_hole_bounds: tuple = ()
    hole_ranges: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    exceptions: tuple[str, ...] = ()
    first_layer_height: float = float("nan")
    hole_points: tuple = ()
    cusp: float = float("nan")
    rest: str = "max"


@dataclass(frozen=True, eq=False)
class LayerTable:
    """Layer table in the oriented frame (part resting on z = 0).

    Attributes:
        tops: (L,) float64 layer top z, strictly increasing; tops[-1] is the part height exactly.
        heights: (L,) float64 layer heights; bottoms = tops − heights, bottoms[0] == 0.
        report: `LayerReport` from `hole_aware_layers` (None for `uniform_layers`).
    """

    tops: np.ndarray
    heights: np.ndarray
    report: LayerReport | None = None

    def __post_init__(self):
        tops = np.array(self.tops, dtype=np.float64).reshape(-1)
        heights = np.array(self.heights, dtype=np.float64).reshape(-1)
        if tops.shape != heights.shape:
            raise ValueError(f"LayerTable: tops {tops.shape} and heights {heights.shape} differ in shape")
        if len(tops) and not (np.all(np.isfinite(tops)) and np.all(heights > 0)):
            raise ValueError("LayerTable: tops must be finite and heights positive")
        bottoms = np.concatenate([[0.0], tops[:-1]])
        if len(tops) and np.abs(tops - heights - bottoms).max() > 1e-9:
            raise ValueError("LayerTable: layers are not contiguous from z = 0 (tops − heights ≠ previous top)")
        tops.setflags(write=False)
        heights.setflags(write=False)
        object.__setattr__(self, "tops", tops)
        object.__setattr__(self, "heights", heights)

    @classmethod
    def from_tops(cls, tops, report: LayerReport | None = None) -> "LayerTable":
        """Table from (L,) increasing tops (first layer starts at 0)."""
        tops = np.asarray(tops, dtype=np.float64)
        return cls(tops, np.diff(tops, prepend=0.0), report)

    @property
    def bottoms(self) -> np.ndarray:
        """(L,) layer bottom z: 0 then the previous tops (exactly contiguous)."""
        return np.concatenate([[0.0], self.tops[:-1]])

    @property
    def count(self) -> int:
        return int(len(self.tops))

    @property
    def part_height(self) -> float:
        return float(self.tops[-1]) if len(self.tops) else 0.0

    def as_pairs(self) -> list[list[float]]:
        """[[z_top, height], ...] as Python floats (the form slicers and JSON take)."""
        return [[float(t), float(h)] for t, h in zip(self.tops, self.heights)]


class LayerCounts(NamedTuple):
    uniform: int  # layers of a uniform table at d_min (first layer d_min too, as in the paper)
    adaptive: int  # layers of the given table
    reduction: float  # 1 − adaptive / uniform


# --------------------------------------------------------------------------------------------
# uniform


def uniform_layers(part_height: float, layer_height: float, first_layer_height: float | None = None) -> LayerTable:
    """Uniform table: a first layer, then `layer_height` layers, the last one ending at the part height.

    As slicers do, the last layer is trimmed to end exactly at `part_height`; a remainder thinner than
    MIN_LAYER_EPSILON (1 µm) is merged into the layer below instead (which grows by < 1 µm). A part no
    taller than the first layer is one layer of the part's height. `first_layer_height` defaults to
    `layer_height`.
    """
    part_height = float(part_height)
    layer_height = float(layer_height)
    first = layer_height if first_layer_height is None else float(first_layer_height)
    if not (math.isfinite(part_height) and part_height > 0):
        raise UserError(f"part height {part_height} mm: the part must have a positive height")
    if not (math.isfinite(layer_height) and layer_height > 0):
        raise UserError(f"layer height {layer_height} mm: give a positive layer height")
    if not (math.isfinite(first) and first > 0):
        raise UserError(f"first layer height {first} mm: give a positive first layer height")
    rest = part_height - first
    if rest < MIN_LAYER_EPSILON:
        return LayerTable.from_tops([part_height])
    check_layer_count(part_height, min(layer_height, first), "layer height")
    count = max(1, math.ceil(rest / layer_height - 1e-9))
    if count > 1 and rest - (count - 1) * layer_height < MIN_LAYER_EPSILON:
        count -= 1
    tops = first + layer_height * np.arange(0, count + 1, dtype=np.float64)
    tops[-1] = part_height
    return LayerTable.from_tops(tops)


def check_layer_count(part_height: float, smallest: float, what: str = "minimum layer height") -> None:
    """UserError before planning when `part_height` / `smallest` layer exceeds MAX_LAYERS."""
    bound = part_height / smallest
    if bound > MAX_LAYERS:
        raise UserError(
            f"the part is {part_height:.6g} mm tall: at a {what} of {smallest:g} mm that is up to {bound:.3g} layers, "
            f"more than {MAX_LAYERS}; is the STL in other units than millimetres? scale it to mm, or use a larger {what}"
        )


def layer_counts(part_height: float, table: LayerTable, d_min: float) -> LayerCounts:
    """Uniform layer count at d_min (every layer d_min, as the paper's comparison) vs the table's."""
    uniform = uniform_layers(part_height, d_min, d_min).count
    return LayerCounts(uniform, table.count, 1.0 - table.count / uniform)


# --------------------------------------------------------------------------------------------
# flat faces


def flat_faces(mesh: Mesh, angle_tolerance_deg: float = FLAT_ANGLE_DEG) -> tuple[np.ndarray, np.ndarray]:
    """Heights and areas of the flat (horizontal) faces of an oriented mesh, bed excluded.

    Facets whose normal is within `angle_tolerance_deg` of ±z are grouped by centroid z (a new group
    starts after a gap > FLAT_CLUSTER_TOL); each group's z is its area-weighted mean centroid z.
    Groups within FLAT_CLUSTER_TOL of the mesh's lowest point (the bed, z = 0) are dropped.

    Returns: (z (h,) sorted ascending, area (h,) mm²).
    """
    nz = np.abs(mesh.normals[:, 2])
    flat = mesh.valid & (nz >= math.cos(math.radians(angle_tolerance_deg)))
    if not flat.any():
        return np.zeros(0), np.zeros(0)
    zv = mesh.vertices[:, 2][mesh.faces]
    bed = float(zv[mesh.valid].min())
    z = zv[flat].mean(axis=1)
    area = mesh.areas[flat]
    order = np.argsort(z, kind="stable")
    z, area = z[order], area[order]
    starts = np.concatenate([[0], np.flatnonzero(np.diff(z) > FLAT_CLUSTER_TOL) + 1])
    total = np.add.reduceat(area, starts)
    weighted = np.add.reduceat(area * z, starts)
    heights = np.where(total > 0, weighted / np.where(total > 0, total, 1.0), z[starts])
    keep = heights > bed + FLAT_CLUSTER_TOL
    return heights[keep], total[keep]


def flat_face_heights(mesh: Mesh, angle_tolerance_deg: float = FLAT_ANGLE_DEG) -> np.ndarray:
    """(h,) sorted z of the flat faces (within `angle_tolerance_deg` of horizontal), bed excluded.

    These are the heights where the flat-aware objective wants a layer boundary; the part's top is
    included (it is always a boundary). See `flat_faces` for the clustering.
    """
    return flat_faces(mesh, angle_tolerance_deg)[0]


# --------------------------------------------------------------------------------------------
# max |n_z| over the facets cut by a window


class _StabMax:
    """max |n_z| over the facets whose open z-range meets an open window (a, b).

    The z axis is cut at the facets' (shrunk by Z_EPS) endpoints e (E,) into E−1 elementary intervals;
    f (E−1,) holds the largest value of the facets covering each interval, −1 where none does. A
    facet meets (a, b) iff it covers an elementary interval meeting (a, b), so a window query is a
    max over a contiguous slice of f.
    """

    def __init__(self, zlo: np.ndarray, zhi: np.ndarray, value: np.ndarray):
        zlo = np.asarray(zlo, dtype=np.float64) + Z_EPS
        zhi = np.asarray(zhi, dtype=np.float64) - Z_EPS
        value = np.asarray(value, dtype=np.float64)
        keep = zhi > zlo
        zlo, zhi, value = zlo[keep], zhi[keep], value[keep]
        self.facet_count = int(len(zlo))
        if not len(zlo):
            self.e = np.zeros(0)
            self.f = np.full(1, -1.0)
            self.n = 0
            return
        e = np.unique(np.concatenate([zlo, zhi]))
        n = len(e) - 1
        left = np.searchsorted(e, zlo)
        right = np.searchsorted(e, zhi)  # facet covers leaves [left, right)
        self.e = e
        self.f = np.append(_cover_max(n, left, right, value), -1.0)  # sentinel for reduceat
        self.n = n

    def window_max(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """(m,) max value over the facets meeting each window (lo[i], hi[i]); −1 where none."""
        lo = np.asarray(lo, dtype=np.float64)
        hi = np.asarray(hi, dtype=np.float64)
        out = np.full(lo.shape, -1.0)
        if self.n == 0 or lo.size == 0:
            return out
        klo = np.clip(np.searchsorted(self.e, lo, side="right") - 1, 0, self.n)
        khi = np.clip(np.searchsorted(self.e, hi, side="left"), 0, self.n)
        ok = khi > klo
        if ok.any():
            index = np.empty(2 * int(ok.sum()), dtype=np.int64)
            index[0::2] = klo[ok]
            index[1::2] = khi[ok]
            out[ok] = np.maximum.reduceat(self.f, index)[0::2]
        return out

    def longest(self, p: float, limit: float, delta: float) -> float:
        """Largest d ≤ limit with d · max|n_z|(facets meeting (p, p + d)) ≤ delta."""
        if self.n == 0:
            return limit
        e = self.e
        klo = max(int(np.searchsorted(e, p, side="right")) - 1, 0)
        khi = min(int(np.searchsorted(e, p + limit, side="left")), self.n)
        if khi <= klo:
            return limit
        f = self.f[klo:khi]
        steep = f > 1e-12  # |n_z| below this is a vertical wall: no limit (and no overflow in δ/f)
        if not steep.any():
            return limit
        # interval k is cut once d > e_k − p; stop Z_EPS short of it, i.e. at the facet's own end (so a
        # layer ends on a facet's z rather than Z_EPS into it; 1 µm more conservative at worst)
        bound = np.maximum(e[klo:khi][steep] - Z_EPS - p, delta / f[steep]).min()
        return float(min(bound, limit))


def _cover_max(n: int, left: np.ndarray, right: np.ndarray, value: np.ndarray) -> np.ndarray:
    """(n,) max of value[i] over the ranges [left[i], right[i]) covering each leaf (−1 if none).

    Bottom-up segment tree, one vectorised pass per level over all ranges, then a push-down.
    """
    size = 1 << max(0, (n - 1).bit_length())
    tree = np.full(2 * size, -1.0)
    lo = left.astype(np.int64) + size
    hi = right.astype(np.int64) + size
    val = value
    while lo.size:
        odd = (lo & 1).astype(bool)
        if odd.any():
            np.maximum.at(tree, lo[odd], val[odd])
        lo = lo + odd
        odd = (hi & 1).astype(bool)
        hi = hi - odd
        if odd.any():
            np.maximum.at(tree, hi[odd], val[odd])
        lo >>= 1
        hi >>= 1
        active = lo < hi
        lo, hi, val = lo[active], hi[active], val[active]
    start = 1
    while start < size:
        parents = np.arange(start, 2 * start)
        tree[2 * parents] = np.maximum(tree[2 * parents], tree[parents])
        tree[2 * parents + 1] = np.maximum(tree[2 * parents + 1], tree[parents])
        start *= 2
    return tree[size:size + n]


def _facet_arrays(mesh: Mesh):
    """(zlo (F,), zhi (F,), |n_z| (F,), steep (F,) bool: valid and not flat)."""
    zv = mesh.vertices[:, 2][mesh.faces]
    nz = np.abs(mesh.normals[:, 2])
    steep = mesh.valid & (nz < math.cos(math.radians(FLAT_ANGLE_DEG)))
    return zv.min(axis=1), zv.max(axis=1), nz, steep


def _facet_indices(hole) -> np.ndarray:
    facets = getattr(hole, "facets", hole)
    return np.asarray(facets, dtype=np.int64).reshape(-1)


def _struct(zlo, zhi, nz, steep, index=None) -> _StabMax:
    if index is None:
        mask = steep
    else:
        mask = np.zeros(len(zlo), dtype=bool)
        mask[index] = True
        mask &= steep
    return _StabMax(zlo[mask], zhi[mask], nz[mask])


# --------------------------------------------------------------------------------------------
# cusp heights


def cusp_heights(mesh: Mesh, table: LayerTable, hole_facets: Sequence) -> tuple[np.ndarray, np.ndarray]:
    """Largest cusp height δ = d·|n_z| (eq. 8) per layer.

    Args:
        mesh: the oriented mesh the table was made for.
        table: the layer table.
        hole_facets: per hole, (k,) facet indices (or objects with a `.facets` attribute).

    Returns:
        all (L,): max over all facets cut by each layer (0 where only vertical / no facets are cut);
        per_hole (H, L): the same over each hole's facets, NaN where the hole has no facet in the layer.
        Facets within FLAT_ANGLE_DEG of horizontal are excluded (they are layer boundaries, not
        staircases); "cut" is defined in the module docstring.
    """
    zlo, zhi, nz, steep = _facet_arrays(mesh)
    bottoms, tops, heights = table.bottoms, table.tops, table.heights
    all_max = _struct(zlo, zhi, nz, steep).window_max(bottoms, tops)
    cusp_all = heights * np.maximum(all_max, 0.0)
    per_hole = np.full((len(hole_facets), table.count), np.nan)
    for i, hole in enumerate(hole_facets):
        m = _struct(zlo, zhi, nz, steep, _facet_indices(hole)).window_max(bottoms, tops)
        per_hole[i] = np.where(m >= 0, heights * m, np.nan)
    return cusp_all, per_hole


# --------------------------------------------------------------------------------------------
# hole-aware table


class _Zone(NamedTuple):
    start: float
    end: float
    tops: list  # layer tops in (start, end], the last == end


class _Candidate(NamedTuple):
    z: float
    priority: float  # flats 1 + area, hole range ends 0, math.inf: never dropped


def hole_aware_layers(
    mesh: Mesh,
    hole_facets: Sequence,
    d_min: float,
    d_max: float,
    cusp: float,
    first_layer_height: float | None = None,
    flat_heights: Sequence[float] | np.ndarray | None = None,
    rest: str = "max",
    fine_holes: Sequence[int] = (),
) -> tuple[LayerTable, tuple]:
    """Hole-aware adaptive layer table (paper eqs. 30–33); see the module docstring for the method.

    Args:
        mesh: the oriented mesh, resting on z = 0.
        hole_facets: per hole, (k,) int facet indices of its wall (or `Hole` objects: `.facets` is used).
            Facets within 1° of horizontal are ignored by the cusp rule (a blind bottom or a rim does not
            force d_min) but count towards the hole's z-range.
        d_min, d_max: layer height limits, mm; cusp: δmax, the cusp height threshold, mm (no defaults here:
            they come from the printer profile or `holeopt.analyze.AnalyzeOptions`).
        first_layer_height: fixed first layer, mm; default DEFAULT_FIRST_LAYER (0.2) clamped to
            [d_min, d_max]. It is exempt from the cusp rule and the limits; boundaries below it are lost.
        flat_heights: z of flat faces that must be layer boundaries (e.g. `flat_face_heights(mesh)`).
        rest: "max" — outside the holes' z-ranges every layer is d_max (the paper); "cusp" — the cusp
            rule over all (non-flat) facets applies there.
        fine_holes: indices of holes printed at d_min over their whole z-range (`fine_hole_indices`: the
            near-vertical ones). The cusp rule sees no staircase on a vertical wall, yet its position depends
            on the layer height (the beads' rounded sides, gcodegen.bead.mean_recess): such a hole printed
            thicker than d_min comes out worse than in a uniform d_min print.

    Returns:
        (table, misaligned): `LayerTable` (with `.report`, a `LayerReport`) and
        ((z_wanted, z_got, area), ...) for the flat heights that could not be made boundaries because a
        higher-priority boundary is closer than d_min (or they lie inside the first layer).

    Guarantees: contiguous layers from 0 to the part height (tops[-1] == part height exactly); every
    layer but the first within [d_min, d_max]; every layer thicker than d_min keeps each hole's cusp
    ≤ δmax (and, with rest="cusp", all facets' cusp outside the holes). Unavoidable exceptions, listed
    in `table.report.exceptions`: a part shorter than first layer + d_min is one layer; a stretch
    between fixed boundaries (first-layer top, part top) that no heights in [d_min, d_max] can fill
    under the cusp rule (only when d_max < 2·d_min or every layer is forced to d_min) is split evenly,
    breaking the cusp rule or (if unavoidable) d_min.
    """
    d_min, d_max, cusp = float(d_min), float(d_max), float(cusp)
    if not (math.isfinite(d_min) and d_min > 0 and math.isfinite(d_max) and d_max >= d_min):
        raise UserError(f"layer limits d_min {d_min} / d_max {d_max} mm: need 0 < d_min ≤ d_max")
    if not (math.isfinite(cusp) and cusp > 0):
        raise UserError(f"cusp threshold {cusp} mm: give a positive cusp height")
    if rest not in ("max", "cusp"):
        raise UserError(f"rest {rest!r}: choose 'max' (rest of the part at d_max) or 'cusp'")
    if first_layer_height is None:
        first = min(max(DEFAULT_FIRST_LAYER, d_min), d_max)
    else:
        first = float(first_layer_height)
        if not (math.isfinite(first) and first > 0):
            raise UserError(f"first layer height {first} mm: give a positive first layer height")

    zlo, zhi, nz, steep = _facet_arrays(mesh)
    if not mesh.valid.any():
        raise UserError("the mesh has no valid facets; nothing to slice")
    bed = float(zlo[mesh.valid].min())
    if abs(bed) > 1e-6:
        raise ValueError(f"mesh lowest point is at z = {bed}, not 0: use Mesh.transformed(rotation, rest_on_bed=True)")
    height = float(zhi[mesh.valid].max())
    if not height > 0:
        raise UserError("the part has no height in this orientation (every facet lies on the bed); it encloses no volume")
    check_layer_count(height, min(d_min, first))

    # hole z-ranges and the facet sets of the cusp rule
    hole_index = [_facet_indices(h) for h in hole_facets]
    for i, idx in enumerate(hole_index):
        if len(idx) and (idx.min() < 0 or idx.max() >= len(mesh.faces)):
            raise ValueError(f"hole {i}: facet indices outside 0..{len(mesh.faces) - 1}")
    ranges = np.full((len(hole_index), 2), np.nan)
    points = []
    for i, idx in enumerate(hole_index):
        idx = idx[mesh.valid[idx]] if len(idx) else idx
        if len(idx):
            ranges[i] = zlo[idx].min(), zhi[idx].max()
        xy = mesh.vertices[np.unique(mesh.faces[idx])][:, :2] if len(idx) else np.zeros((0, 2))
        xy.setflags(write=False)
        points.append(xy)
    all_hole = np.concatenate(hole_index) if hole_index else np.zeros(0, dtype=np.int64)
    fine = [hole_index[i] for i in fine_holes if 0 <= i < len(hole_index)]
    # the rule the march follows and the one a zone's merged tail is checked against (_merged_tail): on the
    # fine holes' walls |n_z| is raised to δ/d_min (the march then gives exactly d_min there) and, for the
    # check, to δ/(d_min·(1 + FINE_STRETCH)) (a run of d_min layers may stretch that much to end on a boundary)
    march_nz, check_nz = nz, nz
    if fine:
        idx = np.concatenate(fine)
        march_nz, check_nz = nz.copy(), nz.copy()
        march_nz[idx] = np.maximum(nz[idx], cusp / d_min)
        check_nz[idx] = np.maximum(nz[idx], cusp / (d_min * (1.0 + FINE_STRETCH)))

    def structs(index=None) -> tuple[_StabMax, _StabMax]:
        march = _struct(zlo, zhi, march_nz, steep, index)
        return march, (_struct(zlo, zhi, check_nz, steep, index) if fine else march)

    hole_struct = structs(all_hole)
    all_struct = structs() if rest == "cusp" else None
    covered = _union([(a, b) for a, b in ranges if np.isfinite(a) and b > a])

    def rule(zs: float, ze: float) -> tuple[_StabMax, _StabMax]:
        if rest == "cusp" and not any(a <= zs + _TOL and ze <= b + _TOL for a, b in covered):
            return all_struct
        return hole_struct

    # flat heights and their areas
    if flat_heights is None:
        flat_z = np.zeros(0)
    else:
        flat_z = np.sort(np.asarray(flat_heights, dtype=np.float64).reshape(-1))
        flat_z = flat_z[np.isfinite(flat_z)]
    flat_area = _areas_at(mesh, flat_z)

    exceptions: list[str] = []
    if height <= first + _TOL:
        first = height
        tops = np.array([height])
    elif height - first < d_min - _TOL:
        exceptions.append(
            f"part height {height:.4f} mm is less than first layer {first:.4f} + d_min {d_min:.4f} mm: one layer"
        )
        first = height
        tops = np.array([height])
    else:
        candidates = _candidates(first, height, flat_z, flat_area, ranges)
        zones = _select_and_plan(first, candidates, rule, d_min, d_max, cusp, exceptions)
        tops = np.array([first] + [t for zone in zones for t in zone.tops])
        tops[-1] = height

    boundaries = np.concatenate([[0.0], tops])
    misaligned = []
    for z, a in zip(flat_z, flat_area):
        got = _nearest(boundaries, z)
        if abs(got - z) > FLAT_CLUSTER_TOL:
            misaligned.append((float(z), float(got), float(a)))
    misaligned_holes = []
    for i, (a, b) in enumerate(ranges):
        for z in (a, b):
            if np.isfinite(z):
                got = _nearest(boundaries, z)
                if abs(got - z) > FLAT_CLUSTER_TOL:
                    misaligned_holes.append((float(z), float(got), i))
    ranges.setflags(write=False)
    report = LayerReport(
        misaligned=tuple(misaligned),
        misaligned_hole_bounds=tuple(misaligned_holes),
        hole_ranges=ranges,
        exceptions=tuple(exceptions),
        first_layer_height=float(first),
        hole_points=tuple(points),
        cusp=cusp,
        rest=rest,
    )
    return LayerTable.from_tops(tops, report), report.misaligned


#: a hole whose axis is within this angle of the build direction is "near-vertical" (fine_hole_indices)
FINE_HOLE_TILT_DEG = 45.0


def fine_hole_indices(axes, rotation=np.eye(3), tilt_deg: float = FINE_HOLE_TILT_DEG) -> tuple[int, ...]:
    """Indices of the holes whose axis (H, 3), turned by `rotation`, is within `tilt_deg` of vertical."""
    a = np.asarray(axes, dtype=np.float64).reshape(-1, 3) @ np.asarray(rotation, dtype=np.float64).T
    az = np.abs(a[:, 2]) / np.maximum(np.linalg.norm(a, axis=1), 1e-12)
    return tuple(int(i) for i in np.flatnonzero(az >= math.cos(math.radians(tilt_deg))))


def hole_layer_ranges(table: LayerTable, ranges) -> list[tuple[float, float] | None]:
    """Per hole z-range (H, 2) the (min, max) height of the layers printed within it, None without layers."""
    out = []
    for lo, hi in np.asarray(ranges, dtype=np.float64).reshape(-1, 2):
        inside = (table.tops > lo + 1e-9) & (table.bottoms < hi - 1e-9) if np.isfinite(lo) else np.zeros(table.count, bool)
        out.append((float(table.heights[inside].min()), float(table.heights[inside].max())) if inside.any() else None)
    return out


def _nearest(sorted_values: np.ndarray, z: float) -> float:
    i = int(np.searchsorted(sorted_values, z))
    best = [sorted_values[j] for j in (i - 1, i) if 0 <= j < len(sorted_values)]
    return float(min(best, key=lambda v: abs(v - z)))


def _union(intervals):
    merged = []
    for a, b in sorted(intervals):
        if merged and a <= merged[-1][1] + _TOL:
            merged[-1][1] = max(merged[-1][1], b)
        else:
            merged.append([a, b])
    return merged


def _areas_at(mesh: Mesh, z: np.ndarray) -> np.ndarray:
    """(len(z),) flat area (mm²) of the mesh's flat face groups within FLAT_CLUSTER_TOL of each z."""
    if not len(z):
        return np.zeros(0)
    fz, fa = flat_faces(mesh)
    out = np.zeros(len(z))
    if len(fz):
        lo = np.searchsorted(fz, z - FLAT_CLUSTER_TOL, side="left")
        hi = np.searchsorted(fz, z + FLAT_CLUSTER_TOL, side="right")
        cum = np.concatenate([[0.0], np.cumsum(fa)])
        out = cum[hi] - cum[lo]
    return out


def _candidates(first: float, height: float, flat_z, flat_area, ranges) -> list[_Candidate]:
    """Required boundaries above the first layer, clustered within FLAT_CLUSTER_TOL, ending at the top.

    Those at or below the first layer top (or on the part top) are met there or lost; the caller
    reports them. Priority: flats 1 + area, hole range ends 0, first-layer top and part top inf.
    """
    raw = [_Candidate(first, math.inf), _Candidate(height, math.inf)]
    raw += [_Candidate(float(z), 1.0 + float(a)) for z, a in zip(flat_z, flat_area)]
    raw += [_Candidate(float(z), 0.0) for z in ranges[np.isfinite(ranges[:, 0])].reshape(-1)]
    raw.sort(key=lambda c: c.z)
    groups: list[list[_Candidate]] = []
    for c in raw:
        if groups and c.z - groups[-1][-1].z <= FLAT_CLUSTER_TOL:
            groups[-1].append(c)
        else:
            groups.append([c])
    out = [max(g, key=lambda c: c.priority) for g in groups]  # a group sits at its most important member
    out = [c for c in out if first + FLAT_CLUSTER_TOL < c.z < height - FLAT_CLUSTER_TOL]
    return out + [_Candidate(height, math.inf)]


def _select_and_plan(first, candidates, rule, d_min, d_max, delta, exceptions) -> list[_Zone]:
    """Keep boundaries left to right, dropping the lower-priority end of each infeasible zone.

    `candidates` ascend above the first-layer top `first` and end with the part top (fixed).
    """
    zones: list[_Zone] = []
    starts: list[_Candidate | None] = [None]  # the boundary each zone ends at; None = first-layer top
    i = 0
    while i < len(candidates):
        end = candidates[i]
        zs = zones[-1].end if zones else first
        tops = _plan_zone(zs, end.z, rule(zs, end.z), d_min, d_max, delta)
        if tops is not None:
            zones.append(_Zone(zs, end.z, tops))
            starts.append(end)
            i += 1
            continue
        start = starts[-1]
        start_fixed = start is None or math.isinf(start.priority)
        if not math.isinf(end.priority) and (start_fixed or end.priority <= start.priority):
            i += 1  # drop the end
        elif not start_fixed:
            zones.pop()  # drop the start: merge with the zone below
            starts.pop()
        else:
            tops = _forced_zone(zs, end.z, rule(zs, end.z)[0], d_min, d_max, delta, exceptions)
            zones.append(_Zone(zs, end.z, tops))
            starts.append(end)
            i += 1
    return zones


def _step(struct: _StabMax, p: float, d_min: float, d_max: float, delta: float) -> float:
    """Layer height at p: the cusp rule's largest height, clamped to [d_min, d_max] (eq. 32)."""
    return min(max(struct.longest(p, d_max, delta), d_min), d_max)


def _greedy(zs, ze, struct, d_min, d_max, delta) -> list[float]:
    tops = []
    p = zs
    while True:
        d = _step(struct, p, d_min, d_max, delta)
        if p + d >= ze - _TOL:
            tops.append(ze)
            return tops
        p = p + d
        tops.append(p)


def _allowed(struct, bottoms, tops, d_min, delta) -> bool:
    """Whether layers [bottoms[i], tops[i]] all pass: height ≤ d_min, or cusp ≤ delta."""
    h = tops - bottoms
    m = np.maximum(struct.window_max(bottoms, tops), 0.0)
    return bool(np.all((h <= d_min + _TOL) | (h * m <= delta + _TOL)))


def _plan_zone(zs, ze, rules, d_min, d_max, delta) -> list[float] | None:
    """Fewest layers from zs to ze under the rule, heights in [d_min, d_max]; None if impossible.

    rules: (march, check) — the rule the greedy march follows and the one a merged tail must pass."""
    struct, check = rules
    length = ze - zs
    if length < d_min - _TOL:
        return None
    tops = _greedy(zs, ze, struct, d_min, d_max, delta)
    k = len(tops)
    below = tops[-2] if k > 1 else zs
    if ze - below >= d_min - _TOL:
        return tops
    if zs + k * d_min > ze + _TOL:
        return _merged_tail(zs, ze, tops, check, d_min, d_max, delta)
    # the last layer is thinner than d_min: re-split the last m + 1 layers evenly
    positions = [zs] + tops
    for m in range(1, min(k - 1, _MAX_RESPLIT) + 1):
        base = positions[k - 1 - m]
        h = (ze - base) / (m + 1)
        if h < d_min - _TOL:
            continue
        new = base + h * np.arange(1, m + 2)
        new[-1] = ze
        lower = np.concatenate([[base], new[:-1]])
        if _allowed(struct, lower, new, d_min, delta):
            return tops[: k - 1 - m] + [float(v) for v in new]
    # fallback: cap each top so the remaining layers can be d_min each (always valid, see module doc)
    capped = [min(tops[j], ze - (k - 1 - j) * d_min) for j in range(k)]
    capped[-1] = ze
    return capped


def _merged_tail(zs, ze, tops, check, d_min, d_max, delta) -> list[float] | None:
    """The last m + 1 greedy layers of a zone as m even ones, for the largest m ≤ _MAX_RESPLIT whose layers
    pass `check`; None when none does. Under the march's own rule this never passes (the greedy march is the
    farthest in k − 1 layers); with the fine holes' stretch it lets a run of d_min layers whose length is no
    multiple of d_min end on its boundary (a blind hole's end, a flat face) with layers ≤ FINE_STRETCH thicker."""
    positions = [zs] + list(tops)
    k = len(tops)
    for m in range(min(k - 1, _MAX_RESPLIT), 0, -1):
        base = positions[k - 1 - m]
        h = (ze - base) / m
        if h > d_max + _TOL:
            return None
        new = base + h * np.arange(1, m + 1)
        new[-1] = ze
        lower = np.concatenate([[base], new[:-1]])
        if _allowed(check, lower, new, d_min, delta):
            return list(tops[: k - 1 - m]) + [float(v) for v in new]
    return None


def _forced_zone(zs, ze, struct, d_min, d_max, delta, exceptions) -> list[float]:
    """A stretch between two fixed boundaries that no valid layers fill: the least bad even split."""
    length = ze - zs
    k = len(_greedy(zs, ze, struct, d_min, d_max, delta))
    n = max(1, k - 1)
    if length / n > d_max + _TOL:
        n = k
    h = length / n
    what = "cusp rule" if h > d_min else "d_min"
    exceptions.append(
        f"z {zs:.4f}..{ze:.4f} mm cannot be filled with layers in [{d_min}, {d_max}] mm under the cusp rule: "
        f"{n} layers of {h:.4f} mm (breaks the {what})"
    )
    tops = [zs + h * j for j in range(1, n + 1)]
    tops[-1] = ze
    return tops
