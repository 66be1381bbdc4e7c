"""`stl2gcode export-3mf`: a PrusaSlicer project (3MF) that PrusaSlicer slices with our hole-aware layers.

The archive holds the part in the orientation holeopt chose, resting on the bed and centred on it,
and PrusaSlicer's own metadata files:

    [Content_Types].xml, _rels/.rels         OPC boilerplate
    3D/3dmodel.model                          the mesh (object 1) and one build item placing it on the bed
    Metadata/Slic3r_PE_model.config           object / volume names (what PrusaSlicer writes itself)
    Metadata/Slic3r_PE.config                 print, filament and printer settings from our profile
    Metadata/Slic3r_PE_layer_heights_profile.txt   our layer table as PrusaSlicer's variable layer height

How PrusaSlicer reads the layer height profile (PrusaSlicer 2.5, src/libslic3r):

* Format/3mf.cpp: one line per object, ``object_id=N|z;h;z;h;…`` (N = 1-based object index). A line
  with fewer than 6 numbers (≤ 2 pairs) or an odd count is dropped with only a log message.
* PrintObject::update_layer_height_profile: the profile is also dropped, silently, unless its last z is
  the object's height within 1e-3 mm.
* Slicing.cpp generate_object_layers(): without a raft the first layer is `first_layer_height` from the
  config, whatever the profile says. Every further layer starting at print_z gets the height the profile
  gives at z = print_z + min_layer_height / 2, interpolating linearly between consecutive pairs (the
  last pair with z ≤ the query wins, so repeated z values make steps).

So each run of equal-height layers [z_bottom, z_top] of our table is written as the two pairs
(z_bottom, h) (z_top, h): the profile is a step function equal to h on the run, and PrusaSlicer's query
point, min_layer_height / 2 above a layer's bottom, always falls inside the layer it sizes (our layers
are ≥ d_min ≥ min_layer_height thick). The config's first_layer_height is our first layer, and
min/max_layer_height bracket the table, so PrusaSlicer reproduces our boundaries exactly (up to its
3-decimal G-code output) — see tests/test_prusaslicer.py.

Slic3r_PE.config is what PrusaSlicer's own exporter writes: a header line (PrusaSlicer never reads the
first line), then ``; key = value`` lines; its reader walks them from the end and stops at the first line
that is not of that form or is shorter than 10 characters, so every line here is checked for both.

All bytes are deterministic: entries sorted by name, fixed timestamps and attributes, no dates.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping
from xml.sax.saxutils import escape, quoteattr

import numpy as np

from holeopt.errors import UserError

#: PrusaSlicer's names of the files it reads from a 3MF (src/libslic3r/Format/3mf.cpp)
MODEL_FILE = "3D/3dmodel.model"
CONTENT_TYPES_FILE = "[Content_Types].xml"
RELATIONSHIPS_FILE = "_rels/.rels"
PRINT_CONFIG_FILE = "Metadata/Slic3r_PE.config"
MODEL_CONFIG_FILE = "Metadata/Slic3r_PE_model.config"
LAYER_HEIGHTS_PROFILE_FILE = "Metadata/Slic3r_PE_layer_heights_profile.txt"

#: PrusaSlicer drops a layer height profile whose last z is further than this from the object height, mm
PROFILE_TOP_TOLERANCE = 1e-3
#: fixed zip entry timestamp (the earliest a zip can hold), so the bytes do not depend on the clock
ZIP_DATE_TIME = (1980, 1, 1, 0, 0, 0)
#: heights closer than this are one run of the profile, mm
_SAME_HEIGHT = 1e-9

#: printer profile used when --profile is not given (the printer PrusaSlicer users most likely have)


# ---------------------------------------------------------------------------------------------
# the layer height profile
# ---------------------------------------------------------------------------------------------


def layer_height_profile(tops: np.ndarray, heights: np.ndarray) -> np.ndarray:
    """PrusaSlicer's flat profile [z0, h0, z1, h1, …] for a layer table.

    tops, heights: (L,) float64, contiguous from z = 0 (a `holeopt.layers.LayerTable`'s arrays).
    Returns (2·P,) float64 with P ≥ 3 pairs: every run of equal heights as (run bottom, h), (run top, h);
    the last z is tops[-1]. A table of one run gets a middle pair, since PrusaSlicer needs more than two.
    """
    tops = np.asarray(tops, dtype=np.float64).reshape(-1)
    heights = np.asarray(heights, dtype=np.float64).reshape(-1)
    if len(tops) == 0:
        raise ValueError("layer_height_profile: empty layer table")
    bottoms = np.concatenate([[0.0], tops[:-1]])
    # a run starts where the height changes; its top is the top of the layer before the next run
    starts = np.flatnonzero(np.concatenate([[True], np.abs(np.diff(heights)) > _SAME_HEIGHT]))
    ends = np.concatenate([starts[1:] - 1, [len(tops) - 1]])
    z = np.stack([bottoms[starts], tops[ends]], axis=1).reshape(-1)
    h = np.repeat(heights[starts], 2)
    if len(starts) == 1:
        z = np.array([z[0], 0.5 * (z[0] + z[1]), z[1]])
        h = np.repeat(h[:1], 3)
    return np.stack([z, h], axis=1).reshape(-1)


def format_layer_height_profile(profile: np.ndarray, object_id: int = 1) -> str:
    """One line of Slic3r_PE_layer_heights_profile.txt: ``object_id=1|z;h;z;h;…`` (numbers round-trip exactly)."""
    values = np.asarray(profile, dtype=np.float64).reshape(-1)
    if len(values) < 6 or len(values) % 2:
        raise ValueError(f"a PrusaSlicer layer height profile needs ≥ 3 (z, h) pairs, got {len(values) / 2:g}")
    return f"object_id={int(object_id)}|" + ";".join(repr(float(v) + 0.0) for v in values) + "\n"


def parse_layer_height_profile(text: str) -> dict[int, np.ndarray]:
    """{object_id: (2·P,) profile} from Slic3r_PE_layer_heights_profile.txt, keeping only the lines PrusaSlicer keeps."""
    out: dict[int, np.ndarray] = {}
    for line in text.rstrip("\n").split("\n"):
        head, sep, body = line.partition("|")
        key, eq, number = head.partition("=")
        if not sep or not eq or key != "object_id":
            continue
        values = body.split(";")
        if len(values) <= 4 or len(values) % 2:
            continue
        out[int(number)] = np.array([float(v) for v in values])
    return out


def profile_height_at(profile: np.ndarray, z: np.ndarray) -> np.ndarray:
    """PrusaSlicer's interpolation of a profile at heights z (generate_object_layers): the last pair with
    z_i ≤ z and the next one, linearly; beyond the last pair its height. z: (N,) → (N,)."""
    pairs = np.asarray(profile, dtype=np.float64).reshape(-1, 2)
    z = np.asarray(z, dtype=np.float64)
    i = np.clip(np.searchsorted(pairs[:, 0], z, side="right") - 1, 0, len(pairs) - 1)
    j = np.minimum(i + 1, len(pairs) - 1)
    z1, h1, z2, h2 = pairs[i, 0], pairs[i, 1], pairs[j, 0], pairs[j, 1]
    span = z2 - z1
    t = np.divide(z - z1, span, out=np.zeros_like(z), where=span > 0)
    return np.where(j > i, h1 + (h2 - h1) * t, h1)


def simulate_prusaslicer_layers(profile: np.ndarray, first_layer_height: float, min_layer_height: float, object_height: float) -> np.ndarray:
    """(L, 2) [print_z, height] that PrusaSlicer's generate_object_layers() makes of `profile` (no raft,
    no shrinkage compensation). A loop over layers, as PrusaSlicer's own; used to check exports."""
    out = [[first_layer_height, first_layer_height]]
    print_z = first_layer_height
    while print_z + 0.5 * min_layer_height < object_height:
        height = float(profile_height_at(profile, np.array([print_z + 0.5 * min_layer_height]))[0])
        if print_z + 0.5 * height >= object_height:
            break
        print_z += height
        out.append([print_z, height])
    return np.array(out)


# ---------------------------------------------------------------------------------------------
# the print config (Metadata/Slic3r_PE.config)
# ---------------------------------------------------------------------------------------------


def escape_string_cstyle(text: str) -> str:
    """PrusaSlicer's escape_string_cstyle: newline, carriage return and backslash as \\n, \\r, \\\\."""
    return text.replace("\\", "\\\\").replace("\r", "\\r").replace("\n", "\\n")


def _num(value: float) -> str:
    """A PrusaSlicer float value: up to 6 decimals, no trailing zeros, never '-0'."""
    s = f"{float(value):.6f}".rstrip("0").rstrip(".")
    return "0" if s in ("", "-0") else s


def _pair(value: float) -> str:
    """A machine-limit vector (normal mode, stealth mode) with the same value in both."""
    return f"{_num(value)},{_num(value)}"


#: text PrusaSlicer's macro processor would not leave alone: braces, and '[' opening a legacy [placeholder]
_MACRO_CHARS = re.compile(r"[{}]|\[(?=[A-Za-z_][A-Za-z0-9_]*(?:\[\d+\]|_\d+)?\])")


def _literal(text: str) -> str:
    """`text` as PrusaSlicer macro-language text that expands to itself ('{' → '{"{"}', a string literal)."""
    return _MACRO_CHARS.sub(lambda m: '{"' + m.group(0) + '"}', text)


#: our placeholders whose value PrusaSlicer knows only while slicing -> PrusaSlicer macro expressions
_PRUSASLICER_EXPRESSIONS = {
    "temperature": "{temperature[0]}",
    "first_layer_temperature": "{first_layer_temperature[0]}",
    "bed_temperature": "{bed_temperature[0]}",
    "first_layer_bed_temperature": "{first_layer_bed_temperature[0]}",
    "nozzle_diameter": "{nozzle_diameter[0]}",
    "filament_diameter": "{filament_diameter[0]}",
    "first_layer_height": "{first_layer_height}",
    "max_height": "{max_print_height}",
    "layer_count": "{total_layer_count}",
    "max_layer_z": "{max_layer_z}",
    "park_z": "{min(max_layer_z + 10, max_print_height)}",
    "print_min_x": "{first_layer_print_min[0]}",
    "print_min_y": "{first_layer_print_min[1]}",
    "print_max_x": "{first_layer_print_max[0]}",
    "print_max_y": "{first_layer_print_max[1]}",
}


def to_prusaslicer_gcode(template: str, profile, where: str = "G-code") -> str:
    """Our start/end G-code template in PrusaSlicer's macro language.

    Placeholders PrusaSlicer knows while slicing become its expressions ({first_layer_temperature} →
    {first_layer_temperature[0]}, {park_z} → {min(max_layer_z + 10, max_print_height)}, …); the others
    ({bed_center_x}, {printer_name}, {section.key}, …) become their values from `profile`. Inside a
    larger expression or a condition ({if max_layer_z > 100}…) each name becomes the same expression
    (parenthesised) or its value as a literal; the rest of the macro is PrusaSlicer's syntax already.
    Literal braces ({{, }}) and text PrusaSlicer would take for a legacy [placeholder] become string
    literals. An unknown placeholder or a template we cannot evaluate is the same UserError as in our writer.
    """
    from gcodegen.macros import rewrite_block, segments, single_reference
    from gcodegen.profile import TEMPLATE_KEYS
    from gcodegen.writer import placeholder_variables, unknown_placeholder

    variables = placeholder_variables(profile)

    def known(name: str) -> None:
        if name not in variables:
            raise unknown_placeholder(name, variables, where)
        if name in TEMPLATE_KEYS:
            raise UserError(f"{where}: {{{name}}} cannot be used here: a G-code template cannot include another")

    def reference(name: str, index: str | None, line: int) -> str:
        known(name)
        if name in _PRUSASLICER_EXPRESSIONS and index is None:
            return "(" + _PRUSASLICER_EXPRESSIONS[name][1:-1] + ")"
        value = variables[name]
        if index is not None:
            if not index.isdigit() or not isinstance(value, tuple) or int(index) >= len(value):
                raise UserError(f"{where} line {line}: {name}[{index}] cannot be written for PrusaSlicer; "
                                "index a list setting with a number")
            value = value[int(index)]
        return _macro_literal(value)

    out = []
    for kind, value in segments(template, where):
        if kind == "text":
            out.append(_literal(value))
        elif kind == "brace":
            out.append(_literal(value))
        elif single_reference(value) is not None:
            name = single_reference(value)
            known(name)
            out.append(_PRUSASLICER_EXPRESSIONS.get(name) or _literal(placeholder_values_of(variables)[name]))
        else:
            out.append("{" + rewrite_block(template, value, reference) + "}")
    return "".join(out)


def placeholder_values_of(variables: Mapping[str, Any]) -> dict[str, str]:
    from gcodegen.writer import _placeholder_value

    return {k: _placeholder_value(v) for k, v in variables.items()}


def _macro_literal(value) -> str:
    """A value as a PrusaSlicer macro literal: a number, true / false, or a "string"."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return _num(float(value)) if isinstance(value, float) else str(value)
    from gcodegen.macros import format_value

    text = format_value(value)
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def prusaslicer_config(profile, first_layer_height: float, layer_height: float, min_layer_height: float, max_layer_height: float) -> dict[str, str]:
    """PrusaSlicer 2.5 settings (key -> serialized value) for `profile` and a layer table's limits.

    first_layer_height: the table's first layer; layer_height: PrusaSlicer's base layer height (the
    height of the rest of the part, d_max); min/max_layer_height: the extruder's variable layer height
    limits (they must bracket every height of the table). Keys PrusaSlicer does not get from here keep
    its defaults.
    """
    from gcodegen.gcode.flavors import flavor

    p, lim, sp, r, c, pr, m = (profile[s] for s in ("printer", "limits", "speeds", "retraction", "cooling", "print", "material"))
    ox, oy = p.origin
    w, d = p.bed_size
    top = pr.top_thickness
    bottom = pr.bottom_thickness
    fan = c.fan_speed
    cfg: dict[str, Any] = {
        "printer_technology": "FFF",
        # printer
        "bed_shape": f"{_num(ox)}x{_num(oy)},{_num(ox + w)}x{_num(oy)},{_num(ox + w)}x{_num(oy + d)},{_num(ox)}x{_num(oy + d)}",
        "max_print_height": _num(p.max_height),
        "nozzle_diameter": _num(p.nozzle_diameter),
        "gcode_flavor": flavor(p.flavor).prusaslicer,  # 2.5 has no Klipper flavour: Klipper takes Marlin 2 G-code
        "use_relative_e_distances": int(p.relative_e),
        # PrusaSlicer refuses relative E without a reset at each layer (float accuracy)
        "layer_gcode": "G92 E0" if p.relative_e else "",
        "variable_layer_height": 1,
        "min_layer_height": _num(min_layer_height),
        "max_layer_height": _num(max_layer_height),
        "z_offset": 0,
        "start_gcode": escape_string_cstyle(to_prusaslicer_gcode(p.start_gcode, profile, "printer.start_gcode")),
        "end_gcode": escape_string_cstyle(to_prusaslicer_gcode(p.end_gcode, profile, "printer.end_gcode")),
        "retract_length": _num(r.length),
        "retract_speed": _num(r.speed),
        "deretract_speed": _num(r.deretract_speed),
        "retract_lift": _num(r.z_hop),
        "retract_before_travel": _num(r.min_travel),
        "retract_layer_change": int(r.retract_on_layer_change),
        "wipe": int(r.wipe),
        "avoid_crossing_perimeters": int(r.combing),
        "avoid_crossing_perimeters_max_detour": _num(r.combing_max_detour),
        # machine limits
        "machine_limits_usage": "emit_to_gcode" if lim.emit_limits else "time_estimate_only",
        "machine_max_acceleration_extruding": _pair(lim.print_acceleration),
        "machine_max_acceleration_retracting": _pair(lim.retract_acceleration),
        "machine_max_acceleration_travel": _pair(lim.travel_acceleration),
        "machine_min_extruding_rate": _pair(lim.minimum_feedrate),
        "machine_min_travel_rate": _pair(lim.minimum_travel_feedrate),
        # layers
        "layer_height": _num(layer_height),
        "first_layer_height": _num(first_layer_height),
        # print
        "perimeters": int(pr.perimeters),
        "top_solid_layers": 0 if top <= 0 else max(1, math.ceil(top / layer_height - 1e-9)),
        "bottom_solid_layers": 0 if bottom <= 0 else max(1, math.ceil(bottom / layer_height - 1e-9)),
        "top_solid_min_thickness": _num(top),
        "bottom_solid_min_thickness": _num(bottom),
        "fill_density": f"{_num(pr.infill_density)}%",
        "fill_pattern": pr.infill_pattern,
        "external_perimeters_first": int(pr.external_perimeters_first),
        "seam_position": pr.seam,
        "extrusion_width": _num(pr.extrusion_width),
        "first_layer_extrusion_width": _num(pr.first_layer_width),
        "skirts": int(pr.skirt_loops),
        "skirt_distance": _num(pr.skirt_distance),
        "brim_width": _num(pr.brim_width),
        "support_material": int(pr.support != "none"),
        "support_material_auto": 1,
        "support_material_buildplate_only": int(pr.support == "buildplate"),
        # speeds, mm/s
        "perimeter_speed": _num(sp.perimeter),
        "external_perimeter_speed": _num(sp.external_perimeter),
        "infill_speed": _num(sp.internal_infill),
        "solid_infill_speed": _num(sp.solid_infill),
        "top_solid_infill_speed": _num(sp.top_solid_infill),
        "support_material_speed": _num(sp.support),
        "bridge_speed": _num(sp.bridge),
        "travel_speed": _num(sp.travel),
        "travel_speed_z": _num(sp.z),
        "first_layer_speed": _num(sp.first_layer),
        # cooling: a constant fan (min = max) after the first layers, slow-down below the layer time
        "cooling": int(fan > 0 or c.min_layer_time > 0),
        "fan_always_on": int(fan > 0),
        "min_fan_speed": _num(fan),
        "max_fan_speed": _num(fan),
        "bridge_fan_speed": _num(fan),
        "disable_fan_first_layers": int(c.disable_fan_first_layers),
        "slowdown_below_layer_time": _num(c.min_layer_time),
        "min_print_speed": _num(c.min_print_speed),
        # filament
        "filament_diameter": _num(p.filament_diameter),
        "extrusion_multiplier": _num(pr.extrusion_multiplier),
        "temperature": _num(m.temperature),
        "first_layer_temperature": _num(m.first_layer_temperature),
        "bed_temperature": _num(m.bed_temperature),
        "first_layer_bed_temperature": _num(m.first_layer_bed_temperature),
        "filament_density": _num(m.density),
        "filament_cost": _num(m.cost),
    }
    for axis, i in zip("xyze", range(4)):
        cfg[f"machine_max_feedrate_{axis}"] = _pair(lim.max_feedrate[i])
        cfg[f"machine_max_acceleration_{axis}"] = _pair(lim.max_acceleration[i])
        cfg[f"machine_max_jerk_{axis}"] = _pair(lim.jerk[i])
    return {k: str(v) for k, v in sorted(cfg.items())}


def format_print_config(config: Mapping[str, str], header: str) -> str:
    """Slic3r_PE.config text: '; <header>', a blank line, then '; key = value' per key (PrusaSlicer's layout)."""
    lines = [f"; {header}", ""]
    for key, value in config.items():
        if "\n" in value or "\r" in value:
            raise ValueError(f"PrusaSlicer config value of {key} must be escaped (no newlines)")
        line = f"; {key} = {value}"
        if len(line) < 10:  # PrusaSlicer's reader stops at a shorter line and loses every key above it
            raise ValueError(f"PrusaSlicer config line {line!r} is shorter than 10 characters")
        lines.append(line)
    return "\n".join(lines) + "\n"


def parse_print_config(text: str) -> dict[str, str]:
    """The '; key = value' lines PrusaSlicer reads from Slic3r_PE.config (walking up from the end)."""
    out: dict[str, str] = {}
    lines = text.replace("\r", "\n").split("\n")
    for line in reversed([ln for ln in lines[1:] if ln]):
        if len(line) < 10 or not line.startswith("; ") or " = " not in line:
            break
        key, _, value = line[2:].partition(" = ")
        out.setdefault(key.strip(), value)
    return dict(sorted(out.items()))


# ---------------------------------------------------------------------------------------------
# the model and the archive
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Placement:
    """Where the part goes: vertices (V, 3) relative to the bounding-box centre, faces (F, 3), and the
    build item's translation (bed centre x, bed centre y, half the height), mm."""

    vertices: np.ndarray
    faces: np.ndarray
    translation: np.ndarray
    size: np.ndarray


def place_on_bed(vertices: np.ndarray, faces: np.ndarray, profile) -> Placement:
    """Centre the part on the bed of `profile`, resting on z = 0. Drops facets with a repeated vertex
    (3MF forbids them) and vertices no facet uses. Raises UserError if the part does not fit."""
    faces = np.asarray(faces, dtype=np.int64)
    keep = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    used, inverse = np.unique(faces[keep], return_inverse=True)
    verts = np.asarray(vertices, dtype=np.float64)[used]
    faces = inverse.reshape(-1, 3)
    lo, hi = verts.min(axis=0), verts.max(axis=0)
    size = hi - lo
    p = profile.printer
    bed = np.asarray(p.bed_size, dtype=np.float64)
    if np.any(size[:2] > bed + 1e-6):
        raise UserError(
            f"the part is {size[0]:.1f} × {size[1]:.1f} mm in this orientation but the bed of {p.name} is "
            f"{bed[0]:g} × {bed[1]:g} mm; scale or reorient the part, or choose a bigger printer (--profile)"
        )
    if size[2] > p.max_height + 1e-6:
        raise UserError(
            f"the part is {size[2]:.2f} mm tall in this orientation but {p.name} prints at most {p.max_height:g} mm; "
            f"scale or reorient the part, or choose a taller printer (--profile)"
        )
    centre = 0.5 * (lo + hi)
    translation = np.array([p.origin[0] + bed[0] / 2.0, p.origin[1] + bed[1] / 2.0, 0.5 * size[2]])
    return Placement(verts - centre, faces, translation, size)


def _fmt_array(fmt: str, values: np.ndarray) -> str:
    """`fmt` repeated once per row of `values`, filled in one C-level formatting call."""
    values = np.asarray(values)
    if values.size == 0:
        return ""
    return (fmt * len(values)) % tuple(values.reshape(-1).tolist())


def model_xml(placement: Placement, name: str) -> str:
    """3D/3dmodel.model: object 1 (the mesh) and a build item translating it onto the bed."""
    from gcodegen.writer import generator_version

    vertices = _fmt_array('     <vertex x="%.9g" y="%.9g" z="%.9g"/>\n', placement.vertices + 0.0)
    triangles = _fmt_array('     <triangle v1="%d" v2="%d" v3="%d"/>\n', placement.faces)
    tx, ty, tz = (_num(v) for v in placement.translation)
    return (
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        '<model unit="millimeter" xml:lang="en-US" xmlns="http://schemas.microsoft.com/3dmanufacturing/core/2015/02" '
        'xmlns:slic3rpe="http://schemas.slic3r.org/3mf/2017/06">\n'
        ' <metadata name="slic3rpe:Version3mf">1</metadata>\n'
        f" <metadata name=\"Title\">{escape(name)}</metadata>\n"
        f" <metadata name=\"Application\">stl2gcode-{escape(generator_version())}</metadata>\n"
        " <resources>\n"
        '  <object id="1" type="model">\n'
        "   <mesh>\n"
        "    <vertices>\n" + vertices + "    </vertices>\n"
        "    <triangles>\n" + triangles + "    </triangles>\n"
        "   </mesh>\n"
        "  </object>\n"
        " </resources>\n"
        " <build>\n"
        f'  <item objectid="1" transform="1 0 0 0 1 0 0 0 1 {tx} {ty} {tz}" printable="1"/>\n'
        " </build>\n"
        "</model>\n"
    )


def model_config_xml(name: str, facet_count: int) -> str:
    """Metadata/Slic3r_PE_model.config: the object's and its one volume's names, as PrusaSlicer writes it."""
    n = quoteattr(name)
    return (
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        "<config>\n"
        ' <object id="1" instances_count="1">\n'
        f'  <metadata type="object" key="name" value={n}/>\n'
        f'  <volume firstid="0" lastid="{int(facet_count) - 1}">\n'
        f'   <metadata type="volume" key="name" value={n}/>\n'
        '   <metadata type="volume" key="volume_type" value="ModelPart"/>\n'
        '   <metadata type="volume" key="matrix" value="1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1"/>\n'
        "  </volume>\n"
        " </object>\n"
        "</config>\n"
    )


CONTENT_TYPES_XML = (
    '<?xml version="1.0" encoding="UTF-8"?>\n'
    '<Types xmlns="http://schemas.openxmlformats.org/package/2006/content-types">\n'
    ' <Default Extension="rels" ContentType="application/vnd.openxmlformats-package.relationships+xml"/>\n'
    ' <Default Extension="model" ContentType="application/vnd.ms-package.3dmanufacturing-3dmodel+xml"/>\n'
    "</Types>\n"
)

RELATIONSHIPS_XML = (
    '<?xml version="1.0" encoding="UTF-8"?>\n'
    '<Relationships xmlns="http://schemas.openxmlformats.org/package/2006/relationships">\n'
    ' <Relationship Target="/3D/3dmodel.model" Id="rel-1" Type="http://schemas.microsoft.com/3dmanufacturing/2013/01/3dmodel"/>\n'
    "</Relationships>\n"
)


def zip_bytes(entries: Mapping[str, bytes]) -> bytes:
    """A deflated zip of `entries`, sorted by name, with fixed timestamps and attributes."""
    import io

    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        for name in sorted(entries):
            info = zipfile.ZipInfo(name, date_time=ZIP_DATE_TIME)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.create_system = 3
            info.external_attr = 0o100644 << 16
            archive.writestr(info, entries[name], compress_type=zipfile.ZIP_DEFLATED, compresslevel=6)
    return buffer.getvalue()


@dataclass(frozen=True)
class Project:
    """A PrusaSlicer project ready to write: `data` (the 3MF bytes) and what it holds."""

    data: bytes
    profile_values: np.ndarray
    config: dict[str, str]
    object_height: float
    layer_count: int


def layer_limits(profile, table_heights: np.ndarray, d_min: float, d_max: float) -> tuple[float, float]:
    """PrusaSlicer's min/max_layer_height: the printer's limits widened to hold d_min, d_max and every
    layer of the table above the first (PrusaSlicer never applies them to the first layer)."""
    rest = np.asarray(table_heights, dtype=np.float64)[1:]
    lo = min([profile.printer.min_layer_height, d_min] + ([float(rest.min())] if len(rest) else []))
    hi = max([profile.printer.max_layer_height, d_max] + ([float(rest.max())] if len(rest) else []))
    # written with 6 decimals: round outwards so the written limits still hold every layer
    return math.floor(lo * 1e6 + 1e-6) / 1e6, math.ceil(hi * 1e6 - 1e-6) / 1e6


def build_project(vertices, faces, tops, heights, profile, name: str, d_min: float, d_max: float) -> Project:
    """The 3MF of a part (`vertices` (V, 3), `faces` (F, 3), already oriented) sliced by the layer table
    (`tops`, `heights`: (L,), from z = 0 at the part's bottom) with `profile`'s settings."""
    from gcodegen.writer import generator_version

    placement = place_on_bed(vertices, faces, profile)
    tops = np.asarray(tops, dtype=np.float64)
    heights = np.asarray(heights, dtype=np.float64)
    # PrusaSlicer's object height is the z extent of the vertices as it reads them (float32)
    stored = placement.vertices[:, 2].astype(np.float32).astype(np.float64)
    object_height = float(stored.max() - stored.min())
    if abs(tops[-1] - object_height) > 0.5 * PROFILE_TOP_TOLERANCE:
        raise UserError(
            f"the layer table ends at z = {tops[-1]:.4f} mm but the part is {object_height:.4f} mm tall; "
            "PrusaSlicer would ignore the layer heights (this is a bug of stl2gcode: report it)"
        )
    values = layer_height_profile(tops, heights)
    lo, hi = layer_limits(profile, heights, d_min, d_max)
    config = prusaslicer_config(profile, first_layer_height=float(heights[0]), layer_height=d_max, min_layer_height=lo, max_layer_height=hi)
    entries = {
        CONTENT_TYPES_FILE: CONTENT_TYPES_XML.encode(),
        RELATIONSHIPS_FILE: RELATIONSHIPS_XML.encode(),
        MODEL_FILE: model_xml(placement, name).encode("utf-8"),
        MODEL_CONFIG_FILE: model_config_xml(name, len(placement.faces)).encode("utf-8"),
        PRINT_CONFIG_FILE: format_print_config(config, f"generated by stl2gcode {generator_version()}").encode("utf-8"),
        LAYER_HEIGHTS_PROFILE_FILE: format_layer_height_profile(values, 1).encode(),
    }
    return Project(zip_bytes(entries), values, config, object_height, len(tops))


# ---------------------------------------------------------------------------------------------
# profile and analysis options from the command line (shared with plugin.prusaslicer.postprocess)
# ---------------------------------------------------------------------------------------------


# ---------------------------------------------------------------------------------------------
# `stl2gcode export-3mf`
# ---------------------------------------------------------------------------------------------


def export_3mf(stl_path: str | os.PathLike, out_path: str | os.PathLike, profile, options) -> dict:
    """Analyse the STL (holes, orientation settled by the build-time tie-break as `stl2gcode PART.stl`
    does, hole-aware layers) and write the PrusaSlicer project.

    Returns a summary: output path, layer count, first layer, limits, orientation, object height, and
    why that orientation (choice_reason).
    """
    from holeopt.analyze import analyze
    from holeopt.fileio import atomic_write_bytes
    from holeopt.mesh import load_stl

    from gcodegen.pipeline import bed_placement, check_part_fits
    from gcodegen.tiebreak import choose_by_build_time

    mesh = load_stl(stl_path)
    check_part_fits(mesh, profile, options.orientation)
    analysis = analyze(mesh, options, check_oriented=lambda oriented: bed_placement(oriented, profile))
    tie = choose_by_build_time(analysis, profile, progress=False)
    analysis = tie.analysis  # the orientation `stl2gcode PART.stl` slices
    name = Path(os.fspath(stl_path)).stem
    project = build_project(
        analysis.oriented.vertices, analysis.oriented.faces, analysis.table.tops, analysis.table.heights,
        profile, name, options.d_min, options.d_max,
    )
    atomic_write_bytes(out_path, project.data)
    o = analysis.orientation
    return {
        "output": os.fspath(out_path),
        "layers": project.layer_count,
        "first_layer_height": float(analysis.table.heights[0]),
        "min_layer_height": float(project.config["min_layer_height"]),
        "max_layer_height": float(project.config["max_layer_height"]),
        "object_height": project.object_height,
        "theta_x": float(o.theta_x),
        "theta_y": float(o.theta_y),
        "holes": len(analysis.holes),
        "choice_reason": tie.reason,
    }


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The arguments of `stl2gcode export-3mf` (the parser already has --debug)."""
    from plugin.options import add_analysis_options, add_orient_argument, add_profile_arguments

    parser.add_argument("stl", metavar="PART.stl")
    parser.add_argument("-o", "--output", required=True, metavar="PART.3mf", help="the PrusaSlicer project to write")
    add_profile_arguments(parser)
    add_orient_argument(parser)
    add_analysis_options(parser)


def run_export_3mf(args) -> int:
    if not args.output.lower().endswith(".3mf"):
        raise UserError(f"-o {args.output}: the output should be a .3mf file")
    from plugin.options import analysis_options_for, check_command_outputs, load_profile_from

    check_command_outputs(args, {"-o": args.output})
    profile = load_profile_from(args)
    options = analysis_options_for(args, profile)
    summary = export_3mf(args.stl, args.output, profile, options)
    print(
        f"wrote {summary['output']}: {summary['layers']} layers (first {summary['first_layer_height']:g} mm, "
        f"{summary['min_layer_height']:g}–{summary['max_layer_height']:g} mm), {summary['holes']} holes, "
        f"θx = {summary['theta_x']:.2f}°, θy = {summary['theta_y']:.2f}°"
    )
    print(f"  orientation choice: {summary['choice_reason']}")
    return 0
