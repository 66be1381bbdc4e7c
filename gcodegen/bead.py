"""The bead: the one cross-section model of an extruded line, used by the writer (E per mm), the
digital twin (the printed solid, the width of a move from its E) and anything else that turns widths
into volumes.

Two shapes, as PrusaSlicer's `Flow` (src/libslic3r/Flow.cpp, `Flow::mm3_per_mm`):

* ``"stadium"`` (every line on a layer): a rectangle (w − h)·h with half-discs of diameter h at its
  sides — area (w − h)·h + π(h/2)² = h·(w − h·(1 − π/4)). w is the bead's full width (at mid-height),
  h the layer height. Neighbouring lines are laid at the spacing s = w − h·(1 − π/4)
  (`Flow::rounded_rectangle_extrusion_spacing`), so they overlap by h·(1 − π/4) at mid-height and the
  layer is solid by volume.
* ``"round"`` (a bridge bead, drawn in free air): a disc of diameter w, area π·w²/4; its height is w.

What the shape means for a free wall (a hole's wall): at height ζ from the layer's mid-height the
stadium reaches (w − h)/2 + √((h/2)² − ζ²) from the path, so a vertical wall is scalloped. Over the
layer the mean recess from the bulge at w/2 is `mean_recess(h)` = (h/2)·(1 − π/4): a vertical hole
printed at h loses that much wall on average — its error grows with the layer height, which the
staircase model of the paper (zero error on vertical walls) does not see.
"""

from __future__ import annotations

import math

import numpy as np

SHAPES = ("stadium", "round")

#: 1 − π/4: the part of the h × h square the stadium's two half-discs leave empty
ROUNDING = 1.0 - math.pi / 4.0


def _check_shape(shape: str) -> None:
    if shape not in SHAPES:
        raise ValueError(f"bead shape {shape!r}: choose one of {', '.join(SHAPES)}")


def cross_section_area(width, height, shape: str = "stadium"):
    """Cross-section of a bead, mm² (float or array like `width`): see the module docstring."""
    _check_shape(shape)
    if shape == "round":
        return math.pi / 4.0 * np.square(width) if isinstance(width, np.ndarray) else math.pi / 4.0 * width * width
    return (width - height) * height + math.pi * (height / 2.0) ** 2  # the writer's bytes depend on this exact form


def stadium_area(width: float, height: float) -> float:
    """Cross-section of a stadium bead of `width` on a layer of `height`, mm² (w − h)·h + π(h/2)²."""
    return cross_section_area(width, height, "stadium")


def width_from_area(area, height, shape: str = "stadium"):
    """The bead width (mm) whose cross-section is `area` (mm²) at `height` (mm); arrays broadcast."""
    _check_shape(shape)
    if shape == "round":
        return np.sqrt(np.asarray(area) * 4.0 / math.pi)
    return np.asarray(area) / height + np.asarray(height) * ROUNDING


def spacing(width, height):
    """Distance between the paths of neighbouring stadium beads that fill a layer, mm (Flow's spacing)."""
    return width - height * ROUNDING


def mean_recess(height):
    """Mean distance (over the layer's height) of a free stadium wall behind the bead's bulge, mm: (h/2)(1 − π/4)."""
    return np.asarray(height) / 2.0 * ROUNDING if isinstance(height, np.ndarray) else height / 2.0 * ROUNDING


def stadium_slices(count: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """The stadium's free side cut into `count` horizontal slices, for solids that stack layers as prisms.

    Returns (edges (count + 1,), recess (count,)): slice k spans the fraction [edges[k], edges[k+1]] of the
    layer's height from its bottom; in it the side lies on average recess[k]·h behind the bulge at w/2
    (the slice holds exactly the stadium's volume). With ζ = (h/2)·sin φ the slices are equal steps in
    φ ∈ (−π/2, π/2) — the steep ends of the round side get thin slices — and the recess δ = (h/2)(1 − cos φ)
    integrates to ∫δ dζ = (h²/4)·[sin φ − φ/2 − sin(2φ)/4]. Σ thickness × recess = `mean_recess(h)` / h.
    """
    phi = np.linspace(-math.pi / 2.0, math.pi / 2.0, count + 1)
    antiderivative = np.sin(phi) - phi / 2.0 - np.sin(2.0 * phi) / 4.0
    return (1.0 + np.sin(phi)) / 2.0, np.diff(antiderivative) / (2.0 * np.diff(np.sin(phi)))


def filament_cross_section(diameter: float) -> float:
    """Area of the filament, mm²."""
    return math.pi * diameter * diameter / 4.0


def filament_area(profile) -> float:
    """Area of the profile's filament (printer.filament_diameter), mm²."""
    return filament_cross_section(float(profile.printer.filament_diameter))


def e_per_mm(width, height: float, profile, shape: str = "stadium"):
    """Filament length per mm of path for a bead of `width` (mm, or an (n,) array of widths: variable-width
    gap fill and thin walls) on a layer of `height` (× the profile's extrusion multiplier)."""
    return e_per_mm_of(width, height, float(profile.print.extrusion_multiplier), filament_area(profile), shape)


def e_per_mm_of(width, height: float, multiplier: float, filament_mm2: float, shape: str = "stadium"):
    """`e_per_mm` from the extrusion multiplier and the filament's cross-section (mm²) themselves (the
    writer looks them up once per print, not once per path)."""
    area = cross_section_area(width, height, shape)
    if isinstance(width, np.ndarray):  # one reduction each
        bad = width.size == 0 or width.min() <= 0 or area.min() <= 0
    else:
        bad = width <= 0 or area <= 0
    if bad or height <= 0:
        raise ValueError(f"extrusion width {np.min(width)}..{np.max(width)} and layer height {height} give no cross-section")
    return area * multiplier / filament_mm2
