"""Plan each layer's extrusion paths: perimeters, top/bottom skins, infill, skirt, brim, supports.

Input: the layer outlines from `gcodegen.slicing.slice_mesh` (one MultiPolygon per layer) and the
layer table (tops, heights). Output: one `gcodegen.toolpath.LayerPaths` per layer, paths in print
order. All geometry is whole-layer pyclipper offsets and shapely booleans; loops over layers only.
Perimeters, skins, infill and support lines are planned in chunks of layers in forked worker
processes (`gcodegen.parallel`); seams, island order and the nearest-neighbour order need the
previous layer and are done in the calling process as the chunks arrive (`iter_layers`).

Perimeters (as PrusaSlicer's classic PerimeterGenerator). Extrusions have a stadium cross-section
(a w × h rectangle with semicircular ends); neighbouring beads are spaced
`spacing(w, h) = w - perimeter_overlap · h · (1 - π/4)` apart (PrusaSlicer's Flow::spacing at
overlap 1), so the ends overlap just enough to fill the rectangle. The external perimeter's
centreline is `external_perimeter_width / 2` inside the outline (its outer edge lies on the
outline), the second loop (ext_spacing + spacing) / 2 further in, the rest `spacing` apart. Hole
walls get the same loops (inner contours), so holes keep their size. Each inset is an offset2
(shrink by d + m with round joins, grow by m with mitre joins, m = THIN_FRACTION · w) intersected
with the plain shrink by d: that drops parts too thin for a bead, keeps convex corners sharp, gives
concave corners their exact round offset and never comes closer than d to the outline. Loops are
closed Paths: outer contours counter-clockwise, hole contours clockwise (seen from +z), starting at
the seam.

Seams. "rear": the vertex with the largest y. "nearest": the vertex nearest the nozzle. "aligned":
the vertex nearest the previous layer's seam when one is within ALIGNED_SEAM_REACH · w, else the
sharpest corner (concave preferred, rearmost on ties); inner loops of an island start next to its
external seam, so the seam runs straight up the part.

Infill area. Infill centrelines are clipped to the innermost perimeter's centreline region shrunk by
`(spacing_last / 2 + solid_infill_width / 2) · (1 - infill_overlap)`: at overlap 0 the infill bead
edge touches the perimeter's inner edge, larger overlaps anchor it into the perimeter. Where fewer
loops fit than asked (narrow parts), the infill area comes from the innermost loop that fits.

Skins by thickness in mm, not layer count. With bottoms b_j = tops_j - heights_j, a point of layer
i's infill area is top skin unless every layer j > i with b_j < top_i + top_thickness covers it
(and those layers reach top_i + top_thickness; past the top of the part nothing covers). Bottom
skin likewise: covered by every layer j < i with top_j > b_i - bottom_thickness, and those layers
reach down that far (the bed does not cover). So the skin under an exposed surface spans at least
the thickness whatever the layer heights. Within the skins, the part not covered by the very next
layer is `top_solid_infill`, the part not resting on the previous layer (layer > 0) is
`bridge_infill` (grown by BRIDGE_ANCHOR into the infill area around it, so its lines end on the
layer below), the solid skin resting on the previous layer's sparse infill `internal_bridge_infill`, the
rest `solid_infill`; the remaining infill area is sparse `internal_infill` at `infill_density`
(spacing = width / density, see gcodegen.infill). The intersections of the covering layers are
kept in a sliding window (two-stack aggregate), about three shapely intersections per layer
whatever the number of layers in the thickness. Solid infill is rectilinear at the bead spacing,
±infill_angle alternating by layer; top skins and layer 0 monotonic (gcodegen.infill.Monotonic,
printed in their order); with narrow_solid_fill = "concentric", solid pieces under
NARROW_SOLID_BEADS beads across are concentric loops (off by default: on the CSG fixtures the twin
measured the holes of trestle and gearbox 2-7 % worse with them).
Bridges are round beads (diameter nozzle · √bridge_flow_ratio), each piece turned across its
shortest anchored span (gcodegen.infill.bridge_angle, as PrusaSlicer's BridgeDetector); internal
bridges cross the sparse lines below.

Gap fill and thin walls (`gap_beads`): what the loops' beads and the infill leave of the outline,
opened by gap_fill_min_width / 2, gets variable-width beads along its medial axis (the Voronoi
edges of its densified boundary, from GEOS' Delaunay triangulation), as wide as the gap at each
point (Path.widths). Gaps touching the outline are thin walls (`thin_wall`), the others
`gap_fill`. Hole walls keep their loops exactly: the beads only go where no loop is.

Overhangs (`overhang_perimeters`): the runs of a perimeter loop whose segment middles lie outside
the previous layer's outline (more than half the bead over air) become open `overhang_perimeter`
paths in place, with the fraction of the bead over air (Path.overhang), which the writer slows down by.

First layer: every extrusion uses `first_layer_width`. Brim: `brim_width` of concentric loops
outside the outer contours. Skirt: `skirt_loops` (more if needed for `skirt_min_length`) around the
convex hull of the first layer (with brim and supports), the gap between skirt and part edge being
`skirt_distance` (the centreline is distance + w/2 away).

Supports: `support_regions[i]` (from a later support planner) minus the part grown by
`support_xy_distance`, filled with connected rectilinear lines `support_spacing` apart, kind
"support".

Order within a layer: skirt, brim, support, then islands in nearest-neighbour order from the
nozzle; per island its perimeters (inner loops first unless external_perimeters_first), then its
thin walls, gap fill and infill (INFILL_ORDER), each kind in nearest-neighbour order (monotonic
lines in their own order, from whichever end is nearer). Deterministic.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import pyclipper
import shapely
from shapely.geometry import MultiPolygon, Point, Polygon
from shapely.geometry.base import BaseGeometry

from gcodegen.bead import ROUNDING
from gcodegen.infill import PATTERNS, Monotonic, Rectilinear, bridge_angle, make_pattern
from gcodegen.parallel import imap_chunks, layer_chunks, resolve_jobs
from gcodegen.slicing import CLIPPER_SCALE, clipper_polygons, signed_area
from gcodegen.toolpath import LayerPaths, Path
from holeopt.errors import UserError

#: the opening radius of each perimeter inset, as a fraction of the bead width: centreline regions
#: thinner than 2 · THIN_FRACTION · w are dropped (and left to gap fill and thin walls)
THIN_FRACTION = 0.15
#: how far (in bead widths) the aligned seam looks for the previous layer's seam
ALIGNED_SEAM_REACH = 4.0
#: round-join chord tolerance, mm
ARC_TOLERANCE = 1e-3
#: after each offset, vertices closer than this to a neighbour, or this close to the line through
#: their neighbours, are removed (pyclipper.CleanPolygons), mm; kept vertices do not move. A round
#: join puts two points on every vertex it turns, so at 1 µm the insets of a hole had twice the
#: hole's vertices (30 µm chords) and the G-code twice the lines. 5 µm is a tenth of a fine hole
#: tolerance and tighter than PrusaSlicer's gcode_resolution (12.5 µm) and Cura's
#: meshfix_maximum_deviation (25 µm); it halved x-end-idler's G-code lines and cut its time by a quarter.
CLEAN_DISTANCE = 5e-3
#: bridge lines are the bead diameter plus this apart (PrusaSlicer's BRIDGE_EXTRA_SPACING), mm
BRIDGE_EXTRA_SPACING = 0.05
#: solid pieces narrower than this many beads (their beads' extent) are filled with concentric loops
NARROW_SOLID_BEADS = 3.0
#: bridges over air reach this far into the surrounding skin, so their lines end on the layer below, mm
BRIDGE_ANCHOR = 1.0
#: the boundary of a gap is sampled this densely for its Voronoi skeleton, mm
SKELETON_STEP = 0.05
#: chord tolerance of the offsets that find the gaps, mm
GAP_ARC_TOLERANCE = 0.005
#: a gap-fill bead's skeleton (points every SKELETON_STEP) is simplified to this tolerance, mm, in
#: (x, y, GAP_WIDTH_WEIGHT · width): PrusaSlicer's gcode_resolution, so a bead along a 30 mm ring is
#: tens of moves, not six hundred, and its width stays within 0.025 mm. Thin walls are not: their
#: sides are the part's surface (simplified, a hole's thin wall let a 0.06 mm thinner pin through)
GAP_PATH_TOLERANCE = 0.0125
GAP_WIDTH_WEIGHT = 0.5
#: gap fill and thin walls are at most this many nozzle diameters wide
GAP_MAX_NOZZLES = 2.0
#: infill polyline steps shorter than this are merged, mm
MIN_STEP = 1e-4
#: mitre limit (multiples of the offset) for the grow step of an inset and for outward offsets
MITER_LIMIT = 4.0
#: a vertex turning by more than this (radians) is a corner for the aligned seam
CORNER_ANGLE = math.radians(30.0)

SEAMS = ("aligned", "nearest", "rear")
TOP_BOTTOM_PATTERNS = ("monotonic", "rectilinear")
NARROW_SOLID_FILLS = ("lines", "concentric")
#: after an island's loops, its paths of these kinds in this order
INFILL_ORDER = ("thin_wall", "gap_fill", "internal_infill", "solid_infill", "internal_bridge_infill", "bridge_infill",
                "top_solid_infill")


@dataclass(frozen=True)
class RegionParams:
    """Settings of the region planner. Lengths in mm, angles in degrees.

    Attributes:
        nozzle_diameter: 0.4.
        extrusion_width: 0.45, inner perimeters, sparse infill and supports.
        external_perimeter_width: 0.45.
        first_layer_width: 0.5, every extrusion of layer 0 (skirt and brim included).
        solid_infill_width: 0.45, solid, top and bridge infill.
        perimeters: 2 loops per contour (holes included).
        external_perimeters_first: False prints inner loops first, the external one last.
        seam: "aligned" | "nearest" | "rear".
        top_thickness: 0.8 mm of solid skin under each top surface.
        bottom_thickness: 0.6 mm of solid skin over each bottom surface.
        infill_density: 0.2 (0–1) sparse infill fraction; line spacing = width / density.
        infill_pattern: "rectilinear" (±45° alternating) | "grid" | "triangles" | "gyroid".
        infill_angle: 45°, direction of rectilinear / grid / triangles and of solid infill.
        infill_overlap: 0.25, fraction of (perimeter spacing + infill width) / 2 by which infill
            centrelines reach into the inner perimeter (anchoring).
        perimeter_overlap: 1.0, how much of the stadium-end overlap neighbouring beads share:
            spacing = w - perimeter_overlap · h · (1 - π/4) (1 = PrusaSlicer's spacing, 0 = w).
        skirt_loops: 1.
        skirt_distance: 3.0 mm gap between skirt and part (or brim).
        skirt_min_length: 0 mm; add skirt loops until their total length reaches it.
        brim_width: 0 mm (no brim).
        min_area: 0.02 mm²; islands and fill pieces smaller than this are dropped.
        resolution: 0.002 mm, outlines are simplified (Douglas-Peucker) to this tolerance; kept
            far below print accuracy so hole walls keep the accuracy the orientation bought.
        support_spacing: 2.0 mm between support lines.
        support_angle: 0°, support line direction.
        support_xy_distance: 0.6 mm gap kept between supports and the part.
        connect_infill: True joins rectilinear lines into zig-zags where the link stays inside.
        gap_fill: fill what the perimeters and the infill leave empty with variable-width beads.
        thin_walls: likewise where the part is too thin for its external perimeter.
        gap_fill_min_width: 0.07 mm, gaps narrower than this stay empty (PrusaSlicer fills down to
            0.2 · perimeter width · (1 - 0.4), 0.054 mm at 0.45 mm).
        bridge_flow_ratio: 1.0, bridges are round beads of diameter nozzle · sqrt(ratio).
        top_bottom_pattern: "monotonic" (lines printed in order across the surface) | "rectilinear"
            (zig-zags) for top skins and the bottom of the part.
        narrow_solid_fill: "lines" (as wide pieces) | "concentric" (loops along the walls of solid
            pieces under NARROW_SOLID_BEADS beads across, e.g. nut-trap floors).
    """

    nozzle_diameter: float = 0.4
    extrusion_width: float = 0.45
    external_perimeter_width: float = 0.45
    first_layer_width: float = 0.5
    solid_infill_width: float = 0.45
    perimeters: int = 2
    external_perimeters_first: bool = False
    seam: str = "aligned"
    top_thickness: float = 0.8
    bottom_thickness: float = 0.6
    infill_density: float = 0.2
    infill_pattern: str = "rectilinear"
    infill_angle: float = 45.0
    infill_overlap: float = 0.25
    perimeter_overlap: float = 1.0
    skirt_loops: int = 1
    skirt_distance: float = 3.0
    skirt_min_length: float = 0.0
    brim_width: float = 0.0
    min_area: float = 0.02
    resolution: float = 0.002
    support_spacing: float = 2.0
    support_angle: float = 0.0
    support_xy_distance: float = 0.6
    connect_infill: bool = True
    gap_fill: bool = True
    thin_walls: bool = True
    gap_fill_min_width: float = 0.07
    bridge_flow_ratio: float = 1.0
    top_bottom_pattern: str = "monotonic"
    narrow_solid_fill: str = "lines"

    def __post_init__(self) -> None:
        for name in ("nozzle_diameter", "extrusion_width", "external_perimeter_width", "first_layer_width",
                     "solid_infill_width", "support_spacing"):
            if not getattr(self, name) > 0:
                raise UserError(f"{name} = {getattr(self, name)}: must be > 0 mm")
        for name in ("top_thickness", "bottom_thickness", "skirt_distance", "skirt_min_length", "brim_width",
                     "min_area", "resolution", "support_xy_distance"):
            if not getattr(self, name) >= 0:
                raise UserError(f"{name} = {getattr(self, name)}: must be >= 0")
        if self.perimeters < 0 or self.skirt_loops < 0:
            raise UserError("perimeters and skirt_loops must be >= 0")
        if not 0.0 <= self.infill_density <= 1.0:
            raise UserError(f"infill_density = {self.infill_density}: give a fraction between 0 and 1 (0.2 = 20 %)")
        if self.infill_pattern not in PATTERNS:
            raise UserError(f"infill_pattern '{self.infill_pattern}': use one of {', '.join(PATTERNS)}")
        if self.seam not in SEAMS:
            raise UserError(f"seam '{self.seam}': use one of {', '.join(SEAMS)}")
        if self.narrow_solid_fill not in NARROW_SOLID_FILLS:
            raise UserError(f"narrow_solid_fill '{self.narrow_solid_fill}': use one of {', '.join(NARROW_SOLID_FILLS)}")
        if self.top_bottom_pattern not in TOP_BOTTOM_PATTERNS:
            raise UserError(f"top_bottom_pattern '{self.top_bottom_pattern}': use one of {', '.join(TOP_BOTTOM_PATTERNS)}")
        if not 0.0 <= self.gap_fill_min_width < self.nozzle_diameter * GAP_MAX_NOZZLES:
            raise UserError(f"gap_fill_min_width = {self.gap_fill_min_width}: give 0 or more, less than "
                            f"{GAP_MAX_NOZZLES:g} nozzle diameters ({self.nozzle_diameter * GAP_MAX_NOZZLES:g} mm)")
        if not self.bridge_flow_ratio > 0:
            raise UserError(f"bridge_flow_ratio = {self.bridge_flow_ratio}: must be > 0")
        if not 0.0 <= self.infill_overlap <= 1.0 or not 0.0 <= self.perimeter_overlap <= 1.0:
            raise UserError("infill_overlap and perimeter_overlap must be between 0 and 1")


def bead_spacing(width: float, height: float, overlap: float = 1.0) -> float:
    """Centre distance of neighbouring stadium beads: w - overlap · h · (1 - π/4), mm."""
    return max(width - overlap * height * ROUNDING, 0.5 * width)


# ----------------------------------------------------------------------------- clipper helpers


def _geom_paths(geom: BaseGeometry) -> list[np.ndarray]:
    """Integer clipper paths of a (Multi)Polygon: exteriors CCW, holes CW (each polygon's exterior,
    then its holes; rings of fewer than 3 points dropped). All rings in one coordinate array."""
    polygons = [p for p in getattr(geom, "geoms", [geom]) if isinstance(p, Polygon) and not p.is_empty]
    if not polygons:
        return []
    rings = shapely.get_rings(shapely.orient_polygons(np.array(polygons, dtype=object)))
    coords, ring = shapely.get_coordinates(rings, return_index=True)
    starts = np.flatnonzero(np.r_[True, ring[1:] != ring[:-1]])
    scaled = np.round(coords * CLIPPER_SCALE).astype(np.int64)
    ends = np.r_[starts[1:], len(coords)] - 1  # each ring repeats its first point last
    return [scaled[a:b] for a, b in zip(starts.tolist(), ends.tolist()) if b - a >= 3]


def _offset_paths(paths, delta: float, join: int) -> list:
    if not paths:
        return []
    offsetter = pyclipper.PyclipperOffset(MITER_LIMIT, ARC_TOLERANCE * CLIPPER_SCALE)
    offsetter.AddPaths(paths, join, pyclipper.ET_CLOSEDPOLYGON)
    return _cleaned(offsetter.Execute(delta * CLIPPER_SCALE))


def _cleaned(paths: list) -> list:
    """`paths` without vertices within CLEAN_DISTANCE of a neighbour or of the line through their
    neighbours, and without the paths that leaves with fewer than 3 vertices."""
    return [path for path in pyclipper.CleanPolygons(paths, CLEAN_DISTANCE * CLIPPER_SCALE) if len(path) >= 3]


def _clip(subject: list, clip: list, operation: int) -> list:
    """Clipper paths of `subject` ∩ / − `clip` (pyclipper.CT_INTERSECTION / CT_DIFFERENCE), nonzero fill."""
    if not subject:
        return []
    if not clip:
        return [] if operation == pyclipper.CT_INTERSECTION else subject
    clipper = pyclipper.Pyclipper()
    clipper.AddPaths(subject, pyclipper.PT_SUBJECT, True)
    clipper.AddPaths(clip, pyclipper.PT_CLIP, True)
    return clipper.Execute(operation, pyclipper.PFT_NONZERO, pyclipper.PFT_NONZERO)


def _tree(paths: list) -> MultiPolygon:
    """Clipper paths (non-zero rule) as a valid MultiPolygon, cleaned; empty for no paths."""
    return clipper_polygons(paths, clean=CLEAN_DISTANCE) if paths else MultiPolygon()


def offset(geom: BaseGeometry, delta: float, join: str = "round") -> MultiPolygon:
    """Offset a (Multi)Polygon by `delta` mm (negative = inward) with pyclipper."""
    kind = pyclipper.JT_ROUND if join == "round" else pyclipper.JT_MITER
    return _tree(_offset_paths(_geom_paths(geom), delta, kind))


def inset(geom: BaseGeometry, distance: float, thin: float) -> MultiPolygon:
    """Shrink by `distance` and drop parts narrower than 2 · `thin` (see `_inset_paths`)."""
    return _tree(_inset_paths(_geom_paths(geom), distance, thin))


def _inset_paths(paths: list, distance: float, thin: float) -> list:
    """Clipper paths (outer CCW, holes CW) shrunk by `distance` mm, parts narrower than 2 · `thin` dropped.

    offset2 (shrink by d + thin with round joins, grow by thin with mitre joins) removes the thin
    parts and keeps convex corners sharp; intersecting with the plain shrink by d removes the
    mitre spikes the grow step makes where a thin part was cut off, so every point stays at least
    `distance` inside. Stays in clipper paths, so successive perimeters need no shapely round trip.
    """
    if thin <= 0:
        return _offset_paths(paths, -distance, pyclipper.JT_ROUND)
    shrunk = _offset_paths(paths, -(distance + thin), pyclipper.JT_ROUND)
    if not shrunk:
        return []
    opened = _offset_paths(shrunk, thin, pyclipper.JT_MITER)
    plain = _offset_paths(paths, -distance, pyclipper.JT_ROUND)
    if not opened or not plain:
        return []
    return _cleaned(_clip(opened, plain, pyclipper.CT_INTERSECTION))


def _path_rings(paths: list) -> list[np.ndarray]:
    """Closed rings (K, 2) in mm of clipper paths, orientation kept (outer CCW, holes CW)."""
    return [np.asarray(path, dtype=np.float64) / CLIPPER_SCALE for path in paths]


def _multi(geom: BaseGeometry | None) -> MultiPolygon:
    """Only the polygonal parts of `geom`, as a MultiPolygon."""
    if geom is None or geom.is_empty:
        return MultiPolygon()
    if isinstance(geom, MultiPolygon):
        return geom
    if isinstance(geom, Polygon):
        return MultiPolygon([geom])
    parts = shapely.get_parts(geom)  # flattens collections one level
    out = []
    for g in parts:
        if isinstance(g, MultiPolygon):
            out.extend(g.geoms)
        elif isinstance(g, Polygon) and not g.is_empty:
            out.append(g)
    return MultiPolygon(out)


def _drop_small(geom: BaseGeometry, min_area: float) -> MultiPolygon:
    geom = _multi(geom)
    return MultiPolygon([g for g in geom.geoms if g.area >= min_area])


def clean_outline(geom: BaseGeometry | None, params: RegionParams) -> MultiPolygon:
    """A slice made valid, simplified to `params.resolution`, slivers below `min_area` dropped."""
    geom = _multi(geom)
    if geom.is_empty:
        return geom
    if not geom.is_valid:
        geom = _multi(shapely.make_valid(geom))
    if params.resolution > 0:
        # Douglas-Peucker is ~15× faster than the topology-preserving variant; fall back when it breaks validity
        simple = _multi(geom.simplify(params.resolution, preserve_topology=False))
        geom = simple if simple.is_valid else _multi(geom.simplify(params.resolution, preserve_topology=True))
    return shapely.orient_polygons(_drop_small(geom, params.min_area))


def _rings(geom: BaseGeometry) -> list[np.ndarray]:
    """Closed rings (first point not repeated): exteriors CCW, holes CW."""
    out = []
    for polygon in _multi(geom).geoms:
        polygon = shapely.orient_polygons(polygon)
        for ring in [polygon.exterior, *polygon.interiors]:
            coords = np.asarray(ring.coords)[:-1]
            if len(coords) >= 3:
                out.append(coords)
    return out


# ----------------------------------------------------------------------------- per-layer geometry


@dataclass
class _Shell:
    loops: list[list[np.ndarray]]  # per depth (0 = external), closed rings
    infill_area: MultiPolygon  # where infill centrelines may go
    widths: tuple[float, float, float, float]  # external, perimeter, solid, sparse
    beads: list  # gap fill and thin walls (_Bead)


def _layer_widths(params: RegionParams, index: int) -> tuple[float, float, float, float]:
    if index == 0:
        w = params.first_layer_width
        return w, w, w, w
    return params.external_perimeter_width, params.extrusion_width, params.solid_infill_width, params.extrusion_width


def _shell(outline: MultiPolygon, index: int, height: float, params: RegionParams, beads: bool = True,
           outline_paths: list | None = None) -> _Shell:
    """The perimeter loops, infill area and (when `beads`) gap fill and thin walls of one layer
    (`outline_paths`: the outline's `_geom_paths`, when the caller has them already)."""
    widths = _layer_widths(params, index)
    ext_w, per_w, solid_w, _ = widths
    ext_sp = bead_spacing(ext_w, height, params.perimeter_overlap)
    per_sp = bead_spacing(per_w, height, params.perimeter_overlap)
    loops: list[list[np.ndarray]] = []
    outline_paths = _geom_paths(outline) if outline_paths is None else outline_paths
    region = outline_paths  # clipper paths of the current perimeter's centreline region
    regions, region_widths = [], []
    last_spacing = 0.0
    for depth in range(params.perimeters):
        if depth == 0:
            step, bead = ext_w / 2.0, ext_w
        elif depth == 1:
            step, bead = (ext_sp + per_sp) / 2.0, per_w
        else:
            step, bead = per_sp, per_w
        inner = _inset_paths(region, step, THIN_FRACTION * bead)
        if not inner:
            break
        region = inner
        regions.append(region)
        region_widths.append(bead)
        loops.append(_path_rings(region))
        last_spacing = ext_sp if depth == 0 else per_sp
    if loops:  # `region` is the innermost perimeter's centreline region
        infill_inset = (last_spacing / 2.0 + solid_w / 2.0) * (1.0 - params.infill_overlap)
        infill_area = _tree(_inset_paths(region, infill_inset, 0.0))
    elif params.perimeters == 0:
        infill_area = inset(outline, solid_w / 2.0, 0.0)
    else:
        infill_area = MultiPolygon()
    infill_area = _drop_small(infill_area, params.min_area)
    found = []
    if beads and (params.gap_fill or params.thin_walls):
        found = gap_beads(outline, _footprint_paths(regions, region_widths, infill_area, solid_w), params, outline_paths)
    return _Shell(loops=loops, infill_area=infill_area, widths=widths, beads=found)


# ----------------------------------------------------------------------------- gap fill and thin walls


@dataclass
class _Bead:
    """A variable-width open path: kind ("gap_fill" | "thin_wall"), points (N, 2) mm, widths (N,) mm."""

    kind: str
    points: np.ndarray
    widths: np.ndarray


def _rough_offset(paths: list, delta: float) -> list:
    """Round-joined offset of clipper paths by `delta` mm at GAP_ARC_TOLERANCE, uncleaned: for finding
    gaps, where a hundredth of a millimetre does not matter and the fine arcs would cost 3x."""
    if not paths:
        return []
    offsetter = pyclipper.PyclipperOffset(MITER_LIMIT, GAP_ARC_TOLERANCE * CLIPPER_SCALE)
    offsetter.AddPaths(paths, pyclipper.JT_ROUND, pyclipper.ET_CLOSEDPOLYGON)
    return offsetter.Execute(delta * CLIPPER_SCALE)


def _footprint_paths(shell_regions: list[list], widths: list[float], infill_area: MultiPolygon, infill_width: float) -> list:
    """Clipper paths of the area the perimeter loops and the infill cover: per depth its centreline
    region grown by w/2 minus the region shrunk by w/2 (the loop's bead), and the infill area grown
    by the infill's half width."""
    covered: list = []
    for region, w in zip(shell_regions, widths):
        outer = _rough_offset(region, w / 2.0)
        inner = _rough_offset(region, -w / 2.0)
        covered.extend(_clip(outer, inner, pyclipper.CT_DIFFERENCE) if inner else outer)
    if not infill_area.is_empty:
        covered.extend(_rough_offset(_geom_paths(infill_area), infill_width / 2.0))
    return covered


def _unique_rows(points: np.ndarray) -> np.ndarray:
    """The distinct rows of `points` (n, 2), sorted by x then y (np.unique(points, axis=0), without
    its structured-array sort, several times slower)."""
    if len(points) == 0:
        return points.reshape(0, 2)
    points = points[np.lexsort((points[:, 1], points[:, 0]))]
    distinct = np.r_[True, (points[1:] != points[:-1]).any(axis=1)]
    return points[distinct]


def _row_keys(points: np.ndarray) -> np.ndarray:
    """(n,) complex keys x + iy of points (n, 2): numpy orders complex numbers by real part, then
    imaginary part, so rows sorted by x then y have sorted keys (for np.searchsorted)."""
    return points[:, 0] + 1j * points[:, 1]


def voronoi_edges(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The finite edges of the Voronoi diagram of `points` (n, 2), distinct and sorted by x then y
    (`_unique_rows`), from their Delaunay triangulation (GEOS): each edge shared by two triangles
    gives the segment between their circumcentres.

    Returns (edges (E, 2, 2) mm, radius (E, 2) the circumradius at each end, i.e. its distance to the
    nearest of `points`). Whole-array numpy; shapely's own voronoi_polygons(only_edges=True) is ten
    times slower on the same points."""
    circles = _circumcircles(points)
    if circles is None:
        return np.zeros((0, 2, 2)), np.zeros((0, 2))
    points, corners, centre, r, ok = circles
    return _dual_edges(points, corners, centre, r, ok)


def _circumcircles(points: np.ndarray):
    """The Delaunay triangles of `points` (n, 2, distinct, sorted by x then y; GEOS) as (points (n', 2),
    the samples they are made of (snapped to a micron if GEOS failed on the originals), corners (T, 3, 2),
    centre (T, 2) mm, circumradius (T,) mm, ok (T,) bool: not degenerate), or None for fewer than two."""
    if len(points) < 3:
        return None
    try:
        triangles = shapely.delaunay_triangles(shapely.multipoints(points))
    except shapely.errors.GEOSException:
        # GEOS' incremental triangulation can fail to locate a vertex among near-collinear samples of a
        # sliver; snapped to a micron it succeeds (the corners then map back to the snapped points)
        points = _unique_rows(np.round(points, 6))
        triangles = shapely.delaunay_triangles(shapely.multipoints(points))
    # the collection's coordinates, triangle by triangle (no shapely object per triangle)
    corners = shapely.get_coordinates(triangles).reshape(-1, 4, 2)[:, :3]  # rings repeat their first point
    if len(corners) < 2:
        return None
    a, b, c = corners[:, 0], corners[:, 1], corners[:, 2]
    ab, ac = b - a, c - a
    den = 2.0 * (ab[:, 0] * ac[:, 1] - ab[:, 1] * ac[:, 0])
    ok = np.abs(den) > 1e-18
    ab2, ac2 = (ab**2).sum(axis=1), (ac**2).sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        ux = (ac[:, 1] * ab2 - ab[:, 1] * ac2) / den
        uy = (ab[:, 0] * ac2 - ac[:, 0] * ab2) / den
    centre = a + np.column_stack([ux, uy])
    r = np.hypot(ux, uy)
    return points, corners, centre, r, ok


def _dual_edges(points: np.ndarray, corners: np.ndarray, centre: np.ndarray, r: np.ndarray,
                alive: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(edges (E, 2, 2), radius (E, 2)) between the circumcentres of every two `alive` (T,) triangles
    (corners (T, 3, 2), copies of `points`) sharing a side, ordered by the side's corner ids in `points`
    (smaller, larger), the lower triangle of a pair first. Dropping triangles first keeps the
    surviving edges in the order of the full diagram's (a stable sort on one integer key per side)."""
    keep = np.flatnonzero(alive)
    if len(keep) < 2:
        return np.zeros((0, 2, 2)), np.zeros((0, 2))
    ids = _sample_ids(points, corners[keep].reshape(-1, 2)).reshape(-1, 3)
    pairs = np.sort(np.concatenate([ids[:, [0, 1]], ids[:, [1, 2]], ids[:, [2, 0]]]), axis=1)  # (3K, 2)
    owner = np.tile(keep, 3)
    key = pairs[:, 0].astype(np.int64) * (int(ids.max()) + 1) + pairs[:, 1]
    order = np.argsort(key, kind="stable")
    key, owner = key[order], owner[order]
    twin = np.flatnonzero(key[1:] == key[:-1])  # side k and k + 1 are one side of two triangles
    t0, t1 = owner[twin], owner[twin + 1]
    return np.stack([centre[t0], centre[t1]], axis=1), np.column_stack([r[t0], r[t1]])


def _inside_voronoi_edges(gaps: BaseGeometry, points: np.ndarray, min_radius: float) -> tuple[np.ndarray, np.ndarray]:
    """(ends (K, 2, 2), radius (K, 2)): the edges of `voronoi_edges(points)` lying in the interior of
    `gaps` with both ends at least `min_radius` mm from the samples, in their order. The cheap tests
    (radius, circumcentre inside) drop triangles before their sides are paired (an edge needs both
    ends to pass), the exact segment test (contains_properly) runs only on the edges left."""
    circles = _circumcircles(points)
    if circles is None:
        return np.zeros((0, 2, 2)), np.zeros((0, 2))
    points, corners, centre, r, ok = circles
    alive = ok & (r >= min_radius)
    shapely.prepare(gaps)
    candidate = np.flatnonzero(alive)
    alive[candidate] = shapely.contains_xy(gaps, centre[candidate, 0], centre[candidate, 1])
    ends, radius = _dual_edges(points, corners, centre, r, alive)
    if len(ends) == 0:
        return ends, radius
    inside = shapely.contains_properly(gaps, shapely.linestrings(ends))
    return ends[inside], radius[inside]


def _sample_ids(points: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """Index in `points` (n, 2, distinct, sorted by x then y) of each of `corners` (m, 2), the
    triangulation's copies of them: a binary search on the rows' keys. Ids in the sorted points order
    the corners as np.unique's ids would (either keeps the order by x then y), so the edges come out
    in the same order."""
    keys = _row_keys(points)
    wanted = _row_keys(corners)
    ids = np.minimum(np.searchsorted(keys, wanted), len(keys) - 1)
    if not (keys[ids] == wanted).all():  # a corner GEOS moved (never seen): number them by value instead
        _, ids = np.unique(corners, axis=0, return_inverse=True)
    return ids.reshape(-1)


def gap_beads(outline: MultiPolygon, covered: list, params: RegionParams, outline_paths: list | None = None) -> list[_Bead]:
    """Variable-width beads along the medial axis of what the loops and the infill leave empty.

    The gaps are `outline` minus `covered` (clipper paths), opened by gap_fill_min_width / 2 (parts
    narrower than the narrowest bead are left; the opening rounds their corners by as much). Their medial axis is approximated by the Voronoi
    diagram (`voronoi_edges`, `_inside_voronoi_edges`) of the boundary densified to SKELETON_STEP: the Voronoi edges lying inside the gap,
    whose ends are at least gap_fill_min_width / 2 from the boundary (which cuts the spurs to
    the corners short), merged into polylines. A bead's width at each point is twice its distance to
    the boundary (the circumradius of its Voronoi vertex: the gap's edges are the neighbouring beads'
    edges, which already overlap their own neighbours), between gap_fill_min_width and
    GAP_MAX_NOZZLES nozzle diameters. Gaps touching the outline are thin walls (no loop fitted
    there), the others gap fill. Deterministic (GEOS' Voronoi of the same points). `outline_paths`: the
    outline's `_geom_paths`, when the caller has them already.
    """
    min_w = params.gap_fill_min_width
    kinds = [k for k, on in (("gap_fill", params.gap_fill), ("thin_wall", params.thin_walls)) if on]
    if not kinds or outline.is_empty:
        return []
    empty = _clip(_geom_paths(outline) if outline_paths is None else outline_paths, covered, pyclipper.CT_DIFFERENCE)
    if not empty:
        return []
    opened = _cleaned(_rough_offset(_rough_offset(empty, -min_w / 2.0), min_w / 2.0))
    if not opened:
        return []
    gaps = _tree(opened)
    parts = shapely.get_parts(gaps)
    if len(parts) == 0:
        return []
    boundary = shapely.segmentize(shapely.boundary(gaps), SKELETON_STEP)
    samples = _unique_rows(shapely.get_coordinates(boundary))
    ends, radius = _inside_voronoi_edges(gaps, samples, min_w / 2.0)
    if len(ends) == 0:
        return []
    lines = shapely.get_parts(shapely.line_merge(shapely.multilinestrings(shapely.linestrings(ends))))
    max_w = GAP_MAX_NOZZLES * params.nozzle_diameter
    outline_edge = shapely.boundary(outline)
    shapely.prepare(outline_edge)
    owners = shapely.STRtree(parts).query_nearest(shapely.line_interpolate_point(lines, 0.5, normalized=True),
                                                  all_matches=False)[1]
    thin = shapely.dwithin(parts, outline_edge, 2.0 * GAP_ARC_TOLERANCE)[owners]
    coords, index = shapely.get_coordinates(lines, return_index=True)
    widths = np.clip(2.0 * _vertex_radius(ends, radius, coords), min_w, max_w)
    starts = np.r_[0, np.flatnonzero(np.diff(index)) + 1, len(index)]  # line k is coords[starts[k]:starts[k + 1]]
    line_kinds = np.where(thin, "thin_wall", "gap_fill")
    step = np.hypot(*np.diff(coords, axis=0).T)
    along = index[1:] == index[:-1]  # the steps within a line
    length = np.bincount(index[1:][along], weights=step[along], minlength=len(lines))
    wanted = np.isin(line_kinds, kinds) & (np.diff(starts) >= 2) & (length >= min_w)
    out = []
    for k in np.flatnonzero(wanted).tolist():
        pts, w, kind = coords[starts[k]:starts[k + 1]], widths[starts[k]:starts[k + 1]], str(line_kinds[k])
        if kind == "gap_fill":
            keep = _simplified(np.column_stack([pts, GAP_WIDTH_WEIGHT * w]), GAP_PATH_TOLERANCE)
            pts, w = pts[keep], w[keep]
        out.append(_Bead(kind, pts, w))
    return out


def _simplified(points: np.ndarray, tolerance: float) -> np.ndarray:
    """(N,) bool: the points of the polyline `points` (N, D) that Douglas-Peucker keeps at `tolerance`
    (the ends always; a closed polyline, first = last, by its distance from that point)."""
    keep = np.zeros(len(points), dtype=bool)
    keep[[0, -1]] = True
    stack = [(0, len(points) - 1)]
    while stack:
        a, b = stack.pop()
        if b - a < 2:
            continue
        chord, rel = points[b] - points[a], points[a + 1:b] - points[a]
        length2 = float(chord @ chord)
        t = np.clip(rel @ chord / length2, 0.0, 1.0) if length2 > 0 else np.zeros(len(rel))
        d2 = ((rel - t[:, None] * chord) ** 2).sum(axis=1)
        k = int(np.argmax(d2))
        if d2[k] > tolerance * tolerance:
            m = a + 1 + k
            keep[m] = True
            stack += [(a, m), (m, b)]
    return keep


def _vertex_radius(ends: np.ndarray, radius: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(m,) radius of the Voronoi vertex at each of `points` (m, 2), which are copies of the edge
    ends `ends` (K, 2, 2) with radii `radius` (K, 2): the distance from each to the nearest sample."""
    tips, tip_radius = ends.reshape(-1, 2), radius.reshape(-1)
    order = np.lexsort((tips[:, 1], tips[:, 0]))
    keys = _row_keys(tips[order])
    at = np.minimum(np.searchsorted(keys, _row_keys(points)), len(keys) - 1)
    return tip_radius[order][at]


class _WindowIntersection:
    """Intersections of `items[lo..hi]` for windows whose ends only move forward.

    The two-stack sliding-window aggregate: each item enters and leaves once, so a sweep over all
    layers costs about three intersections per layer instead of one per layer in the window. The
    intersections are pyclipper's on integer paths (several times faster than shapely's on these
    outlines); each item is converted once, and answers stay clipper paths (`query_paths`) unless
    asked for as shapely (`query`).
    """

    def __init__(self, items: list[BaseGeometry], paths: dict[int, list] | None = None):
        self.items = items
        self.paths: dict[int, list] = {} if paths is None else paths  # item index -> its clipper paths (may be shared)
        self.lo, self.hi = 0, -1  # current window, inclusive
        self.front: list[list] = []  # front[-1] = ∩ items[lo..mid], clipper paths
        self.back: list | None = None  # ∩ items[mid+1..hi]
        self.mid = -1

    def _item(self, index: int) -> list:
        if index not in self.paths:
            self.paths[index] = _geom_paths(self.items[index])
        return self.paths[index]

    @staticmethod
    def _meet(a: list, b: list) -> list:
        return _clip(a, b, pyclipper.CT_INTERSECTION)

    def query(self, lo: int, hi: int) -> MultiPolygon:
        """∩ items[lo..hi] as a MultiPolygon."""
        return _tree(self.query_paths(lo, hi))

    def query_paths(self, lo: int, hi: int) -> list:
        """∩ items[lo..hi] as clipper paths (windows must not move backwards, else it starts over)."""
        if lo > self.hi or lo < self.lo or hi < self.hi:
            self.lo, self.hi, self.front, self.back, self.mid = lo, lo - 1, [], None, lo - 1
        while self.hi < hi:
            self.hi += 1
            item = self._item(self.hi)
            self.back = item if self.back is None else self._meet(self.back, item)
        while self.lo < lo:
            if not self.front:
                self._transfer()
            self.front.pop()
            self.lo += 1
        if not self.front and self.back is None:
            raise AssertionError("empty window")
        if not self.front:
            return self.back
        if self.back is None:
            return self.front[-1]
        return self._meet(self.front[-1], self.back)

    def _transfer(self) -> None:
        aggregate = None
        stack = []
        for index in range(self.hi, self.mid, -1):
            item = self._item(index)
            aggregate = item if aggregate is None else self._meet(item, aggregate)
            stack.append(aggregate)
        self.front = stack
        self.mid = self.hi
        self.back = None


def _cover_windows(tops: np.ndarray, bottoms: np.ndarray, thickness: float, up: bool, eps: float = 1e-9):
    """Per layer the (lo, hi) range of layers that must all cover it, None where nothing covers
    (the part ends within `thickness`), or "all" when thickness is 0 (no skins)."""
    n = len(tops)
    if thickness <= 0:
        return ["all"] * n
    bottoms = np.maximum.accumulate(bottoms)  # searchsorted needs them sorted (they are, in a layer table)
    windows: list = []
    for i in range(n):
        if up:
            reach = tops[i] + thickness - eps
            hi = int(np.searchsorted(bottoms, reach, side="left")) - 1
            windows.append((i + 1, hi) if tops[-1] >= reach and hi >= i + 1 else None)
        else:
            reach = bottoms[i] - thickness + eps
            lo = int(np.searchsorted(tops, reach, side="right"))
            windows.append((lo, i - 1) if bottoms[0] <= reach and lo <= i - 1 else None)
    return windows


def _uncovered(area: MultiPolygon, area_paths: list, window, covers: _WindowIntersection) -> MultiPolygon:
    """The part of `area` (clipper paths `area_paths`) not under every layer of `window` ("all": no skin
    wanted; None: nothing covers). The difference is clipper's: a covered area (most layers) is an
    empty answer, with no conversion of the cover to shapely."""
    if isinstance(window, str):
        return MultiPolygon()
    if window is None:
        return area
    return _tree(_clip(area_paths, covers.query_paths(*window), pyclipper.CT_DIFFERENCE))


def _classify(outlines, shells, tops, bottoms, params: RegionParams, first: int = 0,
              outline_paths: dict[int, list] | None = None):
    """Per layer {kind: MultiPolygon} of the infill area: skins by thickness, the rest sparse.

    `shells` are those of layers first, first + 1, ...; `outlines`, `tops` and `bottoms` cover all layers.
    Bridges (the skin over air) are grown by BRIDGE_ANCHOR into the infill area around them (which
    becomes skin), so their lines end on the layer below; the solid skin resting on the previous layer's sparse infill is
    `internal_bridge_infill` (the first of these shells is only there to give its sparse area).
    """
    out = []
    n = len(outlines)
    windows_up = _cover_windows(tops, bottoms, params.top_thickness, up=True)
    windows_down = _cover_windows(tops, bottoms, params.bottom_thickness, up=False)
    outline_paths = {} if outline_paths is None else outline_paths  # both windows convert each outline once
    above, below = _WindowIntersection(outlines, outline_paths), _WindowIntersection(outlines, outline_paths)
    previous_sparse = MultiPolygon()
    for i, shell in enumerate(shells, start=first):
        area = shell.infill_area
        kinds: dict[str, MultiPolygon] = {}
        if area.is_empty:
            out.append(kinds)
            previous_sparse = MultiPolygon()
            continue
        area_paths = _geom_paths(area)
        top = _uncovered(area, area_paths, windows_up[i], above)
        bottom = _uncovered(area, area_paths, windows_down[i], below)
        skin = top if bottom.is_empty else (bottom if top.is_empty else _multi(top.union(bottom)))
        # the exposed surface itself: not covered by the very next layer
        top_solid = top if top.is_empty or i == n - 1 else _multi(top.difference(outlines[i + 1]))
        # over air: not resting on the previous layer, grown into the infill area around it for anchors
        bridge = MultiPolygon()
        if i > 0 and not bottom.is_empty:
            bridge = _drop_small(bottom.difference(outlines[i - 1]), params.min_area)
            if not bridge.is_empty:
                bridge = _multi(offset(bridge, BRIDGE_ANCHOR).intersection(area))
                skin = _multi(skin.union(bridge))
            if not top_solid.is_empty and not bridge.is_empty:
                bridge = _multi(bridge.difference(top_solid))
        solid = skin
        for taken in (top_solid, bridge):
            if not taken.is_empty and not solid.is_empty:
                solid = _multi(solid.difference(taken))
        internal_bridge_infill = MultiPolygon()
        if not solid.is_empty and not previous_sparse.is_empty and params.infill_density < 1.0:
            internal_bridge_infill = _drop_small(solid.intersection(previous_sparse), params.min_area)
            if not internal_bridge_infill.is_empty:
                solid = _multi(solid.difference(internal_bridge_infill))
        sparse = area.difference(skin) if not skin.is_empty else area
        kinds["top_solid_infill"] = _drop_small(top_solid, params.min_area)
        kinds["bridge_infill"] = _drop_small(bridge, params.min_area)
        kinds["internal_bridge_infill"] = internal_bridge_infill
        kinds["solid_infill"] = _drop_small(solid, params.min_area)
        kinds["internal_infill"] = _drop_small(sparse, params.min_area)
        previous_sparse = kinds["internal_infill"] if params.infill_density > 0 else MultiPolygon()
        out.append(kinds)
    return out


def _skirt_brim(outline0: MultiPolygon, support0: BaseGeometry | None, height: float, params: RegionParams):
    """(skirt rings outermost first, brim rings outermost first) for layer 0."""
    w = params.first_layer_width
    sp = bead_spacing(w, height, params.perimeter_overlap)
    brim: list[np.ndarray] = []
    footprint: BaseGeometry = outline0
    if params.brim_width > 0 and not outline0.is_empty:
        exteriors = MultiPolygon([Polygon(g.exterior) for g in outline0.geoms])
        count = max(1, int(math.floor((params.brim_width - w) / sp + 1e-9)) + 1)
        for k in range(count - 1, -1, -1):
            brim.extend(_rings(offset(exteriors, w / 2.0 + k * sp)))
        footprint = offset(exteriors, w + (count - 1) * sp)
    skirt: list[np.ndarray] = []
    if support0 is not None and not support0.is_empty:
        footprint = footprint.union(support0)
    if (params.skirt_loops > 0 or params.skirt_min_length > 0) and not footprint.is_empty:
        hull = footprint.convex_hull
        if isinstance(hull, Polygon) and hull.area > 0:
            loops = []
            total = 0.0
            k = 0
            while k < params.skirt_loops or (total < params.skirt_min_length and k < 1000):
                rings = _rings(offset(hull, params.skirt_distance + w / 2.0 + k * sp))
                loops.append(rings)
                total += sum(_ring_length(r) for r in rings)
                k += 1
            for rings in reversed(loops):
                skirt.extend(rings)
    return skirt, brim


def _ring_length(ring: np.ndarray) -> float:
    return float(np.hypot(*(np.roll(ring, -1, axis=0) - ring).T).sum())


def _support_lines(region: BaseGeometry, outline: MultiPolygon, index: int, z: float, width: float,
                   params: RegionParams) -> list[np.ndarray]:
    region = _multi(region)
    if region.is_empty:
        return []
    if not outline.is_empty:
        region = _multi(region.difference(offset(outline, params.support_xy_distance)))
    area = inset(region, width / 2.0, 0.0)
    if area.is_empty:
        return []
    pattern = Rectilinear(angle=params.support_angle, alternate=False, connect=True)
    return pattern.fill(area, index, z, params.support_spacing)


# ----------------------------------------------------------------------------- seams and order


def _turns(ring: np.ndarray) -> np.ndarray:
    """Signed turning angle at each vertex of a closed ring (positive = left turn)."""
    before = ring - np.roll(ring, 1, axis=0)
    after = np.roll(ring, -1, axis=0) - ring
    cross = before[:, 0] * after[:, 1] - before[:, 1] * after[:, 0]
    dot = (before * after).sum(axis=1)
    return np.arctan2(cross, dot)


def _rear_vertex(ring: np.ndarray) -> int:
    return int(np.lexsort((ring[:, 0], -ring[:, 1]))[0])


def _corner_vertex(ring: np.ndarray) -> int:
    """Sharpest corner, concave preferred (hides the seam), rearmost on ties; the rearmost vertex if none."""
    turns = _turns(ring)
    ccw = signed_area(ring) > 0
    concave = -turns if ccw else turns  # right turns on a CCW ring (left on a CW hole) are concave
    score = np.abs(turns) + 0.5 * (concave > 0) * np.abs(turns)
    if score.max() < CORNER_ANGLE:
        return _rear_vertex(ring)
    best = np.flatnonzero(score >= score.max() - 1e-9)
    sub = ring[best]
    return int(best[np.lexsort((sub[:, 0], -sub[:, 1]))[0]])


def _nearest_vertex(ring: np.ndarray, point: np.ndarray) -> int:
    return int(np.argmin(((ring - point) ** 2).sum(axis=1)))


def _rotate(ring: np.ndarray, start: int) -> np.ndarray:
    """The closed ring (K, 2) starting at vertex `start` (np.roll's result, without its overhead)."""
    return np.concatenate((ring[start:], ring[:start]))


@dataclass
class _Item:
    kind: str
    points: np.ndarray
    closed: bool
    width: float
    seam: int | None = None  # fixed start vertex of a closed loop
    widths: np.ndarray | None = None  # (N,) per-point widths of a variable-width path
    ordered: bool = False  # printed in the given order (monotonic fill), the whole group maybe reversed


def _order_items(items: list[_Item], position: np.ndarray, nearest_seam: bool) -> tuple[list[Path], np.ndarray]:
    """Greedy nearest-neighbour order; open paths may be reversed, loops start at their seam.

    Ties go to the earlier item (then the path's start), so the order is deterministic.
    """
    n = len(items)
    if n == 0:
        return [], position
    free_seam = np.array([it.closed and (it.seam is None or nearest_seam) for it in items])
    heads = np.array([it.points[it.seam] if it.closed and not free else it.points[0]
                      for it, free in zip(items, free_seam)], dtype=np.float64)
    tails = np.array([it.points[-1] for it in items], dtype=np.float64)
    reversible = np.array([not it.closed for it in items])
    alive = np.ones(n, dtype=bool)
    free_ids = np.flatnonzero(free_seam)
    out: list[Path] = []
    reversing = bool(reversible.any())  # loops only: no tail distances to look at
    for _ in range(n):
        d_head = ((heads - position) ** 2).sum(axis=1)
        for k in free_ids:
            if alive[k]:
                d_head[k] = ((items[k].points - position) ** 2).sum(axis=1).min()
        d_head[~alive] = np.inf
        index = int(np.argmin(d_head))
        reverse = False
        if reversing:
            d_tail = ((tails - position) ** 2).sum(axis=1)
            d_tail[~(alive & reversible)] = np.inf
            k_tail = int(np.argmin(d_tail))
            reverse = bool(d_tail[k_tail] < d_head[index])
            if reverse:
                index = k_tail
        alive[index] = False
        item = items[index]
        if item.closed:
            v = _nearest_vertex(item.points, position) if free_seam[index] else item.seam
            pts = _rotate(item.points, v)
            position = pts[0]
        else:
            pts = item.points[::-1] if reverse else item.points
            position = pts[-1]
        widths = None if item.widths is None else np.ascontiguousarray(item.widths[::-1] if reverse else item.widths)
        out.append(Path(kind=item.kind, points=np.ascontiguousarray(pts, dtype=np.float64), closed=item.closed,
                        width=item.width if widths is None else float(widths.mean()), widths=widths))
    return out, position


def _in_order(items: list[_Item], position: np.ndarray) -> tuple[list[Path], np.ndarray]:
    """Open paths in their given order, or all reversed (each path too) when the last one's end is
    nearer the nozzle than the first one's start; returns (paths, nozzle position after)."""
    if not items:
        return [], position
    backwards = ((items[-1].points[-1] - position) ** 2).sum() < ((items[0].points[0] - position) ** 2).sum()
    sequence = items[::-1] if backwards else items
    out = []
    for it in sequence:
        pts = np.ascontiguousarray(it.points[::-1] if backwards else it.points, dtype=np.float64)
        out.append(Path(kind=it.kind, points=pts, closed=False, width=it.width))
    return out, out[-1].points[-1]


#: below this many (ring vertex, target) pairs the nearest target is found by brute force, above by an STRtree
BRUTE_FORCE_PAIRS = 200_000


def _nearest_vertices(rings: list[np.ndarray], targets: np.ndarray) -> list[tuple[int, float]]:
    """Per ring (index of its vertex nearest to any of `targets` (M, 2), that squared distance); first
    vertex on ties. All rings at once: brute force for small layers, one STRtree query for large ones
    (a layer with many holes costs n log n, not n²)."""
    if not rings:
        return []
    vertices = np.concatenate(rings)
    if len(vertices) * len(targets) <= BRUTE_FORCE_PAIRS:
        nearest = ((vertices[:, None, :] - targets[None, :, :]) ** 2).sum(axis=2).min(axis=1)
    else:
        tree = shapely.STRtree(shapely.points(targets))
        found, dist = tree.query_nearest(shapely.points(vertices), return_distance=True, all_matches=False)
        nearest = np.empty(len(vertices))
        nearest[found[0]] = dist**2
    out = []
    start = 0
    for ring in rings:
        v = int(np.argmin(nearest[start : start + len(ring)]))
        out.append((v, float(nearest[start + v])))
        start += len(ring)
    return out


def _choose_seams(loops: list[list[np.ndarray]], previous: np.ndarray, params: RegionParams) -> tuple[list[list[int]], np.ndarray]:
    """Fixed seam vertex per loop (rings per depth, 0 = external) for aligned / rear seams; returns (per
    depth, per ring indices, the external loops' seam points (K, 2))."""
    seams: list[list[int]] = []
    reach = ALIGNED_SEAM_REACH * params.external_perimeter_width
    external = np.zeros((0, 2))
    for depth, rings in enumerate(loops):
        if params.seam == "rear":
            chosen = [_rear_vertex(ring) for ring in rings]
        elif depth == 0:
            near = _nearest_vertices(rings, previous) if len(previous) else [None] * len(rings)
            chosen = [hit[0] if hit is not None and hit[1] <= reach * reach else _corner_vertex(ring)
                      for ring, hit in zip(rings, near)]
        elif len(external):
            chosen = [v for v, _ in _nearest_vertices(rings, external)]
        else:
            chosen = [_corner_vertex(ring) for ring in rings]
        if depth == 0:
            external = np.array([ring[v] for ring, v in zip(rings, chosen)]).reshape(-1, 2)
        seams.append(chosen)
    return seams, external


def _island_index(islands: list[Polygon], points: np.ndarray) -> np.ndarray:
    """Island of each point (the one containing it, else the nearest)."""
    if len(points) == 0:
        return np.zeros(0, dtype=np.int64)
    tree = shapely.STRtree(islands)
    geoms = shapely.points(points)
    found = np.full(len(points), -1, dtype=np.int64)
    pairs = tree.query(geoms, predicate="intersects")
    if pairs.shape[1]:
        # first island per point (tree indices ascending per point after sort)
        order = np.lexsort((pairs[1], pairs[0]))
        pairs = pairs[:, order]
        first = np.r_[True, np.diff(pairs[0]) != 0]
        found[pairs[0][first]] = pairs[1][first]
    missing = np.flatnonzero(found < 0)
    if len(missing):
        found[missing] = tree.query_nearest(geoms[missing], return_distance=False, all_matches=False)[1]
    return found


# ----------------------------------------------------------------------------- the planner


def plan_layers(
    layer_polygons: list[BaseGeometry],
    tops: np.ndarray,
    heights: np.ndarray,
    params: RegionParams | None = None,
    support_regions: list[BaseGeometry | None] | None = None,
    jobs: int | None = None,
) -> list[LayerPaths]:
    """Extrusion paths of every layer, in print order: `list(iter_layers(...))`."""
    return list(iter_layers(layer_polygons, tops, heights, params, support_regions, jobs))


def iter_layers(
    layer_polygons: list[BaseGeometry],
    tops: np.ndarray,
    heights: np.ndarray,
    params: RegionParams | None = None,
    support_regions: list[BaseGeometry | None] | None = None,
    jobs: int | None = None,
) -> Iterator[LayerPaths]:
    """Extrusion paths of every layer, in print order, each layer as soon as it is ready (so the
    caller can render layer i while the workers plan later layers).

    Args:
        layer_polygons: L slices (MultiPolygon, mm, oriented part frame), one per layer.
        tops: (L,) layer tops, mm, increasing.
        heights: (L,) layer heights, mm (bottom of layer i = tops[i] - heights[i]).
        params: RegionParams (defaults if None).
        support_regions: optional L areas (or None entries) to fill with support lines.
        jobs: worker processes for the per-layer work (None: `default_jobs()`; 1: none). The
            result does not depend on it.

    Returns:
        an iterator of L LayerPaths (index, z_top = tops[i], height = heights[i], paths). The
        arguments are checked at once (UserError), before the first layer is asked for.
    """
    params = params or RegionParams()
    tops = np.asarray(tops, dtype=np.float64).reshape(-1)
    heights = np.asarray(heights, dtype=np.float64).reshape(-1)
    n = len(layer_polygons)
    if len(tops) != n or len(heights) != n:
        raise UserError(f"{n} layer slices but {len(tops)} tops and {len(heights)} heights; give one of each per layer")
    if support_regions is not None and len(support_regions) != n:
        raise UserError(f"{len(support_regions)} support regions for {n} layers; give one (or None) per layer")
    if n and (np.any(heights <= 0) or np.any(np.diff(tops) <= 0)):
        raise UserError("layer table: heights must be > 0 and tops increasing")
    jobs = resolve_jobs(jobs)
    outlines = [clean_outline(geom, params) for geom in layer_polygons]
    supports = [_multi(support_regions[i]) if support_regions is not None and support_regions[i] is not None else None
                for i in range(n)]
    return _ordered_layers(_PlanInput(outlines, tops, tops - heights, heights, supports, params), jobs)


def _ordered_layers(plan: _PlanInput, jobs: int) -> Iterator[LayerPaths]:
    position = np.zeros(2)
    previous_seams = np.zeros((0, 2))
    for i, work in enumerate(_planned_layers(plan, jobs)):  # ordered here while the workers plan on
        height = float(plan.heights[i])
        paths, position, previous_seams = _order_layer(i, height, plan.outlines, plan.supports[i], work, plan.params,
                                                       position, previous_seams)
        yield LayerPaths(index=i, z_top=float(plan.tops[i]), height=height, paths=paths, boundaries=plan.outlines[i])


# ----------------------------------------------------------------------------- layers in parallel


@dataclass
class _PlanInput:
    """What every chunk of layers is planned from (inherited by forked workers, never pickled)."""

    outlines: list[MultiPolygon]  # L cleaned slices
    tops: np.ndarray  # (L,) mm
    bottoms: np.ndarray  # (L,) mm
    heights: np.ndarray  # (L,) mm
    supports: list[MultiPolygon | None]  # L support areas
    params: RegionParams


@dataclass
class _LayerWork:
    """A layer's paths before ordering: perimeter loops (per depth), infill and support lines."""

    loops: list[list[np.ndarray]]
    widths: tuple[float, float, float, float]
    fills: list[_Item]
    support_lines: list[np.ndarray]
    owner: np.ndarray  # (loops + fills,) island of each loop (depth by depth), then of each fill


def _planned_layers(plan: _PlanInput, jobs: int) -> Iterator[_LayerWork]:
    """Every layer's _LayerWork in layer order, planned chunk by chunk in `jobs` forked processes."""
    for part in imap_chunks(_plan_chunk, plan, layer_chunks(len(plan.outlines)), jobs):
        yield from part


def _plan_chunk(plan: _PlanInput, lo: int, hi: int) -> list[_LayerWork]:
    """Perimeters, skin classification, infill and support lines of layers lo..hi-1."""
    params = plan.params
    start = max(lo - 1, 0)  # the layer below the chunk: its sparse area makes internal bridges
    outline_paths = {i: _geom_paths(plan.outlines[i]) for i in range(start, hi)}  # each outline converted once
    shells = [_shell(plan.outlines[i], i, float(plan.heights[i]), params, beads=i >= lo, outline_paths=outline_paths[i])
              for i in range(start, hi)]
    classes = _classify(plan.outlines, shells, plan.tops, plan.bottoms, params, first=start,
                        outline_paths=outline_paths)[lo - start:]
    shells = shells[lo - start:]
    patterns = {
        "sparse": make_pattern(params.infill_pattern, params.infill_angle, connect=params.connect_infill),
        "solid": Rectilinear(angle=params.infill_angle, alternate=True, connect=params.connect_infill),
        "monotonic": Monotonic(angle=params.infill_angle, alternate=True),
    }
    out = []
    for i, shell, kinds in zip(range(lo, hi), shells, classes):
        height = float(plan.heights[i])
        z_mid = float(plan.tops[i]) - height / 2.0
        fills = [_gap_item(b, height) for b in shell.beads]
        fills += _infill_items(i, z_mid, height, shell, kinds, patterns, params, plan.outlines[i - 1] if i else None)
        support = plan.supports[i]
        lines = [] if support is None else _support_lines(support, plan.outlines[i], i, z_mid, shell.widths[1], params)
        owner = _path_islands(list(plan.outlines[i].geoms), shell.loops, fills)
        out.append(_LayerWork(loops=shell.loops, widths=shell.widths, fills=fills, support_lines=lines, owner=owner))
    return out


def _gap_item(bead: _Bead, height: float) -> _Item:
    """The path of a gap-fill or thin-wall bead on a layer of `height` mm. A gap fill's skeleton widths are
    the gap's width between the neighbouring beads' edges; it is printed h·(1 − π/4) wider, the overlap
    neighbouring stadium beads always share (bead.spacing), so it fills the gap by volume (w·h per mm),
    as PrusaSlicer's gap fill (`Flow::with_width(w + h·(1 − π/4))`), and never has a negative area. A thin
    wall's sides are the part's own surface (a hole's wall too): it is printed exactly as wide as the wall."""
    widths = bead.widths + height * ROUNDING if bead.kind == "gap_fill" else bead.widths
    return _Item(bead.kind, bead.points, False, float(widths.mean()), widths=widths)


def _path_islands(islands: list[Polygon], loops: list[list[np.ndarray]], fills: list[_Item]) -> np.ndarray:
    """Island of each loop (depth by depth, the island holding its first point) and then of each
    fill line (the island holding its first segment's middle)."""
    reps = [ring[0] for rings in loops for ring in rings] + [0.5 * (it.points[0] + it.points[1]) for it in fills]
    if not islands or not reps:  # (a layer without islands prints no loops or fills)
        return np.zeros(len(reps), dtype=np.int64)
    return _island_index(islands, np.array(reps))


def _infill_items(index: int, z: float, height: float, shell: _Shell, classes: dict, patterns: dict,
                  params: RegionParams, lower: MultiPolygon | None = None) -> list[_Item]:
    """Infill lines of one layer, by kind (INFILL_ORDER); `lower` is the previous layer's outline.

    Bridges are round beads of diameter nozzle · sqrt(bridge_flow_ratio), BRIDGE_EXTRA_SPACING
    apart, each piece turned across its shortest anchored span (infill.bridge_angle); internal
    bridges cross the sparse lines below them. With narrow_solid_fill "concentric", solid pieces
    under NARROW_SOLID_BEADS beads across are concentric loops (`_split_narrow`). Top skins (and the skin of layer 0) are monotonic when
    top_bottom_pattern says so; their lines keep their order (`ordered`)."""
    _, _, solid_w, sparse_w = shell.widths
    items: list[_Item] = []
    solid_spacing = bead_spacing(solid_w, height, params.perimeter_overlap)
    bridge_w = params.nozzle_diameter * math.sqrt(params.bridge_flow_ratio)
    for kind in INFILL_ORDER:
        region = classes.get(kind)
        if region is None or region.is_empty:
            continue
        ordered = False
        if kind == "internal_infill":
            if params.infill_density <= 0:
                continue
            width = sparse_w
            if params.infill_density >= 1.0:
                lines = patterns["solid"].fill(region, index, z, bead_spacing(width, height, params.perimeter_overlap))
            else:
                lines = patterns["sparse"].fill(region, index, z, width / params.infill_density)
        elif kind == "bridge_infill":
            width, lines = bridge_w, []
            for piece in region.geoms:
                angle = bridge_angle(piece, lower, bridge_w + BRIDGE_EXTRA_SPACING)
                lines += Rectilinear(angle=angle, alternate=False, connect=params.connect_infill).fill(
                    piece, index, z, bridge_w + BRIDGE_EXTRA_SPACING)
        elif kind == "internal_bridge_infill":
            width = bridge_w
            below = params.infill_angle + (90.0 if (index - 1) % 2 else 0.0)  # the rectilinear sparse lines below
            lines = Rectilinear(angle=below + 90.0, alternate=False, connect=params.connect_infill).fill(
                region, index, z, bridge_w + BRIDGE_EXTRA_SPACING)
        else:
            width = solid_w
            narrow = []
            if params.narrow_solid_fill == "concentric":
                region, narrow = _split_narrow(region, solid_spacing, params.infill_overlap * (solid_spacing + solid_w) / 2.0)
            for ring in narrow:
                items.append(_Item(kind, ring, True, width))
            ordered = params.top_bottom_pattern == "monotonic" and (kind == "top_solid_infill" or index == 0)
            pattern = patterns["monotonic"] if ordered else patterns["solid"]
            lines = pattern.fill(region, index, z, solid_spacing) if not region.is_empty else []
        for line in lines:
            line = _drop_short_steps(line)
            if len(line) >= 2:
                items.append(_Item(kind, line, False, width, ordered=ordered))
    return items


def _split_narrow(region: MultiPolygon, spacing: float, overlap: float = 0.0) -> tuple[MultiPolygon, list[np.ndarray]]:
    """(the pieces of a solid centreline region at least NARROW_SOLID_BEADS beads across, closed
    concentric loops filling the narrower ones). A narrow piece (a nut trap's floor, a ring around a
    hole) gets loops `spacing` apart until nothing is left, so its beads follow its walls instead of
    crossing it in short stubs. The first loop is `overlap` mm inside the piece's outline: the
    region reaches into the perimeters by the infill overlap (for line ends to anchor), which a
    loop running all along them does not need; there it would only crowd the perimeters."""
    parts = shapely.get_parts(region)
    if len(parts) == 0:
        return region, []
    # a centreline region c wide holds beads over c + one bead: narrow when c < (NARROW_SOLID_BEADS - 1) beads
    narrow = shapely.is_empty(shapely.buffer(parts, -(NARROW_SOLID_BEADS - 1.0) * spacing / 2.0, quad_segs=2))
    if not narrow.any():
        return region, []
    rings: list[np.ndarray] = []
    paths = _geom_paths(MultiPolygon(list(parts[narrow])))
    if overlap > 0:
        paths = _offset_paths(paths, -overlap, pyclipper.JT_ROUND)
    for _ in range(int(NARROW_SOLID_BEADS) + 1):
        if not paths:
            break
        rings.extend(_path_rings(paths))
        paths = _offset_paths(paths, -spacing, pyclipper.JT_ROUND)
    return MultiPolygon(list(parts[~narrow])), rings


def _drop_short_steps(line: np.ndarray, tol: float = MIN_STEP) -> np.ndarray:
    """An open polyline without steps shorter than `tol`; both end points are kept exactly."""
    step = np.diff(line, axis=0)
    longer = np.hypot(step[:, 0], step[:, 1]) > tol
    if longer.all():
        return line
    keep = np.concatenate(([True], longer))
    out = line[keep]
    if not keep[-1]:
        if len(out) == 1:
            return out  # the whole line is shorter than tol
        out = out.copy()
        out[-1] = line[-1]
    return out


def _order_layer(index, height, outlines, support, work: _LayerWork, params, position, previous_seams):
    """Paths of one layer in print order; returns (paths, nozzle position after, seam points)."""
    ext_w, per_w, _, _ = work.widths
    paths: list[Path] = []

    if index == 0:
        skirt, brim = _skirt_brim(outlines[0], support, height, params)
        for kind, rings in (("skirt", skirt), ("brim", brim)):
            for ring in rings:
                pts = _rotate(ring, _nearest_vertex(ring, position))
                paths.append(Path(kind=kind, points=pts, closed=True, width=params.first_layer_width))
                position = pts[0]

    if work.support_lines:
        ordered, position = _order_items([_Item("support", line, False, per_w) for line in work.support_lines],
                                         position, False)
        paths.extend(ordered)

    islands = list(outlines[index].geoms)
    if not islands:
        return paths, position, previous_seams

    seams = None
    if params.seam != "nearest":
        seams, previous_seams = _choose_seams(work.loops, previous_seams, params)
    loops: list[_Item] = []
    depths: list[int] = []
    for depth, rings in enumerate(work.loops):
        kind, width = ("external_perimeter", ext_w) if depth == 0 else ("perimeter", per_w)
        for r, ring in enumerate(rings):
            loops.append(_Item(kind, ring, True, width, None if seams is None else seams[depth][r]))
            depths.append(depth)
    fills = work.fills
    loop_owner, fill_owner = work.owner[: len(loops)], work.owner[len(loops):]

    remaining = sorted(set(work.owner.tolist()))
    while remaining:
        here = Point(position)
        j = remaining.pop(int(np.argmin([islands[k].exterior.distance(here) for k in remaining])))
        mine = [k for k in range(len(loops)) if loop_owner[k] == j]
        for level in sorted({depths[k] for k in mine}, reverse=not params.external_perimeters_first):
            group = [loops[k] for k in mine if depths[k] == level]
            ordered, position = _order_items(group, position, params.seam == "nearest")
            paths.extend(ordered)
        for kind in INFILL_ORDER:
            group = [fills[k] for k in range(len(fills)) if fill_owner[k] == j and fills[k].kind == kind]
            for keep in (False, True):
                part = [it for it in group if it.ordered == keep]
                done, position = (_in_order(part, position) if keep else _order_items(part, position, False))
                paths.extend(done)
    if index > 0:
        paths = overhang_perimeters(paths, outlines[index - 1])
    return paths, position, previous_seams


def overhang_perimeters(paths: list[Path], lower: MultiPolygon) -> list[Path]:
    """`paths` with the parts of their perimeter loops that hang over air split off as open
    "overhang_perimeter" paths (in place, so the print order and the seams stay).

    A segment overhangs when its middle is outside `lower` (the previous layer's outline), i.e. more
    than half its bead is over air; its degree is the fraction of the bead over air,
    clip((d + w/2) / w, 0, 1) for its middle d mm outside, rounded up to quarters (so a loop splits
    into a few paths). Loops that do not overhang are returned as they were."""
    loops = [k for k, p in enumerate(paths) if p.closed and p.kind in ("perimeter", "external_perimeter")]
    if not loops or lower.is_empty:
        return paths
    starts = np.cumsum([0] + [len(paths[k].points) for k in loops])
    every = np.concatenate([paths[k].points for k in loops])
    following = np.concatenate([np.roll(paths[k].points, -1, axis=0) for k in loops])
    middle = 0.5 * (every + following)
    shapely.prepare(lower)
    outside = ~shapely.contains_xy(lower, middle[:, 0], middle[:, 1])
    if not outside.any():
        return paths
    widths = np.repeat([paths[k].width for k in loops], np.diff(starts))
    degree = np.zeros(len(every))
    far = np.flatnonzero(outside)
    d = shapely.distance(shapely.points(middle[far]), lower)
    degree[far] = np.ceil(4.0 * np.clip((d + widths[far] / 2.0) / widths[far], 0.0, 1.0)) / 4.0
    out = list(paths)
    for n, k in enumerate(loops):
        level = degree[starts[n]: starts[n + 1]]
        if not (level > 0.5).any():
            continue
        out[k] = _split_loop(paths[k], np.where(level > 0.5, level, 0.0))
    return [p for group in out for p in (group if isinstance(group, list) else [group])]


def _split_loop(loop: Path, level: np.ndarray) -> list[Path]:
    """The closed `loop` as open paths, one per run of segments (segment j from point j to j + 1,
    the last one closing) of equal `level` (K,): 0 keeps the loop's kind, > 0 is an overhang of that degree."""
    pts = loop.points
    closed = np.vstack([pts, pts[:1]])
    change = np.flatnonzero(np.diff(level)) + 1
    bounds = np.r_[0, change, len(level)]
    out = []
    for a, b in zip(bounds[:-1], bounds[1:]):
        over = float(level[a])
        out.append(Path(kind="overhang_perimeter" if over > 0 else loop.kind, points=closed[a: b + 1], closed=False,
                        width=loop.width, overhang=over))
    return out
