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
