"""Travel quality of stl2gcode, PrusaSlicer 2.5 and CuraEngine on the shared real parts (issue 14).

Each part is sliced in its STL orientation by the three slicers with matched settings — 0.2 mm layers
(0.2 mm first layer), 2 perimeters / walls, 20 % rectilinear infill, one skirt loop — and measured by
the independent yardstick tests/reference/travel_measures.py: retractions, travels, travels crossing
a wall of the layer's true slice, and travel length over open air (outside the slice).

* ours — `stl2gcode PART.stl -o OUT.gcode --orient keep --layers uniform --layer-height 0.2
  --first-layer 0.2 --set print.perimeters=2 --set print.infill_density=20 …` (prusa_mk3s + pla);
* PrusaSlicer — `prusa-slicer --datadir EMPTY --export-gcode --load tests/fixtures/prusaslicer_mk3s.ini
  --load travel.ini PART.stl --output OUT.gcode`, travel.ini from `prusa_ini()`: the matched settings
  and the MK3S stock retraction (0.8 mm, lift 0.2 mm, retract before travel 1 mm, wipe), classic
  perimeters, avoid crossing perimeters as the stock MK3S profile has it (off);
* CuraEngine — bench/bench_slice.py's command and settings at 0.2 mm (Cura's own travel defaults:
  combing, retraction minimum travel).

Goals (issue 14): wall crossings no worse than PrusaSlicer's on every part; retractions within 1.5×
PrusaSlicer's.

    python bench/travel_quality.py [--parts x-end-idler,...] [--keep DIR] [--json OUT.json] [--ours-only]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_slice import Slicers  # noqa: E402
from common import MODELS, ROOT, markdown_table, run_measured  # noqa: E402

from tests.reference.travel_measures import measure  # noqa: E402

#: x-end-idler and a second MK3S part (x-carriage, named in the issue, is not among the shared models),
#: and two Voron parts
PARTS = {
    "x-end-idler": os.path.join(MODELS, "x-end-idler.stl"),
    "y-motor-holder": os.path.join(MODELS, "y-motor-holder.stl"),
    "a_Shuttle_x1": os.path.join(MODELS, "voron", "a_Shuttle_x1.stl"),
    "A_Drive_Frame_Lower_x1": os.path.join(MODELS, "voron", "A_Drive_Frame_Lower_x1.stl"),
}
LAYER = 0.2
OURS_ARGS = ["--orient", "keep", "--layers", "uniform", "--layer-height", f"{LAYER:g}", "--first-layer", f"{LAYER:g}",
             "--min-layer", f"{LAYER:g}", "--set", "print.perimeters=2", "--set", "print.infill_density=20",
             "--set", 'print.infill_pattern="rectilinear"', "--set", "print.skirt_loops=1"]
PRUSA_BASE_INI = os.path.join(ROOT, "tests", "fixtures", "prusaslicer_mk3s.ini")
CURA_OVERRIDES = {"layer_height": f"{LAYER:g}", "layer_height_0": f"{LAYER:g}", "infill_sparse_thickness": f"{LAYER:g}",
                  "top_thickness": "0.8", "bottom_thickness": "0.6", "top_layers": 4, "bottom_layers": 3}
SLICERS = ("ours", "prusaslicer", "curaengine")


def prusa_ini() -> str:
    """Settings loaded after tests/fixtures/prusaslicer_mk3s.ini."""
    return "\n".join([
        f"layer_height = {LAYER:g}", f"first_layer_height = {LAYER:g}", "perimeters = 2",
        "perimeter_generator = classic", "fill_density = 20%", "fill_pattern = rectilinear",
        "top_solid_layers = 4", "bottom_solid_layers = 3", "support_material = 0", "skirts = 1",
        "skirt_distance = 2", "skirt_height = 1", "brim_width = 0",
        "retract_length = 0.8", "retract_lift = 0.2", "retract_before_travel = 1", "wipe = 1",
        "retract_layer_change = 1", "avoid_crossing_perimeters = 0", "",
    ])


def commands(slicers: Slicers, workdir: str, stl: str, out: str, slicer: str) -> tuple[list[str], dict | None]:
    if slicer == "ours":
        return [slicers.ours, stl, "-o", out, *OURS_ARGS], None
    if slicer == "prusaslicer":
        ini = os.path.join(workdir, "travel.ini")
        with open(ini, "w", encoding="utf-8") as handle:
            handle.write(prusa_ini())
        return [slicers.prusa, "--datadir", slicers.datadir, "--export-gcode", "--load", PRUSA_BASE_INI, "--load", ini,
                stl, "--output", out], None
    cmd, env = slicers.command("curaengine", stl, out)
    settings = dict(s.split("=", 1) for s in slicers.cura_global)
    settings.update({k: str(v) for k, v in CURA_OVERRIDES.items()})
    cmd = [cmd[0], "slice", "-v", "-j", slicers.cura_def]
    for k, v in settings.items():
        cmd += ["-s", f"{k}={v}"]
    cmd.append("-e0")
    for s in slicers.cura_extruder:
        cmd += ["-s", s]
    return cmd + ["-l", stl, "-o", out], env


def run(parts: list[str], names: list[str], keep: str | None = None, log=print) -> dict:
    rows = []
    with tempfile.TemporaryDirectory(prefix="travel_quality_") as work:
        slicers = Slicers(work)
        available = [n for n in names if n == "ours" or (n == "prusaslicer" and slicers.prusa)
                     or (n == "curaengine" and slicers.cura)]
        for part in parts:
            stl = PARTS[part]
            row = {"part": part}
            for name in available:
                out = os.path.join(keep or work, f"{part}.{name}.gcode")
                cmd, env = commands(slicers, work, stl, out, name)
                run_measured(cmd, env=env, cwd=work).check(f"{name} on {part}")
                m = measure(stl, out)
                row[name] = {"retractions": m.retractions, "travels": m.travels, "wall_crossings": m.wall_crossings,
                             "open_air_mm": round(m.open_air_mm, 1), "travel_mm": round(m.travel_mm, 1),
                             "layers": m.layers, "aligned": round(m.aligned, 4)}
                log(f"  {part:24s} {name:12s} retractions {m.retractions:5d}  travels {m.travels:5d}  "
                    f"wall crossings {m.wall_crossings:5d}  open air {m.open_air_mm:8.0f} mm  "
                    f"(aligned {100 * m.aligned:.1f} %)")
            rows.append(row)
    return {"slicers": available, "rows": rows}


def table(result: dict) -> str:
    names = result["slicers"]
    headers = ["part"] + [f"{n} {q}" for q in ("retractions", "wall crossings", "open air mm") for n in names]
    if "prusaslicer" in names:
        headers += ["crossings ≤ Prusa", "retractions ≤ 1.5× Prusa"]
    rows = []
    for r in result["rows"]:
        line = [r["part"]]
        for key in ("retractions", "wall_crossings", "open_air_mm"):
            line += [f"{r[n][key]:g}" for n in names]
        if "prusaslicer" in names:
            ours, prusa = r["ours"], r["prusaslicer"]
            line.append("✓" if ours["wall_crossings"] <= prusa["wall_crossings"] else "✗")
            line.append(f"{ours['retractions'] / max(prusa['retractions'], 1):.2f} "
                        + ("✓" if ours["retractions"] <= 1.5 * prusa["retractions"] else "✗"))
        rows.append(line)
    return markdown_table(headers, rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--parts", default=",".join(PARTS), help="comma-separated, of " + ", ".join(PARTS))
    ap.add_argument("--ours-only", action="store_true", help="measure only stl2gcode")
    ap.add_argument("--keep", help="keep the G-code files in this folder")
    ap.add_argument("--json", help="write the numbers as JSON")
    args = ap.parse_args(argv)
    parts = [p for p in args.parts.split(",") if p]
    unknown = [p for p in parts if p not in PARTS]
    if unknown:
        print(f"unknown part(s) {', '.join(unknown)}; choose from {', '.join(PARTS)}", file=sys.stderr)
        return 2
    if not all(os.path.exists(PARTS[p]) for p in parts):
        print(f"the shared models are not at {MODELS}", file=sys.stderr)
        return 2
    if args.keep:
        os.makedirs(args.keep, exist_ok=True)
    result = run(parts, ["ours"] if args.ours_only else list(SLICERS), args.keep)
    print()
    print(table(result))
    if args.json:
        with open(args.json, "w", encoding="utf-8") as handle:
            json.dump(result, handle, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
