"""Shared helpers of the benchmarks in bench/: the parts, timed child processes, G-code metrics,
the machine description and markdown tables.

Nothing here is timed itself; `run_measured` times one child process (wall clock, and its peak
resident set from GNU time's %M, the maximum RSS of the command and the children it waited for).
"""

from __future__ import annotations

import datetime
import glob
import os
import platform
import re
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MODELS = "/work/shared/models"
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)


# --------------------------------------------------------------------------------------------------
# parts


@dataclass(frozen=True)
class PartFile:
    """A benchmark part on disk.

    kind: "fixture" (tests/fixtures/parts.py, CSG with known holes), "model" (/work/shared/models)
    or "large" (tests/fixtures/parts.py large_plate, ≥ 200 000 facets).
    """

    name: str
    path: str
    kind: str
    facets: int
    true_holes: int | None = None


#: a few fixtures and the smallest model, for --quick
QUICK_FIXTURES = ("plate_through_holes", "gearbox", "bracket")
QUICK_MODELS = ("endstop-block",)


def stl_facets(path: str) -> int:
    """Facet count of a binary STL (the uint32 after the 80-byte header); ASCII: count 'facet normal'."""
    with open(path, "rb") as handle:
        head = handle.read(84)
        size = os.fstat(handle.fileno()).st_size
    if len(head) == 84:
        count = int.from_bytes(head[80:84], "little")
        if 84 + 50 * count == size:
            return count
    with open(path, "rb") as handle:
        return handle.read().count(b"facet normal")


def build_parts(outdir: str, fixtures: bool = True, models: bool = True, large: bool = True,
                quick: bool = False, models_dir: str = MODELS, log=print) -> list[PartFile]:
    """Write the benchmark parts as binary STL files into `outdir` and list them.

    Fixtures are built with manifold3d (the [test] extra) and saved with holeopt.mesh.save_stl;
    the STL files of `models_dir` (.stl or .STL; /work/shared/models by default, its voron/ folder
    with --models) are used in place (skipped, with a note, when the folder is absent).
    """
    parts: list[PartFile] = []
    os.makedirs(outdir, exist_ok=True)
    if fixtures or large:
        try:
            from tests.fixtures import parts as fx
        except ImportError as exc:
            log(f"note: CSG fixtures skipped ({exc})")
            fixtures = large = False
    if fixtures:
        for name, builder in fx.all_parts().items():
            if quick and name not in QUICK_FIXTURES:
                continue
            part = builder()
            path = os.path.join(outdir, f"{name}.stl")
            fx.save_part(path, part)
            parts.append(PartFile(name, path, "fixture", len(part.triangles), len(part.holes)))
    if models:
        found = sorted(p for p in glob.glob(os.path.join(models_dir, "*")) if p.lower().endswith(".stl"))
        if not found:
            log(f"note: no models in {models_dir}; skipped")
        for path in found:
            name = os.path.splitext(os.path.basename(path))[0]
            if quick and name not in QUICK_MODELS:
                continue
            parts.append(PartFile(name, path, "model", stl_facets(path)))
    if large:
        cache = os.path.join(outdir, "large_plate.stl")
        part = fx.large_plate()
        fx.save_part(cache, part)
        parts.append(PartFile("large_plate", cache, "large", len(part.triangles), len(part.holes)))
    return parts


# --------------------------------------------------------------------------------------------------
# timed child processes


@dataclass
class Run:
    """One timed child process. wall_s: wall clock; rss_mb: peak resident set (MiB); rc: exit code;
    cpu_s: user + system CPU seconds of the child and its waited-for children (None without GNU time)."""

    wall_s: float
    rss_mb: float
    rc: int
    stdout: str
    stderr: str
    cpu_s: float | None = None

    def check(self, what: str) -> "Run":
        if self.rc != 0:
            tail = " | ".join((self.stderr or self.stdout).strip().splitlines()[-3:])
            raise RuntimeError(f"{what} failed (exit {self.rc}): {tail}")
        return self


TIME = "/usr/bin/time" if os.access("/usr/bin/time", os.X_OK) else None


def run_measured(cmd: list[str], env: dict | None = None, cwd: str | None = None, timeout: float = 3600.0) -> Run:
    """Run `cmd`; return its wall time and peak RSS.

    Peak RSS and CPU time come from GNU time (`/usr/bin/time -f "%M %U %S"`), which is a small process: on Linux a child's
    ru_maxrss starts at the RSS of the process that forked it (the high-water mark survives fork and
    exec), so os.wait4 from this Python process would report at least this process's own size. Without
    /usr/bin/time, getrusage(RUSAGE_CHILDREN) is used (an upper bound). The wall time is taken here, around the
    whole child (GNU time adds about a millisecond).

    stdout / stderr go to temp files (CuraEngine writes megabytes of settings to stderr), so no pipe
    can fill up and stall the child while it is being timed.
    """
    with tempfile.NamedTemporaryFile(prefix="rss_", suffix=".txt", delete=False) as rss_file:
        rss_path = rss_file.name
    try:
        full = [TIME, "-f", "%M %U %S", "-o", rss_path, *cmd] if TIME else list(cmd)
        with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
            start = time.perf_counter()
            proc = subprocess.Popen(full, stdout=out, stderr=err, env=env, cwd=cwd)
            # a blocking wait: Popen.wait(timeout=…) polls with sleeps of up to 50 ms, which would
            # quantise the wall times; the timeout is a timer that kills the child instead
            killer = threading.Timer(timeout, proc.kill)
            killer.start()
            try:
                proc.wait()
            finally:
                killer.cancel()
            wall = time.perf_counter() - start
            out.seek(0)
            err.seek(0)
            stdout = out.read().decode("utf-8", "replace")
            stderr = err.read().decode("utf-8", "replace")
        rss_kb = cpu = None
        if TIME:  # last line "%M %U %S" (a failing command adds "Command exited with non-zero status N" before it)
            with open(rss_path, encoding="utf-8", errors="replace") as handle:
                lines = [line.split() for line in handle if re.fullmatch(r"\d+ [\d.]+ [\d.]+", line.strip())]
            if lines:
                rss_kb, cpu = int(lines[-1][0]), float(lines[-1][1]) + float(lines[-1][2])
        else:
            rss_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
        return Run(wall, (rss_kb or 0) / 1024.0, proc.returncode, stdout, stderr, cpu)
    finally:
        os.unlink(rss_path)


def median(values):
    values = [v for v in values if v is not None]
    return statistics.median(values) if values else None


# --------------------------------------------------------------------------------------------------
# programs


def stl2gcode_exe() -> str:
    """Our CLI: the `stl2gcode` script beside this interpreter (the venv), else on PATH.

    Our modules are byte-compiled first, as a (non-editable) pip install would have done: with
    PYTHONDONTWRITEBYTECODE set, an editable install compiles them again in every command.
    """
    import compileall

    for package in ("holeopt", "gcodegen", "plugin", "twin"):
        compileall.compile_dir(os.path.join(ROOT, package), quiet=1)
    here = os.path.join(os.path.dirname(sys.executable), "stl2gcode")
    if os.path.exists(here):
        return here
    found = shutil.which("stl2gcode")
    if not found:
        raise SystemExit("stl2gcode is not installed: run `make venv` (or pip install -e .)")
    return found


def program_version(cmd: list[str], pattern: str) -> str | None:
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired):
        return None
    match = re.search(pattern, proc.stdout + proc.stderr)
    return match.group(1) if match else None


# --------------------------------------------------------------------------------------------------
# G-code metrics

_E = re.compile(r"\bE(-?\d*\.?\d+)")
_XY = re.compile(r"\b[XY]-?\d")


@dataclass
class GcodeStats:
    """layers: layer markers (;LAYER_CHANGE for PrusaSlicer and us, ;LAYER:n for Cura);
    filament_mm: filament pushed by extruding moves (G1 with X/Y and a positive E step) from the
    first layer marker on, so purge lines of the start G-code and retract / unretract pairs do not
    count; reported_mm: the file's own figure ('; filament used [mm] =', Cura: None here)."""

    layers: int
    filament_mm: float
    reported_mm: float | None = None
    max_z: float | None = None


def gcode_stats(path: str) -> GcodeStats:
    relative = False
    e_pos = 0.0
    filament = 0.0
    started = False
    layers_prusa = layers_cura = 0
    reported = None
    max_z = None
    z_re = re.compile(r"\bZ(-?\d*\.?\d+)")
    with open(path, "r", encoding="utf-8", errors="replace") as handle:
        for line in handle:
            if line.startswith(";"):
                if line.startswith(";LAYER_CHANGE"):
                    layers_prusa += 1
                    started = True
                elif line.startswith(";LAYER:"):
                    layers_cura += 1
                    started = True
                elif line.startswith("; filament used [mm] ="):
                    try:
                        reported = float(line.split("=", 1)[1])
                    except ValueError:
                        pass
                continue
            code = line.split(";", 1)[0].strip()
            if not code:
                continue
            word = code.split(None, 1)[0]
            if word in ("G1", "G0"):
                if started and "Z" in code:
                    mz = z_re.search(code)
                    if mz:
                        z = float(mz.group(1))
                        max_z = z if max_z is None else max(max_z, z)
                m = _E.search(code)
                if not m:
                    continue
                value = float(m.group(1))
                step = value if relative else value - e_pos
                if not relative:
                    e_pos = value
                if started and step > 0 and _XY.search(code):
                    filament += step
            elif word == "G92":
                m = _E.search(code)
                if m:
                    e_pos = float(m.group(1))
            elif word == "M82":
                relative = False
            elif word == "M83":
                relative = True
    layers = layers_prusa if layers_prusa else layers_cura
    return GcodeStats(layers, filament, reported, max_z)


# --------------------------------------------------------------------------------------------------
# machine and tables


def machine_info() -> dict:
    cpu = None
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as handle:
            for line in handle:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        load = os.getloadavg()
    except OSError:
        load = None
    mem = None
    try:
        with open("/proc/meminfo", encoding="utf-8") as handle:
            for line in handle:
                if line.startswith("MemTotal"):
                    mem = int(line.split()[1]) / 1024 / 1024
                    break
    except OSError:
        pass
    return {
        "date": datetime.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z"),
        "nproc": os.cpu_count(),
        "cpu": cpu,
        "mem_gib": round(mem, 1) if mem else None,
        "loadavg": tuple(round(v, 2) for v in load) if load else None,
        "python": platform.python_version(),
    }


def load_note() -> str:
    try:
        one, five, fifteen = os.getloadavg()
    except OSError:
        return "load average unknown"
    return f"load average {one:.2f} / {five:.2f} / {fifteen:.2f} (1 / 5 / 15 min) on {os.cpu_count()} cores"


def fmt(value, digits: int = 2, suffix: str = "") -> str:
    if value is None:
        return "–"
    if isinstance(value, str):
        return value
    return f"{value:.{digits}f}{suffix}"


def markdown_table(headers: list[str], rows: list[list], align: str | None = None) -> str:
    """A GitHub markdown table; `align` one char per column, 'l' or 'r' (default: first l, rest r)."""
    align = align or ("l" + "r" * (len(headers) - 1))
    sep = ["---" if a == "l" else "---:" for a in align]
    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join(sep) + "|"]
    for row in rows:
        lines.append("| " + " | ".join(str(c) for c in row) + " |")
    return "\n".join(lines)


def report(result: dict, tables, json_path: str | None) -> int:
    """Write the raw `result` as JSON (when asked) and print its markdown tables; the scripts' exit code."""
    import json

    if json_path:
        with open(json_path, "w", encoding="utf-8") as handle:
            json.dump(result, handle, indent=1)
    print()
    print(tables(result))
    return 0
