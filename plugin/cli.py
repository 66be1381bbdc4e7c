"""The `stl2gcode` command.

    stl2gcode PART.stl -o OUT.gcode [options]      slice (holes → orientation → layers → G-code)
    stl2gcode analyze PART.stl [options]           holes, weights, orientation, layer table
    stl2gcode weights MATRIX.json                  TFN-AHP weights of a judgment matrix
    stl2gcode estimate FILE.gcode                  build time of any Marlin-style G-code
    stl2gcode twin FILE.gcode --summary RUN.json   virtual print and measured hole fidelity
    stl2gcode export-3mf PART.stl -o PART.3mf      PrusaSlicer project with our orientation and layer table
    stl2gcode report PART.stl [-o DIR]             HTML report: holes, WVE landscape, layers, cusps, virtual prints
    stl2gcode install-cura-plugin                  install the Cura 4.13 / 5.x plugin

    stl2gcode --version                            the version (also -V)

User errors print one line on stderr and exit 2; `--debug` shows tracebacks. A mistyped option or
subcommand gets the closest known one ("did you mean"); `--help` shows the layer heights the chosen
printer profile gives (`stl2gcode --profile ender3 --help`).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

from holeopt.errors import UserError
from plugin.options import (CommandParser, add_analysis_options, add_orient_argument, add_profile_arguments, did_you_mean,
                            show_resolved_defaults)

SUBCOMMANDS = ("analyze", "weights", "estimate", "twin", "export-3mf", "report", "install-cura-plugin")


def build_parser(command: str) -> argparse.ArgumentParser:
    parser = CommandParser(prog=f"stl2gcode {command}".strip())
    parser.add_argument("--debug", action="store_true", help="show tracebacks")
    if command == "analyze":
        parser.add_argument("stl", metavar="PART.stl")
        add_profile_arguments(parser)  # the layer limits and the bed are the printer's, as slicing uses them
        add_analysis_options(parser)
        add_orient_argument(parser)
        parser.add_argument("--json", metavar="OUT.json", help="write the analysis as JSON")
    elif command == "weights":
        parser.add_argument("matrix", metavar="MATRIX.json", help="n×n list of [a, b, c] TFN judgments")
    elif command == "estimate":
        parser.add_argument("gcode", metavar="FILE.gcode")
        parser.add_argument("--profile", default=None, help="printer profile for limits the G-code does not set")
        parser.add_argument("--json", action="store_true", help="print JSON")
    elif command == "twin":
        from twin import add_arguments

        add_arguments(parser)
    elif command == "export-3mf":
        from plugin.prusaslicer.threemf import add_arguments

        add_arguments(parser)
    elif command == "report":
        from plugin.report import add_arguments

        add_arguments(parser)
    elif command == "install-cura-plugin":
        from plugin.cura_install import add_arguments

        add_arguments(parser)
    return parser


def run_analyze(args) -> int:
    from holeopt.analyze import analyze, format_report, to_json
    from holeopt.fileio import atomic_write_text
    from holeopt.mesh import load_stl

    from plugin.options import analysis_options_for, check_command_outputs, load_profile_from

    check_command_outputs(args, {"--json": args.json})
    options = analysis_options_for(args, load_profile_from(args))
    mesh = load_stl(args.stl)
    result = analyze(mesh, options)
    print(format_report(result))
    if args.json:
        atomic_write_text(args.json, json.dumps(to_json(result), indent=1) + "\n")
        print(f"\nwrote {args.json}")
    return 0


def run_weights(args) -> int:
    from holeopt.weights import weights_report

    print(json.dumps(weights_report(args.matrix), indent=1))
    return 0


def run_estimate(args) -> int:
    from gcodegen.estimate import estimate_command

    print(estimate_command(args.gcode, profile=args.profile, as_json=args.json))
    return 0


def run_twin(args) -> int:
    from twin import run_twin as run

    return run(args)


def run_export_3mf(args) -> int:
    from plugin.prusaslicer.threemf import run_export_3mf as run

    return run(args)


def run_report(args) -> int:
    from plugin.report import run_report as run

    return run(args)


def run_install_cura_plugin(args) -> int:
    from plugin.cura_install import run_install

    return run_install(args)


RUNNERS = {
    "analyze": run_analyze,
    "weights": run_weights,
    "estimate": run_estimate,
    "twin": run_twin,
    "export-3mf": run_export_3mf,
    "report": run_report,
    "install-cura-plugin": run_install_cura_plugin,
}


def mistyped_command(word: str) -> str:
    """'; did you mean SUBCOMMAND?' when `word` (the first argument) is no file and close to a subcommand, else ''."""
    if word.startswith("-") or os.path.exists(word):
        return ""
    return did_you_mean(word, SUBCOMMANDS)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    command = argv[0] if argv and argv[0] in SUBCOMMANDS else ""
    if command:
        argv = argv[1:]
    elif argv and mistyped_command(argv[0]):
        print(f"stl2gcode: error: unknown command {argv[0]}{mistyped_command(argv[0])}", file=sys.stderr)
        return 2
    if not command:
        from plugin.slice_cli import build_slice_parser, run_slice

        parser, runner = build_slice_parser(), run_slice
    else:
        parser, runner = build_parser(command), RUNNERS[command]
    show_resolved_defaults(parser, argv)
    args = parser.parse_args(argv)
    try:
        code = runner(args)
        sys.stdout.flush()  # a closed pipe shows here, not in the interpreter's exit
        return code
    except BrokenPipeError:
        # the reader went away (`stl2gcode estimate FILE | head`): no traceback, and none at exit either
        try:
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        except (OSError, ValueError):
            pass
        print("stl2gcode: error: standard output was closed before the end (broken pipe); the output is incomplete",
              file=sys.stderr)
        return 2
    except RecursionError:
        print("stl2gcode: error: the input is nested too deeply to read; check the file", file=sys.stderr)
        if args.debug:
            raise
        return 2
    except MemoryError:
        print("stl2gcode: error: out of memory; try a smaller mesh or STL2GCODE_JOBS=1", file=sys.stderr)
        if args.debug:
            raise
        return 2
    except UserError as exc:
        print(f"stl2gcode: error: {exc}", file=sys.stderr)
        if args.debug:
            raise
        return 2
    except KeyboardInterrupt:
        print("stl2gcode: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a bug of ours: still one line unless --debug
        if args.debug:
            raise
        print(f"stl2gcode: internal error: {type(exc).__name__}: {exc} (rerun with --debug and report it)", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
