"""TFN AHP (holeopt.weights) against the paper's section 5 vectors, plus validation and properties."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from holeopt.errors import UserError
from holeopt.weights import (
    TFN_SCALE,
    column_weights,
    consistency,
    defuzzify,
    random_index,
    reciprocal_adjust,
    tfn,
    tfn_ahp,
    tfn_reciprocal,
    weights_report,
)

E = tfn(1)
M3, M5, M7 = tfn(3), tfn(5), tfn(7)
M3i, M5i, M7i = tfn_reciprocal(M3), tfn_reciprocal(M5), tfn_reciprocal(M7)

# the paper's Q1 (trestle, 6 holes) and Q2 (gearbox, 4 holes)
Q1 = [
    [E, M3i, E, M3i, M7i, E],
    [M3, E, M3, E, M5i, M3],
    [E, M3i, E, M3i, M7i, E],
    [M3, E, M3, E, M5i, M3],
    [M7, M5, M7, M5, E, M7],
    [E, M3i, E, M3i, M7i, E],
]
Q2 = [
    [E, M5i, M5i, M5i],
    [M5, E, E, E],
    [M5, E, E, E],
    [M5, E, E, E],
]

W1 = [0.0591, 0.1523, 0.0591, 0.1523, 0.5181, 0.0591]
W2 = [0.0631, 0.3123, 0.3123, 0.3123]


def _r1(a=0.3436, b=0.1436, c=2.9104, d=0.2021, e=6.9649, f=4.9483):
    return np.array(
        [
            [1, a, 1, a, b, 1],
            [c, 1, c, 1, d, c],
            [1, a, 1, a, b, 1],
            [c, 1, c, 1, d, c],
            [e, f, e, f, 1, e],
            [1, a, 1, a, b, 1],
        ],
        dtype=float,
    )


def _r2(x=0.2021, y=4.9483):
    return np.array([[1, x, x, x], [y, 1, 1, 1], [y, 1, 1, 1], [y, 1, 1, 1]], dtype=float)


R1_PRINTED = _r1()
R2_PRINTED = _r2()


def test_scale_is_the_papers():
    assert TFN_SCALE[1] == (1, 1, 1)
    assert TFN_SCALE[2] == (1, 2, 3)
    for m in range(3, 10):
        assert TFN_SCALE[m] == (m - 1, m, m + 1)
    assert tfn_reciprocal((2, 3, 4)) == pytest.approx((1 / 4, 1 / 3, 1 / 2))  # paper's example, eq. 25
    assert defuzzify(np.array([2.0, 3.0, 4.0])) == pytest.approx(3.0)
    assert defuzzify(np.array(M7i)) == pytest.approx((1 / 8 + 2 / 7 + 1 / 6) / 4)


def test_trestle_weights_W1():
    result = tfn_ahp(Q1)
    np.testing.assert_array_equal(np.round(result.weights, 4), W1)
    assert result.weights.sum() == pytest.approx(1.0)


def test_gearbox_weights_W2():
    result = tfn_ahp(Q2)
    np.testing.assert_array_equal(np.round(result.weights, 4), W2)


def test_reciprocal_matrices_R1_R2():
    r1 = tfn_ahp(Q1).reciprocal_matrix
    r2 = tfn_ahp(Q2).reciprocal_matrix
    np.testing.assert_allclose(r1 * r1.T, 1.0, rtol=1e-14)
    np.testing.assert_allclose(r2 * r2.T, 1.0, rtol=1e-14)
    # all entries ≤ 1 and the M3 entries above 1 (2.9104) are as printed
    low1 = R1_PRINTED <= 2.92
    np.testing.assert_array_equal(np.round(r1, 4)[low1], R1_PRINTED[low1])
    low2 = R2_PRINTED <= 1.0
    np.testing.assert_array_equal(np.round(r2, 4)[low2], R2_PRINTED[low2])
    # the M7 and M5 entries above 1: eq. 27 gives 6.9638 and 4.9487, the paper prints 6.9649 and 4.9483
    np.testing.assert_array_equal(np.round(r1, 4)[~low1], np.where(R1_PRINTED[~low1] > 6, 6.9638, 4.9487))
    np.testing.assert_array_equal(np.round(r2, 4)[~low2], 4.9487)
    # ... which is what eq. 27 gives after rounding S(q) to 4 decimals first (documented in weights.py)
    s_rounded = np.round(defuzzify(np.array([M7i, M5i])), 4)
    np.testing.assert_array_equal(s_rounded, [0.1443, 0.2042])
    assert round(np.sqrt(7 / 0.1443), 4) == 6.9649
    assert round(np.sqrt(5 / 0.2042), 4) == 4.9483
    # the difference is below 1.2e-3. The printed R1 would give ω5 = 0.5182, the unrounded R gives
    # the printed 0.5181, so the paper's W1 came from the unrounded matrix
    np.testing.assert_allclose(r1, R1_PRINTED, atol=1.2e-3)
    np.testing.assert_allclose(column_weights(R1_PRINTED), W1, atol=1.1e-4)
    assert round(column_weights(R1_PRINTED)[4], 4) == 0.5182
    np.testing.assert_array_equal(np.round(column_weights(R2_PRINTED), 4), W2)


def test_consistency_ratio_CR1():
    result = tfn_ahp(Q1)
    assert result.lambda_max == pytest.approx(6.08928, abs=1e-5)
    assert result.consistency_index == pytest.approx((result.lambda_max - 6) / 5)
    assert result.consistency_ratio == pytest.approx(0.01440, abs=1e-5)
    assert round(result.consistency_ratio, 3) == 0.014  # paper: 0.0142
    # the paper's 0.0142 needs RI(6) ≈ 1.25 (documented): e.g. the column-normalisation λ estimate
    # with Alonso–Lamata's RI(6) = 1.2479
    r, w = result.reciprocal_matrix, result.weights
    lam_estimate = np.mean(r @ w / w)
    assert round((lam_estimate - 6) / 5 / 1.2479, 4) == 0.0142


def test_consistency_ratio_CR2():
    result = tfn_ahp(Q2)
    # R2 is exactly consistent, so CR2 = 0 (paper prints 0.0014, see weights.py)
    assert result.lambda_max == pytest.approx(4.0, abs=1e-12)
    assert result.consistency_ratio == 0.0
    assert result.consistency_ratio < 0.0014
    # the printed, rounded R2 gives 1.4e-5 = 0.0014 %
    _, _, cr_printed = consistency(R2_PRINTED)
    assert round(cr_printed * 100, 4) == 0.0014


def test_random_index_table():
    assert [random_index(n) for n in range(1, 11)] == [0.0, 0.0, 0.58, 0.90, 1.12, 1.24, 1.32, 1.41, 1.45, 1.49]
    assert [random_index(n) for n in range(11, 16)] == [1.5141, 1.5365, 1.5551, 1.5713, 1.5838]
    assert random_index(16) == pytest.approx((1.7699 * 16 - 4.3513) / 15)
    values = [random_index(n) for n in range(1, 40)]
    assert all(b >= a for a, b in zip(values, values[1:]))
    assert values[-1] < 1.77


def test_small_matrices_have_zero_cr():
    one = tfn_ahp([[E]])
    assert one.weights.tolist() == [1.0]
    assert one.consistency_ratio == 0.0
    two = tfn_ahp([[E, M5], [M5i, E]])
    assert two.consistency_ratio == 0.0
    assert two.weights[0] == pytest.approx(4.9487 / 5.9487, abs=1e-4)


def _consistent_tfn(weights):
    w = np.asarray(weights, dtype=float)
    ratio = w[:, None] / w[None, :]
    return np.repeat(ratio[..., None], 3, axis=2)


def test_inconsistent_matrix_names_worst_pair():
    q = _consistent_tfn([8.0, 4.0, 2.0, 1.0])
    q[0, 3] = (1 / 8, 1 / 8, 1 / 8)  # should be 8: badly wrong
    q[3, 0] = (8, 8, 8)
    with pytest.raises(UserError) as info:
        tfn_ahp(q, labels=["bearing", "pin", "bolt", "slot"])
    msg = str(info.value)
    assert "inconsistent" in msg and "CR =" in msg
    first = msg.split("disagree most:")[1].split(";")[0]
    assert "bearing vs slot" in first
    assert "\n" not in msg
    # without labels: 1-based indices
    with pytest.raises(UserError, match=r"#1 vs #4"):
        tfn_ahp(q)


def test_cyclic_judgments_fail():
    with pytest.raises(UserError, match="inconsistent"):
        tfn_ahp([[E, M5, M5i], [M5i, E, M5], [M5, M5i, E]])


@pytest.mark.parametrize(
    "matrix, fragment",
    [
        ([[1, 1, 1]], "shape"),
        ([[E, M3], [M3i]], "grid"),
        ([[E, M3, M3], [M3i, E, M3]], "shape"),
        ([[E, (0, 1, 2)], [M3i, E]], "not positive"),
        ([[E, (3, 2, 4)], [M3i, E]], "a ≤ b ≤ c"),
        ([[(1, 2, 3), M3], [M3i, E]], "must be [1, 1, 1]"),
        ([[E, ("x", 1, 1)], [M3i, E]], "grid"),
        ([], "shape"),
    ],
)
def test_bad_matrices(matrix, fragment):
    with pytest.raises(UserError, match=fragment.replace("[", r"\[").replace("]", r"\]")):
        tfn_ahp(matrix)


def test_reciprocal_adjust_eq27():
    rp = np.array([[1.0, 0.5], [3.0, 1.0]])
    r = reciprocal_adjust(rp)
    assert r[0, 1] == pytest.approx(0.5 / np.sqrt(1.5))
    assert r[0, 1] * r[1, 0] == pytest.approx(1.0)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(min_value=1.0, max_value=10.0), min_size=1, max_size=12))  # ratios on the TFN scale
def test_consistent_matrix_recovers_weights(w):
    result = tfn_ahp(_consistent_tfn(w))
    expected = np.asarray(w) / np.sum(w)
    np.testing.assert_allclose(result.weights, expected, rtol=1e-9, atol=1e-12)
    assert result.consistency_ratio == pytest.approx(0.0, abs=1e-9)
    assert result.lambda_max == pytest.approx(len(w), abs=1e-9)


tfns = st.tuples(
    st.floats(min_value=0.1, max_value=6.0), st.floats(min_value=0.0, max_value=2.0), st.floats(min_value=0.0, max_value=2.0)
).map(lambda t: (t[0], t[0] + t[1], t[0] + t[1] + t[2]))


@settings(max_examples=40, deadline=None)
@given(st.integers(min_value=2, max_value=7).flatmap(lambda n: st.lists(tfns, min_size=n * n, max_size=n * n)))
def test_any_reciprocal_tfn_matrix_gives_reciprocal_r_and_weights(entries):
    n = int(round(len(entries) ** 0.5))
    q = np.array(entries, dtype=float).reshape(n, n, 3)
    q[np.arange(n), np.arange(n)] = 1.0
    lower = np.tril_indices(n, -1)
    q[lower] = 1.0 / q.transpose(1, 0, 2)[lower][:, ::-1]  # eq. 25: q_ji = (1/c, 1/b, 1/a)
    result = tfn_ahp(q, max_cr=np.inf)
    np.testing.assert_allclose(result.reciprocal_matrix * result.reciprocal_matrix.T, 1.0, rtol=1e-12)
    assert result.weights.sum() == pytest.approx(1.0)
    assert (result.weights > 0).all()
    assert result.lambda_max >= n - 1e-9


# ----------------------------------------------------------------------------- weights_report


def test_weights_report_paper_q2(tmp_path):
    path = tmp_path / "q2.json"
    path.write_text(json.dumps([[list(x) for x in row] for row in Q2]))
    report = weights_report(path)
    assert set(report) == {"weights", "consistency_ratio", "reciprocal_matrix"}
    assert [round(x, 4) for x in report["weights"]] == W2
    assert report["consistency_ratio"] == 0.0
    assert len(report["reciprocal_matrix"]) == 4 and all(len(r) == 4 for r in report["reciprocal_matrix"])
    json.dumps(report)  # plain JSON types


def test_weights_report_object_form_with_labels(tmp_path):
    path = tmp_path / "m.json"
    path.write_text(json.dumps({"matrix": [[[1, 1, 1], [4, 5, 6]], [[1 / 6, 0.2, 0.25], [1, 1, 1]]], "labels": ["a", "b"]}))
    report = weights_report(path)
    assert report["labels"] == ["a", "b"]
    assert report["weights"][0] > 0.8


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("[[[1,1,1]", "not valid JSON"),
        ("[[1,1,1]]", "n×n list"),
        ('[[[1,1,1],[2,3,4]]]', "n×n list"),
        ('[[[1,1,1],[2,3,4]],[[0.25,0.33,0.5],[1,1,"1"]]]', "n×n list"),
        ('{"matrix": [[[1,1,1]]], "weights": 1}', "unknown key"),
        ('{"labels": ["a"]}', "no \"matrix\""),
        ('[[[1,1,1],[4,5,6],[0.2,0.2,0.2]],[[0.16,0.2,0.25],[1,1,1],[4,5,6]],[[5,5,5],[0.16,0.2,0.25],[1,1,1]]]', "inconsistent"),
    ],
)
def test_weights_report_bad_files(tmp_path, text, fragment):
    path = tmp_path / "bad.json"
    path.write_text(text)
    with pytest.raises(UserError) as info:
        weights_report(path)
    assert str(info.value).startswith(str(path))
    assert fragment in str(info.value)


def test_weights_report_missing_file(tmp_path):
    with pytest.raises(UserError, match="nope.json: no such file"):
        weights_report(tmp_path / "nope.json")
