"""The Cura plugin (plugin/cura/StlToGcodeHoles): frame maths, settings mapping, the command adapter,
the installer; the same maths against real Uranium (python3-uranium, /usr/bin/python3); and the
plugin in real Cura 4.13 under Xvfb (load, orient a part, undo, post-process, quit)."""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
import tomllib
import zipfile
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import REPO, read_xwd

PLUGIN_SRC = REPO / "plugin" / "cura" / "StlToGcodeHoles"
sys.path.insert(0, str(PLUGIN_SRC))
import geometry  # noqa: E402  (plugin modules without UM imports)
import runner  # noqa: E402
import settings as cura_settings  # noqa: E402

sys.path.remove(str(PLUGIN_SRC))

SYSTEM_PYTHON = "/usr/bin/python3"
BRACKET = REPO / "examples" / "bracket.stl"


def _rot(ax: float, ay: float, az: float) -> np.ndarray:
    cx, sx, cy, sy, cz, sz = math.cos(ax), math.sin(ax), math.cos(ay), math.sin(ay), math.cos(az), math.sin(az)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rz @ ry @ rx


def _rotations():
    rng = np.random.default_rng(7)
    out = [np.eye(3), _rot(math.pi / 2, 0, 0), _rot(0, math.pi / 2, 0), _rot(math.pi, 0, 0),
           _rot(0, math.pi, 0), _rot(0, 0, math.pi), _rot(0.3, -2.9, 0.1), np.diag([-1.0, -1.0, 1.0])]
    out += [_rot(*rng.uniform(-math.pi, math.pi, 3)) for _ in range(20)]
    return out


# ------------------------------------------------------------------------------------- geometry

def test_stl_to_scene_is_the_stl_readers_mapping():
    # Uranium STLReader: addFaceByPoints(x, z, -y)
    assert np.allclose(geometry.stl_to_scene_points([[1.0, 2.0, 3.0]]), [[1.0, 3.0, -2.0]])
    assert np.allclose(geometry.scene_to_stl_points([[1.0, 3.0, -2.0]]), [[1.0, 2.0, 3.0]])
    assert np.isclose(np.linalg.det(geometry.STL_TO_SCENE), 1.0)


@pytest.mark.parametrize("r", _rotations())
def test_rotation_conversion_commutes_with_points(r):
    p = np.random.default_rng(1).normal(size=(50, 3)) * 30
    rs = geometry.stl_rotation_to_scene(r)
    assert np.allclose(geometry.stl_to_scene_points(p @ r.T), geometry.stl_to_scene_points(p) @ rs.T)
    assert np.allclose(geometry.scene_rotation_to_stl(rs), r)
    q = geometry.matrix_to_quaternion(rs)
    assert math.isclose(sum(c * c for c in q), 1.0) and q[3] >= 0
    assert np.allclose(geometry.quaternion_to_matrix(q), rs, atol=1e-12)


def test_orthonormalize_rejects_non_rotations_and_fixes_rounding():
    r = np.round(_rot(0.4, 1.1, -0.2), 6)
    assert np.allclose(geometry.orthonormalize(r), r, atol=1e-5)
    with pytest.raises(ValueError):
        geometry.orthonormalize(np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(ValueError):
        geometry.orthonormalize(np.eye(3) * 2)


def test_rotate_about_and_drop_to_plate():
    pts = np.array([[0.0, 5.0, 0.0], [10.0, 5.0, 0.0], [0.0, 15.0, 0.0]])
    rs = geometry.stl_rotation_to_scene(_rot(math.pi / 2, 0, 0))
    c = np.array([1.0, 2.0, 3.0])
    out = geometry.rotate_about(pts, rs, c)
    assert np.allclose(out - c, (pts - c) @ rs.T)
    assert np.isclose(geometry.drop_to_plate_offset(out + [0, geometry.drop_to_plate_offset(out), 0]), 0.0)


def test_binary_stl_round_trip_keeps_outward_normals(tmp_path):
    from stl import mesh as npstl

    src = npstl.Mesh.from_file(str(BRACKET))
    scene = geometry.stl_to_scene_points(src.vectors.reshape(-1, 3)).reshape(-1, 3, 3)
    tris = geometry.triangles_from_mesh(scene.reshape(-1, 3))  # non-indexed MeshData
    path = tmp_path / "out.stl"
    geometry.write_binary_stl(str(path), geometry.scene_triangles_to_stl(tris))
    back = npstl.Mesh.from_file(str(path))
    assert np.allclose(back.vectors, src.vectors, atol=1e-4)
    raw = np.fromfile(path, dtype=np.uint8)[84:].view(np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")]))
    n_src = src.normals / np.linalg.norm(src.normals, axis=1, keepdims=True)  # numpy-stl recomputes them
    assert np.allclose(np.linalg.norm(raw["n"], axis=1), 1.0, atol=1e-5)
    assert np.mean(np.sum(raw["n"] * n_src, axis=1) > 0.99) > 0.99
    idx = np.arange(9).reshape(3, 3)
    assert np.array_equal(geometry.triangles_from_mesh(scene.reshape(-1, 3)[:9], idx), scene[:3])


# ------------------------------------------------------------------------------------- settings

CURA_ENDER3 = {  # what the plugin reads from Cura 4.13 for a stock Creality Ender-3 with generic PLA
    "machine_name": "Creality Ender-3", "machine_gcode_flavor": "RepRap (Marlin/Sprinter)",
    "machine_width": 235.0, "machine_depth": 235.0, "machine_height": 250.0, "machine_center_is_zero": False,
    "machine_heated_bed": True, "machine_nozzle_size": 0.4, "material_diameter": 1.75, "layer_height": 0.2,
    "layer_height_0": 0.2, "adaptive_layer_height_enabled": False, "relative_extrusion": False,
    "machine_start_gcode": "G28 ;Home\nM104 S{material_print_temperature_layer_0}\nM190 S{material_bed_temperature_layer_0, 0}\n"
                           "G1 X{machine_width} ; {unknown_thing} {speed_travel}\nSET {a: 1}\n",
    "machine_end_gcode": "M104 S0\nG1 Y{machine_depth}\n",
    "speed_print": 50.0, "speed_wall_0": 25.0, "speed_wall_x": 50.0, "speed_infill": 50.0, "speed_topbottom": 25.0,
    "speed_roofing": 25.0, "speed_support": 50.0, "skirt_brim_speed": 25.0, "bridge_settings_enabled": False,
    "speed_travel": 150.0, "speed_layer_0": 20.0, "speed_print_layer_0": 20.0, "speed_z_hop": 5.0,
    "retraction_enable": True, "retraction_amount": 5.0, "retraction_retract_speed": 45.0,
    "retraction_prime_speed": 45.0, "retraction_hop_enabled": False, "retraction_hop": 0.2,
    "retraction_min_travel": 1.5, "retract_at_layer_change": False,
    "wall_line_count": 2, "top_thickness": 0.8, "bottom_thickness": 0.8, "infill_sparse_density": 20.0,
    "infill_pattern": "cubic", "line_width": 0.4, "wall_line_width_0": 0.4, "initial_layer_line_width_factor": 100.0,
    "adhesion_type": "skirt", "skirt_line_count": 3, "skirt_gap": 10.0, "brim_width": 8.0, "material_flow": 100.0,
    "outer_inset_first": False, "z_seam_type": "sharpest_corner", "support_enable": False, "support_type": "everywhere",
    "machine_max_feedrate_x": 500, "machine_max_feedrate_y": 500, "machine_max_feedrate_z": 10,
    "machine_max_feedrate_e": 50, "machine_max_acceleration_x": 500, "machine_max_acceleration_y": 500,
    "machine_max_acceleration_z": 100, "machine_max_acceleration_e": 5000, "machine_acceleration": 500,
    "acceleration_enabled": False, "machine_max_jerk_xy": 10, "machine_max_jerk_z": 0.4, "machine_max_jerk_e": 5,
    "machine_minimum_feedrate": 0.0, "material_print_temperature": 200.0, "material_print_temperature_layer_0": 205.0,
    "material_bed_temperature": 60.0, "material_bed_temperature_layer_0": 65.0, "material_name": "Generic PLA",
    "cool_fan_enabled": True, "cool_fan_speed": 100.0, "cool_fan_speed_0": 0.0, "cool_min_layer_time": 10.0,
    "cool_min_speed": 10.0,
}


def _load_mapped(tmp_path, mapped):
    from gcodegen.profile import load_profile

    p, m = tmp_path / "p.toml", tmp_path / "m.toml"
    p.write_text(mapped.printer_toml(), encoding="utf-8")
    m.write_text(mapped.material_toml(), encoding="utf-8")
    return load_profile(str(p), str(m))


def test_settings_map_to_a_valid_profile(tmp_path):
    mapped = cura_settings.map_settings(CURA_ENDER3)
    prof = _load_mapped(tmp_path, mapped)
    assert prof.printer.name == "Creality Ender-3" and prof.printer.flavor == "marlin2"
    assert prof.printer.bed_size == (235.0, 235.0) and prof.printer.origin == (0.0, 0.0)
    assert prof.printer.max_layer_height == 0.2 and prof.printer.min_layer_height == 0.1
    assert prof.speeds.external_perimeter == 25.0 and prof.speeds.travel == 150.0 and prof.speeds.first_layer == 20.0
    assert prof.retraction.length == 5.0 and prof.retraction.z_hop == 0.0 and not prof.retraction.retract_on_layer_change
    assert prof.material.temperature == 200.0 and prof.material.first_layer_temperature == 205.0
    assert prof.material.first_layer_bed_temperature == 65.0 and prof.material.name == "Generic PLA"
    assert prof.print.perimeters == 2 and prof.print.infill_density == 20.0 and prof.print.infill_pattern == "grid"
    assert prof.print.skirt_loops == 3 and prof.print.skirt_distance == 10.0 and prof.print.seam == "aligned"
    assert prof.limits.max_feedrate == (500.0, 500.0, 10.0, 50.0) and prof.limits.emit_limits is False
    assert prof.cooling.disable_fan_first_layers == 1
    assert any("cubic" in n for n in mapped.notes)
    start = prof.printer.start_gcode
    assert "M104 S{first_layer_temperature}" in start and "M190 S{first_layer_bed_temperature}" in start
    assert "G1 X{bed_size_x} ; {{unknown_thing}} 150" in start and "SET {{a: 1}}" in start
    assert "G1 Y{bed_size_y}" in prof.printer.end_gcode


def test_settings_edge_cases(tmp_path):
    values = dict(CURA_ENDER3, machine_center_is_zero=True, machine_heated_bed=False, retraction_enable=False,
                  machine_max_feedrate_x=299792458000, cool_fan_enabled=False, adhesion_type="brim",
                  layer_height=0.6, machine_gcode_flavor="Griffin", support_enable=True, support_type="buildplate",
                  machine_start_gcode="PRINT_START BED={material_bed_temperature_layer_0}\n", machine_name='My "best"\tprinter')
    mapped = cura_settings.map_settings(values)
    prof = _load_mapped(tmp_path, mapped)
    assert prof.printer.origin == (-117.5, -117.5) and prof.printer.flavor == "klipper"
    assert prof.material.bed_temperature == 0.0 and prof.retraction.length == 0.0 and prof.cooling.fan_speed == 0.0
    assert prof.printer.max_layer_height == 0.4 and prof.print.brim_width == 8.0 and prof.print.skirt_loops == 0
    assert prof.print.support == "buildplate" and prof.printer.name == 'My "best"\tprinter'
    assert "max_feedrate" not in mapped.printer["limits"]
    assert any("unlimited" in n for n in mapped.notes) and any("nozzle" in n for n in mapped.notes)


def test_overrides_are_valid_set_arguments():
    from gcodegen.profile import parse_override

    mapped = cura_settings.map_settings(CURA_ENDER3)
    overrides = mapped.overrides()
    assert "speeds.travel=150.0" in overrides
    for o in overrides:
        section, key, value = parse_override(o)
        expected = (mapped.printer.get(section) or mapped.material[section])[key]
        assert value == expected or list(value) == expected


def test_toml_strings_round_trip():
    text = 'a "quoted" \\ back\nslash\t\x01\x7f Ø θ 🙂 {x}'
    assert tomllib.loads("v = " + cura_settings.toml_string(text))["v"] == text


def test_template_conditionals_dropped_with_note():
    notes = []
    out = cura_settings.convert_gcode_template("{if heated}\nM190\n{endif}\nG28\n", {}, notes)
    assert out == "M190\nG28\n" and notes


# ------------------------------------------------------------------------------------- runner

def _fake_command(tmp_path, body: str) -> str:
    path = tmp_path / "fake-stl2gcode"
    path.write_text(f"#!{sys.executable}\nimport sys, json\n" + textwrap.dedent(body), encoding="utf-8")
    path.chmod(0o755)
    return str(path)


def test_find_command_order_and_missing(tmp_path):
    cmd = _fake_command(tmp_path, "")
    env = {"PATH": str(tmp_path / "none")}
    assert runner.find_command("", {"command": cmd}, env) == cmd
    assert runner.find_command(cmd, {"command": "/nope"}, env) == cmd
    assert runner.find_command("", {}, dict(env, STL2GCODE_COMMAND=cmd)) == cmd
    with pytest.raises(runner.Stl2GcodeError, match="not found"):
        runner.find_command("/nope/a", {"command": "/nope/b"}, env)


def test_run_failure_reports_the_last_stderr_line(tmp_path):
    cmd = _fake_command(tmp_path, "print('trace', file=sys.stderr)\nprint('stl2gcode: error: bad part', file=sys.stderr)\nsys.exit(2)\n")
    with pytest.raises(runner.Stl2GcodeError, match="stl2gcode failed: stl2gcode: error: bad part"):
        runner.analyze(cmd, "x.stl")
    slow = _fake_command(tmp_path, "import time\ntime.sleep(5)\n")
    with pytest.raises(runner.Stl2GcodeError, match="did not finish"):
        runner.run(slow, [], timeout=0.5)


def test_analyze_and_slice_through_a_fake_command(tmp_path):
    cmd = _fake_command(tmp_path, """
        a = sys.argv[1:]
        if a[0] == "analyze":
            json.dump({"orientation": {"rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}, "holes": []}, open(a[a.index("--json") + 1], "w"))
        else:
            assert open(a[a.index("--profile") + 1]).read().startswith("# stl2gcode printer")
            open(a[a.index("-o") + 1], "w").write(";FLAVOR:Marlin\\nG28\\n;LAYER:0\\nG1 X1\\n;LAYER:1\\nG1 X2\\n")
        print("Ø θ ok")
    """)
    assert runner.analyze(cmd, "x.stl")["holes"] == []
    mapped = cura_settings.map_settings(CURA_ENDER3)
    text = runner.slice_to_gcode(cmd, "x.stl", str(tmp_path / "o.gcode"), mapped.printer_toml(), mapped.material_toml())
    layers = runner.gcode_to_cura_layers(text, "; replaced\nby us")
    assert layers[0].startswith("; replaced\n;by us\n;FLAVOR:Marlin") and len(layers) == 3
    assert "".join(layers).endswith("G1 X2\n")


def test_hole_report_from_a_real_analysis(tmp_path):
    out = tmp_path / "a.json"
    subprocess.run([str(Path(sys.executable).parent / "stl2gcode"), "analyze", str(BRACKET), "--json", str(out)],
                   check=True, capture_output=True)
    doc = json.loads(out.read_text())
    text = runner.hole_report(doc)
    assert f"{len(doc['holes'])} hole(s) found" in text and "WVE:" in text and "hole-aware" in text
    assert all(str(h["name"]) in text for h in doc["holes"])


# ------------------------------------------------------------------------------------- installer

def test_install_and_package(tmp_path):
    from plugin import cura_install

    cmd = _fake_command(tmp_path, "")
    assert cura_install.main(["--cura-dir", str(tmp_path / "cura"), "--command", cmd]) == 0
    target = tmp_path / "cura" / "plugins" / "StlToGcodeHoles"
    assert json.loads((target / "stl2gcode_config.json").read_text())["command"] == cmd
    assert (target / "plugin.json").is_file() and (tmp_path / "cura" / "scripts" / "HoleAwareLayers.py").is_file()
    meta = json.loads((target / "plugin.json").read_text())
    assert meta["api"] == 7 and "7.9.0" in meta["supported_sdk_versions"]
    assert cura_install.main(["--cura-dir", str(tmp_path / "cura"), "--command", cmd]) == 0  # reinstall over it
    pkg = tmp_path / "p.curapackage"
    assert cura_install.main(["--package", str(pkg)]) == 0
    first = pkg.read_bytes()
    cura_install.main(["--package", str(pkg)])
    assert pkg.read_bytes() == first
    with zipfile.ZipFile(pkg) as z:
        names = z.namelist()
        assert json.loads(z.read("package.json"))["package_id"] == "StlToGcodeHoles"
    assert "files/plugins/StlToGcodeHoles/plugin.json" in names
    assert "files/plugins/StlToGcodeHoles/__init__.py" in names
    assert not any("__pycache__" in n or "stl2gcode_config" in n for n in names)


# ------------------------------------------------------------------------------------- real Uranium

def _system_python_with_um() -> str:
    if not os.path.exists(SYSTEM_PYTHON):
        pytest.skip(f"{SYSTEM_PYTHON} missing (Uranium needs the system Python)")
    probe = subprocess.run([SYSTEM_PYTHON, "-c", "import UM.Math.Quaternion, numpy"], capture_output=True, text=True)
    if probe.returncode != 0:
        pytest.skip(f"{SYSTEM_PYTHON} cannot import UM (apt install python3-uranium): {probe.stderr.strip()[-200:]}")
    return SYSTEM_PYTHON


UM_CHECK = r"""
import json, math, sys, os
import numpy as np
sys.path.insert(0, sys.argv[1])
sys.path.append(os.path.dirname(os.path.dirname(os.path.abspath(sys.argv[1]))))  # the source tree's flavour table
import StlToGcodeHoles.geometry as g
import StlToGcodeHoles.StlToGcodeHolesPlugin as plugin_module   # imports under real Uranium
from UM.Math.Quaternion import Quaternion
from UM.Math.Matrix import Matrix
from UM.Math.Vector import Vector
from UM.Mesh.MeshBuilder import MeshBuilder
sys.path.insert(0, "/usr/lib/uranium/plugins/FileHandlers/STLReader")
from STLReader import STLReader

rots = [np.array(r) for r in json.loads(sys.argv[2])]
worst = 0.0
worst_from_matrix = 0.0
for r in rots:
    rs = g.stl_rotation_to_scene(r)
    q = Quaternion(*g.matrix_to_quaternion(rs))
    m = q.toMatrix().getData()[:3, :3].astype(float)
    worst = max(worst, float(np.abs(m - rs).max()))
    v = Vector(1.0, 2.0, 3.0)
    mv = Matrix(np.vstack([np.hstack([rs, [[0], [0], [0]]]), [0, 0, 0, 1]]))
    worst = max(worst, float(np.abs((v.preMultiply(mv)).getData() - rs @ [1.0, 2.0, 3.0]).max()))
    big = np.zeros((4, 4)); big[:3, :3] = rs; big[3, 3] = 1
    fm = Quaternion.fromMatrix(Matrix(big)); fm.normalize()
    worst_from_matrix = max(worst_from_matrix, float(np.abs(fm.toMatrix().getData()[:3, :3] - rs).max()))

# the STL reader's own mapping: rotate in STL, read with Uranium, compare with R_scene . read(original)
stl, rotated, r = sys.argv[3], sys.argv[4], np.array(json.loads(sys.argv[5]))
def read(path):
    b = MeshBuilder()
    STLReader().load_file(path, b, _use_numpystl=False)
    return np.asarray(b.getVertices(), dtype=float)
a, b = read(stl), read(rotated)
reader_err = float(np.abs(a @ g.stl_rotation_to_scene(r).T - b).max())
map_err = float(np.abs(a - g.stl_to_scene_points(np.fromfile(stl, dtype=np.uint8)[84:].view(
    np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")]))["v"].reshape(-1, 3))).max())
print(json.dumps({"worst": worst, "worst_from_matrix": worst_from_matrix, "reader_err": reader_err,
                  "map_err": map_err, "plugin": plugin_module.PLUGIN_ID}))
"""


def test_rotation_matches_real_uranium(tmp_path):
    python = _system_python_with_um()
    from stl import mesh as npstl

    r = _rot(0.7, -1.2, 2.1)
    src = npstl.Mesh.from_file(str(BRACKET))
    src.save(str(tmp_path / "a.stl"))
    src.vectors[:] = src.vectors @ r.T
    src.save(str(tmp_path / "b.stl"))
    rots = [x.tolist() for x in _rotations()]
    proc = subprocess.run([python, "-c", UM_CHECK, str(REPO / "plugin" / "cura"), json.dumps(rots),
                           str(tmp_path / "a.stl"), str(tmp_path / "b.stl"), json.dumps(r.tolist())],
                          capture_output=True, text=True, timeout=120, cwd=str(tmp_path))
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    assert res["plugin"] == "StlToGcodeHoles"
    assert res["worst"] < 1e-5, res          # our quaternion → UM's toMatrix() == S·R·Sᵀ
    assert res["reader_err"] < 1e-3, res     # Uranium's STL reader agrees with the frame conversion
    assert res["map_err"] < 1e-3, res
    # Uranium 4.13's Quaternion.fromMatrix is wrong for some rotations: the reason we build our own
    assert res["worst_from_matrix"] > 1e-3, res


# ------------------------------------------------------------------------------------- real Cura

def _stl2gcode() -> str:
    return str(Path(sys.executable).parent / "stl2gcode")


@pytest.fixture(scope="module")
def cura_run(tmp_path_factory):
    for prog in ("cura", "xvfb-run"):
        if shutil.which(prog) is None:
            pytest.skip(f"{prog} not on PATH (apt install cura xvfb)")
    _system_python_with_um()
    from stl import mesh as npstl

    from plugin import cura_install

    tmp = tmp_path_factory.mktemp("cura")
    home, out = tmp / "home", tmp / "out"
    part = npstl.Mesh.from_file(str(BRACKET))
    part.vectors[:] = part.vectors @ _rot(math.pi / 2, 0, 0).T  # so the optimum is not the identity
    part.save(str(tmp / "part.stl"))
    cura_dir = home / ".local" / "share" / "cura" / "4.13"
    assert cura_install.main(["--cura-dir", str(cura_dir), "--command", _stl2gcode()]) == 0
    gcode = tmp / "part.gcode"  # for Cura's G-code reader: Cura-style comments, the Ender-3 of the self-test
    subprocess.run([_stl2gcode(), str(tmp / "part.stl"), "-o", str(gcode), "--comments", "cura", "--profile", "ender3",
                    "--summary", str(tmp / "part.json")], check=True, capture_output=True)
    env = dict(os.environ, HOME=str(home), STL2GCODE_CURA_SELFTEST=str(tmp / "part.stl"),
               STL2GCODE_CURA_SELFTEST_OUT=str(out), STL2GCODE_CURA_SELFTEST_GCODE=str(gcode),
               XDG_DATA_HOME=str(home / ".local" / "share"),
               XDG_CONFIG_HOME=str(home / ".config"), XDG_CACHE_HOME=str(home / ".cache"), PATH="/usr/bin:/bin")
    env.pop("PYTHONPATH", None)
    env.pop("VIRTUAL_ENV", None)
    screen = tmp / "screen"  # Xvfb keeps its screen in screen/Xvfb_screen0 (XWD), for the layer-view test
    screen.mkdir()
    proc = subprocess.Popen(["xvfb-run", "-a", "-s", f"-screen 0 1280x1024x24 -fbdir {screen}", "cura"], env=env,
                            cwd=str(tmp), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.time() + 360  # the self-test's own bound is 300 s; a loaded machine is slow, not broken
        while time.time() < deadline and proc.poll() is None and not (out / "quit.json").exists():
            time.sleep(1)
            if (out / "gcode_shown.json").exists() and not (tmp / "layer_view.xwd").exists():
                time.sleep(2)  # Cura shows the layer view for 6 s after saying so
                shutil.copy(screen / "Xvfb_screen0", tmp / "layer_view.xwd")
        if proc.poll() is None:
            time.sleep(3)  # a moment to close by itself
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(10)
    log = cura_dir / "cura.log"
    assert log.exists(), "Cura wrote no log"
    return {"tmp": tmp, "out": out, "log": log.read_text(encoding="utf-8", errors="replace"), "part": tmp / "part.stl",
            "summary": json.loads((tmp / "part.json").read_text())}


def test_cura_loads_the_plugin_without_errors(cura_run):
    log = cura_run["log"]
    assert "Loaded plugin StlToGcodeHoles" in log
    bad = [l for l in log.splitlines() if ("StlToGcodeHoles" in l or "HoleAwareLayers" in l)
           and (" - ERROR - " in l or " - CRITICAL - " in l)]
    assert not bad, "\n".join(bad[:20])
    assert (cura_run["out"] / "quit.json").exists(), "the self-test did not finish"
    # the menu's background path (thread → callLater → message) ran: "Hole report: part.stl | 7 hole(s) found | …"
    assert any("Hole report: part.stl" in l and "hole(s) found" in l and "WVE" in l for l in log.splitlines())


def test_cura_orient_matches_stl2gcode_analyze(cura_run, tmp_path):
    res = json.loads((cura_run["out"] / "orient.json").read_text())
    assert res["ok"], res
    subprocess.run([_stl2gcode(), "analyze", str(cura_run["part"]), "--json", str(tmp_path / "a.json")],
                   check=True, capture_output=True)
    expected = np.array(json.loads((tmp_path / "a.json").read_text())["orientation"]["rotation"])
    assert not np.allclose(expected, np.eye(3))
    assert np.allclose(res["rotation_stl"], expected, atol=1e-4)   # what Cura applied, back in STL frame
    assert abs(res["min_y"]) < 1e-3                                 # dropped onto the plate
    assert json.loads((cura_run["out"] / "undo.json").read_text())["max_error"] < 1e-6


def test_cura_settings_and_postprocessing(cura_run):
    from gcodegen.profile import load_profile

    out = cura_run["out"]
    assert json.loads((out / "settings.json").read_text())["ok"]
    prof = load_profile(str(out / "printer.toml"), str(out / "material.toml"))
    assert prof.printer.name == "Creality Ender-3" and prof.printer.bed_size == (235.0, 235.0)
    post = json.loads((out / "postprocess.json").read_text())
    if post["replaced"]:
        assert "REPLACED by stl2gcode" in post["first"]
        assert "Cura's G-code was replaced" in cura_run["log"]
    else:  # the pipeline failed: Cura's G-code kept, and a message says why
        assert "Cura's G-code was kept" in cura_run["log"]


def test_cura_gcode_reader_sees_our_layers_and_features(cura_run):
    # Cura's own G-code reader (File > Open, the preview's layer view) on our --comments cura output
    preview = json.loads((cura_run["out"] / "gcode_preview.json").read_text())
    assert preview["ok"], preview
    assert preview["layers"] == cura_run["summary"]["gcode"]["layers"]
    # LayerPolygon types: 1 outer wall, 2 inner walls, 3 skin, 5 skirt, 6 infill — each coloured by the view
    types = {int(k): v for k, v in preview["line_types"].items()}
    for kind in (1, 2, 3, 5, 6):
        assert types.get(kind, 0) > 0, (kind, types)


def test_cura_layer_view_draws_our_gcode(cura_run):
    """Our --comments cura G-code opened in real Cura as File > Open does: Cura goes to Preview, layer
    view, and draws it (the screen, read from Xvfb, shows the shaded line-type colours of the top
    skin and the outer walls; Cura's own interface has no yellow)."""
    shown = json.loads((cura_run["out"] / "gcode_shown.json").read_text())
    assert (shown["stage"], shown["view"]) == ("PreviewStage", "SimulationView"), shown
    assert shown["layers"] + 1 == cura_run["summary"]["gcode"]["layers"], shown  # Cura gives the top layer's index
    rgb = read_xwd(cura_run["tmp"] / "layer_view.xwd").astype(int)
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    skin = (r > 90) & (g > 0.75 * r) & (b < 0.3 * r)  # theme layerview_skin [230, 230, 0], lit
    outer_wall = (r > 90) & (g < 0.3 * r) & (b < 0.3 * r)  # layerview_inset_0 [230, 0, 0], lit
    assert len(np.unique(rgb[skin], axis=0)) > 50, "no shaded top skin on Cura's screen"
    assert outer_wall.sum() > 1000, "no outer walls on Cura's screen"
