"""Build-time estimate of Marlin-style G-code (ours, PrusaSlicer's, Cura's, Klipper's).

The composition of gcodegen.gcode: the reader (gcodegen.gcode.reader) walks the program once and
`_EstimateReader` turns what it reports into move records (machine position after every move,
requested feed, which limit set and ;TYPE:/layer it belongs to, where the planner must stop) and
timed events (dwell, heaters); given GcodeItems (what our writer produces) each MoveBlock's numbers
are taken as they are, vectorised. The planner (gcodegen.gcode.planner) turns the records into
seconds per move; dwell and heater waits are laid on that timeline; the sums go per ;TYPE:, per
layer and per move kind into an `Estimate`.

``planner="prusaslicer"`` re-runs PrusaSlicer 2.5's GCodeProcessor normal mode (no waits): what its
``; estimated printing time (normal mode)`` line reports, so the two can be compared move by move.

Units: mm, s, mm/s, mm/s², °C.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field
from typing import Iterable, Mapping

import numpy as np

from gcodegen.gcode import flavors
from gcodegen.gcode.limits import EstimateError, MachineLimits, limits_from_profile, row_limits
from gcodegen.gcode.planner import (
    KIND_NAMES, M_F, M_FLUSH, M_LC, M_LCURA, M_LINE, M_STOP, M_TYPE, M_Z, PLANNERS, Parsed, plan, waits,
)
from gcodegen.gcode.reader import GcodeItems, GcodeReader, MoveBlock, arc_points
from holeopt.errors import UserError

__all__ = [
    "EstimateError",
    "MachineLimits",
    "Estimate",
    "MoveBlock",
    "GcodeItems",
    "estimate_gcode",
    "estimate_file",
    "read_moves",
    "format_duration",
    "parse_duration",
    "prusaslicer_reported_time",
    "cura_reported_time",
    "cura_time_is_placeholder",
    "limits_from_profile",
    "detect_flavor",
    "estimate_command",
    "arc_points",
    "FLAVORS",
    "PLANNERS",
]

#: the flavours the estimator reads (and reports): every table flavour is read as one of these
FLAVORS = tuple(dict.fromkeys(f.estimate_as for f in flavors.FLAVORS))


def _estimated_flavor(name) -> flavors.Flavor:
    """The flavour row the estimator reads `name` as (EstimateError for an unknown name)."""
    try:
        return flavors.flavor(flavors.flavor(name, "flavor").estimate_as)
    except UserError as exc:
        raise EstimateError(str(exc)) from None


# --------------------------------------------------------------------------------------------
# result


@dataclass(eq=False)
class Estimate:
    """Build-time estimate of one G-code program.

    Attributes:
        total_s: whole build, s (= motion_s + dwell_s + heating_s).
        motion_s: time spent moving, s.
        dwell_s: G4 dwells, s.
        heating_s: waiting for M109 / M190 (and Klipper TEMPERATURE_WAIT), s.
        per_type: s per ``;TYPE:`` name as written in the file (PrusaSlicer or Cura names; moves
            before any tag go to "Untyped"); dwell and heater waits are the keys "Dwell" and
            "Heating". Sums to total_s.
        per_layer: s per layer (``;LAYER_CHANGE``, else ``;LAYER:``, else a rise of the extruding Z);
            what comes before the first layer change counts to layer 0. Sums to total_s.
        layer_z: (len(per_layer),) Z of the first extrusion in each layer, NaN if none.
        per_kind: motion s per move kind: "extrude", "travel", "retract" (E only), "wipe".
        filament_mm: filament pushed into the nozzle, mm (retractions that are undone do not count).
        moves: number of planned motion blocks.
        move_times: (moves,) s per block, in file order.
        move_lines: (moves,) 0-based line number each block comes from.
        block_speeds: (moves, 3) entry, peak and exit speed of each block, mm/s.
        limits: the limits in force at the end of the file (profile + G-code overrides).
        limits_from_gcode: True if the file set any limit (M201/M203/M204/M205/SET_VELOCITY_LIMIT).
        limit_commands: the commands that set them, in order of first use (e.g. ("M204", "M205")).
        flavor, planner: as passed.
    """

    total_s: float
    motion_s: float
    dwell_s: float
    heating_s: float
    per_type: dict[str, float]
    per_layer: list[float]
    layer_z: np.ndarray
    per_kind: dict[str, float]
    filament_mm: float
    moves: int
    move_times: np.ndarray
    move_lines: np.ndarray
    block_speeds: np.ndarray
    limits: MachineLimits
    limits_from_gcode: bool
    flavor: str
    planner: str
    warnings: list[str] = field(default_factory=list)
    limit_commands: tuple[str, ...] = ()

    def to_dict(self) -> dict:
        """JSON-ready summary (no per-block arrays)."""
        return {
            "total_s": self.total_s,
            "motion_s": self.motion_s,
            "heating_s": self.heating_s,
            "dwell_s": self.dwell_s,
            "filament_mm": self.filament_mm,
            "moves": self.moves,
            "layers": len(self.per_layer),
            "per_type": self.per_type,
            "per_kind": self.per_kind,
            "per_layer": self.per_layer,
            "layer_z": [None if math.isnan(z) else float(z) for z in self.layer_z],
            "limits": self.limits.as_mapping(),
            "limits_from_gcode": self.limits_from_gcode,
            "limit_commands": list(self.limit_commands),
            "flavor": self.flavor,
            "planner": self.planner,
            "warnings": list(self.warnings),
        }

    def summary(self) -> str:
        """A few lines for a terminal."""
        lines = [
            f"estimated build time: {format_duration(self.total_s)} "
            f"(motion {format_duration(self.motion_s)}, heating {format_duration(self.heating_s)}, "
            f"dwell {format_duration(self.dwell_s)})",
            f"layers: {len(self.per_layer)}, moves: {self.moves}, filament: {self.filament_mm / 1000.0:.2f} m",
        ]
        for name, seconds in sorted(self.per_type.items(), key=lambda kv: -kv[1]):
            share = 100.0 * seconds / self.total_s if self.total_s > 0 else 0.0
            lines.append(f"  {name:<28s} {format_duration(seconds):>12s} {share:5.1f} %")
        return "\n".join(lines)


def format_duration(seconds: float) -> str:
    """``3725.4`` → ``"1h 2m 5s"`` (PrusaSlicer's style)."""
    s = int(round(max(0.0, float(seconds))))
    d, s = divmod(s, 86400)
    h, s = divmod(s, 3600)
    m, s = divmod(s, 60)
    if d:
        return f"{d}d {h}h {m}m {s}s"
    if h:
        return f"{h}h {m}m {s}s"
    if m:
        return f"{m}m {s}s"
    return f"{s}s"


_DHMS_RE = re.compile(r"(?:(\d+)d)?\s*(?:(\d+)h)?\s*(?:(\d+)m)?\s*(?:(\d+)s)?")


def parse_duration(text: str) -> float:
    """``"1h 2m 5s"`` → 3725.0 (inverse of format_duration; PrusaSlicer's estimate lines)."""
    m = _DHMS_RE.fullmatch(text.strip())
    if not m or not any(m.groups()):
        raise EstimateError(f"not a duration like '1h 2m 5s': {text!r}")
    d, h, mi, s = (int(g) if g else 0 for g in m.groups())
    return float(((d * 24 + h) * 60 + mi) * 60 + s)




def _block_records(block: MoveBlock, pos: list[float], off: list[float], rel_e: bool, line_no: int, state: tuple) -> np.ndarray:
    """Move records (m, 13) of the lines of `block` that the per-line loop keeps, as it makes them.

    X, Y, Z, E are machine coordinates (word + G92 offset `off`; relative E summed line by line
    from `pos`, the (4,) machine position before the block); a line that moves nothing (all four
    equal to the previous ones) is dropped. `state` = (F mm/s, limit id, type id, ;LAYER_CHANGE
    count, ;LAYER: count, stop, wiping, flush): stop and flush go to the first record only. Each
    record's line is that of its move in the block's text (`MoveBlock.move_lines`).
    Absolute XYZ (G90) in mm (G21) only.
    """
    k = len(block.targets)
    rec = np.empty((k, 13))
    if not k:
        return rec
    m = rec[:, :4]
    np.add(block.targets, off, out=m)
    if rel_e:  # pos[3] + word, line after line
        e = block.targets[:, 3].copy()
        e[0] += pos[3]
        np.cumsum(e, out=m[:, 3])
    if (m[:, 2] != pos[2]).any():
        raise EstimateError(f"line {line_no + 1}: a move block's Z {block.targets[0, 2]} is not the current Z")
    feed, lim_id, type_id, n_lc, n_cura, stop, wiping, flush = state
    rec[:, M_F:] = (feed, lim_id, type_id, n_lc, n_cura, 0.0, wiping, 0.0, 0.0)
    rows = np.arange(k)
    dup = (m[1:] == m[:-1]).all(axis=1)  # line i + 1 moves nothing
    if m[0].tolist() == pos or dup.any():
        rows = np.flatnonzero(~np.concatenate(([m[0].tolist() == pos], dup)))
        rec = rec[rows]
    rec[:, M_LINE] = (rows if block.move_lines is None else block.move_lines[rows]) + line_no
    if len(rec):
        rec[0, M_STOP] = stop
        rec[0, M_FLUSH] = flush
    return rec


def _interleave(recs: list[tuple], blocks: list[tuple[int, np.ndarray]]) -> np.ndarray:
    """(N, 13) move records: the per-line ones (`recs`) with each block's records placed before
    the per-line record they were followed by (blocks: (len(recs) at the time, (m, 13) records))."""
    rec = np.array(recs, dtype=np.float64).reshape(-1, 13)
    if not blocks:
        return rec
    pieces = []
    done = 0
    for cut, block_rec in blocks:
        pieces.append(rec[done:cut])
        pieces.append(block_rec)
        done = cut
    pieces.append(rec[done:])
    return np.concatenate(pieces)



# --------------------------------------------------------------------------------------------
# reading: the reader's reports as move records


class _EstimateReader(GcodeReader):
    """GcodeReader hooks that build the planner's move records and timed events."""

    def __init__(self, flavor: flavors.Flavor, limits: MachineLimits, prusaslicer: bool):
        super().__init__(flavor, limits, prusaslicer)
        self.limit_rows = [list(self.limits)]
        self.lim_id = 0
        self.lim_dirty = False
        self.type_names: list[str] = []
        self.type_ids: dict[str, int] = {}
        self.type_id = -1
        self.n_lc = 0
        self.n_cura = 0
        self.stop = 1.0  # the first move starts from rest
        self.flush = 1.0  # PrusaSlicer: its planner queue was flushed before this move
        self.wiping = 0.0
        self.events: list[tuple] = []
        self.recs: list[tuple] = []
        self._append = self.recs.append
        self.blocks: list[tuple[int, np.ndarray]] = []  # (len(recs) before it, records) of each MoveBlock
        self.n_blk = 0  # records from MoveBlocks so far: the records are len(recs) + n_blk

    def _new_limit_row(self) -> None:
        self.limit_rows.append(list(self.limits))
        self.lim_id = len(self.limit_rows) - 1
        self.lim_dirty = False

    def on_move(self, line_no, x, y, z, e):
        if self.lim_dirty:
            self._new_limit_row()
        self._append((x, y, z, e, self.feed, self.lim_id, self.type_id, self.n_lc, self.n_cura, self.stop,
                      self.wiping, line_no, self.flush))
        self.stop = self.flush = 0.0

    def on_block(self, line_no, block):
        next_lim = len(self.limit_rows) if self.lim_dirty else self.lim_id  # the limit row a record would get
        state = (self.feed, next_lim, self.type_id, self.n_lc, self.n_cura, self.stop, self.wiping, self.flush)
        moves = _block_records(block, self.pos, self.off, self.rel_e, line_no, state)
        if len(moves):
            if self.lim_dirty:
                self._new_limit_row()
            self.blocks.append((len(self.recs), moves))
            self.n_blk += len(moves)
            self.stop = 0.0
            self.flush = 0.0
            self.moved = True
            self.pos = moves[-1, :4].tolist()
        return True

    def on_comment(self, line_no, text):
        c = text.strip()
        if c.startswith("TYPE:"):
            name = c[5:].strip()
            self.type_id = self.type_ids.get(name, -1)
            if self.type_id < 0:
                self.type_id = self.type_ids[name] = len(self.type_names)
                self.type_names.append(name)
        elif c == "LAYER_CHANGE":
            self.n_lc += 1
        elif c.startswith("LAYER:"):
            self.n_cura += 1
        elif c == "WIPE_START":
            self.wiping = 1.0
        elif c == "WIPE_END":
            self.wiping = 0.0

    def on_sync(self, line_no, kind):
        if kind in ("stop", "pause"):
            self.stop = 1.0
        if kind in ("flush", "pause"):
            self.flush = 1.0

    def on_dwell(self, line_no, seconds):
        self.events.append((len(self.recs) + self.n_blk, "dwell", "", seconds, "", self.type_id, self.n_lc, self.n_cura))

    def on_heater(self, line_no, kind, heater, target, mode):
        self.events.append((len(self.recs) + self.n_blk, kind, heater, target, mode, self.type_id, self.n_lc, self.n_cura))

    def on_limits(self, line_no):
        self.lim_dirty = True

    def parsed(self) -> Parsed:
        return Parsed(
            rec=_interleave(self.recs, self.blocks),
            start=np.zeros(4),
            limit_rows=np.array(self.limit_rows, dtype=np.float64),
            type_names=self.type_names,
            events=self.events,
            limits_from_gcode=self.limits_from_gcode,
            warnings=self.warnings,
            limit_commands=tuple(self.limit_commands),
        )


def read_moves(text_or_lines, limits: MachineLimits | None = None, flavor: str | flavors.Flavor = "marlin2",
               planner: str = "firmware") -> Parsed:
    """The planner's input read from a program (as estimate_gcode reads it): move records
    (Parsed.rec (N, 13), columns gcodegen.gcode.planner.M_*: machine X, Y, Z, E after each move,
    mm; feed mm/s; limit set, ;TYPE:, layer marks, line), limit sets and timed events."""
    reader = _EstimateReader(_estimated_flavor(flavor), limits if limits is not None else MachineLimits(),
                             planner == "prusaslicer")
    return reader.read(text_or_lines).parsed()


# --------------------------------------------------------------------------------------------
# entry points


def estimate_gcode(
    text_or_lines: str | bytes | Iterable[str] | GcodeItems,
    limits: MachineLimits | Mapping | None = None,
    flavor: str = "marlin2",
    *,
    planner: str = "firmware",
) -> Estimate:
    """Estimate how long a G-code program takes to print.

    Args:
        text_or_lines: the whole G-code text, an iterable of its lines, or GcodeItems (text
            chunks and MoveBlocks, e.g. gcodegen.writer's GcodeBody.items: the same estimate as
            of their text, without parsing the blocks' lines).
        limits: the printer's limits (a MachineLimits or a profile ``[limits]`` table); the limits
            the file itself sets (M201, M203, M204, M205, SET_VELOCITY_LIMIT) override them from
            that line on. None: the profile schema's (PrusaSlicer's MK3S).
        flavor: a flavour of gcodegen.gcode.flavors (name or alias): "marlin2" (M204 P/R/T, M205 J
            junction deviation), "marlin" (legacy: M204 S print, T retract), or "klipper" (square
            corner velocity, M204 S / SET_VELOCITY_LIMIT); "reprapfirmware" is estimated as
            "marlin2" (its M566 jerk is not read).
        planner: "firmware" — the planner a printer runs (whole-file look-ahead, stops at G4 /
            M109 / M400, heater and dwell waits); "prusaslicer" — PrusaSlicer 2.5's own normal-mode
            estimator re-run exactly (no waits, its jerk and pass conventions), to compare with the
            ``; estimated printing time (normal mode)`` line of its files.
    """
    flav = _estimated_flavor(flavor)
    if planner not in PLANNERS:
        raise EstimateError(f"planner {planner!r}: use one of {', '.join(PLANNERS)}")
    if limits is None:
        limits = MachineLimits()
    elif not isinstance(limits, MachineLimits):
        limits = MachineLimits.from_mapping(limits)

    parsed = read_moves(text_or_lines, limits, flav, planner)
    rec = parsed.rec
    type_names = list(parsed.type_names)
    n_rec = len(rec)
    blocks, keep, times, speeds = plan(parsed, flav.motion, planner)
    n = len(keep)
    kept = rec if n == n_rec else rec[keep]  # (n, 13) the records of the planned blocks

    # waits (firmware planner only: PrusaSlicer's estimator has none)
    motion_cum = np.concatenate([[0.0], np.cumsum(times)])
    wait_list = [] if planner == "prusaslicer" else waits(parsed.events, keep, motion_cum, limits)

    # layer assignment per kept move; a wait belongs to the layer it happens in
    layer_of_move, layer_mode = _layers(rec, kept, blocks, parsed)
    wait_layers = np.zeros(len(wait_list), dtype=np.intp)
    for i, (_sec, _name, _tid, lc, lcura, k) in enumerate(wait_list):
        if layer_mode == "lc":
            wait_layers[i] = max(0, lc - 1)
        elif layer_mode == "cura":
            wait_layers[i] = max(0, lcura - 1)
        elif k > 0:
            wait_layers[i] = layer_of_move[k - 1]
    n_layers = int(layer_of_move.max()) + 1 if n else 1
    if len(wait_list):
        n_layers = max(n_layers, int(wait_layers.max()) + 1)

    per_layer = np.zeros(n_layers)
    if n:
        per_layer += np.bincount(layer_of_move, weights=times, minlength=n_layers)[:n_layers]
    for w, lay in zip(wait_list, wait_layers):
        per_layer[lay] += w[0]

    per_type: dict[str, float] = {}
    if n:
        tids = kept[:, M_TYPE].astype(np.intp)
        sums = np.bincount(tids + 1, weights=times, minlength=len(type_names) + 1)
        if sums[0] > 0:
            per_type["Untyped"] = float(sums[0])
        for i, name in enumerate(type_names):
            if sums[i + 1] > 0:
                per_type[name] = per_type.get(name, 0.0) + float(sums[i + 1])
    dwell_s = sum(w[0] for w in wait_list if w[1] == "Dwell")
    heating_s = sum(w[0] for w in wait_list if w[1] == "Heating")
    if dwell_s > 0:
        per_type["Dwell"] = per_type.get("Dwell", 0.0) + dwell_s
    if heating_s > 0:
        per_type["Heating"] = per_type.get("Heating", 0.0) + heating_s

    per_kind = {}
    if n:
        ks = np.bincount(blocks.kind.astype(np.intp), weights=times, minlength=4)
        per_kind = {name: float(ks[i]) for i, name in enumerate(KIND_NAMES) if ks[i] > 0}

    # filament: the running maximum of the cumulative E (retractions refilled do not count)
    if n_rec:
        de_all = np.diff(np.concatenate([[parsed.start[3]], rec[:, 3]]))
        cum_e = np.cumsum(de_all)
        filament = float(max(0.0, cum_e.max()))
    else:
        filament = 0.0

    layer_z = np.full(n_layers, np.nan)
    if n:
        extr = (blocks.kind == 0)
        if np.any(extr):
            zs = kept[extr, M_Z]
            ls = layer_of_move[extr]
            first = np.unique(ls, return_index=True)
            layer_z[first[0]] = zs[first[1]]

    motion_s = float(times.sum())
    total = motion_s + dwell_s + heating_s
    final_limits = row_limits(parsed.limit_rows[-1].tolist(), limits) if len(parsed.limit_rows) else limits
    return Estimate(
        total_s=total,
        motion_s=motion_s,
        dwell_s=float(dwell_s),
        heating_s=float(heating_s),
        per_type=per_type,
        per_layer=per_layer.tolist(),
        layer_z=layer_z,
        per_kind=per_kind,
        filament_mm=filament,
        moves=int(n),
        move_times=times,
        move_lines=kept[:, M_LINE].astype(np.int64) if n else np.zeros(0, dtype=np.int64),
        block_speeds=speeds,
        limits=final_limits,
        limits_from_gcode=parsed.limits_from_gcode,
        flavor=flav.name,
        planner=planner,
        warnings=parsed.warnings,
        limit_commands=parsed.limit_commands,
    )


def _layers(rec, kept, blocks, parsed) -> tuple[np.ndarray, str]:
    """Layer index per kept move and the rule used: "lc" (;LAYER_CHANGE), "cura" (;LAYER:), "z".

    rec: (N, 13) all move records; kept: (n, 13) those of the planned blocks."""
    n = len(kept)
    if n == 0:
        return np.zeros(0, dtype=np.intp), "lc"
    lc = kept[:, M_LC]
    lcura = kept[:, M_LCURA]
    if rec[:, M_LC].max() > 0:
        return np.maximum(lc - 1, 0).astype(np.intp), "lc"
    if rec[:, M_LCURA].max() > 0:
        return np.maximum(lcura - 1, 0).astype(np.intp), "cura"
    # no layer comments: a layer starts at an extrusion above every earlier extrusion
    extr = blocks.kind == 0
    z = kept[:, M_Z]
    layer = np.zeros(n, dtype=np.intp)
    if np.any(extr):
        ze = z[extr]
        runmax = np.maximum.accumulate(ze)
        new = np.zeros(len(ze), dtype=bool)
        new[1:] = ze[1:] > runmax[:-1] + 1e-4
        lid = np.cumsum(new)
        idx = np.flatnonzero(extr)
        marks = np.full(n, -1, dtype=np.intp)
        marks[idx] = lid
        # forward fill: a non-extruding move belongs to the layer of the last extrusion before it
        pos = np.where(marks >= 0, np.arange(n), 0)
        pos = np.maximum.accumulate(pos)
        layer = np.where(np.arange(n) < idx[0], 0, marks[pos])
        layer = np.maximum(layer, 0)
    return layer, "z"



def estimate_file(
    path: str | os.PathLike,
    limits: MachineLimits | Mapping | None = None,
    flavor: str = "marlin2",
    *,
    planner: str = "firmware",
) -> Estimate:
    """estimate_gcode on a file (read as UTF-8, undecodable bytes replaced)."""
    from holeopt.fileio import read_input_text

    return estimate_gcode(read_input_text(path, "a G-code file"), limits, flavor, planner=planner)


_PRUSA_EST_RE = re.compile(r";\s*estimated printing time \(normal mode\)\s*=\s*(.+)")


def prusaslicer_reported_time(text: str) -> float | None:
    """The ``; estimated printing time (normal mode) = 1h 2m 3s`` value of a PrusaSlicer file, in s."""
    m = _PRUSA_EST_RE.search(text)
    return parse_duration(m.group(1)) if m else None



_CURA_TIME_RE = re.compile(r"^;(?:PRINT\.)?TIME:\s*(\d+(?:\.\d*)?)\s*$", re.MULTILINE)
#: what CuraEngine's command line writes in the header before it has sliced (Cura's front end puts the
#: real header, which the engine prints to its log after slicing, in its place)
CURA_PLACEHOLDER_TIME = 6666.0


def cura_reported_time(text: str) -> float | None:
    """Cura's own estimate, s: the ``;TIME:`` (Griffin: ``;PRINT.TIME:``) line of its header; None
    without one, or when it is CuraEngine's placeholder (;TIME:6666, see `cura_time_is_placeholder`)."""
    m = _CURA_TIME_RE.search(text[:20000])
    if not m or cura_time_is_placeholder(text):
        return None
    return float(m.group(1))


def cura_time_is_placeholder(text: str) -> bool:
    """The header is the one CuraEngine's command line writes before slicing (;TIME:6666, no filament)."""
    head = text[:20000]
    m = _CURA_TIME_RE.search(head)
    return bool(m) and float(m.group(1)) == CURA_PLACEHOLDER_TIME and re.search(r"^;Filament used: 0m\s*$", head, re.MULTILINE) is not None


# --------------------------------------------------------------------------------------------
# the command line

_PRUSA_FLAVOR_RE = re.compile(r"^;\s*gcode_flavor\s*=\s*(\w+)", re.MULTILINE)
_CURA_FLAVOR_RE = re.compile(r"^;FLAVOR:(.+)$", re.MULTILINE)


def detect_flavor(text: str) -> str:
    """Firmware flavour a G-code file was written for, as the estimator reads it: PrusaSlicer's
    ``; gcode_flavor = ...``, a firmware's own commands (Klipper's), Cura's ``;FLAVOR:``, else "marlin2"."""
    m = _PRUSA_FLAVOR_RE.search(text)
    found = flavors.from_prusaslicer(m.group(1)) if m else None
    if found is not None and found.estimate_as == found.name:
        return found.name
    by_commands = flavors.from_commands(text)
    if by_commands is not None:
        return by_commands.estimate_as
    m = _CURA_FLAVOR_RE.search(text)
    found = found or (flavors.from_cura(m.group(1)) if m else None)
    return found.estimate_as if found else "marlin2"


def estimate_command(gcode_path: str | os.PathLike, profile=None, as_json: bool = False) -> str:
    """What ``stl2gcode estimate FILE.gcode [--profile P] [--json]`` prints.

    Limits the file sets win; the profile (default: the profile schema's, PrusaSlicer's MK3S)
    fills the rest, and when the file sets no maximum feedrate / acceleration (M201, M203,
    SET_VELOCITY_LIMIT) one line says which were assumed. Without a profile the flavour is detected
    from the file. PrusaSlicer's and Cura's own estimates from the file's header are shown beside ours.
    """
    import json

    from holeopt.fileio import read_input_text

    text = read_input_text(gcode_path, "a G-code file")
    if profile is not None:
        limits, flavor = limits_from_profile(profile)
    else:
        limits, flavor = MachineLimits(), detect_flavor(text)
    est = estimate_gcode(text, limits, flavor)
    reported = prusaslicer_reported_time(text)
    cura = cura_reported_time(text)
    assumed = _assumed_limits(est, limits, profile)
    if as_json:
        out = {"file": os.fspath(gcode_path), **est.to_dict(), "prusaslicer_estimate_s": reported, "cura_estimate_s": cura,
               "assumed_limits": assumed}
        return json.dumps(out, indent=1)
    lines = [f"{os.fspath(gcode_path)} ({est.flavor}{', limits from the G-code' if est.limits_from_gcode else ''})", est.summary()]
    if reported is not None:
        ps = estimate_gcode(text, limits, flavor, planner="prusaslicer")
        lines.append(
            f"PrusaSlicer's own estimate: {format_duration(reported)} (no heating; our motion time "
            f"{format_duration(est.motion_s)}, our re-run of its planner {format_duration(ps.total_s)})"
        )
    if cura is not None:
        lines.append(
            f"Cura's own estimate: {format_duration(cura)} (its ;TIME:; ours {format_duration(est.total_s)}: motion "
            f"{format_duration(est.motion_s)}, heating {format_duration(est.heating_s)})"
        )
    elif cura_time_is_placeholder(text):
        lines.append("Cura's own estimate: none in the file (;TIME:6666 is CuraEngine's placeholder: its command line "
                     "writes the real header only to its log)")
    if assumed is not None:
        lim = assumed["limits"]
        lines.append(
            f"limits assumed: the file sets no maximum feedrate or acceleration (no {assumed['missing']}), so {assumed['from']}: "
            f"feedrate {_xyze(lim['max_feedrate'])} mm/s, acceleration {_xyze(lim['max_acceleration'])} mm/s², "
            f"print / retract / travel {lim['print_acceleration']:g} / {lim['retract_acceleration']:g} / "
            f"{lim['travel_acceleration']:g} mm/s²"
            + (f" (then the file's {', '.join(est.limit_commands)})" if est.limit_commands else "")
        )
    for w in est.warnings[:5]:
        lines.append(f"warning: {w}")
    return "\n".join(lines)


def _assumed_limits(est: Estimate, limits: MachineLimits, profile) -> dict | None:
    """Which maximum feedrates / accelerations the estimate assumed, when the file sets none: the
    profile's, or the defaults (the profile schema's). None when the file sets them."""
    maxima = ("M201", "M203") if flavors.flavor(est.flavor).reads_m201_m205 else ("SET_VELOCITY_LIMIT",)
    if any(c in est.limit_commands for c in (*maxima, "SET_VELOCITY_LIMIT")):
        return None
    if profile is None:
        source = "the defaults (the profile schema's: PrusaSlicer's MK3S)"
    elif isinstance(profile, (str, os.PathLike)):
        source = f"the {os.fspath(profile)} profile's"
    else:
        source = "the profile's"
    return {"from": source, "missing": "/".join(maxima), "limits": limits.as_mapping()}


def _xyze(values) -> str:
    return " ".join(f"{axis}{v:g}" for axis, v in zip("XYZE", values))
