"""Hole weights ω_i by the triangular-fuzzy-number AHP of paper section 3.2 (eqs. 24–29, table 1).

Pipeline for an (n, n, 3) TFN judgment matrix Q = (q_ij), q_ij = (a, b, c) = importance of hole i
relative to hole j:

1. defuzzify every entry, r'_ij = S(q_ij) = (a + 2b + c) / 4                       (eq. 26)
2. make the crisp matrix reciprocal, r_ij = r'_ij / sqrt(r'_ij · r'_ji)            (eq. 27)
3. λmax = the principal (Perron) eigenvalue of R, CI = (λmax − n) / (n − 1)       (eq. 29)
4. CR = CI / RI(n); the matrix passes when CR < 0.10                              (eq. 28)
5. weights: normalise each column of R to sum 1, add the rows, normalise the sums to 1
   (the paper's method; it equals the principal eigenvector when R is consistent).

Random index RI(n) (:func:`random_index`):

* n ≤ 10: the paper's table 1 (Saaty's values): 0, 0, 0.58, 0.90, 1.12, 1.24, 1.32, 1.41, 1.45, 1.49.
  RI(1) = RI(2) = 0: every 1×1 and 2×2 reciprocal matrix is consistent, so CR is defined as 0.
* 11 ≤ n ≤ 15: Alonso & Lamata's table (J. A. Alonso, M. T. Lamata, "Consistency in the analytic
  hierarchy process: a new approach", Int. J. Uncertainty, Fuzziness and Knowledge-Based Systems
  14(4), 445–459, 2006): 1.5141, 1.5365, 1.5551, 1.5713, 1.5838.
* n > 15: from the same paper's linear fit of the mean λmax of random matrices,
  λ̄max(n) = 2.7699 n − 4.3513, hence RI(n) = (1.7699 n − 4.3513) / (n − 1) (1.5855 at n = 15,
  against 1.5838 in the table; it tends to 1.77).

Reproducing the paper (section 5, trestle Q1 and gearbox Q2; see tests/test_weights.py):

* W1 = (0.0591, 0.1523, 0.0591, 0.1523, 0.5181, 0.0591) and W2 = (0.0631, 0.3123, 0.3123, 0.3123)
  reproduce to 4 decimals.
* R1 and R2 reproduce to 4 decimals except the entries above 1 against M5 and M7 judgments: eq. 27
  gives 6.9638 (paper 6.9649) and 4.9487 (paper 4.9483). The paper's two values are what eq. 27 gives
  when S(q) is first rounded to 4 decimals (sqrt(7 / 0.1443) = 6.9649, sqrt(5 / 0.2042) = 4.9483).
  That rounding also makes its printed matrix not quite reciprocal (6.9649 × 0.1436 ≠ 1). This module
  does not round. The paper's W1 must come from the unrounded matrix: the printed R1 would give
  ω5 = 0.5182, not the printed 0.5181.
* CR1: the exact λmax = 6.08928 with the paper's own RI(6) = 1.24 gives CR1 = 0.0144 (the
  column-normalisation estimate λ = mean((R w)_i / w_i) = 6.08881 would give 0.0143). The printed
  0.0142 comes out only with RI(6) ≈ 1.25, as in other published RI tables: for instance 6.08881 with
  Alonso–Lamata's 1.2479 gives 0.01423, and 6.08928 with 1.26 gives 0.01417. This module keeps the
  paper's table and the exact eigenvalue (eq. 29 calls λmax "the maximum eigenvalue").
* CR2: eq. 27 always returns an exactly reciprocal matrix. With one row of x's and every other entry
  1, that matrix is exactly consistent whatever x is, so λmax = 4 and CR2 = 0. The paper prints 0.0014.
  No λmax estimate applied to R2 gives that. The unadjusted R'2 gives 0.0058. The printed,
  4-decimal R2 (4.9483 × 0.2021 = 1.00005) gives 1.4e-5, i.e. 0.0014 *percent*: probably the
  source of the printed number, but that is a guess.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from holeopt.errors import UserError

#: the paper's linguistic scale: M1 … M9 as (a, b, c)
TFN_SCALE: dict[int, tuple[float, float, float]] = {
    1: (1.0, 1.0, 1.0),  # equal importance
    2: (1.0, 2.0, 3.0),  # between M1 and M3
    3: (2.0, 3.0, 4.0),  # moderate importance
    4: (3.0, 4.0, 5.0),  # between M3 and M5
    5: (4.0, 5.0, 6.0),  # essential importance
    6: (5.0, 6.0, 7.0),  # between M5 and M7
    7: (6.0, 7.0, 8.0),  # high importance
    8: (7.0, 8.0, 9.0),  # between M7 and M9
    9: (8.0, 9.0, 10.0),  # extreme importance
}

#: scale names (the paper's, plus Saaty's usual synonyms) → M number
SCALE_NAMES: dict[str, int] = {
    "equal": 1,
    "moderate": 3,
    "essential": 5,
    "strong": 5,
    "high": 7,
    "very strong": 7,
    "very-strong": 7,
    "extreme": 9,
    "absolute": 9,
}

#: the paper's table 1 (Saaty), index n
_RI_TABLE_1 = (0.0, 0.0, 0.58, 0.90, 1.12, 1.24, 1.32, 1.41, 1.45, 1.49)
#: Alonso & Lamata (2006), n = 11 … 15
_RI_ALONSO_LAMATA = {11: 1.5141, 12: 1.5365, 13: 1.5551, 14: 1.5713, 15: 1.5838}

#: CR at or above this fails the AHP consistency test (paper: "When CR < 0.10 ... passes")
CR_LIMIT = 0.10
#: a, b, c of a judgment lie on the scale: M1 … M9 and their reciprocals (eq. 25)
TFN_RANGE = (0.1, 10.0)
#: q_ji must be q_ij's reciprocal (eq. 25) within this relative error (a written 0.17 for 1/6 passes)
RECIPROCAL_TOLERANCE = 0.05


@dataclass(frozen=True, eq=False)
class AHPResult:
    """Outcome of :func:`tfn_ahp`.

    Attributes:
        weights: (n,) float64, positive, summing to 1.
        consistency_ratio: CR = CI / RI (0 for n ≤ 2).
        consistency_index: CI = (λmax − n) / (n − 1) (0 for n = 1).
        lambda_max: principal eigenvalue of `reciprocal_matrix`.
        reciprocal_matrix: (n, n) float64, the crisp reciprocal matrix R of eq. 27.
    """

    weights: np.ndarray
    consistency_ratio: float
    consistency_index: float
    lambda_max: float
    reciprocal_matrix: np.ndarray


def tfn(m: int) -> tuple[float, float, float]:
    """The paper's scale value M_m, m in 1..9."""
    if m not in TFN_SCALE:
        raise UserError(f"scale value M{m} does not exist; use M1 … M9")
    return TFN_SCALE[m]


def tfn_reciprocal(q: Sequence[float]) -> tuple[float, float, float]:
    """Eq. 25: (a, b, c)⁻¹ = (1/c, 1/b, 1/a)."""
    a, b, c = (float(x) for x in q)
    return (1.0 / c, 1.0 / b, 1.0 / a)


def defuzzify(q: np.ndarray) -> np.ndarray:
    """Eq. 26, S(M) = (a + 2b + c) / 4, over the last axis: (..., 3) → (...)."""
    q = np.asarray(q, dtype=np.float64)
    return (q[..., 0] + 2.0 * q[..., 1] + q[..., 2]) / 4.0


def reciprocal_adjust(r_prime: np.ndarray) -> np.ndarray:
    """Eq. 27, r_ij = r'_ij / sqrt(r'_ij r'_ji): (n, n) positive → (n, n) with r_ij r_ji = 1."""
    r_prime = np.asarray(r_prime, dtype=np.float64)
    return r_prime / np.sqrt(r_prime * r_prime.T)


def random_index(n: int) -> float:
    """RI(n): table 1 for n ≤ 10, Alonso–Lamata beyond (see the module docstring)."""
    if n < 1:
        raise ValueError("n must be ≥ 1")
    if n <= 10:
        return _RI_TABLE_1[n - 1]
    if n in _RI_ALONSO_LAMATA:
        return _RI_ALONSO_LAMATA[n]
    return (1.7699 * n - 4.3513) / (n - 1)


def column_weights(r: np.ndarray) -> np.ndarray:
    """The paper's weights: columns normalised to sum 1, rows added, result normalised. (n, n) → (n,)."""
    r = np.asarray(r, dtype=np.float64)
    sums = (r / r.sum(axis=0, keepdims=True)).sum(axis=1)
    return sums / sums.sum()


def principal_eigenvalue(r: np.ndarray) -> float:
    """λmax of a positive matrix: its Perron root, the eigenvalue of largest real part (real for R > 0)."""
    r = np.asarray(r, dtype=np.float64)
    if r.shape[0] == 1:
        return float(r[0, 0])
    return float(np.max(np.linalg.eigvals(r).real))


def consistency(r: np.ndarray) -> tuple[float, float, float]:
    """(λmax, CI, CR) of a crisp positive reciprocal (n, n) matrix, eqs. 28–29 with :func:`random_index`."""
    r = np.asarray(r, dtype=np.float64)
    n = r.shape[0]
    lam = principal_eigenvalue(r)
    if n == 1:
        return lam, 0.0, 0.0
    ci = (lam - n) / (n - 1)
    ri = random_index(n)
    cr = 0.0 if ri == 0.0 else ci / ri
    # λmax ≥ n for a positive reciprocal matrix, = n when consistent: clip round-off (~1e-15) to 0
    if ci < 1e-12:
        ci, cr = 0.0, 0.0
    return lam, ci, cr


def validate_tfn_matrix(matrix, labels: Sequence[str] | None = None) -> np.ndarray:
    """Check and convert a TFN judgment matrix; returns (n, n, 3) float64.

    Raises UserError (without a file name; callers prefix it) for: not an n×n grid of [a, b, c]
    triples, non-numbers, non-finite or non-positive values, a > b or b > c, a diagonal entry other
    than (1, 1, 1), values off the scale (TFN_RANGE), q_ji not the reciprocal of q_ij (eq. 25, within
    RECIPROCAL_TOLERANCE).
    """
    try:
        q = np.asarray(matrix, dtype=np.float64)
    except (TypeError, ValueError):
        raise UserError(
            "judgment matrix is not an n×n grid of [a, b, c] number triples; write each entry as [a, b, c]"
        ) from None
    if q.ndim != 3 or q.shape[0] != q.shape[1] or q.shape[2] != 3 or q.shape[0] == 0:
        raise UserError(
            f"judgment matrix has shape {tuple(q.shape)}, expected (n, n, 3): n rows of n [a, b, c] triples"
        )
    n = q.shape[0]
    if labels is not None and len(labels) != n:
        raise UserError(f"judgment matrix is {n}×{n} but {len(labels)} labels were given; give one label per row")

    def name(i: int) -> str:
        return labels[i] if labels is not None else str(i + 1)

    bad = ~np.isfinite(q).all(axis=2) | (q <= 0).any(axis=2)
    if bad.any():
        i, j = map(int, np.argwhere(bad)[0])
        raise UserError(
            f"judgment ({name(i)}, {name(j)}) = {q[i, j].tolist()} is not positive and finite; "
            "use TFNs with 0 < a ≤ b ≤ c"
        )
    unordered = (q[..., 0] > q[..., 1]) | (q[..., 1] > q[..., 2])
    if unordered.any():
        i, j = map(int, np.argwhere(unordered)[0])
        raise UserError(
            f"judgment ({name(i)}, {name(j)}) = {q[i, j].tolist()} is not ordered a ≤ b ≤ c; "
            "write a TFN as [lower, middle, upper]"
        )
    diag = q[np.arange(n), np.arange(n)]
    off = np.abs(diag - 1.0).max(axis=1) > 1e-9
    if off.any():
        i = int(np.argmax(off))
        raise UserError(
            f"diagonal judgment ({name(i)}, {name(i)}) = {diag[i].tolist()}; a hole compared with itself must be [1, 1, 1]"
        )
    lo, hi = TFN_RANGE
    outside = ((q < lo * (1 - 1e-6)) | (q > hi * (1 + 1e-6))).any(axis=2)
    if outside.any():
        i, j = map(int, np.argwhere(outside)[0])
        raise UserError(
            f"judgment ({name(i)}, {name(j)}) = {q[i, j].tolist()} is outside the TFN scale: a, b and c must be between "
            f"{lo:g} and {hi:g} (M1 … M9 = [1, 1, 1] … [8, 9, 10] and their reciprocals)"
        )
    # eq. 25: q_ji = q_ij⁻¹ = (1/c, 1/b, 1/a), up to the rounding of a written reciprocal (0.1667 for 1/6)
    expected = 1.0 / q[..., ::-1].transpose(1, 0, 2)
    broken = (np.abs(q / expected - 1.0) > RECIPROCAL_TOLERANCE).any(axis=2)
    if broken.any():
        i, j = map(int, np.argwhere(broken)[0])
        if i > j:
            i, j = j, i
        want = [round(float(v), 4) for v in 1.0 / q[i, j][::-1]]
        raise UserError(
            f"judgments ({name(i)}, {name(j)}) = {q[i, j].tolist()} and ({name(j)}, {name(i)}) = {q[j, i].tolist()} break "
            f"the reciprocal rule: ({name(j)}, {name(i)}) must be (1/c, 1/b, 1/a) = {want}, within "
            f"{RECIPROCAL_TOLERANCE:.0%}"
        )
    return q


def worst_judgments(r: np.ndarray, weights: np.ndarray, count: int = 3) -> list[tuple[int, int, float, float]]:
    """The judgments that disagree most with the weights: [(i, j, r_ij, w_i / w_j)], i < j.

    Ranked by |log(r_ij w_j / w_i)|, the factor by which the judgment misses the ratio the weights
    (that is, all the judgments together) imply.
    """
    r = np.asarray(r, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    ratio = w[:, None] / w[None, :]
    dev = np.abs(np.log(r / ratio))
    iu, ju = np.triu_indices(r.shape[0], k=1)
    order = np.argsort(-dev[iu, ju], kind="stable")[:count]
    return [(int(iu[k]), int(ju[k]), float(r[iu[k], ju[k]]), float(ratio[iu[k], ju[k]])) for k in order]


def tfn_ahp(matrix, labels: Sequence[str] | None = None, *, max_cr: float = CR_LIMIT) -> AHPResult:
    """Weights of n holes from an (n, n, 3) TFN judgment matrix (paper section 3.2).

    Args:
        matrix: array-like (n, n, 3); entry [i][j] = (a, b, c), the importance of hole i over hole j.
            The lower triangle must be the reciprocal (eq. 25) of the upper one (see
            validate_tfn_matrix); eq. 27 then makes the defuzzified matrix exactly reciprocal.
        labels: n names, used in error messages.
        max_cr: the consistency limit; CR ≥ max_cr is a UserError. The paper uses 0.10.

    Returns:
        AHPResult.

    Raises:
        UserError: bad matrix, or CR ≥ max_cr. In that case the message names the judgments that
            disagree most with the rest.
    """
    q = validate_tfn_matrix(matrix, labels)
    n = q.shape[0]
    r = reciprocal_adjust(defuzzify(q))
    w = column_weights(r)
    lam, ci, cr = consistency(r)
    if cr >= max_cr:

        def name(i: int) -> str:
            return labels[i] if labels is not None else f"#{i + 1}"

        worst = worst_judgments(r, w, count=min(3, n * (n - 1) // 2))
        parts = [
            f"{name(i)} vs {name(j)} (judged {rij:.3g}, the weights from all judgments give {imp:.3g})"
            for i, j, rij, imp in worst
        ]
        raise UserError(
            f"judgment matrix is inconsistent (CR = {cr:.3f} ≥ {max_cr:.2f}); the judgments that disagree most: "
            + "; ".join(parts)
            + "; revise them so the ratios chain (if A is 3× B and B is 2× C, A is about 6× C)"
        )
    return AHPResult(
        weights=w,
        consistency_ratio=float(cr),
        consistency_index=float(ci),
        lambda_max=float(lam),
        reciprocal_matrix=r,
    )


def weights_report(path: str | os.PathLike) -> dict:
    """The `stl2gcode weights MATRIX.json` command: TFN AHP on a JSON file.

    The file is either an n×n list of [a, b, c] triples, or an object
    {"matrix": [...], "labels": ["bearing", ...]} (labels optional, used in messages and echoed).

    Returns:
        {"weights": [n floats], "consistency_ratio": float, "reciprocal_matrix": [[n floats] × n]}
        plus "labels" when the file gives them.

    Raises:
        UserError: missing or unreadable file, bad JSON, bad shape or values, CR ≥ 0.10. The message
            starts with the path.
    """
    path = os.fspath(path)
    from holeopt.fileio import read_input_text

    text = read_input_text(path, "a JSON judgment matrix", strict=True)
    try:
        data = json.loads(text)
    except RecursionError:
        raise UserError(f"{path}: lists nested too deeply to be a judgment matrix; write [[[a,b,c], ...], ...]") from None
    except json.JSONDecodeError as exc:
        raise UserError(
            f"{path}: not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg}); "
            "write the matrix as [[[a,b,c], ...], ...]"
        ) from None
    labels = None
    if isinstance(data, dict):
        unknown = sorted(set(data) - {"matrix", "labels"})
        if unknown:
            raise UserError(f"{path}: unknown key(s) {', '.join(unknown)}; allowed keys are \"matrix\" and \"labels\"")
        if "matrix" not in data:
            raise UserError(f"{path}: no \"matrix\" key; add \"matrix\": [[[a,b,c], ...], ...]")
        labels = data.get("labels")
        if labels is not None and (not isinstance(labels, list) or not all(isinstance(s, str) for s in labels)):
            raise UserError(f"{path}: \"labels\" must be a list of strings, one per row")
        data = data["matrix"]
    if not _is_grid_of_triples(data):
        raise UserError(
            f"{path}: expected an n×n list of [a, b, c] number triples (n rows of n triples); "
            "check the brackets and that every row has n entries"
        )
    try:
        result = tfn_ahp(data, labels=labels)
    except UserError as exc:
        raise UserError(f"{path}: {exc}") from None
    report = {
        "weights": [float(x) for x in result.weights],
        "consistency_ratio": float(result.consistency_ratio),
        "reciprocal_matrix": [[float(x) for x in row] for row in result.reciprocal_matrix],
    }
    if labels is not None:
        report["labels"] = list(labels)
    return report


def _is_grid_of_triples(data) -> bool:
    """True for a non-empty n×n list of length-3 lists of real numbers (bools excluded)."""
    if not isinstance(data, list) or not data:
        return False
    n = len(data)
    for row in data:
        if not isinstance(row, list) or len(row) != n:
            return False
        for entry in row:
            if not isinstance(entry, list) or len(entry) != 3:
                return False
            if not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in entry):
                return False
    return True
