"""End to end: `stl2gcode PART.stl -o OUT.gcode` on fixtures and real parts, read back independently."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("manifold3d")
gcodeparser = pytest.importorskip("gcodeparser")

from holeopt.mesh import save_stl
from plugin.cli import main
from tests.conftest import model_params
from tests.fixtures.parts import all_parts

PARTS = all_parts()

#: every command Marlin 2 documents that our output may use
MARLIN_COMMANDS = {
    ("G", 0), ("G", 1), ("G", 4), ("G", 21), ("G", 28), ("G", 29), ("G", 80), ("G", 90), ("G", 91), ("G", 92),
    ("M", 73), ("M", 82), ("M", 83), ("M", 84), ("M", 104), ("M", 106), ("M", 107), ("M", 109), ("M", 140), ("M", 190),
    ("M", 201), ("M", 203), ("M", 204), ("M", 205), ("M", 220), ("M", 221), ("M", 486), ("M", 862), ("M", 900), ("M", 907),
}


def slice_part(tmp_path, name, *extra, summary=True):
    """(G-code, --summary JSON) of a fixture part; with summary=False the JSON is None (and the run
    skips the summary's digital twin of every hole, a third of its time)."""
    stl = tmp_path / f"{name}.stl"
    save_stl(stl, PARTS[name]().triangles)
    out = tmp_path / f"{name}.gcode"
    path = tmp_path / f"{name}.json"
    code = main([str(stl), "-o", str(out), *(["--summary", str(path)] if summary else []), *extra])
    assert code == 0
    return out.read_text(), json.loads(path.read_text()) if summary else None


def parsed_lines(text):
    return gcodeparser.parse_gcode_lines(text) if hasattr(gcodeparser, "parse_gcode_lines") else gcodeparser.GcodeParser(text).lines


@pytest.fixture(scope="module")
def trestle(tmp_path_factory):
    return slice_part(tmp_path_factory.mktemp("trestle"), "trestle")


def test_layer_z_sequence_equals_the_table(trestle):
    text, doc = trestle
    z_comments = [float(v) for v in re.findall(r"^;Z:([\d.]+)", text, re.M)]
    # the layer's own ;HEIGHT: follows its ;Z: (a later one is a bead's: gcodegen.combine's tall beads)
    heights = [float(v) for v in re.findall(r"^;Z:[\d.]+\n;HEIGHT:([\d.]+)", text, re.M)]
    table = np.array(doc["layers"]["table"])
    assert len(z_comments) == len(table) == doc["gcode"]["layers"]
    assert np.allclose(z_comments, table[:, 0], atol=1e-3)
    assert np.allclose(heights, table[:, 1], atol=1e-3)
    assert doc["layers"]["adaptive_count"] < doc["layers"]["uniform_count"]


def test_gcode_reads_back_with_an_independent_parser(trestle):
    text, doc = trestle
    commands = {line.command for line in parsed_lines(text)}
    assert commands <= MARLIN_COMMANDS, f"unknown commands {commands - MARLIN_COMMANDS}"


def test_all_printing_moves_are_inside_the_bed(trestle):
    text, doc = trestle
    bed_x, bed_y, bed_z = doc["gcode"]["bed"]
    body = text[text.index(";LAYER_CHANGE"):]
    x = y = z = None
    for line in parsed_lines(body):
        if line.command in (("G", 0), ("G", 1)):
            x = line.params.get("X", x)
            y = line.params.get("Y", y)
            z = line.params.get("Z", z)
            if x is not None and y is not None:
                assert 0 <= x <= bed_x and 0 <= y <= bed_y, line
            if z is not None:
                assert z <= bed_z


def test_summary_has_the_gcode_block(trestle):
    _, doc = trestle
    g = doc["gcode"]
    assert g["estimated_time_s"] > 60 and g["filament_mm"] > 100 and g["filament_cm3"] > 0.5
    assert g["bed"] == [250.0, 210.0, 210.0]
    for key in ("input", "holes", "weights", "orientation", "layers"):
        assert key in doc


def test_same_input_same_bytes(tmp_path):
    a, _ = slice_part(tmp_path, "counterbore_block", summary=False)
    b, _ = slice_part(tmp_path, "counterbore_block", summary=False)
    assert a == b


def test_worker_count_does_not_change_the_bytes(tmp_path, monkeypatch):
    # bracket: 145 layers, 8 chunks; supports add the lazy interface step between planner and writer
    one, _ = slice_part(tmp_path, "bracket", "--jobs", "1", "--support", "everywhere", summary=False)
    assert one == slice_part(tmp_path, "bracket", "--jobs", "2", "--support", "everywhere", summary=False)[0]
    monkeypatch.setenv("STL2GCODE_JOBS", "3")
    assert one == slice_part(tmp_path, "bracket", "--support", "everywhere", summary=False)[0]


def test_uniform_layers_and_cura_comments(tmp_path):
    text, doc = slice_part(tmp_path, "blind_hole_block", "--layers", "uniform", "--layer-height", "0.2",
                           "--comments", "cura", "--orient", "keep")
    assert ";FLAVOR:" in text and re.search(r"^;LAYER:0$", text, re.M)
    assert doc["gcode"]["layers"] == len(re.findall(r"^;LAYER:\d+$", text, re.M))
    assert doc["orientation"]["theta_x"] == 0 and doc["orientation"]["theta_y"] == 0


@pytest.mark.parametrize("path", model_params())
def test_real_parts_slice(tmp_path, path):
    out = tmp_path / "part.gcode"
    assert main([str(path), "-o", str(out), "--summary", str(tmp_path / "s.json")]) == 0
    doc = json.loads((tmp_path / "s.json").read_text())
    assert doc["gcode"]["layers"] > 10 and doc["gcode"]["filament_mm"] > 50
    assert out.read_text().count(";LAYER_CHANGE") == doc["gcode"]["layers"]


def big_box(tmp_path):
    size = np.array([400.0, 50.0, 20.0])
    from tests.test_mesh import box_triangles

    path = tmp_path / "big.stl"
    save_stl(path, box_triangles(tuple(size)))
    return path


@pytest.mark.parametrize(
    "args, message",
    [
        (["--profile", "no_such_printer"], "no_such_printer"),
        (["--set", "print.perimeterz=3"], "perimeterz"),
        (["--set", "print.perimeters=three"], "perimeters"),
        (["--orient", "sideways"], "--orient"),
        (["--jobs", "0"], "--jobs"),
    ],
)
def test_bad_options_fail_cleanly(tmp_path, capsys, args, message):
    stl = tmp_path / "p.stl"
    save_stl(stl, PARTS["blind_hole_block"]().triangles)
    out = tmp_path / "p.gcode"
    assert main([str(stl), "-o", str(out), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1 and "Traceback" not in err
    assert not out.exists() and not list(tmp_path.glob(".p.gcode*"))


def test_part_too_large_for_the_bed(tmp_path, capsys):
    out = tmp_path / "big.gcode"
    assert main([str(big_box(tmp_path)), "-o", str(out)]) == 2
    assert "bed" in capsys.readouterr().err
    assert not out.exists()


def test_console_script_exit_code_and_no_traceback(tmp_path):
    result = subprocess.run([sys.executable, "-m", "plugin.cli", str(tmp_path / "none.stl"), "-o", str(tmp_path / "x.gcode")],
                            capture_output=True, text=True)
    assert result.returncode == 2
    assert result.stderr.startswith("stl2gcode: error:") and "Traceback" not in result.stderr


def test_no_empty_layers_on_top_of_a_part_ending_in_an_edge():
    """A hexagonal rod lying on a plate ends in an edge: the last layer's slice is a sliver no bead fits
    in; the G-code stops at the last layer that prints something (as PrusaSlicer does), no empty layer
    changes above it."""
    import manifold3d

    from gcodegen.pipeline import make_gcode
    from gcodegen.profile import load_profile
    from holeopt.analyze import AnalyzeOptions, analyze
    from holeopt.mesh import mesh_from_triangles

    rod = manifold3d.Manifold.cylinder(20.0, 5.0, 5.0, 6, True).rotate([0.0, 90.0, 0.0]).translate([0.0, 0.0, 5.0])
    plate = manifold3d.Manifold.cube([20.0, 20.0, 2.0], True).translate([0.0, 0.0, 1.0])
    solid = (rod + plate).to_mesh()
    vertices, faces = np.asarray(solid.vert_properties)[:, :3], np.asarray(solid.tri_verts)
    analysis = analyze(mesh_from_triangles(vertices[faces]), AnalyzeOptions(d_min=0.07, d_max=0.25, first_layer=0.2))
    # without thin walls and gap fill, which would print the sliver as one narrow bead
    profile = load_profile("prusa_mk3s", "pla", ["print.thin_walls=false", "print.gap_fill=false"])
    result = make_gcode(analysis.oriented, analysis.table, profile, None, progress=False)
    layers = result.text.split(";LAYER_CHANGE")[1:]
    extrusions = [len(re.findall(r"^G1 [XY][^\n;]*E", layer, re.M)) for layer in layers]
    assert analysis.table.count == len(layers) + 1  # the table's last layer held nothing printable
    assert result.layers == len(layers) and min(extrusions) > 0


def test_summary_says_what_each_hole_got(tmp_path, capsys):
    """--summary: per hole its printed layer heights and its twin-measured error and pin. The plate's holes
    stand vertical: printed at the profile's finest layer over their whole depth (no thicker than a uniform
    print at the minimum height), and a pin close to the design Ø passes each."""
    _, doc = slice_part(tmp_path, "plate_through_holes")
    out = capsys.readouterr().out
    rows = doc["printed_holes"]
    d_min = doc["layers"]["d_min"]
    assert len(rows) == len(doc["holes"]) > 0 and "holes as printed" in out
    for row, hole in zip(rows, doc["holes"]):
        assert row["tilt_deg"] == pytest.approx(0.0, abs=0.5)
        first_layer = doc["layers"]["table"][0][1]  # a through hole starts on the bed, in the first layer
        assert row["layer_min"] == pytest.approx(d_min, abs=1e-3)
        assert row["layer_max"] <= max(d_min, first_layer) + 1e-3
        assert hole["diameter"] - 0.15 < row["pin_diameter"] <= hole["diameter"] + 0.05
        assert 0 <= row["error"] < 0.2 * hole["diameter"] * hole["depth"]
        assert row["floor"] > 0
