"""Cura setting values → stl2gcode printer / material profiles (TOML) and `--set` overrides.

Pure Python (no UM imports), so it is unit-tested without Cura. The input is a plain dict
{cura_setting_key: value} as read from Cura's stacks (`CURA_KEYS` lists what the plugin reads;
per-extruder keys come from extruder 0), plus "machine_name" and "material_name".
`map_settings(values)` returns a `Mapped` with the sections for a printer file, the sections for
a material file, and notes on what could not be carried over.

What is mapped (Cura key → section.key):
  machine_name → printer.name; machine_gcode_flavor → printer.flavor (Marlin/Sprinter/Volumetric/
  Repetier/… → marlin2, "RepRap (RepRap)" → reprapfirmware; a start G-code that calls a Klipper macro
  PRINT_START / START_PRINT → klipper); machine_width/depth → printer.bed_size; machine_height →
  printer.max_height; machine_center_is_zero → printer.origin = [-w/2, -d/2]; machine_nozzle_size;
  material_diameter → printer.filament_diameter; layer_height → printer.max_layer_height (at most
  the nozzle; with adaptive layers on, layer_height ± adaptive_layer_height_variation);
  printer.min_layer_height = max(0.04, min(layer_height, ¼ nozzle)) (or the adaptive minimum);
  layer_height_0 → first_layer_height; relative_extrusion → relative_e; machine_start_gcode /
  machine_end_gcode → start_gcode / end_gcode (placeholders converted, see `convert_gcode_template`).
  speed_wall_0, speed_wall_x, speed_infill, speed_topbottom (solid and top), speed_support,
  skirt_brim_speed, bridge_skin_speed, speed_travel, speed_layer_0 (speed_print_layer_0), speed_z_hop
  → [speeds]; retraction_enable / retraction_amount / retraction_retract_speed /
  retraction_prime_speed / retraction_hop_enabled+retraction_hop / retraction_min_travel /
  retract_at_layer_change → [retraction]; wall_line_count, top_thickness, bottom_thickness,
  infill_sparse_density, infill_pattern (grid, lines/zigzag → rectilinear, triangles, gyroid; others
  → grid), line_width (wall_line_width_0) → extrusion_width, initial_layer_line_width_factor,
  adhesion_type with skirt_line_count / skirt_gap / brim_width, material_flow, outer_inset_first,
  z_seam_type, support_enable + support_type → [print]; machine_max_feedrate_*,
  machine_max_acceleration_*, machine_acceleration / acceleration_print, machine_max_jerk_* →
  [limits] (only sane values: Cura's "unlimited" 299792458000 is dropped) with emit_limits = false,
  as Cura itself does not send M201/M203; material_print_temperature(_layer_0),
  material_bed_temperature(_layer_0) (0 without a heated bed) → [material]; cool_fan_enabled,
  cool_fan_speed, cool_fan_speed_0, cool_min_layer_time, cool_min_speed → [cooling].
Not mapped (noted): combing, coasting, ironing, per-feature accelerations/jerk, multi-extrusion,
  Cura placeholders with no value in the dict (kept as literal text, as Cura keeps unknown ones).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any, Mapping

try:  # inside Cura: the copy of gcodegen/gcode/flavors.py that install-cura-plugin puts beside this file
    from . import flavors
except ImportError:  # from the source tree (tests, stl2gcode itself)
    from gcodegen.gcode import flavors

CURA_KEYS = (
    "machine_name", "machine_gcode_flavor", "machine_width", "machine_depth", "machine_height",
    "machine_center_is_zero", "machine_heated_bed", "machine_nozzle_size", "material_diameter",
    "layer_height", "layer_height_0", "adaptive_layer_height_enabled", "adaptive_layer_height_variation",
    "relative_extrusion", "machine_start_gcode", "machine_end_gcode",
    "speed_print", "speed_wall_0", "speed_wall_x", "speed_infill", "speed_topbottom", "speed_roofing",
    "speed_support", "skirt_brim_speed", "bridge_settings_enabled", "bridge_skin_speed", "speed_travel",
    "speed_layer_0", "speed_print_layer_0", "speed_z_hop",
    "retraction_enable", "retraction_amount", "retraction_retract_speed", "retraction_prime_speed",
    "retraction_hop_enabled", "retraction_hop", "retraction_min_travel", "retract_at_layer_change",
    "wall_line_count", "top_thickness", "bottom_thickness", "infill_sparse_density", "infill_pattern",
    "line_width", "wall_line_width_0", "initial_layer_line_width_factor", "adhesion_type",
    "skirt_line_count", "skirt_gap", "brim_width", "material_flow", "outer_inset_first", "z_seam_type",
    "support_enable", "support_type",
    "machine_max_feedrate_x", "machine_max_feedrate_y", "machine_max_feedrate_z", "machine_max_feedrate_e",
    "machine_max_acceleration_x", "machine_max_acceleration_y", "machine_max_acceleration_z",
    "machine_max_acceleration_e", "machine_acceleration", "acceleration_enabled", "acceleration_print",
    "acceleration_travel", "machine_max_jerk_xy", "machine_max_jerk_z", "machine_max_jerk_e",
    "machine_minimum_feedrate",
    "material_print_temperature", "material_print_temperature_layer_0", "material_initial_print_temperature",
    "material_bed_temperature", "material_bed_temperature_layer_0", "material_name",
    "cool_fan_enabled", "cool_fan_speed", "cool_fan_speed_0", "cool_min_layer_time", "cool_min_speed",
    "material_guid", "material_type", "print_temperature", "print_bed_temperature",
)

# Cura start/end G-code placeholders that have a live stl2gcode equivalent
PLACEHOLDERS = {
    "material_print_temperature": "temperature",
    "print_temperature": "temperature",
    "material_print_temperature_layer_0": "first_layer_temperature",
    "material_initial_print_temperature": "first_layer_temperature",
    "material_bed_temperature": "bed_temperature",
    "print_bed_temperature": "bed_temperature",
    "material_bed_temperature_layer_0": "first_layer_bed_temperature",
    "machine_width": "bed_size_x",
    "machine_depth": "bed_size_y",
    "machine_height": "max_height",
    "machine_nozzle_size": "nozzle_diameter",
    "material_diameter": "filament_diameter",
    "layer_height_0": "first_layer_height",
    "machine_name": "printer_name",
}

_SANE = 1e5  # Cura's "unlimited" defaults are 299792458000


@dataclass
class Mapped:
    """printer: sections for --profile PRINTER.toml; material: sections for --material MATERIAL.toml."""

    printer: dict[str, dict[str, Any]] = field(default_factory=dict)
    material: dict[str, dict[str, Any]] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    def printer_toml(self) -> str:
        return to_toml(self.printer, "stl2gcode printer profile from the active Cura machine")

    def material_toml(self) -> str:
        return to_toml(self.material, "stl2gcode material profile from the active Cura material")

    def overrides(self) -> list[str]:
        """Every mapped value as `section.key=value` for `--set` (printer first, then material)."""
        return to_overrides(self.printer) + to_overrides(self.material)


def _num(values: Mapping[str, Any], key: str) -> float | None:
    v = values.get(key)
    if isinstance(v, bool) or v is None:
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def _pos(values, key, notes=None, limit=_SANE) -> float | None:
    f = _num(values, key)
    if f is None or f <= 0:
        return None
    if f > limit:
        if notes is not None:
            notes.append(f"{key} = {values.get(key)} treated as unlimited (not exported)")
        return None
    return f


def _bool(values, key, default=None):
    v = values.get(key, default)
    if isinstance(v, str):
        return v.strip().lower() in ("true", "1", "yes")
    return default if v is None else bool(v)


def _put(section: dict, key: str, value) -> None:
    if value is not None:
        section[key] = round(value, 6) if isinstance(value, float) else value


def _flavor(values, notes) -> str:
    """printer.flavor of Cura's machine_gcode_flavor (gcodegen.gcode.flavors, Flavor.cura_names);
    a start G-code using a firmware's own commands (Klipper's PRINT_START macro, …) makes it that one."""
    by_commands = flavors.from_commands(str(values.get("machine_start_gcode") or ""))
    if by_commands is not None:
        return by_commands.name
    cura_flavor = str(values.get("machine_gcode_flavor") or "")
    found = flavors.from_cura(cura_flavor) if cura_flavor else None
    if found is None:
        if cura_flavor:
            notes.append(f"G-code flavor {cura_flavor!r} has no stl2gcode equivalent; wrote {flavors.NAMES[0]}")
        return flavors.NAMES[0]
    return found.name


_TOKEN = re.compile(r"\{\s*([A-Za-z_][A-Za-z0-9_]*)\s*(?:,\s*[-0-9A-Za-z_]+\s*)?\}")


def _literal(value) -> str:
    if isinstance(value, bool):
        return "True" if value else "False"  # what Cura writes
    if isinstance(value, float) and value.is_integer():
        return str(int(value))
    return str(value)


def convert_gcode_template(template: str, values: Mapping[str, Any], notes: list[str] | None = None) -> str:
    """A Cura start/end G-code → an stl2gcode template.

    `{key}` and `{key, extruder_nr}` become our live placeholder when there is one (`PLACEHOLDERS`,
    e.g. {material_print_temperature} → {temperature}), else the setting's value from `values` (what
    Cura substitutes), else the text itself (as Cura does, with a note). Every other brace is doubled so our writer prints
    it literally. Cura 5 conditionals ({if …} … {endif}) are not evaluated: their lines are dropped
    with a note.
    """
    notes = notes if notes is not None else []
    out: list[str] = []
    pos = 0
    text = str(template or "")
    if re.search(r"\{\s*(if|elif|else|endif)\b", text):
        notes.append("Cura G-code conditionals ({if …}) are not supported; those lines were dropped")
        text = "\n".join(l for l in text.split("\n") if not re.search(r"\{\s*(if|elif|else|endif)\b", l))
    for m in _TOKEN.finditer(text):
        out.append(text[pos:m.start()].replace("{", "{{").replace("}", "}}"))
        key = m.group(1)
        if key in PLACEHOLDERS:
            out.append("{" + PLACEHOLDERS[key] + "}")
        elif key in values and values[key] is not None:
            out.append(_literal(values[key]).replace("{", "{{").replace("}", "}}"))
        else:  # Cura, too, leaves an unknown {key} as it is
            notes.append(f"start/end G-code placeholder {{{key}}} is unknown; kept as literal text")
            out.append(m.group(0).replace("{", "{{").replace("}", "}}"))
        pos = m.end()
    out.append(text[pos:].replace("{", "{{").replace("}", "}}"))
    result = "".join(out)
    return result if result.endswith("\n") or not result else result + "\n"


def map_settings(values: Mapping[str, Any]) -> Mapped:
    """Cura values → `Mapped` (see the module docstring for the table)."""
    notes: list[str] = []
    printer: dict[str, Any] = {}
    speeds: dict[str, Any] = {}
    retraction: dict[str, Any] = {}
    limits: dict[str, Any] = {}
    print_: dict[str, Any] = {}
    material: dict[str, Any] = {}
    cooling: dict[str, Any] = {}

    _put(printer, "name", str(values["machine_name"]) if values.get("machine_name") else None)
    printer["flavor"] = _flavor(values, notes)
    w, d = _pos(values, "machine_width"), _pos(values, "machine_depth")
    if w and d:
        printer["bed_size"] = [round(w, 6), round(d, 6)]
        printer["origin"] = [round(-w / 2, 6), round(-d / 2, 6)] if _bool(values, "machine_center_is_zero", False) else [0.0, 0.0]
    _put(printer, "max_height", _pos(values, "machine_height"))
    nozzle = _pos(values, "machine_nozzle_size") or 0.4
    _put(printer, "nozzle_diameter", _pos(values, "machine_nozzle_size"))
    _put(printer, "filament_diameter", _pos(values, "material_diameter"))
    lh = _pos(values, "layer_height")
    if lh:
        if _bool(values, "adaptive_layer_height_enabled", False) and (_pos(values, "adaptive_layer_height_variation") or 0) > 0:
            var = _pos(values, "adaptive_layer_height_variation")
            lo, hi = max(0.04, lh - var), lh + var
        else:
            lo, hi = max(0.04, min(lh, 0.25 * nozzle)), lh
        if hi > nozzle:
            notes.append(f"layer_height {hi} is above the nozzle {nozzle}; max layer height set to the nozzle")
            hi = nozzle
        lo = min(lo, hi)
        _put(printer, "min_layer_height", lo)
        _put(printer, "max_layer_height", hi)
    _put(printer, "first_layer_height", _pos(values, "layer_height_0"))
    if "relative_extrusion" in values:
        printer["relative_e"] = bool(_bool(values, "relative_extrusion"))
    for ours, cura in (("start_gcode", "machine_start_gcode"), ("end_gcode", "machine_end_gcode")):
        if values.get(cura) is not None:
            printer[ours] = convert_gcode_template(values[cura], values, notes)

    sp = _pos(values, "speed_print")
    _put(speeds, "external_perimeter", _pos(values, "speed_wall_0") or sp)
    _put(speeds, "perimeter", _pos(values, "speed_wall_x") or sp)
    _put(speeds, "internal_infill", _pos(values, "speed_infill") or sp)
    _put(speeds, "solid_infill", _pos(values, "speed_topbottom") or sp)
    _put(speeds, "top_solid_infill", _pos(values, "speed_roofing") or _pos(values, "speed_topbottom") or sp)
    _put(speeds, "support", _pos(values, "speed_support"))
    _put(speeds, "skirt", _pos(values, "skirt_brim_speed"))
    if _bool(values, "bridge_settings_enabled", False):
        _put(speeds, "bridge", _pos(values, "bridge_skin_speed"))
    _put(speeds, "travel", _pos(values, "speed_travel"))
    _put(speeds, "first_layer", _pos(values, "speed_print_layer_0") or _pos(values, "speed_layer_0"))
    _put(speeds, "z", _pos(values, "speed_z_hop"))

    if "retraction_enable" in values and not _bool(values, "retraction_enable"):
        retraction["length"] = 0.0
    else:
        amount = _num(values, "retraction_amount")
        _put(retraction, "length", max(0.0, amount) if amount is not None else None)
    _put(retraction, "speed", _pos(values, "retraction_retract_speed"))
    _put(retraction, "deretract_speed", _pos(values, "retraction_prime_speed"))
    if "retraction_hop_enabled" in values:
        hop = _num(values, "retraction_hop") if _bool(values, "retraction_hop_enabled") else 0.0
        _put(retraction, "z_hop", max(0.0, hop or 0.0))
    mt = _num(values, "retraction_min_travel")
    _put(retraction, "min_travel", max(0.0, mt) if mt is not None else None)
    if "retract_at_layer_change" in values:
        retraction["retract_on_layer_change"] = bool(_bool(values, "retract_at_layer_change"))

    feed = [_pos(values, f"machine_max_feedrate_{a}", notes) for a in "xyze"]
    if all(feed):
        limits["max_feedrate"] = [round(f, 6) for f in feed]
    acc = [_pos(values, f"machine_max_acceleration_{a}", notes) for a in "xyze"]
    if all(acc):
        limits["max_acceleration"] = [round(a, 6) for a in acc]
    print_acc = _pos(values, "acceleration_print", notes) if _bool(values, "acceleration_enabled", False) else None
    _put(limits, "print_acceleration", print_acc or _pos(values, "machine_acceleration", notes))
    if _bool(values, "acceleration_enabled", False):
        _put(limits, "travel_acceleration", _pos(values, "acceleration_travel", notes))
    jxy, jz, je = (_pos(values, k, notes) for k in ("machine_max_jerk_xy", "machine_max_jerk_z", "machine_max_jerk_e"))
    if jxy and jz and je:
        limits["jerk"] = [round(jxy, 6), round(jxy, 6), round(jz, 6), round(je, 6)]
    mf = _num(values, "machine_minimum_feedrate")
    _put(limits, "minimum_feedrate", max(0.0, mf) if mf is not None else None)
    limits["emit_limits"] = False

    _put(print_, "perimeters", int(_num(values, "wall_line_count")) if _num(values, "wall_line_count") is not None else None)
    for key in ("top_thickness", "bottom_thickness"):
        v = _num(values, key)
        _put(print_, key, max(0.0, v) if v is not None else None)
    dens = _num(values, "infill_sparse_density")
    _put(print_, "infill_density", min(100.0, max(0.0, dens)) if dens is not None else None)
    pattern = values.get("infill_pattern")
    if pattern is not None:
        table = {"grid": "grid", "lines": "rectilinear", "zigzag": "rectilinear", "triangles": "triangles",
                 "gyroid": "gyroid", "trihexagon": "triangles"}
        if str(pattern) not in table:
            notes.append(f"infill pattern {pattern!r} has no stl2gcode equivalent; using grid")
        print_["infill_pattern"] = table.get(str(pattern), "grid")
    lw = _pos(values, "wall_line_width_0") or _pos(values, "line_width")
    _put(print_, "extrusion_width", lw)
    factor = _pos(values, "initial_layer_line_width_factor")
    if lw and factor:
        _put(print_, "first_layer_width", lw * factor / 100.0)
    adhesion = str(values.get("adhesion_type") or "")
    if adhesion:
        if adhesion == "skirt":
            _put(print_, "skirt_loops", int(_num(values, "skirt_line_count") or 1))
            g = _num(values, "skirt_gap")
            _put(print_, "skirt_distance", max(0.0, g) if g is not None else None)
            print_["brim_width"] = 0.0
        elif adhesion == "brim":
            print_["skirt_loops"] = 0
            _put(print_, "brim_width", _pos(values, "brim_width") or 0.0)
        else:
            print_["skirt_loops"] = 0
            print_["brim_width"] = 0.0
            if adhesion == "raft":
                notes.append("raft adhesion is not supported by stl2gcode; printed without it")
    flow = _pos(values, "material_flow")
    _put(print_, "extrusion_multiplier", flow / 100.0 if flow else None)
    if "outer_inset_first" in values:
        print_["external_perimeters_first"] = bool(_bool(values, "outer_inset_first"))
    seam = values.get("z_seam_type")
    if seam is not None:
        print_["seam"] = {"back": "rear", "shortest": "nearest", "sharpest_corner": "aligned"}.get(str(seam), "aligned")
    if "support_enable" in values:
        print_["support"] = ("everywhere" if str(values.get("support_type")) == "everywhere" else "buildplate") \
            if _bool(values, "support_enable") else "none"

    _put(material, "name", str(values["material_name"]) if values.get("material_name") else None)
    heated = _bool(values, "machine_heated_bed", True)
    t = _num(values, "material_print_temperature")
    t0 = _num(values, "material_print_temperature_layer_0")
    _put(material, "temperature", max(0.0, t) if t is not None else None)
    _put(material, "first_layer_temperature", max(0.0, t0) if t0 is not None else (max(0.0, t) if t is not None else None))
    b = _num(values, "material_bed_temperature")
    b0 = _num(values, "material_bed_temperature_layer_0")
    if not heated:
        material["bed_temperature"] = material["first_layer_bed_temperature"] = 0.0
    else:
        _put(material, "bed_temperature", max(0.0, b) if b is not None else None)
        _put(material, "first_layer_bed_temperature", max(0.0, b0) if b0 is not None else (max(0.0, b) if b is not None else None))

    if "cool_fan_enabled" in values and not _bool(values, "cool_fan_enabled"):
        cooling["fan_speed"] = 0.0
    else:
        fs = _num(values, "cool_fan_speed")
        _put(cooling, "fan_speed", min(100.0, max(0.0, fs)) if fs is not None else None)
    fs0 = _num(values, "cool_fan_speed_0")
    if fs0 is not None:
        cooling["disable_fan_first_layers"] = 1 if fs0 <= 0 else 0
    mlt = _num(values, "cool_min_layer_time")
    _put(cooling, "min_layer_time", max(0.0, mlt) if mlt is not None else None)
    _put(cooling, "min_print_speed", _pos(values, "cool_min_speed"))

    p = {s: v for s, v in (("printer", printer), ("limits", limits), ("speeds", speeds),
                            ("retraction", retraction), ("print", print_)) if v}
    m = {s: v for s, v in (("material", material), ("cooling", cooling)) if v}
    return Mapped(p, m, notes)


# ------------------------------------------------------------------------------------ TOML out

def toml_string(s: str) -> str:
    """A TOML basic string for any text (control characters escaped)."""
    out = ['"']
    for ch in s:
        code = ord(ch)
        if ch == '"':
            out.append('\\"')
        elif ch == "\\":
            out.append("\\\\")
        elif ch == "\n":
            out.append("\\n")
        elif ch == "\t":
            out.append("\\t")
        elif ch == "\r":
            out.append("\\r")
        elif code < 0x20 or code == 0x7F:
            out.append(f"\\u{code:04X}")
        else:
            out.append(ch)
    out.append('"')
    return "".join(out)


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"cannot write {v} as TOML")
        return repr(float(v))
    if isinstance(v, str):
        return toml_string(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def to_toml(sections: Mapping[str, Mapping[str, Any]], comment: str = "") -> str:
    lines = [f"# {comment}"] if comment else []
    for name, body in sections.items():
        lines.append(f"[{name}]")
        lines.extend(f"{k} = {toml_value(v)}" for k, v in body.items())
        lines.append("")
    return "\n".join(lines) + "\n"


def to_overrides(sections: Mapping[str, Mapping[str, Any]]) -> list[str]:
    return [f"{s}.{k}={toml_value(v)}" for s, body in sections.items() for k, v in body.items()]
