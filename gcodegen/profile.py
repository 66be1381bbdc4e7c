"""Printer and material profiles: TOML files, PrusaSlicer .ini import, `--set` overrides.

Effective settings = schema defaults ← printer file ← material file ← PrusaSlicer .ini (optional)
← `--set section.key=value` overrides, in that order; every layer may set any section. The schema
(`SCHEMA`, documented in profiles/README.md) fixes the sections, keys, types and allowed ranges;
an unknown key or a value of the wrong type is a UserError naming the key and where it came from.

A `Profile` is immutable. Read it with attribute access (`profile.printer.bed_size`,
`profile.speeds.travel`), item access (`profile["printer"]["flavor"]`) or dotted lookup
(`profile.get("printer.flavor")`). Arrays are tuples of floats.
"""

from __future__ import annotations

import difflib
import math
import os
import re
import tomllib
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, NamedTuple

from gcodegen.gcode import flavors
from holeopt.errors import UserError
from holeopt.placement import PlacementParams

_PLACEMENT = PlacementParams()  # the [orient] defaults are holeopt.placement's

FLAVORS = flavors.NAMES  # the printer.flavor choices: one row each in gcodegen.gcode.flavors

# ---------------------------------------------------------------------------------------------
# schema: section -> key -> (type, default, constraint)
#   types: "float", "int", "bool", "str", "float2", "float4"
#   constraints: None, ">0", ">=0", "0..100", ("choice", (...)), Range(lo, hi, ...)
# Limits on what reaches a printer live here (ranges) and in _check_consistency (between keys).
# ---------------------------------------------------------------------------------------------


class Range(NamedTuple):
    """Allowed values lo ≤ v ≤ hi (lo < v when `open_low`); `zero_ok`: 0 is allowed too (0 = off / same as)."""

    lo: float
    hi: float
    unit: str = ""
    open_low: bool = False
    zero_ok: bool = False

    def allows(self, v: float) -> bool:
        return (self.zero_ok and v == 0) or ((self.lo < v if self.open_low else self.lo <= v) and v <= self.hi)

    def text(self) -> str:
        low = f"above {self.lo:g}" if self.open_low else f"at least {self.lo:g}"
        return f"{low} and at most {self.hi:g}{' ' + self.unit if self.unit else ''}" + (" (or 0)" if self.zero_ok else "")


#: layer heights a printer can make, mm (below 10 µm is no FDM layer; the nozzle caps the top, see _check_consistency)
LAYER_HEIGHT = Range(0.01, 2.0, "mm")
#: feed rates, mm/s: slower than 1 mm/s is no print speed (F60); the top is the printer's limits.max_feedrate
SPEED = Range(1.0, 10_000.0, "mm/s")
#: hotend and bed temperatures, °C, whatever the material says (0: do not heat)
HOTEND_TEMPERATURE = Range(0.0, 320.0, "°C")
BED_TEMPERATURE = Range(0.0, 130.0, "°C")
#: characters that end a line somewhere (str.splitlines' set: LF, CR, VT, FF, FS, GS, RS, NEL, LS, PS)
LINE_BREAKS = "\n\r\x0b\x0c\x1c\x1d\x1e\x85\u2028\u2029"
#: G-code templates: the settings whose text is G-code lines (every other string is one line)
TEMPLATE_KEYS = ("printer.start_gcode", "printer.end_gcode")

_GENERIC_START = """G28 ; home all axes
G1 Z5 F600 ; lift nozzle
"""
_GENERIC_END = """M104 S0 ; hotend off
M140 S0 ; bed off
M107 ; fan off
G91
G1 Z5 F600 ; lift nozzle
G90
M84 ; motors off
"""

SCHEMA: dict[str, dict[str, tuple[str, Any, Any]]] = {
    "printer": {
        "name": ("str", "Generic printer", None),
        "flavor": ("str", "marlin2", ("choice", FLAVORS)),
        "bed_size": ("float2", (200.0, 200.0), Range(0.0, 2000.0, "mm", open_low=True)),
        "max_height": ("float", 200.0, Range(0.0, 2000.0, "mm", open_low=True)),
        "origin": ("float2", (0.0, 0.0), Range(-2000.0, 2000.0, "mm")),
        "nozzle_diameter": ("float", 0.4, Range(0.1, 2.0, "mm")),
        "filament_diameter": ("float", 1.75, Range(1.0, 3.5, "mm")),
        "min_layer_height": ("float", 0.07, LAYER_HEIGHT),
        "max_layer_height": ("float", 0.3, LAYER_HEIGHT),
        "first_layer_height": ("float", 0.2, LAYER_HEIGHT),
        "relative_e": ("bool", False, None),
        "use_g0_travel": ("bool", False, None),
        "timestamp": ("bool", False, None),
        "progress_m73": ("bool", True, None),
        "object_labels": ("bool", True, None),
        "thumbnails": ("str", "", None),
        "firmware_retraction": ("bool", False, None),
        "start_gcode": ("str", _GENERIC_START, None),
        "end_gcode": ("str", _GENERIC_END, None),
    },
    "limits": {
        "max_feedrate": ("float4", (200.0, 200.0, 12.0, 120.0), Range(0.0, 10_000.0, "mm/s", open_low=True)),
        "max_acceleration": ("float4", (1000.0, 1000.0, 200.0, 5000.0), ">0"),
        "print_acceleration": ("float", 1250.0, ">=0"),
        "retract_acceleration": ("float", 1250.0, ">=0"),
        "travel_acceleration": ("float", 1250.0, ">=0"),
        "jerk": ("float4", (8.0, 8.0, 0.4, 1.5), ">=0"),
        "junction_deviation": ("float", 0.0, ">=0"),
        "square_corner_velocity": ("float", 5.0, ">=0"),
        "minimum_feedrate": ("float", 0.0, ">=0"),
        "minimum_travel_feedrate": ("float", 0.0, ">=0"),
        "heatup_rate_hotend": ("float", 2.0, ">0"),
        "heatup_rate_bed": ("float", 0.5, ">0"),
        "emit_limits": ("bool", True, None),
    },
    "speeds": {
        "external_perimeter": ("float", 25.0, SPEED),
        "perimeter": ("float", 45.0, SPEED),
        "internal_infill": ("float", 80.0, SPEED),
        "solid_infill": ("float", 60.0, SPEED),
        "top_solid_infill": ("float", 40.0, SPEED),
        "support": ("float", 50.0, SPEED),
        "skirt": ("float", 30.0, SPEED),
        "bridge": ("float", 25.0, SPEED),
        "gap_fill": ("float", 40.0, SPEED),
        "overhang_perimeter": ("float", 15.0, SPEED),
        "travel": ("float", 150.0, SPEED),
        "first_layer": ("float", 20.0, SPEED),
        "z": ("float", 10.0, SPEED),
    },
    "retraction": {
        "length": ("float", 0.8, Range(0.0, 20.0, "mm")),
        "speed": ("float", 35.0, SPEED),
        "deretract_speed": ("float", 0.0, SPEED._replace(zero_ok=True)),
        "z_hop": ("float", 0.0, Range(0.0, 10.0, "mm")),
        "min_travel": ("float", 1.0, ">=0"),
        "retract_on_layer_change": ("bool", True, None),
        "combing": ("bool", True, None),
        "combing_max_distance": ("float", 0.0, ">=0"),
        "combing_max_detour": ("float", 0.0, ">=0"),
        "z_hop_only_when_leaving": ("bool", True, None),
        "wipe": ("bool", False, None),
        "wipe_distance": ("float", 1.0, Range(0.0, 20.0, "mm")),
    },
    "cooling": {
        "fan_speed": ("float", 100.0, "0..100"),
        "bridge_fan_speed": ("float", 100.0, "0..100"),
        "disable_fan_first_layers": ("int", 1, Range(0, 100_000)),
        "min_layer_time": ("float", 8.0, ">=0"),
        "min_print_speed": ("float", 10.0, SPEED),
        "min_fan_speed": ("float", 35.0, "0..100"),
        "fan_below_layer_time": ("float", 60.0, ">=0"),
    },
    "print": {
        "perimeters": ("int", 2, Range(0, 100)),
        "top_thickness": ("float", 0.8, ">=0"),
        "bottom_thickness": ("float", 0.6, ">=0"),
        "infill_density": ("float", 20.0, "0..100"),
        "infill_pattern": ("str", "rectilinear", None),
        "infill_angle": ("float", 45.0, None),
        "external_perimeters_first": ("bool", False, None),
        "gap_fill": ("bool", True, None),
        "thin_walls": ("bool", True, None),
        "gap_fill_min_width": ("float", 0.07, Range(0.0, 6.0, "mm")),
        "bridge_flow_ratio": ("float", 1.0, Range(0.1, 2.0)),
        "top_bottom_pattern": ("str", "monotonic", None),
        "narrow_solid_fill": ("str", "lines", None),
        "combine_every_layers": ("int", 0, Range(0, 100)),
        "hole_cusp_height": ("float", 0.03, Range(0.001, 1.0, "mm")),
        "seam": ("str", "aligned", None),
        "seam_gap": ("float", 15.0, "0..100"),
        "extrusion_width": ("float", 0.45, Range(0.05, 6.0, "mm")),
        "first_layer_width": ("float", 0.5, Range(0.05, 6.0, "mm")),
        "skirt_loops": ("int", 1, Range(0, 100)),
        "skirt_distance": ("float", 3.0, Range(0.0, 1000.0, "mm")),
        "brim_width": ("float", 0.0, Range(0.0, 100.0, "mm")),
        "extrusion_multiplier": ("float", 1.0, Range(0.1, 2.0)),
        "support": ("str", "none", None),
        "support_angle": ("float", 45.0, Range(0.0, 90.0, "°")),
        "support_z_gap": ("float", 0.2, ">=0"),
        "support_xy_gap": ("float", 0.6, ">=0"),
        "support_density": ("float", 20.0, "0..100"),
        "support_interface_layers": ("int", 2, Range(0, 100)),
        "support_interface_density": ("float", 70.0, "0..100"),
        "support_min_area": ("float", 0.5, ">=0"),
    },
    "orient": {  # when --orient auto leaves the as-shipped orientation (holeopt.placement)
        "min_gain": ("float", 100.0 * _PLACEMENT.min_gain, "0..100"),
        "tie": ("float", 100.0 * _PLACEMENT.tie, "0..100"),
        "max_height_ratio": ("float", _PLACEMENT.max_height_ratio, ">0"),
        "min_contact_ratio": ("float", _PLACEMENT.min_contact_ratio, ">=0"),
        "max_overhang_ratio": ("float", _PLACEMENT.max_overhang_ratio, ">=0"),
        "overhang_slack": ("float", _PLACEMENT.overhang_slack_mm2, ">=0"),
    },
    "material": {
        "name": ("str", "PLA", None),
        "temperature": ("float", 210.0, HOTEND_TEMPERATURE),
        "first_layer_temperature": ("float", 215.0, HOTEND_TEMPERATURE),
        "bed_temperature": ("float", 60.0, BED_TEMPERATURE),
        "first_layer_bed_temperature": ("float", 60.0, BED_TEMPERATURE),
        "density": ("float", 1.24, Range(0.0, 30.0, "g/cm³", open_low=True)),
        "cost": ("float", 0.0, Range(0.0, 1e6, "per kg")),
        "pressure_advance": ("float", 0.0, Range(0.0, 2.0, "s (Klipper) / K (Marlin)")),
    },
}

SECTIONS = tuple(SCHEMA)
#: the first layer may be at most this fraction of the nozzle diameter
FIRST_LAYER_NOZZLE_FRACTION = 0.8
#: extrusion widths between these multiples of the nozzle diameter (and at least the layer they print)
WIDTH_NOZZLE_RANGE = (0.5, 3.0)

_TYPE_WORDS = {
    "float": "a number",
    "int": "a whole number",
    "bool": "true or false",
    "str": "a string",
    "float2": "a list of 2 numbers",
    "float4": "a list of 4 numbers (X, Y, Z, E)",
}


def all_keys() -> list[str]:
    """Every `section.key` of the schema, in schema order."""
    return [f"{s}.{k}" for s, keys in SCHEMA.items() for k in keys]


# ---------------------------------------------------------------------------------------------
# the Profile object
# ---------------------------------------------------------------------------------------------


class Section(Mapping):
    """Read-only view of one profile section; keys are also attributes."""

    __slots__ = ("_name", "_data")

    def __init__(self, name: str, data: Mapping[str, Any]):
        object.__setattr__(self, "_name", name)
        object.__setattr__(self, "_data", MappingProxyType(dict(data)))

    def __getattr__(self, key: str) -> Any:
        try:
            return self._data[key]
        except KeyError:
            raise AttributeError(f"profile section [{self._name}] has no key {key!r}") from None

    def __setattr__(self, key, value):
        raise AttributeError("profiles are read-only; use load_profile(..., overrides=[...])")

    def __getitem__(self, key: str) -> Any:
        return self._data[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._data)

    def __len__(self) -> int:
        return len(self._data)

    def __repr__(self) -> str:
        return f"Section({self._name!r}, {dict(self._data)!r})"

    def __reduce__(self):
        return (Section, (self._name, dict(self._data)))


@dataclass(frozen=True, eq=False)
class Profile:
    """Effective settings (immutable).

    Attributes:
        sections: section name -> Section (all of SECTIONS, every key filled).
        sources: where the layers came from, in application order (file paths, "--set k=v").
    Access: `profile.printer.nozzle_diameter`, `profile["speeds"]["travel"]`, `profile.get("cooling.fan_speed")`.
    """

    sections: Mapping[str, Section]
    sources: tuple[str, ...] = field(default=())

    def __getattr__(self, name: str) -> Section:
        if name.startswith("__"):
            raise AttributeError(name)
        try:
            return self.__dict__["sections"][name]
        except KeyError:
            raise AttributeError(f"profile has no section {name!r}; sections: {', '.join(SECTIONS)}") from None

    def __getitem__(self, name: str) -> Section:
        return self.sections[name]

    def get(self, dotted: str, default: Any = ...) -> Any:
        """Value of `section.key`; raises KeyError (or returns `default`) when absent."""
        section, _, key = dotted.partition(".")
        try:
            return self.sections[section][key]
        except KeyError:
            if default is ...:
                raise
            return default

    def to_flat_dict(self) -> dict[str, Any]:
        """{"section.key": value} for every setting, in schema order (for the G-code footer)."""
        return {f"{s}.{k}": v for s, sec in self.sections.items() for k, v in sec.items()}

    def as_toml(self) -> str:
        """The complete effective settings as a TOML document (loadable as a printer file)."""
        out = []
        for s, sec in self.sections.items():
            out.append(f"[{s}]")
            for k, v in sec.items():
                out.append(f"{k} = {toml_literal(v, multiline=True)}")
            out.append("")
        return "\n".join(out)

    def __reduce__(self):
        return (_rebuild_profile, ({s: dict(sec) for s, sec in self.sections.items()}, self.sources))

    def with_overrides(self, overrides: Iterable[str]) -> "Profile":
        """A new Profile with `section.key=value` overrides applied."""
        data = {s: dict(sec) for s, sec in self.sections.items()}
        overrides = list(overrides)
        _apply_overrides(data, overrides)
        _check_consistency(data, "overrides")
        return Profile(_freeze(data), self.sources + tuple(f"--set {o}" for o in overrides))


def _rebuild_profile(data: Mapping[str, Mapping[str, Any]], sources: tuple[str, ...]) -> Profile:
    return Profile(_freeze(data), tuple(sources))


def _freeze(data: Mapping[str, Mapping[str, Any]]) -> Mapping[str, Section]:
    return MappingProxyType({s: Section(s, data[s]) for s in SECTIONS})


# ---------------------------------------------------------------------------------------------
# TOML literal formatting (footer, as_toml)
# ---------------------------------------------------------------------------------------------

_ESCAPES = {"\\": "\\\\", '"': '\\"', "\n": "\\n", "\t": "\\t", "\r": "\\r", "\b": "\\b", "\f": "\\f"}


def _basic_string(s: str) -> str:
    out = []
    for ch in s:
        if ch in _ESCAPES:
            out.append(_ESCAPES[ch])
        elif ord(ch) < 0x20 or 0x7F <= ord(ch) <= 0x9F or ch in "\u2028\u2029":
            out.append(f"\\u{ord(ch):04X}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def toml_literal(value: Any, multiline: bool = False) -> str:
    """`value` written as a TOML literal (one line unless `multiline` and the value is a string with newlines)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value + 0.0)
    if isinstance(value, str):
        if (
            multiline
            and "\n" in value
            and "'''" not in value
            and not any((ord(c) < 0x20 and c not in "\n\t") or 0x7F <= ord(c) <= 0x9F or c in "\u2028\u2029" for c in value)
            and not value.endswith("'")
        ):
            return "'''\n" + value + "'''"
        return _basic_string(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_literal(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} as TOML")


# ---------------------------------------------------------------------------------------------
# validation
# ---------------------------------------------------------------------------------------------


def _close(name: str, candidates: Iterable[str]) -> str:
    matches = difflib.get_close_matches(name, list(candidates), n=4, cutoff=0.5)
    return f"; did you mean {', '.join(matches)}?" if matches else ""


def _unknown_key(dotted: str, where: str) -> UserError:
    keys = all_keys()
    hint = _close(dotted, keys)
    if not hint:
        # try matching the key part alone against the keys of every section
        key = dotted.rpartition(".")[2]
        by_key = [k for k in keys if difflib.get_close_matches(key, [k.split(".")[1]], n=1, cutoff=0.6)]
        hint = f"; did you mean {', '.join(by_key[:4])}?" if by_key else ""
    return UserError(f"{where}: unknown setting {dotted!r}{hint} (the settings are listed in profiles/README.md)")


def _coerce(section: str, key: str, value: Any, where: str) -> Any:
    """Check `value` against the schema entry and return it normalised (floats as float, lists as tuples)."""
    typ, _default, constraint = SCHEMA[section][key]
    dotted = f"{section}.{key}"

    def bad(detail: str = "") -> UserError:
        shown = toml_literal(value) if isinstance(value, (bool, int, float, str, list, tuple)) else repr(value)
        return UserError(f"{where}: {dotted} must be {_TYPE_WORDS[typ]}{detail}, got {shown}")

    def number(v: Any) -> float:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise bad()
        v = float(v)
        if not math.isfinite(v):
            raise bad(" (finite)")
        return v

    if typ == "float":
        out: Any = number(value)
    elif typ == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                value = int(value)
            else:
                raise bad()
        out = int(value)
    elif typ == "bool":
        if not isinstance(value, bool):
            raise bad()
        out = value
    elif typ == "str":
        if not isinstance(value, str):
            raise bad()
        out = _checked_text(dotted, value, where)
    else:
        n = 2 if typ == "float2" else 4
        if not isinstance(value, (list, tuple)) or len(value) != n:
            raise bad()
        out = tuple(number(v) for v in value)

    values = out if isinstance(out, tuple) else (out,)
    if constraint == ">0" and any(v <= 0 for v in values):
        raise UserError(f"{where}: {dotted} must be greater than 0, got {toml_literal(out)}")
    if constraint == ">=0" and any(v < 0 for v in values):
        raise UserError(f"{where}: {dotted} must not be negative, got {toml_literal(out)}")
    if constraint == "0..100" and any(not 0 <= v <= 100 for v in values):
        raise UserError(f"{where}: {dotted} must be between 0 and 100 (percent), got {toml_literal(out)}")
    if isinstance(constraint, Range) and not all(constraint.allows(v) for v in values):
        raise UserError(f"{where}: {dotted} must be {constraint.text()}, got {toml_literal(out)}")
    if isinstance(constraint, tuple) and constraint[0] == "choice" and out not in constraint[1]:
        raise UserError(f"{where}: {dotted} must be one of {', '.join(constraint[1])}, got {out!r}{_close(out, constraint[1])}")
    return out


def _checked_text(dotted: str, value: str, where: str) -> str:
    """A string setting as it may reach the G-code or a settings file: one line (no line break of any
    kind, no control character) — or, for the G-code templates, lines ended by LF only (CRLF is taken as
    LF; any other line break would end a G-code line where the template shows none)."""
    template = dotted in TEMPLATE_KEYS
    if template:
        value = value.replace("\r\n", "\n")
    for i, ch in enumerate(value):
        code = ord(ch)
        if ch == "\n" and template or ch == "\t":
            continue
        if ch in LINE_BREAKS or code < 0x20 or 0x7F <= code <= 0x9F:
            kind = "a line break" if ch in LINE_BREAKS else "a control character"
            line = value.count("\n", 0, i) + 1
            at = f" on line {line}" if template else f" at character {i + 1}"
            raise UserError(f"{where}: {dotted} contains {kind} (U+{code:04X}){at}; it would reach the G-code as a "
                            f"{'line' if ch in LINE_BREAKS else 'command'} of its own: remove it")
    return value


def _merge_layer(data: dict[str, dict[str, Any]], layer: Mapping[str, Any], where: str) -> None:
    """Merge a parsed TOML document (sections of key/values) into `data`, validating as it goes."""
    for section, body in layer.items():
        if section not in SCHEMA:
            raise UserError(
                f"{where}: unknown section [{section}]{_close(section, SECTIONS)} (sections: {', '.join(SECTIONS)})"
            )
        if not isinstance(body, Mapping):
            raise UserError(f"{where}: [{section}] must be a table of settings, got {toml_literal(body) if isinstance(body, (str, int, float, list)) else body!r}")
        for key, value in body.items():
            if key not in SCHEMA[section]:
                raise _unknown_key(f"{section}.{key}", where)
            data[section][key] = _coerce(section, key, value, where)


def _check_consistency(data: Mapping[str, Mapping[str, Any]], where: str) -> None:
    p = data["printer"]
    if p["min_layer_height"] > p["max_layer_height"]:
        raise UserError(
            f"{where}: printer.min_layer_height ({p['min_layer_height']}) is above printer.max_layer_height "
            f"({p['max_layer_height']}); lower the one or raise the other"
        )
    if p["max_layer_height"] > p["nozzle_diameter"]:
        raise UserError(
            f"{where}: printer.max_layer_height ({p['max_layer_height']}) exceeds printer.nozzle_diameter "
            f"({p['nozzle_diameter']}); layers thicker than the nozzle do not bond"
        )
    nozzle = p["nozzle_diameter"]
    if p["first_layer_height"] > FIRST_LAYER_NOZZLE_FRACTION * nozzle + 1e-9:
        raise UserError(
            f"{where}: printer.first_layer_height ({p['first_layer_height']:g}) must be at most "
            f"{FIRST_LAYER_NOZZLE_FRACTION:g} × printer.nozzle_diameter ({nozzle:g}) = {FIRST_LAYER_NOZZLE_FRACTION * nozzle:g} mm; "
            "a thicker first layer does not stick"
        )
    pr = data["print"]
    for key, height_key in (("extrusion_width", "max_layer_height"), ("first_layer_width", "first_layer_height")):
        low, high = max(WIDTH_NOZZLE_RANGE[0] * nozzle, p[height_key]), WIDTH_NOZZLE_RANGE[1] * nozzle
        if not low - 1e-9 <= pr[key] <= high + 1e-9:
            raise UserError(
                f"{where}: print.{key} ({pr[key]:g}) must be between {low:g} and {high:g} mm: at least "
                f"{WIDTH_NOZZLE_RANGE[0]:g} × printer.nozzle_diameter and printer.{height_key} ({p[height_key]:g}), "
                f"at most {WIDTH_NOZZLE_RANGE[1]:g} × the nozzle ({nozzle:g})"
            )
    from gcodegen.thumbnails import parse_sizes

    parse_sizes(p["thumbnails"], f"{where}: printer.thumbnails")
    fx, fy, fz, fe = data["limits"]["max_feedrate"]
    xy = math.hypot(fx, fy)
    checks = [(f"speeds.{k}", v, xy, "the diagonal of limits.max_feedrate X, Y") for k, v in data["speeds"].items() if k != "z"]
    checks += [("speeds.z", data["speeds"]["z"], fz, "limits.max_feedrate Z"),
               ("cooling.min_print_speed", data["cooling"]["min_print_speed"], xy, "the diagonal of limits.max_feedrate X, Y"),
               ("retraction.speed", data["retraction"]["speed"], fe, "limits.max_feedrate E"),
               ("retraction.deretract_speed", data["retraction"]["deretract_speed"], fe, "limits.max_feedrate E")]
    for key, value, top, what in checks:
        if value > top + 1e-9:
            raise UserError(
                f"{where}: {key} ({value:g} mm/s) is faster than the printer allows: at most {top:g} mm/s ({what}); "
                f"lower it or raise the limit"
            )


# ---------------------------------------------------------------------------------------------
# overrides
# ---------------------------------------------------------------------------------------------

_OVERRIDE_RE = re.compile(r"^\s*([A-Za-z0-9_.\-]+)\s*=(.*)$", re.S)


def parse_override(text: str) -> tuple[str, str, Any]:
    """Split `section.key=value` into (section, key, value); the value is read as a TOML literal
    (a bare word that is not valid TOML is taken as a string for string settings)."""
    m = _OVERRIDE_RE.match(text)
    if not m:
        raise UserError(f"--set {text}: expected section.key=value, e.g. --set speeds.perimeter=40")
    dotted, raw = m.group(1), m.group(2).strip()
    section, _, key = dotted.partition(".")
    if not key:
        # a bare key: accept it when exactly one section has it
        owners = [s for s, keys in SCHEMA.items() if dotted in keys]
        if len(owners) == 1:
            section, key = owners[0], dotted
        elif len(owners) > 1:
            raise UserError(
                f"--set {text}: {dotted!r} exists in several sections ({', '.join(owners)}); write e.g. {owners[0]}.{dotted}"
            )
        else:
            raise _unknown_key(dotted, f"--set {text}")
    if section not in SCHEMA or key not in SCHEMA[section]:
        raise _unknown_key(f"{section}.{key}", f"--set {text}")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except RecursionError:
        raise UserError(f"--set {text[:60]}: the value is nested too deeply; give a number, a string or a short list") from None
    except tomllib.TOMLDecodeError:
        if SCHEMA[section][key][0] == "str":
            value = raw
        else:
            raise UserError(
                f"--set {text}: cannot read {raw!r} as {_TYPE_WORDS[SCHEMA[section][key][0]]} "
                f"(write values as TOML: 0.4, true, [250, 210], \"text\")"
            ) from None
    return section, key, value


def _apply_overrides(data: dict[str, dict[str, Any]], overrides: Iterable[str]) -> None:
    for text in overrides:
        section, key, value = parse_override(text)
        data[section][key] = _coerce(section, key, value, f"--set {text}")


# ---------------------------------------------------------------------------------------------
# finding and loading files
# ---------------------------------------------------------------------------------------------


def profile_dirs() -> list[Path]:
    """Folders searched for named profiles: $STL2GCODE_PROFILES (os.pathsep-separated) first, then the
    bundled `profiles/` folder."""
    dirs = [Path(p) for p in os.environ.get("STL2GCODE_PROFILES", "").split(os.pathsep) if p]
    bundled = Path(__file__).resolve().parent.parent / "profiles"
    if not (bundled / "printers").is_dir():
        try:  # installed as the `profiles` package
            import importlib.resources

            installed = Path(str(importlib.resources.files("profiles")))
            if (installed / "printers").is_dir():
                bundled = installed
        except Exception:  # pragma: no cover - broken installation
            pass
    dirs.append(bundled)
    return dirs


def list_profiles() -> dict[str, list[str]]:
    """{"printers": [names], "materials": [names]}, sorted, from every profile folder."""
    out: dict[str, set[str]] = {"printers": set(), "materials": set()}
    for d in profile_dirs():
        for kind in out:
            folder = d / kind
            if folder.is_dir():
                out[kind].update(p.stem for p in folder.glob("*.toml"))
    return {k: sorted(v) for k, v in out.items()}


def _resolve(spec: str | os.PathLike, kind: str) -> Path:
    """A profile name (printers/NAME.toml, materials/NAME.toml) or a path to a TOML file."""
    text = os.fspath(spec)
    as_path = Path(text).expanduser()
    looks_like_path = text.endswith(".toml") or os.sep in text or (os.altsep and os.altsep in text)
    if as_path.is_file() and (looks_like_path or as_path.suffix == ".toml"):
        return as_path
    if looks_like_path:
        raise UserError(f"{text}: {kind[:-1]} profile file not found")
    for d in profile_dirs():
        candidate = d / kind / f"{text}.toml"
        if candidate.is_file():
            return candidate
    available = list_profiles()[kind]
    raise UserError(
        f"unknown {kind[:-1]} profile {text!r}{_close(text, available)}; available: {', '.join(available) or 'none'}"
        f" (or give the path of a .toml file)"
    )


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        with open(path, "rb") as handle:
            return tomllib.load(handle)
    except OSError as exc:
        raise UserError(f"{path}: cannot read profile ({exc.strerror or exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{path}: not valid TOML ({exc}); fix the file") from None
    except UnicodeDecodeError as exc:
        raise UserError(f"{path}: not UTF-8 text (byte 0x{exc.object[exc.start]:02x}); save the profile as UTF-8") from None
    except RecursionError:
        raise UserError(f"{path}: arrays or tables nested too deeply to be a profile; fix the file") from None


def defaults() -> dict[str, dict[str, Any]]:
    """The schema defaults as a mutable nested dict."""
    return {s: {k: spec[1] for k, spec in keys.items()} for s, keys in SCHEMA.items()}


def load_profile(
    printer: str | os.PathLike,
    material: str | os.PathLike,
    overrides: Iterable[str] = (),
    prusaslicer_ini: str | os.PathLike | None = None,
    prusaslicer_settings: Mapping[str, str] | None = None,
    prusaslicer_source: str = "PrusaSlicer settings",
) -> Profile:
    """Effective settings from a printer profile, a material profile, an optional PrusaSlicer .ini
    (its mapped settings replace the files'; or `prusaslicer_settings`, the same key -> value pairs already
    read, named `prusaslicer_source` in messages), and `section.key=value` overrides (applied last).

    `printer` / `material` are names (profiles/printers/NAME.toml, profiles/materials/NAME.toml) or
    paths to TOML files. Raises UserError on unknown names, keys, sections or badly typed values.
    """
    data = defaults()
    sources = []
    for spec, kind in ((printer, "printers"), (material, "materials")):
        path = _resolve(spec, kind)
        _merge_layer(data, _read_toml(path), str(path))
        sources.append(str(path))
    if prusaslicer_ini is not None:
        _merge_layer(data, read_prusaslicer_ini(prusaslicer_ini), os.fspath(prusaslicer_ini))
        sources.append(os.fspath(prusaslicer_ini))
    if prusaslicer_settings is not None:  # the same mapping, from settings already read (post-processing)
        _merge_layer(data, map_prusaslicer_settings(prusaslicer_settings, prusaslicer_source), prusaslicer_source)
        sources.append(prusaslicer_source)
    overrides = list(overrides)
    _apply_overrides(data, overrides)
    sources.extend(f"--set {o}" for o in overrides)
    _check_consistency(data, " + ".join(s for s in sources if not s.startswith("--set")) + (" + overrides" if overrides else ""))
    return Profile(_freeze(data), tuple(sources))


# ---------------------------------------------------------------------------------------------
# PrusaSlicer .ini import
# ---------------------------------------------------------------------------------------------

def _unescape_cstyle(s: str) -> str:
    """PrusaSlicer's unescape_string_cstyle: \\n, \\r, \\t, and a backslash before any other character."""
    out = []
    i = 0
    while i < len(s):
        ch = s[i]
        if ch == "\\" and i + 1 < len(s):
            nxt = s[i + 1]
            out.append({"n": "\n", "r": "\r", "t": "\t"}.get(nxt, nxt))
            i += 2
        else:
            out.append(ch)
            i += 1
    return "".join(out)


def _ini_string(raw: str) -> str:
    """A string value: plain (with C-style escapes) or a quoted vector ("a";"b") of which the first is taken."""
    raw = raw.strip()
    if raw.startswith('"'):
        # first quoted element, honouring backslash escapes
        i, buf = 1, []
        while i < len(raw):
            ch = raw[i]
            if ch == "\\" and i + 1 < len(raw):
                buf.append(raw[i : i + 2])
                i += 2
                continue
            if ch == '"':
                break
            buf.append(ch)
            i += 1
        return _unescape_cstyle("".join(buf))
    return _unescape_cstyle(raw)


def _ini_first(raw: str) -> str:
    """First element of a comma (or semicolon) separated PrusaSlicer vector value."""
    return re.split(r"[,;]", raw.strip(), maxsplit=1)[0].strip()


def _ini_number(raw: str, key: str, path: str, base: float | None = None, of: str | None = None) -> float:
    """A finite number, the first of a vector, or a percentage ('20%'): of `base` when the setting is a
    percentage of another one (`of` names it; a UserError when the .ini does not set it), else the number."""
    text = _ini_first(raw)
    try:
        value = float(text[:-1] if text.endswith("%") else text)
    except ValueError:
        raise UserError(f"{path}: PrusaSlicer setting {key} = {raw!r} is not a number; fix the .ini") from None
    if not math.isfinite(value):
        raise UserError(f"{path}: PrusaSlicer setting {key} = {raw!r} is not a finite number; fix the .ini")
    if not text.endswith("%") or (base is None and of is None):
        return value
    if base is None:
        raise UserError(f"{path}: PrusaSlicer setting {key} = {raw!r} is a percentage of {of}, which the .ini does "
                        f"not set; set {of} or give {key} in mm")
    return value / 100.0 * base


def _parse_ini(path: str | os.PathLike) -> dict[str, str]:
    from holeopt.fileio import read_input_text

    text = read_input_text(path, "an exported PrusaSlicer config (.ini)", strict=True)
    if re.search(r"^\[(print|filament|printer|presets):", text, re.M):
        raise UserError(
            f"{os.fspath(path)}: this is a PrusaSlicer config bundle (several presets); export a single "
            f"config instead (File > Export > Export Config)"
        )
    values: dict[str, str] = {}
    # lines end at LF (CRLF too) only, as in PrusaSlicer's reader: a VT, FF or U+2028 inside a free-text
    # value (printer_notes) must not start a line that sets another key
    for line in text.split("\n"):
        stripped = line.strip(" \t\r")
        if not stripped or stripped[0] in "#;[":
            # '; key = value' lines as in a G-code footer are accepted too
            if stripped.startswith(";") and " = " in stripped:
                stripped = stripped[1:].strip()
            else:
                continue
        key, sep, value = stripped.partition("=")
        if not sep:
            continue
        values[key.strip()] = value.strip()
    return values


def read_prusaslicer_ini(path: str | os.PathLike) -> dict[str, dict[str, Any]]:
    """Map a PrusaSlicer config (.ini export, or a G-code's `; key = value` config footer) onto our
    schema: `map_prusaslicer_settings` of the file's key = value lines."""
    return map_prusaslicer_settings(_parse_ini(path), os.fspath(path))


def map_prusaslicer_settings(ini: Mapping[str, str], where: str = "PrusaSlicer settings") -> dict[str, dict[str, Any]]:
    """Map PrusaSlicer settings ({key: value serialized as in an .ini}) onto our schema.

    Returns {section: {key: value}} holding only the settings the file sets. Percentages are resolved
    the way PrusaSlicer does (external_perimeter_speed % of perimeter_speed, solid_infill_speed % of
    infill_speed, top_solid_infill_speed % of solid_infill_speed, first_layer_speed % of perimeter_speed,
    widths % of the nozzle diameter, first_layer_height % of layer_height); vector values ("0.4,0.4",
    "normal,stealth" machine limits) give their first element. Settings we do not support are ignored.
    """
    ini = dict(ini)
    out: dict[str, dict[str, Any]] = {s: {} for s in SCHEMA}

    def has(k: str) -> bool:
        return k in ini and ini[k].strip() != ""

    def num(k: str, base: float | None = None, of: str | None = None) -> float:
        return _ini_number(ini[k], k, where, base, of)

    def put(section: str, key: str, value: Any) -> None:
        out[section][key] = value

    P, L, S, R, C, PR, M = "printer", "limits", "speeds", "retraction", "cooling", "print", "material"

    # --- printer ---------------------------------------------------------------------------
    for k in ("printer_settings_id", "printer_model"):
        if has(k) and _ini_string(ini[k]):
            put(P, "name", _ini_string(ini[k]))
            break
    if has("gcode_flavor"):
        gcode_flavor = ini["gcode_flavor"].strip().lower()
        found = flavors.from_prusaslicer(gcode_flavor)
        if found is None:
            raise UserError(
                f"{where}: gcode_flavor = {gcode_flavor} is not supported; supported: {', '.join(flavors.prusaslicer_names())} "
                f"(override with --set printer.flavor=marlin2)"
            )
        put(P, "flavor", found.name)
    if has("bed_shape"):
        try:
            pts = [tuple(float(c) for c in p.strip().split("x")) for p in ini["bed_shape"].split(",") if p.strip()]
            xs, ys = [p[0] for p in pts], [p[1] for p in pts]
        except (ValueError, IndexError):
            raise UserError(f"{where}: bed_shape = {ini['bed_shape']!r} is not a list of XxY points") from None
        put(P, "bed_size", [max(xs) - min(xs), max(ys) - min(ys)])
        put(P, "origin", [min(xs), min(ys)])
    if has("max_print_height"):
        put(P, "max_height", num("max_print_height"))
    nozzle = num("nozzle_diameter") if has("nozzle_diameter") else None
    if nozzle is not None:
        put(P, "nozzle_diameter", nozzle)
    if has("filament_diameter"):
        put(P, "filament_diameter", num("filament_diameter"))
    if has("min_layer_height") and num("min_layer_height") > 0:
        put(P, "min_layer_height", num("min_layer_height"))
    if has("max_layer_height"):
        mx = num("max_layer_height")
        if mx <= 0 and nozzle is not None:  # PrusaSlicer: 0 means 75 % of the nozzle
            mx = 0.75 * nozzle
        if mx > 0:
            put(P, "max_layer_height", mx)
    layer_height = num("layer_height") if has("layer_height") else None
    if has("first_layer_height"):
        put(P, "first_layer_height", num("first_layer_height", layer_height, "layer_height"))
    if has("use_relative_e_distances"):
        put(P, "relative_e", ini["use_relative_e_distances"].strip() == "1")
    for key in ("start_gcode", "end_gcode"):
        if key in ini:
            put(P, key, convert_prusaslicer_template(_ini_string(ini[key]), ini, f"{where}: {key}"))

    # --- limits ----------------------------------------------------------------------------
    axes = "xyze"
    if all(has(f"machine_max_feedrate_{a}") for a in axes):
        put(L, "max_feedrate", [num(f"machine_max_feedrate_{a}") for a in axes])
    if all(has(f"machine_max_acceleration_{a}") for a in axes):
        put(L, "max_acceleration", [num(f"machine_max_acceleration_{a}") for a in axes])
    if all(has(f"machine_max_jerk_{a}") for a in axes):
        put(L, "jerk", [num(f"machine_max_jerk_{a}") for a in axes])
    for ours, theirs in (
        ("print_acceleration", "machine_max_acceleration_extruding"),
        ("retract_acceleration", "machine_max_acceleration_retracting"),
        ("travel_acceleration", "machine_max_acceleration_travel"),
        ("junction_deviation", "machine_max_junction_deviation"),
        ("minimum_feedrate", "machine_min_extruding_rate"),
        ("minimum_travel_feedrate", "machine_min_travel_rate"),
    ):
        if has(theirs):
            put(L, ours, num(theirs))
    if L in out and out[L].get("travel_acceleration") == 0 and "print_acceleration" in out[L]:
        out[L]["travel_acceleration"] = out[L]["print_acceleration"]  # PrusaSlicer: 0 = same as printing
    if has("machine_limits_usage"):
        put(L, "emit_limits", ini["machine_limits_usage"].strip() == "emit_to_gcode")

    # --- speeds ----------------------------------------------------------------------------
    perimeter = num("perimeter_speed") if has("perimeter_speed") else None
    infill = num("infill_speed") if has("infill_speed") else None
    if perimeter is not None:
        put(S, "perimeter", perimeter)
    if has("external_perimeter_speed"):
        put(S, "external_perimeter", num("external_perimeter_speed", perimeter, "perimeter_speed"))
    if infill is not None:
        put(S, "internal_infill", infill)
    solid = num("solid_infill_speed", infill, "infill_speed") if has("solid_infill_speed") else None
    if solid is not None:
        put(S, "solid_infill", solid)
    if has("top_solid_infill_speed"):
        put(S, "top_solid_infill", num("top_solid_infill_speed", solid, "solid_infill_speed"))
    if has("support_material_speed"):
        put(S, "support", num("support_material_speed"))
        put(S, "skirt", num("support_material_speed"))  # PrusaSlicer prints skirt/brim at the support speed
    if has("bridge_speed"):
        put(S, "bridge", num("bridge_speed"))
    if has("gap_fill_speed"):
        put(S, "gap_fill", num("gap_fill_speed"))
    if has("travel_speed"):
        put(S, "travel", num("travel_speed"))
    if has("travel_speed_z") and num("travel_speed_z") > 0:
        put(S, "z", num("travel_speed_z"))
    elif has("machine_max_feedrate_z"):
        put(S, "z", num("machine_max_feedrate_z"))
    if has("first_layer_speed"):
        put(S, "first_layer", num("first_layer_speed", perimeter, "perimeter_speed"))
    for k in list(out[S]):
        if out[S][k] <= 0:  # PrusaSlicer 0 = "auto"; we have no auto speed
            del out[S][k]

    # --- retraction ------------------------------------------------------------------------
    for ours, theirs in (
        ("length", "retract_length"),
        ("speed", "retract_speed"),
        ("deretract_speed", "deretract_speed"),
        ("z_hop", "retract_lift"),
        ("min_travel", "retract_before_travel"),
    ):
        if has(theirs):
            put(R, ours, num(theirs))
    if has("retract_layer_change"):
        put(R, "retract_on_layer_change", _ini_first(ini["retract_layer_change"]) == "1")
    if has("wipe"):
        put(R, "wipe", _ini_first(ini["wipe"]) == "1")
    if has("avoid_crossing_perimeters"):
        put(R, "combing", _ini_first(ini["avoid_crossing_perimeters"]) == "1")
    # a cap in mm only: a percentage of each travel's straight length has no equivalent here (cap stays off)
    if has("avoid_crossing_perimeters_max_detour") and not _ini_first(ini["avoid_crossing_perimeters_max_detour"]).endswith("%"):
        put(R, "combing_max_detour", max(0.0, num("avoid_crossing_perimeters_max_detour")))

    # --- cooling ---------------------------------------------------------------------------
    if any(has(k) for k in ("min_fan_speed", "max_fan_speed", "fan_always_on", "cooling")):
        always = has("fan_always_on") and _ini_first(ini["fan_always_on"]) == "1"
        cooling = not has("cooling") or _ini_first(ini["cooling"]) == "1"
        least = num("min_fan_speed") if always and has("min_fan_speed") else 0.0  # the fan between short layers
        if cooling and has("max_fan_speed"):
            fan = num("max_fan_speed")
        else:
            fan = least
        put(C, "fan_speed", fan)
        put(C, "min_fan_speed", min(least, fan) if cooling else fan)
    if has("fan_below_layer_time"):
        put(C, "fan_below_layer_time", num("fan_below_layer_time"))
    if has("bridge_fan_speed"):
        put(C, "bridge_fan_speed", num("bridge_fan_speed"))
    if has("disable_fan_first_layers"):
        put(C, "disable_fan_first_layers", int(num("disable_fan_first_layers")))
    if has("slowdown_below_layer_time"):
        cooling = not has("cooling") or _ini_first(ini["cooling"]) == "1"
        put(C, "min_layer_time", num("slowdown_below_layer_time") if cooling else 0.0)
    if has("min_print_speed") and num("min_print_speed") > 0:
        put(C, "min_print_speed", num("min_print_speed"))

    # --- print -----------------------------------------------------------------------------
    if has("perimeters"):
        put(PR, "perimeters", int(num("perimeters")))
    for ours, theirs, layers in (
        ("top_thickness", "top_solid_min_thickness", "top_solid_layers"),
        ("bottom_thickness", "bottom_solid_min_thickness", "bottom_solid_layers"),
    ):
        thick = num(theirs) if has(theirs) else 0.0
        if has(layers) and layer_height is not None:
            thick = max(thick, num(layers) * layer_height)
        if has(theirs) or (has(layers) and layer_height is not None):
            put(PR, ours, thick)
    if has("fill_density"):
        put(PR, "infill_density", num("fill_density"))
    if has("fill_pattern"):
        put(PR, "infill_pattern", ini["fill_pattern"].strip())
    if has("fill_angle"):
        put(PR, "infill_angle", num("fill_angle"))
    if has("external_perimeters_first"):
        put(PR, "external_perimeters_first", ini["external_perimeters_first"].strip() == "1")
    if has("thin_walls"):
        put(PR, "thin_walls", ini["thin_walls"].strip() == "1")
    if has("gap_fill_enabled"):
        put(PR, "gap_fill", ini["gap_fill_enabled"].strip() == "1")
    if has("bridge_flow_ratio"):
        put(PR, "bridge_flow_ratio", num("bridge_flow_ratio"))
    if has("top_fill_pattern"):
        put(PR, "top_bottom_pattern", "monotonic" if ini["top_fill_pattern"].strip().startswith("monotonic") else "rectilinear")
    if has("seam_position"):
        put(PR, "seam", ini["seam_position"].strip())
    for ours, keys in (("extrusion_width", ("extrusion_width", "perimeter_extrusion_width")), ("first_layer_width", ("first_layer_extrusion_width",))):
        for k in keys:
            if has(k):
                w = num(k, nozzle if nozzle is not None else SCHEMA[P]["nozzle_diameter"][1])
                if w > 0:
                    put(PR, ours, w)
                    break
    if has("skirts"):
        put(PR, "skirt_loops", int(num("skirts")))
    if has("skirt_distance"):
        put(PR, "skirt_distance", num("skirt_distance"))
    if has("brim_width"):
        put(PR, "brim_width", num("brim_width"))
    if has("extrusion_multiplier"):
        put(PR, "extrusion_multiplier", num("extrusion_multiplier"))
    if has("support_material"):
        if ini["support_material"].strip() == "1":
            only = has("support_material_buildplate_only") and ini["support_material_buildplate_only"].strip() == "1"
            put(PR, "support", "buildplate" if only else "everywhere")
        else:
            put(PR, "support", "none")
    if has("support_material_threshold") and 0 < num("support_material_threshold") < 90:
        put(PR, "support_angle", 90.0 - num("support_material_threshold"))  # theirs from horizontal, ours from vertical
    if has("support_material_contact_distance"):
        put(PR, "support_z_gap", num("support_material_contact_distance"))
    if has("support_material_interface_layers"):
        put(PR, "support_interface_layers", int(num("support_material_interface_layers")))

    # --- material --------------------------------------------------------------------------
    for k in ("filament_settings_id", "filament_type"):
        if has(k) and _ini_string(ini[k]):
            put(M, "name", _ini_string(ini[k]))
            break
    for ours in ("temperature", "first_layer_temperature", "bed_temperature", "first_layer_bed_temperature"):
        if has(ours):
            put(M, ours, num(ours))
    if has("filament_density") and num("filament_density") > 0:
        put(M, "density", num("filament_density"))
    if has("filament_cost"):
        put(M, "cost", num("filament_cost"))

    return {s: v for s, v in out.items() if v}


# PrusaSlicer names -> ours, for settings we map (an override of ours reaches the template) and values
# PrusaSlicer knows only while slicing; "…[i]" keys are PrusaSlicer's 2-vectors indexed by a constant
_PS_PLACEHOLDERS = {
    "first_layer_temperature": "first_layer_temperature",
    "temperature": "temperature",
    "bed_temperature": "bed_temperature",
    "first_layer_bed_temperature": "first_layer_bed_temperature",
    "filament_diameter": "filament_diameter",
    "nozzle_diameter": "nozzle_diameter",
    "max_print_height": "max_height",
    "first_layer_height": "first_layer_height",
    "layer_num": "layer_count",
    "total_layer_count": "layer_count",
    "max_layer_z": "max_layer_z",
    "layer_z": "max_layer_z",  # in the end G-code: the last layer's top
    "first_layer_print_min[0]": "print_min_x",
    "first_layer_print_min[1]": "print_min_y",
    "first_layer_print_max[0]": "print_max_x",
    "first_layer_print_max[1]": "print_max_y",
    "print_bed_min[0]": "origin_x",
    "print_bed_min[1]": "origin_y",
    "print_bed_max[0]": "bed_max_x",
    "print_bed_max[1]": "bed_max_y",
    "print_bed_size[0]": "bed_size_x",
    "print_bed_size[1]": "bed_size_y",
}
#: when the .ini does not have them: names PrusaSlicer always has, taken from our profile
_PS_FALLBACKS = {
    "printer_model": "printer_name",
    "printer_settings_id": "printer_name",
    "filament_type": "material_name",
    "filament_settings_id": "material_name",
}
#: the extruder / tool index variables: stl2gcode prints with one extruder, number 0
_PS_TOOL_INDEX = ("initial_extruder", "initial_tool", "current_extruder", "current_object_idx")


def convert_prusaslicer_template(gcode: str, ini: Mapping[str, str] | None = None, where: str = "G-code") -> str:
    """A PrusaSlicer start/end G-code template in our template language (gcodegen.macros), to be
    evaluated when our G-code is written.

    Legacy placeholders ([first_layer_temperature], [temperature_0], [nozzle_diameter[0]]) become
    macros. In every macro, each name becomes: ours for the settings we map and the values known only
    while slicing (max_layer_z, layer_z, total_layer_count, first_layer_print_min[0], …), so that
    our print's values are used; else the .ini's own value (`ini`, e.g. printer_model,
    print_settings_id, z_offset) as a literal; the extruder index variables become 0. The macro
    structure ({if}…{endif}, arithmetic, regular expressions) is kept. A name that is none of these,
    and any construct outside our subset, is a UserError naming it (nothing is dropped silently);
    `[text]` that is no PrusaSlicer name stays text.
    """
    from gcodegen.macros import rewrite, segments

    ini = dict(ini or {})
    known_legacy = set(_PS_PLACEHOLDERS) | set(_PS_FALLBACKS) | set(ini)

    def legacy(m: re.Match) -> str:
        name, index = m.group("name"), m.group("index") or m.group("suffix")
        if name not in known_legacy and f"{name}[{index}]" not in known_legacy:
            return m.group(0)
        return "{" + name + (f"[{index}]" if index is not None else "") + "}"

    pattern = re.compile(r"\[(?P<name>[A-Za-z_][A-Za-z0-9_]*?)(?:\[(?P<index>\d+|[a-z_]+)\]|_(?P<suffix>\d+))?\]")
    pieces = []
    for kind, value in segments(gcode, where):
        if kind == "text":
            pieces.append(pattern.sub(legacy, value))
        elif kind == "brace":
            pieces.append(value * 2)
        else:
            pieces.append(gcode[value.start : value.end])
    converted = "".join(pieces)

    def index_of(index: str | None, name: str, line: int) -> int | None:
        if index is None:
            return None
        if index.isdigit():
            return int(index)
        if index in _PS_TOOL_INDEX:
            return 0
        raise UserError(f"{where} line {line}: {name}[{index}]: stl2gcode evaluates an index only when it is a "
                        f"number or the extruder index ({', '.join(_PS_TOOL_INDEX[:2])})")

    def reference(name: str, index: str | None, line: int) -> str:
        i = index_of(index, name, line)
        if name in _PS_TOOL_INDEX:
            return "0"
        if i is not None and f"{name}[{i}]" in _PS_PLACEHOLDERS:
            return _PS_PLACEHOLDERS[f"{name}[{i}]"]
        if name in _PS_PLACEHOLDERS and (i is None or i == 0):
            return _PS_PLACEHOLDERS[name]
        if name in ini:
            return _ps_literal(ini[name], i, name, where, line)
        if name in _PS_FALLBACKS and (i is None or i == 0):
            return _PS_FALLBACKS[name]
        raise UserError(f"{where} line {line}: the template uses {name}{'' if index is None else f'[{index}]'}, which "
                        "is neither in the PrusaSlicer settings given nor a value stl2gcode knows; remove it from the "
                        "G-code template or set it")

    return rewrite(converted, reference, where)


def _ps_literal(raw: str, index: int | None, name: str, where: str, line: int) -> str:
    """A PrusaSlicer setting's serialized value (element `index` of a vector) as a macro literal."""
    raw = raw.strip()
    if index is not None:
        if raw.startswith('"'):
            items = [_ini_string(part) for part in re.findall(r'"(?:[^"\\]|\\.)*"', raw)]
        else:
            items = [part.strip() for part in re.split(r"[,;]", raw)]
        if index >= len(items):
            raise UserError(f"{where} line {line}: {name}[{index}]: the setting has {len(items)} value(s)")
        text = items[index]
    else:
        text = _ini_string(raw)
    if re.fullmatch(r"[+-]?\d+", text):
        return str(int(text))
    if re.fullmatch(r"[+-]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][+-]?\d+)?", text):
        value = float(text)
        if math.isfinite(value):
            return repr(value)
    escaped = []
    for ch in text:
        if ch in '"\\':
            escaped.append("\\" + ch)
        elif ch in LINE_BREAKS or ord(ch) < 0x20 or 0x7F <= ord(ch) <= 0x9F:
            escaped.append(f"\\u{ord(ch):04X}")
        else:
            escaped.append(ch)
    return '"' + "".join(escaped) + '"'
