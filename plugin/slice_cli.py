"""`stl2gcode PART.stl -o OUT.gcode`: holes → weights → orientation → layer table → G-code."""

from __future__ import annotations

import argparse
import json
import sys

from holeopt.errors import UserError


def build_slice_parser() -> argparse.ArgumentParser:
    from plugin.options import add_analysis_options, add_orient_argument, add_profile_arguments

    parser = argparse.ArgumentParser(
        prog="stl2gcode",
        description="Hole-aware FDM slicer. Subcommands: analyze, weights, estimate, twin, export-3mf, report, "
        "install-cura-plugin (run 'stl2gcode SUBCOMMAND -h').",
    )
    parser.add_argument("--debug", action="store_true", help="show tracebacks")
    parser.add_argument("stl", metavar="PART.stl")
    parser.add_argument("-o", "--output", metavar="OUT.gcode", required=True)
    add_profile_arguments(parser)
    add_orient_argument(parser)
    parser.add_argument("--layers", choices=("hole-adaptive", "uniform"), default="hole-adaptive")
    parser.add_argument("--layer-height", type=float, default=None,
                        help="height of uniform layers, mm (default: the minimum layer height)")
    parser.add_argument("--comments", choices=("prusaslicer", "cura"), default="prusaslicer",
                        help="feature comments for PrusaSlicer's or Cura's G-code viewer")
    parser.add_argument("--summary", metavar="OUT.json", help="write the analysis and G-code summary as JSON")
    parser.add_argument("--support", choices=("none", "buildplate", "everywhere"), default=None,
                        help="support material (sets print.support; default: the profile's, normally none). "
                             "With supports on, symmetric optimal orientations are compared by build time")
    parser.add_argument("--jobs", "-j", type=int, default=None, metavar="N",
                        help="worker processes for slicing and planning the layers (default: $STL2GCODE_JOBS, else "
                             "the usable CPUs; 1 = none). The G-code is the same for any N")
    add_analysis_options(parser)
    return parser


#: at most this many orientations (alternatives and their antipodes, optimum first) are sliced for the tie-break
MAX_CANDIDATES = 6
#: candidates whose estimated times are within this fraction of the fastest tie; the fewer support wins
TIE_TOLERANCE = 0.005


def orientation_candidates(orientation, limit: int = MAX_CANDIDATES) -> list[dict]:
    """The symmetric optima worth comparing by supports: each alternative (the optimum first) and the
    antipode of its build direction (u and −u have one WVE but different supports), at most `limit`.

    Each: {theta_x, theta_y, rotation (3, 3), build_direction (3,), wve}.
    """
    import numpy as np

    from holeopt.orientation import angles_for_direction, rotation_for_direction, rotation_matrix

    out: list[dict] = []

    def add(theta_x, theta_y, rotation, wve):
        u = rotation.T @ np.array([0.0, 0.0, 1.0])
        if len(out) < limit and all(float(c["build_direction"] @ u) < 1.0 - 1e-9 for c in out):
            out.append({"theta_x": float(theta_x) + 0.0, "theta_y": float(theta_y) + 0.0, "rotation": rotation,
                        "build_direction": u, "wve": float(wve)})

    for alt in orientation.alternatives:
        add(alt.theta_x, alt.theta_y, rotation_matrix(alt.theta_x, alt.theta_y), alt.wve)
        if alt.antipode_angles is not None:
            tx, ty = alt.antipode_angles
            add(tx, ty, rotation_matrix(tx, ty), alt.wve)
        else:
            back = -np.asarray(alt.build_direction, dtype=float)
            a = angles_for_direction(back)
            add(a.theta_x, a.theta_y + (180.0 if a.flipped else 0.0), rotation_for_direction(back), alt.wve)
    return out


def _placement_candidate(p) -> dict:
    """A holeopt.placement.Placement as a tie-break candidate ({theta_x, theta_y, rotation, build_direction, wve})."""
    return {"theta_x": p.theta_x, "theta_y": p.theta_y, "rotation": p.rotation, "build_direction": p.build_direction,
            "wve": p.wve}


def _table_for(analysis, layers: str, layer_height: float | None, options):
    from holeopt.layers import uniform_layers

    if layers == "uniform":
        return uniform_layers(float(analysis.oriented.bbox[1][2]), layer_height or options.d_min, options.first_layer)
    return analysis.table


def _header(analysis, layers: str) -> dict:
    return {
        "hole_aware": "yes" if layers == "hole-adaptive" else "no (uniform layers)",
        "orientation": f"theta_x={analysis.orientation.theta_x + 0.0:.3f} theta_y={analysis.orientation.theta_y + 0.0:.3f}",
        "holes": len(analysis.holes),
    }


def _choose(results: list) -> tuple[int, str]:
    """Index of the fastest result (ties within TIE_TOLERANCE: the least support volume, then the
    earlier candidate) and why it won."""
    times = [r.estimated_time_s for r in results]
    fastest = min(times)
    tied = [k for k, t in enumerate(times) if t <= fastest * (1.0 + TIE_TOLERANCE)]
    best = min(tied, key=lambda k: (results[k].support_volume_mm3, k))
    others = [k for k in range(len(results)) if k != best]
    if not others:
        return best, "only one candidate"
    if len(tied) == 1:
        runner = min(others, key=lambda k: times[k])
        return best, (f"fastest: {times[best]:.1f} s vs {times[runner]:.1f} s for the next "
                      f"(support {results[best].support_volume_mm3:.1f} vs {results[runner].support_volume_mm3:.1f} mm³)")
    runner = min((k for k in tied if k != best), key=lambda k: results[k].support_volume_mm3)
    return best, (f"times within {TIE_TOLERANCE:.1%} of the fastest ({times[best]:.1f} s vs {times[runner]:.1f} s); "
                  f"least support: {results[best].support_volume_mm3:.1f} vs {results[runner].support_volume_mm3:.1f} mm³")


def _candidate_doc(c: dict, result, chosen: bool) -> dict:
    from holeopt.analyze import _r

    return {
        "theta_x": _r(c["theta_x"], 4),
        "theta_y": _r(c["theta_y"], 4),
        "build_direction": _r(c["build_direction"]),
        "wve": _r(c["wve"]),
        "support_volume_mm3": None if result is None else round(result.support_volume_mm3, 3),
        "estimated_time_s": None if result is None else round(result.estimated_time_s, 3),
        "chosen": bool(chosen),
    }


def slice_file(stl_path, out_path, profile, options, layers: str = "hole-adaptive", layer_height: float | None = None,
               comment_style: str = "prusaslicer", progress: bool | None = None, jobs: int | None = None) -> dict:
    """Analyse `stl_path`, slice it with `profile` and write G-code to `out_path`.

    The orientation is analyze's: with --orient auto a printable placement (holeopt.placement); when
    several placements are as good for the holes, each is sliced in memory and the one with the
    least estimated build time is written (ties within TIE_TOLERANCE: the least support volume) —
    the paper's gearbox tie-break (§5), with or without supports. With --orient holes-only and
    supports on, the WVE optimum's symmetric optima (`orientation_candidates`: alternatives and
    antipodes, at most MAX_CANDIDATES) are compared the same way.

    Returns the `--summary` document: the analyze JSON (of the chosen orientation) plus a `gcode`
    block; `orientation.candidates` and `orientation.choice_reason` say what was compared.
    """
    from dataclasses import replace as dc_replace

    from gcodegen.pipeline import bed_placement, check_part_fits, make_gcode
    from holeopt.analyze import analyze, reoriented, to_json
    from holeopt.fileio import atomic_write_text
    from holeopt.mesh import load_stl

    mesh = load_stl(stl_path)
    check_part_fits(mesh, profile, options.orientation)
    analysis = analyze(mesh, options, check_oriented=lambda oriented: bed_placement(oriented, profile))
    support = str(profile.print.support)
    if analysis.placement is not None:  # printable placements: equals are compared by real build time
        every = [_placement_candidate(p) for p in analysis.placement.equals]
    else:
        every = orientation_candidates(analysis.orientation, limit=10**6) if options.orientation is None else []
    candidates = every[:MAX_CANDIDATES]
    if len(candidates) > 1 and (support != "none" or analysis.placement is not None):
        runs = []
        for k, c in enumerate(candidates):
            an = analysis if k == 0 else reoriented(analysis, c["theta_x"], c["theta_y"], c["rotation"], c["wve"])
            table = _table_for(an, layers, layer_height, options)
            runs.append((an, make_gcode(an.oriented, table, profile, None, comment_style, _header(an, layers), progress,
                                        jobs)))
        best, reason = _choose([r for _, r in runs])
        analysis, result = runs[best]
        if out_path is not None:
            atomic_write_text(out_path, result.text)
        result = dc_replace(result, path=str(out_path) if out_path else "")
        cand_docs = [_candidate_doc(c, r, k == best) for k, (c, (_, r)) in enumerate(zip(candidates, runs))]
        what = "placements as good for the holes" if analysis.placement is not None else "symmetric optima"
        reason = f"{len(candidates)} {what} sliced with support '{support}'; chose the " + reason
        if analysis.placement is not None:
            reason = analysis.placement.reason + "; " + reason
        if len(every) > MAX_CANDIDATES:
            reason += f" (the first {MAX_CANDIDATES} of {len(every)} candidates, by WVE)"
    else:
        table = _table_for(analysis, layers, layer_height, options)
        result = make_gcode(analysis.oriented, table, profile, out_path, comment_style, _header(analysis, layers), progress,
                            jobs)
        o = analysis.orientation
        first = {"theta_x": o.theta_x, "theta_y": o.theta_y, "build_direction": o.build_direction, "wve": o.wve}
        cand_docs = [_candidate_doc(first, result, True)]
        if options.orientation is not None:
            reason = "orientation given on the command line (--orient); no tie-break"
        elif analysis.placement is not None:
            reason = analysis.placement.reason
        elif support == "none":
            reason = (f"support none: the WVE optimum is kept; the build-time tie-break between its "
                      f"{len(every)} symmetric optima (alternatives and antipodes) runs only with supports on")
        else:
            reason = "the WVE optimum has no symmetric alternative"
    doc = to_json(analysis)
    doc["orientation"]["candidates"] = cand_docs
    doc["orientation"]["choice_reason"] = reason
    if layers == "uniform":
        doc["layers"]["table_used"] = "uniform"
    doc["gcode"] = result.summary()
    return doc


def run_slice(args) -> int:
    from gcodegen.profile import load_profile
    from holeopt.analyze import misaligned_summary
    from holeopt.fileio import atomic_write_text
    from plugin.options import analysis_options_for

    if not args.output.lower().endswith((".gcode", ".gco", ".g")):
        raise UserError(f"-o {args.output}: the output should be a .gcode file")
    if args.jobs is not None and args.jobs < 1:
        raise UserError(f"--jobs {args.jobs}: give at least 1 (1 = plan the layers in this process)")
    from plugin.options import check_command_outputs

    check_command_outputs(args, {"-o": args.output, "--summary": args.summary})
    overrides = list(args.overrides) + ([f"print.support={args.support}"] if getattr(args, "support", None) else [])
    profile = load_profile(args.profile, args.material, overrides, args.prusaslicer_config)
    options = analysis_options_for(args, profile)
    doc = slice_file(args.stl, args.output, profile, options, args.layers, args.layer_height, args.comments,
                     jobs=args.jobs)
    for warning in doc["input"]["warnings"]:  # as analyze reports them
        print(f"stl2gcode: warning: {args.stl}: {warning}", file=sys.stderr)
    o, lay, g = doc["orientation"], doc["layers"], doc["gcode"]
    hours, rest = divmod(int(round(g["estimated_time_s"])), 3600)
    print(f"{args.stl}: {len(doc['holes'])} holes; orientation θx = {o['theta_x']:.2f}°, θy = {o['theta_y']:.2f}° "
          f"(WVE {o['wve']:.4f} mm³, was {o['wve_original']:.4f})", file=sys.stdout)
    print(f"  layers: {g['layers']} {args.layers} (hole-adaptive {lay['adaptive_count']} vs {lay['uniform_count']} uniform at {lay['d_min']} mm)")
    print(f"  estimated time {hours}h {rest // 60}m {rest % 60}s, filament {g['filament_mm'] / 1000:.2f} m "
          f"({g['filament_cm3']:.2f} cm³, {g['filament_g']:.1f} g)")
    cands = o.get("candidates", [])
    if len(cands) > 1:
        print(f"  orientation candidates (support {g['support']['mode']}):")
        for c in cands:
            mark = "*" if c["chosen"] else " "
            print(f"   {mark} θx = {c['theta_x']:7.2f}°, θy = {c['theta_y']:7.2f}°  WVE {c['wve']:.4f} mm³  "
                  f"support {c['support_volume_mm3']:9.1f} mm³  time {c['estimated_time_s']:9.1f} s")
    print(f"  orientation choice: {o.get('choice_reason', '')}")
    note = misaligned_summary([tuple(m) for m in lay["misaligned_flat_faces"]], lay["d_min"])
    if note:
        print(f"  {note}")
    if g["support"]["mode"] != "none":
        print(f"  support ({g['support']['mode']}): {g['support']['volume_mm3']:.1f} mm³ over {g['support']['layers']} layers")
    print(f"  wrote {args.output}")
    if args.summary:
        from plugin.hole_summary import format_printed_holes, printed_holes

        doc["printed_holes"] = printed_holes(doc, args.output, args.stl)
        if doc["printed_holes"]:
            print("  holes as printed (digital twin of the G-code):")
            print("\n".join(format_printed_holes(doc["printed_holes"])))
        atomic_write_text(args.summary, json.dumps(doc, indent=1) + "\n")
        print(f"  wrote {args.summary}")
    return 0
