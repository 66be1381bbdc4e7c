"""Hole fidelity of stl2gcode's default run against PrusaSlicer 2.5 at 0.2 mm and at 0.1 mm, measured
hole by hole on the digital twin of each G-code (and on the CSG parts also by the independent
reference tests/reference/hole_voxels.py).

Runs per part:

* ours — `stl2gcode PART.stl -o OUT.gcode` as shipped (prusa_mk3s + pla, --orient auto, hole-adaptive
  layers), through plugin.slice_cli.slice_file in this process; with --variants also the same run with
  `vertical_holes="cusp"` (the paper's layer rule alone, the behaviour before the fine-layer rule);
* ps0.2 / ps0.1 — `prusa-slicer --export-gcode --layer-height H --first-layer-height H --center 100,100
  -o OUT.gcode PART.stl` with PrusaSlicer's own defaults otherwise (the STL's orientation; perimeters,
  infill and the Arachne perimeter generator as PrusaSlicer 2.5 ships them).

Holes (the truth): for the CSG parts of tests/fixtures/parts.py the exact cylinders they were built
with; for the real parts (/work/shared/models) the holes holeopt.holes finds. They are moved into each
G-code's machine frame (ours: the summary's rotation and bed offset; PrusaSlicer: its bounding-box
centre at --center, resting on z = 0) and measured with twin.measure_holes (dense cuts; error = material
inside the hole + wall void open to it, mm³; pin = the largest pin that passes, mm). floor = the same
error of the STL's own faceted wall (twin.faceting_floor, cuts FLOOR_DZ apart). --reference: the CSG parts' holes in our run
also by tests/reference/hole_voxels.py (scan lines REFERENCE_DV apart). Print times: gcodegen.estimate with the
MK3S limits on all three files; layers: the layer changes in the file.

Goal (issue 15): on every part total hole error ≤ 0.5 × ps0.2 and ≤ ps0.1, in ≤ 0.6 × ps0.1's print time.

    PYTHONPATH=. python bench/hole_fidelity.py [--parts a,b] [--no-models] [--reference] [--variants]
        [--keep DIR] [--json OUT.json] [--markdown OUT.md]
    PYTHONPATH=. python bench/hole_fidelity.py --tables-from A.json B.json [--markdown OUT.md]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import MODELS, fmt, load_note, machine_info, markdown_table  # noqa: E402

#: the CSG look-alikes with holes that are not all vertical (tests/fixtures/parts.py)
CSG_PARTS = ("trestle", "gearbox", "bracket", "cross_bores", "tube_radial_hole")
PS_CENTER = (100.0, 100.0)
ANNULUS = 0.5
#: spacing of the faceting floor's cuts along each hole, mm (the library's 5 cuts miss how much of a hole
#: that crosses a slot or pocket is open: y-belt-idler's CH4, open over 9.5 of its 14 mm: 48.9 mm³ at 5 cuts, 55.3 at 0.1 mm, the prints 55.8–56.9)
FLOOR_DZ = 0.1
#: scan-line spacing of the reference, mm (its default 0.0025 is four times slower)
REFERENCE_DV = 0.005


def truth_holes(name: str):
    """(mesh triangles (F, 3, 3), [dict(name, center, axis, diameter, depth)]) of a CSG part, STL frame."""
    from tests.fixtures.parts import all_parts

    part = all_parts()[name]()
    return part.triangles, [{"name": h.name, "center": h.center.tolist(), "axis": h.axis.tolist(), "diameter": h.diameter,
                             "depth": h.depth} for h in part.holes]


def detected_holes(stl: str):
    """(triangles, holes) of a real part: the holes holeopt finds, STL frame."""
    from holeopt.holes import find_holes
    from holeopt.mesh import load_stl

    mesh = load_stl(stl)
    found = find_holes(mesh)
    holes = found.holes if hasattr(found, "holes") else found
    return mesh.vertices[mesh.faces], [{"name": h.name or f"CH{h.id}", "center": list(map(float, h.center)),
                                        "axis": list(map(float, h.axis)), "diameter": float(h.diameter), "depth": float(h.depth)}
                                       for h in holes]


def run_ours(stl: str, out: str, variant: str | None = None) -> dict:
    """The default `stl2gcode PART.stl -o OUT` run in this process; its --summary document."""
    from gcodegen.profile import load_profile
    from plugin.options import analysis_options_for
    from plugin.slice_cli import build_slice_parser, slice_file

    args = build_slice_parser().parse_args([stl, "-o", out])
    profile = load_profile(args.profile, args.material, args.overrides, args.prusaslicer_config)
    options = analysis_options_for(args, profile)
    if variant:
        options = dataclasses.replace(options, vertical_holes=variant)
    return slice_file(stl, out, profile, options, args.layers, args.layer_height, args.comments, progress=False)


def run_prusaslicer(stl: str, out: str, height: float) -> None:
    cmd = ["prusa-slicer", "--export-gcode", "--layer-height", f"{height:g}", "--first-layer-height", f"{height:g}",
           "--center", f"{PS_CENTER[0]:g},{PS_CENTER[1]:g}", "-o", out, stl]
    with tempfile.TemporaryDirectory() as datadir:
        run = subprocess.run(cmd + ["--datadir", datadir], capture_output=True, text=True, timeout=3600)
    if run.returncode != 0 or not os.path.exists(out):
        raise RuntimeError(f"prusa-slicer failed: {(run.stderr or run.stdout)[-400:]}")


def machine_frame(holes: list, vertices: np.ndarray, rotation=np.eye(3), offset=None) -> dict:
    """Hole arrays in a G-code's machine frame: R·p − (0, 0, z_min) + offset; offset None: PrusaSlicer's
    placement (the turned part's bounding-box centre at PS_CENTER)."""
    rot = np.asarray(rotation, dtype=np.float64)
    turned = vertices @ rot.T
    if offset is None:
        lo, hi = turned.min(axis=0), turned.max(axis=0)
        shift = np.array([PS_CENTER[0] - (lo[0] + hi[0]) / 2, PS_CENTER[1] - (lo[1] + hi[1]) / 2, -lo[2]])
    else:
        shift = np.asarray(offset, dtype=np.float64) - np.array([0.0, 0.0, turned[:, 2].min()])
    centers = np.array([h["center"] for h in holes], dtype=np.float64).reshape(-1, 3) @ rot.T + shift
    axes = np.array([h["axis"] for h in holes], dtype=np.float64).reshape(-1, 3) @ rot.T
    return {"centers": centers, "axes": axes, "diameters": np.array([h["diameter"] for h in holes]),
            "depths": np.array([h["depth"] for h in holes]), "names": [h["name"] for h in holes]}


def measure(gcode: str, frame: dict, floors, reference: bool) -> dict:
    """Twin (and reference) measures of every hole of one G-code file."""
    from twin import measure_holes, read_gcode_file, reconstruct

    paths = read_gcode_file(gcode)
    r = frame["diameters"] / 2 + ANNULUS + 0.5
    half = np.abs(frame["axes"]) * frame["depths"][:, None] / 2 + r[:, None]
    windows = np.concatenate([frame["centers"] - half, frame["centers"] + half], axis=1)
    t0 = time.perf_counter()
    solid = reconstruct(paths, windows)
    res = measure_holes(solid, frame["centers"], frame["axes"], frame["diameters"], frame["depths"], frame["names"],
                        annulus=ANNULUS, floors=floors)
    twin_s = time.perf_counter() - t0
    text = open(gcode, encoding="utf-8", errors="replace").read()
    out = {"holes": [{k: v for k, v in f.as_dict().items() if k not in ("station_t", "error_area_per_station")} for f in res],
           "twin_s": round(twin_s, 2), "layers": text.count(";LAYER_CHANGE"), "time_s": estimate(gcode)}
    if reference:
        from tests.reference.hole_voxels import measure_hole, read_beads

        beads = read_beads(text)
        t0 = time.perf_counter()
        for h, c, a, d, L in zip(out["holes"], frame["centers"], frame["axes"], frame["diameters"], frame["depths"]):
            h["reference"] = measure_hole(beads, c, a, d, L, annulus=ANNULUS, dv=REFERENCE_DV)
        out["reference_s"] = round(time.perf_counter() - t0, 2)
    return out


def estimate(gcode: str) -> float:
    from gcodegen.estimate import estimate_file, limits_from_profile

    limits, flavor = limits_from_profile("prusa_mk3s")
    return round(float(estimate_file(gcode, limits, flavor).total_s), 1)


def part_holes(name: str, stl: str, kind: str):
    """(triangles (F, 3, 3), holes) of a part: the CSG truth or the holes holeopt finds."""
    return truth_holes(name) if kind == "csg" else detected_holes(stl)


def floors_of(triangles, holes) -> list:
    """Per hole the faceting floor (twin.faceting_floor), cuts FLOOR_DZ apart along the hole, mm³."""
    from twin import faceting_floor

    return [faceting_floor(triangles, h["center"], h["axis"], h["diameter"], h["depth"], ANNULUS,
                           cuts=max(5, int(np.ceil(h["depth"] / FLOOR_DZ)))) for h in holes]


def bench_part(name: str, stl: str, kind: str, work: str, reference: bool, variants: bool, log=print,
               prusaslicer: bool = True) -> dict:
    triangles, holes = part_holes(name, stl, kind)
    vertices = triangles.reshape(-1, 3)
    floors = floors_of(triangles, holes)
    row = {"name": name, "kind": kind, "holes": [dict(h, floor=round(f, 4)) for h, f in zip(holes, floors)], "runs": {}}
    if not holes:
        return row
    runs = [("ours", None)] + ([("ours_cusp", "cusp")] if variants else [])
    for key, variant in runs:
        out = os.path.join(work, f"{name}.{key}.gcode")
        t0 = time.perf_counter()
        doc = run_ours(stl, out, variant)
        log(f"  {name}: {key} sliced in {time.perf_counter() - t0:.1f} s")
        frame = machine_frame(holes, vertices, doc["orientation"]["rotation"], doc["gcode"]["offset"])
        row["runs"][key] = measure(out, frame, floors, reference and key == "ours")
        row["runs"][key]["rotation"] = doc["orientation"]["rotation"]
        row["runs"][key]["offset"] = doc["gcode"]["offset"]
        row["runs"][key]["hole_layers"] = hole_layer_heights(out, frame)
    for height in (0.2, 0.1) if prusaslicer else ():
        key = f"ps{height:g}"
        out = os.path.join(work, f"{name}.{key}.gcode")
        t0 = time.perf_counter()
        run_prusaslicer(stl, out, height)
        log(f"  {name}: {key} sliced in {time.perf_counter() - t0:.1f} s")
        row["runs"][key] = measure(out, machine_frame(holes, vertices), floors, False)
    return row


def hole_layer_heights(gcode: str, frame: dict) -> list:
    """Per hole (min, max) printed layer height over its z extent in the file."""
    from twin import read_gcode_file
    from twin.printed import layer_levels

    tops, heights, _ = layer_levels(read_gcode_file(gcode))
    out = []
    for c, a, d, L in zip(frame["centers"], frame["axes"], frame["diameters"], frame["depths"]):
        a = a / np.linalg.norm(a)
        half = abs(a[2]) * L / 2 + np.sqrt(max(1 - a[2] ** 2, 0.0)) * d / 2
        sel = (tops > c[2] - half + 1e-6) & (tops - heights < c[2] + half - 1e-6)
        out.append([round(float(heights[sel].min()), 4), round(float(heights[sel].max()), 4)] if sel.any() else None)
    return out


# ------------------------------------------------------------------------------------------------
# tables


def _sum(run, key="vol_error"):
    return float(sum(h[key] or 0.0 for h in run["holes"]))


def _above_floor(row, key: str) -> float:
    """Σ over the holes of (error − the STL's own error), mm³: what the print adds to the model's faceting
    and to design cylinders that cross open space (a slot the hole passes through counts in every print)."""
    return float(sum((h["vol_error"] or 0.0) - (t["floor"] or 0.0) for h, t in zip(row["runs"][key]["holes"], row["holes"])))


def goal(row) -> tuple[bool, str]:
    r = row["runs"]
    ours, p2, p1 = _sum(r["ours"]), _sum(r["ps0.2"]), _sum(r["ps0.1"])
    t = r["ours"]["time_s"] / r["ps0.1"]["time_s"]
    fails = []
    if ours > 0.5 * p2:
        fails.append(f"error {ours / p2:.2f}× ps0.2 (> 0.5)")
    if ours > p1:
        fails.append(f"error {ours / p1:.2f}× ps0.1 (> 1)")
    if t > 0.6:
        fails.append(f"time {t:.2f}× ps0.1 (> 0.6)")
    return not fails, "; ".join(fails) or "met"


def tables(result: dict) -> str:
    from twin import format_layer_range

    out = []
    rows = []
    for row in result["parts"]:
        if not row["runs"]:
            rows.append([row["name"], "0", "–", "–", "–", "–", "–", "–", "–", "–", "–", "no holes"])
            continue
        r = row["runs"]
        ours, p2, p1 = _sum(r["ours"]), _sum(r["ps0.2"]), _sum(r["ps0.1"])
        ok, why = goal(row)
        cusp = f"{_sum(r['ours_cusp']):.2f}" if "ours_cusp" in r else "–"
        above = [_above_floor(row, k) for k in ("ours", "ps0.2", "ps0.1")]
        rows.append([row["name"], str(len(row["holes"])), f"{ours:.2f}", cusp, f"{p2:.2f}", f"{p1:.2f}",
                     f"{ours / p2:.2f}" if p2 else "–", f"{ours / p1:.2f}" if p1 else "–",
                     " / ".join(f"{a:.2f}" for a in above),
                     f"{r['ours']['layers']} / {r['ps0.2']['layers']} / {r['ps0.1']['layers']}",
                     f"{r['ours']['time_s'] / 60:.1f} / {r['ps0.2']['time_s'] / 60:.1f} / {r['ps0.1']['time_s'] / 60:.1f}"
                     f" ({r['ours']['time_s'] / r['ps0.1']['time_s']:.2f})", why])
    out.append(markdown_table(["part", "holes", "ours mm³", "ours (cusp rule)", "ps0.2", "ps0.1", "ours/ps0.2", "ours/ps0.1",
                               "above floor ours / ps0.2 / ps0.1", "layers ours / ps0.2 / ps0.1",
                               "time min ours / ps0.2 / ps0.1 (ours/ps0.1)", "goal"], rows, "lrrrrrrrrrrl"))
    for row in result["parts"]:
        if not row["runs"]:
            continue
        r = row["runs"]
        hrows = []
        for k, h in enumerate(row["holes"]):
            o, a, b = r["ours"]["holes"][k], r["ps0.2"]["holes"][k], r["ps0.1"]["holes"][k]
            ref = o.get("reference")
            lay = r["ours"]["hole_layers"][k]
            hrows.append([h["name"], f"{h['diameter']:.2f}", f"{o['tilt_deg']:.0f}° / {a['tilt_deg']:.0f}°",
                          "–" if lay is None else format_layer_range(*lay),
                          fmt(o["vol_error"], 3), fmt(a["vol_error"], 3), fmt(b["vol_error"], 3), fmt(h["floor"], 3),
                          fmt(o["pin_diameter"], 3), fmt(a["pin_diameter"], 3), fmt(b["pin_diameter"], 3),
                          fmt(o["vol_sealed"], 2),
                          "–" if ref is None else f"{ref['error']:.3f} ({o['vol_error'] / ref['error']:.2f})" if ref["error"] else "0"])
        out.append(f"\n**{row['name']}** ({row['kind']}, {len(row['holes'])} holes)\n")
        out.append(markdown_table(["hole", "Ø", "tilt ours / STL", "h ours mm", "error ours", "ps0.2", "ps0.1", "floor",
                                   "pin ours", "pin ps0.2", "pin ps0.1", "sealed ours", "reference ours (twin/ref)"], hrows))
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--parts", help="comma-separated part names (CSG names or model file stems)")
    ap.add_argument("--no-models", action="store_true", help="CSG parts only")
    ap.add_argument("--reference", action="store_true", help="also measure the CSG parts with tests/reference/hole_voxels.py")
    ap.add_argument("--variants", action="store_true", help="also ours with the paper's cusp rule alone (vertical_holes='cusp')")
    ap.add_argument("--keep", metavar="DIR", help="keep the G-code files here")
    ap.add_argument("--json", metavar="OUT.json")
    ap.add_argument("--markdown", metavar="OUT.md")
    ap.add_argument("--ours-only", action="store_true", help="no PrusaSlicer runs (their rows from an earlier --json, by --tables-from)")
    ap.add_argument("--tables-from", metavar="IN.json", nargs="+",
                    help="no runs: the tables of earlier --json results, a later file's runs of a part replacing an earlier's; "
                         "floors recomputed from the STLs")
    args = ap.parse_args(argv)
    if args.tables_from:
        return write_tables(tables_from(args.tables_from), args.markdown)
    from tests.fixtures.parts import all_parts, save_part

    work = args.keep or tempfile.mkdtemp(prefix="hole_fidelity_")
    os.makedirs(work, exist_ok=True)
    wanted = set(args.parts.split(",")) if args.parts else None
    parts = []
    for name in CSG_PARTS:
        if wanted is None or name in wanted:
            path = os.path.join(work, f"{name}.stl")
            save_part(path, all_parts()[name]())
            parts.append((name, path, "csg"))
    if not args.no_models and os.path.isdir(MODELS):
        for f in sorted(os.listdir(MODELS)):
            if f.lower().endswith(".stl") and (wanted is None or f[:-4] in wanted):
                parts.append((f[:-4], os.path.join(MODELS, f), "real"))
    result = {"machine": machine_info(), "load": load_note(), "parts": []}
    for name, path, kind in parts:
        print(f"{name} ({kind})", flush=True)
        result["parts"].append(bench_part(name, path, kind, work, args.reference and kind == "csg", args.variants,
                                          prusaslicer=not args.ours_only))
        if args.json:
            with open(args.json, "w", encoding="utf-8") as handle:
                json.dump(result, handle, indent=1)
    if args.ours_only:  # the tables need the PrusaSlicer rows
        print(f"--ours-only: tables by --tables-from EARLIER.json {args.json or 'OUT.json'}")
        return 0
    return write_tables(result, args.markdown)


def tables_from(paths: list) -> dict:
    """The parts of earlier --json results, each hole's floor recomputed (floors_of) from its STL."""
    by_name = {}
    for path in paths:
        with open(path, encoding="utf-8") as handle:
            for row in json.load(handle)["parts"]:
                if row["name"] in by_name:
                    by_name[row["name"]]["runs"].update(row["runs"])
                else:
                    by_name[row["name"]] = row
    parts = list(by_name.values())
    for row in parts:
        stl = os.path.join(MODELS, row["name"] + ".stl")
        triangles, holes = part_holes(row["name"], stl, row["kind"])
        for h, f in zip(row["holes"], floors_of(triangles, holes)):
            h["floor"] = round(f, 4)
    return {"parts": parts}


def write_tables(result: dict, markdown: str | None) -> int:
    text = tables(result)
    print(text)
    if markdown:
        with open(markdown, "w", encoding="utf-8") as handle:
            handle.write(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
