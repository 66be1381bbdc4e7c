"""Compare two versions of holeopt/orientation.py on every shared real part.

The part's holes, weights and coefficients are found once (as `analyze` does), then both modules'
`optimize_orientation` run on the same normals, areas and coefficients, for each objective. Reported
per part: the angle between the two optima (as directions: a part turned upside down is 180°), their WVEs and the difference relative to
the certificate's tolerance (CERTIFY_RTOL·WVE + CERTIFY_ATOL·d/2·Σ c_j A_j |n_j|), both error bounds,
`certified`, the alternatives (count, and whether each old one has a new one within 0.5° and
tolerance), and the times.

    cp holeopt/orientation.py /tmp/orientation_old.py   # on the old tree
    .venv/bin/python bench/compare_orientation.py --old /tmp/orientation_old.py [--objective seed] [--only NAME ...]

Exit status 1 when a pair disagrees beyond the tolerance (the larger of the two error bounds plus
the certificate's tolerance), when one is certified and the other not, when an old alternative has
no new one, or when the build directions differ by 1e-3° or more (a flip counts: WVE(u) = WVE(−u)).
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_analyze_real import MODELS, real_parts  # noqa: E402


def load_module(path: str, name: str = "orientation_old"):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def axis_angle_deg(u, v) -> float:
    c = abs(float(np.dot(u, v)) / (np.linalg.norm(u) * np.linalg.norm(v)))
    return math.degrees(math.acos(min(1.0, c)))


def part_terms(path: str):
    """(normals, areas, coefficients) of a part as `analyze` builds them (default options)."""
    from holeopt.analyze import AnalyzeOptions
    from holeopt.holes import detect_holes
    from holeopt.mesh import load_stl
    from holeopt.orientation import facet_coefficients
    from holeopt.requirements import assign_weights

    opts = AnalyzeOptions()
    mesh = load_stl(path)
    holes = detect_holes(mesh)
    weights = assign_weights(holes, None)
    counted = [h for h in holes if h.id not in weights.rest_ids]
    coefficients = facet_coefficients(len(mesh.faces), [h.facets for h in counted],
                                      [weights.omega[h.id] for h in counted], opts.sigma1)
    return mesh.normals, mesh.areas, coefficients


def signed_angle_deg(u, v) -> float:
    c = float(np.dot(u, v)) / (np.linalg.norm(u) * np.linalg.norm(v))
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def timed(fn, *args, **kwargs):
    t0 = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - t0


def compare(old, new, normals, areas, coefficients, objective: str, d: float = 0.1) -> dict:
    o_old, t_old = timed(old.optimize_orientation, normals, areas, coefficients, layer_thickness=d, objective=objective)
    o_new, t_new = timed(new.optimize_orientation, normals, areas, coefficients, layer_thickness=d, objective=objective)
    norm = np.linalg.norm(normals, axis=1)
    total = 0.5 * d * float(np.nansum(coefficients * areas * norm))
    tol = new.CERTIFY_RTOL * max(o_old.wve, o_new.wve) + new.CERTIFY_ATOL * total
    allowed = tol + max(o_old.error_bound, o_new.error_bound)
    # each old alternative should have a new one on its axis (0.5°) with a WVE within the tolerance
    missing = 0
    for a in o_old.alternatives:
        if not any(axis_angle_deg(a.build_direction, b.build_direction) <= new.ALTERNATIVE_MERGE_DEG + 1e-9
                   and abs(a.wve - b.wve) <= allowed for b in o_new.alternatives):
            missing += 1
    dw = o_new.wve - o_old.wve
    return {
        "angle_deg": axis_angle_deg(o_old.build_direction, o_new.build_direction),
        "signed_deg": signed_angle_deg(o_old.build_direction, o_new.build_direction),
        "theta_old": (o_old.theta_x, o_old.theta_y), "theta_new": (o_new.theta_x, o_new.theta_y),
        "wve_old": o_old.wve, "wve_new": o_new.wve, "dwve": dw, "dwve_over_tol": dw / tol if tol > 0 else 0.0,
        "eb_old": o_old.error_bound, "eb_new": o_new.error_bound,
        "cert_old": o_old.certified, "cert_new": o_new.certified,
        "alts_old": len(o_old.alternatives), "alts_new": len(o_new.alternatives), "alts_missing": missing,
        "t_old": t_old, "t_new": t_new,
        "ok": abs(dw) <= allowed and o_old.certified == o_new.certified and missing == 0
              and o_new.wve <= o_old.wve + allowed and signed_angle_deg(o_old.build_direction, o_new.build_direction) < 1e-3,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--old", required=True, help="path of the old orientation.py")
    ap.add_argument("--objective", nargs="+", default=["flat-aware", "seed"])
    ap.add_argument("--only", nargs="+", metavar="NAME")
    ap.add_argument("--models", default=MODELS)
    args = ap.parse_args(argv)
    import holeopt.orientation as new

    old = load_module(args.old)
    paths = real_parts(args.models)
    if args.only:
        paths = [p for p in paths if any(s.lower() in os.path.basename(p).lower() for s in args.only)]
    bad = 0
    print("| part | objective | angle ° (up to sign / signed) | θ old | θ new | WVE old | WVE new | ΔWVE / tol | error bound old / new | certified old / new | alternatives old / new (missing) | s old / new |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    sums = {}
    for path in paths:
        terms = part_terms(path)
        for objective in args.objective:
            r = compare(old, new, *terms, objective)
            bad += not r["ok"]
            s = sums.setdefault(objective, [0.0, 0.0])
            s[0] += r["t_old"]
            s[1] += r["t_new"]
            print(f"| {os.path.relpath(path, args.models)} | {objective} | {r['angle_deg']:.2e} / {r['signed_deg']:.2e} | "
                  f"{r['theta_old'][0]:.3f}, {r['theta_old'][1]:.3f} | {r['theta_new'][0]:.3f}, {r['theta_new'][1]:.3f} | "
                  f"{r['wve_old']:.9g} | {r['wve_new']:.9g} | {r['dwve_over_tol']:+.2e} | {r['eb_old']:.2e} / {r['eb_new']:.2e} | "
                  f"{r['cert_old']} / {r['cert_new']} | {r['alts_old']} / {r['alts_new']} ({r['alts_missing']}) | "
                  f"{r['t_old']:.3f} / {r['t_new']:.3f} |" + ("" if r["ok"] else " **DIFFERS**"), flush=True)
    for objective, (a, b) in sums.items():
        print(f"\n{objective}: total optimize_orientation time old {a:.2f} s, new {b:.2f} s")
    print(f"\n{bad} disagreement(s)")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
