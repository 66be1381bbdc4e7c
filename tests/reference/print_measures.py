"""Independent measures of how a part sits on the bed, for judging orientations (tests, benchmarks).

Reads nothing from holeopt: corners come from numpy-stl, and the measures are this module's own.
For a part turned by a rotation R (v ↦ R·v) and resting on its lowest point:

- height: its extent along Z, mm;
- bed contact: the area of the facets facing down within 2° whose corners all lie within 0.05 mm of
  the lowest point, mm²;
- overhang: the area, seen from above, of the other facets facing down more steeply than 45° from
  vertical (what a slicer supports at its default 45° threshold), mm².
"""

from __future__ import annotations

import numpy as np


def read_corners(path) -> np.ndarray:
    """(F, 3, 3) float64 facet corners of an STL file, read with numpy-stl."""
    from stl import mesh as npstl

    return np.asarray(npstl.Mesh.from_file(str(path)).vectors, dtype=np.float64)


def print_measures(corners: np.ndarray, rotation=np.eye(3)) -> tuple[float, float, float]:
    """(height mm, bed contact mm², overhang mm²) of the part (F, 3, 3) turned by `rotation` (3, 3)."""
    t = corners @ np.asarray(rotation, dtype=np.float64).T
    cross = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    nz = np.divide(cross[:, 2], 2 * area, out=np.zeros_like(area), where=area > 0)
    z = t[..., 2]
    low = z.min()
    on_bed = (nz < -np.cos(np.radians(2.0))) & (z.max(axis=1) <= low + 0.05)
    hanging = (nz < -np.sin(np.radians(45.0))) & ~on_bed & (z.min(axis=1) > low + 0.05)
    return float(z.max() - low), float(area[on_bed].sum()), float((area[hanging] * -nz[hanging]).sum())


def acceptable(corners: np.ndarray, rotation, height_ratio=1.3, contact_ratio=0.5, overhang_ratio=1.2,
               overhang_slack=20.0) -> tuple[bool, str]:
    """Would a user accept `rotation` against the part's as-shipped (designer's) orientation? (issue
    11: the same orientation, or one at most 1.3× as tall, with at least half the bed contact and at
    most 1.2× + 20 mm² of overhang), and a one-line description of the comparison."""
    rotation = np.asarray(rotation, dtype=np.float64)
    h0, c0, o0 = print_measures(corners)
    if np.allclose(rotation, np.eye(3), atol=1e-9):
        return True, f"as shipped: {h0:.1f} mm tall, {c0:.0f} mm² on the bed, {o0:.0f} mm² of overhang"
    h, c, o = print_measures(corners, rotation)
    ok = h <= height_ratio * h0 + 1e-6 and c >= contact_ratio * c0 and o <= overhang_ratio * o0 + overhang_slack
    return ok, (f"turned: {h:.1f} mm tall (as shipped {h0:.1f}), {c:.0f} ({c0:.0f}) mm² on the bed, "
                f"{o:.0f} ({o0:.0f}) mm² of overhang")
