"""gcodegen.estimate: analytic motion cases, waits, limits from the G-code, sums, PrusaSlicer."""

from __future__ import annotations

import dataclasses
import math
import os
import re
import shutil
import subprocess

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcodegen.estimate import (
    EstimateError,
    GcodeItems,
    MachineLimits,
    MoveBlock,
    estimate_file,
    estimate_gcode,
    format_duration,
    parse_duration,
    prusaslicer_reported_time,
)
from gcodegen.profile import load_profile

A = 1000.0  # mm/s², every acceleration of the test machine
V = 50.0  # mm/s
F = f"F{V * 60:g}"


def machine(**kw) -> MachineLimits:
    """A machine whose limits never bind except where a test says so."""
    base = dict(
        max_feedrate=(500.0, 500.0, 500.0, 500.0),
        max_acceleration=(A, A, A, 10 * A),
        print_acceleration=A,
        retract_acceleration=A,
        travel_acceleration=A,
        jerk=(0.0, 0.0, 0.0, 0.0),
    )
    base.update(kw)
    return MachineLimits(**base)


def trapezoid(L, v, a, v0=0.0, v1=0.0):
    """Time of one move from v0 to cruise v to v1: L/v + (v-v0)²/(2av) + (v-v1)²/(2av)."""
    return L / v + (v - v0) ** 2 / (2 * a * v) + (v - v1) ** 2 / (2 * a * v)


# ---------------------------------------------------------------- single moves


def test_long_move_is_a_trapezoid():
    est = estimate_gcode(f"G1 X100 {F}", machine())
    # accelerate 0 -> V over V²/2A, cruise, brake: L/V + V/A
    assert est.moves == 1
    assert est.total_s == pytest.approx(100 / V + V / A, rel=1e-12)
    np.testing.assert_allclose(est.block_speeds[0], [0.0, V, 0.0])


def test_long_move_under_classic_jerk_starts_at_the_jerk_speed():
    j = 8.0
    est = estimate_gcode(f"G1 X100 {F}", machine(jerk=(j, j, 0.4, 1.5)))
    # starts from rest at the safe speed (Marlin); ends at rest
    assert est.total_s == pytest.approx(trapezoid(100, V, A, v0=j, v1=0.0), rel=1e-12)


def test_short_move_is_a_triangle():
    L = 1.0
    est = estimate_gcode(f"G1 X{L} {F}", machine())
    # V² > A·L: no cruise, peak sqrt(A·L), t = 2·sqrt(L/A)
    assert est.total_s == pytest.approx(2 * math.sqrt(L / A), rel=1e-12)
    assert est.block_speeds[0, 1] == pytest.approx(math.sqrt(A * L), rel=1e-12)


def test_axis_limits_cap_feed_and_acceleration():
    # Y may only do 20 mm/s and 250 mm/s²: a pure Y move runs at those
    lim = machine(max_feedrate=(500.0, 20.0, 500.0, 500.0), max_acceleration=(A, 250.0, A, 10 * A))
    est = estimate_gcode(f"G1 Y100 {F}", lim)
    assert est.total_s == pytest.approx(100 / 20 + 20 / 250, rel=1e-12)
    # at 45°, Y's share is 1/√2: acceleration A limited to 250·√2 (Marlin), feed to 20·√2
    est = estimate_gcode("G1 X100 Y100 F6000", lim)
    L, v, a = 100 * math.sqrt(2), 20 * math.sqrt(2), 250 * math.sqrt(2)
    assert est.total_s == pytest.approx(L / v + v / a, rel=1e-12)


def test_minimum_feedrate_applies():
    est = estimate_gcode("G1 X100 F60", machine(minimum_travel_feedrate=10.0))
    assert est.total_s == pytest.approx(100 / 10 + 10 / A, rel=1e-12)


# ---------------------------------------------------------------- junctions


def _corner(lim, flavor="marlin2"):
    return estimate_gcode(f"G1 X50 {F}\nG1 Y50", lim, flavor)


def test_corner_under_classic_jerk():
    j = 8.0
    est = _corner(machine(jerk=(j, j, 0.4, 1.5)))
    # X stops from V to 0 and Y starts from 0 to V: the X jerk limits the common speed to
    # v·j/V = j; both moves' safe speeds are j too, so the junction runs at exactly j
    vj = est.block_speeds[0, 2]
    assert vj == pytest.approx(j, rel=1e-12)
    assert est.block_speeds[1, 0] == pytest.approx(j, rel=1e-12)
    expected = trapezoid(50, V, A, v0=j, v1=j) + trapezoid(50, V, A, v0=j, v1=0.0)
    assert est.total_s == pytest.approx(expected, rel=1e-12)


def test_corner_under_classic_jerk_at_135_degrees():
    # a 45° turn: X keeps V·cos45 -> the X jump is V(1 - 1/√2), Y jumps V/√2
    j = 10.0
    est = estimate_gcode(f"G1 X50 {F}\nG1 X100 Y50", machine(jerk=(j, j, 0.4, 1.5)))
    jx, jy = V * (1 - 1 / math.sqrt(2)), V / math.sqrt(2)
    factor = j / jx  # X limits first (14.6 > 10) ...
    factor *= min(1.0, j / (jy * factor))  # ... then Y, on the already scaled speeds
    assert est.block_speeds[1, 0] == pytest.approx(V * factor, rel=1e-12)


def test_corner_under_junction_deviation():
    jd = 0.05
    est = _corner(machine(junction_deviation=jd))
    # Marlin 2: cosθ = -u1·u2 = 0, sin(θ/2) = √½, v² = a·jd·s/(1-s); the junction unit vector
    # (-1, 1)/√2 loads each axis by 1/√2 of A, under its limit
    s = math.sqrt(0.5)
    vj = math.sqrt(A * jd * s / (1 - s))
    assert est.block_speeds[0, 2] == pytest.approx(vj, rel=1e-12)
    assert est.block_speeds[1, 0] == pytest.approx(vj, rel=1e-12)
    expected = trapezoid(50, V, A, v0=0.0, v1=vj) + trapezoid(50, V, A, v0=vj, v1=0.0)
    assert est.total_s == pytest.approx(expected, rel=1e-12)


def test_junction_deviation_reversal_stops():
    est = estimate_gcode(f"G1 X50 {F}\nG1 X0", machine(junction_deviation=0.05))
    assert est.block_speeds[0, 2] == pytest.approx(0.05, rel=1e-6)  # MINIMUM_PLANNER_SPEED


def test_corner_under_klipper_square_corner_velocity():
    scv = 5.0
    est = _corner(machine(square_corner_velocity=scv, minimum_cruise_ratio=0.0), "klipper")
    # junction_deviation = scv²(√2-1)/a, R = s/(1-s) = √2+1 at 90°: v² = R·jd·a = scv²
    assert est.block_speeds[0, 2] == pytest.approx(scv, rel=1e-9)
    expected = trapezoid(50, V, A, v1=scv) + trapezoid(50, V, A, v0=scv)
    assert est.total_s == pytest.approx(expected, rel=1e-12)


def test_klipper_minimum_cruise_ratio_slows_short_zigzags():
    zigzag = "G1 X0 Y0 F6000\n" + "\n".join(f"G1 X{(i % 2) * 3} Y{i * 0.4:.1f}" for i in range(1, 60))
    fast = estimate_gcode(zigzag, machine(minimum_cruise_ratio=0.0), "klipper").total_s
    slow = estimate_gcode(zigzag, machine(minimum_cruise_ratio=0.5), "klipper").total_s
    assert slow > fast


@pytest.mark.parametrize(
    "lim",
    # (Klipper's minimum_cruise_ratio caps the peak of chains of short moves, collinear or not:
    # its smoothed look-ahead; with the ratio at 0 it is a plain look-ahead)
    [
        machine(jerk=(8.0, 8.0, 0.4, 1.5)),
        machine(junction_deviation=0.013),
        machine(square_corner_velocity=5.0, minimum_cruise_ratio=0.0),
    ],
    ids=["jerk", "junction_deviation", "scv"],
)
@pytest.mark.parametrize("segment", [1.0, 0.25])
def test_collinear_segments_do_not_slow_down(lim, segment):
    flavor = "klipper" if lim.junction_deviation == 0 and lim.jerk == (0.0, 0.0, 0.0, 0.0) else "marlin2"
    n = int(round(100 / segment))
    # a diagonal line, so no axis is special
    pieces = "\n".join(f"G1 X{i * segment * 0.6:.6f} Y{i * segment * 0.8:.6f}" for i in range(1, n + 1))
    split = estimate_gcode(f"G1 {F}\n" + pieces, lim, flavor)
    whole = estimate_gcode(f"G1 X60 Y80 {F}", lim, flavor)
    assert split.moves == n
    assert split.total_s == pytest.approx(whole.total_s, rel=1e-6)


def test_extruding_collinear_segments_do_not_slow_down():
    lim = MachineLimits()  # MK3S, E jerk 1.5
    pieces = "\n".join(f"G1 X{i:.1f} E{i * 0.033:.5f}" for i in range(1, 101))
    split = estimate_gcode("M83\nG1 F2700\n" + pieces.replace("E", "E").replace(" E", " E"), lim)
    # relative E: each segment extrudes its share; absolute E written cumulatively
    split_abs = estimate_gcode("M82\nG1 F2700\n" + pieces, lim)
    whole = estimate_gcode("M82\nG1 X100 E3.3 F2700", lim)
    assert split_abs.total_s == pytest.approx(whole.total_s, rel=1e-6)
    assert split_abs.filament_mm == pytest.approx(3.3, rel=1e-9)
    assert split.filament_mm > split_abs.filament_mm  # M83: 0.033·i each, summed


def test_lookahead_brakes_before_a_stop_across_short_blocks():
    # 20 blocks of 0.5 mm at 100 mm/s then rest: the plan must brake over several blocks
    text = "G1 F6000\n" + "\n".join(f"G1 X{i * 0.5}" for i in range(1, 21))
    est = estimate_gcode(text, machine())
    whole = estimate_gcode("G1 X10 F6000", machine())
    assert est.total_s == pytest.approx(whole.total_s, rel=1e-6)
    exits = est.block_speeds[:, 2]
    assert exits[-1] == 0.0 and np.all(np.diff(exits[10:]) < 0)


@settings(max_examples=60, deadline=None)
@given(
    pts=st.lists(st.tuples(st.floats(-50, 50), st.floats(-50, 50)), min_size=2, max_size=40),
    feeds=st.lists(st.sampled_from([600, 1800, 3000, 6000, 12000]), min_size=1, max_size=40),
    mode=st.sampled_from(["jerk", "jd", "klipper"]),
)
def test_plan_is_feasible_and_bounded(pts, feeds, mode):
    lim = {
        "jerk": MachineLimits(),
        "jd": MachineLimits(junction_deviation=0.02),
        "klipper": MachineLimits(minimum_cruise_ratio=0.0),
    }[mode]
    flavor = "klipper" if mode == "klipper" else "marlin2"
    lines = [f"G1 X{x:.3f} Y{y:.3f} F{feeds[i % len(feeds)]}" for i, (x, y) in enumerate(pts)]
    est = estimate_gcode("\n".join(lines), lim, flavor)
    if est.moves == 0:
        return
    b = est.block_speeds
    # continuous: each block ends at the speed the next one starts with (classic jerk may jump
    # up to the next block's safe speed when the previous block cruises slower: the allowed jerk)
    if mode == "jerk":
        np.testing.assert_allclose(b[:-1, 2], np.minimum(b[1:, 0], b[:-1, 1]), rtol=1e-9, atol=1e-9)
    else:
        np.testing.assert_allclose(b[:-1, 2], b[1:, 0], rtol=1e-9, atol=1e-9)
    assert b[0, 0] <= lim.jerk[0] * math.sqrt(2) + 1e-9 and b[-1, 2] == 0.0  # axis speeds within jerk
    # feasible: no block gains or sheds more v² than 2·a·L allows
    seg = np.diff(np.array([[0.0, 0.0]] + [[round(x, 3), round(y, 3)] for x, y in pts]), axis=0)
    L = np.linalg.norm(seg, axis=1)
    L = L[L > 0]
    a = lim.print_acceleration if flavor == "klipper" else min(lim.travel_acceleration, lim.max_acceleration[0])
    assert np.all(np.abs(b[:, 2] ** 2 - b[:, 0] ** 2) <= 2 * lim.travel_acceleration * L * (1 + 1e-9) + 1e-9)
    # bounds: not faster than cruising all the way, not slower than stopping at every junction
    stop_each = sum(
        estimate_gcode(f"G1 X{x0:.3f} Y{y0:.3f} F{f}\nG4 P0\nG1 X{x1:.3f} Y{y1:.3f}", lim, flavor).move_times[-1]
        for (x0, y0), (x1, y1), f in zip([(0.0, 0.0)] + pts[:-1], pts, [feeds[i % len(feeds)] for i in range(len(pts))])
        if (round(x0, 3), round(y0, 3)) != (round(x1, 3), round(y1, 3))
    )
    cruise_all = float(np.sum(L / b[:, 1]))
    assert cruise_all * (1 - 1e-9) <= est.total_s <= stop_each * (1 + 1e-9) + 1e-9
    assert a > 0


# ---------------------------------------------------------------- dwell, heaters


def test_g4_dwell_adds_time_and_stops_the_planner():
    lim = machine()
    moving = estimate_gcode(f"G1 X50 {F}\nG1 X100", lim)
    dwelling = estimate_gcode(f"G1 X50 {F}\nG4 P500\nG4 S2\nG1 X100", lim)
    assert dwelling.dwell_s == pytest.approx(2.5)
    assert dwelling.per_type["Dwell"] == pytest.approx(2.5)
    # two separate trapezoids from rest to rest
    assert dwelling.motion_s == pytest.approx(2 * trapezoid(50, V, A), rel=1e-12)
    assert moving.motion_s == pytest.approx(trapezoid(100, V, A), rel=1e-12)
    assert dwelling.total_s == pytest.approx(dwelling.motion_s + 2.5, rel=1e-12)


def test_m109_waits_for_the_heater_at_its_heatup_rate():
    lim = machine(heatup_rate_hotend=2.0, heatup_rate_bed=0.5)
    est = estimate_gcode("M109 S200", lim)
    assert est.heating_s == pytest.approx((200 - 25) / 2.0)
    est = estimate_gcode("M190 S60\nM109 S215", lim)
    assert est.heating_s == pytest.approx((60 - 25) / 0.5 + (215 - 25) / 2.0)
    # M104 heats while the machine moves: a 10 s move shortens the wait by 10 s
    move = f"G1 X{10 * V - V * V / A:.9f} {F}"  # exactly 10 s from rest to rest
    assert estimate_gcode(move, lim).total_s == pytest.approx(10.0, rel=1e-9)
    est = estimate_gcode(f"M104 S200\n{move}\nM109 S200", lim)
    assert est.heating_s == pytest.approx((200 - 25) / 2.0 - 10.0, rel=1e-9)
    assert est.per_type["Heating"] == pytest.approx(est.heating_s)
    # already hot: no wait; M109 S only waits for heating, M109 R also for cooling
    assert estimate_gcode("M109 S215\nM109 S200", lim).heating_s == pytest.approx(95.0)
    assert estimate_gcode("M109 S215\nM109 R200", lim).heating_s == pytest.approx(95.0 + 7.5)


def test_prusaslicer_planner_keeps_its_unreachable_plans_sane():
    # PrusaSlicer 2.5 runs its forward pass before the reverse pass, so after a jerk-limited
    # corner a short block may be asked to reach a next entry speed it cannot: it accelerates
    # over its whole length and the next block starts faster (as in PrusaSlicer)
    text = "G1 X20 F6000\nG1 Y20\n" + "\n".join(f"G1 X0 Y{20 + 0.2 * i:.1f}" for i in range(1, 30))
    est = estimate_gcode(text, MachineLimits(), planner="prusaslicer")
    _check_sums(est)
    fw = estimate_gcode(text, MachineLimits())
    assert est.total_s < fw.total_s  # that shortcut only ever saves time
    lengths = np.linalg.norm(np.diff(np.array([[0, 0], [20, 0], [20, 20]] + [[0, 20 + 0.2 * i] for i in range(1, 30)]), axis=0), axis=1)
    assert est.total_s > lengths.sum() / 100.0


def test_prusaslicer_planner_has_no_waits():
    est = estimate_gcode(f"M109 S200\nG4 S5\nG1 X100 {F}", machine(), planner="prusaslicer")
    assert est.heating_s == 0 and est.dwell_s == 0


# ---------------------------------------------------------------- limits


def test_limits_from_the_gcode_override_the_profile():
    body = f"G1 X100 {F}\nG1 Y100\nG1 X0 Y0 F9000\n"
    header = "M201 X3000 Y3000 Z200 E5000\nM203 X80 Y80 Z12 E120\nM204 P2500 R2000 T3000\nM205 X12 Y12 Z0.4 E2\n"
    profile = MachineLimits()  # MK3S: 1000 mm/s², 200 mm/s, jerk 8
    wanted = MachineLimits(
        max_feedrate=(80.0, 80.0, 12.0, 120.0),
        max_acceleration=(3000.0, 3000.0, 200.0, 5000.0),
        print_acceleration=2500.0,
        retract_acceleration=2000.0,
        travel_acceleration=3000.0,
        jerk=(12.0, 12.0, 0.4, 2.0),
    )
    from_gcode = estimate_gcode(header + body, profile)
    from_profile = estimate_gcode(body, wanted)
    assert from_gcode.limits_from_gcode and not from_profile.limits_from_gcode
    assert from_gcode.total_s == pytest.approx(from_profile.total_s, rel=1e-12)
    assert from_gcode.limits.max_acceleration == wanted.max_acceleration
    assert from_gcode.limits.jerk == wanted.jerk
    assert estimate_gcode(body, profile).total_s != pytest.approx(from_gcode.total_s, rel=1e-3)


def test_limits_change_mid_file():
    lim = machine()
    est = estimate_gcode(f"G1 X100 {F}\nG4 P0\nM204 T250\nG1 X0", lim)
    assert est.motion_s == pytest.approx(trapezoid(100, V, A) + trapezoid(100, V, 250.0), rel=1e-12)


def test_m205_j_selects_junction_deviation():
    lim = machine(jerk=(8.0, 8.0, 0.4, 1.5))
    jd = estimate_gcode(f"M205 J0.05\nG1 X50 {F}\nG1 Y50", lim)
    s = math.sqrt(0.5)
    assert jd.block_speeds[0, 2] == pytest.approx(math.sqrt(A * 0.05 * s / (1 - s)), rel=1e-12)


def test_m204_flavours():
    body = f"M204 S500\nG1 X100 {F}"
    assert estimate_gcode(body, machine()).total_s == pytest.approx(trapezoid(100, V, 500.0), rel=1e-12)
    assert estimate_gcode(body, machine(), "marlin").total_s == pytest.approx(trapezoid(100, V, 500.0), rel=1e-12)
    assert estimate_gcode(body, machine(), "klipper").total_s == pytest.approx(trapezoid(100, V, 500.0), rel=1e-12)
    klipper = estimate_gcode(f"SET_VELOCITY_LIMIT VELOCITY=20 ACCEL=400\nG1 X100 {F}", machine(), "klipper")
    assert klipper.total_s == pytest.approx(trapezoid(100, 20.0, 400.0), rel=1e-12)


def test_machine_limits_from_mapping():
    assert MachineLimits.from_mapping({}) == MachineLimits()
    lim = MachineLimits.from_mapping(
        {"limits": {"max_feedrate": [300, 300, 10, 100], "junction_deviation": 0.02, "heatup_rate_bed": 1}}
    )
    assert lim.max_feedrate == (300.0, 300.0, 10.0, 100.0) and lim.junction_deviation == 0.02
    assert lim.heatup_rate_bed == 1.0
    with pytest.raises(ValueError, match="limits.max_jerk: unknown key"):
        MachineLimits.from_mapping({"max_jerk": 3})
    with pytest.raises(ValueError, match="limits.jerk: expected 4 numbers"):
        MachineLimits.from_mapping({"jerk": [8, 8]})
    with pytest.raises(ValueError, match="limits.print_acceleration"):
        MachineLimits.from_mapping({"print_acceleration": "fast"})
    assert MachineLimits.from_mapping(MachineLimits().as_mapping()) == MachineLimits()


def test_bad_arguments(tmp_path):
    from holeopt.errors import UserError

    with pytest.raises(UserError, match="flavor"):
        estimate_gcode("G1 X1", flavor="repetier")
    with pytest.raises(ValueError, match="planner"):
        estimate_gcode("G1 X1", planner="cura")
    assert estimate_gcode("G1 X1", flavor="reprapfirmware").flavor == "marlin2"
    with pytest.raises(UserError, match="missing.gcode: no such file"):
        estimate_file(tmp_path / "missing.gcode")


# ---------------------------------------------------------------- positioning, parsing


def test_relative_and_absolute_positioning_agree():
    absolute = "G90\nM82\nG92 E0\nG1 X10 Y10 E1 F1200\nG1 X20 Y10 E2\nG1 E1.2\nG1 X0 Y0 F6000\nG1 E2\n"
    relative = "G91\nM83\nG1 X10 Y10 E1 F1200\nG1 X10 Y0 E1\nG1 E-0.8\nG1 X-20 Y-10 F6000\nG1 E0.8\n"
    a, r = estimate_gcode(absolute), estimate_gcode(relative)
    assert a.total_s == pytest.approx(r.total_s, rel=1e-12)
    assert a.filament_mm == pytest.approx(2.0) and r.filament_mm == pytest.approx(2.0)
    assert a.per_kind.keys() == {"extrude", "travel", "retract"}
    # G92 shifts the origin: the same moves written in shifted coordinates
    shifted = "G1 X10 F3000\nG92 X0\nG1 X10\n"
    assert estimate_gcode(shifted).moves == 2
    assert estimate_gcode(shifted).total_s == pytest.approx(estimate_gcode("G1 X10 F3000\nG1 X20").total_s)


def test_parsing_tolerates_comments_case_and_compact_words():
    text = "; header\nN10 G1 X10 F3000 ; move\ng1 x20\nG1X30Y0\nG1 F3000\n\nM117 hello\nG1 X30 ; no motion\n"
    est = estimate_gcode(text)
    assert est.moves == 3
    assert est.move_lines.tolist() == [1, 2, 3]
    assert estimate_gcode(text.splitlines()).total_s == est.total_s
    assert estimate_gcode(text.encode()).total_s == est.total_s


def test_arcs_follow_their_length():
    r = 10.0
    est = estimate_gcode(f"G1 X{r} Y0 F3000\nG4 P0\nG2 X{r} Y0 I{-r} J0 F3000", machine(jerk=(8.0, 8.0, 0.4, 1.5)))
    circle = est.move_times[1:].sum()
    assert est.moves > 30
    # from rest (the G4) at the jerk speed 8, back to rest: the ramps of one long move
    assert circle == pytest.approx(trapezoid(2 * math.pi * r, V, A, v0=8.0), rel=0.005)
    half = estimate_gcode(f"G1 X{r} Y0 F3000\nG4 P0\nG3 X{-r} Y0 R{r}", machine(junction_deviation=0.05))
    assert half.move_times[1:].sum() == pytest.approx(trapezoid(math.pi * r, V, A), rel=0.005)
    np.testing.assert_allclose(half.block_speeds[4:-4, 2], V)  # no slow-down along the arc


# ---------------------------------------------------------------- types, layers, sums


SLICED = """;FLAVOR:Marlin
M140 S60
M190 S60
M104 S210
M109 S210
G28
G92 E0
;LAYER_CHANGE
;Z:0.2
G1 Z0.2 F720
;TYPE:Skirt/Brim
G1 X10 Y10 F7800
G1 X30 Y10 E1.0 F1800
G1 X30 Y30 E2.0
;TYPE:External perimeter
G1 X10 Y30 E3.0
G1 X10 Y10 E4.0
G1 E3.2 F2100
;LAYER_CHANGE
;Z:0.4
G1 Z0.4 F720
;TYPE:Perimeter
G1 X12 Y12 F7800
G1 E4.0 F2100
G1 X28 Y12 E4.6 F2700
G4 S1
G1 X28 Y28 E5.2
;TYPE:Solid infill
G1 X12 Y28 E5.8
M104 S0
M140 S0
G28 X0
"""


def _check_sums(est):
    assert np.all(est.move_times >= 0) and np.all(np.isfinite(est.block_speeds))
    assert sum(est.per_type.values()) == pytest.approx(est.total_s, rel=1e-12)
    assert sum(est.per_layer) == pytest.approx(est.total_s, rel=1e-12)
    assert est.move_times.sum() == pytest.approx(est.motion_s, rel=1e-12)
    assert sum(est.per_kind.values()) == pytest.approx(est.motion_s, rel=1e-12)
    assert est.total_s == pytest.approx(est.motion_s + est.dwell_s + est.heating_s, rel=1e-12)


def test_per_type_and_per_layer_sum_to_the_total():
    est = estimate_gcode(SLICED)
    _check_sums(est)
    assert len(est.per_layer) == 2
    assert est.per_type.keys() == {"Untyped", "Skirt/Brim", "External perimeter", "Perimeter", "Solid infill", "Dwell", "Heating"}
    assert est.dwell_s == 1.0
    assert est.heating_s == pytest.approx(35 / 0.5 + 185 / 2.0)
    # the heating happens before the first layer change: it counts to layer 0
    assert est.per_layer[0] > est.heating_s
    np.testing.assert_allclose(est.layer_z, [0.2, 0.4])
    assert est.filament_mm == pytest.approx(5.8)
    _check_sums(estimate_gcode(SLICED, planner="prusaslicer"))
    _check_sums(estimate_gcode(SLICED, flavor="klipper"))


def test_cura_layers_and_types():
    cura = SLICED.replace(";LAYER_CHANGE\n;Z:0.2", ";LAYER:0").replace(";LAYER_CHANGE\n;Z:0.4", ";LAYER:1")
    cura = cura.replace("Skirt/Brim", "SKIRT").replace("External perimeter", "WALL-OUTER")
    cura = cura.replace(";TYPE:Perimeter", ";TYPE:WALL-INNER").replace("Solid infill", "SKIN")
    est = estimate_gcode(cura)
    _check_sums(est)
    assert len(est.per_layer) == 2
    assert {"SKIRT", "WALL-OUTER", "WALL-INNER", "SKIN"} <= est.per_type.keys()
    np.testing.assert_allclose(est.per_layer, estimate_gcode(SLICED).per_layer, rtol=1e-12)


def test_layers_from_z_without_comments():
    bare = re.sub(r";(LAYER_CHANGE|Z:[0-9.]+)\n", "", SLICED)
    est = estimate_gcode(bare)
    _check_sums(est)
    assert len(est.per_layer) == 2
    np.testing.assert_allclose(est.layer_z, [0.2, 0.4])


def test_empty_and_motionless_programs():
    for text in ("", "; nothing\n", "M104 S200\nG92 E0\n"):
        est = estimate_gcode(text)
        assert est.moves == 0 and est.motion_s == 0
        _check_sums(est)


def test_estimate_file_and_durations(tmp_path):
    path = tmp_path / "part.gcode"
    path.write_text(SLICED + "; estimated printing time (normal mode) = 1h 2m 5s\n")
    assert estimate_file(path).total_s == pytest.approx(estimate_gcode(SLICED).total_s)
    assert prusaslicer_reported_time(path.read_text()) == 3725.0
    assert format_duration(3725.4) == "1h 2m 5s" and parse_duration("1d 0h 0m 1s") == 86401.0
    assert "estimated build time" in estimate_gcode(SLICED).summary()


def test_profiles_and_the_command(tmp_path):
    from gcodegen.estimate import detect_flavor, estimate_command, limits_from_profile

    printer = tmp_path / "fast.toml"
    printer.write_text(
        '[printer]\nflavor = "klipper"\n\n[limits]\nprint_acceleration = 4000.0\n'
        "square_corner_velocity = 7.0\nheatup_rate_hotend = 3.0\nemit_limits = false\n"
    )
    lim, flavor = limits_from_profile(printer)
    assert flavor == "klipper" and lim.print_acceleration == 4000.0 and lim.square_corner_velocity == 7.0
    lim2, flavor2 = limits_from_profile({"printer": {"flavor": "marlin"}, "limits": {"jerk": [10, 10, 0.3, 5]}})
    assert flavor2 == "marlin" and lim2.jerk == (10.0, 10.0, 0.3, 5.0)
    assert detect_flavor("; gcode_flavor = klipper\n") == "klipper"
    assert detect_flavor("SET_VELOCITY_LIMIT ACCEL=3000\n") == "klipper"
    assert detect_flavor(";FLAVOR:Marlin\nG1 X1\n") == "marlin2"
    gcode = tmp_path / "part.gcode"
    gcode.write_text(SLICED + "; estimated printing time (normal mode) = 1m 5s\n")
    text = estimate_command(gcode)
    assert "estimated build time" in text and "PrusaSlicer's own estimate: 1m 5s" in text
    data = __import__("json").loads(estimate_command(gcode, profile=printer, as_json=True))
    assert data["flavor"] == "klipper" and data["prusaslicer_estimate_s"] == 65.0
    assert data["heating_s"] == pytest.approx(35 / 0.5 + 185 / 3.0)
    assert sum(data["per_layer"]) == pytest.approx(data["total_s"])


# ---------------------------------------------------------------- PrusaSlicer itself


def _box_triangles(sx, sy, sz):
    v = np.array([[x, y, z] for x in (0, sx) for y in (0, sy) for z in (0, sz)], dtype=float)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    tris = []
    for a, b, c, d in quads:
        tris += [(a, b, c), (a, c, d)]
    return v[np.array(tris)]


@pytest.mark.skipif(shutil.which("prusa-slicer") is None, reason="prusa-slicer is not on PATH (apt-get install prusa-slicer)")
def test_matches_prusaslicer_on_a_box(tmp_path):
    from holeopt.mesh import save_stl

    tri = _box_triangles(20.0, 15.0, 6.0)
    # outward normals: flip any facet whose normal points into the box
    centre = np.array([10.0, 7.5, 3.0])
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    inward = np.einsum("ij,ij->i", n, tri.mean(axis=1) - centre) < 0
    tri[inward] = tri[inward][:, ::-1]
    stl = tmp_path / "box.stl"
    save_stl(stl, tri)
    lim = MachineLimits()
    pair = lambda v: f"{v:g},{v:g}"  # noqa: E731
    ini = tmp_path / "p.ini"
    ini.write_text(
        "\n".join(
            [
                "gcode_flavor = marlin2",
                "machine_limits_usage = emit_to_gcode",
                *(f"machine_max_feedrate_{a} = {pair(lim.max_feedrate[i])}" for i, a in enumerate("xyze")),
                *(f"machine_max_acceleration_{a} = {pair(lim.max_acceleration[i])}" for i, a in enumerate("xyze")),
                f"machine_max_acceleration_extruding = {pair(lim.print_acceleration)}",
                f"machine_max_acceleration_retracting = {pair(lim.retract_acceleration)}",
                f"machine_max_acceleration_travel = {pair(lim.travel_acceleration)}",
                *(f"machine_max_jerk_{a} = {pair(lim.jerk[i])}" for i, a in enumerate("xyze")),
                "layer_height = 0.2",
                "first_layer_height = 0.2",
                "",
            ]
        )
    )
    out = tmp_path / "box.gcode"
    proc = subprocess.run(
        ["prusa-slicer", "--datadir", str(tmp_path / "ps"), "--export-gcode", "--load", str(ini), "--center", "100,100",
         str(stl), "-o", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0 and out.exists(), proc.stderr[-500:]
    ref = prusaslicer_reported_time(out.read_text())
    assert ref and ref > 60
    fw = estimate_file(out, MachineLimits(print_acceleration=1.0))  # the file's M204 must win
    assert fw.limits_from_gcode and fw.limits.print_acceleration == lim.print_acceleration
    # PrusaSlicer's estimate has no heating: compare our motion time
    assert fw.motion_s == pytest.approx(ref, rel=0.03)
    ps = estimate_file(out, lim, planner="prusaslicer")
    assert ps.total_s == pytest.approx(ref, abs=1.5)


def _outward_box_stl(path, size, at=(0.0, 0.0)):
    from holeopt.mesh import save_stl

    tri = _box_triangles(*size)
    centre = np.array(size) / 2.0
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    inward = np.einsum("ij,ij->i", n, tri.mean(axis=1) - centre) < 0
    tri[inward] = tri[inward][:, ::-1]
    save_stl(path, tri + np.array([at[0], at[1], 0.0]))


@pytest.mark.skipif(shutil.which("CuraEngine") is None, reason="CuraEngine is not on PATH (apt-get install cura-engine)")
def test_estimate_command_shows_curas_own_time(tmp_path):
    """On CuraEngine's G-code, as Cura saves it (the real header it logs after slicing in place of its
    ;TIME:6666 placeholder), `stl2gcode estimate` prints Cura's ;TIME: beside ours and which limits it
    assumed (CuraEngine sends no M201/M203)."""
    import json

    from gcodegen.estimate import estimate_command

    resources = "/usr/share/cura/resources"
    definition = f"{resources}/definitions/creality_ender3.def.json"
    if not os.path.exists(definition):
        pytest.skip(f"{definition} missing (apt-get install cura)")
    stl = tmp_path / "box.stl"
    _outward_box_stl(stl, (20.0, 15.0, 6.0), at=(100.0, 100.0))
    raw = tmp_path / "engine.gcode"
    env = dict(os.environ, CURA_ENGINE_SEARCH_PATH=f"{resources}/definitions:{resources}/extruders")
    proc = subprocess.run(["CuraEngine", "slice", "-v", "-j", definition, "-s", "machine_gcode_flavor=RepRap (Marlin/Sprinter)",
                           "-e0", "-s", "machine_nozzle_size=0.4", "-l", str(stl), "-o", str(raw)],
                          capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0 and raw.exists(), proc.stderr[-500:]
    engine_text = raw.read_text()
    assert ";TIME:6666\n" in engine_text  # the command line's placeholder
    text = estimate_command(raw)
    assert "Cura's own estimate: none in the file (;TIME:6666 is CuraEngine's placeholder" in text
    header = proc.stderr.split("Gcode header after slicing:\n")[1].split("End of gcode header.")[0]
    cura_s = int(re.search(r"^;TIME:(\d+)$", header, re.MULTILINE).group(1))
    assert cura_s > 60
    saved = tmp_path / "cura.gcode"
    saved.write_text(header.rstrip("\n") + engine_text[engine_text.index("\n\n"):])
    text = estimate_command(saved)
    est = estimate_file(saved)
    assert f"Cura's own estimate: {format_duration(cura_s)} (its ;TIME:; ours {format_duration(est.total_s)}" in text
    assert 0.5 < est.motion_s / cura_s < 2.0  # the same print, estimated two ways
    assumed = [line for line in text.splitlines() if line.startswith("limits assumed:")]
    assert len(assumed) == 1 and "no M201/M203" in assumed[0] and "the defaults (the profile schema's" in assumed[0]
    assert "feedrate X200 Y200 Z12 E120 mm/s" in assumed[0]  # MachineLimits() = the schema's [limits]
    data = json.loads(estimate_command(saved, profile="ender3", as_json=True))
    assert data["cura_estimate_s"] == cura_s and data["prusaslicer_estimate_s"] is None
    assert data["assumed_limits"]["from"] == "the ender3 profile's"
    assert data["assumed_limits"]["limits"]["max_feedrate"] == list(load_profile("ender3", "pla").limits.max_feedrate)
    # a file that sets its limits assumes none
    with_limits = tmp_path / "limits.gcode"
    with_limits.write_text("M201 X500 Y500 Z100 E5000\nM203 X300 Y300 Z10 E60\n" + saved.read_text())
    assert "limits assumed" not in estimate_command(with_limits)


# ---------------------------------------------------------------- move blocks (our writer's items)


def _differing_fields(a, b) -> list[str]:
    """Names of the Estimate fields in which `a` and `b` differ (exactly; arrays element by element)."""
    out = []
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            same = x.shape == y.shape and x.dtype == y.dtype and np.array_equal(x, y, equal_nan=True)
        else:
            same = x == y
        if not same:
            out.append(f.name)
    return out


def _block(lines: list[str], z: float, feed: float) -> MoveBlock:
    """A MoveBlock of ``G1 X Y E`` lines (and comment lines, ';…') at logical Z `z`, its numbers read
    from the words."""
    moves = [k for k, line in enumerate(lines) if not line.startswith(";")]
    words = [{w[0]: float(w[1:]) for w in lines[k].split()[1:]} for k in moves]
    targets = np.array([[w["X"], w["Y"], z, w["E"]] for w in words]).reshape(-1, 4)
    move_lines = None if len(moves) == len(lines) else np.array(moves)
    return MoveBlock(targets, feed, "F" in words[0], len(lines), "".join(line + "\n" for line in lines), move_lines)


def _items(parts) -> GcodeItems:
    """GcodeItems from a list of text chunks and MoveBlocks."""
    return GcodeItems(parts)


#: every state a block can meet: G92 offsets, M82 / M83, M220, a limit change and stops just
#: before a block, lines that move nothing (first and inside a block), wipes, heater waits after
#: blocks, relative XYZ (G91) and inches (G20), where the block's text must be read instead
BLOCK_PROGRAM = [
    "M201 X1000 Y1000 Z200 E5000\nM204 P1250 R1250 T1250\nM205 X8.00 Y8.00 Z0.40 E1.50\n"
    "M104 S215\nM140 S60\nM190 S60\nM109 S215\nG28\nG21\nG90\nM83\nG92 E0\n;LAYER_CHANGE\n;Z:0.2\n"
    "G1 Z0.200 F720\nG0 X10.000 Y10.000 F9000\nG1 E0.80000 F2100 ; unretract\n;TYPE:Perimeter\n",
    _block(["G1 X20.000 Y10.000 E0.50000 F1800", "G1 X20.000 Y20.000 E0.50000", "G1 X20.000 Y20.000 E0.00000",
            "G1 X10.000 Y20.000 E0.50000"], 0.2, 1800),
    "G4 P200\nM204 P800\n",
    _block(["G1 X10.000 Y20.000 E0.00000", "G1 X10.000 Y10.000 E0.50000"], 0.2, 1800),
    ";WIPE_START\n",
    _block(["G1 X12.000 Y10.000 E-0.10000 F3000"], 0.2, 3000),
    ";WIPE_END\nM220 S50\n",
    _block(["G1 X15.000 Y15.000 E0.30000", ";WIDTH:0.3", "G1 X15.500 Y15.000 E0.01000", "G1 X15.500 Y15.000 E0.00000",
            ";WIDTH:0.31", ";WIDTH:0.32", "G1 X15.700 Y15.100 E0.01000"], 0.2, 3000),
    _block(["G1 X16.000 Y15.000 E0.20000 F1200", "G1 X16.500 Y15.250 E0.02000"], 0.2, 1200),
    "M220 S100\nG92 X0 Y0 E0\n;TYPE:Solid infill\n",
    _block(["G1 X5.000 Y5.000 E0.30000 F1500", "G1 X0.000 Y0.000 E0.00000", "G1 X0.000 Y0.000 E0.00000"], 0.2, 1500),
    "M82\nG92 E0\n",
    _block(["G1 X6.000 Y5.000 E1.00000", "G1 X6.000 Y6.000 E2.00000", "G1 X6.000 Y6.000 E2.00000"], 0.2, 1500),
    ";LAYER_CHANGE\n;Z:0.4\nG1 Z0.400 F720\nM109 S220\n",
    _block(["G1 X7.000 Y6.000 E2.50000 F1800"], 0.4, 1800),
    "G91\n",
    _block(["G1 X1.000 Y1.000 E0.10000"], 0.4, 1800),
    "G90\nG20\n",
    _block(["G1 X0.400 Y0.300 E2.60000"], 0.4, 1800),
    "G21\nM400\n",
    _block(["G1 X9.000 Y9.000 E3.00000 F2400", "G1 X9.000 Y12.000 E3.10000"], 0.4, 2400),
    "G4 S1\nM84\n",
]


@pytest.mark.parametrize("flavor", ["marlin2", "marlin", "klipper"])
@pytest.mark.parametrize("planner", ["firmware", "prusaslicer"])
@pytest.mark.parametrize("layers", ["layer_change", "cura", "z"])
def test_move_blocks_estimate_as_their_text(flavor, planner, layers):
    parts = list(BLOCK_PROGRAM)
    if layers != "layer_change":
        new = ";LAYER:0\n" if layers == "cura" else ""
        parts = [p.replace(";LAYER_CHANGE\n", new) if isinstance(p, str) else p for p in parts]
    items = _items(parts)
    text = items.text()
    lim = MachineLimits(junction_deviation=0.02) if flavor == "marlin2" else MachineLimits()
    ref = estimate_gcode(text, lim, flavor, planner=planner)
    assert ref.moves > 15 and (planner == "prusaslicer" or ref.dwell_s > 0 and ref.heating_s > 0)
    assert _differing_fields(estimate_gcode(items, lim, flavor, planner=planner), ref) == []


def test_a_move_block_that_goes_nowhere_makes_no_move():
    # the only moves after the layer tag go nowhere: as in the text, no move carries the tag, so
    # the layers come from Z (two), not from the tags (one)
    parts = ["M83\nG1 X10 Y0 E1 F1200\nG1 Z0.4\nG1 X20 E1\n;LAYER_CHANGE\n",
             _block(["G1 X20.000 Y0.000 E0.00000", "G1 X20.000 Y0.000 E0.00000"], 0.4, 1200)]
    ref = estimate_gcode(_items(parts).text())
    assert len(ref.per_layer) == 2
    assert _differing_fields(estimate_gcode(_items(parts)), ref) == []


def test_move_blocks_that_disagree_with_their_text_are_caught():
    items = _items(BLOCK_PROGRAM)
    ref = estimate_gcode(items.text())
    i = next(k for k, p in enumerate(BLOCK_PROGRAM) if isinstance(p, MoveBlock))
    # one line too many: every later line number is off
    longer = list(BLOCK_PROGRAM)
    longer[i] = dataclasses.replace(longer[i], lines=longer[i].lines + 1)
    assert "move_lines" in _differing_fields(estimate_gcode(_items(longer)), ref)
    # numbers that are not the text's
    moved = list(BLOCK_PROGRAM)
    moved[i] = dataclasses.replace(moved[i], targets=moved[i].targets + [0.001, 0.0, 0.0, 0.0])
    assert "total_s" in _differing_fields(estimate_gcode(_items(moved)), ref)
    # a block that lost its Z
    flat = list(BLOCK_PROGRAM)
    flat[i] = dataclasses.replace(flat[i], targets=flat[i].targets * [1.0, 1.0, 0.0, 1.0])
    with pytest.raises(EstimateError, match="Z"):
        estimate_gcode(_items(flat))


#: fixture part, CLI options: marlin2 relative / absolute E, Cura comments, Klipper, Marlin 1,
#: supports with junction deviation (each in one orientation: the build-time tie-break would slice
#: the trestle twice, and what is checked here is the writer's items against its text)
RENDER_CASES = {
    "mk3s": ("trestle", ["--orient", "keep"]),
    "marlin2-absolute-e-cura": ("trestle", ["--orient", "keep", "--comments", "cura", "--set", "printer.relative_e=false"]),
    "voron-klipper": ("trestle", ["--orient", "keep", "--profile", "voron24_300"]),
    "ender3-marlin1": ("trestle", ["--orient", "keep", "--profile", "ender3", "--comments", "cura"]),
    "supports-jd": ("trestle", ["--orient", "90,0", "--support", "everywhere", "--set", "limits.junction_deviation=0.02"]),
}


@pytest.fixture(scope="module", params=list(RENDER_CASES))
def rendered(request, tmp_path_factory):
    """(GcodeBody, limits, flavor, what make_gcode estimated from) of a fixture part sliced by the CLI."""
    pytest.importorskip("manifold3d")
    import gcodegen.pipeline as pipeline
    from holeopt.mesh import save_stl
    from plugin.cli import main
    from tests.fixtures.parts import all_parts

    name, options = RENDER_CASES[request.param]
    tmp = tmp_path_factory.mktemp(request.param)
    stl = tmp / f"{name}.stl"
    save_stl(stl, all_parts()[name]().triangles)
    seen = {}

    def render(*args, **kw):
        seen["body"] = pipeline_render(*args, **kw)
        return seen["body"]

    def estimate(source, limits, flavor="marlin2", **kw):
        seen.update(source=source, limits=limits, flavor=flavor)
        return pipeline_estimate(source, limits, flavor, **kw)

    pipeline_render, pipeline_estimate = pipeline.render_body, pipeline.estimate_gcode
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(pipeline, "render_body", render)
        mp.setattr(pipeline, "estimate_gcode", estimate)
        assert main([str(stl), "-o", str(tmp / "out.gcode"), *options]) == 0
    return seen["body"], seen["limits"], seen["flavor"], seen["source"]


def test_rendered_items_are_the_text_and_its_numbers(rendered):
    body, _limits, _flavor, source = rendered
    assert source is body.items  # make_gcode estimates from the items
    assert body.items.text() == body.text
    blocks = [b for b in body.items if isinstance(b, MoveBlock)]
    assert len(blocks) > 10 and sum(b.lines for b in blocks) > 0.5 * body.text.count("\n")
    z = None
    for item in body.items:
        if isinstance(item, str):
            for m in re.finditer(r"^G[01] .*?\bZ(-?[\d.]+)", item, re.M):
                z = float(m.group(1))
            continue
        every = item.text.splitlines()
        moves = [k for k, line in enumerate(every) if not line.startswith(";")]
        lines = [every[k] for k in moves]
        assert item.lines == len(every) and len(lines) == len(item.targets) and item.targets.dtype == np.float64
        # comment lines among the moves: only a variable-width path's ;WIDTH: changes, never first
        assert all(every[k].startswith(";WIDTH:") for k in set(range(len(every))) - set(moves)) and moves[:1] == [0]
        np.testing.assert_array_equal(np.arange(len(every)) if item.move_lines is None else item.move_lines, moves)
        words = [dict((w[0], float(w[1:])) for w in line.split()[1:]) for line in lines]
        assert all(line.startswith("G1 X") for line in lines)
        assert [("F" in w) for w in words] == [item.sets_feed] + [False] * (len(words) - 1)
        if item.sets_feed:
            assert words[0]["F"] == item.feed
        # exactly the floats the text reads as; Z the last Z the text moved to
        np.testing.assert_array_equal(item.targets, [[w["X"], w["Y"], z, w["E"]] for w in words])


@pytest.mark.parametrize("planner", ["firmware", "prusaslicer"])
def test_rendered_items_estimate_as_the_text(rendered, planner):
    body, limits, flavor, _source = rendered
    ref = estimate_gcode(body.text, limits, flavor, planner=planner)
    assert ref.moves > 1000
    assert _differing_fields(estimate_gcode(body.items, limits, flavor, planner=planner), ref) == []
    # ... from the numbers: the same without the blocks' text
    blank = GcodeItems(dataclasses.replace(b, text="") if isinstance(b, MoveBlock) else b for b in body.items)
    assert _differing_fields(estimate_gcode(blank, limits, flavor, planner=planner), ref) == []
