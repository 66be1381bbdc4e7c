"""Support areas per layer: overhang detection, columns down to the bed or the part, XY and Z gaps,
interface layers, and the support volume.

Input: the layer slices of `gcodegen.slicing.slice_mesh` (one MultiPolygon per layer, taken at the
layer mid-heights) and the layer table (tops, heights). Output: a `SupportPlan` whose `regions` go
to `gcodegen.regions.plan_layers(..., support_regions=plan.regions)` and whose `interface` areas
`add_interface_paths` fills with denser "support_interface" lines. Whole-layer shapely / pyclipper
operations; loops over layers only.

Conventions (CuraEngine `AreaSupport::computeBasicAndFullOverhang`, PrusaSlicer
`SupportMaterial.cpp` contact areas):

- Overhang. The part of layer i farther than `dz · tan(angle)` from layer i−1 (dz = the distance
  between the two slice planes, `angle` = the steepest unsupported overhang in degrees *from
  vertical*): 0° supports every overhang, 45° lets a 45° slope print unsupported. This is Cura's
  `support_angle`; PrusaSlicer's `support_material_threshold` is measured from the horizontal, so
  angle = 90° − threshold (both give offset = h · tan(angle) = h / tan(threshold)). Overhang
  pieces smaller than `min_area` mm² are dropped. The kept pieces are then grown by
  `CONTACT_MARGIN` within layer i but outside layer i−1 (PrusaSlicer grows its contact areas by
  SUPPORT_MATERIAL_MARGIN = 1.5 mm the same way), so the narrow unsupported strips of a shallow
  slope join the strip that layer i−1 would have carried into one contact area per layer.
- Z gap. The contact area of layer i is first supported at the highest layer j whose top is at
  least `z_gap` below layer i's bottom (z_gap = 0: layer i − 1, touching). In mode "everywhere"
  a support layer is also kept `z_gap` above the part's top surfaces (it leaves out every lower
  layer whose top is within z_gap of its bottom).
- Columns. From the top down, the column of layer j is (column of j + 1 ∪ contact areas that start
  at j) minus layer j's slice: a column that meets the part stops there ("everywhere"). In mode
  "buildplate" (PrusaSlicer's "support on build plate only") the contact area of layer i first
  loses everything above the part below it (the union of all lower slices), so no column stands on
  the part.
- XY gap. The printed support of layer j is its column minus layer j's slice grown by `xy_gap`
  (gcodegen.regions subtracts the same grown slice again and fills the rest inset by half a bead).
- Interface. The printed support of layer j within `interface_layers` layers below a contact area
  (those layers whose column gained that area at most interface_layers − 1 layers above) is
  "support_interface", printed denser; the rest is "support".
- Volume: Σ over layers of (support + interface area) · layer height, mm³.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field, replace

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon
from shapely.geometry.base import BaseGeometry

from gcodegen.infill import Rectilinear
from gcodegen.regions import inset, offset
from gcodegen.toolpath import LayerPaths, Path
from holeopt.errors import UserError

MODES = ("none", "buildplate", "everywhere")
#: mm: contact areas are grown by this much within their layer, outside the layer below
CONTACT_MARGIN = 1.5
#: mm added to the allowed overhang offset, so a slope exactly at the angle (and slicing noise on
#: vertical walls) gives no overhang
OFFSET_TOLERANCE = 1e-3
#: mm, tolerance when comparing layer heights with the z gap
Z_TOLERANCE = 1e-6


@dataclass(frozen=True, eq=False)
class SupportPlan:
    """Support areas of every layer.

    Attributes:
        mode: "none" | "buildplate" | "everywhere".
        regions: L MultiPolygons (or None where empty): the "support" area of each layer, XY gap
            already removed.
        interface: L MultiPolygons (or None): the "support_interface" area of each layer.
        overhang: L MultiPolygons (or None): the contact area of each layer that needed support
            (before the buildplate-only cut), in the layer that overhangs.
        volume_mm3: Σ (support + interface area) · layer height.
        interface_volume_mm3: the interface part of volume_mm3.
        overhang_area_mm2: Σ area of `overhang`.
    """

    mode: str
    regions: list = field(default_factory=list)
    interface: list = field(default_factory=list)
    overhang: list = field(default_factory=list)
    volume_mm3: float = 0.0
    interface_volume_mm3: float = 0.0
    overhang_area_mm2: float = 0.0

    @property
    def layers_with_support(self) -> int:
        return sum(1 for r, f in zip(self.regions, self.interface) if r is not None or f is not None)

    def summary(self) -> dict:
        """The `gcode.support` block of `--summary` JSON."""
        return {
            "mode": self.mode,
            "volume_mm3": round(self.volume_mm3, 3),
            "interface_volume_mm3": round(self.interface_volume_mm3, 3),
            "overhang_area_mm2": round(self.overhang_area_mm2, 3),
            "layers": self.layers_with_support,
        }


def _polys(geom: BaseGeometry | None) -> MultiPolygon:
    """The polygonal part of `geom` as a valid MultiPolygon."""
    if geom is None or geom.is_empty:
        return MultiPolygon()
    if not geom.is_valid:
        geom = shapely.make_valid(geom)
    if isinstance(geom, MultiPolygon):
        return geom
    if isinstance(geom, Polygon):
        return MultiPolygon([geom])
    parts = [g for g in shapely.get_parts(geom) if isinstance(g, (Polygon, MultiPolygon)) and not g.is_empty]
    out: list[Polygon] = []
    for g in parts:
        out.extend(g.geoms if isinstance(g, MultiPolygon) else [g])
    return MultiPolygon(out)


def _drop_small(geom: BaseGeometry, min_area: float) -> MultiPolygon:
    geom = _polys(geom)
    if min_area <= 0:
        return geom
    return MultiPolygon([g for g in geom.geoms if g.area >= min_area])


def _union(geoms) -> MultiPolygon:
    geoms = [g for g in geoms if g is not None and not g.is_empty]
    if not geoms:
        return MultiPolygon()
    if len(geoms) == 1:
        return _polys(geoms[0])
    return _polys(shapely.union_all(geoms))


def _none_if_empty(geom: MultiPolygon):
    return None if geom.is_empty else geom


def support_regions(
    outlines: list[BaseGeometry],
    tops: np.ndarray,
    heights: np.ndarray,
    mode: str = "everywhere",
    angle_deg: float = 45.0,
    xy_gap: float = 0.6,
    z_gap: float = 0.2,
    min_area: float = 0.5,
    interface_layers: int = 2,
) -> SupportPlan:
    """Support and interface areas of every layer (see the module docstring for the rules).

    Args:
        outlines: L slices (MultiPolygon, mm, oriented part frame) at the layer mid-heights.
        tops: (L,) layer tops, mm, increasing; heights: (L,) layer heights, mm.
        mode: "none" (empty plan), "buildplate" or "everywhere".
        angle_deg: steepest overhang printed without support, degrees from vertical, in [0°, 90°).
        xy_gap: mm kept between support and the part's slice in the same layer.
        z_gap: mm between the top of the support and the bottom of the supported surface (and, for
            "everywhere", between the part's top surfaces and the support standing on them).
        min_area: mm², overhang pieces (and printed support pieces) smaller than this are ignored.
        interface_layers: how many support layers under each contact area are interface.

    Returns:
        SupportPlan with L entries per list.
    """
    if mode not in MODES:
        raise UserError(f"support '{mode}': use one of {', '.join(MODES)}")
    if not 0.0 <= angle_deg < 90.0:
        raise UserError(f"support_angle = {angle_deg}: give degrees from vertical in [0, 90) (45 = PrusaSlicer's default)")
    for name, value in (("support_xy_gap", xy_gap), ("support_z_gap", z_gap), ("support_min_area", min_area)):
        if not value >= 0:
            raise UserError(f"{name} = {value}: must be >= 0")
    if interface_layers < 0:
        raise UserError(f"support_interface_layers = {interface_layers}: must be >= 0")
    tops = np.asarray(tops, dtype=np.float64).reshape(-1)
    heights = np.asarray(heights, dtype=np.float64).reshape(-1)
    n = len(outlines)
    if len(tops) != n or len(heights) != n:
        raise UserError(f"{n} layer slices but {len(tops)} tops and {len(heights)} heights; give one of each per layer")
    empty = [None] * n
    if mode == "none" or n == 0:
        return SupportPlan(mode, list(empty), list(empty), list(empty))

    polys = [_polys(o) for o in outlines]
    bottoms = tops - heights
    mids = tops - heights / 2.0
    tan_a = math.tan(math.radians(angle_deg))

    # 1. contact areas: what each layer needs supported, and the layer where its support starts
    contact: list = list(empty)
    starts: list[list[MultiPolygon]] = [[] for _ in range(n)]
    covered = MultiPolygon()  # buildplate: union of the slices below layer i
    for i in range(1, n):
        below = polys[i - 1]
        if mode == "buildplate" and not below.is_empty:
            covered = _polys(covered.union(below)) if not covered.is_empty else below
        here = polys[i]
        if here.is_empty:
            continue
        allowed = (mids[i] - mids[i - 1]) * tan_a + OFFSET_TOLERANCE
        raw = here if below.is_empty else _polys(here.difference(offset(below, allowed)))
        raw = _drop_small(raw, min_area)
        if raw.is_empty:
            continue
        area = _polys(offset(raw, CONTACT_MARGIN).intersection(here))
        if not below.is_empty:
            area = _polys(area.difference(below))
        area = _drop_small(area, min_area)
        if area.is_empty:
            continue
        contact[i] = area
        if mode == "buildplate" and not covered.is_empty:
            area = _drop_small(area.difference(covered), min_area)
            if area.is_empty:
                continue
        # highest layer j < i whose top is z_gap or more below layer i's bottom
        j = int(np.searchsorted(tops, bottoms[i] - z_gap + Z_TOLERANCE, side="right")) - 1
        j = min(j, i - 1)
        if j >= 0:
            starts[j].append(area)

    # 2. columns, top down, with the XY gap, the bottom Z gap and the interface layers
    regions: list = list(empty)
    interface: list = list(empty)
    volume = 0.0
    interface_volume = 0.0
    column = MultiPolygon()
    recent: deque = deque(maxlen=max(interface_layers, 1))
    for j in range(n - 1, -1, -1):
        new = _union(starts[j])
        if not new.is_empty:
            column = _polys(column.union(new)) if not column.is_empty else new
        if not polys[j].is_empty and not column.is_empty:
            column = _polys(column.difference(polys[j]))
        recent.append(new)
        if column.is_empty:
            continue
        printed = column
        if not polys[j].is_empty:
            printed = _polys(printed.difference(offset(polys[j], xy_gap) if xy_gap > 0 else polys[j]))
        if mode == "everywhere" and z_gap > 0:
            lo = int(np.searchsorted(tops, bottoms[j] - z_gap + Z_TOLERANCE, side="right"))
            under = _union(polys[k] for k in range(max(lo, 0), j))
            if not under.is_empty:
                printed = _polys(printed.difference(under))
        printed = _drop_small(printed, min_area)
        if printed.is_empty:
            continue
        body = printed
        if interface_layers > 0:
            top_zone = _union(recent)
            if not top_zone.is_empty:
                face = _drop_small(printed.intersection(top_zone), min_area)
                if not face.is_empty:
                    interface[j] = face
                    body = _drop_small(printed.difference(face), min_area)
                    interface_volume += face.area * float(heights[j])
        regions[j] = _none_if_empty(body)
        volume += printed.area * float(heights[j])
    overhang_area = sum(c.area for c in contact if c is not None)
    return SupportPlan(mode, regions, interface, contact, float(volume), float(interface_volume), float(overhang_area))


def add_interface_paths(layers: Iterable[LayerPaths], interface: list, width: float, spacing: float,
                        angle: float = 90.0) -> Iterator[LayerPaths]:
    """`layers` with "support_interface" lines (rectilinear at `angle`, `spacing` mm apart, beads of
    `width`) filling each layer's interface area inset by width / 2, printed right after the layer's
    "support" paths (before the part). Lazy: each layer as it comes; one interface entry (or None)
    per layer, else UserError."""
    pattern = Rectilinear(angle=angle, alternate=False, connect=True)
    count = 0
    for layer in layers:
        if count >= len(interface):
            raise UserError(f"{len(interface)} interface regions for more layers; give one (or None) per layer")
        face = interface[count]
        count += 1
        yield layer if face is None or face.is_empty else _with_interface(layer, face, pattern, width, spacing)
    if count != len(interface):
        raise UserError(f"{len(interface)} interface regions for {count} layers; give one (or None) per layer")


def _with_interface(layer: LayerPaths, face, pattern: Rectilinear, width: float, spacing: float) -> LayerPaths:
    area = inset(face, width / 2.0, 0.0)
    lines = [] if area.is_empty else pattern.fill(area, layer.index, layer.z_top - layer.height / 2.0, spacing)
    new = [Path(kind="support_interface", points=line, closed=False, width=width) for line in lines if len(line) >= 2]
    if not new:
        return layer
    at = 0
    for k, path in enumerate(layer.paths):
        if path.kind in ("skirt", "brim", "support"):
            at = k + 1
    return replace(layer, paths=layer.paths[:at] + new + layer.paths[at:])
