"""`stl2gcode PART.stl -o OUT.gcode`: holes → weights → orientation → layer table → G-code."""

from __future__ import annotations

import argparse
import functools
import json
import sys
from pathlib import Path

from holeopt.errors import UserError


def build_slice_parser() -> argparse.ArgumentParser:
    from plugin.options import CommandParser, add_analysis_options, add_orient_argument, add_profile_arguments, layer_flag

    parser = CommandParser(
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
    layer_flag(parser, "--layer-height", "min_layer_height", "height of uniform layers, mm",
               words="the minimum layer height: --min-layer, else the printer's printer.min_layer_height")
    parser.add_argument("--comments", choices=("prusaslicer", "cura"), default="prusaslicer",
                        help="feature comments for PrusaSlicer's or Cura's G-code viewer")
    parser.add_argument("--summary", metavar="OUT.json",
                        help="write the analysis and G-code summary as JSON (- : to standard output, the messages then "
                             "go to standard error)")
    parser.add_argument("--support", choices=("none", "buildplate", "everywhere"), default=None,
                        help="support material (sets print.support; default: the profile's, normally none). "
                             "With supports on, symmetric optimal orientations are compared by build time")
    parser.add_argument("--jobs", "-j", type=int, default=None, metavar="N",
                        help="worker processes for slicing and planning the layers (default: $STL2GCODE_JOBS, else "
                             "the usable CPUs; 1 = none). The G-code is the same for any N")
    add_analysis_options(parser)
    return parser


def candidate_json(c, chosen: bool) -> dict:
    """One `orientation.candidates` entry of the --summary JSON from a gcodegen.tiebreak.Candidate."""
    from holeopt.analyze import _r

    return {
        "theta_x": _r(c.theta_x, 4),
        "theta_y": _r(c.theta_y, 4),
        "build_direction": _r(c.build_direction),
        "wve": _r(c.wve),
        "support_volume_mm3": None if c.support_volume_mm3 is None else round(c.support_volume_mm3, 3),
        "estimated_time_s": None if c.estimated_time_s is None else round(c.estimated_time_s, 3),
        "chosen": bool(chosen),
    }


def slice_file(stl_path, out_path, profile, options, layers: str = "hole-adaptive", layer_height: float | None = None,
               comment_style: str = "prusaslicer", progress: bool | None = None, jobs: int | None = None) -> dict:
    """Analyse `stl_path`, slice it with `profile` and write G-code to `out_path` (None: write nothing).

    The orientation is analyze's, settled by the build-time tie-break (`gcodegen.tiebreak.choose_by_build_time`,
    the paper's §5): when several orientations are as good for the holes, each is sliced in memory and
    the fastest is written.

    Returns the `--summary` document: the analyze JSON (of the chosen orientation) plus a `gcode`
    block; `orientation.candidates` and `orientation.choice_reason` say what was compared.
    """
    from dataclasses import replace as dc_replace

    from gcodegen.pipeline import bed_placement, check_part_fits, make_gcode
    from gcodegen.tiebreak import choose_by_build_time, gcode_header, layer_table_for
    from holeopt.analyze import analyze, to_json
    from holeopt.fileio import atomic_write_text
    from holeopt.mesh import load_stl

    mesh = load_stl(stl_path)
    check_part_fits(mesh, profile, options.orientation)
    analysis = analyze(mesh, options, check_oriented=lambda oriented: bed_placement(oriented, profile))
    tie = choose_by_build_time(analysis, profile, layers=layers, layer_height=layer_height, comment_style=comment_style,
                               progress=progress, jobs=jobs, object_name=Path(stl_path).stem)
    analysis = tie.analysis
    if tie.compared:
        result = tie.result
        if out_path is not None:
            atomic_write_text(out_path, result.text)
        result = dc_replace(result, path=str(out_path) if out_path else "")
    else:
        result = make_gcode(analysis.oriented, layer_table_for(analysis, layers, layer_height), profile, out_path,
                            comment_style, gcode_header(analysis, layers), progress, jobs, Path(stl_path).stem)
        tie = tie.measured(result)
    doc = to_json(analysis)
    doc["orientation"]["candidates"] = [candidate_json(c, k == tie.chosen) for k, c in enumerate(tie.candidates)]
    doc["orientation"]["choice_reason"] = tie.reason
    if layers == "uniform":
        doc["layers"]["table_used"] = "uniform"
    doc["gcode"] = result.summary()
    return doc


def run_slice(args) -> int:
    from gcodegen.profile import load_profile
    from holeopt.analyze import misaligned_summary
    from holeopt.fileio import atomic_write_text
    from plugin.options import analysis_options_for

    to_stdout = args.summary == "-"
    if to_stdout and args.output == "-":
        raise UserError("-o - with --summary -: both would go to standard output; write the G-code to a file")
    if not args.output.lower().endswith((".gcode", ".gco", ".g")):
        raise UserError(f"-o {args.output}: the output should be a .gcode file")
    if args.jobs is not None and args.jobs < 1:
        raise UserError(f"--jobs {args.jobs}: give at least 1 (1 = plan the layers in this process)")
    from plugin.options import check_command_outputs

    check_command_outputs(args, {"-o": args.output, "--summary": None if to_stdout else args.summary})
    overrides = list(args.overrides) + ([f"print.support={args.support}"] if getattr(args, "support", None) else [])
    profile = load_profile(args.profile, args.material, overrides, args.prusaslicer_config)
    options = analysis_options_for(args, profile)
    doc = slice_file(args.stl, args.output, profile, options, args.layers, args.layer_height, args.comments,
                     jobs=args.jobs)
    for warning in doc["input"]["warnings"]:  # as analyze reports them
        print(f"stl2gcode: warning: {args.stl}: {warning}", file=sys.stderr)
    # with --summary - the JSON alone goes to standard output, these messages to standard error
    say = functools.partial(print, file=sys.stderr if to_stdout else sys.stdout)
    o, lay, g = doc["orientation"], doc["layers"], doc["gcode"]
    hours, rest = divmod(int(round(g["estimated_time_s"])), 3600)
    say(f"{args.stl}: {len(doc['holes'])} holes; orientation θx = {o['theta_x']:.2f}°, θy = {o['theta_y']:.2f}° "
        f"(WVE {o['wve']:.4f} mm³, was {o['wve_original']:.4f})")
    say(f"  layers: {g['layers']} {args.layers} (hole-adaptive {lay['adaptive_count']} vs {lay['uniform_count']} uniform at {lay['d_min']} mm)")
    if g.get("combined_layers"):
        say(f"  away from the holes' walls, {g['combined_layers']} layers print the thin layers below them too, "
            "as one bead that tall (print.combine_every_layers)")
    say(f"  estimated time {hours}h {rest // 60}m {rest % 60}s, filament {g['filament_mm'] / 1000:.2f} m "
        f"({g['filament_cm3']:.2f} cm³, {g['filament_g']:.1f} g)")
    cands = o.get("candidates", [])
    if len(cands) > 1:
        say(f"  orientation candidates (support {g['support']['mode']}):")
        for c in cands:
            mark = "*" if c["chosen"] else " "
            say(f"   {mark} θx = {c['theta_x']:7.2f}°, θy = {c['theta_y']:7.2f}°  WVE {c['wve']:.4f} mm³  "
                f"support {c['support_volume_mm3']:9.1f} mm³  time {c['estimated_time_s']:9.1f} s")
    say(f"  orientation choice: {o.get('choice_reason', '')}")
    note = misaligned_summary([tuple(m) for m in lay["misaligned_flat_faces"]], lay["d_min"])
    if note:
        say(f"  {note}")
    if g["support"]["mode"] != "none":
        say(f"  support ({g['support']['mode']}): {g['support']['volume_mm3']:.1f} mm³ over {g['support']['layers']} layers")
    say(f"  wrote {args.output}")
    if args.summary:
        from plugin.hole_summary import format_printed_holes, printed_holes

        doc["printed_holes"] = printed_holes(doc, args.output, args.stl)
        if doc["printed_holes"]:
            say("  holes as printed (digital twin of the G-code):")
            say("\n".join(format_printed_holes(doc["printed_holes"])))
    if to_stdout:
        sys.stdout.write(json.dumps(doc, indent=1) + "\n")
    elif args.summary:
        atomic_write_text(args.summary, json.dumps(doc, indent=1) + "\n")
        say(f"  wrote {args.summary}")
    return 0
