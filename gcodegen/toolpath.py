"""Toolpath data passed from the region planner (gcodegen.regions) to the G-code writer (gcodegen.writer)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

#: feature kinds, in the order a layer prints them by default; the writer maps each to its
#: PrusaSlicer (`;TYPE:External perimeter`) and Cura (`;TYPE:WALL-OUTER`) comment
KINDS = (
    "skirt",
    "brim",
    "support",
    "support_interface",
    "perimeter",
    "external_perimeter",
    "overhang_perimeter",
    "thin_wall",
    "gap_fill",
    "internal_infill",
    "solid_infill",
    "internal_bridge_infill",
    "top_solid_infill",
    "bridge_infill",
)
#: kinds printed as a round bead over air (diameter = `width`), not a flattened stadium
ROUND_KINDS = ("bridge_infill", "internal_bridge_infill")


@dataclass(frozen=True, eq=False)
class Path:
    """One extrusion path.

    Attributes:
        kind: one of KINDS.
        points: (N, 2) float64 XY in mm, in the oriented part frame (the writer adds the bed offset).
        closed: True for loops (the writer returns to points[0]); points are not repeated at the end.
        width: extrusion width, mm (round kinds: the bead diameter).
        widths: None (every segment is `width` wide), or (N,) width at each point, mm: segment j
            is (widths[j] + widths[j + 1]) / 2 wide (gap fill and thin walls); `width` is then their mean.
        overhang: for "overhang_perimeter", the fraction (0.5–1) of the bead that hangs over air;
            the writer slows it down by that degree.
        height: None (the bead is the layer's height), or the bead's own height, mm, from the layer's top
            down: a path printed once for k fine layers (gcodegen.combine) is k layers tall; the writer
            extrudes for it and writes it as ``;HEIGHT:``.
    """

    kind: str
    points: np.ndarray
    closed: bool
    width: float
    widths: np.ndarray | None = None
    overhang: float = 0.0
    height: float | None = None


@dataclass(frozen=True, eq=False)
class LayerPaths:
    """All extrusion paths of one layer, in print order.

    Attributes:
        index: 0-based layer number.
        z_top: top of the layer, mm (the nozzle height while printing it).
        height: layer height, mm (z_top minus the previous layer's z_top).
        paths: the paths, in the order they are to be printed.
        boundaries: the layer's islands (its slice, oriented part frame, mm) as a shapely
            (Multi)Polygon or a list of (N, 2) rings (outer counter-clockwise, holes clockwise);
            the writer keeps travels inside them (gcodegen.travel). None: unknown, every travel is
            taken as leaving the part.
    """

    index: int
    z_top: float
    height: float
    paths: list[Path] = field(default_factory=list)
    boundaries: Any = None
