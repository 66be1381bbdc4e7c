"""The digital twin: rebuild the printed solid from G-code and measure how the holes came out.

    stl2gcode twin FILE.gcode [--summary RUN.json] [--model PART.stl] [--offset X,Y,Z] [--json OUT.json]

API:
    parse_gcode / read_gcode_file (twin.gcode_reader) → Toolpaths (extrusion moves as arrays)
    reconstruct(paths, windows=None) (twin.printed) → PrintedSolid (per-layer shapely regions)
    measure_holes(solid, centers, axes, diameters, depths, ...) (twin.fidelity) → [HoleFidelity]
    holes_from_summary(doc, model_vertices=None, offset=None) → machine-frame hole arrays
    twin_report(gcode_path, summary=None, ...) → JSON-ready dict; format_table(report) → text
"""

from __future__ import annotations

import json
import os

import numpy as np

from holeopt.errors import UserError
from twin.fidelity import HoleFidelity, faceting_floor, measure_holes, staircase_error_area
from twin.gcode_reader import Toolpaths, default_filament_diameter, parse_gcode, read_gcode_file
from twin.printed import PrintedSolid, reconstruct

__all__ = [
    "HoleFidelity", "PrintedSolid", "Toolpaths", "add_arguments", "faceting_floor", "format_layer_range", "format_table", "holes_from_summary",
    "measure_holes", "parse_gcode", "read_gcode_file", "reconstruct", "run_twin", "staircase_error_area", "twin_report",
]


def holes_from_summary(doc: dict, model_vertices: np.ndarray | None = None, offset=None) -> dict:
    """Holes of an analyze/--summary JSON document moved to machine coordinates.

    machine = R·p − (0, 0, z_min) + offset, R = orientation.rotation, z_min the lowest z of the rotated
    model (from `model_vertices` (V, 3) when given, else ``orientation.z_min`` / ``gcode.z_shift`` in the
    document, else the lowest rotated corner of input.bbox — exact for quarter-turn orientations only),
    offset = `offset` or ``gcode.offset``. Returns dict of names, centers (H,3), axes (H,3), diameters,
    depths, ve (H,) and warnings.
    """
    warnings = []
    try:
        holes = doc["holes"]
        rot = np.asarray(doc.get("orientation", {}).get("rotation", np.eye(3)), dtype=np.float64).reshape(3, 3)
        centers = np.array([h["center"] for h in holes], dtype=np.float64).reshape(-1, 3)
        axes = np.array([h["axis"] for h in holes], dtype=np.float64).reshape(-1, 3)
        diameters = np.array([h["diameter"] for h in holes], dtype=np.float64)
        depths = np.array([h["depth"] for h in holes], dtype=np.float64)
    except (KeyError, TypeError, ValueError) as exc:
        raise UserError(f"summary JSON lacks hole data ({exc}); give the output of `stl2gcode analyze --json` or `--summary`") from None
    if offset is None:
        offset = doc.get("gcode", {}).get("offset")
        if offset is None:
            raise UserError("the summary has no gcode.offset (an analyze JSON?); pass --offset X,Y[,Z] (the bed placement of the part)")
    offset = np.zeros(3) + np.asarray(list(offset) + [0.0] * (3 - len(offset)), dtype=np.float64)
    if model_vertices is not None:
        z_min = float((np.asarray(model_vertices) @ rot.T)[:, 2].min())
    elif "z_min" in doc.get("orientation", {}) or "z_shift" in doc.get("gcode", {}):
        z_min = float(doc["orientation"]["z_min"]) if "z_min" in doc.get("orientation", {}) else -float(doc["gcode"]["z_shift"])
    else:
        lo, hi = (np.asarray(doc["input"][k], dtype=np.float64) for k in ("bbox_min", "bbox_max"))
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        z_min = float((corners @ rot.T)[:, 2].min())
        if not np.allclose(np.abs(rot), np.round(np.abs(rot)), atol=1e-6):
            warnings.append("z placement estimated from the bounding box; pass --model PART.stl for the exact one")
    shift = offset - np.array([0.0, 0.0, z_min])
    return {
        "names": [h.get("name") or f"H{h.get('id', i + 1)}" for i, h in enumerate(holes)],
        "centers": centers @ rot.T + shift,
        "axes": axes @ rot.T,
        "diameters": diameters,
        "depths": depths,
        "ve": [h.get("ve") for h in holes],
        "warnings": warnings,
    }


def format_layer_range(low, high) -> str:
    """"0.07" or "0.07–0.20" (mm, two decimals) for the layer heights printed over a hole; "-" for none."""
    if low is None or high is None or low != low:
        return "-"
    a, b = f"{low:.2f}", f"{high:.2f}"
    return a if a == b else f"{a}–{b}"


def _windows(centers, axes, diameters, depths, annulus: float) -> np.ndarray:
    """(H, 6) boxes holding each hole's cylinder plus annulus (a sphere-free, loose bound)."""
    r = diameters / 2.0 + annulus + 0.5
    half = np.abs(axes) * depths[:, None] / 2.0 + r[:, None] * np.sqrt(np.clip(1.0 - axes ** 2, 0, None))
    return np.concatenate([centers - half, centers + half], axis=1)


def twin_report(gcode_path: str, summary: dict | None = None, model_vertices=None, offset=None,
                stations: int = 128, rays: int = 180, annulus: float = 0.5, filament_diameter: float | None = None) -> dict:
    """Reconstruct `gcode_path` and (with a summary) measure its holes; a JSON-ready dict."""
    paths = read_gcode_file(gcode_path, filament_diameter)
    report = {"gcode": gcode_path, "warnings": list(paths.warnings)}
    holes = None
    windows = None
    if summary is not None:
        holes = holes_from_summary(summary, model_vertices, offset)
        report["warnings"] += holes["warnings"]
        if len(holes["centers"]):
            windows = _windows(holes["centers"], holes["axes"] / np.linalg.norm(holes["axes"], axis=1, keepdims=True),
                               holes["diameters"], holes["depths"], annulus)
    solid = reconstruct(paths, windows)
    report["print"] = {
        "layers": solid.count,
        "extrusion_moves": paths.count,
        "filament_mm": round(float(paths.e.sum()), 3),
        "filament_diameter": paths.filament_diameter,
        "z_max": round(float(solid.tops[-1]), 4),
        "layer_height_min": round(float(solid.heights.min()), 4),
        "layer_height_max": round(float(solid.heights.max()), 4),
        "width_median": round(float(np.median(solid.widths)), 4),
        "reconstructed": "near holes only" if windows is not None else "whole print",
    }
    if windows is None:
        report["print"]["volume_mm3"] = round(solid.volume, 3)
    if holes is not None:
        res = measure_holes(solid, holes["centers"], holes["axes"], holes["diameters"], holes["depths"],
                            holes["names"], holes["ve"], stations, rays, annulus)
        report["holes"] = [r.as_dict() for r in res]
        report["total"] = {
            "vol_error": round(sum(r.vol_error for r in res), 6),
            "ve_wve": round(sum(r.ve_wve for r in res), 6),
            "ve_summary": round(sum(r.ve_summary for r in res), 6) if all(r.ve_summary is not None for r in res) else None,
        }
        report["settings"] = {"stations": stations, "rays": rays, "annulus": annulus}
    return report


def format_table(report: dict) -> str:
    p = report["print"]
    lines = [f"{report['gcode']}: {p['layers']} layers (h {p['layer_height_min']}–{p['layer_height_max']} mm), "
             f"{p['extrusion_moves']} extrusion moves, filament {p['filament_mm'] / 1000:.2f} m, median width {p['width_median']} mm"]
    if "volume_mm3" in p:
        lines.append(f"  printed volume {p['volume_mm3']:.1f} mm³")
    for w in report["warnings"]:
        lines.append(f"  warning: {w}")
    if "holes" in report:
        lines.append("")
        head = (f"{'hole':<10s}{'Ø design':>9s}{'pin Ø':>8s}{'tilt°':>7s}{'h mm':>11s}{'dev max':>9s}{'dev mean':>9s}"
                f"{'in hole':>9s}{'open':>9s}{'error':>9s}{'sealed':>9s}{'VE wve':>9s}{'VE anal.':>9s}")
        lines.append(head)
        lines.append("-" * len(head))

        def f(v, spec):
            return format(v, spec) if v is not None and v == v else "-".rjust(len(format(0.0, spec)))

        for h in report["holes"]:
            hr = format_layer_range(h["layer_min"], h["layer_max"])
            lines.append(f"{h['name'][:10]:<10s}{f(h['diameter'], '9.3f')}{f(h['pin_diameter'], '8.3f')}{f(h['tilt_deg'], '7.1f')}"
                         f"{hr:>11s}{f(h['dev_max'], '9.3f')}{f(h['dev_mean'], '9.3f')}{f(h['vol_inside'], '9.3f')}"
                         f"{f(h['vol_open'], '9.3f')}{f(h['vol_error'], '9.3f')}{f(h['vol_sealed'], '9.3f')}"
                         f"{f(h['ve_wve'], '9.3f')}{f(h['ve_summary'], '9.3f')}")
        t = report["total"]
        lines.append(f"{'total':<10s}{'':>81s}{f(t['vol_error'], '9.3f')}{'':>9s}{f(t['ve_wve'], '9.3f')}{f(t['ve_summary'], '9.3f')}")
        lines.append("Ø, h, dev in mm (dev = printed − design radius, slits under half a bead ignored); pin Ø = the largest pin that "
                     "passes; volumes in mm³ (twin.fidelity): in hole = material inside the design cylinder, open = wall "
                     f"material missing, open to the hole, within {report['settings']['annulus']} mm; error = in hole + open; "
                     "sealed = voids behind the wall (not error); wve = the paper's model at the printed layers, anal. = the analysis' value")
    return "\n".join(lines)


def add_arguments(parser) -> None:
    parser.add_argument("gcode", metavar="FILE.gcode")
    parser.add_argument("--summary", metavar="RUN.json", help="holes and placement: `stl2gcode --summary` or `analyze --json` output")
    parser.add_argument("--model", metavar="PART.stl", help="the part, for the exact z placement of the holes")
    parser.add_argument("--offset", metavar="X,Y[,Z]", help="machine offset of the oriented part (default: the summary's gcode.offset)")
    parser.add_argument("--stations", type=int, default=128,
                        help="most cross-sections per non-vertical hole, placed adaptively (default 128; vertical holes: one per layer)")
    parser.add_argument("--annulus", type=float, default=0.5, help="annulus outside the design radius counted for voids, mm (default 0.5)")
    parser.add_argument("--filament-diameter", type=float, default=None, help=f"mm (default: from the G-code, else {default_filament_diameter()})")
    parser.add_argument("--json", metavar="OUT.json", help="write the report as JSON")


def run_twin(args) -> int:
    from holeopt.fileio import check_outputs

    check_outputs({"--json": args.json}, {"FILE.gcode": args.gcode, "--summary": args.summary, "--model": args.model})
    summary = None
    if args.summary:
        if not os.path.isfile(args.summary):
            raise UserError(f"{args.summary}: no such summary file; check the path")
        try:
            with open(args.summary, encoding="utf-8") as handle:
                summary = json.load(handle)
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise UserError(f"{args.summary}: not JSON ({exc}); give `stl2gcode --summary` output") from None
    offset = None
    if args.offset:
        try:
            offset = [float(v) for v in args.offset.split(",")]
            assert 2 <= len(offset) <= 3
        except (ValueError, AssertionError):
            raise UserError(f"--offset {args.offset}: give X,Y or X,Y,Z in mm") from None
    if args.stations < 3 or not args.annulus > 0:
        raise UserError("--stations must be ≥ 3 and --annulus positive")
    vertices = None
    if args.model:
        from holeopt.mesh import load_stl

        vertices = load_stl(args.model).vertices
    report = twin_report(args.gcode, summary, vertices, offset, args.stations, 180, args.annulus, args.filament_diameter)
    print(format_table(report))
    if args.json:
        from holeopt.fileio import atomic_write_text

        atomic_write_text(args.json, json.dumps(report, indent=1) + "\n")
        print(f"\nwrote {args.json}")
    return 0
