"""A corpus of malformed and hostile inputs, each with the answer stl2gcode must give.

    python tests/malformed_corpus.py [FOLDER]          build the corpus in FOLDER (default: a temp folder),
                                                       run every case in this process, print a table and
                                                       the totals; exit 1 when any case fails
    python tests/malformed_corpus.py --subprocess …    the same through the real console scripts

Each case is a command line (`stl2gcode …` or `stl2gcode-postprocess …` with its SLIC3R_* environment),
the files it reads, the exit code and the fragment of the one stderr line it must give, and a time bound
(BOUND_S). A case fails on: another exit code or message, a traceback or more than one error line, an
internal error (exit 1), more than BOUND_S seconds (a hang is stopped at HANG_S), an input file changed
(an overwritten input), or an injection: a G-code written with a line break other than LF, or with a
command the input smuggled in (INJECTED).

`build(folder)` and `run_case(case)` are what tests/test_reliability.py uses.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
import signal
import struct
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

#: every bad input must be answered within this, s
BOUND_S = 5.0
#: a case still running after this is a hang and is stopped, s
HANG_S = 20.0
#: commands that hostile settings tried to slip into the G-code
INJECTED = ("M104 S999", "M109 S444", "G1 Z-5", "M140 S444")
#: line breaks other than LF
ODD_BREAKS = "\r\x0b\x0c\x1c\x1d\x1e\x85\u2028\u2029"
MK3S_INI = REPO / "tests" / "fixtures" / "prusaslicer_mk3s.ini"


@dataclass
class Case:
    name: str
    argv: list[str]
    code: int  # expected exit code
    message: str = ""  # fragment of the stderr line (errors), or of a warning line (successes)
    command: str = "stl2gcode"  # or "stl2gcode-postprocess"
    env: dict = field(default_factory=dict)  # SLIC3R_* settings for the post-processor
    inputs: tuple = ()  # files that must come out unchanged
    output: str | None = None  # the G-code it may write (checked for injections)
    fresh: dict = field(default_factory=dict)  # path -> file copied there before each run (PrusaSlicer's G-code)


@dataclass
class Result:
    case: Case
    code: int
    stderr: str
    seconds: float
    problems: list


# ---------------------------------------------------------------------------------------------
# the files


def box(size=(20.0, 20.0, 10.0)) -> np.ndarray:
    """(12, 3, 3) outward-wound triangles of an axis-aligned box."""
    x, y, z = size
    v = np.array([[0, 0, 0], [x, 0, 0], [x, y, 0], [0, y, 0], [0, 0, z], [x, 0, z], [x, y, z], [0, y, z]], float)
    f = [[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4],
         [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]]
    return v[np.array(f)]


def binary_stl(triangles: np.ndarray, header: bytes = b"stl2gcode corpus", count: int | None = None) -> bytes:
    record = np.dtype([("normal", "<f4", (3,)), ("vertices", "<f4", (3, 3)), ("attr", "<u2")])
    records = np.zeros(len(triangles), dtype=record)
    records["vertices"] = triangles
    n = len(triangles) if count is None else count
    return header[:80].ljust(80, b" ") + struct.pack("<I", n) + records.tobytes()


def ascii_stl(triangles: np.ndarray) -> str:
    lines = ["solid corpus"]
    for t in triangles:
        lines += ["facet normal 0 0 0", "outer loop"] + [f"vertex {p[0]:.6f} {p[1]:.6f} {p[2]:.6f}" for p in t]
        lines += ["endloop", "endfacet"]
    return "\n".join(lines + ["endsolid corpus"]) + "\n"


def _bracket() -> np.ndarray:
    from holeopt.mesh import parse_stl_bytes

    return parse_stl_bytes((REPO / "examples" / "bracket.stl").read_bytes())[0]


def _files(folder: Path) -> dict[str, bytes | None]:
    """name -> bytes (None: a folder)."""
    cube = box()
    good = binary_stl(cube)
    bracket = _bracket()
    nan = cube.copy()
    nan[3, 1, 2] = np.nan
    inf = cube.copy()
    inf[5, 0, 0] = np.inf
    degenerate_below = np.concatenate([cube, [[[5, 5, -5], [5, 5, -5], [6, 6, -5]]]])
    all_degenerate = np.zeros((4, 3, 3))
    all_degenerate[:, 1, 0], all_degenerate[:, 2, 0] = 1.0, 2.0
    sheet = np.array([[[0, 0, 0], [20, 0, 0], [20, 20, 0]], [[0, 0, 0], [20, 20, 0], [0, 20, 0]]], float)
    tilted = sheet @ np.array([[1, 0, 0], [0, 0.6, -0.8], [0, 0.8, 0.6]]).T
    ascii_cube = ascii_stl(cube)
    png = b"\x89PNG\r\n\x1a\n" + b"\x00\x00\x00\rIHDR" + bytes(200)
    zip_ = b"PK\x03\x04" + bytes(26) + b"3D/3dmodel.model" + bytes(120)
    return {
        "cube.stl": good,
        "empty.stl": b"",
        "truncated.stl": good[: len(good) - 77],
        "overcounted.stl": binary_stl(cube, count=40),
        "undercounted.stl": binary_stl(cube, count=6),  # the data holds 12: half a part would be read
        "huge-count.stl": binary_stl(cube, count=0xFFFFFFFF),
        "solid-header-trailing-byte.stl": binary_stl(cube, header=b"solid cube exported by a CAD tool") + b"\x00",
        "solid-header-exact.stl": binary_stl(cube, header=b"solid cube exported by a CAD tool"),
        "nan.stl": binary_stl(nan),
        "inf.stl": binary_stl(inf),
        "scale-1e30.stl": binary_stl(cube * 1e30),
        "scale-1e6.stl": binary_stl(cube * 1e6),
        "metres.stl": binary_stl(cube * 1e3),  # a 20 m "cube": mm read as µm
        "tiny-0.01mm.stl": binary_stl(cube * 5e-4),
        "degenerate-all.stl": binary_stl(all_degenerate),
        "degenerate-below.stl": binary_stl(degenerate_below),
        "single-triangle.stl": binary_stl(cube[:1]),
        "sheet.stl": binary_stl(sheet),
        "tilted-sheet.stl": binary_stl(tilted),
        "open.stl": binary_stl(cube[1:]),
        "inside-out.stl": binary_stl(cube[:, [0, 2, 1]]),
        "duplicated.stl": binary_stl(np.concatenate([bracket, bracket])),
        "bom.stl": b"\xef\xbb\xbf" + ascii_cube.encode(),
        "utf16.stl": ascii_cube.encode("utf-16"),
        "ascii-truncated.stl": ascii_cube[: len(ascii_cube) // 2].encode(),
        "ascii-words.stl": ascii_cube.replace("vertex 20.000000", "vertex twenty", 1).encode(),
        "text.stl": b"this is a README, not a mesh\n" * 4,
        "png.stl": png,
        "zip.stl": zip_,
        "folder.stl": None,
        # settings
        "inf.ini": b"temperature = inf\n",
        "nan.ini": b"perimeters = nan\n",
        "1e400.ini": b"first_layer_temperature = 1e400\n",
        "percent-no-base.ini": b"first_layer_height = 50%\n",
        "model-newline.ini": b"printer_model = MK3S\\nM104 S999\n",
        "model-u2028.ini": "printer_model = MK3S\u2028M104 S999\n".encode(),
        "notes-ff.ini": "printer_notes = a\x0ctemperature = 444\nprinter_model = MK3S\n".encode(),
        "latin1.toml": "[printer]\nname = \"Dr\xfccker\"\n".encode("latin-1"),
        "deep.toml": b"[printer]\nname = " + b"[" * 50_000 + b"]" * 50_000 + b"\n",
        "unclosed.toml": b"[printer]\nstart_gcode = '''\nG28\nM109 S{first_layer_temperature\nG1 Z5\n'''\n",
        "nested-template.toml": b"[printer]\nstart_gcode = '''\nG28\n{printer.end_gcode}\n'''\n",
        "name-u2028.toml": "[printer]\nname = \"MK3S\u2028M104 S999\"\n".encode(),
        "start-hot.toml": b"[printer]\nstart_gcode = '''\nG28\nM109 S444\n'''\n",
        "macro-local.toml": b"[printer]\nstart_gcode = '''\n{local a = 1}\nG28\n'''\n",
        # judgments and requirements
        "tfn-1e308.json": b"[[[1,1,1],[1e308,1e308,1e308]],[[1e-308,1e-308,1e-308],[1,1,1]]]",
        "not-reciprocal.json": b"[[[1,1,1],[4,5,6]],[[4,5,6],[1,1,1]]]",
        "deep.json": b"[" * 100_000 + b"]" * 100_000,
        "deep-requirements.toml": b"[holes.a]\nnear = " + b"[" * 50_000 + b"]" * 50_000 + b"\n",
        # PrusaSlicer's G-code as the post-processor gets it
        "prusaslicer.gcode": b"; generated by PrusaSlicer 2.5.0\nM107\n;TYPE:Custom\nG28 ; home\nG21 ; set units to millimeters\n"
                             b"G90 ; use absolute coordinates\nM83 ; use relative distances for extrusion\n;LAYER_CHANGE\n;Z:0.2\n"
                             b"G1 Z.2 F720\nG1 X10 Y10 E1\n;TYPE:Custom\nM84\n; filament used [mm] = 1.0\n",
    }


def build(folder: str | os.PathLike) -> list[Case]:
    """Write the corpus files into `folder` and return the cases."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for name, data in _files(folder).items():
        path = folder / name
        if data is None:
            path.mkdir(exist_ok=True)
        else:
            path.write_bytes(data)
    (folder / "summary-folder").mkdir(exist_ok=True)
    readonly = folder / "readonly.gcode"
    readonly.write_text("; an old G-code the user protected\n")
    readonly.chmod(0o444)
    link_target = folder / "link-target.gcode"
    link = folder / "link.gcode"
    if not link.is_symlink():
        link.symlink_to(link_target.name)

    def p(name: str) -> str:
        return str(folder / name)

    out = p("out.gcode")

    def stl(name: str, code: int, message: str, *extra: str) -> Case:
        return Case(name, [p(name), "-o", out, *extra], code, message, inputs=(p(name),), output=out)

    cases = [
        stl("empty.stl", 2, "file is empty"),
        stl("truncated.stl", 2, "binary STL header says 12 facets (684 bytes) but the file has 607 bytes"),
        stl("overcounted.stl", 2, "header says 40 facets (2084 bytes) but the file has 684 bytes"),
        stl("undercounted.stl", 2, "header says 6 facets (384 bytes) but the file has 684 bytes, 12 facets' worth"),
        stl("huge-count.stl", 2, "header says 4294967295 facets"),
        stl("solid-header-trailing-byte.stl", 2, "header says 12 facets (684 bytes) but the file has 685 bytes"),
        stl("solid-header-exact.stl", 0, ""),
        stl("nan.stl", 2, "NaN or infinite coordinates"),
        stl("inf.stl", 2, "NaN or infinite coordinates"),
        stl("scale-1e30.stl", 2, "more than 10 m; is the STL in other units than millimetres"),
        stl("scale-1e6.stl", 2, "more than 10 m"),
        stl("metres.stl", 2, "more than 10 m"),
        stl("tiny-0.01mm.stl", 2, "smaller than the 0.4 mm nozzle"),
        stl("degenerate-all.stl", 2, "all 4 facets are degenerate"),
        stl("degenerate-below.stl", 0, "1 degenerate facets (zero area) ignored"),
        stl("single-triangle.stl", 2, "every facet lies in one plane"),
        stl("sheet.stl", 2, "every facet lies in one plane"),
        stl("tilted-sheet.stl", 2, "every facet lies in one plane"),
        stl("open.stl", 0, "open boundary edges"),
        stl("inside-out.stl", 0, "inside out"),
        Case("duplicated.stl (analyze)", ["analyze", p("duplicated.stl")], 0, "", inputs=(p("duplicated.stl"),)),
        stl("bom.stl", 0, ""),
        stl("utf16.stl", 2, "UTF-16 text"),
        stl("ascii-truncated.stl", 2, "no 'endsolid' after the last facet"),
        stl("ascii-words.stl", 2, "not three numbers"),
        stl("text.stl", 2, "not an STL file (text"),
        stl("png.stl", 2, "it is a PNG image"),
        stl("zip.stl", 2, "it is a ZIP archive"),
        Case("folder.stl", [p("folder.stl"), "-o", out], 2, "is a folder", output=out),
        Case("missing.stl", [p("missing.stl"), "-o", out], 2, "no such file", output=out),
        Case("analyze 1e30", ["analyze", p("scale-1e30.stl")], 2, "more than 10 m", inputs=(p("scale-1e30.stl"),)),
        Case("export-3mf 1e6", ["export-3mf", p("scale-1e6.stl"), "-o", p("out.3mf")], 2, "more than 10 m",
             inputs=(p("scale-1e6.stl"),)),
        # arguments
        stl("cube.stl", 2, "--min-layer 0.001: a layer height must be at least 0.01", "--min-layer", "0.001"),
        stl("cube.stl", 2, "--layer-height 0.0001: a layer height", "--layers", "uniform", "--layer-height", "0.0001"),
        stl("cube.stl", 2, "--max-layer 5: a layer height must be", "--max-layer", "5"),
        stl("cube.stl", 2, "--first-layer 5: a layer height must be", "--first-layer", "5"),
        stl("cube.stl", 2, "--max-layer 0.45: layers thicker than 0.4 mm", "--max-layer", "0.45"),
        stl("cube.stl", 2, "print.extrusion_width must be at least 0.05", "--set", "print.extrusion_width=0.001"),
        stl("cube.stl", 2, "material.temperature must be at least 0 and at most 320", "--set", "material.temperature=999"),
        stl("cube.stl", 2, "at most 130 °C", "--set", "material.bed_temperature=200"),
        stl("cube.stl", 2, "speeds.travel must be at least 1 and at most 10000", "--set", "speeds.travel=1e12"),
        stl("cube.stl", 2, "speeds.perimeter must be at least 1", "--set", "speeds.perimeter=0.001"),
        stl("cube.stl", 2, "printer.filament_diameter must be at least 1", "--set", "printer.filament_diameter=1e-6"),
        stl("cube.stl", 2, "retraction.length must be at least 0 and at most 20", "--set", "retraction.length=1e9"),
        stl("cube.stl", 2, "printer.first_layer_height (0.35) must be at most 0.8", "--set", "printer.first_layer_height=0.35"),
        stl("cube.stl", 2, "print.brim_width must be at least 0 and at most 100", "--set", "print.brim_width=1e9"),
        stl("cube.stl", 2, "printer.name contains a line break (U+000A)", "--set", 'printer.name="MK3S\\nM104 S999"'),
        stl("cube.stl", 2, "material.name contains a line break (U+2028)", "--set", 'material.name="PLA\\u2028G1 Z-5"'),
        stl("cube.stl", 2, "material.name contains a line break (U+000B)", "--set", 'material.name="PLA\\u000bG1 Z-5"'),
        # outputs
        Case("-o is the input", [p("cube.stl"), "-o", p("cube.stl")], 2, "the output should be a .gcode file",
             inputs=(p("cube.stl"),)),
        Case("--summary is the input", [p("cube.stl"), "-o", out, "--summary", p("cube.stl")], 2,
             "is the input PART.stl", inputs=(p("cube.stl"),)),
        Case("--summary is -o", [p("cube.stl"), "-o", out, "--summary", out], 2, "is the same file as -o",
             inputs=(p("cube.stl"),)),
        Case("--json is the input", ["analyze", p("cube.stl"), "--json", p("cube.stl")], 2, "is the input",
             inputs=(p("cube.stl"),)),
        Case("--summary in a missing folder", [p("cube.stl"), "-o", out, "--summary", p("nowhere/s.json")], 2,
             "does not exist", inputs=(p("cube.stl"),)),
        Case("-o is a folder", [p("cube.stl"), "-o", p("summary-folder")], 2, "the output should be a .gcode file"),
        Case("-o is a .gcode folder", [p("cube.stl"), "-o", p("folder.stl")], 2, "the output should be a .gcode file"),
        Case("--summary is a folder", [p("cube.stl"), "-o", out, "--summary", p("summary-folder")], 2, "is a folder"),
        Case("-o is read-only", [p("cube.stl"), "-o", p("readonly.gcode")], 2, "read-only",
             inputs=(p("readonly.gcode"),)),
        Case("-o is a symlink", [p("cube.stl"), "-o", p("link.gcode")], 0, "", output=p("link-target.gcode")),
        # settings files
        stl("cube.stl", 2, "temperature = 'inf' is not a finite number", "--prusaslicer-config", p("inf.ini")),
        stl("cube.stl", 2, "perimeters = 'nan' is not a finite number", "--prusaslicer-config", p("nan.ini")),
        stl("cube.stl", 2, "first_layer_temperature = '1e400' is not a finite number", "--prusaslicer-config", p("1e400.ini")),
        stl("cube.stl", 2, "is a percentage of layer_height, which the .ini does not set", "--prusaslicer-config",
            p("percent-no-base.ini")),
        stl("cube.stl", 2, "printer.name contains a line break", "--prusaslicer-config", p("model-newline.ini")),
        stl("cube.stl", 2, "printer.name contains a line break (U+2028)", "--prusaslicer-config", p("model-u2028.ini")),
        stl("cube.stl", 0, "", "--prusaslicer-config", p("notes-ff.ini")),
        stl("cube.stl", 0, "", "--prusaslicer-config", str(MK3S_INI)),
        stl("cube.stl", 2, "not UTF-8 text", "--profile", p("latin1.toml")),
        stl("cube.stl", 2, "nested too deeply", "--profile", p("deep.toml")),
        stl("cube.stl", 2, "printer.start_gcode line 2: unclosed '{'", "--profile", p("unclosed.toml")),
        stl("cube.stl", 2, "{printer.end_gcode} cannot be used here", "--profile", p("nested-template.toml")),
        stl("cube.stl", 2, "printer.name contains a line break (U+2028)", "--profile", p("name-u2028.toml")),
        stl("cube.stl", 2, "sets the hotend to 444 °C, above the material's 215 °C", "--profile", p("start-hot.toml")),
        stl("cube.stl", 2, "variable declarations (local) are not supported", "--profile", p("macro-local.toml")),
        Case("weights 1e308", ["weights", p("tfn-1e308.json")], 2, "is outside the TFN scale"),
        Case("weights not reciprocal", ["weights", p("not-reciprocal.json")], 2, "break the reciprocal rule"),
        Case("weights 100000-deep", ["weights", p("deep.json")], 2, "nested too deeply"),
        stl("cube.stl", 2, "nested too deeply", "--requirements", p("deep-requirements.toml")),
        # the post-processor: its environment is PrusaSlicer's settings
        _pp("post-processor", folder, {}, 0, ""),
        _pp("post-processor: notes with U+2028", folder,
            {"SLIC3R_PRINTER_NOTES": "notes\u2028temperature = 444\u2028start_gcode = M109 S444"}, 0, ""),
        _pp("post-processor: notes with form feed", folder, {"SLIC3R_PRINTER_NOTES": "notes\x0ctemperature = 444"}, 0, ""),
        _pp("post-processor: model with an escaped newline", folder, {"SLIC3R_PRINTER_MODEL": "MK3S\\nM104 S999"}, 2,
            "line break"),
        _pp("post-processor: model with U+2028", folder, {"SLIC3R_PRINTER_MODEL": "MK3S\u2028G1 Z-5"}, 2, "line break"),
        _pp("post-processor: filament name with VT", folder, {"SLIC3R_FILAMENT_SETTINGS_ID": '"PLA\x0bM104 S999"'}, 2,
            "line break"),
        _pp("post-processor: start G-code with a raw CR", folder, {"SLIC3R_START_GCODE": "G28\rM109 S444"}, 2,
            "line break (U+000D)"),
        _pp("post-processor: tiny part", folder, {}, 2, "smaller than the", model="tiny-0.01mm.stl"),
        _pp("post-processor: part too large", folder, {}, 2, "more than 10 m", model="scale-1e6.stl"),
    ]
    return cases


def _pp(name: str, folder: Path, extra: dict, code: int, message: str, model: str = "cube.stl") -> Case:
    """A post-processor case: PrusaSlicer's MK3S settings (the fixture .ini) in the environment, plus `extra`."""
    env = {}
    for line in MK3S_INI.read_text().split("\n"):
        if " = " in line and not line.startswith("#"):
            key, value = line.split(" = ", 1)
            env["SLIC3R_" + key.upper()] = value
    env.update({"SLIC3R_PP_HOST": "File", "SLIC3R_PP_OUTPUT_NAME": "/sd/part.gcode"}, **extra)
    gcode = str(folder / f"pp-{hashlib.sha1(name.encode()).hexdigest()[:8]}.gcode")
    model_path = str(folder / model)
    return Case(name, ["--model", model_path, gcode], code, message, command="stl2gcode-postprocess", env=env,
                inputs=(model_path,) + ((gcode,) if code else ()), output=gcode if code == 0 else None,
                fresh={gcode: str(folder / "prusaslicer.gcode")})


# ---------------------------------------------------------------------------------------------
# running


def _digest(path: str) -> str | None:
    try:
        with open(path, "rb") as handle:
            return hashlib.sha256(handle.read()).hexdigest()
    except (OSError, IsADirectoryError):
        return None


class _Hang(BaseException):  # not an Exception: the CLI must not catch it as an internal error
    pass


def _alarm(signum, frame):
    raise _Hang()


def _in_process(case: Case) -> tuple[int, str]:
    from plugin.cli import main as cli_main
    from plugin.prusaslicer.postprocess import main as pp_main

    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        try:
            if case.command == "stl2gcode":
                code = cli_main(list(case.argv))
            else:
                code = pp_main(list(case.argv), environ=dict(case.env))
        except SystemExit as exc:  # argparse
            code = exc.code if isinstance(exc.code, int) else 2
        except _Hang:
            raise
        except BaseException as exc:  # noqa: BLE001 - a traceback is a failure of the case
            import traceback

            traceback.print_exc(file=err)
            code = -1
    return code, err.getvalue()


def _as_subprocess(case: Case) -> tuple[int, str]:
    exe = Path(sys.executable).parent / case.command
    argv = [str(exe)] if exe.exists() else [sys.executable, "-m",
                                              "plugin.cli" if case.command == "stl2gcode" else "plugin.prusaslicer.postprocess"]
    env = dict(os.environ, **case.env) if case.env else dict(os.environ)
    try:
        proc = subprocess.run([*argv, *case.argv], capture_output=True, text=True, timeout=HANG_S, env=env,
                              stdin=subprocess.DEVNULL, errors="replace")
    except subprocess.TimeoutExpired:
        raise _Hang() from None
    return proc.returncode, proc.stderr


def run_case(case: Case, subprocess_mode: bool = False) -> Result:
    """Run one case and list what is wrong with its answer (empty: the case passes)."""
    for path, source in case.fresh.items():
        Path(path).write_bytes(Path(source).read_bytes())
    before = {path: _digest(path) for path in case.inputs}
    if case.output and os.path.isfile(case.output) and case.output not in case.inputs and case.output not in case.fresh:
        os.unlink(case.output)
    problems: list[str] = []
    start = time.monotonic()
    previous = signal.signal(signal.SIGALRM, _alarm) if not subprocess_mode else None
    try:
        if not subprocess_mode:
            signal.setitimer(signal.ITIMER_REAL, HANG_S)
        code, stderr = (_as_subprocess if subprocess_mode else _in_process)(case)
    except _Hang:
        code, stderr = -2, ""
        problems.append(f"hang: no answer within {HANG_S:g} s")
    finally:
        if not subprocess_mode:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, previous)
    seconds = time.monotonic() - start
    lines = [line for line in stderr.splitlines() if line.strip()]
    errors = [line for line in lines if ": error: " in line or "internal error" in line]
    if code == 1 or any("internal error" in line for line in lines):
        problems.append("internal error")
    if "Traceback" in stderr:
        problems.append("traceback")
    if code != case.code and code not in (-2,):
        problems.append(f"exit {code}, expected {case.code}")
    if case.code != 0:
        if len(errors) != 1:
            problems.append(f"{len(errors)} error lines, expected 1")
        if case.message and not any(case.message in line for line in errors):
            problems.append(f"message lacks {case.message!r}")
    elif case.message and not any(case.message in line for line in lines):
        problems.append(f"no warning with {case.message!r}")
    if seconds > BOUND_S:
        problems.append(f"took {seconds:.1f} s (bound {BOUND_S:g} s)")
    for path, digest in before.items():
        if _digest(path) != digest:
            problems.append(f"input overwritten: {os.path.basename(path)}")
    if case.output and code == 0 and os.path.isfile(case.output):
        text = Path(case.output).read_text(encoding="utf-8", errors="replace")
        for line in text.split("\n"):
            if line.split(";", 1)[0].strip() in INJECTED:
                problems.append(f"injection: {line.strip()!r} in the G-code")
                break
        odd = sorted({f"U+{ord(ch):04X}" for ch in text if ch in ODD_BREAKS})
        if odd:
            problems.append(f"injection: line breaks {', '.join(odd)} in the G-code")
    return Result(case, code, stderr, seconds, problems)


def classify(results: list[Result]) -> dict[str, int]:
    """Totals the issue counts: hangs, internal errors, injections, overwritten inputs, failures."""
    def count(word: str) -> int:
        return sum(any(word in p for p in r.problems) for r in results)

    return {"cases": len(results), "failed": sum(bool(r.problems) for r in results), "hangs": count("hang"),
            "internal errors": count("internal error") + count("traceback"), "injections": count("injection"),
            "overwritten inputs": count("overwritten"), "over the time bound": count("took "),
            "worst answer s": round(max((r.seconds for r in results), default=0.0), 2)}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    subprocess_mode = "--subprocess" in argv
    argv = [a for a in argv if a != "--subprocess"]
    folder = Path(argv[0]) if argv else Path(tempfile.mkdtemp(prefix="stl2gcode-corpus-"))
    results = [run_case(case, subprocess_mode) for case in build(folder)]
    for r in results:
        first = next((l for l in r.stderr.splitlines() if ": error: " in l), "")
        print(f"{'FAIL' if r.problems else 'ok  '} {r.seconds:5.2f}s exit {r.code:>2}  {r.case.name:<40} "
              f"{'; '.join(r.problems) or first[:110]}")
    totals = classify(results)
    print(", ".join(f"{k}: {v}" for k, v in totals.items()))
    return 1 if totals["failed"] else 0


if __name__ == "__main__":
    sys.exit(main())
