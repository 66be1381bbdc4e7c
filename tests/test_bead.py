"""The one bead model (gcodegen.bead) against PrusaSlicer's own flow math, read off its G-code."""

from __future__ import annotations

import math
import re
import subprocess

import numpy as np
import pytest

from gcodegen.bead import ROUNDING, cross_section_area, e_per_mm, mean_recess, spacing, stadium_area, width_from_area
from gcodegen.profile import load_profile
from tests.conftest import require_program

FIL_AREA = math.pi * 1.75 ** 2 / 4


def test_stadium_is_prusaslicers_rounded_rectangle():
    # Flow::mm3_per_mm: h·(w − h·(1 − π/4)); the writer's (w − h)·h + π(h/2)² is the same number
    for w, h in [(0.45, 0.2), (0.42, 0.25), (0.5, 0.07)]:
        assert stadium_area(w, h) == pytest.approx(h * (w - h * ROUNDING), rel=1e-12)
        assert width_from_area(stadium_area(w, h), h) == pytest.approx(w, rel=1e-12)
        assert spacing(w, h) * h == pytest.approx(stadium_area(w, h), rel=1e-12)  # neighbours at the spacing fill the layer
    assert cross_section_area(0.4, 0.4, "round") == pytest.approx(math.pi * 0.04)
    assert width_from_area(math.pi * 0.04, 0.2, "round") == pytest.approx(0.4)
    assert mean_recess(0.2) == pytest.approx(0.1 * (1 - math.pi / 4))
    with pytest.raises(ValueError):
        cross_section_area(0.4, 0.2, "square")


def test_writer_e_per_mm_is_the_bead_model():
    from gcodegen.writer import e_per_mm as writer_e_per_mm

    profile = load_profile("prusa_mk3s", "pla")
    assert writer_e_per_mm is e_per_mm
    assert e_per_mm(0.45, 0.2, profile) == pytest.approx(
        stadium_area(0.45, 0.2) * profile.print.extrusion_multiplier / FIL_AREA)
    assert e_per_mm(0.45, 0.2, profile, "round") == pytest.approx(
        math.pi * 0.45 ** 2 / 4 * profile.print.extrusion_multiplier / FIL_AREA)


def _moves_with_flow(text: str):
    """(type, width, height, mm of path, mm of filament) per G1 extrusion (relative E), from ;TYPE/;WIDTH/;HEIGHT."""
    rows, x, y, w, h, kind = [], None, None, None, None, ""
    for line in text.splitlines():
        if line.startswith(";TYPE:"):
            kind = line[6:]
        elif line.startswith(";WIDTH:"):
            w = float(line[7:])
        elif line.startswith(";HEIGHT:"):
            h = float(line[8:])
        elif line.startswith("G1 ") or line.startswith("G0 "):
            words = dict((m.group(1), float(m.group(2))) for m in re.finditer(r"([XYZEF])([-\d.]+)", line.split(";")[0]))
            nx, ny = words.get("X", x), words.get("Y", y)
            if "E" in words and words["E"] > 0 and x is not None and (nx, ny) != (x, y):
                rows.append((kind, w, h, math.hypot(nx - x, ny - y), words["E"]))
            x, y = nx, ny
    return rows


def test_prusaslicer_gcode_extrudes_our_bead(tmp_path):
    """PrusaSlicer 2.5's E per mm over its ;WIDTH:/;HEIGHT: is the stadium, and the round bead on bridges."""
    exe = require_program("prusa-slicer")
    manifold3d = pytest.importorskip("manifold3d")
    stl = pytest.importorskip("stl")
    block = manifold3d.Manifold.cube([20.0, 20.0, 8.0], True)
    hole = manifold3d.Manifold.cylinder(30.0, 3.0, 3.0, 64, True).rotate([0.0, 90.0, 0.0])  # horizontal: bridges over it
    mesh = (block - hole).to_mesh()
    v, f = np.asarray(mesh.vert_properties)[:, :3], np.asarray(mesh.tri_verts)
    m = stl.mesh.Mesh(np.zeros(len(f), dtype=stl.mesh.Mesh.dtype))
    m.vectors = v[f]
    m.save(str(tmp_path / "block.stl"))
    out = tmp_path / "block.gcode"
    run = subprocess.run([exe, "--datadir", str(tmp_path / "ps"),  # a config folder of its own (xdist workers)
                          "--export-gcode", "--layer-height", "0.2", "--first-layer-height", "0.2", "--use-relative-e-distances",
                          "--gcode-comments", "--center", "100,100", "-o", str(out), str(tmp_path / "block.stl")],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-500:]
    rows = [r for r in _moves_with_flow(out.read_text()) if r[3] > 3.0 and r[1] and r[2]]
    kinds = {r[0] for r in rows}
    assert {"External perimeter", "Perimeter", "Bridge infill"} <= kinds
    measured = np.array([r[4] * FIL_AREA / r[3] for r in rows])  # mm² of bead cross-section
    w = np.array([r[1] for r in rows])
    h = np.array([r[2] for r in rows])
    bridge = np.array([r[0] in ("Bridge infill", "Overhang perimeter") for r in rows])
    model = np.where(bridge, cross_section_area(w, h, "round"), cross_section_area(w, h, "stadium"))
    # E printed to 5 decimals, ;WIDTH: to 3–6 digits: 1 % is the text's own precision on 3 mm moves
    np.testing.assert_allclose(measured, model, rtol=0.01)
    # a bridge bead is a disc: PrusaSlicer gives it ;HEIGHT: = ;WIDTH: (a stadium with w = h is the same disc)
    assert bridge.any() and np.allclose(w[bridge], h[bridge], rtol=0.05)
    # on a layer a disc of the line's width would be clearly wrong (the volume-equivalent width is not w)
    assert (np.abs(measured[~bridge] / cross_section_area(w[~bridge], h[~bridge], "round") - 1) > 0.2).all()
