"""The twin's hole measures against the independent reference (tests/reference/hole_voxels.py) on real
PrusaSlicer G-code: a block with a vertical and a horizontal hole, exact cylinders as the truth."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest

from tests.conftest import require_program
from tests.reference.hole_voxels import measure_hole, read_beads
from twin import measure_holes, parse_gcode, reconstruct


def _block_stl(path):
    manifold3d = pytest.importorskip("manifold3d")
    stl = pytest.importorskip("stl")
    block = manifold3d.Manifold.cube([16.0, 16.0, 10.0], True)
    vertical = manifold3d.Manifold.cylinder(12.0, 2.5, 2.5, 256, True).translate([-3.5, 3.5, 0.0])
    horizontal = manifold3d.Manifold.cylinder(20.0, 3.0, 3.0, 256, True).rotate([90.0, 0.0, 0.0]).translate([3.0, 0.0, 0.0])
    mesh = (block - vertical - horizontal).to_mesh()
    v, f = np.asarray(mesh.vert_properties)[:, :3], np.asarray(mesh.tri_verts)
    m = stl.mesh.Mesh(np.zeros(len(f), dtype=stl.mesh.Mesh.dtype))
    m.vectors = v[f]
    m.save(str(path))


@pytest.fixture(scope="module")
def prusaslicer_block(tmp_path_factory):
    exe = require_program("prusa-slicer")
    base = tmp_path_factory.mktemp("holes")
    _block_stl(base / "block.stl")
    out = base / "block.gcode"
    run = subprocess.run([exe, "--datadir", str(base / "ps"),  # a config folder of its own (xdist workers)
                          "--export-gcode", "--layer-height", "0.2", "--first-layer-height", "0.2", "--center", "100,100",
                          "-o", str(out), str(base / "block.stl")], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-500:]
    # the block (centred at 100, 100, resting on z = 0): holes in machine coordinates
    holes = {"vertical": ([96.5, 103.5, 5.0], [0.0, 0.0, 1.0], 5.0, 10.0), "horizontal": ([103.0, 100.0, 5.0], [0.0, 1.0, 0.0], 6.0, 16.0)}
    return out.read_text(), holes


@pytest.mark.parametrize("name", ["vertical", "horizontal"])
def test_twin_agrees_with_the_reference_per_hole(prusaslicer_block, name):
    text, holes = prusaslicer_block
    c, a, d, depth = holes[name]
    solid = reconstruct(parse_gcode(text), np.array([[c[0] - 6, c[1] - 9, 0.0, c[0] + 6, c[1] + 9, 10.5]]))
    twin = measure_holes(solid, [c], [a], [d], [depth])[0]
    ref = measure_hole(read_beads(text), c, a, d, depth, dv=0.005, dt=0.25)
    assert ref["error"] > 0.1
    assert twin.vol_error == pytest.approx(ref["error"], rel=0.10)
    assert twin.vol_inside == pytest.approx(ref["inside"], rel=0.15, abs=0.02)
    assert twin.pin_diameter == pytest.approx(ref["pin"], abs=0.05)
    # what a user checks: a pin close to the design Ø passes, the error is small against the hole's volume
    assert d - 0.3 < twin.pin_diameter < d + 0.05
    assert twin.vol_error < 0.05 * np.pi * d * d / 4 * depth


def _edge_hole_plate(path):
    """A 14 × 8 × 2 mm plate with two Ø3.2 through holes at y = 4: one at x = 2, 0.4 mm from the −X edge
    (the wall to the edge thinner than one 0.45 mm external perimeter, as at the gearbox's bolt1 and bolt2),
    one at x = 9 in the open. Returns the holes (name → (x, y))."""
    from holeopt.mesh import save_stl
    from tests.fixtures.parts import TO_Z, box, cylinder, subtract, to_triangles

    holes = {"edge": (2.0, 4.0), "open": (9.0, 4.0)}
    tools = [cylinder((x, y, -1.0), TO_Z, 1.6, 4.0, 48) for x, y in holes.values()]
    save_stl(path, to_triangles(subtract(box((0, 0, 0), (14, 8, 2)), tools)))
    return holes


def test_hole_next_to_a_thin_edge_wall_measures_like_one_in_the_open(tmp_path):
    """Issue 15, the gearbox's bolt1/bolt2 defect: a 0.4 mm wall between a hole and the part's edge is too
    thin for a perimeter loop; left unprinted (before thin walls) it is wall missing and open to the hole —
    1.82 mm³ against 0.27 for the same bolt hole in the open. Printed as a thin wall the two holes measure
    alike on the twin."""
    import json

    from plugin.cli import main
    from twin import read_gcode_file

    holes = _edge_hole_plate(tmp_path / "plate.stl")
    out, summary = tmp_path / "plate.gcode", tmp_path / "plate.json"
    assert main([str(tmp_path / "plate.stl"), "-o", str(out), "--summary", str(summary), "--orient", "keep",
                 "--layers", "uniform", "--layer-height", "0.2", "--first-layer", "0.2", "--min-layer", "0.2"]) == 0
    offset = np.asarray(json.loads(summary.read_text())["gcode"]["offset"], dtype=np.float64)
    centers = np.array([[x, y, 1.0] for x, y in holes.values()]) + offset
    windows = np.concatenate([centers - [3.0, 3.0, 1.5], centers + [3.0, 3.0, 1.5]], axis=1)
    solid = reconstruct(read_gcode_file(out), windows)
    edge, open_ = measure_holes(solid, centers, [[0.0, 0.0, 1.0]] * 2, [3.2, 3.2], [2.0, 2.0], list(holes))
    assert open_.vol_error < 0.4  # a well printed Ø3.2 × 2 mm hole (the yardstick)
    assert edge.vol_open < 1.5 * open_.vol_open + 0.02  # the thin wall is there: no missing wall open to the hole
    assert edge.vol_error < 1.25 * open_.vol_error + 0.02
    assert edge.pin_diameter == pytest.approx(open_.pin_diameter, abs=0.05)
