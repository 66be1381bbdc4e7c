"""Read the extrusion moves of Marlin-style G-code (ours, PrusaSlicer's, Cura's) into numpy arrays.

One pass over the lines keeps the machine state (G90/G91, M82/M83, G92, G28) and records every
G0/G1 move that extrudes (E grows while XY moves); everything geometric happens later on the arrays.
Understood comments: ``;TYPE:``, ``;WIDTH:``, ``;HEIGHT:``, ``;Z:``, ``;LAYER_CHANGE`` (PrusaSlicer,
ours) and ``;LAYER:n`` (Cura); ``; filament_diameter = d`` (PrusaSlicer config block) and Cura's
``;Filament Diameter`` style headers give the filament diameter when the caller does not.
G2/G3 arcs are cut into the chords a Marlin 2 firmware prints (gcodegen.estimate.arc_points).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field

import numpy as np

from gcodegen.estimate import arc_points
from holeopt.errors import UserError

_WORD_RE = re.compile(r"([A-Za-z])\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)")
_FIL_RE = re.compile(r"^;\s*filament_diameter\s*[=:]\s*([0-9.]+)", re.IGNORECASE | re.MULTILINE)
_CURA_FIL_RE = re.compile(r"^;\s*(?:MATERIAL_DIAMETER|Filament Diameter|filament diameter)\s*[=:]?\s*([0-9.]+)", re.IGNORECASE | re.MULTILINE)


@dataclass(frozen=True)
class Toolpaths:
    """The extrusion moves of one G-code file, in machine coordinates (mm).

    start, end: (N, 3) float64 move endpoints.
    e: (N,) filament length pushed during the move, mm (> 0).
    width: (N,) extrusion width from the last ``;WIDTH:`` comment, NaN where the file gave none.
    height: (N,) layer height from the ``;HEIGHT:`` comment of the layer-change block (``;LAYER_CHANGE``
        ``;Z:`` ``;HEIGHT:``), NaN where the file gave none; ``;HEIGHT:`` elsewhere (PrusaSlicer's round
        bridge beads) is a bead's height, not the layer's, and is ignored.
    type_id: (N,) int index into `types` (the last ``;TYPE:``; 0 = "" when none was given).
    layer_mark: (N,) int layer counter from ``;LAYER_CHANGE`` / ``;LAYER:`` comments (-1 before the first).
    filament_diameter: mm, from the file's config comments or the caller's default.
    """

    start: np.ndarray
    end: np.ndarray
    e: np.ndarray
    width: np.ndarray
    height: np.ndarray
    type_id: np.ndarray
    layer_mark: np.ndarray
    types: tuple[str, ...]
    filament_diameter: float
    source: str = ""
    lines: int = 0
    moves: int = 0
    warnings: tuple[str, ...] = field(default=())

    @property
    def count(self) -> int:
        return int(len(self.e))

    @property
    def lengths(self) -> np.ndarray:
        """(N,) XY length of each move, mm."""
        return np.hypot(*(self.end[:, :2] - self.start[:, :2]).T)

    @property
    def filament_area(self) -> float:
        return float(np.pi * self.filament_diameter ** 2 / 4.0)


def read_gcode_file(path: str | os.PathLike, filament_diameter: float | None = None) -> Toolpaths:
    """`parse_gcode` of a file; UserError when it is missing, unreadable or has no extrusion."""
    from holeopt.fileio import read_input

    path = os.fspath(path)
    data = read_input(path, "a G-code file")
    if b"\0" in data[:4096]:
        raise UserError(f"{path}: binary data, not text G-code; export plain (ASCII) G-code")
    return parse_gcode(data.decode("utf-8", errors="replace"), filament_diameter, source=path)


def parse_gcode(text: str, filament_diameter: float | None = None, source: str = "<text>") -> Toolpaths:
    """The extrusion moves of G-code `text` (see `Toolpaths`).

    Marlin semantics: G90/G91 set XYZ and E absolute/relative, M82/M83 then override E only;
    G92 re-labels the current position; G28 homes the named axes (all without names) to 0.
    A move is an extrusion when E grows by more than 1e-9 mm and XY moves by more than 1e-6 mm.
    """
    if filament_diameter is None:
        m = _FIL_RE.search(text) or _CURA_FIL_RE.search(text)
        filament_diameter = float(m.group(1).split(",")[0]) if m else 1.75
    pos = [0.0, 0.0, 0.0, 0.0]  # logical coordinates X Y Z E
    rel_xyz = False
    rel_e = False
    width = np.nan
    height = np.nan
    layer = -1
    in_layer_header = False
    type_names = [""]
    type_ids = {"": 0}
    type_id = 0
    rows = []  # (x0, y0, z0, x1, y1, z1, de, width, height, type, layer)
    append = rows.append
    gcode_lines = 0
    moves = 0
    nlines = 0
    findall = _WORD_RE.findall
    for nlines, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line:
            continue
        if line[0] == ";":
            if line.startswith(";TYPE:"):
                name = line[6:].strip()
                type_id = type_ids.setdefault(name, len(type_names))
                if type_id == len(type_names):
                    type_names.append(name)
            elif line.startswith(";WIDTH:"):
                width = _num(line[7:], width)
            elif line.startswith(";HEIGHT:"):
                if in_layer_header:  # the layer's height; later ;HEIGHT: lines are bead heights (bridges)
                    height = _num(line[8:], height)
                    in_layer_header = False
            elif line.startswith(";LAYER_CHANGE") or (line.startswith(";LAYER:") and not line.startswith(";LAYER_C")):
                layer += 1
                in_layer_header = True
            elif not line.startswith(";Z:"):
                in_layer_header = False
            continue
        code = line.split(";", 1)[0]
        head = code[:3].upper()
        if head[:1] not in "GM":
            continue
        gcode_lines += 1
        words = findall(code)
        if not words:
            continue
        cmd = words[0][0].upper() + str(int(float(words[0][1]))) if words[0][0] in "GMgm" else ""
        if cmd in ("G1", "G0", "G2", "G3"):
            moves += 1
            new = pos[:]
            for letter, value in words[1:]:
                k = "XYZE".find(letter.upper())
                if k < 0:
                    continue
                v = float(value)
                if (rel_e if k == 3 else rel_xyz):
                    new[k] += v
                else:
                    new[k] = v
            if cmd in ("G1", "G0"):
                chords = (new,)
            else:  # the chords a Marlin 2 firmware prints (its segmentation, as the estimator uses)
                letters = {letter.upper(): float(value) for letter, value in words[1:]}
                chords = arc_points(pos, new, letters, 1.0, cmd == "G2", 0.0)
            start = pos
            for end in chords:
                de = end[3] - start[3]
                if de > 1e-9 and (abs(end[0] - start[0]) > 1e-6 or abs(end[1] - start[1]) > 1e-6):
                    append((start[0], start[1], start[2], end[0], end[1], end[2], de, width, height, type_id, layer))
                start = end
            pos = new
        elif cmd == "G92":
            given = False
            for letter, value in words[1:]:
                k = "XYZE".find(letter.upper())
                if k >= 0:
                    pos[k] = float(value)
                    given = True
            if not given:
                pos = [0.0, 0.0, 0.0, 0.0]
        elif cmd == "G90":
            rel_xyz = rel_e = False
        elif cmd == "G91":
            rel_xyz = rel_e = True
        elif cmd == "M82":
            rel_e = False
        elif cmd == "M83":
            rel_e = True
        elif cmd == "G28":
            named = [letter.upper() for letter, _ in words[1:] if letter.upper() in "XYZ"]
            for k, letter in enumerate("XYZ"):
                if not named or letter in named:
                    pos[k] = 0.0
    if gcode_lines == 0:
        raise UserError(f"{source}: no G-code commands found; is this a .gcode file?")
    if not rows:
        raise UserError(f"{source}: the G-code has no extrusion moves (E never grows while XY moves); nothing to reconstruct")
    a = np.asarray(rows, dtype=np.float64)
    return Toolpaths(
        start=np.ascontiguousarray(a[:, 0:3]),
        end=np.ascontiguousarray(a[:, 3:6]),
        e=a[:, 6].copy(),
        width=a[:, 7].copy(),
        height=a[:, 8].copy(),
        type_id=a[:, 9].astype(np.int64),
        layer_mark=a[:, 10].astype(np.int64),
        types=tuple(type_names),
        filament_diameter=float(filament_diameter),
        source=source,
        lines=nlines,
        moves=moves,
        warnings=(),
    )


def _num(text: str, default: float) -> float:
    try:
        return float(text.strip())
    except ValueError:
        return default
