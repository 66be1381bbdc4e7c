"""Read the extrusion moves of Marlin-style G-code (ours, PrusaSlicer's, Cura's) into numpy arrays.

One pass over the lines keeps the machine state (G90/G91, M82/M83, G92, G28) and records every
G0/G1 move that extrudes (E grows while XY moves); everything geometric happens later on the arrays.
Understood comments: ``;TYPE:``, ``;WIDTH:``, ``;HEIGHT:``, ``;Z:``, ``;LAYER_CHANGE`` (PrusaSlicer,
ours) and ``;LAYER:n`` (Cura); ``; filament_diameter = d`` (PrusaSlicer config block) and Cura's
``;Filament Diameter`` style headers give the filament diameter when the caller does not.
G2/G3 arcs are cut into the chords a Marlin 2 firmware prints. The lines are read by
gcodegen.gcode.reader (the estimator's reader): this module keeps only its own data model.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field

import numpy as np

from gcodegen.gcode.reader import GcodeReader
from holeopt.errors import UserError

_FIL_RE = re.compile(r"^;\s*filament_diameter\s*[=:]\s*([0-9.]+)", re.IGNORECASE | re.MULTILINE)
_CURA_FIL_RE = re.compile(r"^;\s*(?:MATERIAL_DIAMETER|Filament Diameter|filament diameter)\s*[=:]?\s*([0-9.]+)", re.IGNORECASE | re.MULTILINE)


@dataclass(frozen=True)
class Toolpaths:
    """The extrusion moves of one G-code file, in machine coordinates (mm).

    start, end: (N, 3) float64 move endpoints.
    e: (N,) filament length pushed during the move, mm (> 0).
    width: (N,) extrusion width from the last ``;WIDTH:`` comment, NaN where the file gave none.
    height: (N,) layer height from the ``;HEIGHT:`` comment of the layer-change block (``;LAYER_CHANGE``
        ``;Z:`` ``;HEIGHT:``), NaN where the file gave none; ``;HEIGHT:`` elsewhere is a bead's height, not
        the layer's (PrusaSlicer's round bridge beads; beads printed once for several layers: ours from
        gcodegen.combine, PrusaSlicer's infill_every_layers), kept in `bead_height`.
    bead_height: (N,) the last ``;HEIGHT:`` after the layer-change block of the move's layer, NaN where none.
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
    bead_height: np.ndarray | None = None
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
    """The extrusion moves of G-code `text` (see `Toolpaths`), read by gcodegen.gcode.reader.

    The reader's semantics (the estimator's): G90/G91 set XYZ absolute/relative (G91 makes E
    relative too), M82/M83 set E; G92 re-labels the current position; G28 homes the named axes (all
    without names) to 0; G20 inches; N line numbers and checksums are dropped; positions are machine
    coordinates. A move is an extrusion when E grows by more than 1e-9 mm and XY moves by more than
    1e-6 mm.
    """
    if filament_diameter is None:
        m = _FIL_RE.search(text) or _CURA_FIL_RE.search(text)
        filament_diameter = float(m.group(1).split(",")[0]) if m else default_filament_diameter()
    lines = text.splitlines()
    reader = _TwinReader().read(lines)
    if reader.commands == 0:
        raise UserError(f"{source}: no G-code commands found; is this a .gcode file?")
    if not reader.rows:
        raise UserError(f"{source}: the G-code has no extrusion moves (E never grows while XY moves); nothing to reconstruct")
    a = np.asarray(reader.rows, dtype=np.float64)
    return Toolpaths(
        start=np.ascontiguousarray(a[:, 0:3]),
        end=np.ascontiguousarray(a[:, 3:6]),
        e=a[:, 6].copy(),
        width=a[:, 7].copy(),
        height=a[:, 8].copy(),
        type_id=a[:, 9].astype(np.int64),
        layer_mark=a[:, 10].astype(np.int64),
        types=tuple(reader.type_names),
        filament_diameter=float(filament_diameter),
        bead_height=a[:, 11].copy(),
        source=source,
        lines=len(lines),
        moves=reader.motion_lines,
        warnings=tuple(reader.warnings),
    )


def default_filament_diameter() -> float:
    """The profile schema's printer.filament_diameter (mm): what a G-code that does not say is read with."""
    from gcodegen.profile import SCHEMA

    return float(SCHEMA["printer"]["filament_diameter"][1])


class _TwinReader(GcodeReader):
    """Reader hooks keeping each extrusion move with the feature comments in force."""

    def __init__(self):
        super().__init__()
        self.width = np.nan
        self.height = np.nan
        self.bead_height = np.nan
        self.layer = -1
        self.in_layer_header = False
        self.type_names = [""]
        self.type_ids = {"": 0}
        self.type_id = 0
        self.rows: list[tuple] = []  # (x0, y0, z0, x1, y1, z1, de, width, height, type, layer, bead height)

    def on_move(self, line_no, x, y, z, e):
        start = self.pos
        de = e - start[3]
        if de > 1e-9 and (abs(x - start[0]) > 1e-6 or abs(y - start[1]) > 1e-6):
            self.rows.append((start[0], start[1], start[2], x, y, z, de, self.width, self.height, self.type_id, self.layer,
                              self.bead_height))

    def on_comment(self, line_no, text):
        line = ";" + text.rstrip()
        if line.startswith(";TYPE:"):
            name = line[6:].strip()
            self.type_id = self.type_ids.setdefault(name, len(self.type_names))
            if self.type_id == len(self.type_names):
                self.type_names.append(name)
        elif line.startswith(";WIDTH:"):
            self.width = _num(line[7:], self.width)
        elif line.startswith(";HEIGHT:"):
            if self.in_layer_header:  # the layer's height; later ;HEIGHT: lines are bead heights
                self.height = _num(line[8:], self.height)
                self.in_layer_header = False
            else:
                self.bead_height = _num(line[8:], self.bead_height)
        elif line.startswith(";LAYER_CHANGE") or (line.startswith(";LAYER:") and not line.startswith(";LAYER_C")):
            self.layer += 1
            self.in_layer_header = True
            self.bead_height = np.nan
        elif not line.startswith(";Z:"):
            self.in_layer_header = False


def _num(text: str, default: float) -> float:
    try:
        return float(text.strip())
    except ValueError:
        return default
