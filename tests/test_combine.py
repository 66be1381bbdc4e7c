"""gcodegen.combine: in a run of thin layers the paths away from the holes print every k layers, k layers tall.

The parts are CSG blocks (manifold3d) with one vertical Ø5 hole through them, printed hole-aware at 0.07 mm
(the hole is near-vertical: its whole depth at d_min) on the MK3S profile (max layer 0.25 → k = 3).
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

manifold3d = pytest.importorskip("manifold3d")

from gcodegen.bead import e_per_mm  # noqa: E402
from gcodegen.combine import COMBINABLE, combined_group, group_size, split_at_zone  # noqa: E402
from gcodegen.pipeline import make_gcode  # noqa: E402
from gcodegen.profile import load_profile  # noqa: E402
from gcodegen.toolpath import LayerPaths, Path  # noqa: E402
from holeopt.analyze import AnalyzeOptions, analyze  # noqa: E402
from holeopt.mesh import mesh_from_triangles  # noqa: E402

HOLE_R = 2.5
HEIGHT = 4.0


def _holed(outer) -> object:
    """`outer` (a manifold3d solid standing on z = 0, centred on the z axis) less a vertical Ø5 hole."""
    hole = manifold3d.Manifold.cylinder(HEIGHT + 2.0, HOLE_R, HOLE_R, 48, True).translate([0.0, 0.0, HEIGHT / 2])
    solid = (outer - hole).to_mesh()
    vertices, faces = np.asarray(solid.vert_properties)[:, :3], np.asarray(solid.tri_verts)
    return analyze(mesh_from_triangles(vertices[faces]), AnalyzeOptions(d_min=0.07, d_max=0.25, first_layer=0.2))


@pytest.fixture(scope="module")
def block():
    """A 24 × 24 × 4 mm block with the hole in its middle: vertical walls only."""
    return _holed(manifold3d.Manifold.cube([24.0, 24.0, HEIGHT], True).translate([0.0, 0.0, HEIGHT / 2]))


@pytest.fixture(scope="module")
def cone():
    """A frustum r 12 → 8 over 4 mm (its wall 45° from horizontal) with the hole in its middle."""
    return _holed(manifold3d.Manifold.cylinder(HEIGHT, 12.0, 8.0, 96, False))


def _slice(analysis, *settings):
    profile = load_profile("prusa_mk3s", "pla", list(settings))
    return make_gcode(analysis.oriented, analysis.table, profile, None, progress=False, jobs=1), profile


def _layers(text: str) -> list[dict]:
    """Per layer: its z, its height and its extrusions [(x0, y0, x1, y1, e, bead height), ...] (the profile's
    relative E: M83), machine coordinates; a bead's height is the last ;HEIGHT: before it."""
    assert re.search(r"^M83", text, re.M)
    out = []
    x = y = None
    for block in text.split(";LAYER_CHANGE\n")[1:]:
        z = float(re.search(r"^;Z:([0-9.]+)", block, re.M).group(1))
        h = float(re.search(r"^;HEIGHT:([0-9.]+)", block, re.M).group(1))
        moves, bead = [], h
        for line in block.splitlines()[2:]:
            if line.startswith(";HEIGHT:"):
                bead = float(line[8:])
            if not line.startswith(("G0 ", "G1 ")):
                continue
            words = dict((w[0], float(w[1:])) for w in line.split(";")[0].split()[1:])
            nx, ny = words.get("X", x), words.get("Y", y)
            if words.get("E", 0.0) > 0 and x is not None and (nx, ny) != (x, y):
                moves.append((x, y, nx, ny, words["E"], bead))
            x, y = nx, ny
        out.append({"z": z, "h": h, "moves": np.array(moves, dtype=np.float64).reshape(-1, 6)})
    return out


def _centre(result) -> np.ndarray:
    return np.asarray(result.offset[:2])


def test_group_size_fills_the_profiles_thickest_layer():
    assert group_size(0.07, 0.25, 0) == 3
    assert group_size(0.07, 0.25, 2) == 2
    assert group_size(0.07, 0.25, 1) == 1
    assert group_size(0.1, 0.25, 0) == 2
    assert group_size(0.2, 0.25, 0) == 1
    # thin layers of different heights (a horizontal hole's sides under the cusp rule): as many as add up to 0.25
    assert group_size([0.07, 0.08, 0.09, 0.1], 0.25, 0) == 3
    assert group_size([0.12, 0.14, 0.07], 0.25, 0) == 1
    assert group_size([0.1, 0.1, 0.05], 0.25, 2) == 2


def test_block_prints_the_hole_every_layer_and_the_outer_walls_every_third(block):
    on, profile = _slice(block)
    layers = _layers(on.text)
    centre = _centre(on)
    tall = [k for k, lay in enumerate(layers) if np.any(lay["moves"][:, 5] > lay["h"] + 1e-6)]
    assert len(tall) >= 5  # the block's middle, between its 0.6 mm bottom and 0.8 mm top skins
    hole_band = HOLE_R + int(profile.print.perimeters) * float(profile.print.extrusion_width)
    for k in tall:
        top = layers[k]
        assert top["h"] == pytest.approx(0.07, abs=0.005)
        m = top["moves"]
        r = np.hypot(*(0.5 * (m[:, 0:2] + m[:, 2:4]) - centre).T)
        thick = m[:, 5] > top["h"] + 1e-6
        assert np.all(m[thick, 5] == pytest.approx(3 * top["h"], abs=1e-3))
        assert r[thick].min() > hole_band - 0.3  # the tall beads stay out of the hole's band
        assert r[thick].max() > 11.0  # the outer walls are among them
        for lower in layers[k - 2 : k]:  # the two layers the tall beads stand for
            lm = lower["moves"]
            lr = np.hypot(*(0.5 * (lm[:, 0:2] + lm[:, 2:4]) - centre).T)
            assert len(lm) and lr.max() < hole_band + 0.5  # only the hole's loops (and what touches its band)
            assert lr.min() < HOLE_R + 0.5  # the hole's wall is printed on every layer
            assert np.all(lm[:, 5] == pytest.approx(lower["h"]))


def test_a_tall_bead_lays_k_times_the_material_per_mm(block):
    """The outer walls' tall beads carry 3× the E per mm of the same walls on a 0.07 mm layer, and their
    ;WIDTH: is that stadium's at 0.21 mm (w + 0.03 for 0.45 mm at k = 3)."""
    on, profile = _slice(block)
    off, _ = _slice(block, "print.combine_every_layers=1")
    width = float(profile.print.extrusion_width)
    thin = float(e_per_mm(width, 0.07, profile))

    def per_mm(result, tall: bool) -> float:
        rates = []
        for lay in _layers(result.text):
            m = lay["moves"]
            length = np.hypot(m[:, 2] - m[:, 0], m[:, 3] - m[:, 1])
            pick = (length > 5.0) & ((m[:, 5] > lay["h"] + 1e-6) == tall) & (lay["h"] < 0.075)
            rates.extend((m[pick, 4] / length[pick]).tolist())
        return float(np.median(rates))

    assert per_mm(off, False) == pytest.approx(thin, rel=0.01)  # the 24 mm sides of the outer walls
    assert per_mm(on, True) == pytest.approx(3.0 * thin, rel=0.01)
    i = on.text.index(";HEIGHT:0.21")
    assert float(re.search(r"^;WIDTH:([0-9.]+)", on.text[i:], re.M).group(1)) == pytest.approx(width + 0.03, abs=0.006)


def test_combining_saves_time_and_leaves_the_hole_as_it_was(block, tmp_path):
    from twin import measure_holes, read_gcode_file, reconstruct

    on, _ = _slice(block)
    off, _ = _slice(block, "print.combine_every_layers=1")
    assert on.estimated_time_s < 0.93 * off.estimated_time_s
    centre = np.r_[_centre(on), HEIGHT / 2]
    errors = []
    for result, name in ((on, "on"), (off, "off")):
        path = tmp_path / f"{name}.gcode"
        path.write_text(result.text)
        windows = np.concatenate([centre - [4.0, 4.0, 2.5], centre + [4.0, 4.0, 2.5]])[None, :]
        solid = reconstruct(read_gcode_file(path), windows)
        (fid,) = measure_holes(solid, [centre], [[0.0, 0.0, 1.0]], [2 * HOLE_R], [HEIGHT], ["hole"])
        errors.append((fid.vol_error, fid.pin_diameter))
    (e_on, pin_on), (e_off, pin_off) = errors
    assert e_on == pytest.approx(e_off, rel=0.03, abs=0.01)
    assert pin_on == pytest.approx(pin_off, abs=0.01)


def test_the_twin_fills_a_tall_bead_down_through_the_layers_it_stands_for(block, tmp_path):
    from twin import read_gcode_file, reconstruct

    on, _ = _slice(block)
    off, _ = _slice(block, "print.combine_every_layers=1")
    volumes = []
    for result, name in ((on, "on"), (off, "off")):
        path = tmp_path / f"{name}.gcode"
        path.write_text(result.text)
        solid = reconstruct(read_gcode_file(path))
        mid = solid.layers_between(1.5, 2.5)
        # the outer wall's corner at (+11.8, +11.8) from the centre is material on every layer of the middle
        corner = np.r_[_centre(on), 0.0][:2] + 11.7
        import shapely

        assert all(solid.regions[i].contains(shapely.Point(*corner)) for i in mid)
        volumes.append(sum(solid.regions[i].area * solid.heights[i] for i in mid))
    # the twin's volume is each slab's region at the beads' bulge: the tall beads bulge 0.03 mm wider
    assert volumes[0] == pytest.approx(volumes[1], rel=0.05)
    assert on.filament_mm == pytest.approx(off.filament_mm, rel=0.02)  # the same material, laid in fewer beads


def test_the_twin_reads_tall_beads_alike_in_cura_style_comments(block, tmp_path):
    """Cura-style comments (;LAYER:n, no ;WIDTH:) still say a bead's height, so the twin (and with it
    --summary's hole rows) sees a tall bead as tall, not as a 3× wider bead on a thin layer."""
    from twin import read_gcode_file, reconstruct

    profile = load_profile("prusa_mk3s", "pla", [])
    volumes = []
    for style in ("prusaslicer", "cura"):
        result = make_gcode(block.oriented, block.table, profile, None, comment_style=style, progress=False, jobs=1)
        assert ";HEIGHT:0.21" in result.text
        path = tmp_path / f"{style}.gcode"
        path.write_text(result.text)
        solid = reconstruct(read_gcode_file(path))
        mid = solid.layers_between(1.5, 2.5)
        volumes.append(sum(solid.regions[i].area * solid.heights[i] for i in mid))
    assert volumes[1] == pytest.approx(volumes[0], rel=0.01)


def test_a_sloped_outer_wall_prints_every_layer_and_the_core_is_combined(cone):
    """The 45° wall's slices move 0.21 mm across a group: its perimeters print on every layer, as planned,
    and only the core inside them is combined (no tall bead within the perimeters' band of the group's
    top slice, where it would stand on a lower layer's wall)."""
    on, _ = _slice(cone)
    off, _ = _slice(cone, "print.combine_every_layers=1")
    centre = _centre(on)
    tall_layers = 0
    for lay in _layers(on.text):
        m = lay["moves"]
        thick = m[:, 5] > lay["h"] + 1e-6
        if not thick.any():
            continue
        tall_layers += 1
        wall_r = 12.0 - lay["z"]  # the frustum's radius at the group's top
        reach = np.maximum(np.hypot(*(m[thick, 0:2] - centre).T), np.hypot(*(m[thick, 2:4] - centre).T))
        assert reach.max() <= wall_r - 2 * 0.45, f"z {lay['z']}: a tall bead at r {reach.max():.2f} on the wall"
        # the wall itself prints on every layer of the group
        assert np.hypot(*(m[~thick, 2:4] - centre).T).max() > wall_r - 0.45
    assert tall_layers >= 10
    assert on.estimated_time_s < off.estimated_time_s


def test_the_option_off_prints_every_layer_whole(block):
    off, _ = _slice(block, "print.combine_every_layers=1")
    assert ";HEIGHT:0.21" not in off.text
    layers = _layers(off.text)
    outer = [np.hypot(*(lay["moves"][:, 2:4] - _centre(off)).T).max() for lay in layers[1:-1]]
    assert min(outer) > 11.0  # every layer prints the outer wall


def test_what_must_print_every_layer_joins_the_zone_and_the_rest_is_combined():
    """A lower layer's skin that the top layer does not cover, or a top surface, prints as planned, and the
    walls within `grow` of it on every layer; internal solid infill under the top layer's is combined."""
    import shapely

    square = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
    zone = shapely.Point(5.0, 5.0).buffer(2.0)
    grow = 3 * 0.45  # as the pipeline: two perimeters and a bead
    loop = Path("external_perimeter", square, True, 0.45)
    skin = Path("solid_infill", np.array([[1.0, 1.0], [9.0, 1.0]]), False, 0.45)
    layer = lambda i, paths: LayerPaths(i, 0.2 + 0.07 * i, 0.07, paths)  # noqa: E731
    group = combined_group([layer(1, [loop]), layer(2, [loop]), layer(3, [loop])], zone, grow)
    assert [len(g.paths) for g in group] == [0, 0, 1] and group[2].paths[0].height == pytest.approx(0.21)

    reach = 0.45 / 2 + grow  # from the skin's line (y = 1, the loop's sides 1 mm away): the loop's bottom
    side = 1.0 + math.sqrt(reach**2 - 1.0)  # edge, and its sides up to y ≈ 2.2
    for top in (Path("internal_infill", np.array([[1.0, 1.0], [9.0, 9.0]]), False, 0.45),
                Path("top_solid_infill", np.array([[1.0, 1.0], [9.0, 1.0]]), False, 0.45)):
        lower = skin if top.kind == "internal_infill" else top
        group = combined_group([layer(1, [loop, lower]), layer(2, [loop]), layer(3, [loop, top])], zone, grow)
        assert group is not None and lower in group[0].paths
        for lay in group:
            for path in lay.paths:
                y = np.asarray(path.points)[:, 1]
                if path.height is not None and path.height > 0.07 + 1e-9:  # combined: clear of the skin
                    assert lay is group[2] and y.min() >= side - 0.2 - 1e-9
                elif path.kind == "external_perimeter":  # printed on every layer: beside the skin
                    assert y.max() <= side + 0.2 + 1e-9
        assert any(p.height == pytest.approx(0.21) for p in group[2].paths)

    # internal solid infill is combined where the top layer lays solid infill over the lower layers'
    lines = [Path("solid_infill", np.array([[1.0, y], [9.0, y]]), False, 0.45) for y in np.arange(1.0, 9.1, 0.45)]
    group = combined_group([layer(1, [loop, skin]), layer(2, [loop, skin]), layer(3, [loop] + lines)], zone, grow)
    assert group is not None and [len(g.paths) for g in group][:2] == [0, 0]
    far = [p for p in group[2].paths if p.kind == "solid_infill" and not zone.intersects(shapely.LineString(p.points))]
    assert len(far) >= 8 and all(p.height == pytest.approx(0.21) for p in far)
    # and a group whose every path must print as planned is not a group
    assert combined_group([layer(1, [top]), layer(2, []), layer(3, [top])], zone, grow) is None


def test_a_loop_crossing_the_zone_is_cut_at_its_edge():
    import shapely

    square = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
    loop = Path("external_perimeter", square, True, 0.45)
    zone = shapely.Point(10.0, 5.0).buffer(1.0)
    pieces = split_at_zone(loop, zone)
    assert [near for _, near in pieces].count(True) == 1 and len(pieces) == 2
    length = sum(float(np.hypot(*np.diff(p.points, axis=0).T).sum()) for p, _ in pieces)
    assert length == pytest.approx(40.0)
    near = next(p for p, n in pieces if n)
    assert np.all(np.abs(near.points[:, 1] - 5.0) <= 1.0 + 0.2 + 1e-9) and np.all(near.points[:, 0] == 10.0)
    assert all(not p.closed for p, _ in pieces)
    # the original corners are kept, the cuts between them only where a piece ends
    far = next(p for p, n in pieces if not n)
    assert len(far.points) == 6


def test_the_option_off_is_the_pipeline_without_the_stage(block, monkeypatch):
    """print.combine_every_layers = 1 gives the bytes of the pipeline with no combine stage at all."""
    import gcodegen.pipeline as pipeline

    off, _ = _slice(block, "print.combine_every_layers=1")
    monkeypatch.setattr(pipeline, "combine_layers", lambda layers, plan: layers)
    bare, _ = _slice(block, "print.combine_every_layers=1")
    assert off.text == bare.text


def test_the_twin_fills_tall_beads_down_but_not_bridges():
    """Three 0.07 mm layers; on the third a 0.21 mm perimeter bead and a bridge with PrusaSlicer's round-bead
    ;HEIGHT:. The perimeter's bead is material in all three slabs, the bridge only in its own."""
    from twin import parse_gcode, reconstruct

    lines = ["M83", "G92 E0"]
    for k, z in enumerate((0.27, 0.34, 0.41)):
        lines += [";LAYER_CHANGE", f";Z:{z}", ";HEIGHT:0.07", f"G1 Z{z}", "G1 X0 Y0", ";TYPE:External perimeter",
                  ";WIDTH:0.45", "G1 X10 Y0 E0.1"]
        if k == 2:
            lines += [";HEIGHT:0.21", ";WIDTH:0.48", "G1 X0 Y5", "G1 X10 Y5 E0.3",
                      ";TYPE:Bridge infill", ";HEIGHT:0.4", ";WIDTH:0.4", "G1 X0 Y10", "G1 X10 Y10 E0.2"]
    solid = reconstruct(parse_gcode("\n".join(lines) + "\n"))
    import shapely

    assert solid.count == 3
    assert all(r.contains(shapely.Point(5.0, 0.0)) for r in solid.regions)
    assert [r.contains(shapely.Point(5.0, 5.0)) for r in solid.regions] == [True, True, True]
    assert [r.contains(shapely.Point(5.0, 10.0)) for r in solid.regions] == [False, False, True]
