"""Printable orientations (holeopt.placement): resting faces, their costs, and when a part leaves the
as-shipped orientation — on exact CSG parts and, against the designers' own print orientation, on the
Voron 0 parts of ../shared/models/voron."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("manifold3d")

from holeopt.analyze import AnalyzeOptions, analyze  # noqa: E402
from holeopt.mesh import load_stl, mesh_from_triangles  # noqa: E402
from holeopt.placement import Placement, PlacementParams, choose_placement, mass_centre, measure, resting_placements  # noqa: E402
from tests.conftest import MODELS  # noqa: E402
from tests.fixtures import parts as P  # noqa: E402
from tests.reference.print_measures import acceptable, print_measures, read_corners  # noqa: E402


def mesh_of(solid):
    return mesh_from_triangles(P.to_triangles(solid))


def plate_with_side_hole():
    """A 60 × 40 × 6 mm plate with a Ø3 hole along X through its thickness' middle: standing the plate
    on its 40 × 6 end would make the hole vertical (WVE 0) but 60 mm tall on 240 mm²."""
    plate = P.box((0, 0, 0), (60, 40, 6))
    hole = P.cylinder((-1, 20, 3), P.TO_X, 1.5, 62, 48)
    return mesh_of(P.subtract(plate, [hole]))


def block_with_side_hole():
    """A 20 × 20 × 20 mm cube with a Ø8 hole along X: turning it onto its side costs nothing."""
    cube = P.box((0, 0, 0), (20, 20, 20))
    hole = P.cylinder((-1, 10, 10), P.TO_X, 4.0, 22, 64)
    return mesh_of(P.subtract(cube, [hole]))


def test_a_flat_plate_is_not_stood_on_edge_for_its_hole():
    doc = analyze(plate_with_side_hole())
    choice = doc.placement
    assert choice.chosen.as_shipped and choice.reference.as_shipped
    assert np.allclose(doc.orientation.rotation, np.eye(3))
    # the paper's optimum would stand it up; the reason names that turn and what stops it
    assert abs(doc.optimum.build_direction[0]) == pytest.approx(1.0, abs=1e-6)
    assert "kept as shipped" in choice.reason and "tall" in choice.reason


def test_a_cube_turns_when_its_hole_gains_and_nothing_is_lost():
    doc = analyze(block_with_side_hole())
    chosen = doc.placement.chosen
    assert not chosen.as_shipped and abs(chosen.build_direction[0]) == pytest.approx(1.0)
    assert "turned" in doc.placement.reason
    assert doc.orientation.wve < 0.5 * doc.orientation.wve_original
    # a quarter turn, exactly: the part stays axis-aligned on the bed and rests on z = 0
    assert set(np.unique(np.abs(doc.orientation.rotation))) <= {0.0, 1.0}
    assert doc.oriented.bbox[0][2] == 0.0
    # the chosen resting face is a global optimum of the hole error here, so it is certified
    assert doc.orientation.certified and doc.orientation.wve == pytest.approx(doc.optimum.wve, abs=1e-9)


def test_holes_only_gives_the_papers_optimum():
    doc = analyze(plate_with_side_hole(), AnalyzeOptions(policy="holes-only"))
    assert doc.placement is None
    assert abs(doc.orientation.build_direction[0]) == pytest.approx(1.0, abs=1e-6)


def test_a_part_without_holes_is_not_turned():
    mesh = mesh_of(P.box((0, 0, 0), (50, 10, 3)))
    doc = analyze(mesh)
    assert doc.holes == [] and doc.placement.chosen.as_shipped
    assert "no holes" in doc.placement.reason


def _placement(label, wve, height=10.0, contact=100.0, overhang=0.0, stable=True):
    return Placement(label, np.eye(3), np.array([0.0, 0.0, 1.0]), 0.0, 0.0, wve, height, contact, overhang, stable)


def test_small_gains_are_refused_and_equals_go_by_overhang():
    """A gain under min_gain is refused, naming the gain; placements within `tie` of each other are
    equals, the one with the least overhang first (the slicer compares the equals' build times)."""
    shipped = _placement("as shipped", 1.0)
    small = _placement("small", 0.95)
    b = _placement("b", 0.500, overhang=15.0)
    c = _placement("c", 0.504, overhang=5.0)
    tall = _placement("tall", 0.1, height=13.5)
    choice = choose_placement([shipped, small, b, c, tall], has_holes=True)
    assert choice.blocked == (None, "lowers the hole error by only 5.0% (a turn needs 10%)", None, None,
                              "stands 13.5 mm tall (more than 1.3× 10.0 mm)")
    assert choice.chosen is c and choice.equals == (c, b)
    assert choice.reason.startswith("turned c: the hole error drops by 49.6%")
    only_small = choose_placement([shipped, small], has_holes=True)
    assert only_small.chosen is shipped and only_small.equals == (shipped,)
    assert only_small.reason == "kept as shipped: turning small lowers the hole error by only 5.0% (a turn needs 10%)"
    # an equal hole error is never a gain, and a part without holes stays put
    assert choose_placement([shipped, _placement("same", 1.0)], has_holes=True).blocked[1] == "does not lower the hole error"
    assert choose_placement([shipped, tall], has_holes=False).chosen is shipped


def test_resting_faces_of_a_cube_are_its_six_sides():
    mesh = block_with_side_hole()
    candidates = resting_placements(mesh, np.full(len(mesh.faces), 0.2), 0.1, "flat-aware")
    stable = [c for c in candidates if c.stable]
    assert {c.label for c in stable} >= {"as shipped", "upside down (top face down)", "−X side down", "+X side down",
                                         "−Y side down", "+Y side down"}
    for c in stable:
        assert c.height == pytest.approx(20.0)
        assert np.allclose(c.rotation @ c.build_direction, [0.0, 0.0, 1.0])
        # the hole's ceiling hangs over air (steeper than 45° across a chord of 8·sin 45°) unless it stands up
        upright = abs(c.build_direction[0]) == pytest.approx(1.0)
        assert c.overhang_mm2 == pytest.approx(0.0 if upright else 8 * np.sin(np.pi / 4) * 20, rel=0.01, abs=1e-9)


def test_an_unstable_as_shipped_orientation_is_not_the_reference():
    """A part exported lying on a tilted edge does not rest as shipped: the reference is the stable
    placement with the most bed contact, and the part is put on it."""
    tilted = P._place(P.box((0, 0, 0), (30, 20, 5)), P.rot_x(30.0), (0, 0, 0))
    doc = analyze(mesh_of(tilted))
    choice = doc.placement
    assert not choice.candidates[0].stable
    assert choice.reference.stable and choice.chosen is choice.reference
    assert choice.reference.contact_mm2 == pytest.approx(600.0, rel=1e-6)
    assert "as shipped the part does not rest on the bed" in choice.reason


def test_placements_that_miss_the_bed_are_refused():
    """The plate with a side hole on a bed too low to stand it up: standing it on edge is refused for
    the bed, whatever the gain; on a bed too small for it as shipped, it is placed where it fits."""
    mesh = plate_with_side_hole()
    coefficients = np.where(np.arange(len(mesh.faces)) >= 0, 0.5, 0.0)
    loose = PlacementParams(max_height_ratio=100.0, min_contact_ratio=0.0, max_overhang_ratio=100.0, bed=(200.0, 200.0, 30.0))
    choice = choose_placement(resting_placements(mesh, coefficients, 0.1, "flat-aware", loose), True, loose)
    assert choice.chosen.as_shipped
    stand = [why for c, why in zip(choice.candidates, choice.blocked) if abs(c.build_direction[0]) > 0.99]
    assert stand and all(why == "does not fit the bed" for why in stand)
    narrow = PlacementParams(bed=(45.0, 45.0, 100.0))  # 60 mm long: it fits only standing on its end
    choice = choose_placement(resting_placements(mesh, coefficients, 0.1, "flat-aware", narrow), True, narrow)
    assert not choice.candidates[0].fits and choice.reference.fits and not choice.chosen.as_shipped


def test_measure_counts_bed_contact_overhang_and_stability():
    """A T on its stem: the bar's underside hangs over air; the stem's foot is the bed contact."""
    stem = P.box((-2, -10, 0), (2, 10, 20))
    bar = P.box((-15, -10, 20), (15, 10, 24))
    mesh = mesh_of(P.union([stem, bar]))
    height, contact, overhang, stable = measure(mesh, np.eye(3), mass_centre(mesh), PlacementParams())
    assert height == pytest.approx(24.0)
    assert contact == pytest.approx(4 * 20)
    assert overhang == pytest.approx(26 * 20)
    assert stable
    # upside down it rests on the bar's top, with nothing hanging
    flip = np.diag([1.0, -1.0, -1.0])
    height, contact, overhang, stable = measure(mesh, flip, mass_centre(mesh), PlacementParams())
    assert (contact, overhang, stable) == (pytest.approx(30 * 20), pytest.approx(0.0), True)


# --------------------------------------------------------------------------------------------
# against the designers' orientation of the Voron 0 parts, with measures of this test's own


def _voron_parts():
    folder = MODELS / "voron"
    if not folder.is_dir():
        return [pytest.param(None, marks=pytest.mark.skip(reason=f"{folder} not found: ../shared is absent"))]
    return sorted(p for p in folder.iterdir() if p.suffix.lower() == ".stl")


@pytest.fixture(scope="module")
def voron_choices():
    out = {}
    for path in _voron_parts():
        if path is None:
            pytest.skip("../shared is absent")
        doc = analyze(load_stl(path))
        out[path.name] = (doc, read_corners(path))
    return out


def test_voron_parts_keep_an_orientation_their_designers_would_accept(voron_choices):
    """Issue 11's target: on ≥ 95 % of the parts the chosen orientation is the designer's, or one at
    most 1.3× as tall with at least half the flat bed contact and at most 1.2× + 20 mm² of overhang
    (tests/reference/print_measures.py measures them, not holeopt)."""
    verdicts = {name: acceptable(corners, doc.orientation.rotation) for name, (doc, corners) in voron_choices.items()}
    refused = [f"{name}: {why}" for name, (ok, why) in verdicts.items() if not ok]
    assert len(refused) <= 0.05 * len(verdicts), "\n".join(refused)


def test_voron_parts_are_not_turned_for_small_gains(voron_choices):
    """No part leaves its designer's orientation for under a 2 % lower hole error."""
    for name, (doc, _) in voron_choices.items():
        if not np.allclose(doc.orientation.rotation, np.eye(3)):
            gain = 1.0 - doc.orientation.wve / doc.orientation.wve_original
            assert gain >= 0.02, f"{name}: turned for a {gain:.2%} gain"


def test_voron_placements_are_exact_turns_resting_on_the_bed(voron_choices):
    """No tilt of a fraction of a degree: the chosen build direction is the designer's, an axis, or
    a flat face's normal, and the part rests on z = 0 with real contact."""
    for name, (doc, triangles) in voron_choices.items():
        u = doc.orientation.build_direction
        on_axis = np.isclose(np.abs(u).max(), 1.0, atol=1e-12)
        _, contact, _ = print_measures(triangles, doc.orientation.rotation)
        assert on_axis or doc.placement.chosen.label.startswith("the "), name
        assert contact >= 4.0, name
        assert doc.oriented.bbox[0][2] == 0.0, name
