"""`stl2gcode report PART.stl [-o DIR] [slicing options]`: a self-contained HTML report of the method.

One analysis, three slicing runs from it (the paper's comparison, section 5):

    original / uniform         the part as in the STL, uniform layers
    optimal / uniform          the optimal orientation, uniform layers
    optimal / hole-adaptive    the optimal orientation, the hole-aware layer table

each rebuilt by the digital twin (twin.parse_gcode → twin.reconstruct) and its holes measured
(twin.measure_holes). DIR receives report.html (figures embedded as data: URIs, so the file alone opens
offline), the figures as PNG files, report.json (the tables' numbers) and, with --keep-gcode, the three
G-code files.

API: build_report(stl_path, out_dir, profile, options, ...) → the report.json document;
add_arguments(parser) / run_report(args) for the CLI.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass

import numpy as np

from holeopt.errors import UserError

__all__ = ["Case", "Section", "add_arguments", "build_report", "run_report"]

FIGURES = (
    ("fig08_holes.png", "Detected holes", "The part as in the STL and at the chosen orientation; each detected "
     "hole's facets coloured and labelled (cf. the paper's fig. 8)."),
    ("fig09_wve.png", "WVE landscape", "Weighted volumetric error (eq. 22, the analysis' objective and weights) over the "
     "rotation angles; ★ optimum, ○ alternatives within tolerance, □ the original orientation (cf. fig. 9)."),
    ("fig10_layers.png", "Layer heights", "Layer height against z for the three slicing runs; shaded bands: the holes' "
     "z-ranges at the chosen orientation (cf. fig. 10)."),
    ("fig11_cusp.png", "Cusp heights", "Largest cusp height per layer: (a) over all facets for the three runs, (b) per "
     "hole for the hole-adaptive run, with the threshold (cf. fig. 11)."),
    ("fig14_virtual_print.png", "Virtual print", "The G-code of each run rebuilt by the digital twin (bead by bead) and cut "
     "by a vertical plane through the most important hole; alternate layers shaded, the design in black (cf. fig. 14)."),
)


@dataclass(frozen=True, eq=False)
class Section:
    """The printed solid cut by `plane`: rects (K, 4) [h0, h1, z0, z1], design segments (S, 2, 2),
    zoom box (h0, h1, z0, z1) around the most important hole (None without holes), its |dev| and VE."""

    plane: object
    rects: np.ndarray
    segments: np.ndarray
    zoom: tuple | None
    dev: float | None
    ve: float | None


@dataclass(eq=False)
class Case:
    """One slicing run of the comparison."""

    key: str
    label: str
    theta: tuple[float, float]
    rotation: np.ndarray
    oriented: object  # Mesh resting on z = 0
    table: object  # LayerTable
    wve: float
    hole_ve: list
    cusp_all: np.ndarray | None = None
    cusp_holes: np.ndarray | None = None
    result: object = None  # GcodeResult
    fidelity: list | None = None  # [HoleFidelity]
    section: Section | None = None


# ------------------------------------------------------------------------------------------------
# CLI


def add_arguments(parser) -> None:
    """The options of `stl2gcode report` (the slicing options, less --layers / -o OUT.gcode)."""
    from plugin.options import add_analysis_options, add_orient_argument, add_profile_arguments, layer_flag

    parser.add_argument("stl", metavar="PART.stl")
    parser.add_argument("-o", "--output", metavar="DIR", default=None,
                        help="folder for report.html, the figures and report.json (default: PART_report beside the STL)")
    add_profile_arguments(parser)
    add_orient_argument(parser)
    layer_flag(parser, "--layer-height", "min_layer_height", "height of the uniform runs' layers, mm",
               words="the minimum layer height: --min-layer, else the printer's printer.min_layer_height")
    parser.add_argument("--comments", choices=("prusaslicer", "cura"), default="prusaslicer",
                        help="feature comments of the kept G-code (see --keep-gcode)")
    parser.add_argument("--keep-gcode", action="store_true", help="also write the three G-code files into DIR")
    add_analysis_options(parser)


def default_output_dir(stl_path: str) -> str:
    stem, _ = os.path.splitext(stl_path)
    return stem + "_report"


def run_report(args) -> int:
    from gcodegen.profile import load_profile
    from plugin.report.html import hms
    from plugin.options import analysis_options_for

    if args.layer_height is not None and not args.layer_height > 0:
        raise UserError(f"--layer-height {args.layer_height}: give a positive height in mm, e.g. 0.1")
    out_dir = args.output or default_output_dir(args.stl)
    profile = load_profile(args.profile, args.material, args.overrides, args.prusaslicer_config)
    options = analysis_options_for(args, profile)
    doc = build_report(args.stl, out_dir, profile, options, args.layer_height, args.comments, args.keep_gcode)
    o = doc["orientation"]
    count = len(doc["holes"])
    print(f"{args.stl}: {count} hole{'' if count == 1 else 's'}; orientation θx = {o['theta_x']:.2f}°, θy = {o['theta_y']:.2f}° "
          f"(WVE {o['wve']:.4f} mm³, original {o['wve_original']:.4f})")
    print(f"  {o['reason']}")
    print(f"  {'run':<26}{'layers':>7}{'time':>10}{'filament':>10}{'mean|dev|':>10}{'VE twin':>10}")
    for c in doc["cases"]:
        fid = c["fidelity"]
        dev = "-" if fid["mean_abs_dev"] is None else f"{fid['mean_abs_dev']:.3f}"
        ve = "-" if fid["ve_twin"] is None else f"{fid['ve_twin']:.3f}"
        print(f"  {c['label']:<26}{c['layers']:>7}{hms(c['estimated_time_s']):>10}{c['filament_mm'] / 1000:>9.2f}m{dev:>10}{ve:>10}")
    for line in format_hole_fidelity(doc.get("hole_fidelity", [])):
        print(line)
    print(f"  wrote {os.path.join(out_dir, 'report.html')}")
    return 0


# ------------------------------------------------------------------------------------------------
# the report


def build_report(stl_path, out_dir, profile, options, layer_height: float | None = None, comment_style: str = "prusaslicer",
                 keep_gcode: bool = False, progress: bool | None = None) -> dict:
    """Analyse `stl_path`, slice the three runs, rebuild them with the twin, write the report into `out_dir`.

    Returns the report.json document.
    """
    from holeopt.analyze import analyze
    from holeopt.fileio import atomic_write_bytes, atomic_write_text
    from holeopt.mesh import load_stl
    from gcodegen.pipeline import bed_placement, check_part_fits
    from gcodegen.tiebreak import choose_by_build_time
    from holeopt.progress import Progress
    from plugin.report import figures
    from plugin.report.html import render_html

    figures._mpl()  # fail early, before minutes of slicing, when matplotlib is missing
    if os.path.exists(out_dir) and not os.path.isdir(out_dir):
        raise UserError(f"-o {out_dir}: exists and is not a folder; give a folder for the report")
    with Progress("report", 13, enabled=progress) as bar:
        mesh = load_stl(stl_path)
        check_part_fits(mesh, profile, options.orientation)
        analysis = analyze(mesh, options, check_oriented=lambda oriented: bed_placement(oriented, profile))
        tie = choose_by_build_time(analysis, profile, comment_style=comment_style, progress=False)
        analysis = tie.analysis  # the orientation `stl2gcode PART.stl` slices
        bar.advance()
        cases = make_cases(analysis, layer_height)
        for case in cases:
            gcode_path = os.path.join(out_dir, f"{case.key}.gcode") if keep_gcode else None
            if gcode_path:
                os.makedirs(out_dir, exist_ok=True)
            slice_case(case, analysis, profile, gcode_path, comment_style)
            bar.advance()
        important = most_important_hole(analysis)
        for case in cases:
            measure_case(case, analysis, important)
            bar.advance()
        pngs = []
        makers = (
            lambda: figures.figure_holes(analysis),
            lambda: figures.figure_wve(analysis),
            lambda: figures.figure_layers(analysis, cases),
            lambda: figures.figure_cusp(analysis, cases),
            lambda: figures.figure_virtual_print(cases, figures.hole_label(analysis.holes[important]) if important is not None else None),
        )
        for make in makers:
            pngs.append(make())
            bar.advance()
        doc = report_document(analysis, cases, important, stl_path, float(layer_height or options.d_min), tie.reason)
        os.makedirs(out_dir, exist_ok=True)
        for (name, _, _), png in zip(FIGURES, pngs):
            atomic_write_bytes(os.path.join(out_dir, name), png)
        atomic_write_text(os.path.join(out_dir, "report.json"), json.dumps(doc, indent=1, ensure_ascii=False) + "\n")
        page = render_html(doc, [(name, title, caption, png) for (name, title, caption), png in zip(FIGURES, pngs)])
        atomic_write_text(os.path.join(out_dir, "report.html"), page)
        bar.advance()
    return doc


def make_cases(analysis, layer_height: float | None = None) -> list[Case]:
    """The three runs of the comparison from one analysis (no re-analysis)."""
    from holeopt.layers import cusp_heights, uniform_layers

    opts, o = analysis.options, analysis.orientation
    uh = float(layer_height or opts.d_min)
    original = analysis.mesh.transformed(np.eye(3))
    facets = [h.facets for h in analysis.holes]
    cases = [
        Case("original_uniform", "original / uniform", (0.0, 0.0), np.eye(3), original,
             uniform_layers(float(original.bbox[1][2]), uh, opts.first_layer), float(o.wve_original), list(analysis.hole_ve_original)),
        Case("optimal_uniform", "optimal / uniform", (o.theta_x, o.theta_y), o.rotation, analysis.oriented,
             uniform_layers(float(analysis.oriented.bbox[1][2]), uh, opts.first_layer), float(o.wve), list(analysis.hole_ve)),
        Case("optimal_adaptive", "optimal / hole-adaptive", (o.theta_x, o.theta_y), o.rotation, analysis.oriented,
             analysis.table, float(o.wve), list(analysis.hole_ve)),
    ]
    for case in cases[:2]:
        case.cusp_all, case.cusp_holes = cusp_heights(case.oriented, case.table, facets)
    cases[2].cusp_all, cases[2].cusp_holes = analysis.cusp_all, analysis.cusp_holes
    return cases


def slice_case(case: Case, analysis, profile, gcode_path: str | None = None, comment_style: str = "prusaslicer") -> None:
    from gcodegen.pipeline import make_gcode

    header = {
        "hole_aware": "yes" if case.key.endswith("adaptive") else "no (uniform layers)",
        "orientation": f"theta_x={case.theta[0] + 0.0:.3f} theta_y={case.theta[1] + 0.0:.3f}",
        "holes": len(analysis.holes),
        "report_run": case.label,
    }
    case.result = make_gcode(case.oriented, case.table, profile, gcode_path, comment_style, header, progress=False)


def most_important_hole(analysis) -> int | None:
    """Index of the hole with the largest weight (rest holes last; on a tie the largest wall area π·Ø·depth,
    then the first), None without holes."""
    if not analysis.holes:
        return None
    w = analysis.weights
    keys = [(w.omega.get(h.id, 0.0) if h.id not in w.rest_ids else -1.0, round(float(h.diameter * h.depth), 6), -i)
            for i, h in enumerate(analysis.holes)]
    return int(max(range(len(keys)), key=keys.__getitem__))


def machine_holes(case: Case, analysis) -> tuple[np.ndarray, np.ndarray]:
    """(centres (H, 3), unit axes (H, 3)) of the holes in the machine frame of `case` (as twin.holes_from_summary)."""
    mesh = analysis.mesh
    z_min = float((mesh.vertices @ case.rotation.T)[:, 2].min())  # welded meshes use every vertex
    offset = np.asarray(case.result.offset, dtype=np.float64) - np.array([0.0, 0.0, z_min])
    centres = np.array([h.center for h in analysis.holes], dtype=np.float64).reshape(-1, 3) @ case.rotation.T + offset
    axes = np.array([h.axis for h in analysis.holes], dtype=np.float64).reshape(-1, 3) @ case.rotation.T
    axes /= np.maximum(np.linalg.norm(axes, axis=1, keepdims=True), 1e-12)
    return centres, axes


def measure_case(case: Case, analysis, important: int | None, annulus: float = 0.5, stations: int = 128) -> None:
    """Rebuild the run's print with the twin, measure its holes, cut the section of fig. 14."""
    from plugin.report.figures import SectionPlane, mesh_section, printed_section, section_plane
    from twin import faceting_floor, measure_holes, parse_gcode, reconstruct

    paths = parse_gcode(case.result.text, source=case.key)
    centres, axes = machine_holes(case, analysis)
    holes = analysis.holes
    diameters = np.array([h.diameter for h in holes], dtype=np.float64)
    depths = np.array([h.depth for h in holes], dtype=np.float64)
    vertices = case.oriented.vertices + np.asarray(case.result.offset, dtype=np.float64)
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    if important is None:
        centre = (lo + hi) / 2.0
        plane = SectionPlane(1, float(centre[1]))
    else:
        plane = section_plane(centres[important], axes[important])
    # reconstruct only near the holes and near the section plane (boxes [xmin, ymin, zmin, xmax, ymax, zmax])
    reach = (depths / 2.0 + diameters / 2.0 + annulus + 0.5)[:, None]
    windows = [np.concatenate([centres - reach, centres + reach], axis=1)] if len(holes) else []
    slab = np.concatenate([lo - 5.0, hi + 5.0])
    slab[plane.axis], slab[3 + plane.axis] = plane.value - 1.0, plane.value + 1.0
    windows.append(slab[None, :])
    solid = reconstruct(paths, np.concatenate(windows, axis=0))
    names = [h.name or f"CH{h.id}" for h in holes]
    triangles = vertices[case.oriented.faces]
    floors = [faceting_floor(triangles, c, a, d, L, annulus) for c, a, d, L in zip(centres, axes, diameters, depths)]
    case.fidelity = (measure_holes(solid, centres, axes, diameters, depths, names, case.hole_ve, stations, 180, annulus, floors)
                     if len(holes) else [])
    rects = printed_section(solid, plane, (float(lo[plane.horizontal]) - 5.0, float(hi[plane.horizontal]) + 5.0))
    segments = mesh_section(vertices, case.oriented.faces, plane)
    zoom = dev = ve = None
    if important is not None:
        c, a = centres[important], axes[important]
        r, depth = diameters[important] / 2.0, depths[important]
        ah, az = abs(a[plane.horizontal]), abs(a[2])
        margin = 1.0 + 0.35 * r
        half_h = r * np.sqrt(max(1.0 - ah * ah, 0.0)) + ah * depth / 2.0 + margin
        half_z = r * np.sqrt(max(1.0 - az * az, 0.0)) + az * depth / 2.0 + margin
        zoom = (float(c[plane.horizontal] - half_h), float(c[plane.horizontal] + half_h),
                float(max(c[2] - half_z, lo[2] - 0.5)), float(min(c[2] + half_z, hi[2] + 0.5)))
        f = case.fidelity[important]
        dev = f.dev_mean_abs if np.isfinite(f.dev_mean_abs) else None
        ve = f.vol_error
    case.section = Section(plane, rects, segments, zoom, dev, ve)


# ------------------------------------------------------------------------------------------------
# report.json


def _r(value, digits: int = 6):
    if value is None:
        return None
    value = float(value)
    return round(value, digits) + 0.0 if np.isfinite(value) else None


def case_fidelity(case: Case, analysis) -> dict:
    """Summary of the twin's hole measurements of one run."""
    fid = case.fidelity or []
    if not fid:
        return {"mean_abs_dev": None, "max_abs_dev": None, "ve_twin": None, "ve_twin_weighted": None, "ve_model": None}
    w = analysis.weights
    devs = np.array([f.dev_mean_abs for f in fid], dtype=np.float64)
    dmax = np.array([f.dev_max for f in fid], dtype=np.float64)
    omega = np.array([0.0 if h.id in w.rest_ids else w.omega.get(h.id, 0.0) for h in analysis.holes])
    ve = np.array([f.vol_error for f in fid], dtype=np.float64)
    return {
        "mean_abs_dev": _r(np.nanmean(devs)) if np.isfinite(devs).any() else None,
        "max_abs_dev": _r(np.nanmax(dmax)) if np.isfinite(dmax).any() else None,
        "ve_twin": _r(ve.sum()),
        "ve_twin_weighted": _r(float(omega @ ve)),
        "ve_model": _r(sum(f.ve_wve for f in fid)),
    }


def hole_fidelity_rows(cases: list[Case], analysis) -> list[dict]:
    """Per hole what the hole-adaptive run printed against the two baselines, from the twin: error (mm³, material
    in the hole + open wall void), pin Ø (mm), layer heights over the hole (mm), sealed voids, and the STL's
    faceting floor; `vs_uniform` / `vs_as_shipped`: the run's error over the baseline's (< 1: better)."""
    by_key = {c.key: c for c in cases}
    ours, uniform, shipped = (by_key.get(k) for k in ("optimal_adaptive", "optimal_uniform", "original_uniform"))
    if ours is None or not ours.fidelity:
        return []

    def ratio(a, b):
        return _r(a / b, 4) if b and b > 1e-9 else None

    rows = []
    for i, hole in enumerate(analysis.holes):
        f = ours.fidelity[i]
        u = uniform.fidelity[i] if uniform is not None and uniform.fidelity else None
        s = shipped.fidelity[i] if shipped is not None and shipped.fidelity else None
        rows.append({
            "name": f.name, "diameter": _r(f.diameter, 4), "tilt_deg": _r(f.tilt_deg, 2),
            "layer_min": _r(f.layer_min, 4), "layer_max": _r(f.layer_max, 4),
            "error": _r(f.vol_error), "pin_diameter": _r(f.pin_diameter, 4), "sealed": _r(f.vol_sealed), "floor": _r(f.floor),
            "uniform_error": _r(u.vol_error) if u else None, "uniform_pin": _r(u.pin_diameter, 4) if u else None,
            "as_shipped_error": _r(s.vol_error) if s else None, "as_shipped_pin": _r(s.pin_diameter, 4) if s else None,
            "as_shipped_tilt_deg": _r(s.tilt_deg, 2) if s else None,
            "vs_uniform": ratio(f.vol_error, u.vol_error) if u else None,
            "vs_as_shipped": ratio(f.vol_error, s.vol_error) if s else None,
        })
    return rows


def format_hole_fidelity(rows: list[dict]) -> list[str]:
    """Text lines of the per-hole table (report's console output)."""
    from twin import format_layer_range

    if not rows:
        return []
    head = (f"  {'hole':<10}{'Ø':>7}{'tilt°':>7}{'h mm':>11}{'error':>9}{'pin Ø':>8}{'uniform':>9}{'pin':>8}"
            f"{'shipped':>9}{'pin':>8}{'vs unif.':>9}{'vs ship.':>9}{'floor':>8}")
    out = [head]

    def f(v, spec):
        return "-" if v is None else format(v, spec)

    for r in rows:
        h = format_layer_range(r["layer_min"], r["layer_max"])
        out.append(f"  {r['name'][:10]:<10}{r['diameter']:>7.2f}{f(r['tilt_deg'], '7.0f')}{h:>11}{f(r['error'], '9.3f')}"
                   f"{f(r['pin_diameter'], '8.3f')}{f(r['uniform_error'], '9.3f')}{f(r['uniform_pin'], '8.3f')}"
                   f"{f(r['as_shipped_error'], '9.3f')}{f(r['as_shipped_pin'], '8.3f')}{f(r['vs_uniform'], '9.2f')}"
                   f"{f(r['vs_as_shipped'], '9.2f')}{f(r['floor'], '8.3f')}")
    return out


def report_document(analysis, cases: list[Case], important: int | None, stl_path, uniform_height: float,
                    reason: str | None = None) -> dict:
    """The numbers of the report (report.json), rounded for stable output; `reason`: why this orientation
    (gcodegen.tiebreak.TieBreak.reason; default the placement's reason)."""
    mesh, o, opts, w = analysis.mesh, analysis.orientation, analysis.options, analysis.weights
    lo, hi = mesh.bbox
    holes = []
    for i, (h, ve, ve0) in enumerate(zip(analysis.holes, analysis.hole_ve, analysis.hole_ve_original)):
        holes.append({
            "id": h.id, "name": h.name or f"CH{h.id}", "diameter": _r(h.diameter, 4), "depth": _r(h.depth, 4),
            "axis": [_r(v, 4) for v in h.axis], "center": [_r(v, 4) for v in h.center], "facets": int(len(h.facets)),
            "weight": None if h.id in w.rest_ids else _r(w.omega.get(h.id, 0.0)), "ve": _r(ve), "ve_original": _r(ve0),
            "max_cusp_adaptive": _r(np.nanmax(analysis.cusp_holes[i])) if np.isfinite(analysis.cusp_holes[i]).any() else None,
            "most_important": i == important,
        })
    out_cases = []
    for case in cases:
        g = case.result
        out_cases.append({
            "key": case.key,
            "label": case.label,
            "theta_x": _r(case.theta[0], 4),
            "theta_y": _r(case.theta[1], 4),
            "wve": _r(case.wve),
            "layers": int(g.layers),
            "layer_height_min": _r(case.table.heights.min(), 4),
            "layer_height_max": _r(case.table.heights.max(), 4),
            "estimated_time_s": _r(g.estimated_time_s, 3),
            "filament_mm": _r(g.filament_mm, 3),
            "filament_g": _r(g.filament_g, 3),
            "max_cusp_all": _r(np.max(case.cusp_all, initial=0.0)),
            "max_cusp_holes": _r(np.nanmax(case.cusp_holes)) if case.cusp_holes is not None and np.isfinite(case.cusp_holes).any() else None,
            "section": case.section.plane.name,
            "fidelity": case_fidelity(case, analysis),
            "holes": [{k: v for k, v in f.as_dict().items() if not k.endswith("_per_station")} for f in case.fidelity or []],
        })
    return {
        "hole_fidelity": hole_fidelity_rows(cases, analysis),
        "part": {
            "path": os.path.basename(str(stl_path)),
            "facets": int(len(mesh.faces)),
            "bbox_min": [_r(v, 4) for v in lo],
            "bbox_max": [_r(v, 4) for v in hi],
            "warnings": list(mesh.warnings),
        },
        "options": {
            "objective": opts.objective, "search": opts.search, "sigma1": opts.sigma1, "layer_thickness": opts.layer_thickness,
            "d_min": opts.d_min, "d_max": opts.d_max, "cusp": opts.cusp, "first_layer": opts.first_layer, "rest": opts.rest,
            "uniform_layer_height": _r(uniform_height, 4),
        },
        "weights": {"method": w.method, "consistency_ratio": _r(w.consistency_ratio)},
        "holes": holes,
        "orientation": {
            "theta_x": _r(o.theta_x, 4), "theta_y": _r(o.theta_y, 4), "build_direction": [_r(v) for v in o.build_direction],
            "wve": _r(o.wve), "wve_original": _r(o.wve_original), "certified": bool(o.certified),
            "alternatives": [{"theta_x": _r(a.theta_x, 4), "theta_y": _r(a.theta_y, 4), "wve": _r(a.wve)} for a in o.alternatives],
            "reason": reason if reason is not None else (
                analysis.placement.reason if analysis.placement is not None else "the hole error's optimum (--orient holes-only)"),
        },
        "cases": out_cases,
        "figures": [name for name, _, _ in FIGURES],
    }
