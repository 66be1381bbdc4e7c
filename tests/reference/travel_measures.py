"""Travel quality of any G-code, measured against the part's true slices: an independent yardstick.

Imports nothing from holeopt, gcodegen or twin. It reads the G-code with its own small reader and the
STL with numpy-stl, slices the mesh with shapely at each printed layer's mid height and counts, for a
G-code printed in the STL's own orientation (only translated on the bed, as PrusaSlicer, CuraEngine
and ``stl2gcode --orient keep`` print it):

* retractions: runs of E decrease (a wipe that retracts over several moves and the pure retract after
  it are one retraction), and G10 firmware retractions;
* travels: maximal runs of non-extruding XY moves between two extrusions (Z-only moves do not break
  one; moves that retract while moving, i.e. wipes, are not travel);
* wall crossings: travels whose polyline meets the boundary of the layer's true slice (an outer
  wall, or a hole's wall), the slice taken at the layer's mid height;
* open-air travel: the travel length outside the layer's slice, mm.

The G-code's XY frame is matched to the STL's by one translation: the centre of the XY bounds of the
part's extrusions (every ;TYPE: but skirt, brim and custom G-code) onto the centre of the mesh's XY
bounds. A travel belongs to the layer of the extrusion that follows it.

    python -m tests.reference.travel_measures PART.stl PRINT.gcode
"""

from __future__ import annotations

import re
import sys
from dataclasses import dataclass
from functools import reduce

import numpy as np
import shapely
from shapely.geometry import LineString, MultiLineString, Polygon
from stl import mesh as stl_mesh

#: ;TYPE: names that are not the part (PrusaSlicer, Cura, stl2gcode)
NOT_PART_TYPES = {"skirt/brim", "skirt", "custom", "brim", "prime_tower"}
_WORD = re.compile(r"([XYZEF])\s*(-?\d*\.?\d+(?:[eE][-+]?\d+)?)")


@dataclass(frozen=True)
class Moves:
    """Every G0/G1 move of a G-code, in order.

    Attributes:
        start, end: (M, 3) XYZ before and after each move, machine mm.
        de: (M,) E change of each move, mm (absolute or relative E resolved).
        part: (M,) True for moves under a ;TYPE: of the part.
        retractions: number of retractions (runs of E decrease, plus G10).
    """

    start: np.ndarray
    end: np.ndarray
    de: np.ndarray
    part: np.ndarray
    retractions: int


def read_moves(path) -> Moves:
    """Parse a G-code file: G0/G1 (X Y Z E), G92 E, M82/M83, G90/G91, G10 (counted as a retraction)."""
    pos = np.zeros(3)
    e = 0.0
    rel_e = False
    rel_xyz = False
    part = False
    retracting = False
    retractions = 0
    starts, ends, des, parts = [], [], [], []
    with open(path, encoding="utf-8", errors="replace") as handle:
        for raw in handle:
            if raw.startswith(";TYPE:"):
                part = raw[6:].strip().lower() not in NOT_PART_TYPES
                continue
            line = raw.split(";", 1)[0].strip().upper()
            if not line:
                continue
            cmd = line.split(None, 1)[0]
            if cmd in ("G0", "G1"):
                words = dict(_WORD.findall(line))
                new = pos.copy()
                for k, axis in enumerate("XYZ"):
                    if axis in words:
                        new[k] = (pos[k] if rel_xyz else 0.0) + float(words[axis])
                de = 0.0
                if "E" in words:
                    value = float(words["E"])
                    de = value if rel_e else value - e
                    e = e + value if rel_e else value
                if de < -1e-9 and not retracting:
                    retractions += 1
                if abs(de) > 1e-9:
                    retracting = de < 0
                starts.append(pos)
                ends.append(new)
                des.append(de)
                parts.append(part)
                pos = new
            elif cmd == "G92":
                words = dict(_WORD.findall(line))
                if "E" in words:
                    e = float(words["E"])
            elif cmd == "M82":
                rel_e = False
            elif cmd == "M83":
                rel_e = True
            elif cmd == "G90":
                rel_xyz = False
            elif cmd == "G91":
                rel_xyz = True
            elif cmd == "G10" and "S" not in line and "P" not in line:
                if not retracting:
                    retractions += 1
                retracting = True
            elif cmd == "G11":
                retracting = False
    empty = np.zeros((0, 3))
    return Moves(np.array(starts) if starts else empty, np.array(ends) if ends else empty,
                 np.array(des), np.array(parts, dtype=bool), retractions)


def load_triangles(stl_path) -> np.ndarray:
    """(F, 3, 3) float64 triangle corners of an STL."""
    return np.asarray(stl_mesh.Mesh.from_file(str(stl_path)).vectors, dtype=np.float64)


def section(triangles: np.ndarray, z: float):
    """The mesh's cross-section at height z: a shapely (Multi)Polygon, even-odd filled.

    A corner exactly at z counts as below, and each crossing point is computed from its edge's two
    corners in one canonical order, so neighbouring facets give the same point and the segments join.
    """
    above = triangles[:, :, 2] > z
    count = above.sum(axis=1)
    cut = triangles[(count == 1) | (count == 2)]
    if len(cut) == 0:
        return Polygon()
    ab = cut[:, :, 2] > z
    points = []
    for i, j in ((0, 1), (1, 2), (2, 0)):
        p, q = cut[:, i], cut[:, j]
        first_is_p = (p[:, 0] < q[:, 0]) | ((p[:, 0] == q[:, 0]) & ((p[:, 1] < q[:, 1]) | ((p[:, 1] == q[:, 1]) & (p[:, 2] <= q[:, 2]))))
        a = np.where(first_is_p[:, None], p, q)
        b = np.where(first_is_p[:, None], q, p)
        t = (z - a[:, 2]) / np.where(b[:, 2] != a[:, 2], b[:, 2] - a[:, 2], 1.0)
        points.append((ab[:, i] != ab[:, j], a[:, :2] + t[:, None] * (b[:, :2] - a[:, :2])))
    crossing = np.stack([m for m, _ in points], axis=1)  # (n, 3): which edges cross, exactly two per facet
    xy = np.stack([pt for _, pt in points], axis=1)  # (n, 3, 2)
    order = np.argsort(~crossing, axis=1, kind="stable")[:, :2]
    seg = np.take_along_axis(xy, order[:, :, None], axis=1)  # (n, 2, 2)
    seg = seg[np.any(seg[:, 0] != seg[:, 1], axis=1)]
    merged = shapely.line_merge(MultiLineString(list(seg)))
    lines = list(merged.geoms) if hasattr(merged, "geoms") else [merged]
    rings = []
    for line in lines:
        coords = np.asarray(line.coords)
        if len(coords) >= 4 and np.hypot(*(coords[0] - coords[-1])) < 1e-3:
            ring = Polygon(coords)
            if not ring.is_valid:
                ring = ring.buffer(0)
            if ring.area > 1e-6:
                rings.append(ring)
    if not rings:
        return Polygon()
    return reduce(lambda acc, g: acc.symmetric_difference(g), sorted(rings, key=lambda g: -g.area))


@dataclass(frozen=True)
class TravelMeasures:
    """Travel quality of one G-code against its part.

    Attributes:
        retractions: retractions in the whole file.
        travels: travels that lead to a part extrusion.
        wall_crossings: of those, the ones meeting the boundary of their layer's slice.
        open_air_mm: their total length outside the layer's slice, mm.
        travel_mm: their total length, mm.
        layers: layers measured.
        aligned: fraction of the part's extrusion end points within 0.5 mm of their layer's slice
            (near 1 when the G-code's frame was matched to the STL's; a check of the measure itself).
    """

    retractions: int
    travels: int
    wall_crossings: int
    open_air_mm: float
    travel_mm: float
    layers: int
    aligned: float


def _travel_polylines(moves: Moves):
    """[(points (k, 2), z of the extrusion that follows)] for every travel followed by a part extrusion."""
    xy_move = np.any(np.abs(moves.end[:, :2] - moves.start[:, :2]) > 1e-9, axis=1)
    extrude = xy_move & (moves.de > 1e-9)
    travel = xy_move & (np.abs(moves.de) <= 1e-9)
    out = []
    current: list[np.ndarray] = []
    for k in range(len(moves.de)):
        if travel[k]:
            if not current:
                current.append(moves.start[k, :2])
            current.append(moves.end[k, :2])
        elif extrude[k]:
            if current and moves.part[k]:
                out.append((np.array(current), float(moves.end[k, 2])))
            current = []
        elif xy_move[k]:  # a wipe ends the travel before it
            current = []
    return out


def measure(stl_path, gcode_path) -> TravelMeasures:
    """Retractions, travels, wall crossings and open-air travel of `gcode_path` printing `stl_path`."""
    moves = read_moves(gcode_path)
    triangles = load_triangles(stl_path)
    triangles = triangles - np.array([0.0, 0.0, triangles[:, :, 2].min()])
    xy_move = np.any(np.abs(moves.end[:, :2] - moves.start[:, :2]) > 1e-9, axis=1)
    printing = xy_move & (moves.de > 1e-9) & moves.part
    if not printing.any():
        raise ValueError(f"{gcode_path}: no extrusion of the part")
    ends = moves.end[printing]
    lo, hi = np.minimum(ends[:, :2].min(axis=0), moves.start[printing, :2].min(axis=0)), ends[:, :2].max(axis=0)
    mesh_lo, mesh_hi = triangles[:, :, :2].reshape(-1, 2).min(axis=0), triangles[:, :, :2].reshape(-1, 2).max(axis=0)
    shift = 0.5 * (mesh_lo + mesh_hi) - 0.5 * (lo + hi)
    layer_z = np.unique(np.round(ends[:, 2], 4))
    mid = layer_z - 0.5 * np.diff(np.r_[0.0, layer_z])
    travels = _travel_polylines(moves)
    by_layer: dict[int, list[np.ndarray]] = {}
    for pts, z in travels:
        k = int(np.clip(np.searchsorted(layer_z, round(z, 4)), 0, len(layer_z) - 1))
        by_layer.setdefault(k, []).append(pts + shift)
    end_layer = np.clip(np.searchsorted(layer_z, np.round(ends[:, 2], 4)), 0, len(layer_z) - 1)
    crossings = inside = 0
    air = 0.0
    length = 0.0
    for k in range(len(layer_z)):
        polylines = by_layer.get(k, [])
        lines = np.array([LineString(pts) for pts in polylines], dtype=object)
        slice_k = section(triangles, float(mid[k]))
        length += float(shapely.length(lines).sum())
        mine = ends[end_layer == k, :2] + shift
        if slice_k.is_empty:
            air += float(shapely.length(lines).sum())
            continue
        inside += int(shapely.contains_xy(slice_k.buffer(0.5, quad_segs=2), mine[:, 0], mine[:, 1]).sum())
        if not polylines:
            continue
        boundary = slice_k.boundary
        shapely.prepare(boundary)
        crossings += int(shapely.intersects(boundary, lines).sum())
        air += float(shapely.length(shapely.difference(lines, slice_k)).sum())
    return TravelMeasures(moves.retractions, len(travels), crossings, air, length, len(layer_z), inside / len(ends))


def main(argv=None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 2:
        print("usage: python -m tests.reference.travel_measures PART.stl PRINT.gcode", file=sys.stderr)
        return 2
    m = measure(args[0], args[1])
    print(f"retractions {m.retractions}  travels {m.travels}  wall crossings {m.wall_crossings}  "
          f"open-air travel {m.open_air_mm:.0f} mm of {m.travel_mm:.0f} mm  ({m.layers} layers, "
          f"{100 * m.aligned:.1f} % of extrusions on the slices)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
