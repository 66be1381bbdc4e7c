"""Hole accuracy requirements file (TOML): which detected holes matter and how much.

A file names holes by a point on (or near) their axis and gives the judgments of section 3.2 of the
paper between them. Holes the file does not name count with the rest of the part (σ2), as the
paper does for the gearbox bolt holes.

Form 1: a TFN judgment matrix::

    [holes.bearing]            # a hole picked by a point on (or near) its axis, STL coordinates, mm
    near = [10.0, 12.0, 28.0]
    diameter = 6.0             # optional: picks one of several coaxial steps
    [holes.pin]
    near = [5.0, 3.0, 10.0]
    [judgments]                # TFN judgment matrix, rows and columns in this order
    order = ["bearing", "pin"]
    matrix = [ [[1,1,1],[4,5,6]], [[0.1667,0.2,0.25],[1,1,1]] ]

  Entry [i][j] is the importance of hole order[i] over hole order[j]; a plain number x is read as
  the crisp TFN [x, x, x]. `order` must list every [holes.*] name once.

Form 2: pairwise sentences, one per pair of holes::

    [judgments]
    pairs = ["bearing > pin: essential", "pin = bolt", "bearing > bolt: M6"]

  Each sentence is `A > B: STRENGTH` (A matters more than B), `A < B: STRENGTH` (B matters more),
  or `A = B` (equal). STRENGTH is a scale name, `M1` … `M9`, or a digit 1 … 9. The names are the
  paper's (equal M1, moderate M3, essential M5, high M7, extreme M9) with Saaty's synonyms (strong
  M5, very strong M7, absolute M9); the even M's are the in-between values. `A > B: M5` sets
  q_AB = M5 and q_BA = M5⁻¹ (eq. 25). Every pair must be judged exactly once; a missing pair is an
  error that names it. `order` is optional here (default: the order of the [holes.*] tables).

Form 3: ISO 286 tolerance grades, one per hole, and no [judgments] table::

    [holes.bearing]
    near = [10.0, 12.0, 28.0]
    grade = "IT7"              # or 7

  The tighter grade matters more. From IT6 up, each grade step multiplies the ISO 286 tolerance
  by about 10^(1/5) ≈ 1.6 (IT6 = 10i, IT7 = 16i, IT8 = 25i, ... IT11 = 100i). So a hole Δ grades
  tighter than another is judged ρ = 10^(Δ/5) times as important, rounded to the nearest scale step
  and capped at M9: Δ = 1 → M2, 2 → M3, 3 → M4, 4 → M6, ≥ 5 → M9. Equal grades → M1. If the
  named holes span more than 6 grades, every Δ is first scaled by 6 / span. Without that, chains of
  judgments capped at M9 fail the consistency test: a 3-hole matrix from IT5/IT10/IT15 has CR =
  0.48. With it, every 3 … 6-hole combination of IT5 … IT16 passes. Give a grade on every named
  hole or on none.

With no [judgments] table and no grades, the named holes weigh the same.

Selecting a hole (:func:`select_holes`): the selector's point p is compared with each detected
hole's axis segment, the segment through `center` along `axis` of length `depth`. The distance is
s = sqrt(r² + e²), where r is the distance from p to the axis line and e is how far p lies beyond
the segment's ends along the axis (0 inside the depth). A hole is a candidate when
s ≤ max(1 mm, 0.5 × its diameter). A point on the wall or near the axis therefore matches, and so
does a point up to that margin beyond either end. With `diameter`, only holes whose diameter is
within max(5 %, 0.2 mm) of it count. The candidate with the smallest s wins. If another candidate is
within 0.1 mm of it (coaxial steps picked at the step), the selector is ambiguous and the error asks
for `diameter`. Every coaxial wall of a hole (its principal wall and its steps, Hole.walls) is
selected on its own: a file may name a counterbore and its bore apart, each keeping its weight.
"""

from __future__ import annotations

import math
import os
import re
import tomllib
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from holeopt.errors import UserError
from holeopt.holes import Hole
from holeopt.weights import (
    CR_LIMIT,
    SCALE_NAMES,
    tfn,
    tfn_ahp,
    tfn_reciprocal,
    validate_tfn_matrix,
)

#: radial/axial capture margin of a selector: max(MIN_MARGIN_MM, MARGIN_DIAMETER_FRACTION × Ø)
MIN_MARGIN_MM = 1.0
MARGIN_DIAMETER_FRACTION = 0.5
#: a `diameter` selects holes within max(5 %, 0.2 mm) of it
DIAMETER_REL_TOL = 0.05
DIAMETER_ABS_TOL_MM = 0.2
#: two candidates closer than this (in selector distance s) are a tie
TIE_MM = 0.1
#: grade differences are squeezed so the named holes span at most this many grades (see module docstring)
GRADE_MAX_SPAN = 6

_NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_\-]*$")
_PAIR_RE = re.compile(
    r"^\s*(?P<a>[A-Za-z_][A-Za-z0-9_\-]*)\s*(?P<op>>|<|=)\s*(?P<b>[A-Za-z_][A-Za-z0-9_\-]*)\s*(?::\s*(?P<s>.*?))?\s*$"
)
_GRADE_RE = re.compile(r"^\s*IT\s*(\d{1,2})\s*$", re.IGNORECASE)

_TOP_KEYS = {"holes", "judgments"}
_HOLE_KEYS = {"near", "diameter", "grade"}
_JUDGMENT_KEYS = {"order", "matrix", "pairs"}


@dataclass(frozen=True, eq=False)
class HoleSelector:
    """A named hole of a requirements file.

    Attributes:
        name: the [holes.NAME] key.
        near: (3,) float64 point on or near the hole's axis, STL coordinates, mm.
        diameter: mm, or None.
        grade: ISO 286 IT grade number, or None.
    """

    name: str
    near: np.ndarray
    diameter: float | None = None
    grade: int | None = None


@dataclass(frozen=True, eq=False)
class Requirements:
    """A parsed requirements file.

    Attributes:
        selectors: one per [holes.NAME] table, in file order.
        order: hole names in the row/column order of `tfn` (a permutation of the selector names).
        tfn: (n, n, 3) float64 TFN judgment matrix in `order`. When the file has no judgments it is
            all (1, 1, 1) and `source` is "none".
        source: how the judgments were given: "matrix", "pairs", "grade" or "none".
        path: the file, for messages.
    """

    selectors: tuple[HoleSelector, ...]
    order: tuple[str, ...]
    tfn: np.ndarray
    source: str = "matrix"
    path: str = "<requirements>"


@dataclass(frozen=True)
class HoleWeights:
    """Weights of the detected holes for the orientation objective (paper eq. 22).

    Attributes:
        omega: hole id → ω_i, over the holes counted as holes; the values sum to 1 (empty when no
            holes count) unless the file names several walls (steps) of one hole: the hole then
            weighs as its most important named wall.
        names: hole id → the requirements file's name, for the named holes (empty without a file,
            so callers can set Hole.name from it); where a file names several walls of one hole, the
            name of its principal wall (else the first name).
        wall_omega: hole id → {wall index → ω} for the holes whose walls the file names one by one
            (wall 0 is the principal wall, k the k-th step; see Hole.walls); the hole's other walls
            weigh omega[id]. wall_names: hole id → {wall index → name}, likewise.
        rest_ids: ids of detected holes the file does not name, ascending. They count with the rest
            of the part (σ2), not in `omega`.
        method: "tfn-ahp" (file judgments) or "equal" (no file, or a file without judgments).
        consistency_ratio: CR of the judgment matrix, None for "equal".
    """

    omega: dict[int, float]
    names: dict[int, str]
    rest_ids: tuple[int, ...]
    method: str
    consistency_ratio: float | None
    wall_omega: dict[int, dict[int, float]] = field(default_factory=dict)
    wall_names: dict[int, dict[int, str]] = field(default_factory=dict)

    def facet_groups(self, holes: Sequence[Hole]) -> tuple[list[np.ndarray], list[float]]:
        """(facet index arrays, ω of each) of the counted holes, for facet_coefficients: a hole's
        facets at its ω, or, where the file names its walls one by one, each wall at its own ω."""
        groups, omegas = [], []
        for h in holes:
            if h.id in self.rest_ids or h.id not in self.omega:
                continue
            named = self.wall_omega.get(h.id)
            if not named:
                groups.append(h.facets)
                omegas.append(self.omega[h.id])
                continue
            for k, wall in enumerate(h.walls()):
                groups.append(wall.facets)
                omegas.append(named.get(k, self.omega[h.id]))
        return groups, omegas


# ---------------------------------------------------------------------------------------------
# loading


def load_requirements(path: str | os.PathLike) -> Requirements:
    """Read and check a requirements TOML file (module docstring for the forms).

    Also runs the AHP consistency test, so an inconsistent file fails here, before any slicing.

    Raises:
        UserError naming the file and key: missing/unreadable file, bad TOML, unknown keys, bad
        values, `order` not matching the [holes.*] names, a non-square matrix, a bad or missing
        pairwise sentence, CR ≥ 0.10.
    """
    path = os.fspath(path)
    try:
        with open(path, "rb") as handle:
            data = tomllib.load(handle)
    except FileNotFoundError:
        raise UserError(f"{path}: requirements file not found; check the path") from None
    except IsADirectoryError:
        raise UserError(f"{path}: is a folder; give the path of a requirements .toml file") from None
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{path}: not valid TOML ({exc}); fix the syntax") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"{path}: cannot read the file ({exc}); give a UTF-8 TOML file") from None
    except RecursionError:
        raise UserError(f"{path}: arrays or tables nested too deeply to be a requirements file; fix the file") from None

    _no_unknown(path, "", data, _TOP_KEYS)
    selectors = _parse_holes(path, data.get("holes"))
    names = [s.name for s in selectors]
    judgments = data.get("judgments")
    graded = [s for s in selectors if s.grade is not None]

    if judgments is not None:
        if not isinstance(judgments, dict):
            raise UserError(f"{path}: judgments must be a table ([judgments]); see the matrix or pairs form")
        _no_unknown(path, "judgments", judgments, _JUDGMENT_KEYS)
        if graded:
            raise UserError(
                f"{path}: [holes.{graded[0].name}] grade and [judgments] both given; use one of the two"
            )
        has_matrix, has_pairs = "matrix" in judgments, "pairs" in judgments
        if has_matrix and has_pairs:
            raise UserError(f"{path}: [judgments] has both matrix and pairs; keep one")
        if not has_matrix and not has_pairs:
            raise UserError(f"{path}: [judgments] has neither matrix nor pairs; add one (or remove [judgments])")
        order = _parse_order(path, judgments.get("order"), names, required=has_matrix)
        if has_matrix:
            q = _parse_matrix(path, judgments["matrix"], order)
            source = "matrix"
        else:
            q = _parse_pairs(path, judgments["pairs"], order)
            source = "pairs"
    elif graded:
        if len(graded) != len(selectors):
            missing = next(s.name for s in selectors if s.grade is None)
            raise UserError(f"{path}: [holes.{missing}] has no grade but other holes do; give every hole a grade or none")
        order = tuple(names)
        q = grade_judgments([s.grade for s in selectors])
        source = "grade"
    else:
        order = tuple(names)
        q = np.ones((len(names), len(names), 3))
        source = "none"

    if source != "none":
        try:
            tfn_ahp(q, labels=list(order))
        except UserError as exc:
            raise UserError(f"{path}: [judgments] {exc}") from None
    return Requirements(selectors=tuple(selectors), order=tuple(order), tfn=q, source=source, path=path)


def _no_unknown(path: str, where: str, table: dict, allowed: set[str]) -> None:
    unknown = [k for k in table if k not in allowed]
    if unknown:
        at = f"[{where}] " if where else ""
        raise UserError(
            f"{path}: {at}unknown key {unknown[0]!r}; allowed: {', '.join(sorted(allowed))}"
        )


def _number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _parse_holes(path: str, holes) -> list[HoleSelector]:
    if holes is None:
        raise UserError(f"{path}: no [holes.NAME] tables; name at least one hole with near = [x, y, z]")
    if not isinstance(holes, dict) or not holes:
        raise UserError(f"{path}: holes must hold [holes.NAME] tables; name at least one hole with near = [x, y, z]")
    selectors = []
    for name, spec in holes.items():
        key = f"holes.{name}"
        if not _NAME_RE.match(name):
            raise UserError(
                f"{path}: [{key}] bad hole name; use letters, digits, _ and -, starting with a letter"
            )
        if not isinstance(spec, dict):
            raise UserError(f"{path}: {key} must be a table ([{key}]) with near = [x, y, z]")
        _no_unknown(path, key, spec, _HOLE_KEYS)
        near = spec.get("near")
        if near is None:
            raise UserError(f"{path}: [{key}] near is missing; add near = [x, y, z], a point on the hole's axis (mm)")
        if not isinstance(near, list) or len(near) != 3 or not all(_number(v) for v in near):
            raise UserError(f"{path}: [{key}] near = {near!r}; expected three numbers [x, y, z] in mm")
        diameter = spec.get("diameter")
        if diameter is not None and (not _number(diameter) or diameter <= 0):
            raise UserError(f"{path}: [{key}] diameter = {diameter!r}; expected a positive number in mm")
        grade = spec.get("grade")
        if grade is not None:
            grade = _parse_grade(path, key, grade)
        selectors.append(
            HoleSelector(
                name=name,
                near=np.asarray(near, dtype=np.float64),
                diameter=None if diameter is None else float(diameter),
                grade=grade,
            )
        )
    return selectors


def _parse_grade(path: str, key: str, grade) -> int:
    if isinstance(grade, int) and not isinstance(grade, bool):
        value = grade
    elif isinstance(grade, str) and _GRADE_RE.match(grade):
        value = int(_GRADE_RE.match(grade).group(1))
    else:
        raise UserError(f"{path}: [{key}] grade = {grade!r}; expected an ISO 286 grade such as \"IT7\" or 7")
    if not 1 <= value <= 18:
        raise UserError(f"{path}: [{key}] grade = {grade!r}; ISO 286 grades run IT1 … IT18")
    return value


def _parse_order(path: str, order, names: list[str], required: bool) -> tuple[str, ...]:
    if order is None:
        if required:
            raise UserError(
                f"{path}: [judgments] order is missing; add order = [{', '.join(repr(n) for n in names)}] "
                "(the matrix's row and column order)"
            )
        return tuple(names)
    if not isinstance(order, list) or not all(isinstance(n, str) for n in order):
        raise UserError(f"{path}: [judgments] order must be a list of hole names")
    dupes = sorted({n for n in order if order.count(n) > 1})
    if dupes:
        raise UserError(f"{path}: [judgments] order lists {dupes[0]!r} twice; list every hole once")
    unknown = [n for n in order if n not in names]
    if unknown:
        raise UserError(
            f"{path}: [judgments] order names {unknown[0]!r}, which has no [holes.{unknown[0]}] table; "
            f"holes are {', '.join(names)}"
        )
    missing = [n for n in names if n not in order]
    if missing:
        raise UserError(f"{path}: [judgments] order leaves out {missing[0]!r}; list every [holes.*] name once")
    return tuple(order)


def _parse_matrix(path: str, matrix, order: tuple[str, ...]) -> np.ndarray:
    n = len(order)
    where = f"{path}: [judgments] matrix"
    if not isinstance(matrix, list) or len(matrix) != n or not all(isinstance(row, list) for row in matrix):
        rows = len(matrix) if isinstance(matrix, list) else "no"
        raise UserError(f"{where} has {rows} row(s) but order has {n} holes; give a {n}×{n} matrix of [a, b, c]")
    q = np.empty((n, n, 3))
    for i, row in enumerate(matrix):
        if len(row) != n:
            raise UserError(f"{where} row {i + 1} ({order[i]}) has {len(row)} entries, not {n}; the matrix must be square")
        for j, entry in enumerate(row):
            if _number(entry):
                q[i, j] = (entry, entry, entry)
            elif isinstance(entry, list) and len(entry) == 3 and all(_number(v) for v in entry):
                q[i, j] = entry
            else:
                raise UserError(
                    f"{where} entry ({order[i]}, {order[j]}) = {entry!r}; expected [a, b, c] (or one number)"
                )
    try:
        return validate_tfn_matrix(q, labels=list(order))
    except UserError as exc:
        raise UserError(f"{where}: {exc}") from None


def parse_strength(text: str) -> int:
    """A pairwise-sentence strength → M number 1..9: a scale name, "M5", or "5"."""
    s = " ".join(text.strip().lower().split())
    if s in SCALE_NAMES:
        return SCALE_NAMES[s]
    m = re.fullmatch(r"m?([1-9])", s)
    if m:
        return int(m.group(1))
    raise ValueError(text)


def _parse_pairs(path: str, pairs, order: tuple[str, ...]) -> np.ndarray:
    where = f"{path}: [judgments] pairs"
    if not isinstance(pairs, list) or not all(isinstance(p, str) for p in pairs):
        raise UserError(f'{where} must be a list of sentences such as "bearing > pin: essential"')
    n = len(order)
    index = {name: k for k, name in enumerate(order)}
    q = np.zeros((n, n, 3))
    q[np.arange(n), np.arange(n)] = 1.0
    seen: dict[frozenset, str] = {}
    for sentence in pairs:
        m = _PAIR_RE.match(sentence)
        if not m:
            raise UserError(
                f'{where}: {sentence!r} is not a judgment; write "A > B: essential", "A < B: M3" or "A = B"'
            )
        a, op, b, strength = m.group("a"), m.group("op"), m.group("b"), m.group("s")
        for name in (a, b):
            if name not in index:
                raise UserError(f"{where}: {sentence!r} names {name!r}, which is not a hole; holes are {', '.join(order)}")
        if a == b:
            raise UserError(f"{where}: {sentence!r} compares a hole with itself; compare two different holes")
        key = frozenset((a, b))
        if key in seen:
            raise UserError(f"{where}: {sentence!r} judges {a} and {b} again (first: {seen[key]!r}); keep one")
        seen[key] = sentence
        if strength is None or strength == "":
            if op != "=":
                raise UserError(f'{where}: {sentence!r} has no strength; add one, e.g. "{a} {op} {b}: moderate"')
            k = 1
        else:
            try:
                k = parse_strength(strength)
            except ValueError:
                raise UserError(
                    f"{where}: {sentence!r}: unknown strength {strength!r}; use equal, moderate, essential, high, "
                    "extreme, M1 … M9 or 1 … 9"
                ) from None
            if op == "=" and k != 1:
                raise UserError(f'{where}: {sentence!r} says equal but gives M{k}; write "{a} > {b}: M{k}" or "{a} = {b}"')
        if op == "<":
            a, b = b, a
        i, j = index[a], index[b]
        q[i, j] = tfn(k)
        q[j, i] = tfn_reciprocal(tfn(k))
    missing = [(order[i], order[j]) for i in range(n) for j in range(i + 1, n) if frozenset((order[i], order[j])) not in seen]
    if missing:
        a, b = missing[0]
        more = f" (and {len(missing) - 1} more pairs)" if len(missing) > 1 else ""
        raise UserError(f'{where}: no judgment between {a} and {b}{more}; add e.g. "{a} = {b}" or "{a} > {b}: moderate"')
    return q


def grade_judgments(grades: Sequence[int]) -> np.ndarray:
    """TFN matrix (n, n, 3) from ISO 286 IT grades (module docstring: ρ = 10^(Δ/5) onto M1..M9)."""
    g = np.asarray(grades, dtype=np.int64)
    n = len(g)
    span = int(g.max() - g.min()) if n else 0
    squeeze = min(1.0, GRADE_MAX_SPAN / span) if span else 1.0
    q = np.empty((n, n, 3))
    for i in range(n):
        for j in range(n):
            delta = int(g[j] - g[i])  # > 0: hole i is tighter, so more important
            k = min(9, max(1, int(math.floor(10.0 ** (abs(delta) * squeeze / 5.0) + 0.5))))
            q[i, j] = tfn(k) if delta >= 0 else tfn_reciprocal(tfn(k))
    return q


# ---------------------------------------------------------------------------------------------
# selecting and weighing


def _axis_segment_distance(point: np.ndarray, holes: Sequence[Hole]) -> np.ndarray:
    """(H,) distance s from `point` (3,) to each hole's axis segment (module docstring)."""
    if not holes:
        return np.zeros(0)
    axes = np.array([np.asarray(h.axis, dtype=np.float64) for h in holes])
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    centers = np.array([np.asarray(h.center, dtype=np.float64) for h in holes])
    half = 0.5 * np.array([float(h.depth) for h in holes])
    v = point[None, :] - centers
    t = np.einsum("ij,ij->i", v, axes)
    radial = np.linalg.norm(v - t[:, None] * axes, axis=1)
    beyond = np.maximum(0.0, np.abs(t) - half)
    return np.hypot(radial, beyond)


def _margin(diameter: float) -> float:
    return max(MIN_MARGIN_MM, MARGIN_DIAMETER_FRACTION * float(diameter))


def format_point(v, digits: int = 2, sep: str = ", ") -> str:
    """(x, y, z) with fixed decimals, no "-0.00"."""
    return "(" + sep.join(f"{round(float(x), digits) + 0.0:.{digits}f}" for x in v) + ")"


def describe_holes(holes: Sequence[Hole], point: np.ndarray | None = None, limit: int = 10) -> str:
    """Compact one-line list of holes (id, Ø, axis, centre), nearest to `point` first when given."""
    if not holes:
        return "no holes were detected"
    idx = list(range(len(holes)))
    dist = None
    if point is not None:
        dist = _axis_segment_distance(point, holes)
        idx.sort(key=lambda k: (dist[k], holes[k].id))
    parts = []
    for k in idx[:limit]:
        h = holes[k]
        text = f"CH{h.id} Ø{float(h.diameter):.2f} axis {format_point(h.axis, sep=',')} at {format_point(h.center, 1)}"
        if dist is not None:
            text += f" {dist[k]:.1f} mm away"
        parts.append(text)
    if len(idx) > limit:
        parts.append(f"… {len(idx) - limit} more")
    return "detected holes: " + "; ".join(parts)


def select_holes(holes: Sequence[Hole], requirements: Requirements) -> dict[str, tuple[int, int]]:
    """Map each requirements hole name to (hole id, wall index) of the detected wall it picks: the
    rules in the module docstring, applied to every coaxial wall of every hole (Hole.walls: 0 is the
    principal wall, k the k-th step).

    Raises:
        UserError: a selector matches no wall, two walls equally, or two selectors pick one wall.
            The message lists the detected holes compactly, nearest first.
    """
    path = requirements.path
    walls = [(int(h.id), k, w) for h in holes for k, w in enumerate(h.walls())]
    picked: dict[str, tuple[int, int]] = {}
    by_wall: dict[tuple[int, int], str] = {}
    for sel in requirements.selectors:
        key = f"[holes.{sel.name}]"
        point = np.asarray(sel.near, dtype=np.float64)
        listing = describe_holes(holes, point)
        if not holes:
            raise UserError(f"{path}: {key} cannot be matched: no holes were detected in the part; remove the file or check the STL")
        s = _axis_segment_distance(point, [w for _, _, w in walls])
        margins = np.array([_margin(w.diameter) for _, _, w in walls])
        near_ok = s <= margins + 1e-9
        if sel.diameter is not None:
            tol = max(DIAMETER_REL_TOL * sel.diameter, DIAMETER_ABS_TOL_MM)
            dia_ok = np.array([abs(float(w.diameter) - sel.diameter) <= tol + 1e-9 for _, _, w in walls])
        else:
            dia_ok = np.ones(len(walls), dtype=bool)
        ok = near_ok & dia_ok
        if not ok.any():
            if sel.diameter is not None and near_ok.any():
                why = f"no hole of Ø{sel.diameter:g} ± {tol:.2g} mm passes near {format_point(point)}"
            else:
                why = f"near = {format_point(point)} is not within max(1 mm, 0.5 × Ø) of any hole's axis"
            fix = "move near onto the hole's axis" + (" or correct diameter" if sel.diameter is not None else "")
            raise UserError(f"{path}: {key} matches no hole: {why}; {listing}; {fix}")
        cand = np.flatnonzero(ok)
        cand = cand[np.argsort(s[cand], kind="stable")]
        best = int(cand[0])
        if len(cand) > 1 and s[cand[1]] - s[best] <= TIE_MM:
            (ia, _, a), (ib, _, b) = walls[best], walls[int(cand[1])]
            raise UserError(
                f"{path}: {key} is ambiguous: CH{ia} (Ø{float(a.diameter):.2f}) and CH{ib} (Ø{float(b.diameter):.2f}) "
                f"are equally near {format_point(point)}; add diameter = ... or move near; {listing}"
            )
        hid, k, _ = walls[best]
        if (hid, k) in by_wall:
            raise UserError(
                f"{path}: {key} and [holes.{by_wall[(hid, k)]}] both pick CH{hid}; move one near point or add diameter; {listing}"
            )
        by_wall[(hid, k)] = sel.name
        picked[sel.name] = (hid, k)
    return picked


def _by_hole(picked: dict[str, tuple[int, int]], omega_of: dict[str, float], order: Sequence[str]):
    """(omega, names, wall_omega, wall_names) per hole id from the names' picks and weights: a hole
    weighs as its most important named wall and is called by its principal wall's name (else the
    first); holes named on more than one wall keep each wall's weight and name."""
    omega: dict[int, float] = {}
    walls: dict[int, dict[int, float]] = {}
    wall_names: dict[int, dict[int, str]] = {}
    for name in order:
        hid, k = picked[name]
        omega[hid] = max(omega.get(hid, 0.0), omega_of[name])
        walls.setdefault(hid, {})[k] = omega_of[name]
        wall_names.setdefault(hid, {})[k] = name
    names = {hid: w.get(0, next(iter(w.values()))) for hid, w in wall_names.items()}
    several = {hid for hid, w in walls.items() if len(w) > 1}
    return omega, names, {h: walls[h] for h in several}, {h: wall_names[h] for h in several}


def assign_weights(holes: Sequence[Hole], requirements: Requirements | None = None) -> HoleWeights:
    """Weights ω_i of the detected holes.

    Without requirements every detected hole counts with ω = 1/n (method "equal"). With
    requirements, the named holes get TFN-AHP weights from the file's judgments ("tfn-ahp"). If the
    file has no judgments they get equal weights ("equal"). Unnamed holes go to `rest_ids`.

    Raises:
        UserError: from :func:`select_holes`, or an inconsistent judgment matrix (CR ≥ 0.10).
    """
    if requirements is None:
        n = len(holes)
        return HoleWeights(
            omega={int(h.id): 1.0 / n for h in holes},
            names={},
            rest_ids=(),
            method="equal",
            consistency_ratio=None,
        )
    picked = select_holes(holes, requirements)
    order = list(requirements.order)
    if requirements.source == "none":
        omega, names, walls, wall_names = _by_hole(picked, {name: 1.0 / len(order) for name in order}, order)
        method, cr = "equal", None
    else:
        try:
            result = tfn_ahp(requirements.tfn, labels=order, max_cr=CR_LIMIT)
        except UserError as exc:
            raise UserError(f"{requirements.path}: [judgments] {exc}") from None
        omega, names, walls, wall_names = _by_hole(picked, {name: float(w) for name, w in zip(order, result.weights)}, order)
        method, cr = "tfn-ahp", float(result.consistency_ratio)
    rest = tuple(sorted(int(h.id) for h in holes if int(h.id) not in names))
    return HoleWeights(omega=omega, names=names, rest_ids=rest, method=method, consistency_ratio=cr, wall_omega=walls,
                       wall_names=wall_names)
