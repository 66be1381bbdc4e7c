"""Issue 12, reliability: the malformed-input corpus, fuzzing of the readers, signals, injections, outputs.

The corpus (tests/malformed_corpus.py) runs in this process: every case must give its exit code and
one-line message within BOUND_S seconds, with no traceback, no internal error, no changed input and no
injected G-code. Fuzzing: whatever the bytes, the STL, TOML profile, .ini, requirements and template
readers answer with a result or a UserError, nothing else.
"""

from __future__ import annotations

import errno
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcodegen.profile import LINE_BREAKS, SCHEMA, TEMPLATE_KEYS, load_profile, read_prusaslicer_ini, toml_literal
from holeopt.errors import UserError
from tests import malformed_corpus as corpus
from tests.conftest import MODELS

REPO = Path(__file__).resolve().parents[1]
FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                     HealthCheck.too_slow])


# ---------------------------------------------------------------------------------------------
# the corpus


@pytest.fixture(scope="module")
def corpus_cases(tmp_path_factory):
    folder = tmp_path_factory.mktemp("corpus")
    return folder, corpus.build(folder)


def test_every_bad_input_gets_its_one_line_answer_in_time(corpus_cases):
    _, cases = corpus_cases
    results = [corpus.run_case(case) for case in cases]
    failed = [f"{r.case.name}: {'; '.join(r.problems)} | {r.stderr.strip()[-300:]}" for r in results if r.problems]
    assert not failed, "\n".join(failed)
    totals = corpus.classify(results)
    assert totals["hangs"] == totals["internal errors"] == totals["injections"] == totals["overwritten inputs"] == 0
    assert totals["worst answer s"] < corpus.BOUND_S


@pytest.mark.parametrize("name", ["truncated.stl", "post-processor: notes with U+2028", "weights 100000-deep"])
def test_corpus_cases_through_the_console_scripts(corpus_cases, name):
    _, cases = corpus_cases
    case = next(c for c in cases if c.name == name)
    result = corpus.run_case(case, subprocess_mode=True)
    assert not result.problems, (result.problems, result.stderr)


# ---------------------------------------------------------------------------------------------
# fuzzing the readers: a result or a UserError, nothing else


def _quietly(call, *args):
    try:
        return call(*args)
    except UserError as exc:
        assert "\n" not in str(exc)
        return None


GOOD = corpus.binary_stl(corpus.box())


def _mutated(data: bytes, edits: list[tuple[int, int]], cut: int | None) -> bytes:
    b = bytearray(data)
    for pos, value in edits:
        b[pos % len(b)] = value
    return bytes(b[:cut] if cut is not None else b)


@FUZZ
@given(st.one_of(
    st.binary(max_size=600),
    st.builds(_mutated, st.just(GOOD), st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 255)), max_size=8),
              st.one_of(st.none(), st.integers(0, len(GOOD) + 10))),
    st.builds(lambda words: ("solid x\n" + " ".join(words)).encode(),
              st.lists(st.sampled_from(["facet", "normal", "outer", "loop", "vertex", "endloop", "endfacet", "endsolid",
                                        "0", "1", "-2.5", "1e400", "nan", "x", "\u2028", "\x00"]), max_size=60)),
))
def test_fuzzed_stl_bytes_give_a_mesh_or_a_user_error(data):
    from holeopt.mesh import mesh_from_triangles, parse_stl_bytes

    parsed = _quietly(parse_stl_bytes, data, "fuzz.stl")
    if parsed is not None:
        _quietly(mesh_from_triangles, parsed[0], "fuzz.stl", parsed[1])


_VALUES = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**20, 10**20), st.booleans(),
    st.lists(st.sampled_from(list("abc {}[];\\\"'") + list(LINE_BREAKS) + ["M104 S999", "\u00e9"]), max_size=12).map("".join),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=5),
)
_KEYS = [(s, k) for s, keys in SCHEMA.items() for k in keys] + [("printer", "no_such_key"), ("nosection", "x")]


@FUZZ
@given(st.one_of(
    st.text(max_size=200),
    st.lists(st.tuples(st.sampled_from(_KEYS), _VALUES), max_size=6).map(
        lambda items: "\n".join(f"[{s}]\n{k} = {_toml(v)}" for (s, k), v in items)),
))
def test_fuzzed_toml_profiles_give_a_profile_or_a_user_error(tmp_path, text):
    path = tmp_path / "fuzz.toml"
    path.write_text(text, encoding="utf-8")
    profile = _quietly(load_profile, str(path), "pla")
    if profile is not None:
        for key in ("printer.name", "material.name", "printer.start_gcode", "printer.end_gcode"):
            value = profile.get(key)
            allowed = "\n" if key in TEMPLATE_KEYS else ""
            assert not any(ch in LINE_BREAKS and ch not in allowed for ch in value), (key, value)


def _toml(value) -> str:
    try:
        return toml_literal(value)
    except TypeError:
        return '"x"'


_INI_KEYS = ["temperature", "first_layer_temperature", "bed_temperature", "first_layer_height", "layer_height",
             "nozzle_diameter", "perimeters", "bed_shape", "printer_model", "printer_notes", "start_gcode",
             "end_gcode", "fill_density", "external_perimeter_speed", "perimeter_speed", "gcode_flavor",
             "retract_length", "max_layer_height", "machine_max_feedrate_x"]


@FUZZ
@given(st.lists(st.tuples(st.sampled_from(_INI_KEYS), st.lists(
    st.sampled_from(list("0123456789.,%-e xinfa{}[]\\\"") + list(LINE_BREAKS) + ["[printer_model]", "{if ", "}"]),
    max_size=20).map("".join)), max_size=8))
def test_fuzzed_prusaslicer_ini_gives_settings_or_a_user_error(tmp_path, lines):
    path = tmp_path / "fuzz.ini"
    path.write_text("".join(f"{k} = {v}\n" for k, v in lines), encoding="utf-8")
    if _quietly(read_prusaslicer_ini, str(path)) is not None:
        _quietly(load_profile, "prusa_mk3s", "pla", (), str(path))


@FUZZ
@given(st.one_of(
    st.text(max_size=200),
    st.builds(
        lambda near, matrix, pairs: f"[holes.a]\nnear = {_toml(near)}\n[holes.b]\nnear = [1, 2, 3]\n"
                                    + (f"[judgments]\norder = [\"a\", \"b\"]\nmatrix = {matrix}\n" if matrix else "")
                                    + (f"[judgments]\npairs = {_toml(pairs)}\n" if pairs and not matrix else ""),
        st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=4),
        st.one_of(st.none(), st.lists(st.lists(st.lists(st.floats(0.05, 20), min_size=3, max_size=3), min_size=1,
                                               max_size=3), min_size=1, max_size=3).map(str)),
        st.lists(st.sampled_from(["a > b: essential", "a = b", "b > a: M3", "a > a", "a ? b", "c > a: M2"]), max_size=3),
    ),
))
def test_fuzzed_requirements_give_requirements_or_a_user_error(tmp_path, text):
    from holeopt.requirements import load_requirements

    path = tmp_path / "req.toml"
    path.write_text(text, encoding="utf-8")
    _quietly(load_requirements, str(path))


_TEMPLATE_PARTS = ["G28\n", "M104 S", "{", "}", "{{", "}}", "{temperature}", "{if ", "{else}", "{endif}", "{elsif ",
                   "max_layer_z", " > ", " + ", "1", "0.5", '"s"', "=~ /a.*/", "(", ")", "min(", ",", "printer_name",
                   "{printer.end_gcode}", "\n", "\u2028", "[", "]", "local ", " = ", ";", "/", "0"]


@FUZZ
@given(st.lists(st.sampled_from(_TEMPLATE_PARTS), max_size=25).map("".join))
def test_fuzzed_templates_render_or_give_a_user_error(text):
    from gcodegen.writer import placeholder_variables, substitute_placeholders

    profile = load_profile("prusa_mk3s", "pla")
    out = _quietly(substitute_placeholders, text, placeholder_variables(profile, {"max_layer_z": 12.5}), "fuzz")
    if out is not None:  # an odd line break only where the template's own text has one (the schema refuses those)
        assert {ch for ch in out if ch in LINE_BREAKS and ch != "\n"} <= set(text)


# ---------------------------------------------------------------------------------------------
# signals: workers never outlive the command; Ctrl-C is one line


def _children(pid: int) -> list[int]:
    out = []
    for task in os.listdir(f"/proc/{pid}/task"):
        try:
            out += [int(x) for x in Path(f"/proc/{pid}/task/{task}/children").read_text().split()]
        except OSError:
            pass
    return out


def _alive(pid: int) -> bool:
    try:
        return "State:\tZ" not in Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False


def _busy_slice(tmp_path):
    """stl2gcode with 2 layer workers on a part that keeps them busy for many seconds; (process, workers)."""
    part = MODELS / "x-end-idler.stl"
    if not part.exists() or not Path("/proc/self/task").exists():
        pytest.skip("needs ../shared/models and Linux /proc")
    exe = Path(sys.executable).parent / "stl2gcode"
    argv = [str(exe)] if exe.exists() else [sys.executable, "-m", "plugin.cli"]
    proc = subprocess.Popen([*argv, str(part), "-o", str(tmp_path / "busy.gcode"), "--jobs", "2", "--layers", "uniform",
                             "--layer-height", "0.03", "--min-layer", "0.03"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, start_new_session=True, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and len(_children(proc.pid)) < 2 and proc.poll() is None:
        time.sleep(0.05)
    workers = _children(proc.pid)
    if len(workers) < 2:
        proc.kill()
        pytest.fail(f"no layer workers appeared: {proc.communicate()[1][-500:]}")
    return proc, workers


def _gone(workers: list[int], within: float = 5.0) -> list[int]:
    deadline = time.monotonic() + within
    while time.monotonic() < deadline and any(_alive(w) for w in workers):
        time.sleep(0.05)
    return [w for w in workers if _alive(w)]


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_workers_die_with_their_parent(tmp_path, sig):
    proc, workers = _busy_slice(tmp_path)
    try:
        os.kill(proc.pid, sig)
        proc.wait(10)
        assert _gone(workers) == [], "workers outlived their parent"
    finally:
        for w in workers:
            if _alive(w):
                os.kill(w, signal.SIGKILL)


def test_ctrl_c_is_one_line_and_takes_the_workers(tmp_path):
    proc, workers = _busy_slice(tmp_path)
    os.killpg(proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C does: the whole foreground group
    _, err = proc.communicate(timeout=20)
    assert proc.returncode == 130
    assert err.strip().splitlines() == ["stl2gcode: interrupted"]
    assert _gone(workers) == []


def test_cura_runner_kills_the_whole_group_on_a_timeout(tmp_path):
    sys.path.insert(0, str(REPO / "plugin" / "cura" / "StlToGcodeHoles"))
    try:
        import runner
    finally:
        sys.path.pop(0)
    pidfile = tmp_path / "child.pid"
    script = tmp_path / "slow-stl2gcode"
    script.write_text(f"#!/bin/sh\nsleep 300 &\necho $! > {pidfile}\nwait\n")
    script.chmod(0o755)
    start = time.monotonic()
    with pytest.raises(runner.Stl2GcodeError, match="did not finish within 1 s"):
        runner.run(str(script), [], timeout=1)
    assert time.monotonic() - start < 8
    child = int(pidfile.read_text())
    assert _gone([child]) == [], "the grandchild (a layer worker's stand-in) survived the timeout"


# ---------------------------------------------------------------------------------------------
# injection: no value carries a line break into the G-code or a settings file

_STRING_KEYS = [f"{s}.{k}" for s, keys in SCHEMA.items() for k, spec in keys.items() if spec[0] == "str"]


@pytest.mark.parametrize("key", _STRING_KEYS)
@pytest.mark.parametrize("brk", list(LINE_BREAKS))
def test_no_setting_takes_a_line_break(key, brk):
    value = f"x{brk}M104 S999"
    if key in TEMPLATE_KEYS and brk == "\n":
        return  # a template's own lines
    with pytest.raises(UserError, match=f"{key} contains a line break"):
        load_profile("prusa_mk3s", "pla", [f"{key}={toml_literal(value)}"])


@pytest.mark.parametrize("placeholder", ["printer_name", "material_name", "flavor", "printer.name", "print.seam"])
def test_a_value_with_a_line_break_is_refused_when_rendered(placeholder):
    """Even a profile that bypassed the schema cannot put a line break through a placeholder."""
    from gcodegen.writer import placeholder_variables, substitute_placeholders

    values = placeholder_variables(load_profile("prusa_mk3s", "pla"))
    values[placeholder] = "MK3S\u2028M104 S999"
    with pytest.raises(UserError, match="holds a line break"):
        substitute_placeholders(f"M117 {{{placeholder}}}", values, "printer.start_gcode")


@pytest.mark.parametrize("variable", ["SLIC3R_PRINTER_NOTES", "SLIC3R_FILAMENT_NOTES", "SLIC3R_PRINT_SETTINGS_ID",
                                      "SLIC3R_PRINTER_MODEL", "SLIC3R_PRINTER_SETTINGS_ID", "SLIC3R_FILAMENT_SETTINGS_ID"])
@pytest.mark.parametrize("brk", ["\\n", "\r", "\x0b", "\x0c", "\x85", "\u2028", "\u2029"])
def test_post_processor_environment_cannot_inject(variable, brk):
    from gcodegen.writer import placeholder_variables, substitute_placeholders
    from plugin.prusaslicer import postprocess

    env = corpus._pp("env", Path("/nonexistent"), {}, 0, "").env
    env[variable] = f"name{brk}temperature = 444{brk}M109 S444"
    try:
        profile, _, _ = postprocess.profile_from_environment(env, None, None)
        start = substitute_placeholders(profile.printer.start_gcode, placeholder_variables(profile, {"max_layer_z": 10.0}),
                                        "printer.start_gcode")
    except UserError:
        return  # refused: fine
    assert profile.material.temperature == 215.0
    assert "M109 S444" not in start.split("\n") and not any(ch in start for ch in LINE_BREAKS if ch != "\n")
    assert not any(ch in profile.printer.name + profile.material.name for ch in LINE_BREAKS)


def test_settings_files_we_write_carry_no_odd_line_break(tmp_path):
    from plugin.prusaslicer.threemf import format_print_config, prusaslicer_config

    profile = load_profile("prusa_mk3s", "pla", [f"material.name={toml_literal('PLA é')}"])
    text = format_print_config(prusaslicer_config(profile, 0.2, 0.2, 0.07, 0.25), "test") + profile.as_toml()
    assert not any(ch in text for ch in LINE_BREAKS if ch != "\n")
    from gcodegen.profile import _basic_string

    assert _basic_string("a\u2028b\x85c\u2029") == '"a\\u2028b\\u0085c\\u2029"'


# ---------------------------------------------------------------------------------------------
# templates: PrusaSlicer's stock MK3S start and end G-code evaluate; the rest is refused clearly


def test_stock_mk3s_templates_evaluate_as_prusaslicer_does(tmp_path):
    from plugin.cli import main

    stl = tmp_path / "cube.stl"
    stl.write_bytes(GOOD)
    out = tmp_path / "cube.gcode"
    assert main([str(stl), "-o", str(out), "--prusaslicer-config", str(corpus.MK3S_INI)]) == 0
    lines = out.read_text().split("\n")
    start = lines[lines.index(";TYPE:Custom") + 1:]
    # PrusaSlicer 2.5's expansion of the same template for its print of this part, blank lines aside; the
    # G80 area and the lifts are our print's (its footprint and top), not PrusaSlicer's
    expected = ['M862.3 P "MK3S" ; printer model check', "M862.1 P0.4 ; nozzle diameter check",
                "M115 U3.14.1 ; tell printer latest fw version", "G90 ; use absolute coordinates",
                "M83 ; extruder relative mode", "M104 S215 ; set extruder temp", "M140 S60 ; set bed temp",
                "M190 S60 ; wait for bed temp", "M109 S215 ; wait for extruder temp",
                "G28 W ; home all without mesh bed level"]
    assert start[: len(expected)] == expected
    assert start[len(expected)].startswith("G80 X") and " W" in start[len(expected)]
    assert start[len(expected) + 1 : len(expected) + 7] == [
        "G1 Z0.2 F720", "G1 Y-3 F1000 ; go outside print area", "G92 E0", "G1 X60 E9 F1000 ; intro line",
        "G1 X100 E12.5 F1000 ; intro line", "G92 E0"]
    assert "M221 S95" in start and "M907 E430 ; set extruder motor current" in start  # layer_height, QUALITY @MK3
    end = lines[len(lines) - 1 - lines[::-1].index(";TYPE:Custom") + 1:]
    assert end[:3] == ["G1 Z11 F720 ; Move print head up", "G1 X0 Y200 F3600 ; park",
                       "G1 Z59 F720 ; Move print head further up"]  # our top is 10 mm
    assert "M907 E538 ; reset extruder motor current" in end and "; max_layer_z = 10" in end
    assert not any("{" in l or "[" in l.split(";")[0] for l in lines if not l.startswith(";"))


@pytest.mark.parametrize("template, message", [
    ("M109 S{first_layer_temperature", "line 1: unclosed '{'"),
    ("G28\nM117 done }", "line 2: '}' without its '{'"),
    ("{printer.end_gcode}", "{printer.end_gcode} cannot be used here"),
    ("{if max_layer_z > 1}G1{else}", "{if} without its {endif}"),
    ("{local z = max_layer_z}", "variable declarations (local)"),
    ("{repeat(3, 1)}", "repeat()"),
    ("{digits(max_layer_z, 2)}", "the digits() function"),
    ("{max_layer_z; layer_count}", "several statements"),
    ("{max_layer_z / 0}", "division by zero"),
    ("{if printer_name > 3}x{endif}", "cannot compare"),
    ("G1 Z{max_layer_zz}", "unknown placeholder {max_layer_zz}; did you mean {max_layer_z}"),
])
def test_bad_templates_are_one_line_errors(template, message):
    from gcodegen.writer import placeholder_variables, substitute_placeholders

    values = placeholder_variables(load_profile("prusa_mk3s", "pla"), {"max_layer_z": 10.0, "layer_count": 50})
    with pytest.raises(UserError, match=None) as info:
        substitute_placeholders(template, values, "printer.start_gcode")
    assert message in str(info.value) and "\n" not in str(info.value)


def test_an_unclosed_brace_no_longer_fools_the_heating_check():
    from gcodegen.pipeline import make_gcode  # noqa: F401 - the writer path the CLI takes
    from gcodegen.writer import write_gcode
    from tests.test_writer import OFFSET, square_layers

    profile = load_profile("prusa_mk3s", "pla", ['printer.start_gcode="G28\\nM109 S{first_layer_temperature\\n"'])
    with pytest.raises(UserError, match="unclosed"):
        write_gcode(square_layers([0.2]), profile, OFFSET)


def test_macro_arithmetic_and_conditions():
    from gcodegen.macros import render

    v = {"max_layer_z": 12.35, "max_height": 210.0, "layer_count": 40, "name": "MK3S", "bed": (250.0, 210.0)}
    assert render("G1 Z{min(max_layer_z + 1, max_height)}", v) == "G1 Z13.35"
    assert render("a\n{if layer_count > 50}\nT\n{elsif layer_count > 30}\nM\n{else}\nS\n{endif}\nb", v) == "a\nM\nb"
    assert render('{if name =~ /.*K3.*/ and !(layer_count < 10)}y{else}n{endif} {7 / 2} {7.0 / 2} {bed[1]}', v) == "y 3 3.5 210"
    assert render("{{literal}} {layer_count % 7} {int(2.7)} {round(2.5)} {name + \"!\"}", v) == "{literal} 5 2 3 MK3S!"


# ---------------------------------------------------------------------------------------------
# the post-processor's fallback to PrusaSlicer's own expansion


PS_GCODE = ("; generated by PrusaSlicer 2.5.0\nM107\nM104 S215\n;TYPE:Custom\nG28 ; home\nM109 S215 ; set temperature and "
            "wait for it to be reached\nG21 ; set units to millimeters\nG90 ; use absolute coordinates\n"
            "M83 ; use relative distances for extrusion\n;LAYER_CHANGE\n;Z:0.2\nG1 Z.2\n;Z:{top}\nG1 Z{top}\nM107\n"
            ";TYPE:Custom\n; Filament-specific end gcode\nG1 Z{lift} ; PrusaSlicer's lift\nM84\n"
            "; filament used [mm] = 1.0\n")


def test_prusaslicer_blocks_are_found():
    from plugin.prusaslicer.postprocess import prusaslicer_blocks

    blocks = prusaslicer_blocks(PS_GCODE.format(top=10.0, lift=11.0))
    assert blocks["start_gcode"] == "G28 ; home"  # PrusaSlicer's own M109 after it is not the template's
    assert blocks["end_gcode"] == "; Filament-specific end gcode\nG1 Z11.0 ; PrusaSlicer's lift\nM84"
    assert blocks["height"] == 10.0
    assert prusaslicer_blocks("G1 X1\n") == {}


@pytest.mark.parametrize("their_top, ok", [(30.0, True), (3.0, False)])
def test_unevaluable_end_gcode_falls_back_only_when_our_print_is_not_taller(tmp_path, capsys, their_top, ok):
    from plugin.prusaslicer import postprocess

    stl = tmp_path / "cube.stl"
    stl.write_bytes(GOOD)  # 10 mm tall
    gcode = tmp_path / "part.gcode"
    original = PS_GCODE.format(top=their_top, lift=their_top + 1)
    gcode.write_text(original)
    env = corpus._pp("env", tmp_path, {}, 0, "").env
    env["SLIC3R_END_GCODE"] = "{local lift = max_layer_z + 1}G1 Z{lift}\\nM84"
    code = postprocess.main(["--model", str(stl), str(gcode)], environ=env)
    err = capsys.readouterr().err
    if ok:
        assert code == 0 and "PrusaSlicer's own expansion of end_gcode is used" in err
        text = gcode.read_text()
        assert f"G1 Z{their_top + 1} ; PrusaSlicer's lift" in text and text.startswith("; generated by stl2gcode")
    else:
        assert code == 2 and "expanded for a print 3 mm tall, but ours is 10 mm" in err
        assert gcode.read_text() == original


def test_post_processor_refuses_binary_gcode(tmp_path, capsys):
    from plugin.prusaslicer import postprocess

    stl = tmp_path / "cube.stl"
    stl.write_bytes(GOOD)
    gcode = tmp_path / "part.bgcode"
    gcode.write_bytes(b"GCDE\x01\x00\x00\x00" + bytes(40))
    assert postprocess.main(["--model", str(stl), str(gcode)], environ=corpus._pp("env", tmp_path, {}, 0, "").env) == 2
    assert "binary G-code" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------
# outputs


def test_a_full_disk_is_a_one_line_error_and_the_old_file_stays(tmp_path, monkeypatch):
    from holeopt import fileio

    target = tmp_path / "part.gcode"
    target.write_text("old\n")
    real_fdopen = os.fdopen

    class Full:
        def __init__(self, handle):
            self.handle = handle

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.handle.close()

        def write(self, text):
            raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(fileio.os, "fdopen", lambda *a, **k: Full(real_fdopen(*a, **k)))
    with pytest.raises(UserError, match="No space left on device; the disk is full") as info:
        fileio.atomic_write_text(target, "new\n")
    assert "\n" not in str(info.value)
    assert target.read_text() == "old\n" and [p.name for p in tmp_path.iterdir()] == ["part.gcode"]


def test_a_symlinked_output_stays_a_symlink(tmp_path):
    from holeopt.fileio import atomic_write_text

    (tmp_path / "real.gcode").write_text("old\n")
    link = tmp_path / "link.gcode"
    link.symlink_to("real.gcode")
    atomic_write_text(link, "new\n")
    assert link.is_symlink() and (tmp_path / "real.gcode").read_text() == "new\n"


def test_an_output_hard_linked_to_the_input_is_refused(tmp_path):
    from holeopt.fileio import check_outputs

    (tmp_path / "part.stl").write_bytes(GOOD)
    os.link(tmp_path / "part.stl", tmp_path / "part.json")
    with pytest.raises(UserError, match="is the input"):
        check_outputs({"--summary": str(tmp_path / "part.json")}, {"PART.stl": str(tmp_path / "part.stl")})


def test_a_closed_output_pipe_is_one_line(tmp_path):
    gcode = tmp_path / "x.gcode"
    gcode.write_text("G28\n" + "".join(f"G1 X{i % 100} Y{i % 70} F3000\n" for i in range(2000)))
    exe = Path(sys.executable).parent / "stl2gcode"
    argv = [str(exe)] if exe.exists() else [sys.executable, "-m", "plugin.cli"]
    proc = subprocess.Popen([*argv, "estimate", str(gcode), "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    proc.stdout.close()  # the reader is gone before the answer comes (`| head` that has read enough)
    err = proc.stderr.read()
    proc.wait(30)
    assert proc.returncode == 2
    assert err.strip().splitlines() == ["stl2gcode: error: standard output was closed before the end (broken pipe); "
                                        "the output is incomplete"]


# ---------------------------------------------------------------------------------------------
# the mesh


def test_duplicated_facets_are_ignored_and_the_holes_found():
    from holeopt.holes import detect_holes
    from holeopt.mesh import load_stl, mesh_from_triangles

    bracket = load_stl(REPO / "examples" / "bracket.stl")
    doubled = mesh_from_triangles(np.concatenate([bracket.triangles, bracket.triangles[::-1]]))
    assert any("1542 duplicated facets" in w for w in doubled.warnings)
    assert len(detect_holes(doubled)) == len(detect_holes(bracket)) > 0
    assert (doubled.edge_face_count == 2).all()


def test_a_degenerate_facet_away_from_the_part_does_not_move_it():
    from holeopt.mesh import mesh_from_triangles

    cube = corpus.box()
    mesh = mesh_from_triangles(np.concatenate([cube, [[[5, 5, -5], [5, 5, -5], [6, 6, -5]]]]))
    lo, hi = mesh.bbox
    assert lo.tolist() == [0, 0, 0] and hi.tolist() == [20, 20, 10] and len(mesh.faces) == 13
    assert mesh.transformed(np.eye(3)).vertices[:, 2].min() == 0.0
