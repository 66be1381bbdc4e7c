"""Recall and precision of holeopt's hole detector on the real parts, against the cross-section
reference of tests/reference/section_holes.py (independent of holeopt).

For every STL under --models (default /work/shared/models, its voron/ folder included): the reference
bores (`scan`, X/Y/Z and the extra directions it finds) and `holeopt.holes.detect_holes` on
`holeopt.mesh.load_stl`, paired by tests/reference/evaluate.py. Per part: reference bores at least
--min-depth deep, found, missed, false (detected on a cut direction, matching no reference bore),
unverified (detected off every cut direction). Depth here is the reference's `seen_depth`: how deep a
bore is seen whole or as a ≥ 270° arc. Totals: recall, precision, the worst diameter and axis
errors of matched pairs, then every miss (grouped by what sets it apart: see `miss_causes`), false
and unverified hole on one line.

    .venv/bin/python bench/hole_recall.py [--models DIR] [--json OUT.json] [--spacing 0.1] [--min-depth 1.2]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import markdown_table  # noqa: E402  (common also puts the repository on sys.path)

from holeopt.holes import detect_holes  # noqa: E402
from holeopt.mesh import load_stl  # noqa: E402
from tests.reference.evaluate import axis_name, describe_bore, describe_hole, errors, match  # noqa: E402
from tests.reference.section_holes import read_triangles, scan  # noqa: E402

#: the order in which a miss's first cause is chosen for the grouped list
CAUSES = ("tilted", "interrupted", "banded", "stepped", "crossed", "shallow", "other")


def part_files(models: Path) -> list[Path]:
    """STL files under `models` (any depth, .stl or .STL), sorted by their path."""
    return sorted(p for p in models.rglob("*") if p.is_file() and p.suffix.lower() == ".stl")


def measure(path: Path, spacing: float, min_depth: float) -> dict:
    """Reference scan, detection and their pairing for one part."""
    start, cpu = time.perf_counter(), time.process_time()
    reference = scan(path, spacing)
    reference_s, reference_cpu_s = time.perf_counter() - start, time.process_time() - cpu
    start = time.perf_counter()
    detected = detect_holes(load_stl(path))
    detect_s = time.perf_counter() - start
    result = match(detected, reference, part=path.stem, min_depth=min_depth)
    diameter_errors, axis_errors = errors(result)
    triangles = read_triangles(path)
    return {
        "part": path.stem,
        "reference_bores": len(reference.bores),
        "directions": len(reference.directions),
        "counted": len(result.counted),
        "found": len(result.found),
        "missed": [describe_bore(b, path.stem) for b in result.missed],
        "missed_causes": [miss_causes(triangles, b, spacing) for b in result.missed],
        "detected": len(detected),
        "true": len(result.true),
        "false": [describe_hole(h, path.stem) for h in result.false],
        "unverified": [describe_hole(h, path.stem) for h in result.unverified],
        "worst_diameter_error": _worst(diameter_errors),
        "worst_axis_error_deg": _worst(axis_errors),
        "reference_s": reference_s,
        "reference_cpu_s": reference_cpu_s,
        "detect_s": detect_s,
    }


def miss_causes(triangles, bore, spacing: float) -> list[str]:
    """What sets a missed reference bore apart, from the mesh alone: "tilted" (axis not X, Y or Z),
    "interrupted" (coverage < 359°: slotted, teardrop, D), "banded N%" (N ≥ 25 % of its principal
    wall's facets have no edge along the axis: rings turned by half a segment), "stepped" (more
    than one step), "crossed" (partly absent along its depth), "shallow" (seen < 2 mm deep);
    "other" if none."""
    causes = []
    if len(axis_name(bore.axis)) > 2:
        causes.append("tilted")
    if bore.coverage_deg < 359.0:
        causes.append("interrupted")
    unruled = _unruled_share(triangles, bore.principal, spacing)
    if unruled >= 0.25:
        causes.append(f"banded {unruled:.0%}")
    if len(bore.steps) > 1:
        causes.append("stepped")
    if bore.principal.partial_depth > 0.0:
        causes.append("crossed")
    if bore.seen_depth < 2.0:
        causes.append("shallow")
    return causes or ["other"]


def _unruled_share(triangles, step, spacing: float) -> float:
    """Share of the facets on the step's cylinder with no edge parallel to its axis (within 0.5°):
    0 for a wall of long quads split in two, 1 for one tessellated in bands throughout."""
    axis, radius = step.axis, step.radius
    rel = triangles - step.center
    along = rel @ axis
    rho = np.linalg.norm(rel - along[..., None] * axis, axis=2)
    on_wall = (np.abs(rho - radius) <= 0.01 * radius + 0.01) & (np.abs(along) <= step.depth / 2 + spacing)
    facets = triangles[on_wall.all(axis=1)]
    if len(facets) == 0:
        return 1.0
    edges = np.roll(facets, -1, axis=1) - facets
    length = np.linalg.norm(edges, axis=2)
    ruled = (length > 1e-6) & (np.abs(edges @ axis) >= math.cos(math.radians(0.5)) * length)
    return float(1.0 - ruled.any(axis=1).mean())


def _worst(values) -> float | None:
    return float(max(values, key=abs)) if len(values) else None


def totals(rows: list[dict]) -> dict:
    counted = sum(r["counted"] for r in rows)
    found = sum(r["found"] for r in rows)
    true = sum(r["true"] for r in rows)
    false = sum(len(r["false"]) for r in rows)
    diameters = [r["worst_diameter_error"] for r in rows if r["worst_diameter_error"] is not None]
    axes = [r["worst_axis_error_deg"] for r in rows if r["worst_axis_error_deg"] is not None]
    return {
        "parts": len(rows),
        "counted": counted,
        "found": found,
        "recall": found / counted if counted else math.nan,
        "true": true,
        "false": false,
        "unverified": sum(len(r["unverified"]) for r in rows),
        "precision": true / (true + false) if true + false else math.nan,
        "worst_diameter_error": max(diameters, key=abs) if diameters else None,
        "worst_axis_error_deg": max(axes, key=abs) if axes else None,
        "reference_s": sum(r["reference_s"] for r in rows),
        "reference_cpu_s": sum(r["reference_cpu_s"] for r in rows),
        "detect_s": sum(r["detect_s"] for r in rows),
    }


def _mm(value) -> str:
    return "–" if value is None else f"{value:+.3f}"


def tables(rows: list[dict], total: dict, min_depth: float) -> str:
    headers = ["part", f"ref bores ≥{min_depth:g} mm", "found", "missed", "false", "unverified",
               "worst Ø error mm", "worst axis error °"]
    body = [
        [r["part"], r["counted"], r["found"], len(r["missed"]), len(r["false"]), len(r["unverified"]),
         _mm(r["worst_diameter_error"]), "–" if r["worst_axis_error_deg"] is None else f"{r['worst_axis_error_deg']:.3f}"]
        for r in rows
    ]
    body.append([
        f"**all {total['parts']}**", total["counted"], total["found"], total["counted"] - total["found"],
        total["false"], total["unverified"], _mm(total["worst_diameter_error"]),
        "–" if total["worst_axis_error_deg"] is None else f"{total['worst_axis_error_deg']:.3f}",
    ])
    lines = [
        markdown_table(headers, body),
        "",
        f"recall {total['recall']:.3f} ({total['found']}/{total['counted']} reference bores ≥ {min_depth:g} mm deep), "
        f"precision {total['precision']:.3f} ({total['true']} true, {total['false']} false; "
        f"{total['unverified']} unverified), worst diameter error {_mm(total['worst_diameter_error'])} mm, "
        f"worst axis error {total['worst_axis_error_deg'] or 0:.3f}°",
        f"time: reference {total['reference_s']:.1f} s wall ({total['reference_cpu_s']:.1f} s CPU), "
        f"detector {total['detect_s']:.1f} s wall",
    ]
    misses = [(line, causes) for r in rows for line, causes in zip(r["missed"], r["missed_causes"])]
    lines += ["", f"missed ({len(misses)}), by first cause ({', '.join(CAUSES)}):"]
    for cause in CAUSES:
        group = [(line, causes) for line, causes in misses if causes[0].split()[0] == cause]
        if group:
            lines += ["", f"{cause} ({len(group)}):"] + [f"- {line} [{', '.join(causes)}]" for line, causes in group]
    for title, key in (("false", "false"), ("unverified", "unverified")):
        items = [line for r in rows for line in r[key]]
        lines += ["", f"{title} ({len(items)}):"] + [f"- {line}" for line in items]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--models", default="/work/shared/models", help="folder of STL files (searched recursively)")
    ap.add_argument("--json", help="write the per-part results and totals here")
    ap.add_argument("--spacing", type=float, default=0.1, help="reference plane spacing, mm")
    ap.add_argument("--min-depth", type=float, default=1.2, help="reference bores counted in recall, mm")
    args = ap.parse_args(argv)
    paths = part_files(Path(args.models))
    if not paths:
        print(f"no STL files under {args.models}", file=sys.stderr)
        return 2
    rows = []
    for path in paths:
        rows.append(measure(path, args.spacing, args.min_depth))
        print(f"{path.stem}: {rows[-1]['found']}/{rows[-1]['counted']} found", file=sys.stderr)
    total = totals(rows)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as handle:
            json.dump({"parts": rows, "totals": total, "spacing": args.spacing, "min_depth": args.min_depth},
                      handle, indent=1)
    print(tables(rows, total, args.min_depth))
    return 0


if __name__ == "__main__":
    sys.exit(main())
