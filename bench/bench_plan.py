"""CPU seconds of the per-layer planning alone (gcodegen.regions._plan_chunk over every chunk, serial).

The planner's input (`iter_layers`' arguments) is captured once from a real run,
`stl2gcode PART.stl -o DIR/PART.gcode` with the shipped profiles, and kept in DIR/PART.pkl; every
repeat then plans all layers from it in this process and prints the process CPU time and a digest
of the planned paths (same digest: same loops, fills, widths and owners).

    python bench/bench_plan.py z-axis-top endstop-block --dir /tmp/plan --repeat 3
"""

from __future__ import annotations

import argparse
import hashlib
import pickle
import statistics
import time
from pathlib import Path

import numpy as np

import gcodegen.pipeline as pipeline
import gcodegen.regions as regions
from gcodegen.parallel import layer_chunks

MODELS = Path(__file__).resolve().parents[2] / "shared" / "models"


def capture(part: str, folder: Path) -> Path:
    """DIR/PART.pkl: the arguments of the last iter_layers call of `stl2gcode PART.stl` (run once)."""
    dump = folder / f"{part}.pkl"
    if dump.exists():
        return dump
    from plugin.cli import main

    calls = []
    original = pipeline.iter_layers

    def spy(polygons, tops, heights, params=None, support=None, jobs=None):
        calls.append((polygons, tops, heights, params, support))
        return original(polygons, tops, heights, params, support, jobs)

    pipeline.iter_layers = spy
    try:
        main([str(MODELS / f"{part}.stl"), "-o", str(folder / f"{part}.gcode")])
    finally:
        pipeline.iter_layers = original
    dump.write_bytes(pickle.dumps(calls[-1]))
    return dump


def plan_once(dump: Path) -> tuple[float, str]:
    """(process CPU s of planning every layer, digest of the planned paths)."""
    polygons, tops, heights, params, support = pickle.loads(dump.read_bytes())
    params = params or regions.RegionParams()
    tops, heights = np.asarray(tops, float), np.asarray(heights, float)
    outlines = [regions.clean_outline(g, params) for g in polygons]
    supports = [regions._multi(support[i]) if support is not None and support[i] is not None else None
                for i in range(len(polygons))]
    plan = regions._PlanInput(outlines, tops, tops - heights, heights, supports, params)
    digest = hashlib.sha1()
    start = time.process_time()
    works = [w for lo, hi in layer_chunks(len(outlines)) for w in regions._plan_chunk(plan, lo, hi)]
    seconds = time.process_time() - start
    for work in works:
        for ring in (r for rings in work.loops for r in rings):
            digest.update(np.ascontiguousarray(ring).tobytes())
        for item in work.fills:
            digest.update(item.kind.encode() + np.ascontiguousarray(item.points).tobytes())
            if item.widths is not None:
                digest.update(np.round(item.widths, 9).tobytes())
        digest.update(work.owner.tobytes())
    return seconds, digest.hexdigest()[:16]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("parts", nargs="+", help="names of parts in ../shared/models (without .stl)")
    ap.add_argument("--dir", type=Path, required=True, help="folder for the captured inputs")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    args.dir.mkdir(parents=True, exist_ok=True)
    for part in args.parts:
        dump = capture(part, args.dir)
        runs = [plan_once(dump) for _ in range(args.repeat)]
        times = [t for t, _ in runs]
        print(f"{part}: planning CPU median {statistics.median(times):.2f} s of {', '.join(f'{t:.2f}' for t in times)}; "
              f"paths {runs[0][1]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
