"""gcodegen.gcode.reader: one tokenizer and one handler per command, read the same by the estimator
and the twin (inches, line numbers and checksums, comments, Klipper commands, arcs, relative /
absolute E, G92)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcodegen.estimate import estimate_gcode, read_moves
from gcodegen.gcode.planner import M_E, M_X
from gcodegen.gcode.reader import GcodeReader
from twin import parse_gcode

#: a square perimeter at Z 0.2, 10 mm sides, 0.5 mm of filament per side, absolute E (M82)
SQUARE_MM = """G21
G90
M82
G92 E0
G1 Z0.2 F600
G1 X0 Y0 F3000
G1 X10 Y0 E0.5 F1200
G1 X10 Y10 E1.0
G1 X0 Y10 E1.5
G1 X0 Y0 E2.0
"""

SQUARE_CORNERS = np.array([[10, 0, 0.2], [10, 10, 0.2], [0, 10, 0.2], [0, 0, 0.2]], dtype=float)


def _inches(mm: float) -> str:
    return f"{mm / 25.4:.10f}"


def estimator_positions(text: str, flavor: str = "marlin2") -> np.ndarray:
    """(N, 4) machine X, Y, Z, E after every move the estimator plans from `text`."""
    return read_moves(text, flavor=flavor).rec[:, M_X : M_E + 1]


def estimator_extrusions(text: str) -> np.ndarray:
    """(K, 3) end points of the estimator's moves that push filament while moving in XY."""
    p = estimator_positions(text)
    start = np.vstack([np.zeros(4), p[:-1]])
    de = p[:, 3] - start[:, 3]
    xy = np.hypot(p[:, 0] - start[:, 0], p[:, 1] - start[:, 1])
    return p[(de > 1e-9) & (xy > 1e-6)][:, :3]


def assert_same_square(text: str) -> None:
    """Estimator and twin both read `text` as SQUARE_MM's square, with its filament and time."""
    paths = parse_gcode(text)
    np.testing.assert_allclose(paths.end, SQUARE_CORNERS, atol=1e-9)
    np.testing.assert_allclose(paths.e, 0.5, atol=1e-9)
    np.testing.assert_allclose(estimator_extrusions(text), paths.end, atol=1e-12)
    reference = estimate_gcode(SQUARE_MM)
    est = estimate_gcode(text)
    assert est.total_s == pytest.approx(reference.total_s, rel=1e-9)
    assert est.filament_mm == pytest.approx(2.0, abs=1e-9)


def test_the_square_itself():
    assert_same_square(SQUARE_MM)


def test_inches():
    """G20: lengths and feed rates (inches/min, as Marlin reads them) in inches."""
    text = "G20\n" + "\n".join(
        " ".join(w[0] + (_inches(float(w[1:])) if w[0] in "XYZEF" else w[1:]) for w in line.split())
        for line in SQUARE_MM.splitlines() if line != "G21"
    ) + "\n"
    assert "X0.3937007874" in text and "F47.2440944882" in text
    assert_same_square(text)


def test_line_numbers_and_checksums():
    numbered = []
    for n, line in enumerate(SQUARE_MM.splitlines(), 1):
        body = f"N{n} {line}"
        checksum = 0
        for ch in body:
            checksum ^= ord(ch)
        numbered.append(f"{body}*{checksum}")
    text = "\n".join(numbered) + "\n"
    assert "N7 G1 X10 Y0 E0.5 F1200*" in text
    assert_same_square(text)


def test_comments_and_compact_words():
    text = SQUARE_MM.replace("G1 X10 Y10 E1.0", "G1X10Y10E1.0 ; a comment ; with a second ;")
    text = text.replace("G1 X0 Y10 E1.5", "  ;TYPE:External perimeter\n\tG1 X0 Y10 E1.5;tight")
    assert_same_square(text)
    est = estimate_gcode(text)
    assert set(est.per_type) == {"Untyped", "External perimeter"}
    assert parse_gcode(text).types == ("", "External perimeter")


def test_klipper_commands_change_limits_not_positions():
    text = SQUARE_MM.replace("G92 E0\n", "G92 E0\nEXCLUDE_OBJECT_DEFINE NAME=part CENTER=5,5\nSET_VELOCITY_LIMIT ACCEL=500 SQUARE_CORNER_VELOCITY=2\n"
                             "EXCLUDE_OBJECT_START NAME=part\n") + "EXCLUDE_OBJECT_END NAME=part\n"
    paths = parse_gcode(text)
    np.testing.assert_allclose(paths.end, SQUARE_CORNERS, atol=1e-12)
    est = estimate_gcode(text, flavor="klipper")
    assert est.limits_from_gcode and est.limits.print_acceleration == 500.0 and est.limits.square_corner_velocity == 2.0
    assert est.total_s > estimate_gcode(SQUARE_MM, flavor="klipper").total_s  # a lower acceleration takes longer


def test_arcs_cut_into_the_same_chords():
    # a half circle of radius 5 around (5, 0), counter-clockwise from (10, 0) to (0, 0), 1 mm of filament
    text = "G90\nM82\nG92 E0\nG1 Z0.2 F600\nG1 X10 Y0 F3000\nG3 X0 Y0 I-5 J0 E1 F1200\n"
    paths = parse_gcode(text)
    assert paths.count > 8
    radius = np.hypot(paths.end[:, 0] - 5.0, paths.end[:, 1])
    np.testing.assert_allclose(radius, 5.0, atol=1e-9)
    assert (paths.end[:, 1] >= -1e-9).all()  # counter-clockwise from (10, 0): through y > 0
    assert paths.e.sum() == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(estimator_extrusions(text), paths.end, atol=1e-12)
    est = estimate_gcode(text)
    assert est.filament_mm == pytest.approx(1.0, abs=1e-12)
    # at 20 mm/s the arc (π·5 mm) takes at least its length over the speed
    assert est.per_kind["extrude"] >= math.pi * 5.0 / 20.0


def test_relative_and_absolute_e_and_g92():
    relative = SQUARE_MM.replace("M82\nG92 E0\n", "M83\n").replace("E1.0", "E0.5").replace("E1.5", "E0.5").replace("E2.0", "E0.5")
    assert_same_square(relative)
    # absolute E restarted by G92 E0 after each side
    restarted = SQUARE_MM.replace("E1.0", "E0.5").replace("E1.5", "E0.5").replace("E2.0", "E0.5")
    restarted = restarted.replace("G1 X10 Y10", "G92 E0\nG1 X10 Y10").replace("G1 X0 Y10", "G92 E0\nG1 X0 Y10")
    restarted = restarted.replace("G1 X0 Y0 E0.5", "G92 E0\nG1 X0 Y0 E0.5")
    assert_same_square(restarted)
    # G91 makes E relative too; G92 X re-labels the position (machine coordinates do not move)
    shifted = SQUARE_MM.replace("G1 X0 Y0 F3000\n", "G1 X0 Y0 F3000\nG92 X100 Y100\n")
    for a, b in (("X10 Y0", "X110 Y100"), ("X10 Y10", "X110 Y110"), ("X0 Y10", "X100 Y110"), ("X0 Y0 E2.0", "X100 Y100 E2.0")):
        shifted = shifted.replace(f"G1 {a}", f"G1 {b}")
    assert_same_square(shifted)
    relative_moves = "G91\nG1 Z0.2 F600\nG1 X10 E0.5 F1200\nG1 Y10 E0.5\nG1 X-10 E0.5\nG1 Y-10 E0.5\n"
    assert_same_square(relative_moves)


def test_reader_hooks_see_every_state_change():
    """The reader itself: a consumer overriding two hooks sees moves in machine mm and the syncs."""

    class Recorder(GcodeReader):
        def __init__(self):
            super().__init__("klipper")
            self.moves, self.syncs, self.heaters = [], [], []

        def on_move(self, line_no, x, y, z, e):
            self.moves.append((line_no, x, y, z, e))

        def on_sync(self, line_no, kind):
            self.syncs.append((line_no, kind))

        def on_heater(self, line_no, kind, heater, target, mode):
            self.heaters.append((kind, heater, target, mode))

    r = Recorder().read("G20\nN5 G1 X1 F60*99\nG4 P10\nT1\nM109 S200\nG28 X\nTEMPERATURE_WAIT SENSOR=heater_bed MINIMUM=55\n")
    assert r.moves[0] == (1, 25.4, 0.0, 0.0, 0.0) and r.feed == pytest.approx(25.4)
    assert r.moves[1][1:] == (0.0, 0.0, 0.0, 0.0)  # G28 X: home X at the current feed
    assert r.syncs == [(2, "stop"), (3, "flush"), (4, "stop"), (5, "stop"), (6, "stop")]
    assert r.heaters == [("wait", "E1", 200.0, "both"), ("wait", "BED", 55.0, "heat")]  # Klipper's M109 S waits either way
    assert r.commands == 7 and r.motion_lines == 1
