"""Thin adapter to the `stl2gcode` command: find it, run it, read its JSON / G-code. No UM imports.

The plugin never imports stl2gcode's Python packages (Cura runs its own interpreter); it calls the
command line and reads files. Failures raise `Stl2GcodeError` with a one-line reason for a Cura
message.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import tempfile
from typing import Any, Mapping, Sequence

PLUGIN_DIR = os.path.dirname(os.path.abspath(__file__))
CONFIG_FILE = os.path.join(PLUGIN_DIR, "stl2gcode_config.json")
ENV_COMMAND = "STL2GCODE_COMMAND"


class Stl2GcodeError(Exception):
    """A reason to show the user (command missing, run failed, output unreadable)."""


def read_config(path: str = CONFIG_FILE) -> dict:
    """The install-time config ({"command": "/abs/stl2gcode", ...}); {} when absent or unreadable."""
    try:
        with open(path, encoding="utf-8") as f:
            data = json.load(f)
        return data if isinstance(data, dict) else {}
    except (OSError, ValueError):
        return {}


def candidate_commands(preference: str = "", config: Mapping[str, Any] | None = None,
                       environ: Mapping[str, str] | None = None) -> list[str]:
    """Where to look for stl2gcode, in order: the plugin preference, $STL2GCODE_COMMAND, the path
    recorded by `stl2gcode install-cura-plugin`, PATH, ~/.local/bin."""
    env = os.environ if environ is None else environ
    config = read_config() if config is None else config
    out = []
    for c in (preference, env.get(ENV_COMMAND, ""), str(config.get("command") or "")):
        if c:
            out.append(os.path.expanduser(c))
    found = shutil.which("stl2gcode", path=env.get("PATH", os.defpath))
    if found:
        out.append(found)
    out.append(os.path.join(os.path.expanduser("~"), ".local", "bin", "stl2gcode"))
    seen, unique = set(), []
    for c in out:
        if c not in seen:
            seen.add(c)
            unique.append(c)
    return unique


def find_command(preference: str = "", config=None, environ=None) -> str:
    """The first executable candidate, or Stl2GcodeError listing where it looked."""
    candidates = candidate_commands(preference, config, environ)
    for c in candidates:
        if os.path.isfile(c) and os.access(c, os.X_OK):
            return c
    raise Stl2GcodeError(
        "the stl2gcode command was not found (looked at: " + ", ".join(candidates) + "); install stl2gcode, "
        "run `stl2gcode install-cura-plugin` again, or choose it with Extensions > stl2gcode (hole-aware) > "
        "Set stl2gcode command"
    )


def _clean_env() -> dict:
    """Cura's environment minus what would make another Python pick up Cura's modules."""
    env = dict(os.environ)
    env["PYTHONIOENCODING"] = "utf-8"  # Cura may run with an ASCII locale; our reports print Ø, θ
    for k in ("PYTHONPATH", "PYTHONHOME", "QT_PLUGIN_PATH", "QML2_IMPORT_PATH", "LD_PRELOAD"):
        env.pop(k, None)
    return env


def run(command: str, args: Sequence[str], timeout: float = 600.0) -> subprocess.CompletedProcess:
    """Run `command args…`; Stl2GcodeError on a missing program, a timeout or a non-zero exit
    (the reason is the last line of stderr, which is stl2gcode's one-line error).

    stl2gcode runs in a process group of its own (a new session on POSIX), and on a timeout or any
    other way out of here the whole group is killed: its forked layer workers too, not only the
    direct child."""
    argv = [command, *args]
    group = {"start_new_session": True} if os.name == "posix" else \
        {"creationflags": getattr(subprocess, "CREATE_NEW_PROCESS_GROUP", 0)}
    try:
        proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=_clean_env(),
                                stdin=subprocess.DEVNULL, encoding="utf-8", errors="replace", **group)
    except FileNotFoundError:
        raise Stl2GcodeError(f"cannot run {command}: not found") from None
    except PermissionError:
        raise Stl2GcodeError(f"cannot run {command}: not executable") from None
    except OSError as exc:
        raise Stl2GcodeError(f"cannot run {command}: {exc}") from None
    try:
        stdout, stderr = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        kill_group(proc)
        raise Stl2GcodeError(f"stl2gcode did not finish within {timeout:.0f} s") from None
    except BaseException:
        kill_group(proc)
        raise
    if proc.returncode != 0:
        lines = [l for l in (stderr or "").strip().splitlines() if l.strip()]
        reason = lines[-1] if lines else f"exit status {proc.returncode}"
        raise Stl2GcodeError(f"stl2gcode failed: {reason}")
    return subprocess.CompletedProcess(argv, proc.returncode, stdout, stderr)


def kill_group(proc: subprocess.Popen) -> None:
    """Kill `proc` and every process of its group (its session on POSIX, its tree on Windows), then reap it."""
    if os.name == "posix":
        import signal

        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
    else:  # pragma: no cover - Windows
        subprocess.run(["taskkill", "/F", "/T", "/PID", str(proc.pid)], stdout=subprocess.DEVNULL,
                       stderr=subprocess.DEVNULL, check=False)
    try:
        proc.kill()
    except OSError:
        pass
    try:
        proc.communicate(timeout=10)
    except (subprocess.TimeoutExpired, ValueError, OSError):
        pass


def analyze(command: str, stl_path: str, extra_args: Sequence[str] = (), timeout: float = 600.0) -> dict:
    """`stl2gcode analyze STL --json OUT.json` → the parsed JSON document."""
    with tempfile.TemporaryDirectory(prefix="stl2gcode-cura-") as tmp:
        out = os.path.join(tmp, "analysis.json")
        run(command, ["analyze", stl_path, "--json", out, *extra_args], timeout)
        try:
            with open(out, encoding="utf-8") as f:
                doc = json.load(f)
        except (OSError, ValueError) as exc:
            raise Stl2GcodeError(f"stl2gcode analyze wrote no readable JSON: {exc}") from None
    if not isinstance(doc, dict) or "rotation" not in doc.get("orientation", {}):
        raise Stl2GcodeError("stl2gcode analyze JSON has no orientation.rotation (version mismatch?)")
    return doc


def slice_to_gcode(command: str, stl_path: str, out_path: str, printer_toml: str, material_toml: str,
                   overrides: Sequence[str] = (), extra_args: Sequence[str] = (), timeout: float = 1800.0) -> str:
    """Write the profiles to temp files, run `stl2gcode STL -o OUT --profile P --material M [--set …]`
    and return the G-code text."""
    with tempfile.TemporaryDirectory(prefix="stl2gcode-cura-") as tmp:
        p, m = os.path.join(tmp, "cura_printer.toml"), os.path.join(tmp, "cura_material.toml")
        with open(p, "w", encoding="utf-8") as f:
            f.write(printer_toml)
        with open(m, "w", encoding="utf-8") as f:
            f.write(material_toml)
        args = [stl_path, "-o", out_path, "--profile", p, "--material", m]
        for o in overrides:
            args += ["--set", o]
        run(command, [*args, *extra_args], timeout)
    try:
        with open(out_path, encoding="utf-8") as f:
            text = f.read()
    except OSError as exc:
        raise Stl2GcodeError(f"stl2gcode wrote no G-code: {exc}") from None
    if not text.strip():
        raise Stl2GcodeError("stl2gcode wrote an empty G-code file")
    return text


def gcode_to_cura_layers(gcode: str, note: str) -> list[str]:
    """Our G-code as the list Cura's G-code writers expect (first item the header), with `note`
    (comment lines) first. Split before each `;LAYER` comment line when there are any."""
    head = "".join(f";{l}\n" if not l.startswith(";") else l + "\n" for l in note.splitlines())
    chunks: list[str] = []
    current: list[str] = []
    for line in gcode.splitlines(keepends=True):
        if line.upper().startswith(";LAYER") and current:
            chunks.append("".join(current))
            current = []
        current.append(line)
    if current:
        chunks.append("".join(current))
    if not chunks:
        return [head]
    chunks[0] = head + chunks[0]
    if not chunks[-1].endswith("\n"):
        chunks[-1] += "\n"
    return chunks


def _f(v, digits=3) -> str:
    try:
        return f"{float(v):.{digits}f}"
    except (TypeError, ValueError):
        return "—"


def hole_report(doc: Mapping[str, Any]) -> str:
    """The "Hole report" text: holes, weights, WVE before/after, layer counts."""
    o = doc.get("orientation", {})
    layers = doc.get("layers", {})
    holes = doc.get("holes", [])
    lines = [f"{len(holes)} hole(s) found"]
    for h in holes:
        extra = " (counted with the rest)" if h.get("counted_as_rest") else ""
        if h.get("steps"):
            extra += ", with " + ", ".join(f"a Ø {_f(s.get('diameter'), 2)} × {_f(s.get('depth'), 2)} mm step" for s in h["steps"])
        if h.get("coverage_deg") is not None and h["coverage_deg"] < 355:
            extra += f", open ({_f(h['coverage_deg'], 0)}° of its circle)"
        lines.append(f"  {h.get('name', h.get('id'))}: Ø {_f(h.get('diameter'), 2)} mm, depth {_f(h.get('depth'), 2)} mm, "
                     f"axis {[round(float(a), 3) for a in h.get('axis', [])]}, weight {_f(h.get('weight'))}{extra}")
    lines.append(f"Orientation: θx = {_f(o.get('theta_x'), 2)}°, θy = {_f(o.get('theta_y'), 2)}° "
                 f"({o.get('search', '?')} search)")
    lines.append(f"WVE: {_f(o.get('wve_original'), 4)} as loaded → {_f(o.get('wve'), 4)} oriented")
    if o.get("reason"):
        lines.append(f"Why: {o['reason']}")
    lines.append(f"Layers: {layers.get('adaptive_count', '?')} hole-aware (d {layers.get('d_min', '?')}–"
                 f"{layers.get('d_max', '?')} mm) vs {layers.get('uniform_count', '?')} uniform at d_min")
    return "\n".join(lines)
