"""The `stl2gcode` command line as users meet it: --version, -s and --load (CuraEngine's and PrusaSlicer's
flags), "did you mean" for mistyped options and subcommands, --summary -, --help showing the layer heights
slicing uses, and one orientation choice (the build-time tie-break) through every front door."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

import pytest

pytest.importorskip("manifold3d")

from holeopt.mesh import save_stl
from plugin.cli import SUBCOMMANDS, main
from tests.conftest import REPO
from tests.fixtures.parts import TO_X, box, cylinder, subtract, to_triangles

INI = REPO / "tests" / "fixtures" / "prusaslicer_mk3s.ini"
#: 0.2 mm layers keep every slicing run of these tests to a second or two
QUICK = ["--min-layer", "0.2", "--max-layer", "0.2"]
EXE = Path(sys.executable).parent / "stl2gcode"


@pytest.fixture(scope="module")
def notched_cube(tmp_path_factory):
    """A 20 mm cube with a Ø8 hole along X and a notch along one top edge: its ±X sides are equally good
    for the hole, and the side placement analyze ranks first (θy = 270°) is the slower to print, so the
    build-time tie-break turns it over (θy = 90°)."""
    part = subtract(box((0, 0, 0), (20, 20, 20)), [cylinder((-1, 10, 10), TO_X, 4.0, 22, 64), box((16, -1, 16), (21, 21, 21))])
    path = tmp_path_factory.mktemp("cli") / "notched.stl"
    save_stl(path, to_triangles(part))
    return path


def run(argv, capsys):
    """(exit code, stdout, stderr) of `stl2gcode argv` in this process (argparse exits included)."""
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


def slice_summary(stl, tmp_path, *extra, name="p") -> tuple[dict, bytes]:
    out, summary = tmp_path / f"{name}.gcode", tmp_path / f"{name}.json"
    assert main([str(stl), "-o", str(out), "--summary", str(summary), *map(str, extra)]) == 0
    return json.loads(summary.read_text()), out.read_bytes()


def slice_gcode(stl, tmp_path, *extra, name="p") -> bytes:
    """The G-code alone (no --summary: its digital twin of every hole is a third of a slicing run)."""
    out = tmp_path / f"{name}.gcode"
    assert main([str(stl), "-o", str(out), *map(str, extra)]) == 0
    return out.read_bytes()


@pytest.fixture(scope="module")
def quick_slice(notched_cube, tmp_path_factory) -> tuple[dict, bytes]:
    """(summary, G-code) of the notched cube sliced with QUICK, which several tests compare against."""
    return slice_summary(notched_cube, tmp_path_factory.mktemp("quick"), *QUICK)


def test_version_from_the_package_metadata(capsys):
    for argv in (["--version"], ["-V"], ["analyze", "--version"], ["report", "-V"]):
        code, out, _ = run(argv, capsys)
        assert code == 0 and out == f"stl2gcode {version('stl2gcode')}\n"
    proc = subprocess.run([str(EXE), "--version"], capture_output=True, text=True, check=True) if EXE.exists() else None
    if proc is not None:  # the console script a user runs
        assert proc.stdout.strip() == f"stl2gcode {version('stl2gcode')}"


def test_mistyped_option_gets_the_closest_one(notched_cube, tmp_path, capsys):
    code, out, err = run([notched_cube, "-o", tmp_path / "x.gcode", "--layer-heigth", "0.2"], capsys)
    assert code == 2 and out == ""
    assert err == "stl2gcode: error: unknown option --layer-heigth; did you mean --layer-height?\n"
    # an abbreviation is not taken for the option it starts (argparse would slice with --orient keep)
    code, _, err = run([notched_cube, "-o", tmp_path / "x.gcode", "--orien", "keep"], capsys)
    assert code == 2 and err == "stl2gcode: error: unknown option --orien; did you mean --orient?\n"
    # the typo is reported even where a required option is missing too, and as --opt=value
    code, _, err = run(["export-3mf", notched_cube, "--suport=none"], capsys)  # export-3mf has no --support
    assert code == 2 and len(err.splitlines()) == 1 and err.startswith("stl2gcode export-3mf: error: unknown option --suport")
    code, _, err = run(["export-3mf", notched_cube, "--profiel=ender3"], capsys)
    assert err == "stl2gcode export-3mf: error: unknown option --profiel; did you mean --profile?\n"
    assert not (tmp_path / "x.gcode").exists()


@pytest.mark.parametrize("command", SUBCOMMANDS)
def test_every_subcommand_suggests_its_own_options(command, capsys):
    code, _, err = run([command, "x", "--debgu"], capsys)
    assert code == 2 and err == f"stl2gcode {command}: error: unknown option --debgu; did you mean --debug?\n"
    code, out, _ = run([command, "--help"], capsys)
    assert code == 0 and f"usage: stl2gcode {command}" in out


def test_mistyped_subcommand(tmp_path, capsys):
    code, out, err = run(["analyse", "part.stl"], capsys)
    assert code == 2 and out == "" and err == "stl2gcode: error: unknown command analyse; did you mean analyze?\n"
    code, _, err = run(["export3mf", "part.stl", "-o", "p.3mf"], capsys)
    assert err == "stl2gcode: error: unknown command export3mf; did you mean export-3mf?\n"
    # a file of that name is a part to slice, not a subcommand
    (tmp_path / "analyse").write_text("not an stl")
    code, _, err = run([tmp_path / "analyse", "-o", tmp_path / "x.gcode"], capsys)
    assert code == 2 and "unknown command" not in err


def test_dash_s_is_set_and_load_is_prusaslicer_config(notched_cube, quick_slice, tmp_path):
    _, plain_gcode = quick_slice
    with_set = slice_gcode(notched_cube, tmp_path, *QUICK, "--set", "print.perimeters=4", name="set")
    with_s = slice_gcode(notched_cube, tmp_path, *QUICK, "-s", "perimeters=4", name="s")
    assert with_s == with_set != plain_gcode
    with_config = slice_gcode(notched_cube, tmp_path, *QUICK, "--prusaslicer-config", INI, name="config")
    with_load = slice_gcode(notched_cube, tmp_path, *QUICK, "--load", INI, name="load")
    assert with_load == with_config != plain_gcode


def test_summary_to_stdout(notched_cube, tmp_path, capsys):
    code, out, err = run([notched_cube, "-o", tmp_path / "a.gcode", "--summary", "-", *QUICK], capsys)
    assert code == 0
    doc = json.loads(out)  # standard output is the JSON alone
    assert "orientation choice" in err and "wrote" in err
    filed, gcode = slice_summary(notched_cube, tmp_path, *QUICK, name="a")
    assert doc == filed and (tmp_path / "a.gcode").read_bytes() == gcode
    assert not (tmp_path / "-").exists()
    capsys.readouterr()
    code, out, err = run([notched_cube, "-o", "-", "--summary", "-"], capsys)
    assert code == 2 and out == "" and "both would go to standard output" in err


LAYER_FLAGS = ("--min-layer", "--max-layer", "--first-layer", "--layer-height")


def _help_layers(argv, capsys, flags=LAYER_FLAGS) -> dict:
    """{flag: the number --help gives as its default} for the layer flags."""
    code, out, _ = run([*argv, "--help"], capsys)
    assert code == 0
    text = " ".join(out.split())
    found = {flag: float(m.group(1)) for flag in flags
             if (m := re.search(re.escape(flag) + r" \S+ [^()]*\(default: [^)]*?: ([0-9.]+) mm", text))}
    assert set(found) == set(flags), out
    return found


@pytest.mark.parametrize("printer", ["prusa_mk3s", "ender3"])
def test_help_shows_the_layer_heights_slicing_uses(printer, notched_cube, tmp_path, capsys):
    shown = _help_layers(["--profile", printer], capsys)
    doc, _ = slice_summary(notched_cube, tmp_path, "--profile", printer, "--orient", "keep")
    lay = doc["layers"]
    assert shown["--min-layer"] == lay["d_min"] == shown["--layer-height"]
    assert shown["--max-layer"] == lay["d_max"]
    assert shown["--first-layer"] == pytest.approx(lay["table"][0][0])  # the first layer's top
    uniform = slice_gcode(notched_cube, tmp_path, "--profile", printer, "--orient", "keep", "--layers", "uniform", name="u")
    heights = [float(h) for h in re.findall(r"^;HEIGHT:([0-9.]+)$", uniform.decode(), re.M)]
    assert len(heights) > 100 and max(set(heights), key=heights.count) == shown["--layer-height"]
    # analyze analyses with the same limits, and says so in its help
    code, _, _ = run(["analyze", notched_cube, "--profile", printer, "--orient", "keep", "--json", tmp_path / "a.json"], capsys)
    assert code == 0
    assert json.loads((tmp_path / "a.json").read_text())["layers"]["d_min"] == lay["d_min"]
    assert _help_layers(["analyze", "--profile", printer], capsys, LAYER_FLAGS[:3])["--min-layer"] == lay["d_min"]


def test_help_follows_min_layer_and_set(capsys):
    assert _help_layers(["--min-layer", "0.12"], capsys)["--layer-height"] == 0.12
    assert _help_layers(["-s", "printer.max_layer_height=0.22"], capsys)["--max-layer"] == 0.22


def test_one_orientation_choice_through_every_front_door(notched_cube, quick_slice, tmp_path, capsys):
    """slice, report, export-3mf and the PrusaSlicer post-processor all print the orientation the build-time
    tie-break chooses — here not the placement analyze ranks first."""
    from plugin.prusaslicer import postprocess

    doc, gcode = quick_slice
    o = doc["orientation"]
    chosen = [c for c in o["candidates"] if c["chosen"]]
    assert len(o["candidates"]) == 2 and len(chosen) == 1 and not o["candidates"][0]["chosen"]
    angles = (o["theta_x"], o["theta_y"])
    assert angles == (chosen[0]["theta_x"], chosen[0]["theta_y"]) == (0.0, 90.0)
    header = f"theta_x={angles[0]:.3f} theta_y={angles[1]:.3f}"
    assert header in gcode.decode()

    code, out, _ = run(["export-3mf", notched_cube, "-o", tmp_path / "p.3mf", *QUICK], capsys)
    assert code == 0 and f"θx = {angles[0]:.2f}°, θy = {angles[1]:.2f}°" in out
    assert f"orientation choice: {o['choice_reason']}" in out

    code, _, _ = run(["report", notched_cube, "-o", tmp_path / "report", *QUICK, "--layer-height", "0.2"], capsys)
    report = json.loads((tmp_path / "report" / "report.json").read_text())["orientation"]
    assert code == 0 and (report["theta_x"], report["theta_y"]) == angles and report["reason"] == o["choice_reason"]

    ps_gcode = tmp_path / "ps.gcode"
    ps_gcode.write_text("; generated by PrusaSlicer 2.5.0\nG28\n")
    env = {"SLIC3R_LAYER_HEIGHT": "0.2", "SLIC3R_MIN_LAYER_HEIGHT": "0.2"}
    assert postprocess.main(["--profile", "prusa_mk3s", "--material", "pla", "--model", str(notched_cube), str(ps_gcode)],
                            env) == 0
    assert header in ps_gcode.read_text()
