"""Requirements TOML (holeopt.requirements): loading, the three judgment forms, hole selection, weights."""

from __future__ import annotations

import textwrap
from dataclasses import replace

import numpy as np
import pytest

from holeopt.errors import UserError
from holeopt.holes import Hole
from holeopt.requirements import (
    HoleSelector,
    Requirements,
    assign_weights,
    grade_judgments,
    load_requirements,
    parse_strength,
    select_holes,
)
from holeopt.weights import tfn, tfn_ahp

BRIEF_TOML = """
[holes.bearing]            # a hole picked by a point on (or near) its axis, in STL coordinates, mm
near = [10.0, 12.0, 28.0]
diameter = 6.0             # optional: disambiguates coaxial steps
[holes.pin]
near = [5.0, 3.0, 10.0]
[judgments]                # TFN judgment matrix, rows and columns in this order
order = ["bearing", "pin"]
matrix = [ [[1,1,1],[4,5,6]], [[0.1667,0.2,0.25],[1,1,1]] ]
"""


def hole(hid, center, axis, diameter, depth, name=None):
    axis = np.asarray(axis, dtype=float)
    return Hole(
        id=hid,
        name=name,
        axis=axis / np.linalg.norm(axis),
        center=np.asarray(center, dtype=float),
        diameter=float(diameter),
        depth=float(depth),
        facets=np.arange(4, dtype=np.int64),
    )


# a part with: bearing Ø6 along z at (10,12) z 20..36, a coaxial Ø10 counterbore z 36..40,
# a pin Ø3 along x through (5,3,10), and a bolt hole Ø4 along y far away
HOLES = [
    hole(1, (10, 12, 28), (0, 0, 1), 6.0, 16.0),
    hole(2, (10, 12, 38), (0, 0, 1), 10.0, 4.0),
    hole(3, (5, 3, 10), (1, 0, 0), 3.0, 8.0),
    hole(4, (40, 30, 5), (0, 1, 0), 4.0, 10.0),
]


def write(tmp_path, text, name="req.toml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


# ----------------------------------------------------------------------------- loading


def test_brief_form_loads(tmp_path):
    req = load_requirements(write(tmp_path, BRIEF_TOML))
    assert [s.name for s in req.selectors] == ["bearing", "pin"]
    np.testing.assert_array_equal(req.selectors[0].near, [10.0, 12.0, 28.0])
    assert req.selectors[0].diameter == 6.0
    assert req.selectors[1].diameter is None
    assert req.order == ("bearing", "pin")
    assert req.tfn.shape == (2, 2, 3)
    np.testing.assert_array_equal(req.tfn[0, 1], [4, 5, 6])
    assert req.source == "matrix"


def test_pairs_give_the_same_weights_as_the_matrix(tmp_path):
    # the paper's trestle Q1 written as sentences
    pairs = [
        "CH2 > CH1: moderate", "CH5 > CH2: essential", "CH5 > CH1: high",
        "CH1 = CH3", "CH1 = CH6", "CH3 = CH6", "CH2 = CH4",
        "CH2 > CH3: M3", "CH4 > CH1: 3", "CH4 > CH3: moderate", "CH2 > CH6: moderate", "CH4 > CH6: moderate",
        "CH4 < CH5: essential", "CH3 < CH5: M7", "CH6 < CH5: high",
    ]
    holes_toml = "".join(f"[holes.CH{k}]\nnear = [{k}.0, 0.0, 0.0]\n" for k in range(1, 7))
    quoted = ", ".join(f'"{p}"' for p in pairs)
    req = load_requirements(write(tmp_path, holes_toml + f"[judgments]\npairs = [{quoted}]\n"))
    assert req.source == "pairs"
    result = tfn_ahp(req.tfn)
    np.testing.assert_array_equal(np.round(result.weights, 4), [0.0591, 0.1523, 0.0591, 0.1523, 0.5181, 0.0591])
    # and the same file with the matrix
    m3, m5, m7 = tfn(3), tfn(5), tfn(7)
    expect = np.ones((6, 6, 3))
    for i, j, m in [(1, 0, m3), (1, 2, m3), (1, 5, m3), (3, 0, m3), (3, 2, m3), (3, 5, m3),
                    (4, 1, m5), (4, 3, m5), (4, 0, m7), (4, 2, m7), (4, 5, m7)]:
        expect[i, j] = m
        expect[j, i] = (1 / m[2], 1 / m[1], 1 / m[0])
    np.testing.assert_allclose(req.tfn, expect)


def test_pairs_order_and_reversed_sentence(tmp_path):
    text = BRIEF_TOML.replace(
        'order = ["bearing", "pin"]\nmatrix = [ [[1,1,1],[4,5,6]], [[0.1667,0.2,0.25],[1,1,1]] ]',
        'pairs = ["pin < bearing: Essential"]',
    )
    req = load_requirements(write(tmp_path, text))
    np.testing.assert_array_equal(req.tfn[0, 1], [4, 5, 6])
    np.testing.assert_allclose(req.tfn[1, 0], [1 / 6, 1 / 5, 1 / 4])
    matrix_req = load_requirements(write(tmp_path, BRIEF_TOML, "m.toml"))
    np.testing.assert_allclose(tfn_ahp(req.tfn).weights, tfn_ahp(matrix_req.tfn).weights, atol=1e-4)


def test_parse_strength():
    assert parse_strength("essential") == 5
    assert parse_strength(" Very   Strong ") == 7
    assert parse_strength("M8") == 8
    assert parse_strength("2") == 2
    with pytest.raises(ValueError):
        parse_strength("M10")


def test_grade_form(tmp_path):
    text = """
    [holes.bearing]
    near = [10.0, 12.0, 28.0]
    grade = "IT6"
    [holes.pin]
    near = [5.0, 3.0, 10.0]
    grade = "it8"
    [holes.bolt]
    near = [40.0, 30.0, 5.0]
    grade = 11
    """
    req = load_requirements(write(tmp_path, text))
    assert req.source == "grade"
    assert [s.grade for s in req.selectors] == [6, 8, 11]
    np.testing.assert_array_equal(req.tfn[0, 1], tfn(3))  # 2 grades tighter: 10^(2/5) = 2.5 → M3
    np.testing.assert_array_equal(req.tfn[0, 2], tfn(9))  # 5 grades: 10 → capped at M9
    np.testing.assert_array_equal(req.tfn[1, 2], tfn(4))  # 3 grades: 3.98 → M4
    w = assign_weights(HOLES, req)
    assert w.method == "tfn-ahp"
    assert w.omega[1] > w.omega[3] > w.omega[4]


def test_grade_mapping_table():
    q = grade_judgments([7, 7, 8, 9, 10, 11, 12, 13])
    assert [int(q[0, j, 1]) for j in range(8)] == [1, 1, 2, 3, 4, 6, 9, 9]
    np.testing.assert_allclose(q[2, 0], (1 / 3, 1 / 2, 1))


@pytest.mark.parametrize("grades", [(5, 10, 15), (1, 9, 18), (6, 7, 7, 8, 9, 11, 12, 14), (3, 16)])
def test_wide_grade_spans_stay_consistent(grades):
    q = grade_judgments(grades)
    result = tfn_ahp(q)  # CR < 0.10, or this raises
    assert result.consistency_ratio < 0.1
    w = result.weights
    g = np.asarray(grades)
    assert all(w[i] > w[j] for i in range(len(g)) for j in range(len(g)) if g[i] < g[j])


def test_no_judgments_gives_equal_weights_over_named(tmp_path):
    text = """
    [holes.bearing]
    near = [10.0, 12.0, 28.0]
    [holes.pin]
    near = [5.0, 3.0, 10.0]
    """
    req = load_requirements(write(tmp_path, text))
    assert req.source == "none"
    w = assign_weights(HOLES, req)
    assert w.method == "equal" and w.consistency_ratio is None
    assert w.omega == {1: 0.5, 3: 0.5}
    assert w.rest_ids == (2, 4)


BAD_FILES = [
    ('[holes.a]\nnear = [0, 0\n', "not valid TOML"),
    ('[holes.a]\nnear = [0, 0, 0]\n[extra]\nx = 1\n', "unknown key 'extra'"),
    ('[holes.a]\nnear = [0, 0, 0]\nradius = 2\n', "[holes.a] unknown key 'radius'"),
    ('[holes.a]\nnear = [0, 0, 0]\n[judgments]\norder = ["a"]\nmatrix = [[[1,1,1]]]\nweights = 1\n', "[judgments] unknown key 'weights'"),
    ('[holes.a]\nnear = [0, 0]\n', "[holes.a] near"),
    ('[holes.a]\nnear = [0, 0, "x"]\n', "[holes.a] near"),
    ('[holes.a]\ndiameter = 3\n', "near is missing"),
    ('[holes.a]\nnear = [0, 0, 0]\ndiameter = -3\n', "[holes.a] diameter"),
    ('[holes.a]\nnear = [0, 0, 0]\ngrade = "H7"\n', "[holes.a] grade"),
    ('[judgments]\npairs = []\n', "no [holes.NAME]"),
    ('[holes."a b"]\nnear = [0, 0, 0]\n', "bad hole name"),
    ('[holes.a]\nnear = [0,0,0]\n[holes.b]\nnear = [1,0,0]\n[judgments]\norder = ["a"]\nmatrix = [[[1,1,1]]]\n', "order leaves out 'b'"),
    ('[holes.a]\nnear = [0,0,0]\n[holes.b]\nnear = [1,0,0]\n[judgments]\norder = ["a", "c"]\nmatrix = [[[1,1,1],[1,1,1]],[[1,1,1],[1,1,1]]]\n', "order names 'c'"),
    ('[holes.a]\nnear = [0,0,0]\n[holes.b]\nnear = [1,0,0]\n[judgments]\norder = ["a", "a"]\nmatrix = [[[1,1,1],[1,1,1]],[[1,1,1],[1,1,1]]]\n', "twice"),
    ('[holes.a]\nnear = [0,0,0]\n[holes.b]\nnear = [1,0,0]\n[judgments]\nmatrix = [[[1,1,1],[1,1,1]],[[1,1,1],[1,1,1]]]\n', "order is missing"),
    ('[holes.a]\nnear = [0,0,0]\n[holes.b]\nnear = [1,0,0]\n[judgments]\norder = ["a", "b"]\nmatrix = [[[1,1,1],[2,3,4]],[[1,1,1]]]\n', "must be square"),
    ('[holes.a]\nnear = [0,0,0]\n[holes.b]\nnear = [1,0,0]\n[judgments]\norder = ["a", "b"]\nmatrix = [[[1,1,1],[2,3,4]]]\n', "has 1 row(s)"),
    ('[holes.a]\nnear = [0,0,0]\n[holes.b]\nnear = [1,0,0]\n[judgments]\norder = ["a", "b"]\nmatrix = [[[1,1,1],[4,3,2]],[[1,1,1],[1,1,1]]]\n', "a ≤ b ≤ c"),
    ('[holes.a]\nnear = [0,0,0]\n[holes.b]\nnear = [1,0,0]\n[judgments]\norder = ["a", "b"]\nmatrix = [[[1,1,1],[2,"x",4]],[[1,1,1],[1,1,1]]]\n', "entry (a, b)"),
    ('[holes.a]\nnear = [0,0,0]\n[holes.b]\nnear = [1,0,0]\n[holes.c]\nnear = [2,0,0]\n[judgments]\npairs = ["a > b: moderate"]\n', "no judgment between a and c"),
    ('[holes.a]\nnear = [0,0,0]\n[holes.b]\nnear = [1,0,0]\n[judgments]\npairs = ["a is better than b"]\n', "is not a judgment"),
    ('[holes.a]\nnear = [0,0,0]\n[holes.b]\nnear = [1,0,0]\n[judgments]\npairs = ["a > b: huge"]\n', "unknown strength 'huge'"),
    ('[holes.a]\nnear = [0,0,0]\n[holes.b]\nnear = [1,0,0]\n[judgments]\npairs = ["a > b"]\n', "has no strength"),
    ('[holes.a]\nnear = [0,0,0]\n[holes.b]\nnear = [1,0,0]\n[judgments]\npairs = ["a > z: M3"]\n', "names 'z'"),
    ('[holes.a]\nnear = [0,0,0]\n[holes.b]\nnear = [1,0,0]\n[judgments]\npairs = ["a > b: M3", "b < a: M3"]\n', "again"),
    ('[holes.a]\nnear = [0,0,0]\n[holes.b]\nnear = [1,0,0]\n[judgments]\npairs = ["a > a: M3"]\n', "itself"),
    ('[holes.a]\nnear = [0,0,0]\n[holes.b]\nnear = [1,0,0]\n[judgments]\npairs = ["a = b: M3"]\n', "says equal"),
    ('[holes.a]\nnear = [0,0,0]\n[holes.b]\nnear = [1,0,0]\n[judgments]\npairs = ["a = b"]\nmatrix = []\n', "both matrix and pairs"),
    ('[holes.a]\nnear = [0,0,0]\ngrade = 7\n[holes.b]\nnear = [1,0,0]\n', "has no grade"),
    ('[holes.a]\nnear = [0,0,0]\ngrade = 7\n[judgments]\npairs = []\n', "grade and [judgments]"),
    (
        '[holes.a]\nnear = [0,0,0]\n[holes.b]\nnear = [1,0,0]\n[holes.c]\nnear = [2,0,0]\n'
        '[judgments]\npairs = ["a > b: extreme", "b > c: extreme", "c > a: extreme"]\n',
        "inconsistent",
    ),
]


@pytest.mark.parametrize("text, fragment", BAD_FILES)
def test_bad_files(tmp_path, text, fragment):
    path = write(tmp_path, text)
    with pytest.raises(UserError) as info:
        load_requirements(path)
    msg = str(info.value)
    assert msg.startswith(str(path)), msg
    assert fragment in msg, msg
    assert "\n" not in msg


def test_missing_file(tmp_path):
    with pytest.raises(UserError, match="not found"):
        load_requirements(tmp_path / "none.toml")


# ----------------------------------------------------------------------------- selection


def req_of(*selectors, tfn_matrix=None, source="none"):
    n = len(selectors)
    q = np.ones((n, n, 3)) if tfn_matrix is None else np.asarray(tfn_matrix, dtype=float)
    return Requirements(
        selectors=tuple(selectors), order=tuple(s.name for s in selectors), tfn=q, source=source, path="r.toml"
    )


def sel(name, near, diameter=None):
    return HoleSelector(name=name, near=np.asarray(near, dtype=float), diameter=diameter)


def test_select_by_point():
    picked = select_holes(HOLES, req_of(sel("pin", (5.0, 3.0, 10.0)), sel("bolt", (40.5, 33.0, 5.2))))
    assert picked == {"pin": (3, 0), "bolt": (4, 0)}


def test_select_by_point_on_wall_and_beyond_end():
    # a point on the Ø3 pin wall (1.5 mm off axis = its margin 1.5 mm) and 0.8 mm past its end
    assert select_holes(HOLES, req_of(sel("a", (5.0, 4.5, 10.0)))) == {"a": (3, 0)}
    assert select_holes(HOLES, req_of(sel("b", (9.8, 3.0, 10.0)))) == {"b": (3, 0)}


def test_two_selectors_picking_one_hole():
    with pytest.raises(UserError, match=r"both pick CH3"):
        select_holes(HOLES, req_of(sel("a", (5.0, 3.0, 10.0)), sel("b", (6.0, 3.0, 10.0))))


def test_coaxial_steps_pick_by_depth_then_diameter():
    # inside the Ø6 bore's depth: the Ø6 bore, even though the Ø10 counterbore's capsule reaches it
    assert select_holes(HOLES, req_of(sel("b", (10.0, 12.0, 34.0)))) == {"b": (1, 0)}
    # at the step (z = 36) both are equally near: ambiguous, the message asks for a diameter
    with pytest.raises(UserError) as info:
        select_holes(HOLES, req_of(sel("b", (10.0, 12.0, 36.0))))
    msg = str(info.value)
    assert "ambiguous" in msg and "CH1" in msg and "CH2" in msg and "diameter" in msg
    # diameter disambiguates (within 5 % / 0.2 mm)
    assert select_holes(HOLES, req_of(sel("b", (10.0, 12.0, 36.0), diameter=6.1))) == {"b": (1, 0)}
    assert select_holes(HOLES, req_of(sel("b", (10.0, 12.0, 36.0), diameter=10.3))) == {"b": (2, 0)}


def test_steps_of_one_hole_are_named_one_by_one():
    """A counterbored hole is one hole with a step; a file may still name the bore and the
    counterbore apart: each wall keeps its own weight, the hole weighs as the more important one."""
    from holeopt.holes import HoleStep

    step = HoleStep(np.array([0.0, 0.0, 1.0]), 10.0, 4.0, np.array([10.0, 12.0, 38.0]), 360.0, np.arange(4, 8))
    stepped = replace(hole(1, (10, 12, 28), (0, 0, 1), 6.0, 16.0), facets=np.arange(8), steps=(step,))
    holes = [stepped, HOLES[2]]
    req = req_of(sel("bore", (10.0, 12.0, 30.0)), sel("seat", (10.0, 12.0, 38.5), diameter=10.0), sel("pin", (5.0, 3.0, 10.0)),
                 source="matrix", tfn_matrix=np.array([[[1, 1, 1], [2, 3, 4], [4, 5, 6]], [[1 / 4, 1 / 3, 1 / 2], [1, 1, 1], [2, 3, 4]],
                                              [[1 / 6, 1 / 5, 1 / 4], [1 / 4, 1 / 3, 1 / 2], [1, 1, 1]]]))
    assert select_holes(holes, req) == {"bore": (1, 0), "seat": (1, 1), "pin": (3, 0)}
    w = assign_weights(holes, req)
    assert w.names == {1: "bore", 3: "pin"} and w.wall_names == {1: {0: "bore", 1: "seat"}}
    assert set(w.wall_omega[1]) == {0, 1} and w.wall_omega[1][0] > w.wall_omega[1][1]
    assert w.omega[1] == w.wall_omega[1][0]
    groups, omegas = w.facet_groups(holes)
    assert [g.tolist() for g in groups] == [[0, 1, 2, 3], [4, 5, 6, 7], [0, 1, 2, 3]]
    assert omegas == [w.wall_omega[1][0], w.wall_omega[1][1], w.omega[3]]


def test_diameter_that_matches_nothing():
    with pytest.raises(UserError) as info:
        select_holes(HOLES, req_of(sel("b", (10.0, 12.0, 30.0), diameter=8.0)))
    msg = str(info.value)
    assert "matches no hole" in msg and "Ø8" in msg
    assert "CH1 Ø6.00 axis (0.00,0.00,1.00) at (10.0, 12.0, 28.0)" in msg


def test_unmatched_selector_lists_holes_nearest_first():
    with pytest.raises(UserError) as info:
        select_holes(HOLES, req_of(sel("lost", (100.0, 100.0, 100.0))))
    msg = str(info.value)
    assert msg.startswith("r.toml: [holes.lost] matches no hole")
    listing = msg.split("detected holes:")[1]
    for k in (1, 2, 3, 4):
        assert f"CH{k} Ø" in listing
    assert listing.index("CH4") < listing.index("CH3")  # CH4 (40,30,5) is nearest to (100,100,100)
    assert "\n" not in msg


def test_no_holes_detected():
    with pytest.raises(UserError, match="no holes were detected"):
        select_holes([], req_of(sel("a", (0, 0, 0))))


# ----------------------------------------------------------------------------- weights


def test_assign_weights_without_file():
    w = assign_weights(HOLES, None)
    assert w.method == "equal" and w.consistency_ratio is None
    assert w.omega == {1: 0.25, 2: 0.25, 3: 0.25, 4: 0.25}
    assert w.names == {}
    assert w.rest_ids == ()
    assert assign_weights([], None).omega == {}


def test_assign_weights_from_brief_file(tmp_path):
    req = load_requirements(write(tmp_path, BRIEF_TOML))
    w = assign_weights(HOLES, req)
    assert w.method == "tfn-ahp"
    assert set(w.omega) == {1, 3}
    assert sum(w.omega.values()) == pytest.approx(1.0)
    assert w.omega[1] == pytest.approx(tfn_ahp(req.tfn).weights[0])
    assert w.omega[1] > 0.8
    assert w.names == {1: "bearing", 3: "pin"}
    assert w.rest_ids == (2, 4)
    assert w.consistency_ratio == 0.0


def test_assign_weights_inconsistent_requirements_names_file():
    q = np.array(
        [
            [tfn(1), tfn(9), (1 / 10, 1 / 9, 1 / 8)],
            [(1 / 10, 1 / 9, 1 / 8), tfn(1), tfn(9)],
            [tfn(9), (1 / 10, 1 / 9, 1 / 8), tfn(1)],
        ]
    )
    req = req_of(sel("a", (10, 12, 28)), sel("b", (5, 3, 10)), sel("c", (40, 30, 5)), tfn_matrix=q, source="matrix")
    with pytest.raises(UserError) as info:
        assign_weights(HOLES, req)
    msg = str(info.value)
    assert msg.startswith("r.toml: [judgments]") and "inconsistent" in msg and " vs " in msg
