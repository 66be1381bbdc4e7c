"""The holeopt pipeline: mesh → holes → weights → orientation → hole-aware layer table, and its report.

Each stage is a plain function call on plain data (see ../shared/design.md); this module composes
them and turns the result into the JSON and the readable report of `stl2gcode analyze`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from holeopt import layers as layer_table
from holeopt.features import FeatureLines, extract_feature_lines
from holeopt.holes import Hole, HoleSearch, find_holes
from holeopt.mesh import Mesh
from holeopt.errors import UserError
from holeopt.orientation import CERTIFY_RTOL, Alternative, Orientation, facet_coefficients, optimize_orientation, per_group_ve
from holeopt.placement import PlacementChoice, PlacementParams, choose_placement, resting_placements
from holeopt.requirements import HoleWeights, assign_weights, load_requirements


@dataclass(frozen=True)
class AnalyzeOptions:
    """Options of `stl2gcode analyze` (units mm unless noted).

    search: "exact" | "ga"; objective: "flat-aware" | "seed"; sigma1: weight of the holes in eq. 22;
    layer_thickness: d of the WVE objective; d_min / d_max / cusp: layer limits and cusp threshold δmax;
    first_layer: first layer height (None: d_max clamped to the limits' default, see holeopt.layers);
    rest: "max" (the paper: the rest of the part at d_max) or "cusp"; seed: GA seed.
    vertical_holes: "fine" — holes within 45° of vertical are printed at d_min over their z-range (their wall's
    position depends on the layer height, which the cusp rule does not see; holeopt.layers.fine_hole_indices),
    or "cusp" — the paper's cusp rule alone.
    orientation: None to choose one, or (θx, θy) in degrees to keep a given one.
    policy: how one is chosen — "printable" (a resting face the holes gain from clearly, else as
    shipped: holeopt.placement) or "holes-only" (the paper's WVE optimum over every direction).
    placement: when a printable placement leaves the as-shipped one (holeopt.placement).
    """

    requirements: str | None = None
    search: str = "exact"
    objective: str = "flat-aware"
    sigma1: float = 0.8
    layer_thickness: float = 0.1
    d_min: float = 0.1
    d_max: float = 0.3
    cusp: float = 0.1
    first_layer: float | None = None
    rest: str = "max"
    vertical_holes: str = "fine"
    seed: int = 0
    orientation: tuple[float, float] | None = None
    policy: str = "printable"
    placement: PlacementParams = PlacementParams()


@dataclass(frozen=True, eq=False)
class Analysis:
    """Everything `analyze` found, for the report and for the slicer.

    oriented: the mesh rotated to the chosen orientation, resting on z = 0.
    cusp_all: (L,) max cusp per layer over all facets; cusp_holes: (H, L) per hole.
    optimum: the paper's WVE optimum over every direction (the search's result, with its
    certificate); orientation is the one chosen, which is the optimum under policy "holes-only".
    placement: the printable placements and the choice between them (policy "printable"), or None.
    hole_search: what hole detection found, the circular walls it did not count as holes included.
    """

    mesh: Mesh
    features: FeatureLines
    holes: list[Hole]
    weights: HoleWeights
    orientation: Orientation
    oriented: Mesh
    table: layer_table.LayerTable
    misaligned: tuple
    cusp_all: np.ndarray
    cusp_holes: np.ndarray
    hole_ve: list[float]
    hole_ve_original: list[float]
    options: AnalyzeOptions
    optimum: Orientation | None = None
    placement: PlacementChoice | None = None
    hole_search: HoleSearch | None = None


def analyze(mesh: Mesh, options: AnalyzeOptions = AnalyzeOptions(), check_oriented=None) -> Analysis:
    """Run the whole holeopt method on `mesh`. `check_oriented(oriented_mesh)`, when given, is called
    once the orientation is chosen and before the layers are planned (a slicer checks the bed there)."""
    if options.policy not in POLICIES:
        raise UserError(f"unknown orientation policy {options.policy!r}; use one of {', '.join(POLICIES)}")
    features = extract_feature_lines(mesh)
    search = find_holes(mesh)
    holes = search.holes
    requirements = load_requirements(options.requirements) if options.requirements else None
    weights = assign_weights(holes, requirements)
    holes = [replace(h, name=weights.names.get(h.id)) for h in holes]
    groups, omegas = weights.facet_groups(holes)
    coefficients = facet_coefficients(len(mesh.faces), groups, omegas, options.sigma1)
    optimum = optimize_orientation(
        mesh.normals,
        mesh.areas,
        coefficients,
        layer_thickness=options.layer_thickness,
        search=options.search,
        objective=options.objective,
        seed=options.seed,
        sigma1=options.sigma1,
        fixed=options.orientation,
    )
    orientation, placement = optimum, None
    if options.orientation is None and options.policy == "printable":
        candidates = resting_placements(mesh, coefficients, options.layer_thickness, options.objective, options.placement)
        placement = choose_placement(candidates, has_holes=bool(groups), params=options.placement)
        orientation = placed_orientation(optimum, placement)
    return Analysis(mesh, features, holes, weights, orientation, *_oriented_stage(mesh, holes, orientation, options, check_oriented),
                    options, optimum, placement, search)


POLICIES = ("printable", "holes-only")


def placed_orientation(optimum: Orientation, placement: PlacementChoice) -> Orientation:
    """The Orientation of the chosen placement. Its error bound is how far its WVE may lie above the
    global minimum that the optimum's search proved (inf when the search proved none), and it is
    certified only when that bound is within the search's certificate tolerance: then the
    placement is itself a global optimum of the hole error."""
    c = placement.chosen
    lower = optimum.wve - optimum.error_bound
    bound = max(0.0, c.wve - lower) if np.isfinite(lower) else math.inf
    closed = optimum.certified and bound <= CERTIFY_RTOL * max(c.wve, optimum.wve) + 1e-12
    alternatives = tuple(Alternative(p.theta_x, p.theta_y, p.build_direction, p.wve) for p in placement.equals)
    return replace(optimum, theta_x=c.theta_x, theta_y=c.theta_y, rotation=c.rotation, build_direction=c.build_direction,
                   wve=c.wve, alternatives=alternatives or (Alternative(c.theta_x, c.theta_y, c.build_direction, c.wve),),
                   certified=bool(closed), error_bound=float(bound))


def _oriented_stage(mesh: Mesh, holes: list[Hole], orientation: Orientation, options: AnalyzeOptions,
                    check_oriented=None) -> tuple:
    """(oriented, table, misaligned, cusp_all, cusp_holes, hole_ve, hole_ve_original) of `mesh` turned
    by `orientation.rotation`: the steps of `analyze` after the orientation search."""
    if options.vertical_holes not in ("fine", "cusp"):
        raise UserError(f"vertical_holes {options.vertical_holes!r}: choose 'fine' (near-vertical holes at d_min) or 'cusp'")
    oriented = mesh.transformed(orientation.rotation)
    if check_oriented is not None:
        check_oriented(oriented)
    flat = layer_table.flat_face_heights(oriented) if options.objective == "flat-aware" else None
    table, misaligned = layer_table.hole_aware_layers(
        oriented,
        [h.facets for h in holes],
        d_min=options.d_min,
        d_max=options.d_max,
        cusp=options.cusp,
        first_layer_height=options.first_layer,
        flat_heights=flat,
        rest=options.rest,
        fine_holes=(layer_table.fine_hole_indices([h.axis for h in holes], orientation.rotation)
                    if options.vertical_holes == "fine" and holes else ()),
    )
    cusp_all, cusp_holes = layer_table.cusp_heights(oriented, table, [h.facets for h in holes])
    groups = [h.facets for h in holes]
    hole_ve = per_group_ve(mesh.normals, mesh.areas, groups, orientation.build_direction, options.layer_thickness, options.objective)
    hole_ve_original = per_group_ve(mesh.normals, mesh.areas, groups, np.array([0.0, 0.0, 1.0]), options.layer_thickness, options.objective)
    return oriented, table, tuple(misaligned), cusp_all, cusp_holes, list(hole_ve), list(hole_ve_original)


def reoriented(analysis: Analysis, theta_x: float, theta_y: float, rotation: np.ndarray, wve: float) -> Analysis:
    """`analysis` with another orientation of the same part (e.g. an alternative optimum or its
    antipode): the oriented mesh, layer table, cusps and per-hole VE recomputed as `analyze` does;
    holes, weights and the search record (alternatives, certificate) kept."""
    rotation = np.asarray(rotation, dtype=np.float64)
    orientation = replace(
        analysis.orientation, theta_x=float(theta_x), theta_y=float(theta_y), rotation=rotation,
        build_direction=rotation.T @ np.array([0.0, 0.0, 1.0]), wve=float(wve),
    )
    stage = _oriented_stage(analysis.mesh, analysis.holes, orientation, analysis.options)
    return replace(analysis, orientation=orientation, oriented=stage[0], table=stage[1], misaligned=stage[2],
                   cusp_all=stage[3], cusp_holes=stage[4], hole_ve=stage[5], hole_ve_original=stage[6])


def _r(value, digits: int = 6):
    """Round floats (and nested lists of them) for stable JSON."""
    if isinstance(value, (list, tuple, np.ndarray)):
        return [_r(v, digits) for v in value]
    if value is None or not np.isfinite(value):
        return None  # strict JSON has no Infinity / NaN (e.g. the GA's unknown error bound)
    return round(float(value), digits) + 0.0  # + 0.0 turns -0.0 into 0.0


def to_json(analysis: Analysis) -> dict:
    """The JSON document of `stl2gcode analyze --json` (keys documented in the README)."""
    mesh, o, opts = analysis.mesh, analysis.orientation, analysis.options
    lo, hi = mesh.bbox
    height = float(analysis.table.tops[-1]) if analysis.table.count else 0.0
    uniform_count = int(np.ceil(round(height / opts.d_min, 6)))
    return {
        "input": {
            "path": mesh.source,
            "facets": int(len(mesh.faces)),
            "bbox_min": _r(lo),
            "bbox_max": _r(hi),
            "warnings": list(mesh.warnings),
        },
        "features": {
            "theta_t1": _r(analysis.features.theta_t1, 4),
            "theta_t2": _r(analysis.features.theta_t2, 4),
            "explicit_edges": int(analysis.features.explicit.sum()),
            "implicit_edges": int(analysis.features.implicit.sum()),
            "loops": len(analysis.features.loops),
        },
        "holes": [
            {
                "id": h.id,
                "name": h.name,
                "axis": _r(h.axis),
                "diameter": _r(h.diameter, 4),
                "depth": _r(h.depth, 4),
                "center": _r(h.center, 4),
                "facets": [int(f) for f in h.facets],
                "coverage_deg": _r(h.coverage_deg, 1),
                "steps": [_step_doc(analysis.weights, h, k, step) for k, step in enumerate(h.steps, start=1)],
                "weight": _r(analysis.weights.omega.get(h.id, 0.0) if h.id not in analysis.weights.rest_ids else 0.0),
                "counted_as_rest": h.id in analysis.weights.rest_ids,
                "ve": _r(ve),
                "ve_original": _r(ve0),
            }
            for h, ve, ve0 in zip(analysis.holes, analysis.hole_ve, analysis.hole_ve_original)
        ],
        "not_holes": [
            {"axis": _r(w.axis), "diameter": _r(w.diameter, 4), "depth": _r(w.depth, 4), "center": _r(w.center, 4),
             "coverage_deg": _r(w.coverage_deg, 1)}
            for w in (analysis.hole_search.unclassified if analysis.hole_search else [])
        ],
        "weights": {"method": analysis.weights.method, "consistency_ratio": _r(analysis.weights.consistency_ratio)},
        "orientation": {
            "search": o.search,
            "objective": o.objective,
            "theta_x": _r(o.theta_x, 4),
            "theta_y": _r(o.theta_y, 4),
            "rotation": _r(o.rotation),
            "z_min": _r(float((mesh.vertices @ o.rotation.T)[:, 2].min())),
            "build_direction": _r(o.build_direction),
            "wve": _r(o.wve),
            "wve_original": _r(o.wve_original),
            "layer_thickness": o.layer_thickness,
            "sigma1": o.sigma1,
            "certified": bool(o.certified),
            "error_bound": _r(o.error_bound),
            "alternatives": [
                {"theta_x": _r(a.theta_x, 4), "theta_y": _r(a.theta_y, 4), "build_direction": _r(a.build_direction), "wve": _r(a.wve)}
                for a in o.alternatives
            ],
            **_choice_doc(analysis),
        },
        "layers": {
            "table": [[_r(t), _r(h)] for t, h in zip(analysis.table.tops, analysis.table.heights)],
            "uniform_count": uniform_count,
            "adaptive_count": int(analysis.table.count),
            "d_min": opts.d_min,
            "d_max": opts.d_max,
            "cusp": opts.cusp,
            "max_cusp_holes": _r([float(np.nanmax(row)) if np.isfinite(row).any() else 0.0 for row in analysis.cusp_holes]),
            "misaligned_flat_faces": [_r(list(m)) for m in analysis.misaligned],
        },
    }


def _choice_doc(analysis: Analysis) -> dict:
    """The orientation block's policy, reason, the optimum over every direction and the placements."""
    opts, best = analysis.options, analysis.optimum
    if opts.orientation is not None:
        return {"policy": "fixed", "reason": "orientation given on the command line", "optimum": None, "placement": None}
    optimum = None if best is None else {
        "theta_x": _r(best.theta_x, 4), "theta_y": _r(best.theta_y, 4), "build_direction": _r(best.build_direction),
        "wve": _r(best.wve), "certified": bool(best.certified), "error_bound": _r(best.error_bound),
    }
    choice = analysis.placement
    if choice is None:
        return {"policy": opts.policy, "reason": "the hole error's optimum over every direction (--orient holes-only)",
                "optimum": optimum, "placement": None}
    return {
        "policy": opts.policy,
        "reason": choice.reason,
        "optimum": optimum,
        "placement": {
            "reference": choice.reference.label,
            "candidates": [
                {"label": c.label, "theta_x": _r(c.theta_x, 4), "theta_y": _r(c.theta_y, 4), "build_direction": _r(c.build_direction),
                 "wve": _r(c.wve), "height": _r(c.height, 3), "bed_contact_mm2": _r(c.contact_mm2, 2),
                 "overhang_mm2": _r(c.overhang_mm2, 2), "stable": c.stable, "refused": why, "chosen": c is choice.chosen}
                for c, why in zip(choice.candidates, choice.blocked)
            ],
        },
    }


def _step_doc(weights, hole: Hole, k: int, step) -> dict:
    """JSON of step k (1-based) of `hole`: its wall, and its own name and weight where the
    requirements file names it apart (else null: it weighs as the hole)."""
    return {
        "diameter": _r(step.diameter, 4),
        "depth": _r(step.depth, 4),
        "center": _r(step.center, 4),
        "coverage_deg": _r(step.coverage_deg, 1),
        "half_angle_deg": _r(step.half_angle_deg, 2),
        "facets": [int(f) for f in step.facets],
        "name": weights.wall_names.get(hole.id, {}).get(k),
        "weight": _r(weights.wall_omega[hole.id][k]) if k in weights.wall_omega.get(hole.id, {}) else None,
    }


def format_report(analysis: Analysis) -> str:
    """The readable report printed by `stl2gcode analyze`."""
    doc = to_json(analysis)
    lines = [f"{doc['input']['path']}: {doc['input']['facets']} facets, "
             f"bbox {_fmt3(doc['input']['bbox_min'])} .. {_fmt3(doc['input']['bbox_max'])} mm"]
    for warning in doc["input"]["warnings"]:
        lines.append(f"  warning: {warning}")
    lines.append(f"\nHoles: {len(analysis.holes)} (weights: {doc['weights']['method']}"
                 + (f", CR {doc['weights']['consistency_ratio']:.4f}" if doc["weights"]["consistency_ratio"] is not None else "")
                 + ")")
    note = analysis.hole_search.unclassified_summary() if analysis.hole_search else None
    if note:
        lines.append(f"  {note}")
    if analysis.holes:
        lines.append(f"  {'id':>4} {'name':<12} {'axis':<26} {'Ø mm':>7} {'depth':>7} {'facets':>6} {'weight':>7} {'VE mm³':>9}")
        for h in doc["holes"]:
            weight = "rest" if h["counted_as_rest"] else f"{h['weight']:.4f}"
            lines.append(
                f"  {'CH' + str(h['id']):>4} {(h['name'] or '-'):<12} {_fmt3(h['axis'], 4):<26} {h['diameter']:>7.3f} "
                f"{h['depth']:>7.3f} {len(h['facets']):>6} {weight:>7} {h['ve']:>9.4f}"
            )
    o = doc["orientation"]
    lines.append(f"\nOrientation ({o['search']}, {o['objective']}): θx = {o['theta_x']:.2f}°, θy = {o['theta_y']:.2f}°, "
                 f"build direction {_fmt3(o['build_direction'], 4)}" + ("" if o["certified"] else f" (not certified; bound {o['error_bound']:.3g} mm³)" if o["error_bound"] is not None else " (not certified)"))
    lines.append(f"  WVE {o['wve']:.4f} mm³ (original orientation {o['wve_original']:.4f} mm³)")
    lines.append(f"  {o['reason']}")
    if o["placement"] is not None:
        best = o["optimum"]
        lines.append(f"  the hole error's optimum over every direction: {best['wve']:.4f} mm³ at build direction "
                     f"{_fmt3(best['build_direction'], 3)} (--orient holes-only)")
        lines.extend(_placement_table(o["placement"]["candidates"]))
    else:
        for a in o["alternatives"][1:]:  # the first is the optimum itself
            lines.append(f"  alternative: θx = {a['theta_x']:.2f}°, θy = {a['theta_y']:.2f}°, WVE {a['wve']:.4f}")
    lay = doc["layers"]
    lines.append(f"\nLayers: {lay['adaptive_count']} hole-adaptive ({lay['d_min']}–{lay['d_max']} mm, cusp {lay['cusp']} mm) "
                 f"vs {lay['uniform_count']} uniform at {lay['d_min']} mm")
    note = misaligned_summary(analysis.misaligned, analysis.options.d_min)
    if note:
        lines.append(f"  {note}")
    return "\n".join(lines)


#: flat faces closer than this to a layer top are not worth a line (the JSON lists them all), mm
MISALIGNED_REPORT_MM = 0.01


def misaligned_summary(misaligned, d_min: float) -> str | None:
    """One line on the flat faces no layer top falls on ((z_wanted, z_got, area) each), with what to
    do about it, or None when every flat face is met."""
    misaligned = [m for m in misaligned if abs(m[1] - m[0]) > MISALIGNED_REPORT_MM]
    if not misaligned:
        return None
    heights = sorted({round(m[0], 2) for m in misaligned})
    where = ", ".join(f"{v:.2f}" for v in heights[:4]) + (", …" if len(heights) > 4 else "")
    off = max(abs(m[1] - m[0]) for m in misaligned)
    area = sum(m[2] for m in misaligned)
    faces = "flat face" if len(misaligned) == 1 else "flat faces"
    return (f"{len(misaligned)} {faces} ({area:.1f} mm² at z = {where} mm) fall inside a layer, up to {off:.3f} mm from its top: "
            f"a hole's end or the first layer needs a boundary closer than the minimum layer height ({d_min:g} mm); "
            f"a lower --min-layer lets a layer end on them")


#: the readable report lists at most this many placements (the chosen, then the stable ones by hole error)
REPORT_PLACEMENTS = 8


def _placement_table(candidates: list[dict]) -> list[str]:
    """Readable lines of the placements: the chosen first, then the ones that rest by themselves."""
    shown = sorted((c for c in candidates if c["stable"] or c["chosen"]), key=lambda c: (not c["chosen"], c["wve"]))
    lines = [f"  {'placement':<44} {'WVE mm³':>9} {'height':>7} {'on bed':>8} {'overhang':>9}  refused because"]
    for c in shown[:REPORT_PLACEMENTS]:
        mark = "*" if c["chosen"] else " "
        lines.append(f" {mark}{c['label'][:44]:<44} {c['wve']:>9.4f} {c['height']:>7.1f} {c['bed_contact_mm2']:>8.0f} "
                     f"{c['overhang_mm2']:>9.0f}  {c['refused'] or ''}")
    if len(shown) > REPORT_PLACEMENTS:
        lines.append(f"  … {len(shown) - REPORT_PLACEMENTS} more (analyze --json lists them all)")
    return lines


def _fmt3(values, digits: int = 2) -> str:
    return "(" + ", ".join(f"{v:.{digits}f}" for v in values) + ")"
