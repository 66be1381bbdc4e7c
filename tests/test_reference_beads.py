"""tests/reference/bead_raster.py, the print-quality yardstick, on G-code of known beads."""

from __future__ import annotations

import math

import numpy as np
import pytest

from holeopt.mesh import save_stl
from tests.fixtures.parts import box, to_triangles
from tests.reference.bead_raster import evaluate, read_gcode

W, H = 0.45, 0.2
FILAMENT = math.pi * 1.75**2 / 4


def lines_gcode(ys, x0=0.225, x1=9.775, skirt=True) -> str:
    """One 0.2 mm layer of lines along x at `ys`, 0.45 mm beads by E (stadium), relative E; a skirt first."""
    e_per_mm = ((W - H) * H + math.pi * H * H / 4) / FILAMENT
    out = ["M83", "G1 X-50 Y-50 E5 ; purge line of a start G-code", ";LAYER_CHANGE", "G1 Z0.2"]
    if skirt:
        out += [";TYPE:Skirt/Brim", "G1 X-3 Y-3", "G1 X13 Y-3 E1.0"]
    out.append(";TYPE:Solid infill")
    for k, y in enumerate(ys):
        a, b = (x0, x1) if k % 2 == 0 else (x1, x0)
        out += [f"G1 X{a:.3f} Y{y:.3f}", f"G1 X{b:.3f} Y{y:.3f} E{e_per_mm * (x1 - x0):.5f}"]
    return "\n".join(out) + "\n"


@pytest.fixture(scope="module")
def plate(tmp_path_factory):
    path = tmp_path_factory.mktemp("beads") / "plate.stl"
    save_stl(path, to_triangles(box((0, 0, 0), (10, 22 * W, 0.2))))  # 22 beads across
    return path


def test_widths_come_from_e_and_the_start_gcode_and_skirt_are_left_out(tmp_path):
    path = tmp_path / "a.gcode"
    path.write_text(lines_gcode([0.225 + W * k for k in range(22)]))
    layers = read_gcode(path)
    assert len(layers) == 1 and layers[0].z == pytest.approx(0.2) and layers[0].height == pytest.approx(0.2)
    assert len(layers[0].segments) == 22  # no purge line, no skirt
    assert np.allclose(layers[0].widths, W, atol=2e-4)


def test_full_plate_is_filled_and_a_missing_line_is_a_known_gap(tmp_path, plate):
    ys = [0.225 + W * k for k in range(22)]
    full = tmp_path / "full.gcode"
    full.write_text(lines_gcode(ys))
    holed = tmp_path / "holed.gcode"
    holed.write_text(lines_gcode(ys[:10] + ys[11:]))
    a, b = evaluate(full, plate), evaluate(holed, plate)
    area = 10 * 22 * W
    assert a["slice_mm2"] == pytest.approx(area, rel=0.01)
    # the beads cover the plate but the corners their round ends leave: (2 - π/2) (w/2)² per end
    assert a["gap_solid"] == pytest.approx(22 * 2 * (2 - math.pi / 2) * (W / 2) ** 2 / area, abs=0.003)
    # one 0.45 × 9.55 mm line less: that much more gap (its round ends were already counted)
    assert b["gap_solid"] - a["gap_solid"] == pytest.approx(W * 9.55 / area, abs=0.004)
    assert a["outside"] < 0.01 and a["double"] < 0.01
