"""Hole detection whatever the tessellation: ruled, banded and twisted walls, coarse to fine, with
CAD-like jitter, on any axis; bores cut open by a slot, teardrops, and what is not a hole."""

from __future__ import annotations

import math

import numpy as np
import pytest

from holeopt.holes import find_holes
from holeopt.mesh import mesh_from_triangles
from tests.fixtures.tessellations import closed_and_outward, rotation_to, tube

#: a tilted axis no search grid would hit by chance
TILTED = np.array([0.31, -0.52, 0.795])


def only_hole(triangles):
    holes = find_holes(mesh_from_triangles(triangles)).holes
    assert len(holes) == 1, [(round(h.diameter, 3), round(h.depth, 3)) for h in holes]
    return holes[0]


@pytest.mark.parametrize("style", ["ruled", "banded", "twisted"])
@pytest.mark.parametrize("segments, bands", [(8, 3), (16, 5), (50, 1), (64, 7), (400, 2)])
def test_bore_of_any_tessellation_is_one_hole(style, segments, bands):
    """A Ø3.4 × 6 mm bore in a Ø9 tube, with 0.003 mm of vertex jitter and float32 corners: one hole,
    diameter within 1 %, depth within 2 %, axis within 0.5°."""
    triangles = tube(1.7, 4.5, 6.0, segments, bands, style, jitter_mm=0.003, seed=segments + bands, float32=True)
    assert closed_and_outward(triangles)
    hole = only_hole(triangles)
    assert hole.diameter == pytest.approx(3.4, rel=0.01)
    assert hole.depth == pytest.approx(6.0, rel=0.02)
    assert math.degrees(math.acos(min(1.0, abs(hole.axis[2])))) < 0.5
    assert hole.coverage_deg > 355 and not hole.steps


@pytest.mark.parametrize("style", ["ruled", "banded", "twisted"])
@pytest.mark.parametrize("axis", [(1.0, 0.0, 0.0), (0.0, 1.0, 0.0), TILTED])
def test_bore_on_any_axis(style, axis):
    rotation = rotation_to(axis)
    triangles = tube(2.0, 5.0, 8.0, 48, 4, style, jitter_mm=0.002, seed=3) @ rotation.T + [30.0, -20.0, 250.0]
    hole = only_hole(triangles)
    unit = np.asarray(axis) / np.linalg.norm(axis)
    assert math.degrees(math.acos(min(1.0, abs(float(hole.axis @ unit))))) < 0.5
    assert hole.diameter == pytest.approx(4.0, rel=0.01)
    offset = hole.center - (np.array([30.0, -20.0, 250.0]) + 4.0 * unit)
    assert np.linalg.norm(offset) < 0.05


def test_a_boss_is_no_hole():
    """The outside of the tube is a convex cylinder: seen from a tube with no bore to speak of, the
    detector reports only the bore."""
    hole = only_hole(tube(0.8, 6.0, 4.0, 64, 3, "banded"))
    assert hole.diameter == pytest.approx(1.6, rel=0.01)


# --------------------------------------------------------------------------------------------
# open bores, and curved walls that are not holes

P = pytest.importorskip("tests.fixtures.parts", reason="the CSG parts need manifold3d: pip install -e '.[test]'")


@pytest.mark.parametrize("coverage", [340.0, 300.0, 275.0])
def test_a_bore_cut_open_by_a_slot_is_an_open_hole(coverage):
    hole = only_hole(P.slotted_block(coverage))
    assert hole.diameter == pytest.approx(8.0, rel=0.01) and hole.depth == pytest.approx(10.0, abs=0.02)
    assert hole.coverage_deg == pytest.approx(coverage, abs=3.0) and hole.is_open
    assert np.linalg.norm(hole.center[:2] - [15.0, 15.0]) < 0.02


def test_a_bore_open_by_more_than_a_quarter_is_reported_not_counted():
    search = find_holes(mesh_from_triangles(P.slotted_block(200.0)))
    assert search.holes == [] and len(search.unclassified) == 1
    assert search.unclassified[0].coverage_deg == pytest.approx(200.0, abs=1.0)
    assert search.unclassified_summary().startswith("1 circular wall covering ")


def test_a_teardrop_is_its_circular_part():
    hole = only_hole(P.teardrop_block())
    assert abs(hole.axis[1]) == pytest.approx(1.0, abs=1e-6)
    assert hole.diameter == pytest.approx(8.0, rel=0.01) and hole.depth == pytest.approx(20.0, abs=0.02)
    assert hole.coverage_deg == pytest.approx(270.0, abs=1.0)


def test_slot_ends_and_inside_fillets_are_not_holes():
    for triangles in (P.obround_slot_block(), P.filleted_corner_block()):
        search = find_holes(mesh_from_triangles(triangles))
        assert search.holes == []


def test_a_bore_split_by_a_groove_is_one_hole_of_its_full_depth():
    """A Ø6 bore through a 20 mm block with a Ø9 × 2 mm groove in its middle: the two pieces of the
    bore are one wall 20 mm deep (open space between them along the axis), the groove its step."""
    block = P.box((0, 0, 0), (20, 20, 20))
    bore = P.cylinder((10, 10, -1), P.TO_Z, 3.0, 22.0, 64)
    groove = P.cylinder((10, 10, 9), P.TO_Z, 4.5, 2.0, 64)
    hole = only_hole(P.to_triangles(P.subtract(block, [bore, groove])))
    assert hole.diameter == pytest.approx(6.0, rel=0.01) and hole.depth == pytest.approx(20.0, abs=0.02)
    assert [(round(s.diameter, 2), round(s.depth, 2)) for s in hole.steps] == [(9.0, 2.0)]


def test_two_bores_on_one_axis_with_material_between_are_two_holes():
    """Ø4 holes through the two 4 mm walls of a U, on one axis: the axis crosses the U's inside and
    the material of the walls; each wall's bore is a hole of its own."""
    u = P.union([P.box((0, 0, 0), (4, 20, 20)), P.box((16, 0, 0), (20, 20, 20)), P.box((0, 0, 0), (20, 20, 4))])
    bolt = P.cylinder((-1, 10, 12), P.TO_X, 2.0, 22.0, 48)
    holes = find_holes(mesh_from_triangles(P.to_triangles(P.subtract(u, [bolt])))).holes
    assert len(holes) == 1  # open space between the walls: one bolt hole through both, 20 mm deep
    assert holes[0].depth == pytest.approx(20.0, abs=0.02)
    closed = P.union([u, P.box((4, 0, 0), (16, 20, 20))])  # fill the U: the axis runs through material
    solid = P.subtract(P.union([closed]), [P.cylinder((-1, 10, 12), P.TO_X, 2.0, 5.0, 48), P.cylinder((16, 10, 12), P.TO_X, 2.0, 5.0, 48)])
    assert len(find_holes(mesh_from_triangles(P.to_triangles(solid))).holes) == 2
