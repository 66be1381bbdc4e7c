"""Pair detected holes with reference bores: recall, precision and the errors of matched pairs.

A detected hole is anything with `axis` (3,), `center` (3,), `diameter` and `depth` (mm), and
optionally `steps`, each with the same four attributes (holeopt.holes.Hole qualifies). It matches a
reference bore when it, or one of its steps, agrees with one of the bore's steps (its principal step
or another) on all of:

- axis: the lines' directions within `axis_deg` (1°);
- axis line: the distance between the (near-parallel) lines, measured at the reference centre, within
  `line_mm` + `line_rel`·r (0.05 mm + 1 % of r);
- diameter: within `diameter_rel` (2 %) or `diameter_mm` (0.05 mm), whichever is larger;
- axial span: the detected span (centre ± depth/2 along the axis) overlaps the reference span
  (touching within `span_slack_mm` counts).

A bore found by several detected holes, or a detected hole covering several bores (a merged pair of
coaxial walls), counts for each. Recall is over the reference bores at least `min_depth` deep (1.2 mm:
shallower walls are reliefs and chamfer rings the detector need not report), the depth being the
principal step's `seen_depth`: where the bore is seen whole or as a ≥ 270° arc, not where it only
continues as a half-open channel or crosses a cavity. Precision is over the detected holes, against
all reference bores whatever their depth. A detected hole whose axis is more
than `axis_deg` from every direction the reference cut is "unverified", reported apart: the reference
cannot see it, so it is neither a true nor a false positive.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from tests.reference.section_holes import AXES, RefBore, Scan


@dataclass(frozen=True)
class Tolerances:
    """What counts as the same hole (see the module docstring). Lengths mm, angles degrees."""

    axis_deg: float = 1.0
    line_mm: float = 0.05
    line_rel: float = 0.01
    diameter_rel: float = 0.02
    diameter_mm: float = 0.05
    span_slack_mm: float = 0.05


@dataclass(frozen=True, eq=False)
class Pair:
    """A detected hole and the reference bore it matched, through the best-agreeing pair of figures
    (the hole or one of its steps; `reference`, one of the bore's steps).

    diameter_error: detected − reference diameter, mm. axis_error_deg: angle between the axes.
    """

    detected: object
    bore: RefBore
    reference: object
    diameter_error: float
    axis_error_deg: float


@dataclass(frozen=True, eq=False)
class Match:
    """The outcome of `match` for one part.

    Attributes:
        part: name used in the descriptions.
        counted: reference bores seen ≥ min_depth deep (recall's denominator).
        found: those matched by a detected hole.
        missed: those not matched.
        true: detected holes matching some reference bore.
        false: detected holes on a cut direction that match none.
        unverified: detected holes off every cut direction.
        pairs: every (detected, bore) match, counted bore or not.
    """

    part: str
    counted: tuple[RefBore, ...]
    found: tuple[RefBore, ...]
    missed: tuple[RefBore, ...]
    true: tuple = ()
    false: tuple = ()
    unverified: tuple = ()
    pairs: tuple[Pair, ...] = field(default=())

    @property
    def recall(self) -> float:
        """found / counted; nan when there is nothing to count."""
        return len(self.found) / len(self.counted) if self.counted else math.nan

    @property
    def precision(self) -> float:
        """true / (true + false); nan with no verifiable detection."""
        verifiable = len(self.true) + len(self.false)
        return len(self.true) / verifiable if verifiable else math.nan

    def missed_lines(self) -> list[str]:
        return [describe_bore(b, self.part) for b in self.missed]

    def false_lines(self) -> list[str]:
        return [describe_hole(h, self.part) for h in self.false]

    def unverified_lines(self) -> list[str]:
        return [describe_hole(h, self.part) for h in self.unverified]


def match(
    detected,
    reference,
    directions=None,
    part: str = "",
    min_depth: float = 1.2,
    tolerances: Tolerances = Tolerances(),
) -> Match:
    """Pair `detected` holes with `reference` bores.

    Args:
        detected: holes (axis, center, diameter, depth, optional steps).
        reference: a `Scan`, or a sequence of `RefBore`.
        directions: (D, 3) directions the reference cut; default the Scan's, else X, Y, Z.
        part: name for the descriptions.
        min_depth: reference bores whose `seen_depth` is less (mm) are not counted in recall.
        tolerances: see `Tolerances`.
    """
    if isinstance(reference, Scan):
        directions = reference.directions if directions is None else directions
        reference = reference.bores
    directions = AXES if directions is None else np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    detected, reference = list(detected), list(reference)
    pairs = [p for h in detected for b in reference if (p := pair(h, b, tolerances)) is not None]
    matched_bores = {id(p.bore) for p in pairs}
    matched_holes = {id(p.detected) for p in pairs}
    counted = tuple(b for b in reference if b.seen_depth >= min_depth)
    unmatched = [h for h in detected if id(h) not in matched_holes]
    cos_axis = math.cos(math.radians(tolerances.axis_deg))
    seen = [h for h in unmatched if (np.abs(directions @ _unit(h.axis)) >= cos_axis).any()]
    return Match(
        part,
        counted,
        tuple(b for b in counted if id(b) in matched_bores),
        tuple(b for b in counted if id(b) not in matched_bores),
        tuple(h for h in detected if id(h) in matched_holes),
        tuple(seen),
        tuple(h for h in unmatched if not any(h is s for s in seen)),
        tuple(pairs),
    )


def pair(hole, bore: RefBore, tolerances: Tolerances = Tolerances()) -> Pair | None:
    """The best-agreeing match of `hole` (or its steps) with `bore` (or its steps), or None."""
    best = None
    for mine in _figures(hole):
        for theirs in bore.steps:
            if not agree(mine, theirs, tolerances):
                continue
            error = float(mine.diameter - theirs.diameter)
            if best is None or abs(error) < abs(best.diameter_error):
                best = Pair(hole, bore, theirs, error, axis_angle_deg(mine.axis, theirs.axis))
    return best


def agree(mine, theirs, tolerances: Tolerances = Tolerances()) -> bool:
    """One detected figure and one reference figure are the same cylinder (module docstring)."""
    if axis_angle_deg(mine.axis, theirs.axis) > tolerances.axis_deg:
        return False
    axis = _unit(theirs.axis)
    radius = theirs.diameter / 2.0
    if line_distance(mine.center, theirs.center, axis) > tolerances.line_mm + tolerances.line_rel * radius:
        return False
    if abs(mine.diameter - theirs.diameter) > max(tolerances.diameter_rel * theirs.diameter, tolerances.diameter_mm):
        return False
    along = float(np.asarray(mine.center, dtype=np.float64) @ axis)
    lo, hi = _span(theirs, axis)
    slack = tolerances.span_slack_mm
    return along - mine.depth / 2.0 <= hi + slack and along + mine.depth / 2.0 >= lo - slack


def errors(result: Match | list[Pair]) -> tuple[np.ndarray, np.ndarray]:
    """(diameter errors (k,) mm, detected − reference; axis errors (k,) degrees) of the matched pairs."""
    pairs = result.pairs if isinstance(result, Match) else result
    return (
        np.array([p.diameter_error for p in pairs], dtype=np.float64),
        np.array([p.axis_error_deg for p in pairs], dtype=np.float64),
    )


def axis_angle_deg(a, b) -> float:
    """Angle between the lines along `a` and `b` (3,), degrees in [0, 90]."""
    cosine = abs(float(_unit(a) @ _unit(b)))
    return math.degrees(math.acos(min(1.0, cosine)))


def line_distance(point, origin, axis) -> float:
    """Distance from `point` (3,) to the line through `origin` (3,) along unit `axis` (3,), mm."""
    offset = np.asarray(point, dtype=np.float64) - np.asarray(origin, dtype=np.float64)
    return float(np.linalg.norm(offset - (offset @ axis) * axis))


def _span(figure, axis: np.ndarray) -> tuple[float, float]:
    span = getattr(figure, "span", None)
    if span is not None and np.asarray(figure.axis) @ axis > 0:
        return float(span[0]), float(span[1])
    along = float(np.asarray(figure.center, dtype=np.float64) @ axis)
    return along - figure.depth / 2.0, along + figure.depth / 2.0


def _figures(hole) -> tuple:
    return (hole,) + tuple(getattr(hole, "steps", None) or ())


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def axis_name(axis) -> str:
    """"X", "Y", "Z" (or "-X" …) for an axis within 0.1° of one, else the rounded vector."""
    a = _unit(axis)
    k = int(np.argmax(np.abs(a)))
    if abs(a[k]) >= math.cos(math.radians(0.1)):
        return ("-" if a[k] < 0 else "") + "XYZ"[k]
    return "(" + ", ".join(f"{c:.3f}" for c in a) + ")"


def _at(center) -> str:
    return "(" + ", ".join(f"{c:.2f}" for c in np.asarray(center, dtype=np.float64)) + ")"


def describe_bore(bore: RefBore, part: str = "") -> str:
    """One line: part, axis, diameter, depth, coverage, centre (and the other steps)."""
    text = (
        f"{part}: axis {axis_name(bore.axis)} Ø{bore.diameter:.2f} depth {bore.depth:.2f} "
        f"coverage {bore.coverage_deg:.0f}° at {_at(bore.center)}"
    )
    principal = bore.principal
    others = [s for s in bore.steps if s is not principal]
    if others:
        text += " steps " + ", ".join(f"Ø{s.diameter:.2f}x{s.depth:.2f}" for s in others)
    partial = principal.partial_depth
    return text + (f" ({partial:.1f} mm of it partial)" if partial > 0 else "")


def describe_hole(hole, part: str = "") -> str:
    """One line: part, axis, diameter, depth, centre of a detected hole."""
    label = getattr(hole, "label", None)
    name = f" {label}" if isinstance(label, str) else ""
    return (
        f"{part}:{name} axis {axis_name(hole.axis)} Ø{hole.diameter:.2f} depth {hole.depth:.2f} "
        f"at {_at(hole.center)}"
    )
