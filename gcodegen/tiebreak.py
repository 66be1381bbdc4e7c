"""The build-time tie-break (paper §5): between orientations the hole method rates equal, the one that
prints fastest — the gearbox's (90°, 0°) over (90°, 180°), "because it has fewer supports".

This is where the slicer composes holeopt's `Analysis` with `gcodegen.pipeline.make_gcode`: each
candidate orientation is sliced in memory and the estimated build times compared. Every front door
(`stl2gcode PART.stl`, `stl2gcode report`, `stl2gcode export-3mf`, `stl2gcode-postprocess`) calls
`choose_by_build_time` and builds its own JSON, HTML or text from the typed `TieBreak`.

The candidates (`tiebreak_candidates`):
  * --orient auto: the printable placements as good for the holes (`PlacementChoice.equals`, the chosen
    one first) — compared with or without supports;
  * --orient holes-only: the WVE optimum's symmetric optima (each alternative and the antipode of its
    build direction: u and −u have one WVE but different supports) — compared only with supports on;
  * an orientation given on the command line: none (no tie-break).
At most MAX_CANDIDATES are sliced (the first by WVE order). The fastest wins; times within
TIE_TOLERANCE of the fastest tie, and then the least support volume wins, then the earlier candidate.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from gcodegen.pipeline import GcodeResult
    from gcodegen.profile import Profile
    from holeopt.analyze import Analysis
    from holeopt.layers import LayerTable

#: at most this many orientations (placements, or alternatives and their antipodes; the best first) are sliced
MAX_CANDIDATES = 6
#: candidates whose estimated times are within this fraction of the fastest tie; the fewer support wins
TIE_TOLERANCE = 0.005


@dataclass(frozen=True, eq=False)
class Candidate:
    """One orientation of the tie-break.

    theta_x, theta_y: the paper's angles, degrees (R = Ry(θy)·Rx(θx)); rotation: (3, 3) part → build frame;
    build_direction: (3,) unit u = Rᵀ·e_z in the part frame; wve: its weighted volumetric error, mm³.
    estimated_time_s, support_volume_mm3 (mm³), layers: of its G-code; None when it was not sliced.
    """

    theta_x: float
    theta_y: float
    rotation: np.ndarray
    build_direction: np.ndarray
    wve: float
    estimated_time_s: float | None = None
    support_volume_mm3: float | None = None
    layers: int | None = None

    def measured(self, result: GcodeResult) -> Candidate:
        """This candidate with the build time, support volume and layer count of its G-code `result`."""
        return replace(self, estimated_time_s=float(result.estimated_time_s),
                       support_volume_mm3=float(result.support_volume_mm3), layers=int(result.layers))


@dataclass(frozen=True, eq=False)
class TieBreak:
    """What the tie-break compared and chose.

    candidates: every orientation considered (sliced ones carry their time and support); chosen: the index
    of the winner; reason: why, in the user's words; analysis: the `Analysis` at the chosen orientation;
    result: the winner's G-code (`GcodeResult`, not written anywhere) when candidates were sliced, else
    None (nothing was compared: slice `analysis` yourself and call `measured`); total: how many candidates
    there were before the MAX_CANDIDATES cut.
    """

    candidates: tuple[Candidate, ...]
    chosen: int
    reason: str
    analysis: Analysis
    result: GcodeResult | None = None
    total: int = 1

    @property
    def compared(self) -> bool:
        """Whether several candidates were sliced and their build times compared."""
        return self.result is not None

    @property
    def winner(self) -> Candidate:
        return self.candidates[self.chosen]

    def measured(self, result: GcodeResult) -> TieBreak:
        """The tie-break with the chosen candidate's numbers taken from `result` (its G-code, sliced by the caller)."""
        cands = list(self.candidates)
        cands[self.chosen] = cands[self.chosen].measured(result)
        return replace(self, candidates=tuple(cands))


def _candidate(theta_x: float, theta_y: float, rotation: np.ndarray, wve: float) -> Candidate:
    rotation = np.asarray(rotation, dtype=np.float64)
    return Candidate(float(theta_x) + 0.0, float(theta_y) + 0.0, rotation, rotation.T @ np.array([0.0, 0.0, 1.0]), float(wve))


def orientation_candidates(orientation, limit: int = MAX_CANDIDATES) -> list[Candidate]:
    """The symmetric optima worth comparing by supports: each alternative (the optimum first) and the
    antipode of its build direction (u and −u have one WVE but different supports), at most `limit`,
    without repeating a build direction."""
    from holeopt.orientation import angles_for_direction, rotation_for_direction, rotation_matrix

    out: list[Candidate] = []

    def add(c: Candidate) -> None:
        if len(out) < limit and all(float(o.build_direction @ c.build_direction) < 1.0 - 1e-9 for o in out):
            out.append(c)

    for alt in orientation.alternatives:
        add(_candidate(alt.theta_x, alt.theta_y, rotation_matrix(alt.theta_x, alt.theta_y), alt.wve))
        if alt.antipode_angles is not None:
            tx, ty = alt.antipode_angles
            add(_candidate(tx, ty, rotation_matrix(tx, ty), alt.wve))
        else:
            back = -np.asarray(alt.build_direction, dtype=float)
            a = angles_for_direction(back)
            add(_candidate(a.theta_x, a.theta_y + (180.0 if a.flipped else 0.0), rotation_for_direction(back), alt.wve))
    return out


def tiebreak_candidates(analysis: Analysis) -> list[Candidate]:
    """Every candidate of `analysis` (see the module docstring), the chosen orientation first; [] when the
    orientation was given."""
    if analysis.placement is not None:
        return [Candidate(p.theta_x, p.theta_y, p.rotation, p.build_direction, p.wve) for p in analysis.placement.equals]
    if analysis.options.orientation is not None:
        return []
    return orientation_candidates(analysis.orientation, limit=10**6)


def layer_table_for(analysis: Analysis, layers: str = "hole-adaptive", layer_height: float | None = None) -> LayerTable:
    """The layer table a run prints: the analysis' hole-aware table, or uniform layers of `layer_height`
    (default the analysis' d_min) with its first layer."""
    from holeopt.layers import uniform_layers

    if layers == "uniform":
        options = analysis.options
        return uniform_layers(float(analysis.oriented.bbox[1][2]), layer_height or options.d_min, options.first_layer)
    return analysis.table


def gcode_header(analysis: Analysis, layers: str = "hole-adaptive") -> dict:
    """The header comments of the slicer's G-code: hole-aware or not, the orientation, the hole count."""
    return {
        "hole_aware": "yes" if layers == "hole-adaptive" else "no (uniform layers)",
        "orientation": f"theta_x={analysis.orientation.theta_x + 0.0:.3f} theta_y={analysis.orientation.theta_y + 0.0:.3f}",
        "holes": len(analysis.holes),
    }


def pick_fastest(candidates: list[Candidate]) -> tuple[int, str]:
    """Index of the fastest sliced candidate (ties within TIE_TOLERANCE: the least support volume, then
    the earlier candidate) and why it won."""
    times = [c.estimated_time_s for c in candidates]
    support = [c.support_volume_mm3 for c in candidates]
    fastest = min(times)
    tied = [k for k, t in enumerate(times) if t <= fastest * (1.0 + TIE_TOLERANCE)]
    best = min(tied, key=lambda k: (support[k], k))
    others = [k for k in range(len(candidates)) if k != best]
    if not others:
        return best, "only one candidate"
    if len(tied) == 1:
        runner = min(others, key=lambda k: times[k])
        return best, (f"fastest: {times[best]:.1f} s vs {times[runner]:.1f} s for the next "
                      f"(support {support[best]:.1f} vs {support[runner]:.1f} mm³)")
    runner = min((k for k in tied if k != best), key=lambda k: support[k])
    return best, (f"times within {TIE_TOLERANCE:.1%} of the fastest ({times[best]:.1f} s vs {times[runner]:.1f} s); "
                  f"least support: {support[best]:.1f} vs {support[runner]:.1f} mm³")


def _kept_reason(analysis: Analysis, support: str, total: int) -> str:
    """Why nothing was compared."""
    if analysis.options.orientation is not None:
        return "orientation given on the command line (--orient); no tie-break"
    if analysis.placement is not None:
        return analysis.placement.reason
    if support == "none":
        return (f"support none: the WVE optimum is kept; the build-time tie-break between its "
                f"{total} symmetric optima (alternatives and antipodes) runs only with supports on")
    return "the WVE optimum has no symmetric alternative"


def choose_by_build_time(analysis: Analysis, profile: Profile, candidates: list[Candidate] | None = None, *,
                         layers: str = "hole-adaptive", layer_height: float | None = None,
                         comment_style: str = "prusaslicer", progress: bool | None = None,
                         jobs: int | None = None, object_name: str = "part") -> TieBreak:
    """Slice each candidate orientation of `analysis` with `profile` and keep the one of least estimated
    build time (see the module docstring for the candidates and the rule).

    candidates: default `tiebreak_candidates(analysis)`; layers / layer_height: the layer table of each run
    (`layer_table_for`); comment_style, progress, jobs, object_name: as `make_gcode`. Nothing is written. With fewer
    than two candidates, or symmetric optima and supports off, nothing is sliced: the TieBreak holds the
    analysis' own orientation, `result` None.
    """
    from gcodegen.pipeline import make_gcode
    from holeopt.analyze import reoriented

    every = tiebreak_candidates(analysis) if candidates is None else list(candidates)
    support = str(profile.print.support)
    sliced = every[:MAX_CANDIDATES]
    if len(sliced) < 2 or (support == "none" and analysis.placement is None):
        o = analysis.orientation
        alone = Candidate(o.theta_x, o.theta_y, o.rotation, o.build_direction, o.wve)
        return TieBreak((alone,), 0, _kept_reason(analysis, support, len(every)), analysis, None, max(len(every), 1))
    runs = []
    for k, c in enumerate(sliced):
        an = analysis if k == 0 else reoriented(analysis, c.theta_x, c.theta_y, c.rotation, c.wve)
        result = make_gcode(an.oriented, layer_table_for(an, layers, layer_height), profile, None, comment_style,
                            gcode_header(an, layers), progress, jobs, object_name)
        runs.append((an, result))
    measured = [c.measured(r) for c, (_, r) in zip(sliced, runs)]
    best, why = pick_fastest(measured)
    what = "placements as good for the holes" if analysis.placement is not None else "symmetric optima"
    reason = f"{len(sliced)} {what} sliced with support '{support}'; chose the " + why
    if analysis.placement is not None and best == 0:
        reason = analysis.placement.reason + "; " + reason
    elif analysis.placement is not None:  # the placement's own reason speaks of the first of the equals
        reason = f"{analysis.placement.equals[best].label}, as good for the holes and faster; " + reason
    if len(every) > MAX_CANDIDATES:
        reason += f" (the first {MAX_CANDIDATES} of {len(every)} candidates, by WVE)"
    return TieBreak(tuple(measured), best, reason, runs[best][0], runs[best][1], len(every))
