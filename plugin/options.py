"""Command-line options the commands share: profile, orientation and analysis flags, and how they
become a Profile and AnalyzeOptions (slicing, analyze, report, export-3mf, PrusaSlicer post-processing)."""

from __future__ import annotations

import argparse
import math
from typing import TYPE_CHECKING

from holeopt.errors import UserError

if TYPE_CHECKING:
    from holeopt.analyze import AnalyzeOptions

DEFAULT_PRINTER = "prusa_mk3s"
DEFAULT_MATERIAL = "pla"


def add_analysis_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--requirements", metavar="REQ.toml", help="hole names and importance (TOML)")
    parser.add_argument("--search", choices=("exact", "ga"), default="exact", help="orientation search (default exact)")
    parser.add_argument("--objective", choices=("flat-aware", "seed"), default="flat-aware",
                        help="WVE objective: flat-aware (default) or the paper's eq. 22 as written")
    parser.add_argument("--sigma1", type=float, default=0.8, help="weight of the holes in the WVE (default 0.8)")
    parser.add_argument("--layer-thickness", type=float, default=0.1, help="d of the WVE objective, mm (default 0.1)")
    parser.add_argument("--min-layer", type=float, default=None, help="minimum layer height, mm (default 0.1)")
    parser.add_argument("--max-layer", type=float, default=None, help="maximum layer height, mm (default 0.3)")
    parser.add_argument("--cusp", type=float, default=0.1, help="cusp height threshold in holes, mm (default 0.1)")
    parser.add_argument("--first-layer", type=float, default=None, metavar="H", help="first layer height, mm")
    parser.add_argument("--rest", choices=("max", "cusp"), default="max",
                        help="layers outside holes: max (the paper) or by the cusp rule on all facets")
    parser.add_argument("--seed", type=int, default=0, help="GA random seed (default 0)")


def analyze_options_from(args) -> AnalyzeOptions:
    from holeopt.analyze import AnalyzeOptions

    for name in ("sigma1", "layer_thickness", "cusp"):
        value = getattr(args, name)
        if not (value > 0 and math.isfinite(value)) or (name == "sigma1" and value > 1):
            raise UserError(f"--{name.replace('_', '-')} {value}: must be " + ("in (0, 1]" if name == "sigma1" else "positive"))
    check_layer_flags(args)
    d_min = args.min_layer if args.min_layer is not None else 0.1
    d_max = args.max_layer if args.max_layer is not None else 0.3
    if not 0 < d_min <= d_max:
        raise UserError(f"--min-layer {d_min} / --max-layer {d_max}: need 0 < min ≤ max")
    policy, fixed = parse_orient(getattr(args, "orient", "auto"))
    return AnalyzeOptions(
        requirements=args.requirements, search=args.search, objective=args.objective, sigma1=args.sigma1,
        layer_thickness=args.layer_thickness, d_min=d_min, d_max=d_max, cusp=args.cusp,
        first_layer=args.first_layer, rest=args.rest, seed=args.seed, orientation=fixed, policy=policy,
    )


#: the layer-height flags and what they are called in messages
LAYER_FLAGS = (("min_layer", "--min-layer"), ("max_layer", "--max-layer"), ("first_layer", "--first-layer"),
               ("layer_height", "--layer-height"))


def check_layer_flags(args, profile=None) -> None:
    """The layer-height flags given must be heights a printer makes (gcodegen.profile.LAYER_HEIGHT, the range
    of the printer.*_layer_height settings) and, with a `profile`, fit its nozzle and extrusion widths:
    every layer at most the nozzle diameter and print.extrusion_width, the first at most 0.8 × the nozzle
    and print.first_layer_width — as the profile's own layer heights must."""
    from gcodegen.profile import FIRST_LAYER_NOZZLE_FRACTION, LAYER_HEIGHT

    for attr, flag in LAYER_FLAGS:
        value = getattr(args, attr, None)
        if value is None:
            continue
        if not (math.isfinite(value) and LAYER_HEIGHT.allows(value)):
            raise UserError(f"{flag} {value:g}: a layer height must be {LAYER_HEIGHT.text()}")
        if profile is None:
            continue
        nozzle, pr = float(profile.printer.nozzle_diameter), profile.print
        if attr == "first_layer":
            top, why = min(FIRST_LAYER_NOZZLE_FRACTION * nozzle, float(pr.first_layer_width)), (
                f"{FIRST_LAYER_NOZZLE_FRACTION:g} × the {nozzle:g} mm nozzle and print.first_layer_width {pr.first_layer_width:g} mm")
        else:
            top, why = min(nozzle, float(pr.extrusion_width)), (
                f"the {nozzle:g} mm nozzle and print.extrusion_width {pr.extrusion_width:g} mm")
        if value > top + 1e-9:
            raise UserError(f"{flag} {value:g}: layers thicker than {top:g} mm do not print on {profile.printer.name} "
                            f"(at most {why}); give a smaller height")


def parse_orient(text: str) -> tuple[str, tuple[float, float] | None]:
    """(policy, fixed angles) of --orient: 'auto' → the printable placement (holeopt.placement);
    'holes-only' → the paper's WVE optimum over every direction; 'keep' → (0°, 0°); 'THX,THY' → those."""
    if text == "auto":
        return "printable", None
    if text == "holes-only":
        return "holes-only", None
    if text == "keep":
        return "printable", (0.0, 0.0)
    try:
        thx, thy = (float(v) for v in text.split(","))
    except ValueError:
        raise UserError(f"--orient {text}: give auto, holes-only, keep or two angles in degrees like 90,0") from None
    return "printable", (thx, thy)


def add_profile_arguments(parser: argparse.ArgumentParser, default_printer: str | None = DEFAULT_PRINTER,
                          default_material: str | None = DEFAULT_MATERIAL) -> None:
    """--profile PRINTER, --material, --set SECTION.KEY=VALUE (repeatable; dest `overrides`)."""
    parser.add_argument("--profile", default=default_printer, metavar="PRINTER",
                        help="printer profile: a name in profiles/printers or a .toml file "
                        + (f"(default {default_printer})" if default_printer else "(default: the schema defaults)"))
    parser.add_argument("--material", default=default_material,
                        help="material profile: a name in profiles/materials or a .toml file "
                        + (f"(default {default_material})" if default_material else "(default: the schema defaults)"))
    parser.add_argument("--prusaslicer-config", metavar="FILE.ini", help="take settings from an exported PrusaSlicer config")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", dest="overrides",
                        help="override a profile setting, e.g. --set print.perimeters=3 (repeatable)")


def add_orient_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--orient", default="auto", metavar="auto|holes-only|keep|THX,THY",
                        help="auto (default): as shipped, unless resting on another face lowers the hole error "
                             "clearly without a taller part, less bed contact or more overhang; holes-only: the "
                             "orientation of least hole error over every direction (the paper's); keep: as in the "
                             "STL; or θx,θy in degrees")


def load_profile_from(args):
    """The Profile of --profile / --material / [--prusaslicer-config] / --set."""
    from gcodegen.profile import load_profile

    return load_profile(args.profile, args.material, args.overrides, prusaslicer_ini=getattr(args, "prusaslicer_config", None))


def analysis_options_for(args, profile, d_max_default: float | None = None):
    """AnalyzeOptions from the analysis flags of plugin.cli and --orient, as `stl2gcode PART.stl` makes them.

    Where the command line gives none, the layer limits and the first layer are the printer's
    (min_layer_height, max_layer_height, first_layer_height), as in plugin.slice_cli; `d_max_default`
    (PrusaSlicer's layer_height, for the post-processor) replaces the printer's maximum, clamped to it.
    """
    from dataclasses import replace

    check_layer_flags(args, profile)
    p = profile.printer
    resolved = argparse.Namespace(**vars(args))
    if resolved.min_layer is None:
        resolved.min_layer = float(p.min_layer_height)
    if resolved.max_layer is None:
        top = float(p.max_layer_height)
        resolved.max_layer = top if d_max_default is None else min(max(float(d_max_default), resolved.min_layer), top)
    if resolved.first_layer is None:
        resolved.first_layer = float(p.first_layer_height)
    return replace(analyze_options_from(resolved), placement=placement_params(profile))


def placement_params(profile):
    """holeopt.placement.PlacementParams from the profile's [orient] section and print.support_angle."""
    from holeopt.placement import PlacementParams

    o = profile["orient"]
    return PlacementParams(
        min_gain=float(o["min_gain"]) / 100.0, tie=float(o["tie"]) / 100.0, max_height_ratio=float(o["max_height_ratio"]),
        min_contact_ratio=float(o["min_contact_ratio"]), max_overhang_ratio=float(o["max_overhang_ratio"]),
        overhang_slack_mm2=float(o["overhang_slack"]), support_angle=float(profile.print.support_angle),
        bed=(*(float(v) for v in profile.printer.bed_size), float(profile.printer.max_height)),
    )


def command_inputs(args) -> dict:
    """The input files a command's arguments name (label -> path), for `holeopt.fileio.check_outputs`."""
    names = (("stl", "PART.stl"), ("model", "--model"), ("gcode", "GCODE"), ("requirements", "--requirements"),
             ("profile", "--profile"), ("material", "--material"), ("prusaslicer_config", "--prusaslicer-config"))
    return {label: getattr(args, attr) for attr, label in names if isinstance(getattr(args, attr, None), str)}


def check_command_outputs(args, outputs: dict) -> None:
    """Refuse, before any work, outputs that cannot be written, that are one of the command's inputs,
    or that are the same file twice (see holeopt.fileio.check_outputs)."""
    from holeopt.fileio import check_outputs

    check_outputs(outputs, command_inputs(args))
