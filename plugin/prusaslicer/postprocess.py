"""`stl2gcode-postprocess`: a PrusaSlicer post-processing script that replaces PrusaSlicer's G-code by ours.

In PrusaSlicer (Print Settings → Output options → Post-processing scripts), one line:

    /path/to/venv/bin/stl2gcode-postprocess --model /path/to/PART.stl

How PrusaSlicer runs it (src/libslic3r/GCode/PostProcessor.cpp, 2.5): each line of `post_process` is
run by the user's shell (`$SHELL -c`, else /bin/sh) with the G-code path appended, single-quoted, as the
last argument — so quote paths with spaces the shell way. Every setting of the print is in the
environment as SLIC3R_<KEY> (the key upper-cased, the value serialized as in a PrusaSlicer .ini:
strings C-escaped, vectors comma-separated, percentages with '%'), plus SLIC3R_PP_HOST ("File", …) and
SLIC3R_PP_OUTPUT_NAME (the final file name; the G-code given may be a temporary copy, e.g. NAME.gcode.pp,
so the script never relies on the name it is given). A non-zero exit makes PrusaSlicer report the script's
stderr and fail the export (the GUI drops its copy; the CLI exits 1 and keeps its own G-code).

What this script does: the SLIC3R_* variables are PrusaSlicer's settings ({key: value as in an .ini}),
mapped by `gcodegen.profile.map_prusaslicer_settings` (one mapping of PrusaSlicer's settings, shared with
`--prusaslicer-config`; no settings file is written in between, so a free-text value with a line break of
any kind stays inside its own setting) on top of --profile/--material (default: the schema defaults) and
under --set (`--set printer.flavor=marlin2` also replaces a gcode_flavor we do not map, like reprap).
Infill patterns and seams we do not have are replaced by the closest of ours, with a warning.

Start and end G-code: PrusaSlicer's templates are evaluated with our print's values (the common subset of
its macro language, gcodegen.macros) — our orientation changes the print's footprint and height, which the
stock templates use (G80 mesh area, the final lift above max_layer_z). A template outside that subset is
replaced by PrusaSlicer's own expansion of it, read from the G-code it hands over (`prusaslicer_blocks`),
with a warning; the end block only while our print is no taller than PrusaSlicer's (else a clear error:
its lift would end below our part's top). The part is then analysed
and sliced by our pipeline (`slice_file`) into a temp file beside the G-code, which replaces PrusaSlicer's
file in one rename. PrusaSlicer's layer_height is the analysis's d_max (the height of the part away from
the holes), clamped to its max_layer_height, unless --max-layer is given.

On any failure PrusaSlicer's file is left untouched and the script exits non-zero with one line on stderr.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import tempfile
from collections.abc import Mapping

from holeopt.errors import UserError

PROG = "stl2gcode-postprocess"
ENV_PREFIX = "SLIC3R_"
#: variables PrusaSlicer adds that are not print settings
NOT_SETTINGS = ("SLIC3R_PP_HOST", "SLIC3R_PP_OUTPUT_NAME")

#: PrusaSlicer infill patterns we do not have -> the closest of ours (gcodegen.infill.PATTERNS)
INFILL_FALLBACK = {
    "alignedrectilinear": "rectilinear",
    "line": "rectilinear",
    "concentric": "rectilinear",
    "stars": "triangles",
    "cubic": "triangles",
    "adaptivecubic": "triangles",
    "supportcubic": "triangles",
    "honeycomb": "grid",
    "3dhoneycomb": "gyroid",
    "lightning": "rectilinear",
    "hilbertcurve": "rectilinear",
    "archimedeanchords": "rectilinear",
    "octagramspiral": "rectilinear",
}
#: PrusaSlicer seam positions we do not have -> ours (gcodegen.regions.SEAMS)
SEAM_FALLBACK = {"random": "aligned"}


def settings_from_environment(environ: Mapping[str, str]) -> dict[str, str]:
    """{PrusaSlicer key: serialized value} from SLIC3R_* variables (SLIC3R_FIRST_LAYER_HEIGHT → first_layer_height).

    PrusaSlicer keys are lower-case, so lower-casing the variable name gives the key back exactly.
    """
    out = {}
    for name, value in environ.items():
        if name.startswith(ENV_PREFIX) and name not in NOT_SETTINGS:
            key = name[len(ENV_PREFIX):].lower()
            if re.fullmatch(r"[a-z0-9_]+", key):
                out[key] = value
    return dict(sorted(out.items()))


def settings_as_ini(settings: Mapping[str, str]) -> str:
    """The settings as PrusaSlicer .ini text (the form `read_prusaslicer_ini` reads)."""
    lines = ["# PrusaSlicer settings from the SLIC3R_* environment of a post-processing script"]
    for key, value in settings.items():
        # PrusaSlicer escapes newlines in every value it serializes; a raw one would end the line
        if "\n" in value or "\r" in value:  # not from PrusaSlicer, which escapes every value: take it as plain text
            value = value.replace("\\", "\\\\").replace("\r", "\\r").replace("\n", "\\n")
        lines.append(f"{key} = {value}")
    return "\n".join(lines) + "\n"


def _fallback_overrides(mapped: Mapping[str, Mapping]) -> tuple[list[str], list[str]]:
    """--set overrides for PrusaSlicer values our pipeline cannot print, and a warning for each."""
    overrides, warnings = [], []
    pr = mapped.get("print", {})
    try:
        from gcodegen.infill import PATTERNS
        from gcodegen.regions import SEAMS
    except Exception:  # pragma: no cover - pipeline modules not there: leave the values alone
        return overrides, warnings
    pattern = pr.get("infill_pattern")
    if pattern is not None and pattern not in PATTERNS:
        ours = INFILL_FALLBACK.get(pattern, "rectilinear")
        overrides.append(f'print.infill_pattern="{ours}"')
        warnings.append(f"PrusaSlicer fill_pattern = {pattern} is not one of stl2gcode's; printing {ours} infill")
    seam = pr.get("seam")
    if seam is not None and seam not in SEAMS:
        ours = SEAM_FALLBACK.get(seam, "aligned")
        overrides.append(f'print.seam="{ours}"')
        warnings.append(f"PrusaSlicer seam_position = {seam} is not one of stl2gcode's; using {ours}")
    return overrides, warnings


def profile_from_environment(environ: Mapping[str, str], printer: str | None, material: str | None, overrides=(),
                             gcode_text: str | None = None):
    """(Profile, PrusaSlicer settings, warnings): --profile/--material (schema defaults when None) ←
    PrusaSlicer's settings from `environ` ← `overrides`. `gcode_text`: PrusaSlicer's G-code, whose
    expanded start/end blocks replace templates outside our macro subset (see the module docstring)."""
    profile, settings, warnings, _ = _profile_and_end_height(environ, printer, material, overrides, gcode_text)
    return profile, settings, warnings


def _profile_and_end_height(environ, printer, material, overrides, gcode_text):
    """profile_from_environment, and the height PrusaSlicer's expanded end block was made for (None when
    the end template is ours to evaluate)."""
    from gcodegen.profile import load_profile, map_prusaslicer_settings

    settings = settings_from_environment(environ)
    if not settings:
        raise UserError("no SLIC3R_* settings in the environment: run this as a PrusaSlicer post-processing script "
                        "(Print Settings → Output options → Post-processing scripts)")
    if any(re.match(r"\s*(printer\.)?flavor\s*=", o) for o in overrides):
        # --set printer.flavor=… is how to print for a PrusaSlicer flavour we do not map (reprap, …)
        settings.pop("gcode_flavor", None)
    blocks, warnings, end_height = _template_fallbacks(settings, gcode_text)
    source = "PrusaSlicer's settings (SLIC3R_* environment)"
    mapped = map_prusaslicer_settings(settings, source)
    fixes, fix_warnings = _fallback_overrides(mapped)
    with tempfile.TemporaryDirectory(prefix="stl2gcode-pp-") as tmp:
        empty = os.path.join(tmp, "defaults.toml")
        open(empty, "w").close()
        profile = load_profile(printer or empty, material or empty, list(fixes) + blocks + list(overrides),
                               prusaslicer_settings=settings, prusaslicer_source=source)
    return profile, settings, fix_warnings + warnings, end_height


def _template_fallbacks(settings: dict, gcode_text: str | None) -> tuple[list[str], list[str], float | None]:
    """For start_gcode / end_gcode templates outside our macro subset: --set overrides holding
    PrusaSlicer's expansion of them (the keys are removed from `settings`), warnings, and the print
    height the expanded end block was made for (None when the end template is ours to evaluate)."""
    from gcodegen.profile import _ini_string, convert_prusaslicer_template, toml_literal

    overrides: list[str] = []
    warnings: list[str] = []
    end_height = None
    blocks = None
    for key in ("start_gcode", "end_gcode"):
        if key not in settings:
            continue
        try:
            convert_prusaslicer_template(_ini_string(settings[key]), settings, f"PrusaSlicer {key}")
            continue
        except UserError as exc:
            reason = str(exc)
        if blocks is None:
            blocks = prusaslicer_blocks(gcode_text) if gcode_text is not None else {}
        if key not in blocks:
            raise UserError(f"{reason}; and PrusaSlicer's own {key} block was not found in its G-code to use instead")
        settings.pop(key)
        literal = blocks[key].replace("{", "{{").replace("}", "}}")
        overrides.append(f"printer.{key}={toml_literal(literal)}")
        warnings.append(f"{reason}: PrusaSlicer's own expansion of {key} is used")
        if key == "end_gcode":
            end_height = blocks.get("height")
    return overrides, warnings, end_height


#: the lines PrusaSlicer writes right after the start G-code (GCodeWriter::preamble) or at the first layer
_PREAMBLE = ("G21 ; set units to millimeters", "G90 ; use absolute coordinates", "M82 ; use absolute distances",
             "M83 ; use relative distances", ";LAYER_CHANGE")
#: PrusaSlicer's own wait for the hotend after a start G-code that does not heat (not part of the template)
_PS_WAIT = re.compile(r"^(M109 S\d+(\.\d+)? ; set temperature and wait for it to be reached|M116( P\d+)?( ;.*)?)$")


def prusaslicer_blocks(gcode_text: str) -> dict:
    """PrusaSlicer's expanded start and end G-code in its G-code (2.5 layout): {"start_gcode": text,
    "end_gcode": text, "height": last layer z (None if unknown)}, with the keys found.

    The start block follows the first ';TYPE:Custom' up to PrusaSlicer's preamble (G21 / G90 / M82 or
    M83), less PrusaSlicer's own trailing M109 wait; the end block follows the last ';TYPE:Custom' up to
    the '; filament used' statistics (it holds the filament end G-code and then the printer's).
    """
    lines = [line.rstrip("\r") for line in gcode_text.split("\n")]
    out: dict = {}
    customs = [i for i, line in enumerate(lines) if line == ";TYPE:Custom"]
    if not customs:
        return out
    first = customs[0]
    preamble = next((i for i in range(first + 1, len(lines)) if lines[i].startswith(_PREAMBLE)), None)
    if preamble is None:
        return out
    start = lines[first + 1 : preamble]
    while start and _PS_WAIT.match(start[-1]):
        start.pop()
    out["start_gcode"] = "\n".join(start)
    stats = next((i for i in range(preamble, len(lines)) if lines[i].startswith("; filament used [mm] =")), None)
    last = max((i for i in customs if preamble < i < (stats if stats is not None else -1)), default=None)
    if stats is not None and last is not None:
        out["end_gcode"] = "\n".join(lines[last + 1 : stats])
        zs = [line[3:] for line in lines[preamble:last] if line.startswith(";Z:")]
        try:
            out["height"] = float(zs[-1]) if zs else None
        except ValueError:
            out["height"] = None
    return out


def _print_height(summary) -> float | None:
    """The top of our print's last layer, from slice_file's summary."""
    try:
        return float(summary["layers"]["table"][-1][0])
    except (KeyError, IndexError, TypeError, ValueError):
        return None


def _layer_height(settings: Mapping[str, str]) -> float | None:
    try:
        value = float(settings.get("layer_height", "").strip())
    except ValueError:
        return None
    return value if value > 0 else None


def pipeline_slice_file():
    """Our `slice_file(stl_path, out_path, profile, analyze_options) -> dict`, as `stl2gcode PART.stl` uses it."""
    from plugin.slice_cli import slice_file

    return slice_file


def build_parser() -> argparse.ArgumentParser:
    from plugin.options import CommandParser, add_analysis_options, add_orient_argument, add_profile_arguments

    parser = CommandParser(
        prog=PROG,
        description="PrusaSlicer post-processing script: replace PrusaSlicer's G-code by stl2gcode's hole-aware G-code "
        "of the same part, with PrusaSlicer's settings.",
    )
    parser.add_argument("--model", required=True, metavar="PART.stl", help="the part PrusaSlicer sliced (absolute path)")
    parser.add_argument("gcode", nargs="?", metavar="GCODE", help="the G-code file (PrusaSlicer appends it)")
    parser.add_argument("--debug", action="store_true", help="show tracebacks")
    add_profile_arguments(parser, default_printer=None, default_material=None)
    add_orient_argument(parser)
    add_analysis_options(parser, layers_from="prusaslicer")
    return parser


def run(args, environ: Mapping[str, str]) -> dict:
    """Replace args.gcode by our G-code. Returns {"summary": the pipeline's summary, "warnings": [...]}
    (settings we had to substitute). Raises UserError on bad input; the G-code is then untouched."""
    from plugin.options import analysis_options_for

    gcode = args.gcode
    if not gcode:
        raise UserError("no G-code file given: PrusaSlicer appends it; run as `stl2gcode-postprocess --model PART.stl FILE.gcode`")
    if not os.path.isfile(gcode):
        raise UserError(f"{gcode}: G-code file not found")
    if not os.path.isfile(args.model):
        raise UserError(f"--model {args.model}: no such file; give the absolute path of the STL PrusaSlicer is slicing")
    slice_file = pipeline_slice_file()

    folder = os.path.dirname(os.path.abspath(gcode))
    from holeopt.fileio import check_outputs, read_input

    check_outputs({"GCODE": gcode}, {"--model": args.model})
    data = read_input(gcode, "PrusaSlicer's G-code")
    if data.startswith(b"GCDE"):
        raise UserError(f"{gcode}: PrusaSlicer wrote binary G-code; turn off Printer Settings → General → Binary G-code")
    profile, settings, warnings, end_height = _profile_and_end_height(
        environ, args.profile, args.material, args.overrides, data.decode("utf-8", errors="replace"))
    options = analysis_options_for(args, profile, d_max_default=_layer_height(settings))

    fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(gcode) + ".", suffix=".stl2gcode.tmp", dir=folder)
    os.close(fd)
    try:
        summary = slice_file(args.model, tmp, profile, options)
        if not os.path.isfile(tmp) or os.path.getsize(tmp) == 0:
            raise RuntimeError("the pipeline wrote no G-code")
        ours = _print_height(summary)
        if end_height is not None and (ours is None or ours > end_height + 1e-3):
            raise UserError(
                f"PrusaSlicer's end G-code was expanded for a print {end_height:g} mm tall, but ours is "
                f"{'taller' if ours is None else f'{ours:g} mm'} (reoriented): its final moves would end below the "
                "part's top; use an end G-code within stl2gcode's macro subset (profiles/README.md)")
        try:
            os.chmod(tmp, os.stat(gcode).st_mode & 0o7777)
        except OSError:
            pass
        os.replace(tmp, gcode)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    mesh_warnings = summary.get("input", {}).get("warnings", []) if isinstance(summary, dict) else []
    return {"summary": summary if isinstance(summary, dict) else {},
            "warnings": warnings + [f"{args.model}: {w}" for w in mesh_warnings]}


def main(argv: list[str] | None = None, environ: Mapping[str, str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    environ = os.environ if environ is None else environ
    parser = build_parser()
    args = parser.parse_args(argv)
    target = environ.get("SLIC3R_PP_OUTPUT_NAME") or args.gcode or "the G-code"
    try:
        result = run(args, environ)
    except UserError as exc:
        print(f"{PROG}: error: {exc} (PrusaSlicer's G-code for {target} is unchanged)", file=sys.stderr)
        if args.debug:
            raise
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted (PrusaSlicer's G-code is unchanged)", file=sys.stderr)
        return 130
    except Exception as exc:  # a bug of ours: still one line unless --debug
        if args.debug:
            raise
        message = str(exc).replace("\n", " ")
        print(f"{PROG}: internal error: {type(exc).__name__}: {message} (PrusaSlicer's G-code for {target} is unchanged; "
              f"rerun with --debug and report it)", file=sys.stderr)
        return 1
    # PrusaSlicer shows a script's stderr only when it fails: on failure the one error line stands alone
    for warning in result["warnings"]:
        print(f"{PROG}: warning: {warning}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
