"""The cross-section reference hole finder (tests/reference) against parts with exact hole truths."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest

pytest.importorskip("manifold3d", reason="the CSG fixtures need manifold3d: pip install -e '.[test]'")

from tests.conftest import model_params  # noqa: E402
from tests.fixtures import parts as P  # noqa: E402
from tests.fixtures.tessellations import closed_and_outward, tube  # noqa: E402
from tests.reference import evaluate as E  # noqa: E402
from tests.reference import section_holes as S  # noqa: E402

SPACING = 0.1
NAMES = sorted(P.all_parts())


@functools.lru_cache(maxsize=None)
def part(name: str) -> P.Part:
    return P.all_parts()[name]()


@functools.lru_cache(maxsize=None)
def reference_of(name: str) -> S.Scan:
    return S.scan(part(name).triangles, SPACING)


def axis_aligned(axis) -> bool:
    return bool(np.abs(np.asarray(axis)).max() > 1 - 1e-9)


def same_cylinder(step, truth, axis_deg: float = 0.5) -> bool:
    """Axis within `axis_deg`, axis lines within 0.05 mm + 1 % of r, diameter within 1 %."""
    return (
        E.axis_angle_deg(step.axis, truth.axis) <= axis_deg
        and E.line_distance(step.center, truth.center, np.asarray(truth.axis)) <= 0.05 + 0.01 * truth.radius
        and abs(step.diameter - truth.diameter) <= 0.01 * truth.diameter
    )


def steps_of(scan: S.Scan):
    return [(bore, step) for bore in scan.bores for step in bore.steps]


# --------------------------------------------------------------------------------------------------
# the CSG parts


@pytest.mark.parametrize("name", NAMES)
def test_every_axis_aligned_truth_hole_is_found(name):
    truths = [t for t in part(name).holes if axis_aligned(t.axis) and t.depth >= 1.2]
    steps = steps_of(reference_of(name))
    for truth in truths:
        found = [step for _, step in steps if same_cylinder(step, truth)]
        assert found, f"{name} {truth.name}: Ø{truth.diameter} along {truth.axis} not found"
        step = found[0]
        assert abs(step.depth - truth.depth) <= SPACING + 1e-9, f"{name} {truth.name}: depth {step.depth} vs {truth.depth}"
        assert E.axis_angle_deg(step.axis, truth.axis) == 0.0


@pytest.mark.parametrize("name", NAMES)
def test_nothing_but_truth_holes(name):
    """Every step of every reference bore is one of the part's holes (boss_plate's bosses and shaft are
    convex: no bore)."""
    truths = part(name).holes
    for bore, step in steps_of(reference_of(name)):
        assert any(same_cylinder(step, t, axis_deg=1.0) for t in truths), (
            f"{name}: {E.describe_bore(bore)} is no hole of the part"
        )
    if name == "boss_plate":
        assert reference_of(name).bores == ()


@pytest.mark.parametrize("name, members", [
    ("counterbore_block", {"counterbore", "bore"}),
    ("bracket", {"bearing_seat", "seat_relief"}),
    ("trestle", {"CH1", "CH2"}),
    ("gearbox", {"CH1", "CH2"}),
])
def test_touching_coaxial_walls_are_one_bore(name, members):
    truths = [part(name).hole(m) for m in members]
    bores = [b for b in reference_of(name).bores if any(same_cylinder(s, t) for s in b.steps for t in truths)]
    assert len(bores) == 1
    bore = bores[0]
    deepest = max(truths, key=lambda t: t.depth)
    assert same_cylinder(bore, deepest) and bore.principal.depth == bore.depth
    assert [s.span for s in bore.steps] == sorted(s.span for s in bore.steps)


def test_walls_through_crossings_and_cavities_keep_their_whole_depth():
    """cross_bores: the Ø6 bore along Y is absent where the Ø10 bore along X swallows it; both are still
    one 30 mm bore, the gap counted as partial depth."""
    scan = reference_of("cross_bores")
    bore_y = next(b for b in scan.bores if same_cylinder(b, part("cross_bores").hole("bore_y")))
    assert bore_y.depth == pytest.approx(30.0, abs=SPACING)
    assert 8.0 <= bore_y.principal.partial_depth <= 11.0
    assert bore_y.seen_depth == pytest.approx(bore_y.depth - bore_y.principal.partial_depth)


@pytest.mark.parametrize("name, hole", [("tilted_hole", "tilted"), ("gearbox", "CH3")])
def test_tilted_holes_are_found_along_extra_directions(name, hole):
    truth = part(name).hole(hole)
    scan = reference_of(name)
    assert any(E.axis_angle_deg(d, truth.axis) < 0.1 for d in scan.directions[3:])
    found = [s for _, s in steps_of(scan) if same_cylinder(s, truth)]
    assert found and abs(found[0].depth - truth.depth) <= 2 * SPACING


def test_no_extra_directions_without_tilted_rounds():
    assert len(reference_of("plate_through_holes").directions) == 3
    assert S.scan(part("gearbox").triangles, SPACING, extra_directions=False).directions.shape == (3, 3)


def test_reads_stl_files_and_is_deterministic(tmp_path):
    path = tmp_path / "bracket.stl"
    P.save_part(path, part("bracket"))
    first, second = S.find_holes(path), S.find_holes(str(path))
    assert [(tuple(b.center), b.diameter, b.depth) for b in first] == [(tuple(b.center), b.diameter, b.depth) for b in second]
    assert len(first) == len(reference_of("bracket").bores)
    assert all(b.depth >= 7.0 for b in S.find_holes(path, min_depth=7.0))


def test_inner_loops_are_the_interior_rings_of_the_section():
    """section_polygons (shapely) puts the clockwise loops inside the counter-clockwise ones."""
    triangles = part("bracket").triangles
    sections = S._Sections.cut(S._Welded.build(triangles), S.AXES[2], SPACING)
    plane = int(np.floor(5.0 / SPACING))
    section = S.section_polygons(triangles, S.AXES[2], plane, SPACING)
    in_plane = sections.loop_plane == plane
    assert section.is_valid
    assert sum(len(p.interiors) for p in section.geoms) == int((sections.area[in_plane] < 0).sum()) == 3
    assert section.area == pytest.approx(sections.area[in_plane].sum())


# --------------------------------------------------------------------------------------------------
# meshes built here


@pytest.mark.parametrize("segments, bands", [(32, 4), (24, 7), (64, 1)])
@pytest.mark.parametrize("axis", [0, 1, 2])
def test_banded_bore(segments, bands, axis):
    """A tube Ø8/Ø18 x 10 mm whose walls are tessellated in bands: the bore's cut points lie inside
    its circle (by up to r·(1 − cos(π/2n))) but its vertices on it: diameter exact, one bore."""
    triangles = tube(4.0, 9.0, 10.0, segments, bands, "banded")
    assert closed_and_outward(triangles)
    triangles = np.roll(triangles + [3.0, 4.0, 5.0], axis - 2, axis=2)  # Z to the chosen axis, cyclically
    bores = S.scan(triangles, SPACING, extra_directions=False).bores
    assert len(bores) == 1
    bore = bores[0]
    assert np.array_equal(bore.axis, np.eye(3)[axis])
    assert bore.diameter == pytest.approx(8.0, abs=1e-4)
    assert bore.depth == pytest.approx(10.0, abs=SPACING + 1e-9)
    assert bore.coverage_deg == 360.0 and bore.principal.partial_depth == 0.0
    assert E.line_distance(bore.center, np.roll([3.0, 4.0, 0.0], axis - 2), bore.axis) < 1e-3


def test_slotted_bore_is_an_interrupted_circle():
    bores = S.scan(P.slotted_block(340.0), SPACING, extra_directions=False).bores
    assert len(bores) == 1
    bore = bores[0]
    assert np.array_equal(bore.axis, [0.0, 0.0, 1.0])
    assert bore.diameter == pytest.approx(8.0, rel=0.01)
    assert bore.depth == pytest.approx(10.0, abs=SPACING + 1e-9)
    assert bore.coverage_deg == pytest.approx(340.0, abs=0.5)
    assert E.line_distance(bore.center, [15.0, 15.0, 0.0], bore.axis) < 0.05


def test_a_half_open_bore_is_no_bore():
    assert S.scan(P.slotted_block(200.0), SPACING, extra_directions=False).bores == ()


def test_teardrop_bore_is_its_circular_part():
    bores = S.scan(P.teardrop_block(), SPACING, extra_directions=False).bores
    assert len(bores) == 1
    bore = bores[0]
    assert np.array_equal(bore.axis, [0.0, 1.0, 0.0])
    assert bore.diameter == pytest.approx(8.0, rel=0.01)
    assert bore.depth == pytest.approx(20.0, abs=SPACING + 1e-9)
    assert bore.coverage_deg == pytest.approx(270.0, abs=0.5)
    assert E.line_distance(bore.center, [15.0, 0.0, 15.0], bore.axis) < 0.05


def open_channel(coverage_deg: float, radius: float = 4.0, height: float = 10.0, top_radius: float | None = None,
                 size: float = 20.0) -> np.ndarray:
    """(F, 3, 3) block [0, size]² x [0, height] with a vertical channel open to its +X face (a
    U-channel on the section's outer loop): its centre `channel_centre` inside the block, its arc of
    `coverage_deg` meeting the face on either side. The arc's vertices differ at the bottom (every
    5°) and at the top (about 1.4 times as many, of `top_radius`, by default `radius`), and the wall's
    facets join the two rings as they come along the arc (like the STL export of
    V0_Extrusion_Drilling_Guide's Ø1.5 channels): the sections cut them at scattered distances
    inside the circle, dense, with no three neighbours on it. Caps by ear clipping. Closed,
    outward normals."""
    centre = channel_centre(coverage_deg, radius, size)
    bottom_n = max(1, round(coverage_deg / 5.0))
    top_n = int(bottom_n * 1.4) + 1

    def ring(n: int, r: float):
        """The block's outline, material on its left, with the arc in n segments of radius r; and
        each corner's place along the outline (the arc from 2 to 3)."""
        half = math.acos((size - centre[0]) / r)  # where the circle meets the face
        k = np.arange(n + 1)
        angle = -half - (2 * math.pi - 2 * half) * k / n
        arc = centre + r * np.column_stack([np.cos(angle), np.sin(angle)])
        arc[[0, -1], 0] = size
        outline = np.vstack([[0.0, 0.0], [size, 0.0], arc, [size, size], [0.0, size]])
        return outline, np.r_[0.0, 1.0, 2.0 + k / n, 4.0, 5.0]

    low, low_at = ring(bottom_n, radius)
    high, high_at = ring(top_n, radius if top_radius is None else top_radius)
    low3 = np.column_stack([low, np.zeros(len(low))])
    high3 = np.column_stack([high, np.full(len(high), height)])
    facets = []
    i = j = 0
    while i < len(low) or j < len(high):  # walk both rings along the outline
        next_low = low_at[i + 1] if i + 1 < len(low) else 6.0
        next_high = high_at[j + 1] if j + 1 < len(high) else 6.0
        if next_low <= next_high and i < len(low):
            facets.append([low3[i], low3[(i + 1) % len(low)], high3[j % len(high)]])
            i += 1
        else:
            facets.append([low3[i % len(low)], high3[(j + 1) % len(high)], high3[j]])
            j += 1
    for outline, z, up in ((low, 0.0, False), (high, height, True)):
        for a, b, c in _ear_clip(outline):
            triangle = [[*outline[a], z], [*outline[b], z], [*outline[c], z]]
            facets.append(triangle if up else triangle[::-1])
    return np.array(facets, dtype=np.float64)


def channel_centre(coverage_deg: float, radius: float = 4.0, size: float = 20.0) -> np.ndarray:
    return np.array([size - radius * math.cos(math.radians(360.0 - coverage_deg) / 2), size / 2])


def _ear_clip(polygon: np.ndarray) -> list[tuple[int, int, int]]:
    """Counter-clockwise triangles (index triples) of a simple counter-clockwise polygon (n, 2)."""
    left = list(range(len(polygon)))
    triangles = []
    while len(left) > 3:
        p = polygon[left]
        before, after = np.roll(p, 1, axis=0), np.roll(p, -1, axis=0)
        for k in np.flatnonzero(_cross(p - before, after - p) > 1e-12):
            a, b, c = before[k], p[k], after[k]
            others = np.delete(p, [(k - 1) % len(p), k, (k + 1) % len(p)], axis=0)
            inside = (_cross(b - a, others - a) >= 0) & (_cross(c - b, others - b) >= 0)
            inside &= _cross(a - c, others - c) >= 0
            if not inside.any():
                triangles.append((left[k - 1], left[k], left[(k + 1) % len(left)]))
                del left[k]
                break
        else:
            raise ValueError("not a simple counter-clockwise polygon")
    return triangles + [tuple(left)]


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """z of the cross product of 2-vectors (broadcast over leading axes)."""
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


@pytest.mark.parametrize("coverage, radius", [(275.0, 4.0), (300.0, 4.0), (275.0, 0.75)])
def test_channel_open_to_the_outside_on_a_finely_cut_wall(coverage, radius):
    """A ≥ 270° arc on the section's outer loop whose cut points scatter off the circle: one bore, its
    whole depth, its arc (found through the corner circles at the scales of ARC_SCALES: the circles
    through neighbouring corners miss it)."""
    triangles = open_channel(coverage, radius)
    assert closed_and_outward(triangles)
    bores = S.scan(triangles, SPACING, extra_directions=False).bores
    assert len(bores) == 1
    bore = bores[0]
    assert np.array_equal(bore.axis, [0.0, 0.0, 1.0])
    assert bore.diameter == pytest.approx(2 * radius, rel=0.01)
    assert bore.depth == pytest.approx(10.0, abs=SPACING + 1e-9)
    assert bore.coverage_deg == pytest.approx(coverage, abs=0.5)
    assert bore.principal.partial_depth == 0.0
    assert E.line_distance(bore.center, [*channel_centre(coverage, radius), 0.0], bore.axis) < 0.01


def test_a_finely_cut_channel_needs_the_arc_scales(monkeypatch):
    monkeypatch.setattr(S, "ARC_SCALES", ())
    assert S.scan(open_channel(275.0), SPACING, extra_directions=False).bores == ()


@pytest.mark.parametrize("coverage, radius, top_radius", [
    (260.0, 4.0, None),  # under 270°
    (266.0, 0.75, None),
    (300.0, 4.0, 4.2),  # drafted by 1.1°: a cone
])
def test_a_narrower_or_drafted_channel_is_no_bore(coverage, radius, top_radius):
    triangles = open_channel(coverage, radius, top_radius=top_radius)
    assert closed_and_outward(triangles)
    assert S.scan(triangles, SPACING, extra_directions=False).bores == ()


# --------------------------------------------------------------------------------------------------
# evaluate


class Detected:
    def __init__(self, axis, center, diameter, depth):
        self.axis, self.center = np.asarray(axis, dtype=float), np.asarray(center, dtype=float)
        self.diameter, self.depth = float(diameter), float(depth)


def as_detected(truth, diameter_scale: float = 1.0) -> Detected:
    return Detected(truth.axis, truth.center, truth.diameter * diameter_scale, truth.depth)


def test_match_counts_found_missed_false_and_unverified():
    bracket = part("bracket")
    holes = [as_detected(t) for t in bracket.holes if t.name not in ("m3_1",)]
    off_size = as_detected(bracket.hole("m4_1"), diameter_scale=1.03)
    stray = Detected((0, 0, 1), (40, 20, 5), 5.0, 10.0)
    tilted = Detected((0.6, 0, 0.8), (40, 20, 5), 5.0, 10.0)
    result = E.match(holes + [off_size, stray, tilted], reference_of("bracket"), part="bracket")
    assert len(result.counted) == 6
    assert len(result.missed) == 1 and result.missed[0].center[0] == pytest.approx(18.0)
    assert result.recall == pytest.approx(5 / 6)
    assert set(map(id, result.false)) == {id(off_size), id(stray)}
    assert [id(h) for h in result.unverified] == [id(tilted)]
    assert result.precision == pytest.approx(len(holes) / (len(holes) + 2))
    assert result.missed_lines()[0].startswith("bracket: axis Y Ø3.40 depth 10.00 coverage 360°")
    diameter_errors, axis_errors = E.errors(result)
    assert np.abs(diameter_errors).max() < 0.01 and axis_errors.max() == 0.0


def test_match_uses_steps_and_span_overlap():
    seat = part("bracket").hole("seat_relief")
    reference = reference_of("bracket")
    assert E.match([as_detected(seat)], reference).found  # the relief is a step of the seat's bore
    shifted = Detected(seat.axis, seat.center + [0, 0, 20.0], seat.diameter, seat.depth)
    assert E.match([shifted], reference).false
    stepped = Detected((0, 0, 1), (30, 26, 40), 50.0, 1.0)
    stepped.steps = (as_detected(seat),)
    assert E.match([stepped], reference).true


def test_shallow_bores_are_not_counted_in_recall():
    result = E.match([], reference_of("trestle"), min_depth=1.2)
    assert all(b.seen_depth >= 1.2 for b in result.counted)
    assert math.isnan(result.precision) and result.recall == 0.0


# --------------------------------------------------------------------------------------------------
# real parts


@pytest.mark.parametrize("path", model_params())
def test_real_parts_give_consistent_bores(path):
    scan = S.scan(path)
    assert scan.bores, f"{path.name}: no bore found"
    for bore in scan.bores:
        assert np.linalg.norm(bore.axis) == pytest.approx(1.0)
        assert bore.axis[np.argmax(np.abs(bore.axis))] > 0
        assert bore.principal.depth == bore.depth == max(s.depth for s in bore.steps)
        for step in bore.steps:
            assert step.diameter > 0 and step.depth >= 2 * SPACING - 1e-9
            assert step.span[1] - step.span[0] == pytest.approx(step.depth)
            assert MIN_ARC <= step.coverage_deg <= 360.0
            assert 0.0 <= step.partial_depth <= step.depth - 2 * SPACING + 1e-9


MIN_ARC = S.MIN_ARC_DEG - S.ARC_SLACK_DEG
