"""Time `analyze` stage by stage on every shared real part (/work/shared/models/*.stl, voron/*.stl|STL).

In this process, best of --repeat runs (the machine has 2 cores and other work on it: the best run is
the one least disturbed), with STL2GCODE_JOBS=1 unless set. The stages are timed by wrapping the
functions `holeopt.analyze.analyze` calls, so the table follows whatever `analyze` does:

* load: `holeopt.mesh.load_stl` (not part of analyze);
* features: `extract_feature_lines` (dihedral angles, tensor voting);
* holes: `find_holes`;
* orientation: `optimize_orientation` (the exact search by default);
* placement: `resting_placements` and `choose_placement` (--orient auto's printable placements);
* layers: `_oriented_stage` (rotation, flat faces, hole-aware layer table, cusps, per-hole VE);
* analyze: the whole `analyze()` call (the stages plus weights and coefficients); analyze CPU: its
  process CPU time (all threads), less disturbed by other work than the wall clock.

Each column is the best of its own runs (so the stages need not add up to the total exactly).
The orientation result (θx, θy, certified) is printed too. With --calls, one more run under
cProfile counts the function calls of the whole analyze and of optimize_orientation: a measure of
work that does not depend on what else the machine is doing.

    .venv/bin/python bench/bench_analyze_real.py [--repeat 3] [--calls] [--only NAME ...] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import sys
import time

os.environ.setdefault("STL2GCODE_JOBS", "1")
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

MODELS = "/work/shared/models"
STAGES = ("features", "holes", "orientation", "placement", "layers")
GOAL_SECONDS = 1.0


def real_parts(models_dir: str = MODELS) -> list[str]:
    """Paths of the shared real parts, sorted by file name (case-insensitive .stl)."""
    found = glob.glob(os.path.join(models_dir, "*.[sS][tT][lL]")) + glob.glob(os.path.join(models_dir, "voron", "*.[sS][tT][lL]"))
    return sorted(found, key=lambda p: os.path.basename(p).lower())


class _StageTimer:
    """Wraps the stage functions in holeopt.analyze's namespace; records seconds per call."""

    NAMES = {"features": "extract_feature_lines", "holes": "find_holes",
             "orientation": "optimize_orientation", "placement": "resting_placements", "layers": "_oriented_stage"}

    def __init__(self):
        import holeopt.analyze as module

        self.module = module
        self.saved = {}
        self.times = {}
        self.orientation_args = None  # (args, kwargs) of the last optimize_orientation call

    def __enter__(self):
        for stage, name in self.NAMES.items():
            original = getattr(self.module, name)
            self.saved[name] = original
            setattr(self.module, name, self._wrap(stage, original))
        return self

    def _wrap(self, stage, original):
        def timed(*args, **kwargs):
            if stage == "orientation":
                self.orientation_args = (args, kwargs)
            t0 = time.perf_counter()
            try:
                return original(*args, **kwargs)
            finally:
                self.times[stage] = self.times.get(stage, 0.0) + time.perf_counter() - t0
        return timed

    def __exit__(self, *exc):
        for name, original in self.saved.items():
            setattr(self.module, name, original)


def call_counts(mesh, orientation_args) -> tuple[int, int]:
    """(function calls of analyze(mesh), of optimize_orientation(*args, **kwargs) alone), by cProfile."""
    import cProfile
    import pstats

    from holeopt.analyze import AnalyzeOptions, analyze
    from holeopt.orientation import optimize_orientation

    def count(fn, *args, **kwargs):
        profile = cProfile.Profile()
        profile.runcall(fn, *args, **kwargs)
        return sum(nc for (_, nc, _, _, _) in pstats.Stats(profile).stats.values())

    args, kwargs = orientation_args
    return count(analyze, mesh, AnalyzeOptions()), count(optimize_orientation, *args, **kwargs)


def bench_part(path: str, repeat: int, calls: bool = False) -> dict:
    from holeopt.analyze import AnalyzeOptions, analyze
    from holeopt.mesh import load_stl

    best = {k: float("inf") for k in ("load", *STAGES, "analyze", "analyze_cpu")}
    result = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        mesh = load_stl(path)
        best["load"] = min(best["load"], time.perf_counter() - t0)
        with _StageTimer() as timer:
            t0, c0 = time.perf_counter(), time.process_time()
            result = analyze(mesh, AnalyzeOptions())
            total, cpu = time.perf_counter() - t0, time.process_time() - c0
        best["analyze"] = min(best["analyze"], total)
        best["analyze_cpu"] = min(best["analyze_cpu"], cpu)
        for stage in STAGES:
            best[stage] = min(best[stage], timer.times.get(stage, 0.0))
    o = result.orientation
    counts = call_counts(mesh, timer.orientation_args) if calls else (None, None)
    return {
        "calls": counts[0], "orientation_calls": counts[1],
        "name": os.path.relpath(path, MODELS), "facets": int(len(result.mesh.faces)), "holes": len(result.holes),
        "seconds": best, "theta": [o.theta_x, o.theta_y], "wve": o.wve, "certified": o.certified,
        "error_bound": o.error_bound, "alternatives": len(o.alternatives),
    }


def table(rows: list[dict]) -> str:
    calls = any(r["calls"] is not None for r in rows)
    head = ["part", "facets", "holes", "load s", *[s + " s" for s in STAGES], "analyze s", "analyze CPU s", "θx, θy", "certified"]
    head += ["calls (orientation)"] if calls else []
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        s = r["seconds"]
        lines.append("| " + " | ".join([
            r["name"], str(r["facets"]), str(r["holes"]), f"{s['load']:.3f}",
            *[f"{s[k]:.3f}" for k in STAGES], f"**{s['analyze']:.3f}**" if s["analyze"] >= GOAL_SECONDS else f"{s['analyze']:.3f}",
            f"{s['analyze_cpu']:.3f}",
            f"{r['theta'][0]:.2f}, {r['theta'][1]:.2f}", "yes" if r["certified"] else "NO",
        ] + ([f"{r['calls']} ({r['orientation_calls']})"] if calls else [])) + " |")
    total = {k: sum(r["seconds"][k] for r in rows) for k in ("load", *STAGES, "analyze", "analyze_cpu")}
    lines.append("| **sum** | | | " + " | ".join(f"{total[k]:.2f}" for k in ("load", *STAGES, "analyze", "analyze_cpu")) + " | | |"
                 + (f" {sum(r['calls'] for r in rows)} ({sum(r['orientation_calls'] for r in rows)}) |" if calls else ""))
    slow = [r["name"] for r in rows if r["seconds"]["analyze"] >= GOAL_SECONDS]
    lines.append("")
    lines.append(f"best of runs, in process, STL2GCODE_JOBS={os.environ.get('STL2GCODE_JOBS')}; "
                 f"goal analyze < {GOAL_SECONDS:g} s: {len(rows) - len(slow)}/{len(rows)} parts"
                 + (f" (slower: {', '.join(slow)})" if slow else ""))
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--calls", action="store_true", help="count function calls (cProfile, one more run)")
    ap.add_argument("--only", nargs="+", metavar="NAME", help="parts whose file name contains one of these")
    ap.add_argument("--models", default=MODELS)
    ap.add_argument("--json", help="write the rows here")
    args = ap.parse_args(argv)
    paths = real_parts(args.models)
    if args.only:
        paths = [p for p in paths if any(s.lower() in os.path.basename(p).lower() for s in args.only)]
    if not paths:
        print(f"no parts in {args.models}", file=sys.stderr)
        return 1
    rows = []
    for path in paths:
        row = bench_part(path, args.repeat, args.calls)
        s = row["seconds"]
        print(f"  {row['name']:48s} {row['facets']:7d} f  " + "  ".join(f"{k} {s[k]:.3f}" for k in STAGES)
              + f"  analyze {s['analyze']:.3f} s", file=sys.stderr, flush=True)
        rows.append(row)
    print(table(rows))
    if args.json:
        with open(args.json, "w", encoding="utf-8") as handle:
            json.dump(rows, handle, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
