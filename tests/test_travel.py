"""Travel and cooling (issue 14 part 2): combing inside the part, retraction and z-hop only when a travel
leaves it, wipe on retract, seam gap, fan by layer time and bridge fan — checked on the G-code written
(parsed back) and, end to end, with the independent yardstick tests/reference/travel_measures.py."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from shapely.geometry import LineString, Point, box

from gcodegen.profile import load_profile
from gcodegen.toolpath import LayerPaths, Path
from gcodegen.travel import LayerTravel, combing_inset
from gcodegen.writer import layer_fan_speed, needs_retraction, write_gcode
from tests.test_writer import body_only, simulate

OFFSET = (100.0, 100.0)
HOLE_R = 5.0
#: a 40 × 40 mm island with a Ø10 mm hole in the middle (part frame, centred on the origin)
PLATE = box(-20.0, -20.0, 20.0, 20.0).difference(Point(0.0, 0.0).buffer(HOLE_R, quad_segs=32))
HOLE = Point(0.0, 0.0).buffer(HOLE_R, quad_segs=32)


def profile(*overrides):
    return load_profile("prusa_mk3s", "pla", list(overrides))


def loop(cx, cy, half):
    """A square loop (4, 2) centred on (cx, cy)."""
    return np.array([[cx - half, cy - half], [cx + half, cy - half], [cx + half, cy + half], [cx - half, cy + half]])


def travel_moves(moves, layer=None):
    """XY moves without extrusion (part frame: the bed offset taken off)."""
    return [m for m in moves if m["de"] == 0 and (m["x"], m["y"]) != (m["x0"], m["y0"])
            and (layer is None or m["layer"] == layer)]


def segments_of(moves):
    return [LineString([(m["x0"] - OFFSET[0], m["y0"] - OFFSET[1]), (m["x"] - OFFSET[0], m["y"] - OFFSET[1])])
            for m in moves]


def commands(text):
    return [line.split(";", 1)[0].strip() for line in text.splitlines() if line.split(";", 1)[0].strip()]


# -- the planner ---------------------------------------------------------------------------------


def test_a_travel_across_a_hole_goes_round_it_inside_the_island():
    planner = LayerTravel([PLATE], np.array(OFFSET), combing_inset(0.45))
    a, b = np.array([85.0, 100.0]), np.array([115.0, 100.0])  # machine XY, either side of the hole
    travel = planner.plan(a, b)
    path = LineString(travel.points - OFFSET)
    assert not travel.leaves_part
    assert not path.intersects(HOLE.buffer(0.4))  # keeps off the hole's outer perimeter (0.45 mm bead)
    assert PLATE.buffer(-0.05).covers(path)
    assert 30.0 < travel.length < np.pi * (HOLE_R + 1.0) + 20.0 + 2.0  # round the hole, not round the plate
    assert np.allclose(travel.points[0], a) and np.allclose(travel.points[-1], b)


def test_a_combed_detour_longer_than_the_cap_goes_straight_and_retracts():
    a, b = np.array([85.0, 100.0]), np.array([115.0, 100.0])  # 30 mm apart across the Ø10 hole
    uncapped = LayerTravel([PLATE], np.array(OFFSET), combing_inset(0.45)).plan(a, b)
    detour = uncapped.length - 30.0
    assert 1.0 < detour < 15.0 and not uncapped.leaves_part  # round the hole, not round the plate
    roomy = LayerTravel([PLATE], np.array(OFFSET), combing_inset(0.45), max_detour=detour + 0.5).plan(a, b)
    assert np.array_equal(roomy.points, uncapped.points) and not roomy.leaves_part
    capped = LayerTravel([PLATE], np.array(OFFSET), combing_inset(0.45), max_detour=detour - 0.5).plan(a, b)
    assert capped.leaves_part and len(capped.points) == 2 and capped.length == pytest.approx(30.0)
    r = profile("retraction.combing_max_detour=0.5").retraction
    assert r.combing_max_detour == 0.5 and needs_retraction(capped, r) and not needs_retraction(uncapped, r)


def test_with_a_short_detour_cap_the_written_travel_crosses_the_hole_and_retracts():
    for cap, crosses, retractions in ((0, False, 1), (50, False, 1), (0.3, True, 2)):  # the detour: ~0.9 mm
        prof = profile("retraction.retract_on_layer_change=false", f"retraction.combing_max_detour={cap}")
        text = body_only(write_gcode(_two_sides_layer(PLATE), prof, OFFSET))
        between = travel_moves(simulate(text)[0])[1:]  # the first travel goes to the first loop
        assert any(seg.intersects(HOLE) for seg in segments_of(between)) is crosses
        assert text.split(";LAYER_CHANGE\n", 1)[1].count(" E-") == retractions


def test_a_travel_that_sees_its_end_goes_straight_and_one_to_another_island_leaves_the_part():
    other = box(30.0, -20.0, 50.0, 20.0)
    planner = LayerTravel([PLATE, other], np.array(OFFSET), combing_inset(0.45))
    straight = planner.plan(np.array([85.0, 85.0]), np.array([115.0, 85.0]))
    assert len(straight.points) == 2 and not straight.leaves_part
    across = planner.plan(np.array([115.0, 85.0]), np.array([140.0, 85.0]))
    assert across.leaves_part and len(across.points) == 2
    r = profile().retraction
    assert needs_retraction(across, r) and not needs_retraction(straight, r)


# -- the writer ----------------------------------------------------------------------------------


def _two_sides_layer(boundaries):
    """One layer: a small loop left of the hole, then one right of it (the travel between meets the hole)."""
    paths = [Path("perimeter", loop(-15.0, 0.0, 2.0), True, 0.45), Path("perimeter", loop(15.0, 0.0, 2.0), True, 0.45)]
    return [LayerPaths(0, 0.2, 0.2, paths, boundaries=boundaries)]


def test_combed_travel_does_not_cross_the_hole_or_retract():
    prof = profile("retraction.retract_on_layer_change=false", "retraction.z_hop=0.4")
    text = body_only(write_gcode(_two_sides_layer(PLATE), prof, OFFSET))
    moves, _ = simulate(text)
    between = travel_moves(moves)[1:]  # the first travel goes to the first loop
    assert between and not any(seg.intersects(HOLE) for seg in segments_of(between))
    layer = text.split(";LAYER_CHANGE\n", 1)[1]
    assert layer.count(" E-") == 1 and "lift Z" not in layer  # only the retraction at the end of the print
    # without the islands the same travel runs straight over the hole and retracts
    plain = body_only(write_gcode(_two_sides_layer(None), prof, OFFSET))
    plain_moves, _ = simulate(plain)
    assert any(seg.intersects(HOLE) for seg in segments_of(travel_moves(plain_moves)[1:]))
    assert plain.split(";LAYER_CHANGE\n", 1)[1].count(" E-") == 2


def test_travel_over_air_retracts_and_hops_only_when_leaving():
    left, right = box(-30.0, -10.0, -10.0, 10.0), box(10.0, -10.0, 30.0, 10.0)
    paths = [Path("perimeter", loop(-25.0, 0.0, 2.0), True, 0.45), Path("perimeter", loop(-15.0, 0.0, 2.0), True, 0.45),
             Path("perimeter", loop(20.0, 0.0, 2.0), True, 0.45)]
    layers = [LayerPaths(0, 0.2, 0.2, paths, boundaries=[np.asarray(left.exterior.coords)[:-1],
                                                          np.asarray(right.exterior.coords)[:-1]])]
    prof = profile("retraction.retract_on_layer_change=false", "retraction.z_hop=0.4", "retraction.wipe=false")
    cmds = commands(body_only(write_gcode(layers, prof, OFFSET)).split(";LAYER_CHANGE\n", 1)[1].split("M107")[0])
    retracts = [i for i, c in enumerate(cmds) if c.startswith("G1 E-")]
    lifts = [i for i, c in enumerate(cmds) if c == "G1 Z0.600 F720"]
    # one retraction and one hop before the travel from the left island to the right one (the 6 mm
    # travel inside the left island neither retracts nor hops), and the retraction at the end
    assert len(retracts) == 2 and len(lifts) == 1 and lifts[0] == retracts[0] + 1
    assert cmds[lifts[0] + 1].startswith("G1 X") and float(cmds[lifts[0] + 1].split("X")[1].split()[0]) > 110.0
    # hopping on every retracting travel when asked
    prof = profile("retraction.retract_on_layer_change=false", "retraction.z_hop=0.4", "retraction.wipe=false",
                   "retraction.combing_max_distance=2", "retraction.z_hop_only_when_leaving=false")
    cmds = commands(body_only(write_gcode(layers, prof, OFFSET)).split(";LAYER_CHANGE\n", 1)[1].split("M107")[0])
    assert sum(c.startswith("G1 E-") for c in cmds) == 3 and sum(c == "G1 Z0.600 F720" for c in cmds) == 2


def test_wipe_moves_back_along_the_last_loop_while_retracting():
    first = loop(-25.0, 0.0, 4.0)
    paths = [Path("external_perimeter", first, True, 0.45), Path("perimeter", loop(20.0, 0.0, 2.0), True, 0.45)]
    layers = [LayerPaths(0, 0.2, 0.2, paths, boundaries=[np.asarray(box(-30, -5, -20, 5).exterior.coords)[:-1]])]
    prof = profile("retraction.retract_on_layer_change=false", "retraction.wipe=true", "retraction.wipe_distance=1.5")
    moves, _ = simulate(body_only(write_gcode(layers, prof, OFFSET)))
    second_starts = next(i for i, m in enumerate(moves) if m["type"] == "Perimeter" and m["de"] > 0)
    wipes = [m for m in moves[:second_starts] if m["de"] < 0 and (m["x"], m["y"]) != (m["x0"], m["y0"])]
    assert wipes
    ring = LineString(np.vstack([first, first[:1]]) + OFFSET)
    assert all(ring.distance(Point(m["x"], m["y"])) < 1e-3 for m in wipes)  # on the loop just printed
    length = sum(np.hypot(m["x"] - m["x0"], m["y"] - m["y0"]) for m in wipes)
    assert length == pytest.approx(1.5, abs=2e-3)
    assert sum(m["de"] for m in wipes) == pytest.approx(-prof.retraction.length, abs=1e-5)  # the whole retraction


def test_seam_gap_leaves_the_loop_short_by_the_set_distance():
    layers = [LayerPaths(0, 0.2, 0.2, [Path("external_perimeter", loop(0.0, 0.0, 5.0), True, 0.45)])]
    for percent in (0.0, 15.0, 50.0):
        prof = profile(f"print.seam_gap={percent}", "retraction.wipe=false")
        moves, _ = simulate(body_only(write_gcode(layers, prof, OFFSET)))
        ext = [m for m in moves if m["de"] > 0 and m["type"] == "External perimeter"]
        start, end = (ext[0]["x0"], ext[0]["y0"]), (ext[-1]["x"], ext[-1]["y"])
        gap = percent / 100.0 * prof.printer.nozzle_diameter
        assert np.hypot(end[0] - start[0], end[1] - start[1]) == pytest.approx(gap, abs=1.5e-3)
        assert sum(np.hypot(m["x"] - m["x0"], m["y"] - m["y0"]) for m in ext) == pytest.approx(40.0 - gap, abs=2e-3)


# -- cooling -------------------------------------------------------------------------------------


def test_fan_follows_the_layer_time_and_bridges_get_the_bridge_fan():
    cool = ("cooling.fan_speed=80", "cooling.min_fan_speed=20", "cooling.min_layer_time=5",
            "cooling.fan_below_layer_time=60", "cooling.disable_fan_first_layers=1", "cooling.bridge_fan_speed=100")
    prof = profile(*cool)
    c = prof.cooling
    assert layer_fan_speed(2.0, c) == 80 and layer_fan_speed(100.0, c) == 20
    assert layer_fan_speed(32.5, c) == pytest.approx(50.0)
    sizes = [1.0, 2.0, 40.0, 120.0]  # 8, 16, 320 and 6 × 720 mm of loops: short to long layers
    layers, z = [], 0.0
    for i, half in enumerate(sizes):
        z += 0.2
        paths = [Path("perimeter", loop(0.0, 0.0, min(half, 90.0)), True, 0.45)] * (1 if half < 100 else 6)
        if i == 3:
            paths.append(Path("bridge_infill", np.array([[-5.0, 0.0], [5.0, 0.0]]), False, 0.45))
            paths.append(Path("perimeter", loop(0.0, 0.0, 1.0), True, 0.45))
        layers.append(LayerPaths(i, round(z, 3), 0.2, paths))
    text = body_only(write_gcode(layers, prof, (125.0, 105.0), check_bounds=False))
    per_layer = text.split(";LAYER_CHANGE\n")[1:]
    fans = [[line for line in chunk.splitlines() if line.startswith(("M106", "M107"))] for chunk in per_layer]
    assert fans[0] == []  # the fan stays off on the first layer (the preamble turned it off)
    assert fans[1] == ["M106 S204 ; enable fan"]  # a short layer: the maximum, 80 %
    pwm = [int(f[0].split()[1][1:]) for f in fans[2:]]
    assert 51 < pwm[0] < 204  # between: scaled by the layer time
    assert pwm[1] == 51  # a long layer: the minimum, 20 %
    assert fans[3][1:3] == ["M106 S255 ; enable fan", "M106 S51 ; enable fan"]  # bridge at 100 %, then back


def test_same_input_same_bytes():
    prof = profile("retraction.wipe=true")
    texts = {write_gcode(_two_sides_layer(PLATE), prof, OFFSET) for _ in range(2)}
    assert len(texts) == 1


# -- end to end, measured by the independent yardstick --------------------------------------------


def test_combing_cuts_wall_crossings_and_retractions_on_a_plate_with_holes(tmp_path):
    pytest.importorskip("manifold3d")
    stl = pytest.importorskip("stl")
    from tests.fixtures.parts import plate_through_holes
    from tests.reference.travel_measures import measure

    part = plate_through_holes(thickness=2.0)
    m = stl.mesh.Mesh(np.zeros(len(part.triangles), dtype=stl.mesh.Mesh.dtype))
    m.vectors = part.triangles
    path = tmp_path / "plate.stl"
    m.save(str(path))
    results = {}
    for combing in ("true", "false"):
        out = tmp_path / f"plate_{combing}.gcode"
        subprocess.run([sys.executable, "-m", "plugin.cli", str(path), "-o", str(out), "--orient", "keep",
                        "--layers", "uniform", "--layer-height", "0.2", "--first-layer", "0.2", "--min-layer", "0.2",
                        "--set", f"retraction.combing={combing}", "--jobs", "1"], check=True, capture_output=True)
        results[combing] = measure(path, out)
    on, off = results["true"], results["false"]
    assert on.aligned > 0.99 and off.aligned > 0.99  # the yardstick matched the G-code to the part
    assert on.wall_crossings < 0.5 * off.wall_crossings
    assert on.retractions < 0.5 * off.retractions
    assert on.open_air_mm < 0.5 * off.open_air_mm


def test_the_estimate_reads_wipe_moves_from_the_writers_blocks_as_from_the_text():
    from gcodegen.estimate import estimate_gcode
    from gcodegen.writer import render_body

    prof = profile("retraction.wipe=true", "retraction.retract_on_layer_change=true")
    layers = _two_sides_layer(None) + [LayerPaths(1, 0.4, 0.2, _two_sides_layer(None)[0].paths)]
    body = render_body(layers, prof, OFFSET)
    from_items = estimate_gcode(body.items, prof.limits, prof.printer.flavor)
    from_text = estimate_gcode(body.text, prof.limits, prof.printer.flavor)
    assert from_items.per_kind.get("wipe", 0.0) > 0.0
    assert from_items.total_s == pytest.approx(from_text.total_s, rel=1e-9)
