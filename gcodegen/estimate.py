"""Build-time estimate of Marlin-style G-code (ours, PrusaSlicer's, Cura's, Klipper's).

A firmware-like motion planner over the whole move list:

1. `_parse` walks the text once (the only per-line Python loop) and turns it into arrays: machine
   position after every move, requested feed, which limit set and ;TYPE:/layer it belongs to, where
   the planner must stop (G4, M109, M400, ...), and a short list of timed events (dwell, heaters).
   Given GcodeItems instead of text (what our writer produces), it takes each MoveBlock's numbers
   as they are, vectorised, and walks only the text between the blocks.
2. `_kinematics` computes, vectorised over all moves, each move's length, cruise speed (feed capped
   per axis), acceleration (print / retract / travel, lowered so no axis exceeds its maximum) and the
   largest speed allowed at its start junction (classic jerk as Marlin and PrusaSlicer compute it,
   Marlin 2 junction deviation, or Klipper's square corner velocity).
3. `_plan_exact` solves the look-ahead (backward "can still brake" and forward "can reach"
   passes) in closed form: in squared speeds both passes are min-plus recurrences
   ``y_i = min(M_i, y_{i+1} + 2 a_i L_i)`` whose solution is a running minimum of
   ``M_j + S_j`` (``S`` = prefix sum of ``2 a L``), so each pass is one `np.minimum.accumulate`.
   Stops are extra zero-speed nodes in the chain, which the running minimum cannot cross.
4. `_trapezoid_times` turns (entry, cruise, exit, accel, length) into seconds per move.
5. Dwell and heater waits are laid on the motion timeline afterwards (heaters heat while moves run).

``planner="prusaslicer"`` replaces steps 2-3 by a faithful re-run of PrusaSlicer 2.5's
GCodeProcessor normal mode (its safe-feedrate rule, its forward-then-reverse pass order over a
256-block window keeping 64 blocks, no time for G4 / M109 / M190): this is what its
``; estimated printing time (normal mode)`` line reports, so the two can be compared move by move.

Units: mm, s, mm/s, mm/s², °C.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field, fields, replace
from typing import Iterable, Iterator, Mapping, Sequence

import numpy as np

from holeopt.errors import UserError

__all__ = [
    "EstimateError",
    "MachineLimits",
    "Estimate",
    "MoveBlock",
    "GcodeItems",
    "estimate_gcode",
    "estimate_file",
    "format_duration",
    "parse_duration",
    "prusaslicer_reported_time",
    "limits_from_profile",
    "detect_flavor",
    "estimate_command",
    "FLAVORS",
    "PLANNERS",
]

FLAVORS = ("marlin2", "marlin", "klipper")
#: other names accepted for a flavour (PrusaSlicer's; RepRapFirmware reads M201/M203/M204 like Marlin 2)
FLAVOR_ALIASES = {"marlinfirmware": "marlin2", "marlinlegacy": "marlin", "reprapfirmware": "marlin2"}
PLANNERS = ("firmware", "prusaslicer")

#: °C a heater starts at (and cools down to) before any temperature command
AMBIENT_C = 25.0
#: Marlin's MINIMUM_PLANNER_SPEED (mm/s): the junction speed of a reversal under junction deviation
MINIMUM_PLANNER_SPEED = 0.05
#: Marlin's power-on feedrate (mm/s) when the file never sets F
DEFAULT_FEEDRATE = 25.0
#: Klipper's extruder instantaneous_corner_velocity default (mm/s)
KLIPPER_INSTANT_CORNER_V = 1.0
#: PrusaSlicer GCodeProcessor::TimeProcessor::Planner: window of blocks planned at once, blocks kept
PRUSA_REFRESH_THRESHOLD = 256
PRUSA_QUEUE_SIZE = 64


class EstimateError(UserError, ValueError):
    """A bad limits table, flavour or planner name, or an unreadable G-code file."""


# --------------------------------------------------------------------------------------------
# machine limits


def _vec4(value, name: str) -> tuple[float, float, float, float]:
    try:
        items = [float(v) for v in value]
    except TypeError:
        raise EstimateError(f"limits.{name}: expected a list of 4 numbers [X, Y, Z, E], got {value!r}") from None
    if len(items) != 4:
        raise EstimateError(f"limits.{name}: expected 4 numbers [X, Y, Z, E], got {len(items)}")
    if any(not math.isfinite(v) or v < 0 for v in items):
        raise EstimateError(f"limits.{name}: values must be finite and >= 0, got {items}")
    return tuple(items)  # type: ignore[return-value]


@dataclass(frozen=True)
class MachineLimits:
    """Printer kinematic limits (the profile's ``[limits]`` table); defaults are PrusaSlicer's MK3S.

    Vectors are ``(X, Y, Z, E)``. A 0 in ``max_feedrate`` / ``max_acceleration`` means "no limit".
    ``junction_deviation > 0`` selects Marlin 2 junction deviation instead of classic jerk; the
    ``klipper`` flavour always uses ``square_corner_velocity`` (and reads ``max_feedrate[0]`` as
    Klipper's ``max_velocity``). ``minimum_cruise_ratio`` is Klipper's (0.5 by default) and is not a
    key of the profile table.
    """

    max_feedrate: tuple[float, float, float, float] = (200.0, 200.0, 12.0, 120.0)
    max_acceleration: tuple[float, float, float, float] = (1000.0, 1000.0, 200.0, 5000.0)
    print_acceleration: float = 1250.0
    retract_acceleration: float = 1250.0
    travel_acceleration: float = 1250.0
    jerk: tuple[float, float, float, float] = (8.0, 8.0, 0.4, 1.5)
    junction_deviation: float = 0.0
    square_corner_velocity: float = 5.0
    minimum_feedrate: float = 0.0
    minimum_travel_feedrate: float = 0.0
    heatup_rate_hotend: float = 2.0
    heatup_rate_bed: float = 0.5
    minimum_cruise_ratio: float = 0.5

    _VECTORS = ("max_feedrate", "max_acceleration", "jerk")

    @classmethod
    def from_mapping(cls, limits: Mapping) -> "MachineLimits":
        """Build from a profile's ``[limits]`` table (or a whole profile holding one).

        Missing keys keep the MK3S defaults; keys for the G-code writer only (``emit_limits``)
        are ignored; an unknown key or a bad value raises EstimateError (a UserError and a
        ValueError) naming it.
        """
        if not isinstance(limits, Mapping):
            raise EstimateError(f"limits: expected a table of key = value, got {type(limits).__name__}")
        if "limits" in limits and isinstance(limits["limits"], Mapping):
            limits = limits["limits"]
        known = {f.name for f in fields(cls)}
        kwargs = {}
        for key, value in limits.items():
            if key in _WRITER_ONLY_KEYS:
                continue
            if key not in known:
                raise EstimateError(f"limits.{key}: unknown key; known keys are {', '.join(sorted(known))}")
            if key in cls._VECTORS:
                kwargs[key] = _vec4(value, key)
            else:
                try:
                    number = float(value)
                except (TypeError, ValueError):
                    raise EstimateError(f"limits.{key}: expected a number, got {value!r}") from None
                if not math.isfinite(number) or number < 0:
                    raise EstimateError(f"limits.{key}: must be finite and >= 0, got {number}")
                kwargs[key] = number
        out = cls(**kwargs)
        if out.minimum_cruise_ratio >= 1:
            raise EstimateError("limits.minimum_cruise_ratio: must be below 1")
        return out

    def as_mapping(self) -> dict:
        """The profile-table form (lists for vectors)."""
        out = {}
        for f in fields(self):
            value = getattr(self, f.name)
            out[f.name] = list(value) if isinstance(value, tuple) else value
        return out


#: keys of the profile's [limits] table that only the G-code writer reads
_WRITER_ONLY_KEYS = frozenset({"emit_limits"})


# layout of one limit set as a flat float vector (one row per M201/M203/M204/M205 state)
_L_FEED = slice(0, 4)
_L_ACC = slice(4, 8)
_L_PRINT, _L_RETRACT, _L_TRAVEL = 8, 9, 10
_L_JERK = slice(11, 15)
_L_JD, _L_SCV, _L_MINF, _L_MINT, _L_MCR = 15, 16, 17, 18, 19
_L_SIZE = 20


def _limits_row(lim: MachineLimits) -> list[float]:
    row = [0.0] * _L_SIZE
    row[_L_FEED] = lim.max_feedrate
    row[_L_ACC] = lim.max_acceleration
    row[_L_PRINT] = lim.print_acceleration
    row[_L_RETRACT] = lim.retract_acceleration
    row[_L_TRAVEL] = lim.travel_acceleration
    row[_L_JERK] = lim.jerk
    row[_L_JD] = lim.junction_deviation
    row[_L_SCV] = lim.square_corner_velocity
    row[_L_MINF] = lim.minimum_feedrate
    row[_L_MINT] = lim.minimum_travel_feedrate
    row[_L_MCR] = lim.minimum_cruise_ratio
    return row


def _row_limits(row: Sequence[float], base: MachineLimits) -> MachineLimits:
    return replace(
        base,
        max_feedrate=tuple(row[_L_FEED]),
        max_acceleration=tuple(row[_L_ACC]),
        print_acceleration=row[_L_PRINT],
        retract_acceleration=row[_L_RETRACT],
        travel_acceleration=row[_L_TRAVEL],
        jerk=tuple(row[_L_JERK]),
        junction_deviation=row[_L_JD],
        square_corner_velocity=row[_L_SCV],
        minimum_feedrate=row[_L_MINF],
        minimum_travel_feedrate=row[_L_MINT],
        minimum_cruise_ratio=row[_L_MCR],
    )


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


# --------------------------------------------------------------------------------------------
# parsing

_WORD_RE = re.compile(r"([A-Za-z])\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)")
_COMPACT_RE = re.compile(r"(?<=[0-9.])(?=[A-Za-z])")
_COMPACT_CMD_RE = re.compile(r"[GgMmTt]\d+[A-Za-z]")
_KLIPPER_ARG_RE = re.compile(r"([A-Za-z_]+)\s*=\s*(\S+)")
_AXIS = {"X": 0, "Y": 1, "Z": 2, "E": 3, "x": 0, "y": 1, "z": 2, "e": 3}

# move record columns
_M_X, _M_Y, _M_Z, _M_E, _M_F, _M_LIM, _M_TYPE, _M_LC, _M_LCURA, _M_STOP, _M_WIPE, _M_LINE, _M_FLUSH = range(13)


def _words(code: str) -> dict[str, float]:
    """Letter → value for one G-code line without its comment (tolerates "G1X1Y2")."""
    out = {}
    parts = code.split()
    ok = True
    for w in parts[1:]:
        try:
            out[w[0].upper()] = float(w[1:])
        except (ValueError, IndexError):
            ok = False
            break
    if ok:
        return out
    out = {}
    for letter, value in _WORD_RE.findall(code):
        out[letter.upper()] = float(value)
    out.pop(code.lstrip()[:1].upper(), None)
    return out


@dataclass
class _Parsed:
    rec: np.ndarray  # (N, 13) move records (columns _M_*)
    start: np.ndarray  # (4,) machine position before the first move
    limit_rows: np.ndarray  # (K, _L_SIZE)
    type_names: list[str]
    events: list[tuple]  # (move_index, kind, heater, value, wait_mode, type_id, lc, lcura)
    limits_from_gcode: bool
    warnings: list[str]


def _split_lines(text_or_lines) -> Iterable[str]:
    if isinstance(text_or_lines, bytes):
        text_or_lines = text_or_lines.decode("utf-8", errors="replace")
    if isinstance(text_or_lines, str):
        return text_or_lines.splitlines()
    return text_or_lines


@dataclass(frozen=True, eq=False)
class MoveBlock:
    """`lines` consecutive ``G1 X.. Y.. E..`` lines (no Z word; an F word on the first line only)
    given as the numbers their text reads as, so the estimator need not parse them.

    Attributes:
        targets: (lines, 4) float64 X, Y, Z, E of each line, mm: X, Y and E exactly the floats of
            the line's words (logical coordinates; E absolute or relative, as the file's M82 / M83
            has it), Z the current logical Z (constant: the lines carry no Z word).
        feed: the F of the lines, mm/min: the first line's F word, else the one in force.
        sets_feed: the first line carries that F word.
        lines: number of G-code lines (= len(targets)).
        text: the lines themselves, each '\\n'-terminated (read instead of the numbers when the
            file is in relative XYZ (G91) or inch (G20) mode there).
    """

    targets: np.ndarray
    feed: float
    sets_feed: bool
    lines: int
    text: str


class GcodeItems(tuple):
    """A G-code program in print order as text chunks (str, whole lines) and MoveBlocks.

    estimate_gcode reads the chunks line by line and takes each block's numbers as they are;
    the estimate is the one of the text (`text()`).
    """

    __slots__ = ()

    def text(self) -> str:
        """The G-code text the items stand for."""
        return "".join(item.text if isinstance(item, MoveBlock) else item for item in self)


def _item_lines(items: GcodeItems, as_text: list) -> Iterator[tuple[int, str | MoveBlock]]:
    """(0-based line number, line) of a GcodeItems, a MoveBlock as one entry spanning its lines.

    When the parser appends the block it was just given to `as_text` (a state its numbers do not
    stand for), the block's text lines follow instead.
    """
    n = 0
    for item in items:
        if item.__class__ is MoveBlock:
            yield n, item
            if not as_text:
                n += item.lines
                continue
            as_text.clear()
            item = item.text
        for raw in item.splitlines():
            yield n, raw
            n += 1


def _block_records(block: MoveBlock, pos: list[float], off: list[float], rel_e: bool, line_no: int, state: tuple) -> np.ndarray:
    """Move records (m, 13) of the lines of `block` that the per-line loop keeps, as it makes them.

    X, Y, Z, E are machine coordinates (word + G92 offset `off`; relative E summed line by line
    from `pos`, the (4,) machine position before the block); a line that moves nothing (all four
    equal to the previous ones) is dropped. `state` = (F mm/s, limit id, type id, ;LAYER_CHANGE
    count, ;LAYER: count, stop, wiping, flush): stop and flush go to the first record only.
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
    rec[:, _M_F:] = (feed, lim_id, type_id, n_lc, n_cura, 0.0, wiping, 0.0, 0.0)
    rows = np.arange(k)
    dup = (m[1:] == m[:-1]).all(axis=1)  # line i + 1 moves nothing
    if m[0].tolist() == pos or dup.any():
        rows = np.flatnonzero(~np.concatenate(([m[0].tolist() == pos], dup)))
        rec = rec[rows]
    rec[:, _M_LINE] = rows + line_no
    if len(rec):
        rec[0, _M_STOP] = stop
        rec[0, _M_FLUSH] = flush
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


def _parse(text_or_lines, limits: MachineLimits, flavor: str, planner: str) -> _Parsed:  # noqa: C901
    prusa = planner == "prusaslicer"
    klipper = flavor == "klipper" and not prusa  # PrusaSlicer reads every flavour the Marlin way
    lim = _limits_row(limits)
    limit_rows = [list(lim)]
    lim_id = 0
    lim_dirty = False
    limits_from_gcode = False
    accel_caps = None  # PrusaSlicer clamps M204 values to its config's accelerations

    pos = [0.0, 0.0, 0.0, 0.0]  # machine coordinates
    off = [0.0, 0.0, 0.0, 0.0]  # machine = logical + off (G92)
    rel_xyz = False
    rel_e = False
    scale = 1.0  # G20 inches
    feed = 0.0 if prusa else DEFAULT_FEEDRATE
    feed_mult = 1.0
    type_names: list[str] = []
    type_ids: dict[str, int] = {}
    type_id = -1
    n_lc = 0
    n_cura = 0
    stop = 1.0  # the first move starts from rest
    flush = 1.0  # PrusaSlicer: its planner queue was flushed before this move
    wiping = 0.0
    events: list[tuple] = []
    warnings: list[str] = []
    recs: list[tuple] = []
    append = recs.append
    blocks: list[tuple[int, np.ndarray]] = []  # (len(recs) before it, records) of each MoveBlock
    n_blk = 0  # records from MoveBlocks so far: the records are len(recs) + n_blk
    as_text: list = []
    saved_pos = None
    tool = 0

    def heater_name(words, key="T"):
        if key in words:
            return f"E{int(words[key])}"
        return f"E{tool}"

    if isinstance(text_or_lines, GcodeItems):
        source = _item_lines(text_or_lines, as_text)
    else:
        source = enumerate(_split_lines(text_or_lines))
    move_block = MoveBlock
    for line_no, raw in source:
        if raw.__class__ is move_block:
            if rel_xyz or scale != 1.0:  # G91 / G20: its numbers are not what its words mean here
                as_text.append(raw)
                continue
            if raw.sets_feed:
                feed = raw.feed * feed_mult / 60.0
            next_lim = len(limit_rows) if lim_dirty else lim_id  # the limit row a record would get
            state = (feed, next_lim, type_id, n_lc, n_cura, stop, wiping, flush)
            moves = _block_records(raw, pos, off, rel_e, line_no, state)
            if len(moves):
                if lim_dirty:
                    limit_rows.append(list(lim))
                    lim_id = len(limit_rows) - 1
                    lim_dirty = False
                blocks.append((len(recs), moves))
                n_blk += len(moves)
                stop = 0.0
                flush = 0.0
                pos = moves[-1, :4].tolist()
            continue
        semi = raw.find(";")
        if semi >= 0:
            comment = raw[semi + 1 :]
            code = raw[:semi]
            if not code.strip():
                # comment-only line: tags
                c = comment.strip()
                if c.startswith("TYPE:"):
                    name = c[5:].strip()
                    type_id = type_ids.get(name, -1)
                    if type_id < 0:
                        type_id = type_ids[name] = len(type_names)
                        type_names.append(name)
                elif c == "LAYER_CHANGE":
                    n_lc += 1
                elif c.startswith("LAYER:"):
                    n_cura += 1
                elif c == "WIPE_START":
                    wiping = 1.0
                elif c == "WIPE_END":
                    wiping = 0.0
                continue
        else:
            code = raw
        parts = code.split()
        if not parts:
            continue
        cmd = parts[0]
        if cmd[0] in "Nn" and cmd[1:].isdigit():  # line numbers
            if len(parts) == 1:
                continue
            parts = parts[1:]
            code = " ".join(parts)
            cmd = parts[0]
        if len(cmd) > 3 and _COMPACT_CMD_RE.match(cmd):  # "G1X10Y20": no spaces between words
            code = _COMPACT_RE.sub(" ", code)
            parts = code.split()
            cmd = parts[0]
        if cmd in ("G1", "G0", "G01", "G00", "g1", "g0"):
            # hot path: linear move
            tx, ty, tz, te = pos
            try:
                for w in parts[1:]:
                    k = w[0]
                    if k == "F" or k == "f":
                        feed = float(w[1:]) * feed_mult / 60.0
                        continue
                    a = _AXIS[k]
                    v = float(w[1:]) * scale
                    if a == 0:
                        tx = (pos[0] + v) if rel_xyz else (v + off[0])
                    elif a == 1:
                        ty = (pos[1] + v) if rel_xyz else (v + off[1])
                    elif a == 2:
                        tz = (pos[2] + v) if rel_xyz else (v + off[2])
                    else:
                        te = (pos[3] + v) if (rel_xyz or rel_e) else (v + off[3])
            except (KeyError, ValueError, IndexError):
                words = _words(code)
                tx, ty, tz, te = pos
                if "F" in words:
                    feed = words["F"] * feed_mult / 60.0
                for k, a in (("X", 0), ("Y", 1), ("Z", 2), ("E", 3)):
                    if k in words:
                        v = words[k] * scale
                        rel = rel_xyz or (a == 3 and rel_e)
                        t = (pos[a] + v) if rel else (v + off[a])
                        if a == 0:
                            tx = t
                        elif a == 1:
                            ty = t
                        elif a == 2:
                            tz = t
                        else:
                            te = t
            if tx == pos[0] and ty == pos[1] and tz == pos[2] and te == pos[3]:
                continue
            if lim_dirty:
                limit_rows.append(list(lim))
                lim_id = len(limit_rows) - 1
                lim_dirty = False
            append((tx, ty, tz, te, feed, lim_id, type_id, n_lc, n_cura, stop, wiping, line_no, flush))
            stop = 0.0
            flush = 0.0
            pos = [tx, ty, tz, te]
            continue

        cu = cmd.upper()
        if cu in ("G2", "G3", "G02", "G03"):
            words = _words(code)
            if "F" in words:
                feed = words["F"] * feed_mult / 60.0
            target = list(pos)
            for k, a in (("X", 0), ("Y", 1), ("Z", 2), ("E", 3)):
                if k in words:
                    v = words[k] * scale
                    rel = rel_xyz or (a == 3 and rel_e)
                    target[a] = (pos[a] + v) if rel else (v + off[a])
            pts = arc_points(pos, target, words, scale, cu in ("G2", "G02"), feed)
            if lim_dirty:
                limit_rows.append(list(lim))
                lim_id = len(limit_rows) - 1
                lim_dirty = False
            for p in pts:
                append((p[0], p[1], p[2], p[3], feed, lim_id, type_id, n_lc, n_cura, stop, wiping, line_no, flush))
                stop = 0.0
                flush = 0.0
            pos = list(target)
            continue
        if cu == "G92":
            words = _words(code)
            for k, a in (("X", 0), ("Y", 1), ("Z", 2), ("E", 3)):
                if k in words:
                    off[a] = pos[a] - words[k] * scale
            if not words:
                off = list(pos)
            if "E" not in words:
                flush = 1.0  # PrusaSlicer simulates st_synchronize here
            continue
        if cu == "G90":
            rel_xyz = False
            continue
        if cu == "G91":
            rel_xyz = True
            continue
        if cu == "M82":
            rel_e = False
            continue
        if cu == "M83":
            rel_e = True
            continue
        if cu == "G20":
            scale = 25.4
            continue
        if cu == "G21":
            scale = 1.0
            continue
        if cu == "G28":
            # homing: PrusaSlicer's convention, a move to 0 on the named axes at the current feed
            words = _words(code)
            axes = [a for k, a in (("X", 0), ("Y", 1), ("Z", 2)) if k in words] or [0, 1, 2]
            target = list(pos)
            for a in axes:
                target[a] = 0.0
                off[a] = 0.0
            if target != pos and feed > 0:
                if lim_dirty:
                    limit_rows.append(list(lim))
                    lim_id = len(limit_rows) - 1
                    lim_dirty = False
                append((target[0], target[1], target[2], target[3], feed, lim_id, type_id, n_lc, n_cura, stop, wiping, line_no, flush))
                flush = 0.0
            pos = target
            stop = 1.0
            continue
        if cu == "G4":
            words = _words(code)
            seconds = words.get("P", 0.0) / 1000.0 + words.get("S", 0.0)
            events.append((len(recs) + n_blk, "dwell", "", seconds, "", type_id, n_lc, n_cura))
            stop = 1.0
            continue
        if cu in ("M104", "M109", "M140", "M190"):
            words = _words(code)
            bed = cu in ("M140", "M190")
            heater = "BED" if bed else heater_name(words)
            wait = cu in ("M109", "M190")
            if wait and "R" in words:
                target, mode = words["R"], "both"
            elif "S" in words:
                target, mode = words["S"], ("both" if klipper else "heat")
            else:
                if wait:
                    target, mode = None, "heat"
                else:
                    continue
            events.append((len(recs) + n_blk, "wait" if wait else "set", heater, target, mode, type_id, n_lc, n_cura))
            if wait:
                stop = 1.0
            continue
        if cu == "M400":
            stop = 1.0
            continue
        if cu in ("M0", "M1"):
            stop = 1.0
            flush = 1.0
            continue
        if cu == "M220":
            words = _words(code)
            if "S" in words:
                feed = feed / feed_mult * (words["S"] / 100.0) if feed_mult > 0 else feed
                feed_mult = words["S"] / 100.0
            continue
        if cu in ("M201", "M203", "M205") and not klipper:
            words = _words(code)
            if not words:
                continue
            limits_from_gcode = True
            lim_dirty = True
            if cu == "M201":
                for k, a in (("X", 0), ("Y", 1), ("Z", 2), ("E", 3)):
                    if k in words:
                        lim[_L_ACC.start + a] = words[k] * scale
            elif cu == "M203":
                for k, a in (("X", 0), ("Y", 1), ("Z", 2), ("E", 3)):
                    if k in words:
                        lim[_L_FEED.start + a] = words[k] * scale
            else:
                if "X" in words:
                    lim[_L_JERK.start + 0] = words["X"]
                    if prusa:
                        lim[_L_JERK.start + 1] = words["X"]
                if "Y" in words:
                    lim[_L_JERK.start + 1] = words["Y"]
                if "Z" in words:
                    lim[_L_JERK.start + 2] = words["Z"]
                if "E" in words:
                    lim[_L_JERK.start + 3] = words["E"]
                if "S" in words:
                    lim[_L_MINF] = words["S"]
                if "T" in words:
                    lim[_L_MINT] = words["T"]
                if "J" in words and not prusa:
                    lim[_L_JD] = words["J"]
            continue
        if cu == "M204":
            words = _words(code)
            if not words:
                continue
            limits_from_gcode = True
            lim_dirty = True
            if prusa and accel_caps is None and not recs and not n_blk:
                # the header's M204 is PrusaSlicer's machine_max_acceleration_* (set_acceleration clamps to it)
                accel_caps = (words.get("P", words.get("S", 0.0)), words.get("R", 0.0), words.get("T", 0.0))
            caps = accel_caps if prusa and accel_caps is not None else (0.0, 0.0, 0.0)

            def cap(value, i):
                return min(value, caps[i]) if caps[i] > 0 else value

            if klipper:
                if "S" in words:
                    lim[_L_PRINT] = lim[_L_TRAVEL] = lim[_L_RETRACT] = words["S"]
                elif "P" in words and "T" in words:
                    lim[_L_PRINT] = lim[_L_TRAVEL] = lim[_L_RETRACT] = min(words["P"], words["T"])
            elif prusa or flavor == "marlin":
                if "S" in words:
                    lim[_L_PRINT] = cap(words["S"], 0)
                    lim[_L_TRAVEL] = cap(words["S"], 2)
                    if "T" in words:
                        lim[_L_RETRACT] = cap(words["T"], 1)
                else:
                    if "P" in words:
                        lim[_L_PRINT] = cap(words["P"], 0)
                    if "R" in words:
                        lim[_L_RETRACT] = cap(words["R"], 1)
                    if "T" in words:
                        lim[_L_TRAVEL] = cap(words["T"], 2)
            else:  # Marlin 2: S = print and travel, then P / R / T
                if "S" in words:
                    lim[_L_PRINT] = lim[_L_TRAVEL] = words["S"]
                if "P" in words:
                    lim[_L_PRINT] = words["P"]
                if "R" in words:
                    lim[_L_RETRACT] = words["R"]
                if "T" in words:
                    lim[_L_TRAVEL] = words["T"]
            continue
        if cu == "M221":
            continue
        if cu == "G60":
            saved_pos = list(pos)
            continue
        if cu == "G61" and saved_pos is not None:
            words = _words(code)
            target = list(pos)
            for k, a in (("X", 0), ("Y", 1), ("Z", 2), ("E", 3)):
                if k in words or not any(k2 in words for k2 in "XYZE"):
                    target[a] = saved_pos[a]
            if "F" in words:
                feed = words["F"] * feed_mult / 60.0
            if target != pos:
                append((target[0], target[1], target[2], target[3], feed, lim_id, type_id, n_lc, n_cura, stop, wiping, line_no, flush))
                stop = 0.0
                flush = 0.0
                pos = target
            continue
        if cu[0] == "T" and cu[1:].isdigit():
            new_tool = int(cu[1:])
            if new_tool != tool:
                flush = 1.0
                tool = new_tool
            continue
        if cu == "SET_VELOCITY_LIMIT":
            args = {k.upper(): v for k, v in _KLIPPER_ARG_RE.findall(code)}
            try:
                if "VELOCITY" in args:
                    lim[_L_FEED.start] = lim[_L_FEED.start + 1] = float(args["VELOCITY"])
                if "ACCEL" in args:
                    lim[_L_PRINT] = lim[_L_TRAVEL] = lim[_L_RETRACT] = float(args["ACCEL"])
                if "SQUARE_CORNER_VELOCITY" in args:
                    lim[_L_SCV] = float(args["SQUARE_CORNER_VELOCITY"])
                if "MINIMUM_CRUISE_RATIO" in args:
                    lim[_L_MCR] = min(0.99, float(args["MINIMUM_CRUISE_RATIO"]))
                if "ACCEL_TO_DECEL" in args and float(lim[_L_PRINT]) > 0:
                    lim[_L_MCR] = min(0.99, max(0.0, 1.0 - float(args["ACCEL_TO_DECEL"]) / lim[_L_PRINT]))
            except ValueError:
                warnings.append(f"line {line_no + 1}: ignored unreadable {code.strip()!r}")
                continue
            limits_from_gcode = True
            lim_dirty = True
            continue
        if cu in ("SET_HEATER_TEMPERATURE", "TEMPERATURE_WAIT"):
            args = {k.upper(): v for k, v in _KLIPPER_ARG_RE.findall(code)}
            name = args.get("HEATER", args.get("SENSOR", "extruder")).lower()
            heater = "BED" if "bed" in name else (f"E{name[8:]}" if name.startswith("extruder") and name[8:].isdigit() else "E0")
            try:
                if cu == "SET_HEATER_TEMPERATURE":
                    events.append((len(recs) + n_blk, "set", heater, float(args.get("TARGET", 0.0)), "", type_id, n_lc, n_cura))
                elif "MINIMUM" in args:
                    events.append((len(recs) + n_blk, "wait", heater, float(args["MINIMUM"]), "heat", type_id, n_lc, n_cura))
                    stop = 1.0
            except ValueError:
                warnings.append(f"line {line_no + 1}: ignored unreadable {code.strip()!r}")
            continue
        # anything else (M106, M107, M84, M73, G29, macros...) takes no modelled time

    rec = _interleave(recs, blocks)
    start = np.zeros(4)
    return _Parsed(
        rec=rec,
        start=start,
        limit_rows=np.array(limit_rows, dtype=np.float64),
        type_names=type_names,
        events=events,
        limits_from_gcode=limits_from_gcode,
        warnings=warnings,
    )


def arc_points(pos, target, words, scale, clockwise, feed) -> list[list[float]]:
    """End points of the straight segments a Marlin 2 firmware cuts a G2/G3 arc into.

    pos, target: (4,) X, Y, Z, E before and after the arc (machine coordinates, mm); words: the
    line's letters (I, J centre offsets from the start, or R); scale: mm per unit (G20: 25.4);
    feed: mm/s (0: the default). Returns the segment end points [x, y, z, e], target last; Z and
    E run linearly along the arc.
    """
    sx, sy = pos[0], pos[1]
    ex, ey = target[0], target[1]
    if "R" in words:
        r = words["R"] * scale
        dx, dy = ex - sx, ey - sy
        d = math.hypot(dx, dy)
        if d == 0 or r == 0:
            return [target]
        h2 = r * r - 0.25 * d * d
        h = math.sqrt(max(0.0, h2))
        # center on the side that makes a minor arc for r > 0 (Marlin's convention)
        sign = -1.0 if clockwise else 1.0
        if r < 0:
            sign = -sign
        mx, my = sx + 0.5 * dx, sy + 0.5 * dy
        cx, cy = mx - sign * h * dy / d, my + sign * h * dx / d
    else:
        cx, cy = sx + words.get("I", 0.0) * scale, sy + words.get("J", 0.0) * scale
    r0x, r0y = sx - cx, sy - cy
    r1x, r1y = ex - cx, ey - cy
    radius = math.hypot(r0x, r0y)
    if radius == 0:
        return [target]
    angle = math.atan2(r0x * r1y - r0y * r1x, r0x * r1x + r0y * r1y)
    if abs(ex - sx) < 1e-9 and abs(ey - sy) < 1e-9:
        angle = 2 * math.pi
    else:
        if angle < 0:
            angle += 2 * math.pi
        if clockwise:
            angle -= 2 * math.pi
    flat = radius * abs(angle)
    seg_mm = min(math.sqrt(8.0 * radius * 0.02), (feed if feed > 0 else DEFAULT_FEEDRATE) / 50.0)
    seg_mm = min(max(seg_mm, 0.1), 2.0)
    n = max(int(flat / seg_mm + 0.8), 1)
    out = []
    for i in range(1, n):
        t = i / n
        th = angle * t
        c, s = math.cos(th), math.sin(th)
        out.append([cx + r0x * c - r0y * s, cy + r0x * s + r0y * c, pos[2] + (target[2] - pos[2]) * t, pos[3] + (target[3] - pos[3]) * t])
    out.append(list(target))
    return out


# --------------------------------------------------------------------------------------------
# kinematics (vectorised over moves)


@dataclass
class _Blocks:
    """Per planned block arrays, (N,) unless noted."""

    delta: np.ndarray  # (N, 4)
    length: np.ndarray  # XYZ length, or |E| for E-only moves
    cruise: np.ndarray  # nominal speed after per-axis caps
    accel: np.ndarray
    max_entry: np.ndarray  # largest speed at the start junction (stop rules applied)
    safe: np.ndarray  # classic-jerk safe speed (start from / stop to rest)
    stop: np.ndarray  # bool: the planner is empty before this block
    kind: np.ndarray  # int: 0 extrude, 1 travel, 2 retract (E only), 3 wipe
    feed: np.ndarray  # requested feed (after minimum feedrate)


KIND_NAMES = ("extrude", "travel", "retract", "wipe")


def _kinematics(p: _Parsed, flavor: str, planner: str) -> tuple[_Blocks, np.ndarray]:
    """Per-move speeds, accelerations and junction limits. Returns the blocks and the indices of
    the kept records (records that move nothing are dropped).

    Per-axis quantities are (4, N) arrays, one contiguous row per axis (X, Y, Z, E)."""
    rec = p.rec
    pts = np.vstack([p.start[None, :], rec[:, :4]])
    delta_all = np.diff(pts, axis=0)
    lxyz_all = np.sqrt(np.einsum("ij,ij->i", delta_all[:, :3], delta_all[:, :3]))
    length_all = np.where(lxyz_all > 0, lxyz_all, np.abs(delta_all[:, 3]))
    keep = np.flatnonzero(length_all > 0)
    if len(keep) == len(rec):  # (what the parser gives: it drops moves that go nowhere)
        kept, d, lxyz, L = rec, delta_all, lxyz_all, length_all
        stop = rec[:, _M_STOP] > 0
        flush = rec[:, _M_FLUSH] > 0
    else:
        kept, d, lxyz, L = rec[keep], delta_all[keep], lxyz_all[keep], length_all[keep]
        # a stop / flush requested before a dropped record applies to the next kept one
        stop_cs = np.concatenate([[0.0], np.cumsum(rec[:, _M_STOP])])
        flush_cs = np.concatenate([[0.0], np.cumsum(rec[:, _M_FLUSH])])
        prev_keep = np.concatenate([[-1], keep[:-1]])
        stop = (stop_cs[keep + 1] - stop_cs[prev_keep + 1]) > 0
        flush = (flush_cs[keep + 1] - flush_cs[prev_keep + 1]) > 0

    n = len(keep)
    lim = _move_limits(p.limit_rows, kept[:, _M_LIM])
    maxf = lim[:, _L_FEED].T  # (4, N)
    maxa = lim[:, _L_ACC].T
    jerk = lim[:, _L_JERK].T
    d4 = np.ascontiguousarray(d.T)
    de = d4[3]
    xy_moves = (d4[0] != 0) | (d4[1] != 0)
    xyz_moves = lxyz > 0
    wipe = kept[:, _M_WIPE] > 0

    # move kinds (reporting) and the acceleration each one gets
    kind = np.zeros(n, dtype=np.int8)
    if planner == "prusaslicer":
        travel = ((de < 0) & xyz_moves) | ((de > 0) & ~xy_moves & (d4[2] != 0)) | ((de == 0) & xyz_moves)
        travel &= ~wipe
        kind[travel] = 1
        kind[~xyz_moves] = 2
        kind[wipe & xyz_moves] = 3
        acc = np.where(kind == 1, lim[:, _L_TRAVEL], np.where(kind == 2, lim[:, _L_RETRACT], lim[:, _L_PRINT]))
    else:
        kind[de == 0] = 1
        kind[~xyz_moves] = 2
        kind[(de < 0) & xyz_moves] = 3
        if flavor == "klipper":
            acc = lim[:, _L_PRINT].copy()  # Klipper: one acceleration for every move
        else:  # Marlin: no E steps -> travel, no XYZ steps -> retract, else print
            acc = np.where(de == 0, lim[:, _L_TRAVEL], np.where(~xyz_moves, lim[:, _L_RETRACT], lim[:, _L_PRINT]))

    # requested speed, minimum feedrates
    feed = kept[:, _M_F]
    feed = np.where(de == 0, np.maximum(feed, lim[:, _L_MINT]), np.maximum(feed, lim[:, _L_MINF]))
    ratio = np.abs(d4) / L  # (4, N) per-axis share of the path length
    with np.errstate(divide="ignore", invalid="ignore"):
        if flavor == "klipper" and planner != "prusaslicer":
            cruise = np.minimum(feed, np.where(maxf[0] > 0, maxf[0], np.inf))
            zr = ratio[2]
            cruise = np.where((zr > 0) & (maxf[2] > 0), np.minimum(cruise, maxf[2] / zr), cruise)
            acc = np.where((zr > 0) & (maxa[2] > 0), np.minimum(acc, maxa[2] / zr), acc)
            eonly = ~xyz_moves
            cruise = np.where(eonly & (maxf[3] > 0), np.minimum(cruise, maxf[3]), cruise)
            acc = np.where(eonly & (maxa[3] > 0), np.minimum(acc, maxa[3]), acc)
        else:
            factor = 1.0
            for ax in range(4):
                r, mf = ratio[ax], maxf[ax]
                factor = np.minimum(factor, np.where((r > 0) & (mf > 0), mf / (feed * r), np.inf))
            cruise = feed * factor
            if planner == "prusaslicer":
                # PrusaSlicer 2.4/2.5: an axis over its limit sets the move's acceleration to that
                # axis limit itself (not to limit / share, as Marlin does), axis by axis
                for ax in range(4):
                    acc = np.where(acc * ratio[ax] > maxa[ax], maxa[ax], acc)
            else:
                for ax in range(4):
                    r, ma = ratio[ax], maxa[ax]
                    acc = np.minimum(acc, np.where((r > 0) & (ma > 0), ma / r, np.inf))
    acc = np.where(acc > 0, acc, 1e9)  # 0 acceleration: treat as instantaneous (PrusaSlicer: no ramps)

    vel = d4 * (cruise / L)  # (4, N) signed axis speeds at cruise

    # classic jerk safe speed: the speed the block may start from rest / stop to rest at
    safe = cruise
    with np.errstate(divide="ignore", invalid="ignore"):
        for ax in range(4):
            v, j = np.abs(vel[ax]), jerk[ax]
            limit = j if planner == "prusaslicer" else cruise * j / v
            safe = np.minimum(safe, np.where(v > j, limit, np.inf))

    prev_ok = np.zeros(n, dtype=bool)
    if planner == "prusaslicer":
        stop = flush.copy()
        stop[0] = True
    prev_ok[1:] = ~stop[1:]

    jd = lim[:, _L_JD]
    if flavor == "klipper" and planner != "prusaslicer":
        max_entry2 = _junction_scv(d, L, lxyz, cruise, acc, lim, prev_ok)
        safe_start = np.zeros(n)
    elif planner != "prusaslicer" and np.any(jd > 0):
        max_entry2 = _junction_jd(d, L, cruise, acc, maxa.T, jd, prev_ok)
        use_jerk = jd <= 0
        if np.any(use_jerk):
            mj2 = _junction_jerk(vel, cruise, feed, safe, jerk, prev_ok, planner) ** 2
            max_entry2 = np.where(use_jerk, mj2, max_entry2)
        safe_start = np.where(use_jerk, safe, 0.0)
    else:
        max_entry2 = _junction_jerk(vel, cruise, feed, safe, jerk, prev_ok, planner) ** 2
        safe_start = safe
    max_entry2 = np.where(prev_ok, max_entry2, safe_start**2)
    blocks = _Blocks(
        delta=d,
        length=L,
        cruise=cruise,
        accel=acc,
        max_entry=np.sqrt(max_entry2),
        safe=safe,
        stop=~prev_ok,
        kind=kind,
        feed=feed,
    )
    return blocks, keep


def _move_limits(limit_rows: np.ndarray, lim_ids: np.ndarray) -> np.ndarray:
    """(N, _L_SIZE) limit set of each move from its (N,) float limit ids; a read-only broadcast of
    one row when every move has the same set (the usual case: no copy)."""
    ids = lim_ids.astype(np.intp)
    if len(ids) and ids.min() == ids.max():
        return np.broadcast_to(limit_rows[ids[0]], (len(ids), limit_rows.shape[1]))
    return limit_rows[ids]


def _junction_jerk(vel, cruise, feed, safe, jerk, prev_ok, planner) -> np.ndarray:
    """Classic jerk junction speed between block i-1 and i (Marlin 2 / Prusa firmware rule,
    as PrusaSlicer's GCodeProcessor::process_G1 also computes it). Entry 0 is unused.

    vel, jerk: (4, N) signed axis speeds at cruise and jerk limits, mm/s; the others (N,)."""
    n = len(cruise)
    vmax = safe.copy()
    if n < 2:
        return vmax
    # PrusaSlicer compares the previous block's *requested* feed, Marlin its nominal speed
    prev_speed = feed[:-1] if planner == "prusaslicer" else cruise[:-1]
    cur = cruise[1:]
    ok = prev_ok[1:] & (prev_speed > 1e-4)
    prev_larger = prev_speed > cur
    with np.errstate(divide="ignore", invalid="ignore"):
        smaller = np.where(prev_larger, cur / prev_speed, 1.0)
    vj = np.where(prev_larger, cur, prev_speed)
    v_factor = np.ones(n - 1)
    limited = np.zeros(n - 1, dtype=bool)
    for a in range(4):
        # (v_factor is exactly 1 where no axis limited yet)
        v_exit = vel[a, :-1] * smaller * v_factor
        v_entry = vel[a, 1:] * v_factor
        coast_hi = (v_entry > 0) | (v_exit < 0)
        coast_lo = (v_entry < 0) | (v_exit > 0)
        j = np.where(
            v_exit > v_entry,
            np.where(coast_hi, v_exit - v_entry, np.maximum(v_exit, -v_entry)),
            np.where(coast_lo, v_entry - v_exit, np.maximum(-v_exit, v_entry)),
        )
        over = j > jerk[a, 1:]
        with np.errstate(divide="ignore", invalid="ignore"):
            v_factor = np.where(over, v_factor * jerk[a, 1:] / j, v_factor)
        limited |= over
    vj = np.where(limited, vj * v_factor, vj)
    # not coasting: the machine stops and starts anyway, better start the segment at its safe speed
    thr = vj * 0.99
    vj = np.where((safe[:-1] > thr) & (safe[1:] > thr), safe[1:], vj)
    vmax[1:] = np.where(ok, vj, safe[1:])
    return vmax


def _junction_jd(d, L, cruise, acc, maxa, jd, prev_ok) -> np.ndarray:
    """Marlin 2 junction deviation: squared junction speed between block i-1 and i."""
    n = len(L)
    out = np.zeros(n)
    if n < 2:
        return out
    # Marlin normalises the XYZE vector when the block extrudes (the E share is small)
    norm4 = np.sqrt(np.einsum("ij,ij->i", d, d))
    u = np.where((d[:, 3] != 0)[:, None], d / norm4[:, None], d / L[:, None])
    up, uc = u[:-1], u[1:]
    cos_t = -np.einsum("ij,ij->i", up, uc)
    reverse = cos_t > 0.999999
    cos_t = np.clip(cos_t, -0.999999, 1.0)  # (and no rounding above 1)
    ju = uc - up
    jn = np.sqrt(np.einsum("ij,ij->i", ju, ju))
    with np.errstate(divide="ignore", invalid="ignore"):
        ju = np.where(jn[:, None] > 0, np.abs(ju) / jn[:, None], 0.0)
        jacc = np.minimum(acc[1:], np.where((ju > 0) & (maxa[1:] > 0), maxa[1:] / ju, np.inf).min(axis=1))
    sin_d2 = np.sqrt(0.5 * (1.0 - cos_t))
    v2 = jacc * jd[1:] * sin_d2 / (1.0 - sin_d2)
    # small segments of a gentle curve: the speed an arc through them allows
    small = (L[1:] < 1.0) & (cos_t < -0.7071067812)
    theta = np.arccos(np.clip(-cos_t, -1.0, 1.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        limit = np.where(theta > 0, L[1:] * jacc / theta, np.inf)
    v2 = np.where(small, np.minimum(v2, limit), v2)
    v2 = np.where(reverse, MINIMUM_PLANNER_SPEED**2, v2)
    v2 = np.minimum(v2, np.minimum(cruise[1:] ** 2, cruise[:-1] ** 2))
    out[1:] = np.where(prev_ok[1:], v2, 0.0)
    return out


def _junction_scv(d, L, lxyz, cruise, acc, lim, prev_ok) -> np.ndarray:
    """Klipper toolhead.py Move.calc_junction: squared junction speed from square_corner_velocity."""
    n = len(L)
    out = np.zeros(n)
    if n < 2:
        return out
    scv = lim[:, _L_SCV]
    max_accel = np.maximum(lim[:, _L_PRINT], 1e-9)
    jdev = scv**2 * (math.sqrt(2.0) - 1.0) / max_accel
    r = d / L[:, None]  # axes_r (E share included)
    kin = lxyz > 0
    cos_t = -np.einsum("ij,ij->i", r[:-1, :3], r[1:, :3])
    straight_back = cos_t > 0.999999
    cos_t = np.clip(cos_t, -0.999999, 1.0)  # (and no rounding above 1)
    sin_d2 = np.sqrt(0.5 * (1.0 - cos_t))
    R = sin_d2 / (1.0 - sin_d2)
    tan_d2 = sin_d2 / np.sqrt(0.5 * (1.0 + cos_t))
    diff_e = np.abs(r[1:, 3] - r[:-1, 3])
    with np.errstate(divide="ignore"):
        ext_v2 = np.where(diff_e > 0, (KLIPPER_INSTANT_CORNER_V / diff_e) ** 2, np.inf)
    v2 = np.minimum.reduce(
        [
            R * jdev[1:] * acc[1:],
            R * jdev[:-1] * acc[:-1],
            0.5 * L[1:] * tan_d2 * acc[1:],
            0.5 * L[:-1] * tan_d2 * acc[:-1],
            ext_v2,
            cruise[1:] ** 2,
            cruise[:-1] ** 2,
        ]
    )
    v2 = np.where(straight_back | ~kin[1:] | ~kin[:-1], 0.0, v2)
    out[1:] = np.where(prev_ok[1:], v2, 0.0)
    return out


# --------------------------------------------------------------------------------------------
# look-ahead


def _plan_exact(max_entry2: np.ndarray, c: np.ndarray, stop: np.ndarray) -> np.ndarray:
    """Junction speeds² of the time-optimal plan (what the firmware's backward + forward passes
    converge to over the whole list): entry_i = min(max_entry2_i, what block i can still brake
    from, what the blocks before can reach).

    Args:
        max_entry2: (N,) largest squared speed at the start of each block.
        c: (N,) 2·a·L of each block (how much v² it can gain or shed).
        stop: (N,) bool, the planner is empty before block i (block i-1 ends at rest); block 0
            always starts a segment.
    Returns:
        (N, 2) squared (entry, exit) speed of each block.
    """
    n = len(c)
    if n == 0:
        return np.zeros((0, 2))
    stop = np.asarray(stop, dtype=bool).copy()
    stop[0] = True
    # node chain: the entries of one segment's blocks, then a rest node; then the next segment
    node_of_block = np.arange(n) + np.cumsum(stop) - 1
    n_nodes = n + int(stop.sum())
    is_block = np.zeros(n_nodes, dtype=bool)
    is_block[node_of_block] = True
    M = np.zeros(n_nodes)  # rest nodes: speed 0
    M[node_of_block] = max_entry2
    link_rev = np.zeros(n_nodes)  # v² a link from node k to k+1 can shed (backward) ...
    link_rev[node_of_block] = c
    link_fwd = link_rev.copy()  # ... or gain (forward)
    # out of a rest node the next segment may start at its own start speed (classic jerk)
    rest = np.flatnonzero(~is_block)[:-1]
    link_fwd[rest] = M[rest + 1]
    # backward: y_k = min(M_k, y_{k+1} + link_k)  =>  y_k = min_{j>=k}(M_j + S_j) - S_k
    S = np.concatenate([[0.0], np.cumsum(link_rev[:-1])])
    y = np.minimum.accumulate((M + S)[::-1])[::-1] - S
    # forward: z_{k+1} = min(y_{k+1}, z_k + link_k)  =>  z_k = Sf_k + min_{j<=k}(y_j - Sf_j)
    # (a rest node, at 0, is a barrier neither running minimum can cross)
    Sf = np.concatenate([[0.0], np.cumsum(link_fwd[:-1])])
    z = Sf + np.minimum.accumulate(y - Sf)
    # no junction exceeds its own limit; clamping also removes the prefix sums' rounding noise
    # where the limit is 0 (rest nodes, starts from rest)
    z = np.clip(z, 0.0, M)
    return np.stack([z[node_of_block], z[node_of_block + 1]], axis=1)


def _trapezoid_times(L, v0, vc, v1, a) -> tuple[np.ndarray, np.ndarray]:
    """Seconds of trapezoidal (or triangular) moves, and their (entry, peak, exit) speeds (N, 3).

    A plan that cannot be met (exit out of reach of the entry) is handled as PrusaSlicer does:
    accelerate or brake over the whole length, ending at whatever speed that gives."""
    v0 = np.minimum(v0, vc)
    v1 = np.minimum(v1, vc)
    acc_d = np.maximum(0.0, (vc * vc - v0 * v0) / (2.0 * a))
    dec_d = np.maximum(0.0, (vc * vc - v1 * v1) / (2.0 * a))
    cruise_d = L - acc_d - dec_d
    tri = cruise_d < 0
    acc_d = np.where(tri, np.clip((2.0 * a * L - v0 * v0 + v1 * v1) / (4.0 * a), 0.0, L), acc_d)
    cruise_d = np.where(tri, 0.0, cruise_d)
    peak = np.where(tri, np.sqrt(np.maximum(0.0, v0 * v0 + 2.0 * a * acc_d)), vc)
    dec_len = np.maximum(0.0, L - acc_d - cruise_d)
    end2 = peak * peak - 2.0 * a * dec_len
    # a plan that brakes to v1 ends at v1 exactly (no sqrt of rounding noise); one that cannot
    # reach v1 (PrusaSlicer's plans can ask for that) ends where braking or accelerating got it
    v_end = np.where(np.abs(end2 - v1 * v1) <= 1e-9 * peak * peak, v1, np.sqrt(np.maximum(0.0, end2)))
    with np.errstate(divide="ignore", invalid="ignore"):
        t_cruise = np.where(peak > 0, cruise_d / peak, 0.0)
    return (peak - v0) / a + t_cruise + (peak - v_end) / a, np.stack([v0, peak, v_end], axis=1)


def _plan_prusaslicer(b: _Blocks, flush: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """PrusaSlicer 2.5 GCodeProcessor normal mode, block by block.

    Returns (entry, exit, processed) per block: the speeds its trapezoid was last computed with,
    and whether the block was ever timed (a lone block at the very end is not).
    """
    n = len(b.length)
    L = b.length.tolist()
    a = b.accel.tolist()
    cruise = b.cruise
    safe = b.safe.tolist()
    maxe = b.max_entry.tolist()
    # block creation: entry = min(vmax_junction, v_allowable), nominal_length flag
    v_allow = np.sqrt(b.safe**2 + 2.0 * b.accel * b.length)
    ent = np.minimum(b.max_entry, v_allow).tolist()
    nominal = (cruise <= v_allow).tolist()
    used_en = [0.0] * n
    used_ex = [0.0] * n
    done = [False] * n
    rec = [True] * n
    sqrt = math.sqrt

    def window(s: int, e: int, keep: int) -> None:
        if e - s < 2:
            return
        # forward pass (PrusaSlicer 2.5 runs it before the reverse pass)
        for i in range(s, e - 1):
            if not nominal[i] and ent[i] < ent[i + 1]:
                v = sqrt(ent[i] * ent[i] + 2.0 * a[i] * L[i])
                if v < ent[i + 1]:
                    ent[i + 1] = v
                    rec[i + 1] = True
        # reverse pass
        for i in range(e - 1, s, -1):
            j = i - 1
            if ent[j] != maxe[j]:
                if not nominal[j] and maxe[j] > ent[i]:
                    v = sqrt(ent[i] * ent[i] + 2.0 * a[j] * L[j])
                    ent[j] = v if v < maxe[j] else maxe[j]
                else:
                    ent[j] = maxe[j]
                rec[j] = True
        for i in range(s, e - 1):
            if rec[i] or rec[i + 1]:
                used_en[i] = ent[i]
                used_ex[i] = ent[i + 1]
                rec[i] = False
        used_en[e - 1] = ent[e - 1]
        used_ex[e - 1] = safe[e - 1]
        rec[e - 1] = False
        for i in range(s, e - keep):
            done[i] = True

    s = 0
    for i in range(n):
        if i > 0 and flush[i]:
            if i - s >= 2:
                window(s, i, 0)
                s = i
        if i + 1 - s > PRUSA_REFRESH_THRESHOLD:
            window(s, i + 1, PRUSA_QUEUE_SIZE)
            s = i + 1 - PRUSA_QUEUE_SIZE
    window(s, n, 0)
    return np.array(used_en), np.array(used_ex), np.array(done, dtype=bool)


# --------------------------------------------------------------------------------------------
# heaters and dwell


def _waits(events, keep: np.ndarray, motion_cum: np.ndarray, limits: MachineLimits) -> list[tuple[float, str, int, int, int, int]]:
    """Lay dwell and heater waits on the motion timeline.

    Returns (seconds, "Dwell" | "Heating", type_id, lc, lcura, block index after it) for every
    wait with time > 0. keep: (n,) sorted indices of the records that became blocks; an event's
    record index (the number of records before it) maps to the first block at or after it.
    Heaters move linearly toward their target at the heat-up rate (cooling at the same rate,
    never below ambient) while the machine moves.
    """
    heaters: dict[str, list[float]] = {}  # name -> [temperature, target, time]
    out = []
    clock_extra = 0.0

    def rate(name):
        return limits.heatup_rate_bed if name == "BED" else limits.heatup_rate_hotend

    def advance(name, now):
        h = heaters.setdefault(name, [AMBIENT_C, AMBIENT_C, 0.0])
        temp, target, t0 = h
        goal = max(target, AMBIENT_C)
        step = rate(name) * max(0.0, now - t0)
        if temp < goal:
            temp = min(goal, temp + step)
        elif temp > goal:
            temp = max(goal, temp - step)
        h[0], h[2] = temp, now
        return h

    for move_idx, kind, heater, value, mode, type_id, lc, lcura in events:
        k = np.searchsorted(keep, move_idx)  # the first planned block at or after the record
        now = motion_cum[k] + clock_extra
        if kind == "dwell":
            if value > 0:
                out.append((value, "Dwell", type_id, lc, lcura, int(k)))
                clock_extra += value
            continue
        h = advance(heater, now)
        if value is not None:
            h[1] = value
        if kind == "set":
            continue
        target = h[1]
        r = rate(heater)
        if target <= AMBIENT_C or r <= 0:
            continue
        gap = target - h[0]
        if mode == "heat" and gap <= 0:
            continue
        wait = abs(gap) / r
        if wait > 0:
            out.append((wait, "Heating", type_id, lc, lcura, int(k)))
            clock_extra += wait
            h[0], h[2] = target, now + wait
    return out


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
            that line on. None: PrusaSlicer's MK3S limits.
        flavor: "marlin2" (M204 P/R/T, M205 J junction deviation), "marlin" (legacy: M204 S print,
            T retract), or "klipper" (square corner velocity, M204 S / SET_VELOCITY_LIMIT);
            "reprapfirmware" is estimated as "marlin2" (its M566 jerk is not read).
        planner: "firmware" — the planner a printer runs (whole-file look-ahead, stops at G4 /
            M109 / M400, heater and dwell waits); "prusaslicer" — PrusaSlicer 2.5's own normal-mode
            estimator re-run exactly (no waits, its jerk and pass conventions), to compare with the
            ``; estimated printing time (normal mode)`` line of its files.
    """
    flavor = FLAVOR_ALIASES.get(flavor, flavor)
    if flavor not in FLAVORS:
        raise EstimateError(f"flavor {flavor!r}: use one of {', '.join(FLAVORS)}")
    if planner not in PLANNERS:
        raise EstimateError(f"planner {planner!r}: use one of {', '.join(PLANNERS)}")
    if limits is None:
        limits = MachineLimits()
    elif not isinstance(limits, MachineLimits):
        limits = MachineLimits.from_mapping(limits)

    parsed = _parse(text_or_lines, limits, flavor, planner)
    rec = parsed.rec
    type_names = list(parsed.type_names)
    n_rec = len(rec)

    if n_rec:
        blocks, keep = _kinematics(parsed, flavor, planner)
    else:
        blocks, keep = None, np.zeros(0, dtype=np.intp)
    n = len(keep)
    kept = rec if n == n_rec else rec[keep]  # (n, 13) the records of the planned blocks

    if n and planner == "prusaslicer":
        flush_cs = np.concatenate([[0.0], np.cumsum(rec[:, _M_FLUSH])])
        prev_keep = np.concatenate([[-1], keep[:-1]])
        flush = (flush_cs[keep + 1] - flush_cs[prev_keep + 1]) > 0
        en, ex, done = _plan_prusaslicer(blocks, flush)
        times, speeds = _trapezoid_times(blocks.length, en, blocks.cruise, ex, blocks.accel)
        times = np.where(done, times, 0.0)
    elif n:
        c = 2.0 * blocks.accel * blocks.length
        max_entry2 = blocks.max_entry**2
        plan = _plan_exact(max_entry2, c, blocks.stop)
        cruise = blocks.cruise
        if flavor == "klipper":
            # Klipper's minimum_cruise_ratio: a move's peak is what it reaches accelerating and
            # braking at accel·(1 - ratio) between the (smoothed) junction speeds
            lim = _move_limits(parsed.limit_rows, kept[:, _M_LIM])
            a_d = blocks.accel * (1.0 - lim[:, _L_MCR])
            sm = _plan_exact(max_entry2, 2.0 * a_d * blocks.length, blocks.stop)
            peak2 = np.minimum(cruise**2, 0.5 * (sm[:, 0] + sm[:, 1]) + a_d * blocks.length)
            m2 = np.minimum(max_entry2, peak2)
            m2[1:] = np.minimum(m2[1:], np.where(blocks.stop[1:], np.inf, peak2[:-1]))
            plan = _plan_exact(m2, c, blocks.stop)
            cruise = np.sqrt(peak2)
        times, speeds = _trapezoid_times(blocks.length, np.sqrt(plan[:, 0]), cruise, np.sqrt(plan[:, 1]), blocks.accel)
    else:
        times, speeds = np.zeros(0), np.zeros((0, 3))

    # waits (firmware planner only: PrusaSlicer's estimator has none)
    motion_cum = np.concatenate([[0.0], np.cumsum(times)])
    waits = [] if planner == "prusaslicer" else _waits(parsed.events, keep, motion_cum, limits)

    # layer assignment per kept move; a wait belongs to the layer it happens in
    layer_of_move, layer_mode = _layers(rec, kept, blocks, parsed)
    wait_layers = np.zeros(len(waits), dtype=np.intp)
    for i, (_sec, _name, _tid, lc, lcura, k) in enumerate(waits):
        if layer_mode == "lc":
            wait_layers[i] = max(0, lc - 1)
        elif layer_mode == "cura":
            wait_layers[i] = max(0, lcura - 1)
        elif k > 0:
            wait_layers[i] = layer_of_move[k - 1]
    n_layers = int(layer_of_move.max()) + 1 if n else 1
    if len(waits):
        n_layers = max(n_layers, int(wait_layers.max()) + 1)

    per_layer = np.zeros(n_layers)
    if n:
        per_layer += np.bincount(layer_of_move, weights=times, minlength=n_layers)[:n_layers]
    for w, lay in zip(waits, wait_layers):
        per_layer[lay] += w[0]

    per_type: dict[str, float] = {}
    if n:
        tids = kept[:, _M_TYPE].astype(np.intp)
        sums = np.bincount(tids + 1, weights=times, minlength=len(type_names) + 1)
        if sums[0] > 0:
            per_type["Untyped"] = float(sums[0])
        for i, name in enumerate(type_names):
            if sums[i + 1] > 0:
                per_type[name] = per_type.get(name, 0.0) + float(sums[i + 1])
    dwell_s = sum(w[0] for w in waits if w[1] == "Dwell")
    heating_s = sum(w[0] for w in waits if w[1] == "Heating")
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
            zs = kept[extr, _M_Z]
            ls = layer_of_move[extr]
            first = np.unique(ls, return_index=True)
            layer_z[first[0]] = zs[first[1]]

    motion_s = float(times.sum())
    total = motion_s + dwell_s + heating_s
    final_limits = _row_limits(parsed.limit_rows[-1].tolist(), limits) if len(parsed.limit_rows) else limits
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
        move_lines=kept[:, _M_LINE].astype(np.int64) if n else np.zeros(0, dtype=np.int64),
        block_speeds=speeds,
        limits=final_limits,
        limits_from_gcode=parsed.limits_from_gcode,
        flavor=flavor,
        planner=planner,
        warnings=parsed.warnings,
    )


def _layers(rec, kept, blocks, parsed) -> tuple[np.ndarray, str]:
    """Layer index per kept move and the rule used: "lc" (;LAYER_CHANGE), "cura" (;LAYER:), "z".

    rec: (N, 13) all move records; kept: (n, 13) those of the planned blocks."""
    n = len(kept)
    if n == 0:
        return np.zeros(0, dtype=np.intp), "lc"
    lc = kept[:, _M_LC]
    lcura = kept[:, _M_LCURA]
    if rec[:, _M_LC].max() > 0:
        return np.maximum(lc - 1, 0).astype(np.intp), "lc"
    if rec[:, _M_LCURA].max() > 0:
        return np.maximum(lcura - 1, 0).astype(np.intp), "cura"
    # no layer comments: a layer starts at an extrusion above every earlier extrusion
    extr = blocks.kind == 0
    z = kept[:, _M_Z]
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


# --------------------------------------------------------------------------------------------
# profiles and the command line


def limits_from_profile(profile) -> tuple[MachineLimits, str]:
    """(limits, flavour) of a printer profile.

    `profile`: a gcodegen.profile.Profile, a printer profile name or .toml path (as
    gcodegen.profile.load_profile takes), or a mapping with "limits" (and "printer") tables.
    RepRapFirmware is estimated as Marlin 2 (same M201/M203/M204 meaning; its M566 jerk is not read).
    """
    if isinstance(profile, (str, os.PathLike)):
        from gcodegen.profile import list_profiles, load_profile

        materials = list_profiles()["materials"]
        if not materials:
            raise EstimateError("no material profile found to load the printer profile with; check profiles/materials")
        material = "pla" if "pla" in materials else materials[0]  # materials do not touch the limits
        profile = load_profile(profile, material)
    try:
        limits_table = profile["limits"]
    except (KeyError, TypeError):
        raise EstimateError("the profile has no [limits] table; add one (see profiles/README.md)") from None
    try:
        flavor = profile["printer"]["flavor"]
    except (KeyError, TypeError):
        flavor = "marlin2"
    flavor = FLAVOR_ALIASES.get(flavor, flavor)
    if flavor not in FLAVORS:
        raise EstimateError(f"printer.flavor {flavor!r}: the estimator knows {', '.join(FLAVORS)}")
    return MachineLimits.from_mapping(dict(limits_table)), flavor


_PRUSA_FLAVOR_RE = re.compile(r"^;\s*gcode_flavor\s*=\s*(\w+)", re.MULTILINE)


def detect_flavor(text: str) -> str:
    """Firmware flavour a G-code file was written for: PrusaSlicer's ``; gcode_flavor = ...``,
    Klipper-only commands, else "marlin2" (also what Cura's ``;FLAVOR:Marlin`` files get)."""
    m = _PRUSA_FLAVOR_RE.search(text)
    if m:
        value = m.group(1).lower()
        mapped = {"marlin2": "marlin2", "marlinfirmware": "marlin2", "marlin": "marlin", "marlinlegacy": "marlin", "klipper": "klipper"}
        if value in mapped:
            return mapped[value]
    if re.search(r"^\s*(SET_VELOCITY_LIMIT|PRINT_START|SET_PRESSURE_ADVANCE|EXCLUDE_OBJECT_DEFINE)\b", text, re.MULTILINE):
        return "klipper"
    return "marlin2"


def estimate_command(gcode_path: str | os.PathLike, profile=None, as_json: bool = False) -> str:
    """What ``stl2gcode estimate FILE.gcode [--profile P] [--json]`` prints.

    Limits the file sets win; the profile (default: PrusaSlicer's MK3S limits) fills the rest.
    Without a profile the flavour is detected from the file.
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
    if as_json:
        out = {"file": os.fspath(gcode_path), **est.to_dict(), "prusaslicer_estimate_s": reported}
        return json.dumps(out, indent=1)
    lines = [f"{os.fspath(gcode_path)} ({flavor}{', limits from the G-code' if est.limits_from_gcode else ''})", est.summary()]
    if reported is not None:
        ps = estimate_gcode(text, limits, flavor, planner="prusaslicer")
        lines.append(
            f"PrusaSlicer's own estimate: {format_duration(reported)} (no heating; our motion time "
            f"{format_duration(est.motion_s)}, our re-run of its planner {format_duration(ps.total_s)})"
        )
    for w in est.warnings[:5]:
        lines.append(f"warning: {w}")
    return "\n".join(lines)
