"""G-code writer: per-layer toolpaths + profile -> G-code text for Marlin 2, Marlin 1, Klipper, RepRapFirmware.

Two steps, so the build time can be estimated on the body before the header (which shows it) is written:

    body = render_body(layers, profile, bed_offset)          # executable G-code, filament totals
    seconds = estimate(body.items, profile)                  # e.g. gcodegen.estimate (or body.text)
    text = assemble(body, estimated_time_s=seconds)          # header + body + config footer

`write_gcode(...)` does all of it in one call (and writes atomically when given a path).

Extrusion: E per mm of path = stadium cross-section ((w − h)·h + π(h/2)²) × extrusion multiplier /
filament cross-section, with w the path width and h the layer's own height. Coordinates are machine
coordinates (part XY + bed_offset). Numbers: X/Y/Z 3 decimals, E 5 decimals, F integer mm/min, never "-0.000".
Output is a pure function of the inputs (no dates), so the same inputs give the same bytes.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, TextIO

import numpy as np

from gcodegen.bead import e_per_mm, filament_area, stadium_area  # noqa: F401 (re-exported: callers import them from here)
from gcodegen.estimate import GcodeItems, MoveBlock, format_duration
from gcodegen.profile import Profile, toml_literal
from gcodegen.toolpath import KINDS, LayerPaths, Path
from holeopt.errors import UserError

COMMENT_STYLES = ("prusaslicer", "cura")

#: our path kind -> PrusaSlicer ;TYPE: name (GCodeProcessor / G-code viewer roles)
PRUSA_TYPES = {
    "skirt": "Skirt/Brim",
    "brim": "Skirt/Brim",
    "support": "Support material",
    "support_interface": "Support material interface",
    "perimeter": "Perimeter",
    "external_perimeter": "External perimeter",
    "internal_infill": "Internal infill",
    "solid_infill": "Solid infill",
    "top_solid_infill": "Top solid infill",
    "bridge_infill": "Bridge infill",
}
#: our path kind -> Cura ;TYPE: name
CURA_TYPES = {
    "skirt": "SKIRT",
    "brim": "SKIRT",
    "support": "SUPPORT",
    "support_interface": "SUPPORT-INTERFACE",
    "perimeter": "WALL-INNER",
    "external_perimeter": "WALL-OUTER",
    "internal_infill": "FILL",
    "solid_infill": "SKIN",
    "top_solid_infill": "SKIN",
    "bridge_infill": "SKIN",
}
#: our path kind -> key of [speeds]
SPEED_KEYS = {
    "skirt": "skirt",
    "brim": "skirt",
    "support": "support",
    "support_interface": "support",
    "perimeter": "perimeter",
    "external_perimeter": "external_perimeter",
    "internal_infill": "internal_infill",
    "solid_infill": "solid_infill",
    "top_solid_infill": "top_solid_infill",
    "bridge_infill": "bridge",
}
#: printer.flavor -> Cura ;FLAVOR: value
CURA_FLAVORS = {"marlin2": "Marlin", "marlin": "Marlin", "klipper": "Marlin", "reprapfirmware": "RepRap (RepRap)"}

GENERATOR = "stl2gcode"
#: path kinds that print no part of the part (a G-code of only these is refused)
_NOT_THE_PART = ("skirt", "brim", "support", "support_interface")
_XY_EPS = 5e-4  # half a unit of the 3rd decimal: points closer than this print as the same point


def generator_version() -> str:
    """The stl2gcode version (holeopt.__version__, which pyproject.toml reads; no package metadata
    lookup, whose import costs 15 ms of every run)."""
    from holeopt import __version__

    return __version__


# ---------------------------------------------------------------------------------------------
# number formatting
# ---------------------------------------------------------------------------------------------


def fmt_fixed(value: float, digits: int) -> str:
    """Fixed-point with `digits` decimals, never '-0.000'."""
    s = f"{value:.{digits}f}"
    if s.startswith("-") and float(s) == 0.0:
        s = s[1:]
    return s


def fmt_num(value: float, digits: int = 4) -> str:
    """Shortest of up to `digits` decimals: 215.0 -> '215', 0.45 -> '0.45'."""
    s = fmt_fixed(value, digits)
    if "." in s:
        s = s.rstrip("0").rstrip(".")
    return "0" if s in ("", "-0") else s


def _round_arr(a: np.ndarray, digits: int) -> np.ndarray:
    """Round for printing; +0.0 turns -0.0 into 0.0 so '%.3f' never prints '-0.000'."""
    return np.round(a, digits) + 0.0


def _feed(speed_mm_s: float) -> int:
    return max(1, int(round(speed_mm_s * 60.0)))


# ---------------------------------------------------------------------------------------------
# extrusion geometry
# ---------------------------------------------------------------------------------------------


# the bead cross-section model lives in gcodegen.bead (one model for the writer, the twin, the estimator)


# ---------------------------------------------------------------------------------------------
# placeholders
# ---------------------------------------------------------------------------------------------

#: placeholders of start/end G-code besides the generic {section.key} form (profiles/README.md)
PLACEHOLDERS = (
    "temperature",
    "first_layer_temperature",
    "bed_temperature",
    "first_layer_bed_temperature",
    "nozzle_diameter",
    "filament_diameter",
    "first_layer_height",
    "bed_size_x",
    "bed_size_y",
    "bed_max_x",
    "bed_max_y",
    "bed_center_x",
    "bed_center_y",
    "origin_x",
    "origin_y",
    "max_height",
    "layer_count",
    "max_layer_z",
    "park_z",
    "print_min_x",
    "print_min_y",
    "print_max_x",
    "print_max_y",
    "printer_name",
    "material_name",
    "flavor",
    "fan_speed_pwm",
)


def _placeholder_value(v: Any) -> str:
    from gcodegen.macros import format_value

    return format_value(float(v) if isinstance(v, int) and not isinstance(v, bool) else v)


def placeholder_variables(profile: Profile, context: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Every placeholder name -> its value (number, text, bool or a tuple), for the profile and the
    print (`context` adds or replaces): what the template language (gcodegen.macros) computes with."""
    p, m = profile.printer, profile.material
    vals: dict[str, Any] = {
        "temperature": m.temperature,
        "first_layer_temperature": m.first_layer_temperature,
        "bed_temperature": m.bed_temperature,
        "first_layer_bed_temperature": m.first_layer_bed_temperature,
        "nozzle_diameter": p.nozzle_diameter,
        "filament_diameter": p.filament_diameter,
        "first_layer_height": p.first_layer_height,
        "bed_size_x": p.bed_size[0],
        "bed_size_y": p.bed_size[1],
        "bed_max_x": p.origin[0] + p.bed_size[0],
        "bed_max_y": p.origin[1] + p.bed_size[1],
        "bed_center_x": p.origin[0] + p.bed_size[0] / 2.0,
        "bed_center_y": p.origin[1] + p.bed_size[1] / 2.0,
        "origin_x": p.origin[0],
        "origin_y": p.origin[1],
        "max_height": p.max_height,
        "layer_count": 0,
        "max_layer_z": 0.0,
        "park_z": min(10.0, p.max_height),
        "print_min_x": p.origin[0],
        "print_min_y": p.origin[1],
        "print_max_x": p.origin[0] + p.bed_size[0],
        "print_max_y": p.origin[1] + p.bed_size[1],
        "printer_name": p.name,
        "material_name": m.name,
        "flavor": p.flavor,
        "fan_speed_pwm": int(round(255 * profile.cooling.fan_speed / 100.0)),
    }
    if context:
        vals.update(context)
    vals.update(profile.to_flat_dict())
    return vals


def placeholder_values(profile: Profile, context: Mapping[str, Any] | None = None) -> dict[str, str]:
    """Every placeholder name -> its text, for the profile and the print (`context` adds or replaces)."""
    return {k: _placeholder_value(v) for k, v in placeholder_variables(profile, context).items()}


def substitute_placeholders(template: str, values: Mapping[str, Any], where: str = "G-code") -> str:
    """The template evaluated with `values` (name -> value, see `placeholder_variables`): {name}
    placeholders and PrusaSlicer's common macro subset (gcodegen.macros); '{{' and '}}' give literal braces.
    An unknown name, an unclosed '{', a template setting used as a placeholder, or a value with a line
    break is a UserError."""
    from gcodegen.macros import render
    from gcodegen.profile import TEMPLATE_KEYS

    refused = {k: "a G-code template cannot include another" for k in TEMPLATE_KEYS}
    return render(template, values, where, unknown=lambda name: unknown_placeholder(name, values, where), refused=refused)


def unknown_placeholder(name: str, values: Mapping[str, Any], where: str) -> UserError:
    """The error for a placeholder that is not one of `values`, with the close matches."""
    import difflib

    close = difflib.get_close_matches(name, list(values), n=3, cutoff=0.6)
    hint = f"; did you mean {', '.join('{' + c + '}' for c in close)}?" if close else ""
    return UserError(
        f"{where}: unknown placeholder {{{name}}}{hint} (placeholders: {', '.join(PLACEHOLDERS)}, or any "
        f"{{section.key}}; write {{{{ and }}}} for literal braces)"
    )


#: temperature commands in start / end G-code: hotend (M104, M109, M568, RepRapFirmware G10 P…) and bed
_TEMPERATURE_CMD = re.compile(r"^\s*(?:(?P<hotend>M104|M109|M568|G10(?=.*\bP\d))|(?P<bed>M140|M190))\b(?P<words>.*)$", re.I)


def check_template_temperatures(gcode: str, profile: Profile, where: str) -> None:
    """UserError when the (evaluated) start or end G-code sets a hotend or bed temperature above the
    material's (the larger of its two temperatures) — or above the absolute caps of the profile schema."""
    from gcodegen.profile import BED_TEMPERATURE, HOTEND_TEMPERATURE

    m = profile.material
    hot = min(max(m.temperature, m.first_layer_temperature), HOTEND_TEMPERATURE.hi)
    bed = min(max(m.bed_temperature, m.first_layer_bed_temperature), BED_TEMPERATURE.hi)
    for number, line in enumerate(gcode.split("\n"), 1):
        match = _TEMPERATURE_CMD.match(line.split(";", 1)[0])
        if not match:
            continue
        is_hotend = match.group("hotend") is not None
        top = hot if is_hotend else bed
        for word in re.finditer(r"\b([SR])\s*(-?\d+(?:\.\d*)?|-?\.\d+)", match.group("words"), re.I):
            value = float(word.group(2))
            if value > top + 1e-9:
                keys = "material.temperature / first_layer_temperature" if is_hotend else \
                    "material.bed_temperature / first_layer_bed_temperature"
                raise UserError(
                    f"{where} line {number}: {line.strip()!r} sets the {'hotend' if is_hotend else 'bed'} to "
                    f"{value:g} °C, above the material's {top:g} °C ({keys}); lower it or set the material's temperature"
                )


# ---------------------------------------------------------------------------------------------
# flavour-specific commands
# ---------------------------------------------------------------------------------------------


def limits_gcode(profile: Profile) -> list[str]:
    """The machine-limit commands for the printer's flavour ([] when limits.emit_limits is false).

    marlin2: M201, M203 (mm/s), M204 P R T, M205 X Y Z E, M205 S T, M205 J (when junction_deviation > 0)
    marlin:  the same without M205 J
    klipper: SET_VELOCITY_LIMIT VELOCITY ACCEL SQUARE_CORNER_VELOCITY
    reprapfirmware: M201, M203 (mm/min, I = minimum feedrate), M204 P T, M566 (mm/min)
    """
    lim = profile.limits
    if not lim.emit_limits:
        return []
    flavor = profile.printer.flavor
    fx, fy, fz, fe = lim.max_feedrate
    ax, ay, az, ae = lim.max_acceleration
    jx, jy, jz, je = lim.jerk

    def i(v: float) -> int:
        return int(v + 0.5)

    if flavor == "klipper":
        return [
            f"SET_VELOCITY_LIMIT VELOCITY={fmt_num(min(fx, fy), 2)} ACCEL={fmt_num(lim.print_acceleration, 2)} "
            f"SQUARE_CORNER_VELOCITY={fmt_num(lim.square_corner_velocity, 2)} "
            "; sets velocity (mm/sec), acceleration (mm/sec^2) and square corner velocity (mm/sec)"
        ]
    out = [f"M201 X{i(ax)} Y{i(ay)} Z{i(az)} E{i(ae)} ; sets maximum accelerations, mm/sec^2"]
    if flavor == "reprapfirmware":
        minimum = f" I{i(lim.minimum_feedrate * 60)}" if lim.minimum_feedrate > 0 else ""
        out += [
            f"M203 X{i(fx * 60)} Y{i(fy * 60)} Z{i(fz * 60)} E{i(fe * 60)}{minimum} ; sets maximum feedrates, mm/min",
            f"M204 P{i(lim.print_acceleration)} T{i(lim.travel_acceleration)} ; sets print and travel acceleration, mm/sec^2",
            f"M566 X{jx * 60:.2f} Y{jy * 60:.2f} Z{jz * 60:.2f} E{je * 60:.2f} ; sets the jerk limits, mm/min",
        ]
        return out
    out += [
        f"M203 X{i(fx)} Y{i(fy)} Z{i(fz)} E{i(fe)} ; sets maximum feedrates, mm/sec",
        f"M204 P{i(lim.print_acceleration)} R{i(lim.retract_acceleration)} T{i(lim.travel_acceleration)} "
        "; sets acceleration (P, T) and retract acceleration (R), mm/sec^2",
        f"M205 X{jx:.2f} Y{jy:.2f} Z{jz:.2f} E{je:.2f} ; sets the jerk limits, mm/sec",
        f"M205 S{i(lim.minimum_feedrate)} T{i(lim.minimum_travel_feedrate)} "
        "; sets the minimum extruding and travel feed rate, mm/sec",
    ]
    if flavor == "marlin2" and lim.junction_deviation > 0:
        out.append(f"M205 J{lim.junction_deviation:.3f} ; sets the junction deviation, mm")
    return out


def hotend_temperature_gcode(profile: Profile, temperature: float, wait: bool) -> list[str]:
    """Set (and optionally wait for) the hotend temperature: M104/M109, or G10 P0 S + M116 P0 on RepRapFirmware."""
    t = fmt_num(temperature, 1)
    if profile.printer.flavor == "reprapfirmware":
        out = [f"G10 P0 S{t} ; set temperature"]
        if wait:
            out.append("M116 P0 ; wait for temperature to be reached")
        return out
    if wait:
        return [f"M109 S{t} ; set temperature and wait for it to be reached"]
    return [f"M104 S{t} ; set temperature"]


def bed_temperature_gcode(profile: Profile, temperature: float, wait: bool) -> list[str]:
    t = fmt_num(temperature, 1)
    if wait:
        return [f"M190 S{t} ; set bed temperature and wait for it to be reached"]
    return [f"M140 S{t} ; set bed temperature"]


def fan_gcode(percent: float) -> str:
    if percent <= 0:
        return "M107 ; disable fan"
    return f"M106 S{int(round(255 * min(percent, 100.0) / 100.0))} ; enable fan"


_HOTEND_CMD = re.compile(r"^\s*(M104|M109|M568)\b|^\s*G10\b.*\bS\d", re.M | re.I)
_BED_CMD = re.compile(r"^\s*(M140|M190)\b", re.M | re.I)


def _template_lines(gcode: str) -> list[str]:
    """The lines of evaluated start / end G-code, without blank lines at its ends. Lines end at LF only:
    the profile admits no other line break in a template, and a value cannot bring one."""
    body = gcode.strip("\n")
    return body.split("\n") if body else []


def _strip_comments(gcode: str) -> str:
    return "\n".join(line.split(";", 1)[0] for line in gcode.splitlines())


def start_gcode_heats(start_gcode: str, rendered: str | None = None) -> tuple[bool, bool]:
    """(sets hotend temperature, sets bed temperature): true when the start G-code (`rendered`: as
    evaluated, else the template) has the M-codes, or hands the first-layer temperature to a macro
    through its placeholder (Klipper PRINT_START ...)."""
    from gcodegen.macros import names

    code = _strip_comments(start_gcode if rendered is None else rendered)
    used = names(start_gcode, "printer.start_gcode")
    hotend = bool(_HOTEND_CMD.search(code)) or bool(used & {"first_layer_temperature", "material.first_layer_temperature"})
    bed = bool(_BED_CMD.search(code)) or bool(used & {"first_layer_bed_temperature", "material.first_layer_bed_temperature"})
    return hotend, bed


# ---------------------------------------------------------------------------------------------
# the body
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class GcodeBody:
    """Executable G-code (start G-code, layers, end G-code) without header and config footer.

    Attributes:
        text: the G-code, '\\n'-terminated lines.
        profile: the effective settings used.
        comment_style: "prusaslicer" or "cura".
        layer_count: number of layers.
        layer_z: (L,) z_top of each layer, mm.
        layer_offsets: (L,) character offset in `text` where each layer's first line starts.
        layer_times_s: (L,) simple per-layer time (length / feedrate, no acceleration), after slow-down, s.
        slowed_layers: indices of layers slowed down for the minimum layer time.
        filament_mm: filament length extruded (retractions excluded), mm.
        filament_cm3: its volume, cm³.
        filament_g: its mass from material.density, g.
        filament_cost: material.cost per kg × mass.
        bounds_min, bounds_max: (3,) extents of the extrusions in machine coordinates, mm.
        items: the same G-code in print order as text chunks and one gcodegen.estimate.MoveBlock
            per extrusion run (its numbers exactly as the text reads them), so that
            ``estimate_gcode(body.items, ...)`` need not parse those lines; ``items.text() == text``.
    """

    text: str
    profile: Profile
    comment_style: str
    layer_count: int
    layer_z: tuple[float, ...]
    layer_offsets: tuple[int, ...]
    layer_times_s: tuple[float, ...]
    slowed_layers: tuple[int, ...]
    filament_mm: float
    filament_cm3: float
    filament_g: float
    filament_cost: float
    bounds_min: tuple[float, float, float]
    bounds_max: tuple[float, float, float]
    extra: Mapping[str, Any] = field(default_factory=dict)
    items: GcodeItems = GcodeItems()


@dataclass
class _PreparedPath:
    kind: str
    width: float
    pts: np.ndarray  # (k+1, 2) rounded machine XY, start first, closing point included
    seg: np.ndarray  # (k,) segment lengths of the rounded points
    length: float
    speed: float  # mm/s, before slow-down


def _checked_points(path: Path) -> np.ndarray:
    """(N, 2) float64 points of `path`; ValueError on an unknown kind, bad shape, non-finite value or width."""
    if path.kind not in KINDS:
        raise ValueError(f"path kind {path.kind!r} is not one of {KINDS}")
    pts = np.asarray(path.points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"path points must be (N, 2), got {pts.shape}")
    if not (path.width > 0 and math.isfinite(path.width)):
        raise ValueError(f"path width must be > 0, got {path.width}")
    return pts


def _prepare_paths(paths: Sequence[Path], offset: np.ndarray) -> list[_PreparedPath]:
    """The printable ones of `paths` in machine coordinates: rounded to what prints, closing point
    added to loops, points that print the same as the one before dropped. All paths of a layer in
    one vectorised pass; speeds are left at 0."""
    pieces, owners = [], []
    for k, path in enumerate(paths):
        pts = _checked_points(path)
        if len(pts) == 0:
            continue
        pieces.append(np.vstack([pts, pts[:1]]) if path.closed and len(pts) > 1 else pts)
        owners.append(k)
    if not pieces:
        return []
    sizes = np.array([len(piece) for piece in pieces])
    starts = np.cumsum(sizes) - sizes
    every = np.concatenate(pieces)
    if not np.all(np.isfinite(every)):
        raise ValueError("path points must be finite")
    every = _round_arr(every + offset, 3)
    keep = np.ones(len(every), dtype=bool)
    keep[1:] = np.any(np.abs(np.diff(every, axis=0)) > _XY_EPS, axis=1)
    keep[starts] = True  # a path's first point is always printed
    kept_sizes = np.add.reduceat(keep, starts)
    every = every[keep]
    seg_all = np.hypot(*np.diff(every, axis=0).T)  # seg_all[j] runs from every[j] to every[j + 1]
    out = []
    begin = 0
    for k, size in zip(owners, kept_sizes.tolist()):
        end = begin + size
        if size >= 2:
            path = paths[k]
            seg = seg_all[begin : end - 1]
            out.append(_PreparedPath(path.kind, float(path.width), every[begin:end], seg, float(seg.sum()), 0.0))
        begin = end
    return out


def _slowdown(lengths: np.ndarray, speeds: np.ndarray, fixed_time: float, min_time: float, min_speed: float) -> tuple[np.ndarray, bool]:
    """Scale extrusion speeds by one factor k ≤ 1 (never below min(speed, min_speed)) so that the layer
    takes at least `min_time`; returns (new speeds, slowed?)."""
    if min_time <= 0 or len(lengths) == 0:
        return speeds, False
    t = float(np.sum(lengths / speeds)) + fixed_time
    if t >= min_time:
        return speeds, False
    floor = np.minimum(speeds, min_speed)
    target = min_time - fixed_time
    slowest = float(np.sum(lengths / floor))
    if slowest <= target:
        return floor, True
    lo, hi = 0.0, 1.0  # time(k) decreases with k; find k with time(k) == target
    for _ in range(60):
        k = 0.5 * (lo + hi)
        if float(np.sum(lengths / np.maximum(speeds * k, floor))) > target:
            lo = k
        else:
            hi = k
    return np.maximum(speeds * lo, floor), True


class _Emitter:
    """Tracks machine state (position, E axis, retraction, feedrate) while writing lines."""

    def __init__(self, profile: Profile):
        self.p = profile
        self.relative = profile.printer.relative_e
        self.travel_cmd = "G0" if profile.printer.use_g0_travel else "G1"
        r = profile.retraction
        deretract_speed = r.deretract_speed if r.deretract_speed > 0 else r.speed
        self.retract_len = r.length
        self.retract_f = _feed(r.speed)
        self.deretract_f = _feed(deretract_speed)
        self.retract_time = r.length / r.speed + r.length / deretract_speed  # a retract and its unretract, s
        self.travel_f = _feed(profile.speeds.travel)
        self.z_f = _feed(profile.speeds.z)
        cool = profile.cooling
        self.fan_layer = cool.disable_fan_first_layers if cool.fan_speed > 0 else None  # the fan starts here
        self.chunks: list[str] = []
        self.length = 0  # characters written so far
        self.items: list[str | MoveBlock] = []  # text chunks and MoveBlocks of chunks[:text_from]
        self.text_from = 0
        self.e = 0.0  # E axis value (absolute mode)
        self.retracted = 0.0
        self.f: int | None = None
        self.x: float | None = None
        self.y: float | None = None
        self.z: float | None = None
        self.filament = 0.0

    def write(self, text: str) -> None:
        self.chunks.append(text)
        self.length += len(text)

    def line(self, text: str) -> None:
        self.write(text + "\n")

    def _close_text(self) -> None:
        """Move what was written since the last MoveBlock into `items` as one text chunk."""
        if len(self.chunks) > self.text_from:
            self.items.append("".join(self.chunks[self.text_from :]))
        self.text_from = len(self.chunks)

    def gcode_items(self) -> GcodeItems:
        """Everything written so far as text chunks and MoveBlocks."""
        self._close_text()
        return GcodeItems(self.items)

    def _add_block(self, xye: np.ndarray, feed: int, sets_feed: bool) -> None:
        """Record the lines written since `_close_text` as a MoveBlock of the (k, 3) X, Y, E they print.

        The values are the printed ones (rounded to 3 and 5 decimals, they read back as the same
        floats); Z is the current Z as its ``G1 Z`` line printed it. Unknown Z: they stay text.
        """
        if self.z is None:
            return
        targets = np.empty((len(xye), 4))
        targets[:, :2] = xye[:, :2]
        targets[:, 2] = float(fmt_fixed(self.z, 3))
        targets[:, 3] = xye[:, 2]
        text = "".join(self.chunks[self.text_from :])
        self.items.append(MoveBlock(targets, float(feed), sets_feed, len(xye), text))
        self.text_from = len(self.chunks)

    def _e_word(self, de: float) -> str:
        if self.relative:
            return "E" + fmt_fixed(de, 5)
        self.e += de
        return "E" + fmt_fixed(self.e, 5)

    def reset_e(self) -> None:
        if not self.relative:
            self.line("G92 E0 ; reset extrusion distance")
            self.e = 0.0

    def retract(self) -> float:
        """Retract if not yet retracted; returns the time taken (s)."""
        if self.retract_len <= 0 or self.retracted > 0:
            return 0.0
        self.line(f"G1 {self._e_word(-self.retract_len)} F{self.retract_f} ; retract")
        self.f = self.retract_f
        self.retracted = self.retract_len
        return self.retract_len / self.p.retraction.speed

    def unretract(self) -> None:
        if self.retracted <= 0:
            return
        self.line(f"G1 {self._e_word(self.retracted)} F{self.deretract_f} ; unretract")
        self.f = self.deretract_f
        self.retracted = 0.0

    def move_z(self, z: float, comment: str = "") -> None:
        if self.z is not None and abs(z - self.z) < 5e-4:
            return
        self.line(f"G1 Z{fmt_fixed(z, 3)} F{self.z_f}" + (f" ; {comment}" if comment else ""))
        self.f = self.z_f
        self.z = z

    def travel(self, x: float, y: float) -> None:
        self.line(f"{self.travel_cmd} X{fmt_fixed(x, 3)} Y{fmt_fixed(y, 3)} F{self.travel_f}")
        self.f = self.travel_f
        self.x, self.y = x, y

    def extrude(self, pts: np.ndarray, seg: np.ndarray, epm: float, feed: int) -> None:
        """Extrusion moves along pts[1:], E from the segment lengths × epm, at feedrate `feed`."""
        de = seg * epm
        self.filament += float(de.sum())
        if self.relative:
            evals = _round_arr(de, 5)
        else:
            evals = _round_arr(self.e + np.cumsum(de), 5)
            self.e = float(self.e + de.sum())
        body = np.column_stack([pts[1:], evals])
        flat = body.ravel().tolist()
        first = "G1 X%.3f Y%.3f E%.5f" % tuple(flat[:3])
        sets_feed = feed != self.f
        if sets_feed:
            first += f" F{feed}"
            self.f = feed
        self._close_text()
        self.write(first + "\n")
        if len(body) > 1:
            self.write(("G1 X%.3f Y%.3f E%.5f\n" * (len(body) - 1)) % tuple(flat[3:]))
        self._add_block(body, feed, sets_feed)
        self.x, self.y = float(pts[-1, 0]), float(pts[-1, 1])


def render_body(
    layers: Iterable[LayerPaths],
    profile: Profile,
    bed_offset: Sequence[float] = (0.0, 0.0),
    comment_style: str = "prusaslicer",
    check_bounds: bool = True,
) -> GcodeBody:
    """The executable G-code for `layers` (see the module docstring); no header, no config footer.

    Args:
        layers: layers in print order, z_top increasing; each layer's paths in print order. Any
            iterable: each layer is rendered as it comes (e.g. from gcodegen.regions.iter_layers,
            while later layers are still being planned) and not kept.
        profile: effective settings (gcodegen.profile.load_profile).
        bed_offset: (2,) added to every path point to give machine coordinates.
        comment_style: "prusaslicer" (;LAYER_CHANGE ;Z: ;HEIGHT: ;TYPE: ;WIDTH:) or "cura" (;LAYER: ;TYPE:).
        check_bounds: raise UserError when extrusions leave the bed or the top exceeds max_height.
    """
    if comment_style not in COMMENT_STYLES:
        raise ValueError(f"comment_style must be one of {COMMENT_STYLES}, got {comment_style!r}")
    offset = np.asarray(bed_offset, dtype=np.float64).reshape(2)
    prusa = comment_style == "prusaslicer"
    p, mat = profile.printer, profile.material

    # -- layers first, into their own emitter: the preamble needs the print's bounds and layer
    # count, and leaves the machine state as a fresh emitter has it (nothing moved, E = 0) -------
    em = _Emitter(profile)
    lo = np.full(2, np.inf)
    hi = np.full(2, -np.inf)
    layer_z: list[float] = []
    layer_offsets, layer_times, slowed = [], [], []
    prints_part = False
    for li, lay in enumerate(layers):
        if not (lay.height > 0 and lay.z_top > (layer_z[-1] if layer_z else 0.0) - 1e-9):
            raise ValueError(f"layer {lay.index}: z_top {lay.z_top} and height {lay.height} must increase / be > 0")
        row = _prepare_row(lay, li, offset, profile)
        prints_part = prints_part or any(pp.kind not in _NOT_THE_PART for pp in row)
        if row:
            every = np.concatenate([pp.pts for pp in row])
            lo = np.minimum(lo, every.min(axis=0))
            hi = np.maximum(hi, every.max(axis=0))
        layer_z.append(float(lay.z_top))
        layer_offsets.append(em.length)
        seconds, was_slowed = _emit_layer(em, li, lay, row, profile, prusa)
        layer_times.append(seconds)
        if was_slowed:
            slowed.append(li)
    if not layer_z:
        raise UserError("nothing to print: there are no layers (is the part empty, or thinner than the first layer?)")
    if not prints_part:
        raise UserError(
            f"nothing of the part prints: its {len(layer_z)} layer(s) hold no line of "
            f"{profile.print.extrusion_width:g} mm (too small or too thin, or not a closed solid); is the STL in metres "
            "or inches? scale it to mm"
        )
    if not np.all(np.isfinite(lo)):
        lo = hi = offset.copy()
    z_max = layer_z[-1]
    if check_bounds:
        _check_bounds(lo, hi, z_max, p)

    context = {
        "layer_count": len(layer_z),
        "max_layer_z": z_max,
        "park_z": min(z_max + 10.0, p.max_height),
        "print_min_x": float(lo[0]),
        "print_min_y": float(lo[1]),
        "print_max_x": float(hi[0]),
        "print_max_y": float(hi[1]),
    }
    values = placeholder_variables(profile, context)
    start = substitute_placeholders(p.start_gcode, values, "printer.start_gcode")
    end = substitute_placeholders(p.end_gcode, values, "printer.end_gcode")
    check_template_temperatures(start, profile, "printer.start_gcode")
    check_template_temperatures(end, profile, "printer.end_gcode")
    pre = _Emitter(profile)
    _emit_preamble(pre, profile, start, prusa, len(layer_z))

    # -- end -------------------------------------------------------------------------------------
    em.retract()
    if em.fan_layer is not None and em.fan_layer < len(layer_z):
        em.line("M107 ; disable fan")
    if prusa:
        em.line(";TYPE:Custom")
    for line in _template_lines(end):
        em.line(line.rstrip())

    mm = em.filament
    cm3 = mm * filament_area(profile) / 1000.0
    grams = cm3 * mat.density
    return GcodeBody(
        text="".join(pre.chunks) + "".join(em.chunks),
        items=GcodeItems(pre.gcode_items() + em.gcode_items()),
        profile=profile,
        comment_style=comment_style,
        layer_count=len(layer_z),
        layer_z=tuple(layer_z),
        layer_offsets=tuple(pre.length + k for k in layer_offsets),
        layer_times_s=tuple(layer_times),
        slowed_layers=tuple(slowed),
        filament_mm=mm,
        filament_cm3=cm3,
        filament_g=grams,
        filament_cost=grams / 1000.0 * mat.cost,
        bounds_min=(float(lo[0]), float(lo[1]), layer_z[0]),
        bounds_max=(float(hi[0]), float(hi[1]), z_max),
    )


def _prepare_row(lay: LayerPaths, li: int, offset: np.ndarray, profile: Profile) -> list[_PreparedPath]:
    """The layer's printable paths in machine coordinates, with their speeds before slow-down."""
    sp = profile.speeds
    row = _prepare_paths(lay.paths, offset)
    for pp in row:
        pp.speed = sp.first_layer if li == 0 else sp[SPEED_KEYS[pp.kind]]
    return row


def _check_bounds(lo: np.ndarray, hi: np.ndarray, z_max: float, p) -> None:
    """UserError when the extrusions (XY bounds lo, hi (2,)) leave the bed or the print is too tall."""
    bmin = np.asarray(p.origin)
    bmax = bmin + np.asarray(p.bed_size)
    if np.any(lo < bmin - 1e-3) or np.any(hi > bmax + 1e-3):
        raise UserError(
            f"the print spans X {lo[0]:.1f}..{hi[0]:.1f}, Y {lo[1]:.1f}..{hi[1]:.1f} mm but the bed of "
            f"{p.name} is X {bmin[0]:g}..{bmax[0]:g}, Y {bmin[1]:g}..{bmax[1]:g}; scale or reorient the part, "
            f"reduce skirt/brim, or choose a bigger printer"
        )
    if z_max > p.max_height + 1e-6:
        raise UserError(
            f"the print is {z_max:.2f} mm tall but {p.name} prints at most {p.max_height:g} mm; "
            f"scale or reorient the part, or choose a taller printer"
        )


def _emit_preamble(em: _Emitter, profile: Profile, start: str, prusa: bool, layer_count: int) -> None:
    """Limits, fan off, heat-up (unless the start G-code heats), the start G-code, units and modes."""
    p, mat = profile.printer, profile.material
    for line in limits_gcode(profile):
        em.line(line)
    em.line("M107 ; disable fan")
    if p.flavor == "reprapfirmware":
        em.line("T0 ; select tool 0")
    heats_hotend, heats_bed = start_gcode_heats(p.start_gcode, start)
    if not heats_bed and mat.first_layer_bed_temperature > 0:
        for line in bed_temperature_gcode(profile, mat.first_layer_bed_temperature, wait=False):
            em.line(line)
    if not heats_hotend and mat.first_layer_temperature > 0:
        for line in hotend_temperature_gcode(profile, mat.first_layer_temperature, wait=False):
            em.line(line)
    if not heats_bed and mat.first_layer_bed_temperature > 0:
        for line in bed_temperature_gcode(profile, mat.first_layer_bed_temperature, wait=True):
            em.line(line)
    if not heats_hotend and mat.first_layer_temperature > 0:
        for line in hotend_temperature_gcode(profile, mat.first_layer_temperature, wait=True):
            em.line(line)
    if prusa:
        em.line(";TYPE:Custom")
    for line in _template_lines(start):
        em.line(line.rstrip())
    em.line("G21 ; set units to millimeters")
    em.line("G90 ; use absolute coordinates")
    em.line("M83 ; use relative distances for extrusion" if em.relative else "M82 ; use absolute distances for extrusion")
    em.reset_e()
    if not prusa:
        em.line(f";LAYER_COUNT:{layer_count}")


def _emit_layer(em: _Emitter, li: int, lay: LayerPaths, row: list[_PreparedPath], profile: Profile,
                prusa: bool) -> tuple[float, bool]:
    """Write layer `li`: its comments, temperature/fan changes and paths with travels and retractions.

    Returns (the simple time model of the layer, s; whether the minimum layer time slowed it).
    """
    sp, cool, mat, r = profile.speeds, profile.cooling, profile.material, profile.retraction
    types = PRUSA_TYPES if prusa else CURA_TYPES
    retract_time = em.retract_time
    z = float(lay.z_top)
    h = float(lay.height)

    # simple time model of the layer, then the minimum-layer-time slow-down
    cur = None if em.x is None else np.array([em.x, em.y])
    fixed = abs(z - (em.z if em.z is not None else 0.0)) / sp.z
    travels = []
    for pp in row:
        d = 0.0 if cur is None else float(np.hypot(*(pp.pts[0] - cur)))
        retracting = d > r.min_travel and r.length > 0
        travels.append((d, retracting))
        fixed += d / sp.travel + (retract_time + 2 * r.z_hop / sp.z if retracting else 0.0)
        cur = pp.pts[-1]
    if r.retract_on_layer_change and r.length > 0:
        fixed += retract_time
    lengths = np.array([pp.length for pp in row])
    speeds = np.array([pp.speed for pp in row])
    speeds, was_slowed = _slowdown(lengths, speeds, fixed, cool.min_layer_time, cool.min_print_speed)
    seconds = fixed + (float(np.sum(lengths / speeds)) if len(row) else 0.0)

    if prusa:
        em.line(";LAYER_CHANGE")
        em.line(f";Z:{fmt_num(z)}")
        em.line(f";HEIGHT:{fmt_num(h)}")
    else:
        em.line(f";LAYER:{li}")
    em.reset_e()
    if r.retract_on_layer_change:
        em.retract()
    if li == 1:
        if mat.temperature != mat.first_layer_temperature and mat.temperature > 0:
            for line in hotend_temperature_gcode(profile, mat.temperature, wait=False):
                em.line(line)
        if mat.bed_temperature != mat.first_layer_bed_temperature:
            for line in bed_temperature_gcode(profile, mat.bed_temperature, wait=False):
                em.line(line)
    if em.fan_layer is not None and li == em.fan_layer:
        em.line(fan_gcode(cool.fan_speed))
    if not row:
        em.move_z(z)
    last_type = last_width = None
    epm: dict[float, float] = {}  # filament mm per path mm, by width (the layer's height is one)
    for pp, speed, (d, retracting) in zip(row, speeds, travels):
        start_xy = pp.pts[0]
        hop = 0.0
        if em.x is None or d > _XY_EPS:
            if retracting:
                em.retract()
                hop = r.z_hop
            # the layer's own Z move happens here, before the first travel (lifted when hopping)
            em.move_z(z + hop, "lift Z" if hop > 0 else "")
            em.travel(float(start_xy[0]), float(start_xy[1]))
        em.move_z(z, "restore layer Z" if hop > 0 else "")
        em.unretract()
        if types[pp.kind] != last_type:
            em.line(f";TYPE:{types[pp.kind]}")
            last_type = types[pp.kind]
        if prusa and pp.width != last_width:
            em.line(f";WIDTH:{fmt_num(pp.width)}")
            last_width = pp.width
        if pp.width not in epm:
            epm[pp.width] = e_per_mm(pp.width, h, profile)
        em.extrude(pp.pts, pp.seg, epm[pp.width], _feed(float(speed)))
    return seconds, was_slowed


# ---------------------------------------------------------------------------------------------
# header + footer
# ---------------------------------------------------------------------------------------------


def _extra_value(v: Any) -> str:
    if isinstance(v, float):
        return fmt_num(v, 4)
    text = str(v)
    return text.replace("\r", " ").replace("\n", " ")


def header_lines(body: GcodeBody, estimated_time_s: float | None = None, header_extra: Mapping[str, Any] | None = None) -> list[str]:
    """The comment header for `body` in its comment style."""
    prof = body.profile
    version = generator_version()
    extra = dict(header_extra or {})
    if body.comment_style == "cura":
        out = [f";FLAVOR:{CURA_FLAVORS[prof.printer.flavor]}"]
        if estimated_time_s is not None:
            out.append(f";TIME:{int(round(estimated_time_s))}")
        out += [
            f";Filament used: {body.filament_mm / 1000.0:.5f}m",
            f";Layer height: {fmt_num(body.layer_z[1] - body.layer_z[0] if body.layer_count > 1 else body.layer_z[0])}",
            f";MINX:{fmt_fixed(body.bounds_min[0], 3)}",
            f";MINY:{fmt_fixed(body.bounds_min[1], 3)}",
            f";MINZ:{fmt_fixed(body.bounds_min[2], 3)}",
            f";MAXX:{fmt_fixed(body.bounds_max[0], 3)}",
            f";MAXY:{fmt_fixed(body.bounds_max[1], 3)}",
            f";MAXZ:{fmt_fixed(body.bounds_max[2], 3)}",
            f";TARGET_MACHINE.NAME:{_extra_value(prof.printer.name)}",
            f";Generated with {GENERATOR} {version}",
        ]
        out += [f";{_extra_value(k)}:{_extra_value(v)}" for k, v in extra.items()]
        return out
    out = [
        f"; generated by {GENERATOR} {version}",
        f"; printer_name = {_extra_value(prof.printer.name)}",
        f"; material_name = {_extra_value(prof.material.name)}",
        f"; gcode_flavor = {prof.printer.flavor}",
        f"; total layers count = {body.layer_count}",
        f"; filament used [mm] = {body.filament_mm:.2f}",
        f"; filament used [cm3] = {body.filament_cm3:.2f}",
        f"; filament used [g] = {body.filament_g:.2f}",
    ]
    if prof.material.cost > 0:
        out.append(f"; filament cost = {body.filament_cost:.2f}")
    out.append(f"; total filament used [g] = {body.filament_g:.2f}")
    if prof.material.cost > 0:
        out.append(f"; total filament cost = {body.filament_cost:.2f}")
    if estimated_time_s is not None:
        out.append(f"; estimated printing time (normal mode) = {format_duration(estimated_time_s)}")
    out += [f"; {_extra_value(k)} = {_extra_value(v)}" for k, v in extra.items()]
    return out


def footer_lines(body: GcodeBody) -> list[str]:
    """'; stl2gcode_config = begin' … every effective setting as '; section.key = <TOML literal>' … 'end'."""
    out = [";End of Gcode"] if body.comment_style == "cura" else []
    out.append(f"; {GENERATOR}_config = begin")
    out += [f"; {k} = {toml_literal(v)}" for k, v in body.profile.to_flat_dict().items()]
    out.append(f"; {GENERATOR}_config = end")
    return out


def assemble(body: GcodeBody, estimated_time_s: float | None = None, header_extra: Mapping[str, Any] | None = None) -> str:
    """Header + body + config footer, as one string."""
    head = "\n".join(header_lines(body, estimated_time_s, header_extra)) + "\n\n"
    foot = "\n" + "\n".join(footer_lines(body)) + "\n"
    return head + body.text + foot


def write_gcode(
    layers: Sequence[LayerPaths],
    profile: Profile,
    bed_offset: Sequence[float] = (0.0, 0.0),
    out: str | os.PathLike | TextIO | None = None,
    comment_style: str = "prusaslicer",
    estimated_time_s: float | Callable[[GcodeBody], float] | None = None,
    header_extra: Mapping[str, Any] | None = None,
    check_bounds: bool = True,
) -> str:
    """Render, assemble and (when `out` is given) write the G-code; returns the text.

    `out` is a path (written through holeopt.fileio.atomic_open, so a failure leaves no partial file),
    a text stream, or None. `estimated_time_s` is a number of seconds or a callable taking the
    GcodeBody (e.g. `lambda body: estimate(body.text, profile)`), called once before the header is made.
    """
    body = render_body(layers, profile, bed_offset, comment_style, check_bounds)
    seconds = estimated_time_s(body) if callable(estimated_time_s) else estimated_time_s
    text = assemble(body, seconds, header_extra)
    if out is None:
        return text
    if isinstance(out, (str, os.PathLike)):
        from holeopt.fileio import atomic_open

        with atomic_open(out, "w") as handle:
            handle.write(text)
    else:
        out.write(text)
    return text
