"""Print quality of ours, PrusaSlicer 2.5 and CuraEngine on the same real parts, by the bead rasteriser.

Each part is sliced by the three slicers in the STL's own orientation at matched settings: 0.2 mm
layers (first layer 0.2 mm), 2 perimeters, 20 % rectilinear infill, 0.8 mm top / 0.6 mm bottom skins
(4 / 3 layers), 0.45 mm lines (also on the first layer), no support, one skirt loop. Then
`tests/reference/bead_raster.py` (independent of our code) rasterises every `--layer-step`-th layer's
beads on a 0.025 mm grid against the STL's true section and reports the gap fraction of the
must-be-solid area (overall, in regions narrower than 1.8 mm, in the 0.85 mm band around holes under
5 mm), the bead area outside the slice and the area covered twice (over-fill), each as a fraction.

    PYTHONPATH=. python bench/print_quality.py [--parts x-end-idler,...] [--layer-step 5] [--json OUT.json]

Ours: `stl2gcode PART -o OUT --orient keep --layers uniform --layer-height 0.2 ...` (the prusa_mk3s
profile as shipped, widths set to 0.45). PrusaSlicer: `prusa-slicer --export-gcode --load q.ini`
(classic perimeters, as bench_slice.py). CuraEngine: `CuraEngine slice -j creality_ender3.def.json -s ...`
with bench_slice.py's settings at 0.2 mm.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import bench_slice  # noqa: E402
from common import MODELS, ROOT, markdown_table, run_measured, stl2gcode_exe  # noqa: E402

from tests.reference.bead_raster import evaluate  # noqa: E402

PARTS = {
    "x-end-idler": os.path.join(MODELS, "x-end-idler.stl"),
    "extruder-idler": os.path.join(MODELS, "extruder-idler.stl"),
    "voron-a_Guidler": os.path.join(MODELS, "voron", "a_Guidler_x1.STL"),
    "voron-A_Idler_Lower": os.path.join(MODELS, "voron", "A_Idler_Lower_x1.stl"),
}
LAYER = 0.2
TOP_LAYERS, BOTTOM_LAYERS = 4, 3
WIDTH = 0.45
SLICERS = ("ours", "prusaslicer", "curaengine")

OURS_ARGS = [
    "--orient", "keep", "--layers", "uniform", "--layer-height", f"{LAYER:g}", "--first-layer", f"{LAYER:g}",
    "--min-layer", f"{LAYER:g}",
    "--set", "print.perimeters=2", "--set", "print.infill_density=20", "--set", 'print.infill_pattern="rectilinear"',
    "--set", f"print.top_thickness={TOP_LAYERS * LAYER:g}", "--set", f"print.bottom_thickness={BOTTOM_LAYERS * LAYER:g}",
    "--set", f"print.extrusion_width={WIDTH:g}", "--set", f"print.first_layer_width={WIDTH:g}",
    "--set", 'print.support="none"', "--set", "print.skirt_loops=1",
]


def _matched(text: str, swaps: dict[str, str]) -> str:
    """`text` (an ini or `key=value` list) with the keys of `swaps` given its values."""
    out = []
    for line in text.splitlines():
        key = line.split("=", 1)[0].strip()
        out.append(f"{key} = {swaps[key]}" if key in swaps else line)
    return "\n".join(out) + "\n"


def prusa_ini() -> str:
    return _matched(bench_slice.prusa_ini("classic"), {
        "layer_height": f"{LAYER:g}", "first_layer_height": f"{LAYER:g}",
        "top_solid_layers": str(TOP_LAYERS), "bottom_solid_layers": str(BOTTOM_LAYERS),
        "first_layer_extrusion_width": f"{WIDTH:g}",
    })


def cura_settings() -> tuple[list[str], list[str]]:
    glob_s, extruder = bench_slice.cura_settings()
    swaps = {"layer_height": f"{LAYER:g}", "layer_height_0": f"{LAYER:g}", "infill_sparse_thickness": f"{LAYER:g}",
             "top_layers": str(TOP_LAYERS), "bottom_layers": str(BOTTOM_LAYERS),
             "top_thickness": f"{TOP_LAYERS * LAYER:g}", "bottom_thickness": f"{BOTTOM_LAYERS * LAYER:g}",
             "initial_layer_line_width_factor": "100"}
    out = []
    for item in glob_s:
        key = item.split("=", 1)[0]
        out.append(f"{key}={swaps[key]}" if key in swaps else item)
    return out, extruder


def slice_part(slicer: str, stl: str, out: str, work: str) -> float:
    """Slice `stl` to `out` with `slicer`; returns the wall time, s."""
    if slicer == "ours":
        cmd, env = [stl2gcode_exe(), stl, "-o", out, *OURS_ARGS], None
    elif slicer == "prusaslicer":
        ini = os.path.join(work, "q.ini")
        with open(ini, "w", encoding="utf-8") as handle:
            handle.write(prusa_ini())
        datadir = os.path.join(work, "prusa-datadir")
        os.makedirs(datadir, exist_ok=True)
        cmd, env = ["prusa-slicer", "--datadir", datadir, "--export-gcode", "--load", ini, stl, "--output", out], None
    else:
        glob_s, extruder = cura_settings()
        cmd = ["CuraEngine", "slice", "-v", "-j",
               os.path.join(bench_slice.CURA_RESOURCES, "definitions", f"{bench_slice.CURA_PRINTER}.def.json")]
        for s in glob_s:
            cmd += ["-s", s]
        cmd.append("-e0")
        for s in extruder:
            cmd += ["-s", s]
        cmd += ["-l", stl, "-o", out]
        env = bench_slice.cura_env()
    return run_measured(cmd, env=env, cwd=work).check(f"{slicer} on {stl}").wall_s


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--parts", default=",".join(PARTS), help="comma-separated names of " + ", ".join(PARTS))
    ap.add_argument("--slicers", default=",".join(SLICERS))
    ap.add_argument("--layer-step", type=int, default=5, help="compare every n-th layer (1: all)")
    ap.add_argument("--keep", help="folder to keep the G-code files in")
    ap.add_argument("--no-slice", action="store_true", help="measure the G-code already in --keep")
    ap.add_argument("--json", help="write the results here")
    args = ap.parse_args(argv)
    names = [n for n in args.parts.split(",") if n]
    unknown = [n for n in names if n not in PARTS]
    if unknown:
        print(f"unknown part(s) {', '.join(unknown)}; known: {', '.join(PARTS)}", file=sys.stderr)
        return 2
    slicers = [s for s in args.slicers.split(",") if s]
    results: dict = {}
    with tempfile.TemporaryDirectory(prefix="print_quality_") as work:
        folder = args.keep or work
        os.makedirs(folder, exist_ok=True)
        for name in names:
            stl = PARTS[name]
            if not os.path.exists(stl):
                print(f"skip {name}: {stl} is absent", file=sys.stderr)
                continue
            for slicer in slicers:
                out = os.path.join(folder, f"{name}.{slicer}.gcode")
                wall = float("nan") if args.no_slice else slice_part(slicer, stl, out, work)
                r = evaluate(out, stl, top=TOP_LAYERS * LAYER, bottom=BOTTOM_LAYERS * LAYER, layer_step=args.layer_step)
                r.pop("per_layer")
                r["slice_s"] = wall
                results.setdefault(name, {})[slicer] = r
                print(f"  {name:22s} {slicer:12s} gap {100 * r['gap_solid']:.2f} %  narrow {100 * r['gap_narrow']:.1f} %  "
                      f"holes {100 * r['gap_holes']:.2f} %  outside {100 * r['outside']:.2f} %  double {100 * r['double']:.2f} %",
                      flush=True)
    rows = []
    for name, by in results.items():
        for slicer, r in by.items():
            rows.append([name, slicer, f"{100 * r['gap_solid']:.2f}", f"{100 * r['gap_narrow']:.1f}",
                         f"{100 * r['gap_holes']:.2f}", f"{100 * r['outside']:.2f}", f"{100 * r['double']:.2f}",
                         f"{r['narrow_mm2']:.0f}", f"{r['hole_band_mm2']:.0f}"])
    print()
    print(markdown_table(["part", "slicer", "gap %", "gap <1.8 mm %", "gap hole band %", "outside %", "double %",
                          "narrow mm²", "hole band mm²"], rows))
    if args.json:
        with open(args.json, "w", encoding="utf-8") as handle:
            json.dump({"layer_step": args.layer_step, "results": results}, handle, indent=1, sort_keys=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
