"""How `--orient auto` treats the shared real parts, against their designers' print orientation.

For every STL under --models (default ../shared/models, voron/ included): analyze with the default
options, then, with tests/reference/print_measures.py (independent of holeopt), whether the chosen
orientation is one a user accepts (the as-shipped one, or one at most 1.3× as tall with at least half
the bed contact and at most 1.2× + 20 mm² of overhang) and the WVE gain it was turned for. Prints a
table of the turned parts and the totals; works on older trees too (it needs only
holeopt.analyze.analyze and Analysis.orientation), so `PYTHONPATH=OLD_TREE python bench/orientation_real.py`
gives the "before".

    python bench/orientation_real.py [--models DIR] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import common  # noqa: E402,F401  (puts the repository on sys.path unless PYTHONPATH names another)

import numpy as np  # noqa: E402

from holeopt.analyze import analyze  # noqa: E402
from holeopt.mesh import load_stl  # noqa: E402
from tests.reference.print_measures import acceptable, read_corners  # noqa: E402

DEFAULT_MODELS = Path(__file__).resolve().parents[2] / "shared" / "models"


def measure(path: Path) -> dict:
    start = time.perf_counter()
    doc = analyze(load_stl(path))
    seconds = time.perf_counter() - start
    o = doc.orientation
    turned = not np.allclose(o.rotation, np.eye(3), atol=1e-9)
    ok, why = acceptable(read_corners(path), o.rotation)
    gain = 1.0 - o.wve / o.wve_original if o.wve_original > 0 else 0.0
    reason = getattr(getattr(doc, "placement", None), "reason", "")
    return {"part": path.stem, "turned": turned, "accepted": ok, "wve_gain": gain, "holes": len(doc.holes),
            "measures": why, "reason": reason, "analyze_s": seconds}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", type=Path, default=DEFAULT_MODELS)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    paths = sorted(p for p in args.models.rglob("*") if p.suffix.lower() == ".stl")
    rows = [measure(p) for p in paths]
    turned = [r for r in rows if r["turned"]]
    print(f"{'part':<42} {'holes':>5} {'gain':>7} {'ok':>3}  measures")
    for r in turned:
        print(f"{r['part'][:42]:<42} {r['holes']:>5} {r['wve_gain']:>7.1%} {'yes' if r['accepted'] else 'NO':>3}  {r['measures']}")
    accepted = sum(r["accepted"] for r in rows)
    small = [r for r in turned if r["wve_gain"] < 0.02]
    print(f"\n{len(rows)} parts: {len(turned)} turned, {accepted} accepted ({accepted / len(rows):.1%}), "
          f"{len(small)} turned for under 2 % WVE gain; analyze {sum(r['analyze_s'] for r in rows):.1f} s in all, "
          f"slowest {max(r['analyze_s'] for r in rows):.2f} s ({max(rows, key=lambda r: r['analyze_s'])['part']})")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
