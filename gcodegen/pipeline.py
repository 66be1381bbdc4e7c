"""From an analysed part to a G-code file: place on the bed, slice on the layer table, plan paths,
render, estimate the build time, write atomically.

`holeopt` gives the oriented mesh and the layer table; this module knows nothing else of holes.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np

from gcodegen.combine import REST_SLICE_TOL, SAME_SLICE_TOL, combine_layers, hole_zones, plan_groups
from gcodegen.estimate import estimate_gcode
from gcodegen.gcode.limits import limits_from_profile
from gcodegen.parallel import resolve_jobs
from gcodegen.profile import Profile
from gcodegen.regions import RegionParams, iter_layers
from gcodegen.slicing import slice_mesh
from gcodegen.supports import SupportPlan, add_interface_paths, support_regions
from gcodegen.thumbnails import parse_sizes, thumbnail_pngs
from gcodegen.writer import assemble, render_body
from holeopt.errors import UserError
from holeopt.fileio import atomic_write_text
from holeopt.layers import LayerTable
from holeopt.mesh import Mesh
from holeopt.progress import Progress


@dataclass(frozen=True, eq=False)
class GcodeResult:
    """What a slicing run produced.

    offset: (3,) translation from the oriented part frame (resting on z = 0) to machine coordinates.
    """

    path: str
    text: str
    layers: int
    estimated_time_s: float
    filament_mm: float
    filament_cm3: float
    filament_g: float
    bed: tuple[float, float, float]
    offset: tuple[float, float, float]
    per_type_s: dict
    support: SupportPlan | None = None
    combined_layers: int = 0  # layers whose paths away from the holes stand for the thin layers below (gcodegen.combine)

    @property
    def support_volume_mm3(self) -> float:
        """Σ support (and interface) area · layer height, mm³ (0 without supports)."""
        return 0.0 if self.support is None else float(self.support.volume_mm3)

    def summary(self) -> dict:
        """The `gcode` block of `--summary` JSON."""
        return {
            "path": self.path,
            "layers": self.layers,
            "estimated_time_s": round(self.estimated_time_s, 3),
            "filament_mm": round(self.filament_mm, 3),
            "filament_cm3": round(self.filament_cm3, 4),
            "filament_g": round(self.filament_g, 3),
            "bed": list(self.bed),
            "offset": [round(v, 6) for v in self.offset],
            "time_per_type_s": {k: round(v, 3) for k, v in sorted(self.per_type_s.items())},
            "combined_layers": self.combined_layers,
            "support": (self.support.summary() if self.support is not None
                        else {"mode": "none", "volume_mm3": 0.0, "interface_volume_mm3": 0.0,
                              "overhang_area_mm2": 0.0, "layers": 0}),
        }


def region_params(profile: Profile) -> RegionParams:
    """The region planner's settings from the profile's [print] and [printer] sections."""
    pr = profile.print
    return RegionParams(
        nozzle_diameter=float(profile.printer.nozzle_diameter),
        extrusion_width=float(pr.extrusion_width),
        external_perimeter_width=float(pr.extrusion_width),
        solid_infill_width=float(pr.extrusion_width),
        first_layer_width=float(pr.first_layer_width),
        perimeters=int(pr.perimeters),
        external_perimeters_first=bool(pr.external_perimeters_first),
        seam=str(pr.seam),
        top_thickness=float(pr.top_thickness),
        bottom_thickness=float(pr.bottom_thickness),
        infill_density=float(pr.infill_density) / 100.0,
        infill_pattern=str(pr.infill_pattern),
        skirt_loops=int(pr.skirt_loops),
        skirt_distance=float(pr.skirt_distance),
        brim_width=float(pr.brim_width),
        support_spacing=support_spacing(float(pr.extrusion_width), float(pr.support_density)),
        support_xy_distance=float(pr.support_xy_gap),
        gap_fill=bool(pr.gap_fill),
        thin_walls=bool(pr.thin_walls),
        gap_fill_min_width=float(pr.gap_fill_min_width),
        bridge_flow_ratio=float(pr.bridge_flow_ratio),
        top_bottom_pattern=str(pr.top_bottom_pattern),
        narrow_solid_fill=str(pr.narrow_solid_fill),
    )


def support_spacing(width: float, density_percent: float) -> float:
    """Support line spacing, mm: bead width / density (20 % of 0.45 mm beads → 2.25 mm)."""
    if not density_percent > 0:
        raise UserError(f"print.support_density = {density_percent}: give a percentage > 0 (20 is usual)")
    return width / (density_percent / 100.0)


def plan_supports(outlines: list, table: LayerTable, profile: Profile) -> SupportPlan:
    """Support areas of the sliced layers from the profile's print.support* keys (see gcodegen.supports)."""
    pr = profile.print
    return support_regions(
        outlines, table.tops, table.heights,
        mode=str(pr.support),
        angle_deg=float(pr.support_angle),
        xy_gap=float(pr.support_xy_gap),
        z_gap=float(pr.support_z_gap),
        min_area=float(pr.support_min_area),
        interface_layers=int(pr.support_interface_layers),
    )


def check_part_fits(mesh: Mesh, profile: Profile, orientation: tuple[float, float] | None = None) -> None:
    """UserError, before any analysis, for a part that cannot print on the profile's printer whatever
    its orientation: larger than the build volume's diagonal, or smaller than the nozzle. With a given
    orientation (θx, θy in degrees, as --orient) the oriented part must fit the bed as `bed_placement` checks.

    The part's diameter is at least its largest bounding-box side and its bounding-box diagonal / √3;
    a part that fits in some orientation is at most the build volume's diagonal across.
    """
    lo, hi = mesh.bbox
    size = hi - lo
    p = profile.printer
    bed = np.asarray(p.bed_size, dtype=float)
    height = float(p.max_height)
    across = max(float(size.max()), float(np.linalg.norm(size)) / math.sqrt(3.0))
    room = float(np.sqrt(bed[0] ** 2 + bed[1] ** 2 + height ** 2))
    dims = f"{size[0]:.4g} × {size[1]:.4g} × {size[2]:.4g} mm"
    if across > room:
        raise UserError(
            f"the part is {dims} and cannot fit the bed of {p.name} ({bed[0]:g} × {bed[1]:g} mm, {height:g} mm high) "
            "in any orientation; is the STL in other units than millimetres (inches, micrometres)? scale it to mm, "
            "or choose a bigger printer (--profile)"
        )
    if float(size.max()) < float(p.nozzle_diameter):
        raise UserError(
            f"the part is {dims}: smaller than the {p.nozzle_diameter:g} mm nozzle, nothing of it can print; is the STL "
            "in metres or inches? scale it to mm"
        )
    if orientation is not None:
        from holeopt.orientation import rotation_matrix

        bed_placement(mesh.transformed(rotation_matrix(*orientation)), profile)


def bed_placement(oriented: Mesh, profile: Profile) -> np.ndarray:
    """(2,) XY offset that centres the oriented part on the bed; UserError if it does not fit."""
    lo, hi = oriented.bbox
    size = hi - lo
    bed = np.asarray(profile.printer.bed_size, dtype=float)
    origin = np.asarray(profile.printer.origin, dtype=float)
    height = float(profile.printer.max_height)
    if size[0] > bed[0] or size[1] > bed[1] or size[2] > height:
        raise UserError(
            f"the oriented part is {size[0]:.1f} × {size[1]:.1f} × {size[2]:.1f} mm but the bed of "
            f"{profile.printer.name} is {bed[0]:.0f} × {bed[1]:.0f} × {height:.0f} mm; "
            "scale the part, pick another orientation (--orient) or another --profile"
        )
    return origin + bed / 2.0 - (lo[:2] + hi[:2]) / 2.0


def combine_plan(outlines: list, table: LayerTable, profile: Profile):
    """Where the paths outside the holes' zones may print once for k thin layers (gcodegen.combine), from
    the slices, the table (its report's hole walls: none for a uniform table) and print.combine_every_layers."""
    report = table.report
    setting = int(profile.print.combine_every_layers)
    band = int(profile.print.perimeters) * float(profile.print.extrusion_width)
    if report is None or setting == 1:
        zones = []
    else:
        zones = hole_zones(report.hole_points, report.hole_ranges, band=band)
    tol = SAME_SLICE_TOL
    if report is not None and np.isfinite(report.cusp):
        # away from the holes the cusp rule binds only with rest="cusp"; with "max" that part is printed at
        # d_max elsewhere, and a group's slices may differ there as much as the default threshold allows
        tol = float(report.cusp) if report.rest == "cusp" else max(float(report.cusp), REST_SLICE_TOL)
    return plan_groups(outlines, table.tops, table.heights, zones, float(profile.printer.max_layer_height), setting, tol,
                       grow=band + float(profile.print.extrusion_width))


def without_empty_top(layers: Iterable) -> Iterator:
    """The layers, less the empty ones (no paths) at the top of the print.

    The last layers' mid-height slices of a part whose top is an edge or a point (a faceted cylinder
    lying down, a ridge) are slivers too thin for a bead: printing them would be layer changes and a
    z move with nothing extruded. Empty layers below a printed one are kept (the z sequence stays whole).
    PrusaSlicer does the same (PrintObject::slice_volumes: "removing top empty layers").
    """
    held = []
    for layer in layers:
        if layer.paths:
            yield from held
            held.clear()
            yield layer
        else:
            held.append(layer)


def _counting_tall(layers: Iterable, tall: list) -> Iterator:
    """`layers`, appending to `tall` the index of each that prints a bead taller than itself."""
    for layer in layers:
        if any(p.height is not None for p in layer.paths):
            tall.append(layer.index)
        yield layer


def _advancing(items: Iterable, bar: Progress) -> Iterator:
    """`items`, advancing `bar` by one after each."""
    for item in items:
        yield item
        bar.advance()


def make_gcode(
    oriented: Mesh,
    table: LayerTable,
    profile: Profile,
    out_path: str | None,
    comment_style: str = "prusaslicer",
    header_extra: dict | None = None,
    progress: bool | None = None,
    jobs: int | None = None,
    object_name: str = "part",
) -> GcodeResult:
    """Slice `oriented` (resting on z = 0) on `table` and write G-code to `out_path` (None: keep in memory).

    `jobs`: worker processes for slicing and planning the layers (None: gcodegen.parallel.default_jobs()); the
    G-code does not depend on it. Layers are rendered as the planner hands them out. `object_name`
    names the part in the object labels (cancel object); printer.thumbnails are rendered from `oriented`.
    """
    offset_xy = bed_placement(oriented, profile)
    mids = table.tops - table.heights / 2.0
    with Progress("slicing", len(mids) + 2, enabled=progress) as bar:  # slicing, each layer, estimate
        jobs = resolve_jobs(jobs)
        outlines = slice_mesh(oriented, mids, jobs=jobs)
        bar.advance()
        params = region_params(profile)
        support = plan_supports(outlines, table, profile)
        regions = support.regions if support.mode != "none" else None
        layers = iter_layers(outlines, table.tops, table.heights, params, regions, jobs)
        if support.mode != "none" and any(f is not None for f in support.interface):
            width = params.extrusion_width
            layers = add_interface_paths(layers, support.interface, width,
                                         support_spacing(width, float(profile.print.support_interface_density)),
                                         angle=params.support_angle + 90.0)
        tall = []
        layers = _counting_tall(combine_layers(layers, combine_plan(outlines, table, profile)), tall)
        body = render_body(without_empty_top(_advancing(layers, bar)), profile, offset_xy, comment_style, object_name=object_name)
        limits, flavor = limits_from_profile(profile)
        estimate = estimate_gcode(body.items, limits, flavor=flavor)
        sizes = parse_sizes(str(profile.printer.thumbnails))
        thumbs = thumbnail_pngs(oriented.vertices, oriented.faces[oriented.valid], sizes) if sizes else []
        text = assemble(body, estimate.total_s, header_extra, estimate.per_layer, thumbs)
        if out_path is not None:
            atomic_write_text(out_path, text)
        bar.advance()
    bed = (float(profile.printer.bed_size[0]), float(profile.printer.bed_size[1]), float(profile.printer.max_height))
    return GcodeResult(
        path=str(out_path) if out_path else "",
        text=text,
        layers=body.layer_count,
        estimated_time_s=float(estimate.total_s),
        filament_mm=float(body.filament_mm),
        filament_cm3=float(body.filament_cm3),
        filament_g=float(body.filament_g),
        bed=bed,
        offset=(float(offset_xy[0]), float(offset_xy[1]), 0.0),
        per_type_s=dict(estimate.per_type),
        support=support if support.mode != "none" else None,
        combined_layers=len(tall),
    )
