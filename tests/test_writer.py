"""G-code writer: extrusion amounts, retraction, Z, temperatures, fan, cooling slow-down, placeholders,
flavours, comment styles, header/footer, determinism, atomic output. Checks parse the G-code written."""

from __future__ import annotations

import io
import math
import re
import tomllib

import numpy as np
import pytest

from gcodegen.profile import load_profile
from gcodegen.bead import cross_section_area, width_from_area
from gcodegen.toolpath import KINDS, ROUND_KINDS, LayerPaths, Path
from gcodegen.writer import (
    CURA_TYPES,
    PRUSA_TYPES,
    assemble,
    fmt_num,
    format_duration,
    render_body,
    stadium_area,
    write_gcode,
)
from holeopt.errors import UserError

OFFSET = (100.0, 100.0)
SQUARE = np.array([[0.0, 0.0], [20.0, 0.0], [20.0, 20.0], [0.0, 20.0]])


def profile(printer="prusa_mk3s", material="pla", *overrides):
    return load_profile(printer, material, list(overrides))


def square_layers(zs, kind="perimeter", width=0.45, size=1.0, paths_per_layer=1):
    out, prev = [], 0.0
    for i, z in enumerate(zs):
        paths = [Path(kind, SQUARE * size + 2.0 * k, True, width) for k in range(paths_per_layer)]
        out.append(LayerPaths(i, z, z - prev, paths))
        prev = z
    return out


_WORD = re.compile(r"([A-Z])(-?\d+(?:\.\d*)?|-?\.\d+)")


def simulate(text):
    """A small G-code interpreter: returns a list of move dicts and the comment/command events."""
    x = y = z = e = 0.0
    f = 0.0
    relative = False
    state = {"type": None, "width": None, "height": None, "layer": -1}
    moves, events = [], []
    for raw in text.splitlines():
        code, _, comment = raw.partition(";")
        code = code.strip()
        if not code:
            c = raw.strip()
            if c.startswith(";TYPE:"):
                state["type"] = c[6:]
            elif c.startswith(";WIDTH:"):
                state["width"] = float(c[7:])
            elif c.startswith(";HEIGHT:"):
                state["height"] = float(c[8:])
            elif c in (";LAYER_CHANGE",) or c.startswith(";LAYER:"):
                state["layer"] += 1
            if c:
                events.append(("comment", c, state["layer"]))
            continue
        cmd = code.split()[0]
        words = {k: float(v) for k, v in _WORD.findall(code[len(cmd) :])}
        events.append(("cmd", code, state["layer"]))
        if cmd == "M82":
            relative = False
        elif cmd == "M83":
            relative = True
        elif cmd == "G92" and "E" in words:
            e = words["E"]
        elif cmd in ("G0", "G1"):
            nx, ny, nz = words.get("X", x), words.get("Y", y), words.get("Z", z)
            f = words.get("F", f)
            de = 0.0
            if "E" in words:
                de = words["E"] if relative else words["E"] - e
                e = e + words["E"] if relative else words["E"]
            moves.append(
                dict(
                    x0=x, y0=y, x=nx, y=ny, z=nz, de=de, f=f, cmd=cmd,
                    xy=math.hypot(nx - x, ny - y), type=state["type"], width=state["width"],
                    height=state["height"], layer=state["layer"], line=raw,
                )
            )
            x, y, z = nx, ny, nz
    return moves, events


def body_only(text):
    """The part between the header and the config footer (the executable G-code)."""
    return text.split("\n\n", 1)[1].split("; stl2gcode_config = begin")[0]


# -- extrusion --------------------------------------------------------------------------------


@pytest.mark.parametrize("relative", [False, True])
@pytest.mark.parametrize("height", [0.07, 0.1, 0.15, 0.2, 0.25])
def test_e_per_mm_is_the_bead_formula_for_every_kind(relative, height):
    """Stadium beads (w − h)·h + π h²/4 for every kind but the bridges, which are round beads π w²/4."""
    prof = profile("prusa_mk3s", "pla", f"printer.relative_e={'true' if relative else 'false'}", "print.extrusion_multiplier=0.95")
    widths = {k: 0.4 + 0.02 * i for i, k in enumerate(KINDS)}
    paths = [Path(k, SQUARE + 3.0 * i, i % 2 == 0, widths[k]) for i, k in enumerate(KINDS)]
    layers = [LayerPaths(0, 0.2, 0.2, list(paths)), LayerPaths(1, 0.2 + height, height, list(paths))]
    text = write_gcode(layers, prof, OFFSET)
    moves, _ = simulate(body_only(text))
    area_f = math.pi * 1.75**2 / 4
    seen = set()
    for m in moves:
        if m["de"] > 0 and m["xy"] > 0 and m["layer"] == 1:
            shown = {k: float(width_from_area(cross_section_area(w, height, "round"), height)) if k in ROUND_KINDS else w for k, w in widths.items()}
            kind = next(k for k in KINDS if PRUSA_TYPES[k] == m["type"] and abs(float(fmt_num(shown[k])) - m["width"]) < 1e-9)
            area = math.pi * widths[kind] ** 2 / 4 if kind in ROUND_KINDS else stadium_area(widths[kind], height)
            expected = area * 0.95 / area_f
            assert m["height"] == pytest.approx(height)
            assert m["de"] / m["xy"] == pytest.approx(expected, rel=2e-3, abs=2e-5)
            seen.add(kind)
    assert seen == set(KINDS)


def test_stadium_area_formula():
    w, h = 0.45, 0.2
    assert stadium_area(w, h) == pytest.approx((w - h) * h + math.pi * (h / 2) ** 2)


def test_filament_totals_match_the_e_moves():
    prof = profile("ender3", "petg")  # absolute E
    layers = square_layers([0.2, 0.4, 0.6], paths_per_layer=3)
    body = render_body(layers, prof, OFFSET)
    # count the print moves only (the start G-code's purge line extrudes too)
    moves, _ = simulate("M82\n" + body.text[body.layer_offsets[0] :])
    extruded = sum(m["de"] for m in moves if m["xy"] > 0 and m["de"] > 0)
    assert body.filament_mm == pytest.approx(extruded, rel=1e-4)
    assert body.filament_cm3 == pytest.approx(body.filament_mm * math.pi * 1.75**2 / 4 / 1000)
    assert body.filament_g == pytest.approx(body.filament_cm3 * 1.27)
    text = assemble(body, 3723.4)
    assert f"; filament used [mm] = {body.filament_mm:.2f}" in text
    assert f"; filament used [cm3] = {body.filament_cm3:.2f}" in text
    assert f"; filament used [g] = {body.filament_g:.2f}" in text
    assert "; estimated printing time (normal mode) = 1h 2m 3s" in text
    assert "; filament cost = " in text


def test_absolute_e_resets_at_each_layer_change():
    prof = profile("ender3", "pla")
    text = write_gcode(square_layers([0.2, 0.4, 0.6]), prof, OFFSET)
    assert "M82 ; use absolute distances for extrusion" in text
    chunks = text.split(";LAYER_CHANGE\n")[1:]
    assert len(chunks) == 3
    for chunk in chunks:
        assert chunk.splitlines()[2] == "G92 E0 ; reset extrusion distance"
    rel = write_gcode(square_layers([0.2, 0.4]), profile("prusa_mk3s", "pla"), OFFSET)
    assert "M83 ; use relative distances for extrusion" in rel
    assert "G92 E0 ; reset" not in body_only(rel).split(";LAYER_CHANGE", 1)[1]


def test_closed_paths_return_to_their_first_point_and_open_ones_do_not():
    prof = profile("prusa_mk3s", "pla", "retraction.length=0", "print.seam_gap=0")
    layers = [LayerPaths(0, 0.2, 0.2, [Path("external_perimeter", SQUARE, True, 0.45), Path("solid_infill", SQUARE + 30, False, 0.45)])]
    moves, _ = simulate(body_only(write_gcode(layers, prof, OFFSET)))
    ext = [m for m in moves if m["de"] > 0 and m["type"] == "External perimeter"]
    assert len(ext) == 4 and (ext[-1]["x"], ext[-1]["y"]) == (100.0, 100.0)
    solid = [m for m in moves if m["de"] > 0 and m["type"] == "Solid infill"]
    assert len(solid) == 3 and (solid[-1]["x"], solid[-1]["y"]) == (130.0, 150.0)


# -- retraction, travel, Z ---------------------------------------------------------------------


def test_retraction_only_on_long_travels():
    prof = profile("prusa_mk3s", "pla", "retraction.z_hop=0", "retraction.retract_on_layer_change=false", "retraction.min_travel=2",
                   "retraction.wipe=false")
    short = Path("perimeter", SQUARE * 0.5 + [1.0, 0.0], True, 0.45)  # starts 1 mm from the end of the first
    far = Path("perimeter", SQUARE + [60.0, 0.0], True, 0.45)  # starts 60 mm away
    layers = [LayerPaths(0, 0.2, 0.2, [Path("perimeter", SQUARE, True, 0.45), short, far])]
    moves, events = simulate(body_only(write_gcode(layers, prof, OFFSET)))
    cmds = [c for kind, c, layer in events if kind == "cmd" and layer == 0]
    retracts = [i for i, c in enumerate(cmds) if c.startswith("G1 E-")]
    travels = [i for i, c in enumerate(cmds) if re.match(r"G1 X[\d.]+ Y[\d.]+ F10800$", c)]
    assert len(travels) == 3 and len(retracts) == 2
    assert travels[1] < retracts[0] < travels[2]  # only before the 60 mm travel
    assert retracts[1] > travels[2] and "G1 E" not in " ".join(cmds[retracts[1] + 1 :])  # and at the end
    assert cmds[retracts[0] + 2].startswith("G1 E0.80000")  # unretract right after the travel
    assert any(m["cmd"] == "G1" and m["de"] == 0 and m["xy"] > 50 for m in moves)


def test_retract_on_layer_change_and_z_hop():
    prof = profile("prusa_mk3s", "pla", "retraction.z_hop=0.4", "retraction.wipe=false")
    layers = square_layers([0.2, 0.4])
    layers[1] = LayerPaths(1, 0.4, 0.2, [Path("perimeter", SQUARE + 50, True, 0.45)])
    text = body_only(write_gcode(layers, prof, OFFSET))
    second = text.split(";LAYER_CHANGE\n")[2]
    lines = second.splitlines()
    assert lines[2].startswith("G1 E-0.80000")  # retract at the layer change
    assert "G1 Z0.800 F720 ; lift Z" in second and "G1 Z0.400 F720 ; restore layer Z" in second
    assert second.index("lift Z") < second.index("G1 X150.000 Y150.000") < second.index("restore layer Z")
    off = body_only(write_gcode(square_layers([0.2, 0.4]), profile("prusa_mk3s", "pla", "retraction.retract_on_layer_change=false", "retraction.z_hop=0"), OFFSET))
    assert "G1 E-" not in off.split(";LAYER_CHANGE\n")[2].split(";TYPE:")[0]


def test_z_sequence_equals_the_layer_tops():
    tops = [0.2, 0.27, 0.34, 0.41, 0.51, 0.61, 0.71, 0.78, 1.03]
    prof = profile("prusa_mk3s", "pla", "retraction.z_hop=0")
    body = render_body(square_layers(tops), prof, OFFSET)
    after = body.text[body.layer_offsets[0] :].split(";TYPE:Custom")[0]
    zs = [float(m) for m in re.findall(r"^G1 Z([\d.]+)", after, re.M)]
    assert zs == [round(t, 3) for t in tops]
    assert [float(v) for v in re.findall(r"^;Z:([\d.]+)$", body.text, re.M)] == pytest.approx(tops)
    heights = [float(v) for v in re.findall(r"^;HEIGHT:([\d.]+)$", body.text, re.M)]
    assert heights == pytest.approx(np.diff([0.0] + tops))
    assert body.layer_z == tuple(tops)


def test_g0_travel_and_travel_speed():
    prof = profile("ender3", "pla", "printer.use_g0_travel=true", "speeds.travel=120")
    text = body_only(write_gcode(square_layers([0.2]), prof, OFFSET))
    assert re.search(r"^G0 X100\.000 Y100\.000 F7200$", text, re.M)


# -- temperatures and fan -----------------------------------------------------------------------


def test_first_layer_temperatures_then_normal():
    prof = profile("ender3", "petg")  # start G-code without temperatures: the writer heats
    text = body_only(write_gcode(square_layers([0.2, 0.4, 0.6]), prof, OFFSET))
    pre, rest = text.split(";LAYER_CHANGE", 1)
    assert pre.index("M140 S85") < pre.index("M104 S235") < pre.index("M190 S85") < pre.index("M109 S235") < pre.index("G28")
    layers = rest.split(";LAYER_CHANGE")
    assert "M104" not in layers[0] and "M140" not in layers[0]
    assert "M104 S240 ; set temperature" in layers[1] and "M140 S90 ; set bed temperature" in layers[1]
    assert "M109" not in rest and "M104 S240" not in layers[2]
    # a start G-code that heats itself is left to do so
    mk3 = body_only(write_gcode(square_layers([0.2, 0.4]), profile("prusa_mk3s", "pla"), OFFSET))
    pre = mk3.split(";TYPE:Custom", 1)[0]
    assert "M104" not in pre and "M109" not in pre and "M190" not in pre
    assert "M109 S215 ; wait for extruder temp" in mk3


def test_klipper_macro_gets_the_temperatures():
    text = body_only(write_gcode(square_layers([0.25, 0.45]), profile("voron24_300", "pla"), OFFSET))
    assert "PRINT_START BED=60 HOTEND=215 EXTRUDER=215" in text
    # the macro heats (after homing): the writer adds no M104/M109/M140/M190 of its own
    assert not re.search(r"^(M104|M109|M140|M190)\b", text.split(";LAYER_CHANGE")[0], re.M)


@pytest.mark.parametrize("first_layers", [0, 1, 3])
def test_fan_off_on_the_first_layers(first_layers):
    prof = profile("prusa_mk3s", "pla", f"cooling.disable_fan_first_layers={first_layers}", "cooling.fan_speed=60")
    moves_text = write_gcode(square_layers([0.2 * (i + 1) for i in range(5)]), prof, OFFSET)
    _, events = simulate(body_only(moves_text))
    fan_on = [layer for kind, c, layer in events if kind == "cmd" and c.startswith("M106")]
    assert fan_on == [first_layers]
    assert any(c == "M106 S153" for kind, c, _ in events if kind == "cmd")
    first_off = next(layer for kind, c, layer in events if kind == "cmd" and c.startswith("M107"))
    assert first_off == -1  # fan off before the first layer
    never = write_gcode(square_layers([0.2, 0.4]), profile("prusa_mk3s", "pla", "cooling.fan_speed=0"), OFFSET)
    assert "M106" not in body_only(never)


# -- minimum layer time -------------------------------------------------------------------------


def _layer_print_time(moves, layer):
    return sum(m["xy"] / (m["f"] / 60.0) for m in moves if m["layer"] == layer and m["de"] > 0 and m["xy"] > 0)


def test_min_layer_time_slows_small_layers_only():
    prof = profile("prusa_mk3s", "pla", "cooling.min_layer_time=10", "cooling.min_print_speed=2", "speeds.first_layer=45")
    big = LayerPaths(0, 0.2, 0.2, [Path("perimeter", SQUARE * 6, True, 0.45)])  # 480 mm at 45 mm/s ≈ 10.7 s
    small = LayerPaths(1, 0.4, 0.2, [Path("perimeter", SQUARE * 0.5, True, 0.45), Path("external_perimeter", SQUARE * 0.25 + 2, True, 0.45)])
    body = render_body([big, small], prof, (10.0, 10.0))
    moves, _ = simulate(body.text)
    assert body.slowed_layers == (1,)
    f_big = {m["f"] for m in moves if m["layer"] == 0 and m["de"] > 0 and m["xy"] > 0}
    assert f_big == {2700.0}
    t_small = _layer_print_time(moves, 1)
    # extrusion time plus the (unslowed) travels and retractions reach the minimum layer time
    assert t_small < 10.0 and body.layer_times_s[1] == pytest.approx(10.0, rel=1e-3)
    f_small = sorted({m["f"] for m in moves if m["layer"] == 1 and m["de"] > 0 and m["xy"] > 0})
    assert all(f < 2700 for f in f_small) and min(f_small) >= 2 * 60
    # both speeds scaled by the same factor
    per = {m["type"]: m["f"] for m in moves if m["layer"] == 1 and m["de"] > 0 and m["xy"] > 0}
    assert per["Perimeter"] / per["External perimeter"] == pytest.approx(45 / 25, rel=0.02)


def test_min_layer_time_stops_at_min_print_speed():
    prof = profile("prusa_mk3s", "pla", "cooling.min_layer_time=60", "cooling.min_print_speed=10")
    layers = [LayerPaths(0, 0.2, 0.2, [Path("perimeter", SQUARE * 6, True, 0.45)]), LayerPaths(1, 0.4, 0.2, [Path("perimeter", SQUARE * 0.2, True, 0.45)])]
    moves, _ = simulate(render_body(layers, prof, (10.0, 10.0)).text)
    assert {m["f"] for m in moves if m["layer"] == 1 and m["de"] > 0 and m["xy"] > 0} == {600.0}
    off = render_body(layers, profile("prusa_mk3s", "pla", "cooling.min_layer_time=0"), (10.0, 10.0))
    assert off.slowed_layers == ()


# -- start/end G-code placeholders --------------------------------------------------------------


def test_placeholders_are_substituted():
    start = "M117 {printer_name}\\nM190 S{first_layer_bed_temperature}\\nM109 S{first_layer_temperature}\\n; bed {bed_size_x}x{bed_size_y}x{max_height} fil {filament_diameter} nozzle {nozzle_diameter}\\n; n={layer_count} top={max_layer_z} lift={retraction.z_hop} {{literal}}\\n; area {print_min_x},{print_min_y} {print_max_x},{print_max_y}"
    prof = profile("prusa_mk3s", "pla", f'printer.start_gcode="{start}"', 'printer.end_gcode="G1 Z{park_z}\\nM104 S0"')
    text = write_gcode(square_layers([0.2, 0.4, 0.6]), prof, OFFSET)
    assert "M117 Original Prusa i3 MK3S" in text
    assert "M190 S60\nM109 S215" in text
    assert "; bed 250x210x210 fil 1.75 nozzle 0.4" in text
    assert "; n=3 top=0.6 lift=0.2 {literal}" in text
    assert "; area 100,100 120,120" in text
    assert "G1 Z10.6\nM104 S0" in text


def test_unknown_placeholder_is_a_user_error_and_leaves_no_file(tmp_path):
    prof = profile("prusa_mk3s", "pla", 'printer.end_gcode="G1 Z{max_layer_zz}"')
    out = tmp_path / "part.gcode"
    with pytest.raises(UserError) as err:
        write_gcode(square_layers([0.2]), prof, OFFSET, out=out)
    assert "{max_layer_zz}" in str(err.value) and "{max_layer_z}" in str(err.value)
    assert list(tmp_path.iterdir()) == []


def test_writes_the_file_atomically(tmp_path):
    out = tmp_path / "part.gcode"
    text = write_gcode(square_layers([0.2, 0.4]), profile(), OFFSET, out=out)
    assert out.read_text() == text
    buf = io.StringIO()
    write_gcode(square_layers([0.2, 0.4]), profile(), OFFSET, out=buf)
    assert buf.getvalue() == text
    assert [p.name for p in tmp_path.iterdir()] == ["part.gcode"]


# -- flavours -------------------------------------------------------------------------------


def _preamble(prof):
    return body_only(write_gcode(square_layers([0.2]), prof, OFFSET)).split(";LAYER_CHANGE")[0]


def test_marlin2_limits_with_junction_deviation():
    pre = _preamble(profile("prusa_mk3s", "pla", "limits.junction_deviation=0.013"))
    assert "M201 X1000 Y1000 Z200 E5000 ; sets maximum accelerations, mm/sec^2" in pre
    assert "M203 X200 Y200 Z12 E120 ; sets maximum feedrates, mm/sec" in pre
    assert re.search(r"^M204 P1250 R1250 T1250 ", pre, re.M)
    assert re.search(r"^M205 X8\.00 Y8\.00 Z0\.40 E4\.50 ", pre, re.M)
    assert re.search(r"^M205 S0 T0 ", pre, re.M)
    assert re.search(r"^M205 J0\.013 ", pre, re.M)
    assert "M205 J" not in _preamble(profile("prusa_mk3s", "pla"))


def test_marlin1_limits():
    pre = _preamble(profile("ender3", "pla", "limits.junction_deviation=0.02"))
    assert re.search(r"^M201 X500 Y500 Z100 E5000 ", pre, re.M)
    assert re.search(r"^M203 X500 Y500 Z5 E25 ", pre, re.M)
    assert re.search(r"^M204 P500 R500 T500 ", pre, re.M)
    assert re.search(r"^M205 X10\.00 Y10\.00 Z0\.30 E5\.00 ", pre, re.M)
    assert "M205 J" not in pre and "M109 S215" in pre


def test_klipper_limits():
    pre = _preamble(profile("voron24_300", "pla"))
    assert re.search(r"^SET_VELOCITY_LIMIT VELOCITY=300 ACCEL=3000 SQUARE_CORNER_VELOCITY=5 ", pre, re.M)
    assert not re.search(r"^M20[1345]", pre, re.M)


def test_reprapfirmware_limits_and_temperatures():
    prof = profile("ender3", "pla", "printer.flavor=reprapfirmware", "limits.minimum_feedrate=0.5")
    text = body_only(write_gcode(square_layers([0.2, 0.4]), prof, OFFSET))
    pre = text.split(";LAYER_CHANGE")[0]
    assert re.search(r"^M201 X500 Y500 Z100 E5000 ", pre, re.M)
    assert re.search(r"^M203 X30000 Y30000 Z300 E1500 I30 ; sets maximum feedrates, mm/min", pre, re.M)
    assert re.search(r"^M204 P500 T500 ", pre, re.M)
    assert re.search(r"^M566 X600\.00 Y600\.00 Z18\.00 E300\.00 ; sets the jerk limits, mm/min", pre, re.M)
    assert not re.search(r"^M205", pre, re.M)
    assert "G10 P0 S215" in pre and "M116 P0" in pre and "M109" not in pre and "T0" in pre
    assert "G10 P0 S210" in text.split(";LAYER_CHANGE")[2]


def test_limits_can_be_left_out():
    pre = _preamble(profile("prusa_mk3s", "pla", "limits.emit_limits=false"))
    assert "M201" not in pre and "M204" not in pre


# -- comment styles, header, footer --------------------------------------------------------------


def _all_kinds_layers(n=3):
    out = []
    for i in range(n):
        paths = [Path(k, SQUARE + 3.0 * j, True, 0.45) for j, k in enumerate(KINDS)]
        out.append(LayerPaths(i, 0.2 * (i + 1), 0.2, paths))
    return out


def test_prusaslicer_comments():
    text = write_gcode(_all_kinds_layers(), profile(), OFFSET, estimated_time_s=62.0, header_extra={"hole_count": 4})
    assert text.startswith("; generated by stl2gcode ")
    assert text.count(";LAYER_CHANGE\n") == 3
    types = set(re.findall(r"^;TYPE:(.*)$", text, re.M))
    assert types == set(PRUSA_TYPES.values()) | {"Custom"}
    assert re.search(r"^;WIDTH:0\.45$", text, re.M) and re.search(r"^;HEIGHT:0\.2$", text, re.M)
    assert "; estimated printing time (normal mode) = 1m 2s" in text
    assert "; total layers count = 3" in text and "; hole_count = 4" in text


def test_cura_comments():
    prof = profile("ender3", "pla")
    text = write_gcode(_all_kinds_layers(), prof, OFFSET, comment_style="cura", estimated_time_s=3600.4)
    lines = text.splitlines()
    assert lines[0] == ";FLAVOR:Marlin" and lines[1] == ";TIME:3600"
    assert re.match(r";Filament used: \d+\.\d{5}m$", lines[2])
    assert ";MINX:100.000" in lines and ";MAXZ:0.600" in lines
    assert ";LAYER_COUNT:3" in lines
    assert [l for l in lines if l.startswith(";LAYER:")] == [";LAYER:0", ";LAYER:1", ";LAYER:2"]
    assert set(re.findall(r"^;TYPE:(.*)$", text, re.M)) == set(CURA_TYPES.values())
    assert ";LAYER_CHANGE" not in text and ";End of Gcode" in text
    assert ";Generated with stl2gcode" in text
    rrf = write_gcode(_all_kinds_layers(1), profile("ender3", "pla", "printer.flavor=reprapfirmware"), OFFSET, comment_style="cura")
    assert rrf.startswith(";FLAVOR:RepRap (RepRap)\n")


def test_footer_holds_every_setting_as_toml():
    prof = profile("voron24_300", "petg", "speeds.perimeter=99")
    text = write_gcode(square_layers([0.25, 0.45]), prof, OFFSET)
    block = text.split("; stl2gcode_config = begin\n")[1].split("; stl2gcode_config = end")[0]
    parsed = {}
    for line in block.splitlines():
        key, _, value = line[2:].partition(" = ")
        v = tomllib.loads(f"v = {value}")["v"]
        parsed[key] = tuple(v) if isinstance(v, list) else v
    assert parsed == prof.to_flat_dict()
    assert parsed["speeds.perimeter"] == 99.0
    assert text.endswith("; stl2gcode_config = end\n")


def test_format_duration():
    assert format_duration(3723.4) == "1h 2m 3s"
    assert format_duration(59.6) == "1m 0s"
    assert format_duration(5) == "5s"
    assert format_duration(90061) == "1d 1h 1m 1s"


# -- determinism, number format, bounds -------------------------------------------------------------


def test_same_inputs_same_bytes_and_clean_numbers():
    prof = profile("prusa_mk3s", "pla", "printer.origin=[-10, -10]")
    tiny = np.array([[-1e-5, -4e-4], [10.0, -1e-7], [10.0, 10.0], [-2e-4, 10.0]])
    layers = [LayerPaths(0, 0.2, 0.2, [Path("perimeter", tiny, True, 0.45), Path("internal_infill", tiny * 0.5 + 1, False, 0.42)])]
    a = write_gcode(layers, prof, (0.0, 0.0), estimated_time_s=10.0)
    b = write_gcode(layers, prof, (0.0, 0.0), estimated_time_s=10.0)
    assert a == b
    assert "-0.000" not in a and "X-0" not in a and "Y-0" not in a
    for line in body_only(a).split(";LAYER_CHANGE", 1)[1].split(";TYPE:Custom")[0].splitlines():
        if re.match(r"G[01] ", line):
            for axis, value in re.findall(r" ([XYZEF])(-?[\d.]+)", line.split(";")[0]):
                digits = {"X": 3, "Y": 3, "Z": 3, "E": 5, "F": 0}[axis]
                frac = value.split(".")[1] if "." in value else ""
                assert len(frac) == digits, line


def test_callable_estimate_sees_the_body():
    seen = []

    def estimate(body):
        seen.append(body)
        return 125.0

    text = write_gcode(square_layers([0.2, 0.4]), profile(), OFFSET, estimated_time_s=estimate)
    assert len(seen) == 1 and seen[0].text in re.sub(r"^M73 .*\n", "", text, flags=re.M)  # the body, with M73 progress
    assert "; estimated printing time (normal mode) = 2m 5s" in text


def test_print_off_the_bed_or_too_tall_is_a_user_error():
    with pytest.raises(UserError, match="bed"):
        write_gcode(square_layers([0.2], size=20.0), profile(), OFFSET)
    with pytest.raises(UserError, match="tall"):
        write_gcode([LayerPaths(0, 220.0, 0.2, [Path("perimeter", SQUARE, True, 0.45)])], profile(), OFFSET)
    write_gcode(square_layers([0.2], size=20.0), profile(), OFFSET, check_bounds=False)
    with pytest.raises(UserError, match="no layers"):
        write_gcode([], profile(), OFFSET)


def test_degenerate_paths_are_skipped():
    layers = [
        LayerPaths(
            0,
            0.2,
            0.2,
            [
                Path("perimeter", np.zeros((0, 2)), True, 0.45),
                Path("perimeter", np.array([[1.0, 1.0]]), False, 0.45),
                Path("perimeter", np.array([[1.0, 1.0], [1.0001, 1.0]]), False, 0.45),
                Path("perimeter", SQUARE, True, 0.45),
            ],
        )
    ]
    moves, _ = simulate(body_only(write_gcode(layers, profile(), OFFSET)))
    assert len([m for m in moves if m["de"] > 0 and m["xy"] > 0 and m["layer"] == 0]) == 4
    with pytest.raises(ValueError):
        write_gcode([LayerPaths(0, 0.2, 0.2, [Path("wall", SQUARE, True, 0.45)])], profile(), OFFSET)


def test_one_version_in_the_header_the_package_and_the_cura_plugin():
    import json
    import os
    from importlib.metadata import version

    from gcodegen.writer import generator_version

    plugin_json = os.path.join(os.path.dirname(__file__), "..", "plugin", "cura", "StlToGcodeHoles", "plugin.json")
    with open(plugin_json, encoding="utf-8") as f:
        plugin_version = json.load(f)["version"]
    assert generator_version() == version("stl2gcode") == plugin_version


def test_variable_width_path_gets_e_per_segment_and_width_comments():
    """A gap-fill path with per-point widths: each segment's E is the stadium of the mean of its two
    ends' widths; ;WIDTH: comments follow the runs; constant-width paths are untouched."""
    prof = profile("prusa_mk3s", "pla", "printer.relative_e=true")
    pts = np.array([[0.0, 0.0], [4.0, 0.0], [8.0, 0.0], [12.0, 0.0]])
    widths = np.array([0.2, 0.4, 0.4, 0.8])
    layer = LayerPaths(1, 0.4, 0.2, [Path("gap_fill", pts, False, float(widths.mean()), widths=widths)])
    text = write_gcode([LayerPaths(0, 0.2, 0.2, [Path("perimeter", SQUARE, True, 0.45)]), layer], prof, OFFSET)
    body = text[text.index(";TYPE:Gap fill"):]
    es = [float(line.split("E")[1].split()[0]) for line in body.splitlines() if line.startswith("G1 X") and " E" in line][:3]
    area_f = math.pi * 1.75**2 / 4
    expected = [stadium_area(w, 0.2) * 4.0 / area_f for w in (0.3, 0.4, 0.6)]
    assert es == pytest.approx(expected, abs=2e-5)
    assert [line for line in body.splitlines() if line.startswith(";WIDTH:")][:3] == [";WIDTH:0.3", ";WIDTH:0.4", ";WIDTH:0.6"]
    with pytest.raises(ValueError, match="widths"):
        write_gcode([LayerPaths(0, 0.2, 0.2, [Path("gap_fill", pts, False, 0.4, widths=widths[:3])])], prof, OFFSET)


def test_travels_planned_ahead_are_those_planned_in_turn(monkeypatch):
    """The writer plans a layer's travels while it writes the one before, from where that layer will
    leave the nozzle; where the guess is wrong (a wipe on an empty layer moves the nozzle) it plans
    again from where the nozzle is: the G-code is the same as when every guess is wrong."""
    import gcodegen.writer as writer

    prof = profile("prusa_mk3s", "pla", "retraction.wipe=true", "retraction.retract_on_layer_change=true")
    hole = np.array([[8.0, 8.0], [8.0, 12.0], [12.0, 12.0], [12.0, 8.0]])
    islands = [np.vstack([SQUARE, SQUARE[:1]]), np.vstack([hole, hole[:1]])]
    layers = []
    for i, z in enumerate([0.2, 0.4, 0.6, 0.8]):
        paths = [] if i == 2 else [Path("perimeter", SQUARE + 0.5 * i, True, 0.45),
                                    Path("internal_infill", np.array([[1.0, 1.0 + i], [19.0, 18.0 - i]]), False, 0.45)]
        layers.append(LayerPaths(i, z, 0.2, paths, boundaries=islands))
    ahead = render_body(layers, prof, OFFSET).text
    monkeypatch.setattr(writer, "_nozzle_after", lambda row, cur: (-1.0, -1.0))
    assert render_body(layers, prof, OFFSET).text == ahead
    assert ahead.count("G1 X") > 10 and "wipe and retract" in ahead
