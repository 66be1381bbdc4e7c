"""Hole detection against CSG parts with exact ground truth (issue targets)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

pytest.importorskip("manifold3d")

from holeopt.holes import detect_holes
from holeopt.mesh import load_stl, mesh_from_triangles
from tests.conftest import MODELS, model_params
from tests.fixtures.parts import all_parts, truth_facets

PARTS = all_parts()


@dataclass(frozen=True)
class Wall:
    """One coaxial wall of a detected hole: its principal wall or one of its steps."""

    hole: object
    axis: np.ndarray
    center: np.ndarray
    diameter: float
    depth: float
    facets: np.ndarray


def walls(holes) -> list[Wall]:
    """Every cylindrical wall of every detected hole: the principal (the hole's facets less its
    steps') and the cylindrical steps (cones — countersinks, chamfers — are checked apart)."""
    out = []
    for h in holes:
        step_facets = np.concatenate([s.facets for s in h.steps]) if h.steps else np.zeros(0, dtype=np.int64)
        out.append(Wall(h, h.axis, h.center, h.diameter, h.depth, np.setdiff1d(h.facets, step_facets)))
        out.extend(Wall(h, h.axis, s.center, s.diameter, s.depth, s.facets) for s in h.steps if s.half_angle_deg == 0)
    return out


def match(found: list[Wall], truth):
    """Pair each true wall with the detected wall nearest to it (same axis line, diameter)."""
    pairs = {}
    for t in truth:
        best, score = None, np.inf
        for w in found:
            offset = w.center - t.center
            off_axis = np.linalg.norm(offset - (offset @ t.axis) * t.axis)
            s = off_axis + abs(w.diameter - t.diameter) + 10 * (1 - abs(w.axis @ t.axis))
            if s < score:
                best, score = w, s
        pairs[t.name] = best
    return pairs


def same_axis_line(a, b) -> bool:
    offset = b.center - a.center
    return abs(a.axis @ b.axis) > np.cos(np.radians(0.5)) and np.linalg.norm(offset - (offset @ a.axis) * a.axis) < 0.05


@pytest.mark.parametrize("name", sorted(PARTS))
def test_holes_match_ground_truth(name):
    """Every true wall is found, as a hole or as a step of one, with its axis, diameter, depth, centre
    and facets; coaxial walls that meet along the axis (counterbores, reliefs) are steps of one hole."""
    part = PARTS[name]()
    mesh = mesh_from_triangles(part.triangles)
    holes = detect_holes(mesh)
    found = walls(holes)
    assert len(found) == len(part.holes), f"{name}: found {[(round(w.diameter, 3), round(w.depth, 3)) for w in found]}"
    pairs = match(found, part.holes)
    assert len({id(w) for w in pairs.values()}) == len(found)
    for truth in part.holes:
        wall = pairs[truth.name]
        angle = np.degrees(np.arccos(min(1.0, abs(wall.axis @ truth.axis))))
        assert angle < 0.5, f"{truth.name}: axis off by {angle:.3f}°"
        assert abs(wall.diameter - truth.diameter) <= max(0.01 * truth.diameter, 0.02), truth.name
        assert abs(wall.depth - truth.depth) <= 0.02 * truth.depth + 0.05, f"{truth.name}: depth {wall.depth} vs {truth.depth}"
        offset = wall.center - truth.center
        assert np.linalg.norm(offset) < 0.05 + 0.02 * truth.depth, truth.name
        expected = set(truth_facets(part.triangles, truth).tolist())
        got = set(wall.facets.tolist())
        tp = len(expected & got)
        assert tp / len(got) >= 0.98, f"{truth.name}: precision {tp / len(got):.3f}"
        assert tp / len(expected) >= 0.98, f"{truth.name}: recall {tp / len(expected):.3f}"
    for a in part.holes:  # steps of one hole exactly when the truths meet along one axis line
        for b in part.holes:
            if a.name < b.name:
                meet = same_axis_line(a, b) and _touch(a, b)
                assert (pairs[a.name].hole is pairs[b.name].hole) == meet, f"{a.name}, {b.name}"


def _touch(a, b) -> bool:
    """Do the true walls a and b (on one axis line) meet end to end, within 1 mm?"""
    ta, tb = a.center @ a.axis, b.center @ a.axis
    return abs(ta - tb) <= (a.depth + b.depth) / 2 + 1.0


def test_chamfers_are_cone_steps_of_their_holes():
    """plate_chamfered_holes: each through hole has a 45° chamfer on both faces (see its builder):
    two cone steps per hole, 45° half angle, the wide end 2 × the chamfer larger, surrounding the
    axis; and their facets are the hole's (they weigh as the hole)."""
    part = PARTS["plate_chamfered_holes"]()
    holes = detect_holes(mesh_from_triangles(part.triangles))
    assert len(holes) == len(part.holes)
    for h in holes:
        cones = [s for s in h.steps if s.half_angle_deg > 0]
        assert len(cones) == 2
        for c in cones:
            assert c.half_angle_deg == pytest.approx(45.0, abs=0.5)
            assert c.diameter == pytest.approx(h.diameter + 2.0, abs=0.05)
            assert c.depth == pytest.approx(1.0, abs=0.02) and c.coverage_deg > 355
            assert set(c.facets.tolist()) <= set(h.facets.tolist())
        tops = sorted(float((c.center - h.center) @ h.axis) for c in cones)
        assert tops == pytest.approx([-3.5, 3.5], abs=0.05)  # one at each face of the 8 mm plate


def test_convex_cylinders_are_not_holes():
    part = PARTS["boss_plate"]()
    assert part.holes == ()
    assert detect_holes(mesh_from_triangles(part.triangles)) == []


@pytest.mark.parametrize("segments", [24, 32, 64, 128])
def test_segment_counts(segments):
    part = PARTS["plate_through_holes"](segments=segments)
    holes = detect_holes(mesh_from_triangles(part.triangles))
    assert len(holes) == len(part.holes)
    for hole, truth in zip(sorted(holes, key=lambda h: h.diameter), sorted(part.holes, key=lambda t: t.diameter)):
        assert abs(hole.diameter - truth.diameter) <= max(0.01 * truth.diameter, 0.02)


def test_detection_is_deterministic_and_in_facet_order():
    part = PARTS["trestle"]()
    a = detect_holes(mesh_from_triangles(part.triangles))
    b = detect_holes(mesh_from_triangles(part.triangles))
    assert [h.facets.tolist() for h in a] == [h.facets.tolist() for h in b]
    assert [int(h.facets.min()) for h in a] == sorted(int(h.facets.min()) for h in a)
    assert [h.id for h in a] == list(range(1, len(a) + 1))


@pytest.mark.parametrize("path", model_params())
def test_real_parts_have_sane_holes(path):
    mesh = load_stl(path)
    holes = detect_holes(mesh)
    assert holes, f"{path.name}: no holes found in a part full of screw holes"
    lo, hi = mesh.bbox
    for h in holes:
        assert 0.5 < h.diameter < np.max(hi - lo)
        assert 0 < h.depth <= np.linalg.norm(hi - lo)
        assert np.isclose(np.linalg.norm(h.axis), 1.0)
        assert len(np.unique(h.facets)) == len(h.facets) >= 3


# --------------------------------------------------------------------------------------------
# real parts, against an independent cross-section reference (tests/reference/section_holes.py)
#
# What the reference cannot see, so what these figures cannot vouch for: holes on axes other than
# X, Y, Z and the few extra directions it finds from the mesh alone (tilted holes tessellated in
# bands); walls shallower than about two section spacings (0.2 mm); drafted walls; arcs under
# 270°; polygons coarser than an octagon; walls whose vertices are off the cylinder. A detected hole
# off every direction the reference cut is "unverified", neither true nor false.


@pytest.fixture(scope="module")
def real_part_matches():
    from tests.conftest import shared_models
    from tests.reference.evaluate import match
    from tests.reference.section_holes import scan

    paths = shared_models() + sorted(p for p in (MODELS / "voron").glob("*") if p.suffix.lower() == ".stl")
    if not paths:
        pytest.skip(f"{MODELS} not found: ../shared is absent")
    return [match(detect_holes(load_stl(p)), scan(p), part=p.stem, min_depth=1.2) for p in paths]


def test_real_parts_recall_and_precision(real_part_matches):
    """Issue 11's targets on the shared Prusa and Voron parts: recall ≥ 0.97 of the holes at least
    1.2 mm deep, precision ≥ 0.99, diameter within 1 % or 0.05 mm, axis within 0.5°."""
    from tests.reference.evaluate import describe_bore, describe_hole, errors

    counted = sum(len(m.counted) for m in real_part_matches)
    found = sum(len(m.found) for m in real_part_matches)
    true = sum(len(m.true) for m in real_part_matches)
    false = [describe_hole(h, m.part) for m in real_part_matches for h in m.false]
    missed = [describe_bore(b, m.part) for m in real_part_matches for b in m.missed]
    assert counted > 150
    assert found / counted >= 0.97, "missed:\n" + "\n".join(missed)
    assert true / (true + len(false)) >= 0.99, "false:\n" + "\n".join(false)
    for m in real_part_matches:
        diameter_errors, axis_errors = errors(m)
        for pair, d, a in zip(m.pairs, diameter_errors, axis_errors):
            assert abs(d) <= max(0.01 * pair.reference.diameter, 0.05), f"{m.part}: {describe_hole(pair.detected)} Ø off by {d:.3f}"
            assert a <= 0.5, f"{m.part}: {describe_hole(pair.detected)} axis off by {a:.2f}°"


def test_shallow_rings_are_steps_of_their_holes_not_holes(real_part_matches):
    """Every detected hole at least 1.2 mm deep (a principal wall) or a step of one: a 0.15–0.6 mm ring
    of an insert hole never stands alone beside the hole it belongs to."""
    for m in real_part_matches:
        holes = list(m.true) + list(m.false) + list(m.unverified)
        for a in holes:
            if a.depth >= 1.2:
                continue
            for b in holes:
                if b is a:
                    continue
                offset = b.center - a.center
                coaxial = abs(a.axis @ b.axis) > np.cos(np.radians(1.0)) and np.linalg.norm(offset - (offset @ a.axis) * a.axis) < 0.05
                gap = abs(offset @ a.axis) - (a.depth + b.depth) / 2
                assert not (coaxial and gap < 0.5), f"{m.part}: a {a.depth:.2f} mm ring Ø{a.diameter:.2f} beside Ø{b.diameter:.2f}"
