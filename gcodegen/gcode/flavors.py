"""The firmware flavours: one row per flavour, everything that differs between them.

Every place that writes or reads G-code for a flavour looks it up here: the profile schema
(`printer.flavor` and PrusaSlicer's `gcode_flavor` on .ini import), the writer (machine limits,
temperatures, Cura's ``;FLAVOR:``), the estimator (how M204 / M201-M205 / heater waits are read and
which junction model runs), the PrusaSlicer 3MF export and the Cura plugin. Adding a flavour is one
row of `FLAVORS` (+ tests).

Standard library only: the Cura plugin runs this file inside Cura, where gcodegen is not importable
(`stl2gcode install-cura-plugin` copies it beside the plugin).
"""

from __future__ import annotations

import difflib
import re
from dataclasses import dataclass

try:
    from holeopt.errors import UserError
except ImportError:  # inside Cura (the plugin's copy): no holeopt
    UserError = ValueError  # type: ignore[misc,assignment]

__all__ = ["Flavor", "FLAVORS", "NAMES", "flavor", "from_prusaslicer", "from_cura", "from_commands"]


@dataclass(frozen=True)
class Flavor:
    """One firmware flavour.

    Attributes:
        name: our name (`printer.flavor`).
        aliases: other names `flavor()` accepts for it (lower case).
        prusaslicer: the `gcode_flavor` a PrusaSlicer 2.5 config gets for it (3MF export; 2.5 has no
            Klipper flavour, and Klipper takes Marlin 2 G-code).
        prusaslicer_names: `gcode_flavor` values of a PrusaSlicer config read as this flavour.
        cura: what our Cura-style header writes after ``;FLAVOR:`` (what Cura's G-code reader reads).
        cura_names: Cura `machine_gcode_flavor` / ``;FLAVOR:`` values read as this flavour.
        limits_commands: how the writer sends machine limits: "marlin" (M201, M203 mm/s, M204 P R T,
            M205 X Y Z E, M205 S T), "reprapfirmware" (M201, M203 mm/min, M204 P T, M566 mm/min) or
            "klipper" (SET_VELOCITY_LIMIT).
        junction_deviation: the firmware takes ``M205 J`` (written when limits.junction_deviation > 0).
        m204: how the firmware reads M204: "P/R/T" (Marlin 2: S sets print and travel, then P print,
            R retract, T travel), "S/T" (Marlin 1.x: S print and travel, with S a T is the retract;
            P / R / T without S) or "S" (Klipper: S sets the one acceleration; P and T: the lower).
        reads_m201_m205: M201 / M203 / M205 change the limits (Klipper ignores them).
        motion: the junction model the estimator runs: "marlin" (classic jerk, or junction deviation
            when set) or "klipper" (square corner velocity, one acceleration, minimum cruise ratio).
        heater_wait_s: what ``M109 S`` / ``M190 S`` wait for: "heat" (only while heating, Marlin) or
            "both" (until the target is reached either way, Klipper).
        estimate_as: the flavour the estimator reads this one as and reports (RepRapFirmware: marlin2,
            same M201/M203/M204 meaning; its M566 jerk is not read).
        signature_commands: commands only this firmware takes: a file (or a start G-code) using one
            is for this flavour when nothing else says.
        hotend_set / hotend_wait: the lines that set / set and wait for the hotend temperature,
            ``{t}`` the temperature in °C.
        bed_set / bed_wait: the same for the bed.
        select_tool: a line selecting tool 0 before heating, or None.
        object_labels: how objects are labelled for cancelling: "exclude_object" (Klipper's
            EXCLUDE_OBJECT_DEFINE / _START / _END), "m486" (M486 S / A, Marlin and Prusa firmware),
            "m486_rrf" (RepRapFirmware's ``M486 S0 A"name"``) or None.
        progress: the progress command: "m73" (``M73 P<percent> R<minutes>`` as PrusaSlicer writes
            it) or None (PrusaSlicer writes no M73 for RepRapFirmware).
        firmware_retract: (retract, unretract) commands of firmware retraction, or None.
        pressure_advance: the pressure / linear advance command, ``{}`` the value, or None.
    """

    name: str
    aliases: tuple[str, ...]
    prusaslicer: str
    prusaslicer_names: tuple[str, ...]
    cura: str
    cura_names: tuple[str, ...]
    limits_commands: str
    junction_deviation: bool
    m204: str
    reads_m201_m205: bool
    motion: str
    heater_wait_s: str
    estimate_as: str
    signature_commands: tuple[str, ...] = ()
    hotend_set: str = "M104 S{t} ; set temperature"
    hotend_wait: tuple[str, ...] = ("M109 S{t} ; set temperature and wait for it to be reached",)
    bed_set: str = "M140 S{t} ; set bed temperature"
    bed_wait: tuple[str, ...] = ("M190 S{t} ; set bed temperature and wait for it to be reached",)
    select_tool: str | None = None
    object_labels: str | None = "m486"
    progress: str | None = "m73"
    firmware_retract: tuple[str, str] | None = ("G10", "G11")
    pressure_advance: str | None = "M900 K{} ; linear advance"


#: the flavours, our default first
FLAVORS: tuple[Flavor, ...] = (
    Flavor(
        name="marlin2", aliases=("marlinfirmware", "marlin 2"),
        prusaslicer="marlin2", prusaslicer_names=("marlin2", "marlinfirmware"),
        cura="Marlin", cura_names=("RepRap (Marlin/Sprinter)", "Marlin", "RepRap (Volumetric)", "Marlin(Volumetric)", "Repetier"),
        limits_commands="marlin", junction_deviation=True, m204="P/R/T", reads_m201_m205=True,
        motion="marlin", heater_wait_s="heat", estimate_as="marlin2",
    ),
    Flavor(
        name="marlin", aliases=("marlinlegacy", "marlin 1"),
        prusaslicer="marlin", prusaslicer_names=("marlin", "marlinlegacy"),
        cura="Marlin", cura_names=(),
        limits_commands="marlin", junction_deviation=False, m204="S/T", reads_m201_m205=True,
        motion="marlin", heater_wait_s="heat", estimate_as="marlin",
    ),
    Flavor(
        name="klipper", aliases=(),
        prusaslicer="marlin2", prusaslicer_names=("klipper",),
        cura="Marlin", cura_names=(),
        limits_commands="klipper", junction_deviation=False, m204="S", reads_m201_m205=False,
        motion="klipper", heater_wait_s="both", estimate_as="klipper",
        signature_commands=("SET_VELOCITY_LIMIT", "PRINT_START", "START_PRINT", "SET_PRESSURE_ADVANCE", "EXCLUDE_OBJECT_DEFINE"),
        object_labels="exclude_object", pressure_advance="SET_PRESSURE_ADVANCE ADVANCE={}",
    ),
    Flavor(
        name="reprapfirmware", aliases=("rrf", "duet"),
        prusaslicer="reprapfirmware", prusaslicer_names=("reprapfirmware",),
        cura="RepRap (RepRap)", cura_names=("RepRap (RepRap)", "RepRap"),
        limits_commands="reprapfirmware", junction_deviation=False, m204="P/R/T", reads_m201_m205=True,
        motion="marlin", heater_wait_s="heat", estimate_as="marlin2",
        hotend_set="G10 P0 S{t} ; set temperature",
        hotend_wait=("G10 P0 S{t} ; set temperature", "M116 P0 ; wait for temperature to be reached"),
        select_tool="T0 ; select tool 0", pressure_advance="M572 D0 S{} ; pressure advance",
        object_labels="m486_rrf", progress=None,
    ),
)

#: our flavour names, in table order
NAMES: tuple[str, ...] = tuple(f.name for f in FLAVORS)

_BY_NAME = {key: f for f in FLAVORS for key in (f.name, *f.aliases)}
_BY_PRUSASLICER = {key: f for f in FLAVORS for key in f.prusaslicer_names}
_BY_CURA = {key.lower(): f for f in FLAVORS for key in f.cura_names}


def flavor(name: str | Flavor, what: str = "printer.flavor") -> Flavor:
    """The flavour called `name` (our name or an alias, any case); UserError naming `what` with a
    did-you-mean when there is none."""
    if isinstance(name, Flavor):
        return name
    found = _BY_NAME.get(str(name).strip().lower())
    if found is None:
        close = difflib.get_close_matches(str(name).strip().lower(), list(_BY_NAME), n=3, cutoff=0.5)
        hint = f"; did you mean {', '.join(dict.fromkeys(_BY_NAME[c].name for c in close))}?" if close else ""
        raise UserError(f"{what} must be one of {', '.join(NAMES)}, got {name!r}{hint}")
    return found


def from_prusaslicer(gcode_flavor: str) -> Flavor | None:
    """The flavour of a PrusaSlicer `gcode_flavor` value, None for one we do not print for."""
    return _BY_PRUSASLICER.get(gcode_flavor.strip().lower())


def prusaslicer_names() -> tuple[str, ...]:
    """Every PrusaSlicer `gcode_flavor` value we read, sorted."""
    return tuple(sorted(_BY_PRUSASLICER))


def from_commands(text: str) -> Flavor | None:
    """The flavour whose signature commands `text` (G-code) uses at the start of a line, if any."""
    for f in FLAVORS:
        if f.signature_commands and re.search(rf"^\s*({'|'.join(f.signature_commands)})\b", text, re.MULTILINE | re.IGNORECASE):
            return f
    return None


def from_cura(cura_flavor: str) -> Flavor | None:
    """The flavour of a Cura `machine_gcode_flavor` setting or ``;FLAVOR:`` value, None if unknown."""
    return _BY_CURA.get(cura_flavor.strip().lower())
