"""The digital twin: G-code reader, printed solid, hole fidelity (synthetic G-code + real PrusaSlicer output)."""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess

import numpy as np
import pytest

from holeopt.errors import UserError
from gcodegen.bead import mean_recess
from twin import add_arguments, format_table, measure_holes, parse_gcode, reconstruct, run_twin, staircase_error_area, twin_report

FIL_AREA = np.pi * 1.75 ** 2 / 4


def _e_for(length, w, h):
    return length * ((w - h) * h + np.pi * h * h / 4) / FIL_AREA


def _emit(lines, pts, w, h, width_comments=True):
    """Append an extruded polyline (relative E) to `lines`."""
    if width_comments:
        lines.append(f";WIDTH:{w:.4f}")
    lines.append(f"G0 X{pts[0][0]:.5f} Y{pts[0][1]:.5f}")
    for (x0, y0), (x1, y1) in zip(pts[:-1], pts[1:]):
        e = _e_for(np.hypot(x1 - x0, y1 - y0), w, h)
        lines.append(f"G1 X{x1:.5f} Y{y1:.5f} E{e:.6f}")


def vertical_hole_gcode(r=4.0, w=0.45, h=0.2, layers=25, rings=4, segs=256, width_comments=True, gap=0.0):
    """Rings of width w around a hole of radius r (touching; `gap` mm between the first and the second)."""
    lines = ["; synthetic vertical hole", "G90", "M83", "G28"]
    z = 0.0
    for _ in range(layers):
        z = round(z + h, 6)
        lines += [";LAYER_CHANGE", f";Z:{z}", f";HEIGHT:{h}" if width_comments else ";", f"G0 Z{z}", ";TYPE:Perimeter"]
        for k in range(rings):
            rad = r + w / 2 + k * w + (gap if k else 0.0)
            t = np.linspace(0, 2 * np.pi, segs + 1)
            _emit(lines, list(zip(100 + rad * np.cos(t), 100 + rad * np.sin(t))), w, h, width_comments)
    return "\n".join(lines) + "\n"


def horizontal_hole_gcode(r=4.0, zc=8.0, heights=None, w=0.45, half_x=8.0, half_y=5.0):
    """Block |x| ≤ 8, |y| ≤ 5 with a hole of radius r along y at height zc, each layer = slice at mid-height."""
    heights = heights if heights is not None else [0.1, 0.2, 0.3] * 18  # 10.8 mm ... extended below
    lines = ["G90", "M83"]
    z = 0.0
    bottoms, tops = [], []
    for h in heights:
        zb, z = z, round(z + h, 6)
        bottoms.append(zb)
        tops.append(z)
        zm = (zb + z) / 2
        a = np.sqrt(max(r * r - (zm - zc) ** 2, 0.0))
        lines += [";LAYER_CHANGE", f";Z:{z}", f";HEIGHT:{h}", f"G0 Z{z}", ";TYPE:Solid infill"]
        spans = [(-half_x, -a), (a, half_x)] if a > 0 else [(-half_x, half_x)]
        for x0, x1 in spans:
            n = int(np.ceil((x1 - x0 - w) / (0.9 * w))) + 1
            for x in np.linspace(x0 + w / 2, x1 - w / 2, n):
                _emit(lines, [(x, -half_y + w / 2), (x, half_y - w / 2)], w, h)
    return "\n".join(lines) + "\n", np.array(bottoms), np.array(tops)


def test_reader_modes_and_width_from_e():
    text = "G90\nM82\nG92 E0\nG1 X0 Y0 Z0.2 F600\nG1 X10 Y0 E1.0\nG91\nG1 X0 Y5 E0.5\nG90\nM83\nG1 X0 Y0 E0.2\nG1 X5 Y5\nG1 E-1\nG1 X3 E-0.5\n"
    p = parse_gcode(text)
    assert p.count == 3
    np.testing.assert_allclose(p.e, [1.0, 0.5, 0.2])
    np.testing.assert_allclose(p.end[1], [10, 5, 0.2])
    np.testing.assert_allclose(p.end[2], [0, 0, 0.2])
    # width from E without ;WIDTH: — synthetic rings extruded for w = 0.45 at h = 0.2
    paths = parse_gcode(vertical_hole_gcode(layers=2, width_comments=False))
    solid = reconstruct(paths)
    np.testing.assert_allclose(solid.heights, [0.2, 0.2], atol=1e-9)
    np.testing.assert_allclose(solid.widths, 0.45, atol=1e-3)


def test_vertical_hole_only_perimeter_error():
    r, w = 4.0, 0.45
    solid = reconstruct(parse_gcode(vertical_hole_gcode(r=r, w=w)))
    assert solid.count == 25
    res = measure_holes(solid, [[100, 100, 2.5]], [[0, 0, 1]], [2 * r], [5.0])[0]
    assert abs(res.d_inscribed - 2 * r) < 0.02
    assert abs(res.d_fit - 2 * r) < 0.02
    assert res.dev_max < 0.02
    assert res.ve_wve == 0.0
    assert res.pin_diameter == pytest.approx(2 * r, abs=0.01)
    # the stadium bead: the free wall lies on average (h/2)(1 − π/4) behind the bulge, so even a perfectly
    # placed vertical wall leaves that much void open to the hole (and it grows with h)
    assert res.vol_inside < 1e-6 and res.open_fraction == 0.0
    assert res.vol_error == pytest.approx(2 * np.pi * r * mean_recess(0.2) * 5.0, rel=0.01)
    # a 0.1 mm gap between the first and the second ring: a sealed void behind the wall, not hole error
    gapped = measure_holes(reconstruct(parse_gcode(vertical_hole_gcode(r=r, w=w, gap=0.1))), [[100, 100, 2.5]], [[0, 0, 1]], [2 * r], [5.0],
                           annulus=0.7)[0]
    slit = 2 * np.pi * (r + w + 0.05) * (0.1 + 2 * mean_recess(0.2)) * 5.0
    assert gapped.vol_sealed == pytest.approx(slit, rel=0.03)
    assert gapped.vol_error == pytest.approx(res.vol_error, rel=1e-6)
    # a ring printed 0.1 mm too far in (e.g. no width compensation): the twin sees a 0.2 mm smaller hole
    tight = reconstruct(parse_gcode(vertical_hole_gcode(r=r - 0.1, w=w)))
    res2 = measure_holes(tight, [[100, 100, 2.5]], [[0, 0, 1]], [2 * r], [5.0])[0]
    assert abs(res2.d_inscribed - (2 * r - 0.2)) < 0.02
    assert abs(res2.dev_mean + 0.1) < 0.01
    assert res2.vol_inside == pytest.approx(np.pi * (r ** 2 - (r - 0.1 + mean_recess(0.2)) ** 2) * 5.0, rel=0.02)
    assert res2.pin_diameter == pytest.approx(2 * r - 0.2, abs=0.01)


def stadium_staircase(radius, bottoms, tops, zc, samples=20000):
    """Error area per unit length of a horizontal hole printed with stadium beads, by brute force: at height z
    in a layer the printed void is w(z_m) + h/2 − √((h/2)² − ζ²) wide each side (ζ from the mid-height)."""
    total = 0.0
    f = (np.arange(samples) + 0.5) / samples
    for b, t in zip(bottoms, tops):
        z = b + f * (t - b)
        zm, h = (b + t) / 2, t - b
        w = np.sqrt(np.clip(radius ** 2 - (z - zc) ** 2, 0, None))
        if abs(zm - zc) >= radius:
            total += float(np.sum(2 * w) * h / samples)
            continue
        c = np.sqrt(radius ** 2 - (zm - zc) ** 2) + h / 2 - np.sqrt(np.clip(h * h / 4 - (z - zm) ** 2, 0, None))
        total += float(np.sum(2 * np.abs(w - c)) * h / samples)
    return total


def test_staircase_closed_form_is_the_integral():
    heights = [0.2] + [0.1, 0.2, 0.3] * 26
    tops = np.cumsum(heights)
    bottoms = tops - np.array(heights)
    f = (np.arange(20000) + 0.5) / 20000
    for recess in (0.0, 0.03):
        brute = 0.0
        for b, t in zip(bottoms, tops):
            z, zm = b + f * (t - b), (b + t) / 2
            w = np.sqrt(np.clip(16 - (z - 8) ** 2, 0, None))
            c = np.sqrt(16 - (zm - 8) ** 2) + recess if abs(zm - 8) < 4 else 0.0
            brute += float(np.sum(2 * np.abs(w - c)) * (t - b) / 20000)
        assert staircase_error_area(4.0, bottoms, tops, 8.0, recess=recess) == pytest.approx(brute, rel=1e-5)


def test_horizontal_hole_matches_analytic_staircase():
    r, zc, depth = 4.0, 8.0, 10.0
    heights = [0.2] + [0.1, 0.2, 0.3] * 26  # 15.8 mm tall
    text, bottoms, tops = horizontal_hole_gcode(r=r, zc=zc, heights=heights)
    solid = reconstruct(parse_gcode(text))
    res = measure_holes(solid, [[0, 0, zc]], [[0, 1, 0]], [2 * r], [depth])[0]
    expected = stadium_staircase(r, bottoms, tops, zc) * depth
    assert expected > 0.5
    assert res.vol_error == pytest.approx(expected, rel=0.01)
    # the closed form with the stadium's mean recess is close; the prism bead's staircase alone is less
    assert staircase_error_area(r, bottoms, tops, zc) * depth == pytest.approx(expected, rel=0.03)
    assert staircase_error_area(r, bottoms, tops, zc, recess=0.0) * depth < 0.95 * expected
    assert res.layer_min == pytest.approx(0.1) and res.layer_max == pytest.approx(0.3)
    assert res.tilt_deg == pytest.approx(90.0)
    assert res.ve_wve == pytest.approx(2 * r * 0.2 * depth, rel=0.1)  # mean layer height 0.2
    # the staircase leaves the hole nearly its size across (layers sliced at mid-height)
    assert abs(res.d_fit - 2 * r) < 0.1


def test_an_axis_level_to_a_micron_is_measured_as_horizontal():
    """A fitted axis is never exactly level (a Voron hinge's: z = 1e-6): it gets the exact staircase
    of a level hole, not the tilted sections (which took 16 s for that one hole)."""
    r, zc, depth = 4.0, 8.0, 10.0
    text, bottoms, tops = horizontal_hole_gcode(r=r, zc=zc, heights=[0.2] + [0.2] * 78)
    solid = reconstruct(parse_gcode(text))
    level = measure_holes(solid, [[0, 0, zc]], [[0, 1, 0]], [2 * r], [depth])[0]
    fitted = measure_holes(solid, [[0, 0, zc]], [[0, 1, 1e-6]], [2 * r], [depth])[0]
    assert fitted.vol_error == pytest.approx(level.vol_error, rel=1e-6)
    assert fitted.pin_diameter == pytest.approx(level.pin_diameter, abs=1e-6)


def test_tilted_section_path_runs():
    text, _, _ = horizontal_hole_gcode(r=4.0, zc=8.0, heights=[0.2] * 80)
    solid = reconstruct(parse_gcode(text))
    a = np.array([0.0, 1.0, 0.02])
    res = measure_holes(solid, [[0, 0, 8.0]], [a / np.linalg.norm(a)], [8.0], [6.0], stations=3)[0]
    assert abs(res.d_fit - 8.0) < 0.3 and res.vol_error > 0


def test_bad_input(tmp_path):
    with pytest.raises(UserError, match="no such"):
        twin_report(str(tmp_path / "missing.gcode"))
    (tmp_path / "a.gcode").write_text("hello world\nthis is not gcode\n")
    with pytest.raises(UserError, match="no G-code"):
        twin_report(str(tmp_path / "a.gcode"))
    (tmp_path / "b.gcode").write_text("G28\nG1 X10 Y10 F3000\nG1 Z5\n")
    with pytest.raises(UserError, match="no extrusion"):
        twin_report(str(tmp_path / "b.gcode"))


def test_cli_with_summary(tmp_path, capsys):
    g = tmp_path / "v.gcode"
    g.write_text(vertical_hole_gcode(layers=10))
    summary = {
        "input": {"bbox_min": [-10, -10, 0], "bbox_max": [10, 10, 2]},
        "holes": [{"id": 1, "name": "bore", "axis": [0, 0, 1], "center": [0, 0, 1.0], "diameter": 8.0, "depth": 2.0, "ve": 0.0}],
        "orientation": {"rotation": np.eye(3).tolist()},
        "gcode": {"offset": [100.0, 100.0, 0.0]},
    }
    (tmp_path / "s.json").write_text(json.dumps(summary))
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args([str(g), "--summary", str(tmp_path / "s.json"), "--json", str(tmp_path / "out.json")])
    assert run_twin(args) == 0
    out = capsys.readouterr().out
    assert "bore" in out and "pin Ø" in out
    doc = json.loads((tmp_path / "out.json").read_text())
    assert abs(doc["holes"][0]["d_inscribed"] - 8.0) < 0.02 and abs(doc["holes"][0]["pin_diameter"] - 8.0) < 0.02


def _hole_block_stl(path):
    manifold3d = pytest.importorskip("manifold3d")
    stl = pytest.importorskip("stl")
    block = manifold3d.Manifold.cube([20.0, 20.0, 6.0], True)
    hole = manifold3d.Manifold.cylinder(10.0, 4.0, 4.0, 96, True)
    mesh = (block - hole).to_mesh()
    v, f = np.asarray(mesh.vert_properties)[:, :3], np.asarray(mesh.tri_verts)
    m = stl.mesh.Mesh(np.zeros(len(f), dtype=stl.mesh.Mesh.dtype))
    m.vectors = v[f]
    m.save(str(path))


@pytest.mark.skipif(shutil.which("prusa-slicer") is None, reason="prusa-slicer CLI not installed; cannot produce real G-code")
def test_prusaslicer_gcode(tmp_path):
    stl_path, ini, out = tmp_path / "block.stl", tmp_path / "p.ini", tmp_path / "block.gcode"
    _hole_block_stl(stl_path)
    ini.write_text("layer_height = 0.2\nfirst_layer_height = 0.2\nperimeters = 2\nfill_density = 15%\nnozzle_diameter = 0.4\n"
                   "filament_diameter = 1.75\nbed_shape = 0x0,200x0,200x200,0x200\ngcode_flavor = marlin2\nskirts = 0\n")
    run = subprocess.run(["prusa-slicer", "--export-gcode", "--load", str(ini), "--center", "100,100", "-o", str(out), str(stl_path)],
                         capture_output=True, text=True, timeout=120)
    if run.returncode != 0 or not out.exists():
        pytest.skip(f"prusa-slicer failed: {(run.stderr or run.stdout).strip()[-300:]}")
    paths = parse_gcode(out.read_text())
    assert paths.filament_diameter == pytest.approx(1.75)
    assert np.isfinite(paths.width).all() and len(paths.types) > 2
    solid = reconstruct(paths)
    assert solid.count == 30
    np.testing.assert_allclose(solid.heights, 0.2, atol=1e-6)
    # the swept beads hold (nearly) the extruded filament volume: overlaps of neighbours lose a little
    assert solid.volume == pytest.approx(paths.e.sum() * paths.filament_area, rel=0.05)
    assert solid.volume < 20 * 20 * 6 - np.pi * 16 * 6
    res = measure_holes(solid, [[100, 100, 3.0]], [[0, 0, 1]], [8.0], [6.0])[0]
    assert abs(res.d_inscribed - 8.0) < 0.15 and abs(res.d_fit - 8.0) < 0.1
    assert res.dev_max < 0.15
    print(format_table({"gcode": str(out), "warnings": [], "print": {"layers": solid.count, "layer_height_min": 0.2, "layer_height_max": 0.2,
                                                                    "extrusion_moves": paths.count, "filament_mm": paths.e.sum(), "width_median": 0.45}}))


def _arc_ring_gcode(r=4.0, w=0.45, h=0.2, layers=10, rings=3, cx=100.0, cy=100.0, clockwise=True, form="IJ"):
    """The rings of vertical_hole_gcode, each as two G2 (or G3) half circles, centres given by I/J or R.

    (No slicer here writes arcs: PrusaSlicer 2.5 and Cura 4.13 have no arc fitting.)"""
    lines = ["G90", "M83", "G28"]
    z = 0.0
    for _ in range(layers):
        z = round(z + h, 6)
        lines += [";LAYER_CHANGE", f";Z:{z}", f";HEIGHT:{h}", f"G0 Z{z}", ";TYPE:Perimeter", f";WIDTH:{w:.4f}"]
        for k in range(rings):
            rad = r + w / 2 + k * w
            e_half = _e_for(np.pi * rad, w, h)
            cmd = "G2" if clockwise else "G3"
            centre = (f"I{-rad:.5f} J0", f"I{rad:.5f} J0") if form == "IJ" else (f"R{rad:.5f}", f"R{rad:.5f}")
            lines += [f"G0 X{cx + rad:.5f} Y{cy:.5f}",
                      f"{cmd} X{cx - rad:.5f} Y{cy:.5f} {centre[0]} E{e_half:.6f}",
                      f"{cmd} X{cx + rad:.5f} Y{cy:.5f} {centre[1]} E{e_half:.6f}"]
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("clockwise, form", [(True, "IJ"), (False, "IJ"), (True, "R"), (False, "R")])
def test_arcs_print_like_the_same_circles_as_lines(clockwise, form):
    r = 4.0
    arcs = parse_gcode(_arc_ring_gcode(r=r, clockwise=clockwise, form=form))
    assert not arcs.warnings and arcs.count > 10 * 3 * 20  # each half circle cut into many chords
    ring_radii = r + 0.45 / 2 + 0.45 * np.arange(3)
    assert arcs.e.sum() == pytest.approx(10 * sum(2 * _e_for(np.pi * rad, 0.45, 0.2) for rad in ring_radii), rel=1e-6)
    chord_ends = np.hypot(arcs.end[:, 0] - 100, arcs.end[:, 1] - 100)
    assert np.abs(chord_ends[:, None] - ring_radii[None, :]).min(axis=1).max() < 1e-6  # every chord ends on its ring
    solid = reconstruct(arcs)
    res = measure_holes(solid, [[100, 100, 1.0]], [[0, 0, 1]], [2 * r], [2.0])[0]
    lines = measure_holes(reconstruct(parse_gcode(vertical_hole_gcode(r=r, layers=10, rings=3))),
                          [[100, 100, 1.0]], [[0, 0, 1]], [2 * r], [2.0])[0]
    assert abs(res.d_inscribed - 2 * r) < 0.03 and abs(res.d_inscribed - lines.d_inscribed) < 0.02
    assert res.dev_max < 0.03



def test_faceting_floor_of_a_polygon_hole_and_of_one_crossing_a_pocket():
    """The floor is the STL's own hole error: an n-gon through hole misses (π r² − n/2·r²·sin(2π/n))·L of the
    design disc; a closed pocket around the hole over 1 mm of its depth (the annulus there open to the hole)
    adds the annulus area × 1 mm — seen by cuts 0.1 mm apart, between two of the 5 default cuts."""
    pytest.importorskip("manifold3d")
    from tests.fixtures.parts import TO_Z, box, cylinder, subtract, to_triangles
    from twin import faceting_floor

    r, n, depth, annulus = 2.0, 24, 10.0, 0.5
    polygon = (np.pi * r * r - n / 2 * r * r * np.sin(2 * np.pi / n)) * depth
    ring = np.pi * ((r + annulus) ** 2 - r * r)
    hole = cylinder((0, 0, -1), TO_Z, r, depth + 2, n)
    plain = to_triangles(subtract(box((-5, -5, 0), (5, 5, depth)), [hole]))
    pocket = to_triangles(subtract(box((-5, -5, 0), (5, 5, depth)), [hole, box((-4, -4, 5.5), (4, 4, 6.5))]))
    centre, axis = [0.0, 0.0, depth / 2], [0.0, 0.0, 1.0]
    assert faceting_floor(plain, centre, axis, 2 * r, depth, annulus) == pytest.approx(polygon, rel=0.02)
    assert faceting_floor(plain, centre, axis, 2 * r, depth, annulus, cuts=100) == pytest.approx(polygon, rel=0.02)
    dense = faceting_floor(pocket, centre, axis, 2 * r, depth, annulus, cuts=100)
    assert dense == pytest.approx(polygon * 0.9 + ring * 1.0, rel=0.03)


def test_a_holes_line_names_the_stls_own_share_of_its_error():
    """A hole open on one side (a 270° arc, as on a Voron cam lock) measures its missing quarter as error in
    the print and in the STL alike: the summary's line says how much of it printing adds."""
    from plugin.hole_summary import format_printed_holes

    row = {"name": "H1", "diameter": 6.0, "tilt_deg": 90.0, "layer_min": 0.09, "layer_max": 0.09, "error": 12.38,
           "sealed": 0.2, "pin_diameter": 5.93, "floor": 11.99, "ve_model": 0.77, "ve_model_as_shipped": 0.63}
    (line,) = format_printed_holes([row])
    assert "error 12.380 mm³ (11.990 of it the STL's own shape: printing adds 0.390)" in line
    (line,) = format_printed_holes([{**row, "floor": 0.2}])  # a round hole: its faceting is a small part
    assert "STL's own" not in line and "error 12.380 mm³, pin" in line
