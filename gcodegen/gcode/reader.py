"""The one G-code reader: a tokenizer and one handler per command, feeding hooks.

`GcodeReader.read` walks G-code (text, lines, or our writer's GcodeItems) once and keeps the
machine state a firmware keeps: position (machine coordinates = logical + G92 offset), G90/G91,
M82/M83, G20/G21 (inches), feed rate (M220 multiplier), tool, the limit set (M201/M203/M204/M205,
Klipper's SET_VELOCITY_LIMIT, read the way the flavour's firmware reads them). Every line is
tokenized the same way: the comment after ``;``, an ``N`` line number and a ``*checksum`` dropped,
words ``X1.5`` (also run together, ``G1X1Y2``), Klipper's ``NAME KEY=VALUE`` commands. Commands are
dispatched through `GcodeReader.HANDLERS` (command → method); what they mean for a consumer
arrives at the hooks, which consumers override:

- `on_move(line_no, x, y, z, e)`: a straight move to a machine position (``self.pos`` is still its
  start); arcs (G2/G3) arrive as the chords a Marlin 2 firmware cuts them into.
- `on_comment(line_no, text)`: a comment-only line (text after the ``;``).
- `on_sync(line_no, kind)`: "stop" (the planner empties: G4, M400, a heater wait, homing), "flush"
  (PrusaSlicer flushes its queue: G92 without E, a tool change), "pause" (M0/M1: both).
- `on_dwell`, `on_heater`, `on_limits`: G4 seconds, heater set / wait, a new limit set.
- `on_block(line_no, block)`: a MoveBlock of our writer, in absolute mm mode; return True when
  consumed from its numbers, False (the default) to have its text read line by line.

The estimator (gcodegen.estimate) and the virtual print (twin.gcode_reader) both read through this.
Units: mm, mm/s (``self.feed``), s, °C.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Iterable, Iterator

import numpy as np

from gcodegen.gcode.flavors import Flavor, flavor as _flavor
from gcodegen.gcode.limits import (
    L_ACC, L_FEED, L_JD, L_JERK, L_MCR, L_MINF, L_MINT, L_PRINT, L_RETRACT, L_SCV, L_TRAVEL, MachineLimits, limits_row,
)

__all__ = ["GcodeReader", "MoveBlock", "GcodeItems", "arc_points", "words", "DEFAULT_FEEDRATE"]

#: Marlin's power-on feedrate (mm/s) when the file never sets F
DEFAULT_FEEDRATE = 25.0

_WORD_RE = re.compile(r"([A-Za-z])\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)")
_COMPACT_RE = re.compile(r"(?<=[0-9.])(?=[A-Za-z])")
_COMPACT_CMD_RE = re.compile(r"[GgMmTt]\d+[A-Za-z]")
_CHECKSUM_RE = re.compile(r"\s*\*\d+\s*$")
_CLASSIC_CMD_RE = re.compile(r"[GgMmTt]\d")
_KLIPPER_ARG_RE = re.compile(r"([A-Za-z_]+)\s*=\s*(\S+)")
_AXIS = {"X": 0, "Y": 1, "Z": 2, "E": 3, "x": 0, "y": 1, "z": 2, "e": 3}
_AXES = (("X", 0), ("Y", 1), ("Z", 2), ("E", 3))


def words(code: str) -> dict[str, float]:
    """Letter → value for one G-code line without its comment (tolerates "G1X1Y2"); the command's
    own letter is left out."""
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


def klipper_args(code: str) -> dict[str, str]:
    """KEY → value text of a Klipper extended command (``SET_VELOCITY_LIMIT ACCEL=3000``)."""
    return {k.upper(): v for k, v in _KLIPPER_ARG_RE.findall(code)}


# --------------------------------------------------------------------------------------------
# our writer's move blocks


@dataclass(frozen=True, eq=False)
class MoveBlock:
    """Consecutive ``G1 X.. Y.. E..`` lines (no Z word; an F word on the first move only), maybe with
    comment-only lines among them that set no reader state (our ``;WIDTH:`` changes along a
    variable-width path), given as the numbers their text reads as, so a reader need not parse them.

    Attributes:
        targets: (moves, 4) float64 X, Y, Z, E of each move line, mm: X, Y and E exactly the floats
            of the line's words (logical coordinates; E absolute or relative, as the file's M82 / M83
            has it), Z the current logical Z (constant: the lines carry no Z word).
        feed: the F of the lines, mm/min: the first move's F word, else the one in force.
        sets_feed: the first move carries that F word.
        lines: number of text lines (= len(targets) + the comment lines).
        text: the lines themselves, each '\\n'-terminated (read instead of the numbers when the
            file is in relative XYZ (G91) or inch (G20) mode there).
        move_lines: (moves,) int, the 0-based line within `text` of each move; None when there are
            no comment lines (move k is line k).
    """

    targets: np.ndarray
    feed: float
    sets_feed: bool
    lines: int
    text: str
    move_lines: np.ndarray | None = None


class GcodeItems(tuple):
    """A G-code program in print order as text chunks (str, whole lines) and MoveBlocks.

    The reader reads the chunks line by line and offers each block to `on_block`; what it reads is
    the program of `text()`.
    """

    __slots__ = ()

    def text(self) -> str:
        """The G-code text the items stand for."""
        return "".join(item.text if isinstance(item, MoveBlock) else item for item in self)


def _item_lines(items: GcodeItems, as_text: list) -> Iterator[tuple[int, str | MoveBlock]]:
    """(0-based line number, line) of a GcodeItems, a MoveBlock as one entry spanning its lines.

    When the reader appends the block it was just given to `as_text` (a state its numbers do not
    stand for, or a consumer without a fast path), the block's text lines follow instead.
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


def _split_lines(text_or_lines) -> Iterable[str]:
    if isinstance(text_or_lines, bytes):
        text_or_lines = text_or_lines.decode("utf-8", errors="replace")
    if isinstance(text_or_lines, str):
        return text_or_lines.splitlines()
    return text_or_lines


# --------------------------------------------------------------------------------------------
# arcs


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
# the reader


class GcodeReader:
    """Machine state of one G-code program, read line by line (see the module docstring).

    Args:
        flavor: the firmware flavour (name, alias or Flavor): how M204 and M201-M205 are read and
            what a heater wait with S waits for.
        limits: the limits in force before the file sets any (None: the schema's).
        prusaslicer: read as PrusaSlicer 2.5's GCodeProcessor does, whatever the flavour: Marlin
            1.x M204 (clamped to the header's first M204), M205 X sets Y's jerk too, no M205 J,
            M201-M205 always read, no feed rate before the first F.

    State (read by hooks): pos (4,) machine X, Y, Z, E; off (4,) machine − logical (G92);
    rel_xyz, rel_e, scale (mm per unit), feed_scale (mm per unit of F), feed (mm/s, with the M220
    factor), feed_mult, tool,
    limits (the current limit row, columns gcodegen.gcode.limits.L_*), limits_from_gcode,
    limit_commands (the commands that set limits, first use first),
    moved (a move has been reported), commands / motion_lines (G/M/T or known Klipper command lines /
    G0-G3 lines read),
    warnings.
    """

    #: command (upper case) → method; a consumer's subclass may extend it
    HANDLERS: dict[str, str] = {
        "G2": "_arc", "G3": "_arc", "G02": "_arc", "G03": "_arc",
        "G92": "_set_position", "G90": "_absolute", "G91": "_relative", "M82": "_absolute_e", "M83": "_relative_e",
        "G20": "_inches", "G21": "_millimetres", "G28": "_home", "G4": "_dwell",
        "M104": "_heater", "M109": "_heater", "M140": "_heater", "M190": "_heater",
        "M400": "_finish_moves", "M0": "_pause", "M1": "_pause", "M220": "_feed_factor",
        "M201": "_max_acceleration", "M203": "_max_feedrate", "M205": "_jerk", "M204": "_acceleration",
        "G60": "_save_position", "G61": "_restore_position",
        "SET_VELOCITY_LIMIT": "_velocity_limit",
        "SET_HEATER_TEMPERATURE": "_klipper_heater", "TEMPERATURE_WAIT": "_klipper_heater",
    }

    def __init__(self, flavor: str | Flavor = "marlin2", limits: MachineLimits | None = None, prusaslicer: bool = False):
        self.flavor = _flavor(flavor)
        self.prusaslicer = prusaslicer
        self.m204 = "S/T" if prusaslicer else self.flavor.m204
        self.reads_m201_m205 = prusaslicer or self.flavor.reads_m201_m205
        self.limits = limits_row(limits if limits is not None else MachineLimits())
        self.limits_from_gcode = False
        self.limit_commands: dict[str, None] = {}  # the commands that set limits, in order of first use
        self.accel_caps = None  # PrusaSlicer clamps M204 values to its config's accelerations
        self.pos = [0.0, 0.0, 0.0, 0.0]
        self.off = [0.0, 0.0, 0.0, 0.0]
        self.rel_xyz = False
        self.rel_e = False
        self.scale = 1.0
        self.feed_scale = 1.0  # mm per unit of F: Marlin reads F in inches/min after G20, PrusaSlicer does not
        self.feed = 0.0 if prusaslicer else DEFAULT_FEEDRATE
        self.feed_mult = 1.0
        self.tool = 0
        self.saved_pos = None
        self.moved = False
        self.commands = 0
        self.motion_lines = 0
        self.warnings: list[str] = []
        self._dispatch = {cmd: getattr(self, name) for cmd, name in self.HANDLERS.items()}

    # ---------------------------------------------------------------- hooks (consumers override)

    def on_move(self, line_no: int, x: float, y: float, z: float, e: float) -> None:
        """A straight move to machine position (x, y, z, e); self.pos is its start."""

    def on_comment(self, line_no: int, text: str) -> None:
        """A comment-only line; `text` follows the ';'."""

    def on_sync(self, line_no: int, kind: str) -> None:
        """"stop", "flush" or "pause" (see the module docstring)."""

    def on_dwell(self, line_no: int, seconds: float) -> None:
        """G4: the machine stands still `seconds`."""

    def on_heater(self, line_no: int, kind: str, heater: str, target: float | None, mode: str) -> None:
        """kind "set" or "wait"; heater "E0", "E1", …, "BED"; target °C (None: wait for the set
        one); mode "heat" (wait only while heating) or "both"."""

    def on_limits(self, line_no: int) -> None:
        """self.limits changed (a new limit set from here on)."""

    def on_block(self, line_no: int, block: MoveBlock) -> bool:
        """A MoveBlock in absolute mm mode: True if consumed (self.pos updated), False to read its text."""
        return False

    # ---------------------------------------------------------------- the loop

    def read(self, text_or_lines) -> "GcodeReader":
        """Read a whole program: text, bytes, an iterable of lines, or GcodeItems. Returns self."""
        as_text: list = []
        if isinstance(text_or_lines, GcodeItems):
            source = _item_lines(text_or_lines, as_text)
        else:
            source = enumerate(_split_lines(text_or_lines))
        move_block = MoveBlock
        dispatch = self._dispatch
        on_move = self.on_move
        motion_lines = 0  # G0/G1 lines (kept local in the hot path; added to self.motion_lines at the end)
        for line_no, raw in source:
            if raw.__class__ is move_block:
                if self.rel_xyz or self.scale != 1.0 or not self._take_block(line_no, raw):
                    as_text.append(raw)  # its numbers are not what its words mean here: read the text
                continue
            semi = raw.find(";")
            if semi >= 0:
                code = raw[:semi]
                if not code.strip():
                    self.on_comment(line_no, raw[semi + 1 :])
                    continue
            else:
                code = raw
            parts = code.split()
            if not parts:
                continue
            cmd = parts[0]
            numbered = cmd[0] in "Nn" and cmd[1:].isdigit()
            if numbered:  # line numbers
                if len(parts) == 1:
                    continue
                parts = parts[1:]
                code = " ".join(parts)
                cmd = parts[0]
            if "*" in code and (numbered or _CLASSIC_CMD_RE.match(cmd)):  # a checksum
                code = _CHECKSUM_RE.sub("", code)
                parts = code.split()
                if not parts:
                    continue
                cmd = parts[0]
            if len(cmd) > 3 and _COMPACT_CMD_RE.match(cmd):  # "G1X10Y20": no spaces between words
                code = _COMPACT_RE.sub(" ", code)
                parts = code.split()
                cmd = parts[0]
            if cmd in ("G1", "G0", "G01", "G00", "g1", "g0"):
                # hot path: linear move (the modal state changes only in handlers: read it once)
                motion_lines += 1
                pos = self.pos
                tx, ty, tz, te = pos
                scale, rel_xyz, off = self.scale, self.rel_xyz, self.off
                try:
                    for w in parts[1:]:
                        k = w[0]
                        if k == "F" or k == "f":
                            self.feed = float(w[1:]) * self.feed_scale * self.feed_mult / 60.0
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
                            te = (pos[3] + v) if (rel_xyz or self.rel_e) else (v + off[3])
                except (KeyError, ValueError, IndexError):
                    ws = words(code)
                    if "F" in ws:
                        self.feed = ws["F"] * self.feed_scale * self.feed_mult / 60.0
                    tx, ty, tz, te = self._target(ws)
                if tx == pos[0] and ty == pos[1] and tz == pos[2] and te == pos[3]:
                    continue
                on_move(line_no, tx, ty, tz, te)
                self.moved = True
                self.pos = [tx, ty, tz, te]
                continue
            cu = cmd.upper()
            handler = dispatch.get(cu)
            if handler is not None or _CLASSIC_CMD_RE.match(cmd):
                self.commands += 1
            if handler is not None:
                handler(line_no, cu, code)
            elif cu[0] == "T" and cu[1:].isdigit():
                self._tool(line_no, cu, code)
            # anything else (M106, M107, M84, M73, G29, macros...) changes nothing read here
        self.motion_lines += motion_lines
        self.commands += motion_lines
        return self

    def _take_block(self, line_no: int, block: MoveBlock) -> bool:
        if block.sets_feed:
            self.feed = block.feed * self.feed_mult / 60.0
        return self.on_block(line_no, block)

    def _target(self, ws: dict[str, float]) -> list[float]:
        """Machine position the X/Y/Z/E words of a move lead to (G90/G91, M82/M83, G92, G20)."""
        target = list(self.pos)
        for k, a in _AXES:
            if k in ws:
                v = ws[k] * self.scale
                rel = self.rel_xyz or (a == 3 and self.rel_e)
                target[a] = (self.pos[a] + v) if rel else (v + self.off[a])
        return target

    def _move(self, line_no: int, target: list[float]) -> None:
        self.on_move(line_no, target[0], target[1], target[2], target[3])
        self.moved = True

    # ---------------------------------------------------------------- motion and modes

    def _arc(self, line_no, cu, code):
        self.motion_lines += 1
        ws = words(code)
        if "F" in ws:
            self.feed = ws["F"] * self.feed_scale * self.feed_mult / 60.0
        target = self._target(ws)
        for p in arc_points(self.pos, target, ws, self.scale, cu in ("G2", "G02"), self.feed):
            self._move(line_no, p)
            self.pos = p
        self.pos = list(target)

    def _set_position(self, line_no, cu, code):
        ws = words(code)
        for k, a in _AXES:
            if k in ws:
                self.off[a] = self.pos[a] - ws[k] * self.scale
        if not ws:
            self.off = list(self.pos)
        if "E" not in ws:
            self.on_sync(line_no, "flush")  # PrusaSlicer simulates st_synchronize here

    def _absolute(self, line_no, cu, code):
        self.rel_xyz = False

    def _relative(self, line_no, cu, code):
        self.rel_xyz = True

    def _absolute_e(self, line_no, cu, code):
        self.rel_e = False

    def _relative_e(self, line_no, cu, code):
        self.rel_e = True

    def _inches(self, line_no, cu, code):
        self.scale = 25.4
        self.feed_scale = 1.0 if self.prusaslicer else 25.4

    def _millimetres(self, line_no, cu, code):
        self.scale = self.feed_scale = 1.0

    def _home(self, line_no, cu, code):
        """Homing: PrusaSlicer's convention, a move to 0 on the named axes at the current feed."""
        ws = words(code)
        axes = [a for k, a in _AXES[:3] if k in ws] or [0, 1, 2]
        target = list(self.pos)
        for a in axes:
            target[a] = 0.0
            self.off[a] = 0.0
        if target != self.pos and self.feed > 0:
            self._move(line_no, target)
        self.pos = target
        self.on_sync(line_no, "stop")

    def _save_position(self, line_no, cu, code):
        self.saved_pos = list(self.pos)

    def _restore_position(self, line_no, cu, code):
        if self.saved_pos is None:
            return
        ws = words(code)
        target = list(self.pos)
        for k, a in _AXES:
            if k in ws or not any(k2 in ws for k2 in "XYZE"):
                target[a] = self.saved_pos[a]
        if "F" in ws:
            self.feed = ws["F"] * self.feed_scale * self.feed_mult / 60.0
        if target != self.pos:
            self._move(line_no, target)
            self.pos = target

    def _feed_factor(self, line_no, cu, code):
        ws = words(code)
        if "S" in ws:
            self.feed = self.feed / self.feed_mult * (ws["S"] / 100.0) if self.feed_mult > 0 else self.feed
            self.feed_mult = ws["S"] / 100.0

    def _tool(self, line_no, cu, code):
        new_tool = int(cu[1:])
        if new_tool != self.tool:
            self.on_sync(line_no, "flush")
            self.tool = new_tool

    # ---------------------------------------------------------------- waits

    def _dwell(self, line_no, cu, code):
        ws = words(code)
        self.on_dwell(line_no, ws.get("P", 0.0) / 1000.0 + ws.get("S", 0.0))
        self.on_sync(line_no, "stop")

    def _finish_moves(self, line_no, cu, code):
        self.on_sync(line_no, "stop")

    def _pause(self, line_no, cu, code):
        self.on_sync(line_no, "pause")

    def _heater(self, line_no, cu, code):
        ws = words(code)
        bed = cu in ("M140", "M190")
        heater = "BED" if bed else f"E{int(ws['T']) if 'T' in ws else self.tool}"
        wait = cu in ("M109", "M190")
        if wait and "R" in ws:
            target, mode = ws["R"], "both"
        elif "S" in ws:
            target, mode = ws["S"], ("heat" if self.prusaslicer else self.flavor.heater_wait_s)
        elif wait:
            target, mode = None, "heat"
        else:
            return
        self.on_heater(line_no, "wait" if wait else "set", heater, target, mode)
        if wait:
            self.on_sync(line_no, "stop")

    def _klipper_heater(self, line_no, cu, code):
        args = klipper_args(code)
        name = args.get("HEATER", args.get("SENSOR", "extruder")).lower()
        heater = "BED" if "bed" in name else (f"E{name[8:]}" if name.startswith("extruder") and name[8:].isdigit() else "E0")
        try:
            if cu == "SET_HEATER_TEMPERATURE":
                self.on_heater(line_no, "set", heater, float(args.get("TARGET", 0.0)), "")
            elif "MINIMUM" in args:
                self.on_heater(line_no, "wait", heater, float(args["MINIMUM"]), "heat")
                self.on_sync(line_no, "stop")
        except ValueError:
            self.warnings.append(f"line {line_no + 1}: ignored unreadable {code.strip()!r}")

    # ---------------------------------------------------------------- limits

    def _limits_changed(self, line_no, cu):
        self.limits_from_gcode = True
        self.limit_commands[cu] = None
        self.on_limits(line_no)

    def _max_acceleration(self, line_no, cu, code):
        self._axis_limits(line_no, cu, code, L_ACC.start)

    def _max_feedrate(self, line_no, cu, code):
        self._axis_limits(line_no, cu, code, L_FEED.start)

    def _axis_limits(self, line_no, cu, code, first):
        if not self.reads_m201_m205:
            return
        ws = words(code)
        if not ws:
            return
        for k, a in _AXES:
            if k in ws:
                self.limits[first + a] = ws[k] * self.scale
        self._limits_changed(line_no, cu)

    def _jerk(self, line_no, cu, code):
        if not self.reads_m201_m205:
            return
        ws = words(code)
        if not ws:
            return
        lim = self.limits
        for k, a in _AXES:
            if k in ws:
                lim[L_JERK.start + a] = ws[k]
        if "X" in ws and "Y" not in ws and self.prusaslicer:
            lim[L_JERK.start + 1] = ws["X"]
        if "S" in ws:
            lim[L_MINF] = ws["S"]
        if "T" in ws:
            lim[L_MINT] = ws["T"]
        if "J" in ws and not self.prusaslicer:
            lim[L_JD] = ws["J"]
        self._limits_changed(line_no, cu)

    def _acceleration(self, line_no, cu, code):
        ws = words(code)
        if not ws:
            return
        lim = self.limits
        if self.prusaslicer and self.accel_caps is None and not self.moved:
            # the header's M204 is PrusaSlicer's machine_max_acceleration_* (set_acceleration clamps to it)
            self.accel_caps = (ws.get("P", ws.get("S", 0.0)), ws.get("R", 0.0), ws.get("T", 0.0))
        caps = self.accel_caps if self.prusaslicer and self.accel_caps is not None else (0.0, 0.0, 0.0)

        def cap(value, i):
            return min(value, caps[i]) if caps[i] > 0 else value

        if self.m204 == "S":  # Klipper: one acceleration
            if "S" in ws:
                lim[L_PRINT] = lim[L_TRAVEL] = lim[L_RETRACT] = ws["S"]
            elif "P" in ws and "T" in ws:
                lim[L_PRINT] = lim[L_TRAVEL] = lim[L_RETRACT] = min(ws["P"], ws["T"])
        elif self.m204 == "S/T":  # Marlin 1.x (and PrusaSlicer's reading of every flavour)
            if "S" in ws:
                lim[L_PRINT] = cap(ws["S"], 0)
                lim[L_TRAVEL] = cap(ws["S"], 2)
                if "T" in ws:
                    lim[L_RETRACT] = cap(ws["T"], 1)
            else:
                if "P" in ws:
                    lim[L_PRINT] = cap(ws["P"], 0)
                if "R" in ws:
                    lim[L_RETRACT] = cap(ws["R"], 1)
                if "T" in ws:
                    lim[L_TRAVEL] = cap(ws["T"], 2)
        else:  # "P/R/T", Marlin 2: S = print and travel, then P / R / T
            if "S" in ws:
                lim[L_PRINT] = lim[L_TRAVEL] = ws["S"]
            if "P" in ws:
                lim[L_PRINT] = ws["P"]
            if "R" in ws:
                lim[L_RETRACT] = ws["R"]
            if "T" in ws:
                lim[L_TRAVEL] = ws["T"]
        self._limits_changed(line_no, cu)

    def _velocity_limit(self, line_no, cu, code):
        args = klipper_args(code)
        lim = self.limits
        try:
            if "VELOCITY" in args:
                lim[L_FEED.start] = lim[L_FEED.start + 1] = float(args["VELOCITY"])
            if "ACCEL" in args:
                lim[L_PRINT] = lim[L_TRAVEL] = lim[L_RETRACT] = float(args["ACCEL"])
            if "SQUARE_CORNER_VELOCITY" in args:
                lim[L_SCV] = float(args["SQUARE_CORNER_VELOCITY"])
            if "MINIMUM_CRUISE_RATIO" in args:
                lim[L_MCR] = min(0.99, float(args["MINIMUM_CRUISE_RATIO"]))
            if "ACCEL_TO_DECEL" in args and float(lim[L_PRINT]) > 0:
                lim[L_MCR] = min(0.99, max(0.0, 1.0 - float(args["ACCEL_TO_DECEL"]) / lim[L_PRINT]))
        except ValueError:
            self.warnings.append(f"line {line_no + 1}: ignored unreadable {code.strip()!r}")
            return
        self._limits_changed(line_no, cu)
