"""Command-line options the commands share: profile, orientation and analysis flags, and how they
become a Profile and AnalyzeOptions (slicing, analyze, report, export-3mf, PrusaSlicer post-processing)."""

from __future__ import annotations

import argparse
import math
import sys
from typing import TYPE_CHECKING

from holeopt.errors import UserError

if TYPE_CHECKING:
    from holeopt.analyze import AnalyzeOptions

DEFAULT_PRINTER = "prusa_mk3s"
DEFAULT_MATERIAL = "pla"


class CommandParser(argparse.ArgumentParser):
    """argparse as stl2gcode's commands use it: `-V/--version`; no abbreviated flags (a typo is never taken
    for another option); every error one line on stderr, exit 2, and a mistyped option gets the closest
    known one (`unknown option --layer-heigth; did you mean --layer-height?`)."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)
        self.add_argument("-V", "--version", action=_VersionAction, help="print the version and exit")

    def parse_args(self, args=None, namespace=None):
        args = list(sys.argv[1:] if args is None else args)
        unknown = self.unknown_options(args)
        if unknown:  # before argparse's own checks, so a typo is not reported as a missing -o
            self.error(unknown_argument_message(unknown, self._option_string_actions))
        namespace, extras = self.parse_known_args(args, namespace)
        if extras:
            self.error(unknown_argument_message(extras, self._option_string_actions))
        return namespace

    def unknown_options(self, args: list[str]) -> list[str]:
        """The tokens of `args` that look like options this parser does not have (values of options, negative
        numbers, `-j4`-style short options with their value and everything after `--` excepted)."""
        known, out, takes_value = self._option_string_actions, [], False
        for token in args:
            if token == "--":
                break
            if takes_value or not token.startswith("-") or token == "-" or self._negative_number_matcher.match(token):
                takes_value = False
                continue
            name = token.split("=", 1)[0]
            if name not in known and not token.startswith("--") and token[:2] in known:
                name = token[:2]  # -j4: the option and its value in one token
            if name not in known:
                out.append(token)
                continue
            takes_value = known[name].nargs != 0 and name == token
        return out

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


class _VersionAction(argparse.Action):
    """Print `stl2gcode X.Y.Z` (package metadata, read only when asked) and exit."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None):
        super().__init__(option_strings=option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        print(f"stl2gcode {package_version()}")
        parser.exit(0)


def package_version() -> str:
    """The installed distribution's version (importlib.metadata), else holeopt.__version__ (a source tree)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("stl2gcode")
    except PackageNotFoundError:
        from holeopt import __version__

        return __version__


def did_you_mean(word: str, known) -> str:
    """'; did you mean X?' for the closest of `known` to `word` (difflib), or ''."""
    import difflib

    close = difflib.get_close_matches(word, sorted(known), n=1, cutoff=0.6)
    return f"; did you mean {close[0]}?" if close else ""


def unknown_argument_message(extras: list[str], option_strings) -> str:
    """The error for arguments a parser did not take: the first unknown option, with the closest known one."""
    option = next((e for e in extras if e.startswith("-") and e != "-"), None)
    if option is None:
        return f"unexpected argument {extras[0]!r}" + (f" (and {len(extras) - 1} more)" if len(extras) > 1 else "")
    name = option.split("=", 1)[0]
    known = [o for o in option_strings if o.startswith("--") == name.startswith("--")]
    return f"unknown option {name}" + did_you_mean(name, known)


def add_analysis_options(parser: argparse.ArgumentParser, layers_from: str = "printer") -> None:
    """The analysis flags. Their defaults are holeopt.analyze.AnalyzeOptions' (the method's); the layer limits
    default to the profile's printer.*_layer_height (`layers_from="printer"`) or, for the post-processor,
    PrusaSlicer's own settings (`"prusaslicer"`). `--help` shows the numbers (`show_resolved_defaults`)."""
    from holeopt.analyze import AnalyzeOptions as A

    parser.add_argument("--requirements", metavar="REQ.toml", help="hole names and importance (TOML)")
    parser.add_argument("--search", choices=("exact", "ga"), default=A.search, help="orientation search (default %(default)s)")
    parser.add_argument("--objective", choices=("flat-aware", "seed"), default=A.objective,
                        help="WVE objective: flat-aware or the paper's eq. 22 as written, seed (default %(default)s)")
    parser.add_argument("--sigma1", type=float, default=A.sigma1, help="weight of the holes in the WVE (default %(default)s)")
    parser.add_argument("--layer-thickness", type=float, default=A.layer_thickness,
                        help="d of the WVE objective, mm (default %(default)s)")
    ps = layers_from == "prusaslicer"
    layer_flag(parser, "--min-layer", "min_layer_height", "minimum layer height, mm",
               "PrusaSlicer's min_layer_height" if ps else None)
    layer_flag(parser, "--max-layer", "max_layer_height", "maximum layer height, mm",
               "PrusaSlicer's layer_height, at most its max_layer_height" if ps else None)
    parser.add_argument("--cusp", type=float, default=None,
                        help="cusp height threshold in holes, mm (default: the profile's print.hole_cusp_height, 0.03 as "
                             f"shipped; the paper's {A.cusp:g} without a profile)")
    layer_flag(parser, "--first-layer", "first_layer_height", "first layer height, mm",
               "PrusaSlicer's first_layer_height" if ps else None, metavar="H")
    parser.add_argument("--rest", choices=("max", "cusp"), default=A.rest,
                        help="layers outside holes: max (the paper) or by the cusp rule on all facets (default %(default)s)")
    parser.add_argument("--seed", type=int, default=A.seed, help="GA random seed (default %(default)s)")


def layer_flag(parser: argparse.ArgumentParser, flag: str, printer_key: str, what: str, source: str | None = None,
               words: str | None = None, **kwargs) -> argparse.Action:
    """A layer-height flag whose default (None) is the profile's printer.`printer_key` (or `source`, said in words);
    `show_resolved_defaults` writes the number into its help. `words`: how the help names the default."""
    where = source or words or f"the printer's printer.{printer_key}"
    action = parser.add_argument(flag, type=float, default=None, help=f"{what} (default: {where})", **kwargs)
    action.printer_default = None if source else printer_key
    return action


def show_resolved_defaults(parser: argparse.ArgumentParser, argv: list[str]) -> None:
    """When `argv` asks for --help: the layer flags' help says the value slicing will use, from the profile
    the other arguments choose (--profile, --material, --load, -s), e.g. "(default: the printer's
    printer.min_layer_height: 0.07 mm on Original Prusa i3 MK3S)". A profile that does not load leaves
    the words alone (the run itself reports the error)."""
    if not any(a in ("-h", "--help") for a in argv):
        return
    actions = [a for a in parser._actions if getattr(a, "printer_default", None)]
    if not actions or "--profile" not in parser._option_string_actions:
        return
    profile, min_layer = _help_profile(parser, argv)
    if profile is None:
        return
    for action in actions:
        key = action.printer_default
        value = float(profile.printer[key]) if key != "min_layer_height" or min_layer is None else min_layer
        got = "from --min-layer" if key == "min_layer_height" and min_layer is not None else f"on {profile.printer.name}"
        if action.help.endswith(")"):
            action.help = action.help[:-1] + f": {value:g} mm {got})".replace("%", "%%")


def _help_profile(parser: argparse.ArgumentParser, argv: list[str]):
    """(the Profile argv's profile flags choose, or None if it does not load; --min-layer if given)."""
    pre = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    pre.add_argument("--profile", default=parser._option_string_actions["--profile"].default)
    pre.add_argument("--material", default=parser._option_string_actions["--material"].default)
    pre.add_argument("--prusaslicer-config", "--load", default=None)
    pre.add_argument("-s", "--set", action="append", default=[], dest="overrides")
    pre.add_argument("--min-layer", type=float, default=None)
    known, _ = pre.parse_known_args([a for a in argv if a not in ("-h", "--help")])
    try:
        return load_profile_from(known), known.min_layer
    except (UserError, OSError):
        return None, None


def analyze_options_from(args) -> AnalyzeOptions:
    """AnalyzeOptions from resolved analysis flags (--min-layer and --max-layer set: see `analysis_options_for`)."""
    from holeopt.analyze import AnalyzeOptions

    cusp = A.cusp if getattr(args, "cusp", None) is None else args.cusp
    for name in ("sigma1", "layer_thickness", "cusp"):
        value = cusp if name == "cusp" else getattr(args, name)
        if not (value > 0 and math.isfinite(value)) or (name == "sigma1" and value > 1):
            raise UserError(f"--{name.replace('_', '-')} {value}: must be " + ("in (0, 1]" if name == "sigma1" else "positive"))
    check_layer_flags(args)
    d_min, d_max = args.min_layer, args.max_layer
    if not 0 < d_min <= d_max:
        raise UserError(f"--min-layer {d_min} / --max-layer {d_max}: need 0 < min ≤ max")
    policy, fixed = parse_orient(getattr(args, "orient", "auto"))
    return AnalyzeOptions(
        requirements=args.requirements, search=args.search, objective=args.objective, sigma1=args.sigma1,
        layer_thickness=args.layer_thickness, d_min=d_min, d_max=d_max, cusp=cusp,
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
    """--profile PRINTER, --material, --prusaslicer-config/--load FILE.ini, -s/--set SECTION.KEY=VALUE
    (repeatable; dest `overrides`)."""
    parser.add_argument("--profile", default=default_printer, metavar="PRINTER",
                        help="printer profile: a name in profiles/printers or a .toml file "
                        + (f"(default {default_printer})" if default_printer else "(default: the schema defaults)"))
    parser.add_argument("--material", default=default_material,
                        help="material profile: a name in profiles/materials or a .toml file "
                        + (f"(default {default_material})" if default_material else "(default: the schema defaults)"))
    parser.add_argument("--prusaslicer-config", "--load", metavar="FILE.ini", dest="prusaslicer_config",
                        help="take settings from an exported PrusaSlicer config (--load as in PrusaSlicer)")
    parser.add_argument("-s", "--set", action="append", default=[], metavar="SECTION.KEY=VALUE", dest="overrides",
                        help="override a profile setting, e.g. -s print.perimeters=3 or -s perimeters=3 "
                             "(repeatable; -s as in CuraEngine)")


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
    if getattr(resolved, "cusp", None) is None:
        resolved.cusp = float(profile.print.hole_cusp_height)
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
