"""Printer kinematic limits: `MachineLimits` (defaults: the profile schema's ``[limits]``), the one
way from a profile to limits (`limits_from_profile`), and the flat row form the reader and planner
keep one of per M201/M203/M204/M205 state.

Units: mm/s, mm/s², mm, °C/s.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field, fields, replace
from typing import Mapping, Sequence

from gcodegen.gcode.flavors import flavor as _flavor
from gcodegen.profile import SCHEMA
from holeopt.errors import UserError

__all__ = ["EstimateError", "MachineLimits", "limits_from_profile"]


class EstimateError(UserError, ValueError):
    """A bad limits table, flavour or planner name, or an unreadable G-code file."""


_SCHEMA = SCHEMA["limits"]


def _default(key: str):
    """The profile schema's default of limits.`key` (the one place defaults live)."""
    return field(default=_SCHEMA[key][1])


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
    """Printer kinematic limits (the profile's ``[limits]`` table); defaults are the schema's
    (PrusaSlicer's MK3S).

    Vectors are ``(X, Y, Z, E)``. A 0 in ``max_feedrate`` / ``max_acceleration`` means "no limit".
    ``junction_deviation > 0`` selects Marlin 2 junction deviation instead of classic jerk; the
    ``klipper`` flavour always uses ``square_corner_velocity`` (and reads ``max_feedrate[0]`` as
    Klipper's ``max_velocity``). ``minimum_cruise_ratio`` is Klipper's (0.5 by default) and is not a
    key of the profile table.
    """

    max_feedrate: tuple[float, float, float, float] = _default("max_feedrate")
    max_acceleration: tuple[float, float, float, float] = _default("max_acceleration")
    print_acceleration: float = _default("print_acceleration")
    retract_acceleration: float = _default("retract_acceleration")
    travel_acceleration: float = _default("travel_acceleration")
    jerk: tuple[float, float, float, float] = _default("jerk")
    junction_deviation: float = _default("junction_deviation")
    square_corner_velocity: float = _default("square_corner_velocity")
    minimum_feedrate: float = _default("minimum_feedrate")
    minimum_travel_feedrate: float = _default("minimum_travel_feedrate")
    heatup_rate_hotend: float = _default("heatup_rate_hotend")
    heatup_rate_bed: float = _default("heatup_rate_bed")
    minimum_cruise_ratio: float = 0.5  # Klipper's default; not a profile key

    _VECTORS = ("max_feedrate", "max_acceleration", "jerk")

    @classmethod
    def from_mapping(cls, limits: Mapping) -> "MachineLimits":
        """Build from a profile's ``[limits]`` table (or a whole profile holding one).

        Missing keys keep the schema defaults; keys for the G-code writer only (``emit_limits``)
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


def limits_from_profile(profile) -> tuple[MachineLimits, str]:
    """(limits, flavour name) of a printer profile.

    `profile`: a gcodegen.profile.Profile, a printer profile name or .toml path (as
    gcodegen.profile.load_profile takes), or a mapping with "limits" (and "printer") tables. The
    flavour is our name (aliases resolved); a Profile's keys the limits do not know (writer-only
    ones) are left out, a plain mapping's are errors.
    """
    from gcodegen.profile import Profile, list_profiles, load_profile

    if isinstance(profile, (str, os.PathLike)):
        materials = list_profiles()["materials"]
        if not materials:
            raise EstimateError("no material profile found to load the printer profile with; check profiles/materials")
        material = "pla" if "pla" in materials else materials[0]  # materials do not touch the limits
        profile = load_profile(profile, material)
    try:
        limits_table = dict(profile["limits"])
    except (KeyError, TypeError):
        raise EstimateError("the profile has no [limits] table; add one (see profiles/README.md)") from None
    try:
        name = profile["printer"]["flavor"]
    except (KeyError, TypeError):
        name = SCHEMA["printer"]["flavor"][1]
    if isinstance(profile, Profile):
        known = {f.name for f in fields(MachineLimits)}
        limits_table = {k: v for k, v in limits_table.items() if k in known}
    try:
        flav = _flavor(name)
    except UserError as exc:
        raise EstimateError(str(exc)) from None
    return MachineLimits.from_mapping(limits_table), flav.name


# --------------------------------------------------------------------------------------------
# one limit set as a flat float vector (one row per M201/M203/M204/M205 state)

L_FEED = slice(0, 4)
L_ACC = slice(4, 8)
L_PRINT, L_RETRACT, L_TRAVEL = 8, 9, 10
L_JERK = slice(11, 15)
L_JD, L_SCV, L_MINF, L_MINT, L_MCR = 15, 16, 17, 18, 19
L_SIZE = 20


def limits_row(lim: MachineLimits) -> list[float]:
    """`lim` as a (L_SIZE,) row (columns L_*)."""
    row = [0.0] * L_SIZE
    row[L_FEED] = lim.max_feedrate
    row[L_ACC] = lim.max_acceleration
    row[L_PRINT] = lim.print_acceleration
    row[L_RETRACT] = lim.retract_acceleration
    row[L_TRAVEL] = lim.travel_acceleration
    row[L_JERK] = lim.jerk
    row[L_JD] = lim.junction_deviation
    row[L_SCV] = lim.square_corner_velocity
    row[L_MINF] = lim.minimum_feedrate
    row[L_MINT] = lim.minimum_travel_feedrate
    row[L_MCR] = lim.minimum_cruise_ratio
    return row


def row_limits(row: Sequence[float], base: MachineLimits) -> MachineLimits:
    """The MachineLimits of a row (heat-up rates from `base`, which rows do not hold)."""
    return replace(
        base,
        max_feedrate=tuple(row[L_FEED]),
        max_acceleration=tuple(row[L_ACC]),
        print_acceleration=row[L_PRINT],
        retract_acceleration=row[L_RETRACT],
        travel_acceleration=row[L_TRAVEL],
        jerk=tuple(row[L_JERK]),
        junction_deviation=row[L_JD],
        square_corner_velocity=row[L_SCV],
        minimum_feedrate=row[L_MINF],
        minimum_travel_feedrate=row[L_MINT],
        minimum_cruise_ratio=row[L_MCR],
    )
