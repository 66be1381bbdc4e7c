"""The printed solid: every extrusion move swept by its bead, unioned per layer, stacked in z.

Model (what the twin assumes about a real print):
- A layer is the set of extrusion moves whose end z is the same (to 1e-4 mm). Its top is that z, its
  height the file's ``;HEIGHT:`` (median over the layer) or, without it, the gap to the previous
  layer's top (the first layer: its z); never more than that gap, and the gap itself when ``;HEIGHT:``
  differs from it by the text's rounding only. The layer occupies the slab (top − height, top].
- A bead taller than its layer (a ``;HEIGHT:`` after the layer-change block above the layer's height: a path
  printed once for k thin layers, gcodegen.combine, or PrusaSlicer's infill_every_layers) fills the slabs of
  its layer and of the layers below it within its height: from its layer's top down. Its rounded sides are
  those of each slab (a thin stadium per slab), which such beads, all away from the holes' walls, never
  meet. Bridge and overhang beads (types naming "bridge" or "overhang") hang in their own layer as before:
  PrusaSlicer's ``;HEIGHT:`` there is the round bridge bead's, not a height to fill down.
- A bead is the Minkowski sum of the path with a disc of diameter w (round caps and joins), w from
  ``;WIDTH:`` or, without it, from the extruded volume: the stadium cross-section of `gcodegen.bead`
  (the one bead model), E·filament_area / length = (w − h)·h + π(h/2)², solved for w.
- ``regions[i]``, the union of the layer's beads at their full width w, is the layer's outline at its
  mid-height (the beads' bulge): what a pin touches. The stadium's free sides are rounded: at ζ from the
  mid-height a free wall lies (h/2)(1 − √(1 − (2ζ/h)²)) behind the bulge. ``slice_region(i, k)`` is the
  region eroded by that much in slice k of `gcodegen.bead.stadium_slices` (SLICES of them per layer): the
  layer as a stack of thin prisms that follow the rounded sides. Neighbouring beads stay fused (the union
  is eroded, not each bead: swept bead by bead, the grooves between neighbours changed the hole errors by
  under 1 % on the gearbox look-alike at several times the cost). Volumes of material and voids and the
  pin are measured on the slices, radial deviations on `regions`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from gcodegen.bead import stadium_slices, width_from_area
from twin.gcode_reader import Toolpaths

#: slices per layer that follow the stadium's rounded sides (gcodegen.bead.stadium_slices)
SLICES = 6
SLICE_EDGES, SLICE_RECESS = stadium_slices(SLICES)


@dataclass
class PrintedSolid:
    """Per-layer printed regions.

    tops, heights: (L,) float64, layers in increasing z; the layer i occupies (tops[i] − heights[i], tops[i]].
    regions: L shapely (Multi)Polygons in machine XY (empty geometry where a layer has no material in the
    reconstructed window).
    widths: (N,) width used for each extrusion move (mm); layer_of_move: (N,) layer index of each move.
    """

    tops: np.ndarray
    heights: np.ndarray
    regions: list
    widths: np.ndarray
    layer_of_move: np.ndarray

    @property
    def bottoms(self) -> np.ndarray:
        return self.tops - self.heights

    @property
    def count(self) -> int:
        return int(len(self.tops))

    def layers_between(self, z_lo: float, z_hi: float) -> np.ndarray:
        """Indices of the layers whose slab overlaps (z_lo, z_hi)."""
        return np.flatnonzero((self.bottoms < z_hi) & (self.tops > z_lo))

    def layer_at(self, z: float) -> int:
        """Index of the layer whose slab holds height z, −1 when none does."""
        hit = np.flatnonzero((self.bottoms < z) & (self.tops >= z))
        return int(hit[0]) if len(hit) else -1

    @property
    def volume(self) -> float:
        """Printed volume, mm³ (sum of region area × layer height)."""
        return float(sum(r.area * h for r, h in zip(self.regions, self.heights)))

    def slice_region(self, i: int, k: int):
        """Layer i's material in its slice k (of SLICES): `regions[i]` eroded by SLICE_RECESS[k]·h."""
        cache = self.__dict__.setdefault("_slices", {})
        if (i, k) not in cache:
            region, recess = self.regions[i], float(SLICE_RECESS[k] * self.heights[i])
            cache[(i, k)] = region if region.is_empty or recess < 1e-7 else shapely.buffer(region, -recess, quad_segs=8)
        return cache[(i, k)]

    def slice_region_in(self, i: int, k: int, bounds) -> object:
        """`slice_region(i, k)` within the box bounds (xmin, ymin, xmax, ymax), mm, at the cost of the box's
        material only: the region clipped to the box grown by the recess, eroded, clipped to the box (erosion
        by ρ at a point depends on the region within ρ of it, so the result equals the whole region's)."""
        region, recess = self.regions[i], float(SLICE_RECESS[k] * self.heights[i])
        x0, y0, x1, y1 = bounds
        if region.is_empty or recess < 1e-7:
            return shapely.clip_by_rect(region, x0, y0, x1, y1)
        grown = shapely.clip_by_rect(region, x0 - 2 * recess, y0 - 2 * recess, x1 + 2 * recess, y1 + 2 * recess)
        return shapely.clip_by_rect(shapely.buffer(grown, -recess, quad_segs=8), x0, y0, x1, y1)


def layer_levels(paths: Toolpaths) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(tops (L,), heights (L,), layer index of each move (N,)) — see the module docstring."""
    zkey = np.round(paths.end[:, 2], 4)
    tops, inverse = np.unique(zkey, return_inverse=True)
    gaps = np.diff(np.concatenate([[0.0], tops]))
    heights = gaps.copy()
    known = ~np.isnan(paths.height)
    if known.any():
        for i in np.unique(inverse[known]):
            heights[i] = float(np.median(paths.height[known & (inverse == i)]))
    heights = np.where(heights > 0, heights, gaps)
    # a layer's slab never reaches into the one below; a height within the text's rounding of the gap is
    # the gap (";Z:3.773" over ";Z:3.703" with ";HEIGHT:0.0701" is one 0.07 mm layer, not overlapping slabs)
    heights = np.where(np.abs(heights - gaps) < 5e-4, gaps, np.minimum(heights, gaps))
    return tops, heights, inverse


def bead_widths(paths: Toolpaths, heights_per_move: np.ndarray) -> np.ndarray:
    """(N,) bead width: ``;WIDTH:`` where given, else from the stadium cross-section of the extruded volume."""
    length = np.maximum(paths.lengths, 1e-9)
    area = paths.e * paths.filament_area / length
    from_e = width_from_area(area, heights_per_move, "stadium")
    width = np.where(np.isnan(paths.width), from_e, paths.width)
    return np.clip(width, 0.02, None)


#: a bead is taller than its layer when its ``;HEIGHT:`` exceeds the layer's by more than this, mm
_TALL_EPS = 1e-3


def bead_heights(paths: Toolpaths, tops: np.ndarray, heights: np.ndarray, level: np.ndarray) -> np.ndarray:
    """(N,) height of each move's bead, mm: its layer's, or its own ``;HEIGHT:`` where that is taller (not
    for bridge and overhang types), at most down to the first layer's bottom."""
    own = heights[level]
    if paths.bead_height is None:
        return own
    not_hanging = np.array([not ("bridge" in t.lower() or "overhang" in t.lower()) for t in paths.types])
    tall = (paths.bead_height > own + _TALL_EPS) & not_hanging[paths.type_id]
    return np.where(tall, np.minimum(paths.bead_height, tops[level]), own)


def reconstruct(paths: Toolpaths, windows: np.ndarray | None = None, quad_segs: int = 8) -> PrintedSolid:
    """The printed solid of `paths`.

    windows: optional (K, 6) boxes [xmin, ymin, zmin, xmax, ymax, zmax]; only moves whose bead can reach a
    box are swept (the rest of the part is left out of the regions — enough for measuring holes, and fast).
    """
    tops, heights, level = layer_levels(paths)
    tall = bead_heights(paths, tops, heights, level)
    widths = bead_widths(paths, tall)
    keep = np.isfinite(widths)  # a move on a zero-height level has no cross-section to sweep
    if windows is not None and len(windows):
        w = np.asarray(windows, dtype=np.float64).reshape(-1, 6)
        lo = np.minimum(paths.start, paths.end) - widths[:, None] / 2
        hi = np.maximum(paths.start, paths.end) + widths[:, None] / 2
        lo[:, 2] = paths.end[:, 2] - tall
        hi[:, 2] = paths.end[:, 2]
        keep &= ((lo[:, None, :] <= w[None, :, 3:]) & (hi[:, None, :] >= w[None, :, :3])).all(axis=2).any(axis=1)
    regions = [shapely.Polygon() for _ in tops]
    idx, lev = _swept_moves(np.flatnonzero(keep), level, tops, tall)
    if len(idx):
        start, end = paths.start[idx, :2], paths.end[idx, :2]
        wkey = np.round(widths[idx], 3)
        brk = np.ones(len(idx), dtype=bool)
        brk[1:] = (np.hypot(*(start[1:] - end[:-1]).T) > 1e-6) | (wkey[1:] != wkey[:-1]) | (lev[1:] != lev[:-1]) | (idx[1:] != idx[:-1] + 1)
        chain = np.cumsum(brk) - 1
        # coordinates: the start of each chain's first move, then every move's end
        coords = np.concatenate([start[brk], end])
        owner = np.concatenate([chain[brk], chain])
        order = np.argsort(np.concatenate([np.flatnonzero(brk) * 2, np.arange(len(idx)) * 2 + 1]), kind="stable")
        lines = shapely.linestrings(coords[order], indices=owner[order])
        first = np.flatnonzero(brk)
        beads = shapely.buffer(lines, wkey[first] / 2.0, quad_segs=quad_segs, cap_style="round", join_style="round")
        chain_level = lev[first]
        for li in np.unique(chain_level):
            regions[li] = shapely.union_all(beads[chain_level == li])
    return PrintedSolid(tops, heights, regions, widths, level)


def _swept_moves(idx: np.ndarray, level: np.ndarray, tops: np.ndarray, tall: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(move indices, layer of each) to sweep: the moves `idx` in their own layers, then each bead taller than
    its layer once more in every layer below whose slab lies within its height (ordered by layer, then move)."""
    lev = level[idx]
    over = idx[tall[idx] > (tops[lev] - np.r_[0.0, tops][lev]) + _TALL_EPS]
    if not len(over):
        return idx, lev
    extra_idx, extra_lev = [], []
    for li in np.unique(level[over]).tolist():
        moves = over[level[over] == li]
        reach = float(tall[moves].max())
        for lower in range(li - 1, -1, -1):
            if tops[lower] <= tops[li] - reach + _TALL_EPS:
                break
            within = moves[tops[lower] > tops[li] - tall[moves] + _TALL_EPS]
            extra_idx.append(within)
            extra_lev.append(np.full(len(within), lower))
    return np.concatenate([idx, *extra_idx]), np.concatenate([lev, *extra_lev])
