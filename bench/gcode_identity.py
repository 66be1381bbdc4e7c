"""Check that a code tree writes the same G-code and the same estimates as a saved baseline.

A refactor of the G-code code (gcodegen/gcode, writer, estimate, twin reader) must not change a
byte. This slices every part of ../shared/models (Prusa parts and voron/) and examples/bracket.stl
with several printers / flavours, and runs the estimator on those files and on G-code made by
PrusaSlicer and CuraEngine; with --write it saves everything under --base, without it compares.

    # the baseline, from another tree (e.g. main):
    python bench/gcode_identity.py --base /tmp/h1base --code /work/main --write
    # after the change, from this tree:
    python bench/gcode_identity.py --base /tmp/h1base

Cases (name: stl2gcode options): see CONFIGS. The PrusaSlicer / CuraEngine G-code is made once,
at --write, and kept in BASE/ext/, so a compare run estimates the very same files.

Compared: every G-code byte for byte, every --summary JSON byte for byte after its own output path
(BASE.new/…) is read as BASE/…; `estimate_command` text and JSON of every file (with and without
--profile), paths likewise. --no-run compares the last run's BASE.new again. With --allow-new, lines / JSON keys that the baseline lacks are
listed but not counted as differences (a new report line is not a changed number).
Exit status 0: identical; 1: something differs (listed).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT.parent / "shared" / "models"

#: case name -> stl2gcode options (default printer = prusa_mk3s, marlin2)
CONFIGS = {
    "mk3s": [],
    "voron24": ["--profile", "voron24_300"],  # klipper
    "ender3": ["--profile", "ender3"],  # marlin (1.x)
    "rrf": ["--set", "printer.flavor=reprapfirmware"],
    "cura": ["--comments", "cura", "--set", "printer.relative_e=false"],
}
#: cases sliced for every part; the others only for the Prusa parts and the bracket (time)
ALL_PARTS_CONFIGS = ("mk3s", "voron24")

#: estimate_command profiles run on every G-code (None: the flavour detected from the file)
ESTIMATE_PROFILES = (None, "voron24_300")

CURA_RESOURCES = "/usr/share/cura/resources"  # as bench/bench_slice.py

_ESTIMATE_CHILD = r"""
import json, sys
from gcodegen.estimate import estimate_command
from holeopt.errors import UserError
jobs = json.load(open(sys.argv[1]))
out = {}
for key, path, profile, as_json in jobs:
    try:
        out[key] = estimate_command(path, profile, as_json=as_json)
    except UserError as exc:
        out[key] = "error: " + str(exc)
json.dump(out, open(sys.argv[2], "w"), indent=0, sort_keys=True)
"""


def parts(models: Path) -> list[Path]:
    found = sorted(p for p in models.rglob("*") if p.suffix.lower() == ".stl")
    bracket = ROOT / "examples" / "bracket.stl"
    return found + ([bracket] if bracket.exists() else [])


def part_name(stl: Path, models: Path) -> str:
    try:
        rel = stl.relative_to(models)
    except ValueError:
        rel = Path(stl.name)
    return str(rel.with_suffix("")).replace(os.sep, "__")


def slice_jobs(models: Path) -> list[tuple[str, Path, list[str]]]:
    jobs = []
    for stl in parts(models):
        name = part_name(stl, models)
        every = "__" not in name  # Prusa parts (top folder) and the bracket
        for case, opts in CONFIGS.items():
            if case in ALL_PARTS_CONFIGS or every:
                jobs.append((f"{case}/{name}", stl, opts))
    return jobs


def env_for(code: Path) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(code)
    env["STL2GCODE_JOBS"] = "1"
    return env


def run_slice(exe: str, code: Path, out: Path, key: str, stl: Path, opts: list[str]) -> str | None:
    gcode, summary = out / f"{key}.gcode", out / f"{key}.json"
    gcode.parent.mkdir(parents=True, exist_ok=True)
    cmd = [exe, str(stl), "-o", str(gcode), "--summary", str(summary), "--jobs", "1", *opts]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env_for(code), cwd=str(code))
    if proc.returncode != 0:
        return f"{key}: stl2gcode failed: {(proc.stderr or proc.stdout).strip().splitlines()[-1:]}"
    return None


def make_external(ext: Path, models: Path) -> list[Path]:
    """PrusaSlicer (marlin2, marlin, klipper-less 2.5 → reprapfirmware) and CuraEngine G-code of the Prusa parts."""
    ext.mkdir(parents=True, exist_ok=True)
    made = []
    stls = sorted(models.glob("*.stl"))[:3]
    prusa = shutil.which("prusa-slicer")
    if prusa:
        for flavor in ("marlin2", "marlin", "reprapfirmware"):
            ini = ext / f"ps_{flavor}.ini"
            ini.write_text(f"gcode_flavor = {flavor}\nmachine_limits_usage = emit_to_gcode\nlayer_height = 0.2\n"
                           "first_layer_height = 0.2\n")
            for stl in stls:
                out = ext / f"prusaslicer_{flavor}_{stl.stem}.gcode"
                subprocess.run([prusa, "--export-gcode", "--load", str(ini), "--center", "100,100", str(stl), "-o", str(out)],
                               capture_output=True, timeout=600, check=True)
                made.append(out)
    cura = shutil.which("CuraEngine")
    definition = Path(CURA_RESOURCES) / "definitions" / "creality_ender3.def.json"
    if cura and definition.exists():
        sys.path.insert(0, str(ROOT / "bench"))
        from bench_slice import cura_env, cura_settings  # the settings the slicing benchmark gives CuraEngine

        glob, extruder = cura_settings()
        for flavor, tag in (("RepRap (Marlin/Sprinter)", "marlin"), ("Griffin", "griffin"), ("RepRap (RepRap)", "reprap")):
            settings = [s for s in glob if not s.startswith("machine_gcode_flavor=")] + [f"machine_gcode_flavor={flavor}"]
            for stl in stls:
                out = ext / f"cura_{tag}_{stl.stem}.gcode"
                cmd = [cura, "slice", "-j", str(definition), *(a for s in settings for a in ("-s", s)), "-e0",
                       *(a for s in extruder for a in ("-s", s)), "-l", str(stl), "-o", str(out)]
                subprocess.run(cmd, capture_output=True, timeout=900, check=True, env=cura_env())
                made.append(out)
    return made


def run_estimates(python: str, code: Path, gcodes: list[Path], where: Path) -> dict[str, str]:
    jobs = []
    for g in gcodes:
        for profile in ESTIMATE_PROFILES:
            for as_json in (False, True):
                key = f"{g.relative_to(where)}|{profile}|{'json' if as_json else 'text'}"
                jobs.append((key, str(g), profile, as_json))
    tmp = where / ".estimate_jobs.json"
    res = where / ".estimate_out.json"
    tmp.write_text(json.dumps(jobs))
    subprocess.run([python, "-c", _ESTIMATE_CHILD, str(tmp), str(res)], check=True, env=env_for(code), cwd=str(code))
    out = json.loads(res.read_text())
    tmp.unlink()
    res.unlink()
    return out


def compare_estimate(key: str, old: str, new: str, allow_new: bool) -> tuple[list[str], list[str]]:
    """(differences, additions) between two estimate_command outputs."""
    if old == new:
        return [], []
    if key.endswith("json") and not old.startswith("error:") and not new.startswith("error:"):
        a, b = json.loads(old), json.loads(new)
        diffs = [f"{key}: {k}: {a[k]!r} -> {b.get(k, '<missing>')!r}" for k in a if a[k] != b.get(k, object())]
        added = [f"{key}: new key {k} = {b[k]!r}" for k in b if k not in a]
    else:
        a, b = old.splitlines(), new.splitlines()
        missing = [line for line in a if line not in b]
        diffs = [f"{key}: line gone or changed: {line!r}" for line in missing]
        added = [f"{key}: new line {line!r}" for line in b if line not in a]
    if not allow_new:
        diffs += added
    return diffs, added


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--base", required=True, type=Path, help="baseline folder (written with --write, else compared)")
    ap.add_argument("--code", type=Path, default=ROOT, help="code tree to run (default: this one)")
    ap.add_argument("--write", action="store_true", help="write the baseline instead of comparing")
    ap.add_argument("--models", type=Path, default=MODELS, help="parts folder (default: %(default)s)")
    ap.add_argument("--allow-new", action="store_true", help="new estimate lines / JSON keys are not differences")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--no-run", action="store_true", help="compare the outputs of the last run (BASE.new) again, without running")
    args = ap.parse_args(argv)
    if not args.models.is_dir():
        print(f"{args.models}: not found (../shared is absent); pass --models DIR", file=sys.stderr)
        return 2
    bindir = Path(sys.executable).parent
    exe = str(bindir / "stl2gcode") if (bindir / "stl2gcode").exists() else shutil.which("stl2gcode")
    base: Path = args.base
    out = base if args.write else base.parent / (base.name + ".new")
    if not args.write:
        if not (base / "estimates.json").exists():
            print(f"{base}: no baseline; run with --write first", file=sys.stderr)
            return 2
        if not args.no_run:
            shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True, exist_ok=True)

    jobs = slice_jobs(args.models)
    failures = []
    ext = sorted((base / "ext").glob("*.gcode"))
    if args.no_run:
        estimates = json.loads((out / "estimates.json").read_text())
    else:
        with ThreadPoolExecutor(args.workers) as pool:
            failures = [f for f in pool.map(lambda j: run_slice(exe, args.code, out, *j), jobs) if f]
        for f in failures:
            print(f)
        if args.write:
            make_external(base / "ext", args.models)
            ext = sorted((base / "ext").glob("*.gcode"))
        ours = sorted(out.glob("*/*.gcode"))
        estimates = run_estimates(sys.executable, args.code, ours, out)
        estimates.update({f"ext/{k}": v for k, v in run_estimates(sys.executable, args.code, ext, base / "ext").items()})
        (out / "estimates.json").write_text(json.dumps(estimates, indent=0, sort_keys=True))
    if args.write:
        print(f"wrote {len(jobs)} slices, {len(ext)} external G-codes, {len(estimates)} estimates to {base}")
        return 1 if failures else 0

    # the outputs name their own paths (summary "path", estimate "file" and first line): BASE.new → BASE
    def here(text: str) -> str:
        return text.replace(str(out), str(base))

    diffs, added = list(failures), []
    for key, _stl, _opts in jobs:
        for suffix in (".gcode", ".json"):
            a, b = base / f"{key}{suffix}", out / f"{key}{suffix}"
            if not b.exists() or a.read_bytes() != (b.read_bytes() if suffix == ".gcode" else here(b.read_text()).encode()):
                diffs.append(f"{key}{suffix}: differs")
    old = json.loads((base / "estimates.json").read_text())
    for key, text in old.items():
        if key not in estimates:
            diffs.append(f"{key}: estimate missing")
            continue
        d, a = compare_estimate(key, text, here(estimates[key]), args.allow_new)
        diffs += d
        added += a
    for line in added:
        print("added:", line)
    for line in diffs:
        print("DIFF:", line)
    print(f"{len(jobs)} G-code + summary files, {len(old)} estimates compared: "
          f"{'identical' if not diffs else f'{len(diffs)} differences'}{f', {len(added)} additions' if added else ''}")
    return 1 if diffs else 0


if __name__ == "__main__":
    sys.exit(main())
