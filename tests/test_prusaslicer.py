"""PrusaSlicer plugin: the 3MF project export (our layers as PrusaSlicer's variable layer height) and the
post-processing script, checked against the real PrusaSlicer CLI where it is installed.

"PrusaSlicer follows our table" means, for the G-code PrusaSlicer slices from our 3MF: at every layer
PrusaSlicer prints (its ;Z: top and ;HEIGHT:) apart from the first and the last two, its layer height is
within 0.01 mm or 10 % of the height of our layer at that layer's mid-height; and, since the profile is
built so that PrusaSlicer reproduces the table exactly, its layer tops are ours within 1e-3 mm there.
"""

from __future__ import annotations

import io
import os
import re
import shlex
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import numpy as np
import pytest

from gcodegen.profile import load_profile
from holeopt.errors import UserError
from holeopt.layers import LayerTable
from plugin import options as options_module
from plugin.prusaslicer import postprocess, threemf
from tests.conftest import REPO, model_params, read_xwd, require_program

NS = {"m": "http://schemas.microsoft.com/3dmanufacturing/core/2015/02"}
#: command-line settings that make PrusaSlicer slice faster without touching the layers (model tests)
FAST = ["--perimeter-generator", "classic", "--perimeters", "1", "--fill-density", "0%", "--top-solid-layers", "0",
        "--bottom-solid-layers", "0", "--top-solid-min-thickness", "0", "--bottom-solid-min-thickness", "0", "--skirts", "0"]


# ---------------------------------------------------------------------------------------------
# helpers


def table_from_heights(heights) -> LayerTable:
    return LayerTable.from_tops(np.cumsum(np.asarray(heights, dtype=float)))


def box_mesh(size=(20.0, 10.0, 5.0)):
    """A box resting on z = 0 (Mesh)."""
    from holeopt.mesh import mesh_from_triangles

    sx, sy, sz = size
    v = np.array([[0, 0, 0], [sx, 0, 0], [sx, sy, 0], [0, sy, 0], [0, 0, sz], [sx, 0, sz], [sx, sy, sz], [0, sy, sz]], float)
    f = [[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4], [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]]
    return mesh_from_triangles(v[np.array(f)])


def stepped_table(height: float) -> LayerTable:
    """First layer 0.2, then 0.25 layers with a band of 0.1 layers in the middle, ending at `height`."""
    heights = [0.2] + [0.25] * 4 + [0.1] * 7 + [0.15] * 2
    rest = height - sum(heights)
    n = int(rest // 0.25)
    heights += [0.25] * n
    if rest - 0.25 * n > 1e-9:  # split the last full layer and the remainder evenly (no sliver on top)
        heights[-1:] = [(0.25 + rest - 0.25 * n) / 2] * 2
    tops = np.cumsum(heights)
    tops[-1] = height
    return LayerTable.from_tops(tops)


def read_archive(data: bytes) -> dict[str, bytes]:
    with zipfile.ZipFile(io.BytesIO(data)) as archive:
        return {name: archive.read(name) for name in archive.namelist()}


def prusaslicer_layers(gcode_text: str) -> np.ndarray:
    """(L, 2) [z top, height] of the layers PrusaSlicer printed (its ;LAYER_CHANGE/;Z:/;HEIGHT: blocks)."""
    found = re.findall(r"^;LAYER_CHANGE\r?\n;Z:([-\d.]+)\r?\n;HEIGHT:([-\d.]+)", gcode_text, re.M)
    return np.array(found, dtype=float).reshape(-1, 2)


def assert_follows(ps: np.ndarray, table: LayerTable) -> None:
    """PrusaSlicer's layers follow our table (see the module docstring)."""
    assert len(ps) >= 4, f"PrusaSlicer printed only {len(ps)} layers"
    assert abs(len(ps) - table.count) <= 2, f"PrusaSlicer printed {len(ps)} layers, our table has {table.count}"
    assert ps[0, 1] == pytest.approx(table.heights[0], abs=1e-3), "first layer height"
    inner = ps[1:-2]
    mids = inner[:, 0] - inner[:, 1] / 2.0
    ours = table.heights[np.clip(np.searchsorted(table.tops, mids), 0, table.count - 1)]
    error = np.abs(inner[:, 1] - ours)
    bad = error > np.maximum(0.01, 0.1 * ours)
    assert not bad.any(), (
        f"{bad.sum()} of {len(inner)} layers differ: first at z = {inner[bad][0, 0]:.4f}: PrusaSlicer "
        f"{inner[bad][0, 1]:.4f} mm vs ours {ours[bad][0]:.4f} mm"
    )
    np.testing.assert_allclose(inner[:, 0], table.tops[1 : 1 + len(inner)], atol=1e-3)


def run_prusaslicer(project: Path, out: Path, *extra: str, datadir: Path) -> str:
    exe = require_program("prusa-slicer")
    result = subprocess.run(
        [exe, "--datadir", str(datadir), "--loglevel", "1", *extra, "--export-gcode", str(project), "--output", str(out)],
        capture_output=True, text=True, timeout=300,
    )
    assert result.returncode == 0, f"prusa-slicer failed ({result.returncode}): {result.stderr[-2000:]}"
    return out.read_text()


def analyse(stl: Path, profile):
    """Default analysis options for `profile`, as `stl2gcode export-3mf` makes them."""
    import argparse

    parser = argparse.ArgumentParser()
    threemf.add_arguments(parser)
    args = parser.parse_args([str(stl), "-o", "x.3mf"])
    return options_module.analysis_options_for(args, profile)


@pytest.fixture(scope="module")
def mk3s():
    return load_profile("prusa_mk3s", "pla")


@pytest.fixture(scope="module")
def trestle_stl(tmp_path_factory):
    pytest.importorskip("manifold3d")
    from tests.fixtures.parts import save_part, trestle

    path = tmp_path_factory.mktemp("trestle") / "trestle.stl"
    save_part(path, trestle())
    return path


# ---------------------------------------------------------------------------------------------
# the layer height profile


def test_profile_is_a_step_per_run_of_equal_heights():
    table = table_from_heights([0.2, 0.25, 0.25, 0.1, 0.1, 0.1, 0.25])
    pairs = threemf.layer_height_profile(table.tops, table.heights).reshape(-1, 2)
    expected = [[0, 0.2], [0.2, 0.2], [0.2, 0.25], [0.7, 0.25], [0.7, 0.1], [1.0, 0.1], [1.0, 0.25], [1.25, 0.25]]
    np.testing.assert_allclose(pairs, expected, atol=1e-12)
    assert pairs[-1, 0] == table.tops[-1]


def test_a_single_run_still_has_more_than_two_pairs():
    for table in (table_from_heights([0.2]), table_from_heights([0.2, 0.2, 0.2])):
        pairs = threemf.layer_height_profile(table.tops, table.heights).reshape(-1, 2)
        assert len(pairs) == 3 and pairs[-1, 0] == table.tops[-1]


@pytest.mark.parametrize("seed", range(6))
def test_prusaslicer_interpolation_reproduces_the_table(seed):
    """generate_object_layers() (re-implemented) on our profile gives exactly our layers."""
    rng = np.random.default_rng(seed)
    d_min = 0.07 + 0.05 * rng.random()
    heights = np.concatenate([[0.2], rng.choice([d_min, 0.1, 0.13, 0.2, 0.25], size=200)])
    heights[1:] = np.where(rng.random(200) < 0.3, rng.uniform(d_min, 0.3, 200), heights[1:])
    table = table_from_heights(heights)
    profile = threemf.layer_height_profile(table.tops, table.heights)
    sim = threemf.simulate_prusaslicer_layers(profile, 0.2, d_min, table.part_height)
    assert len(sim) == table.count
    np.testing.assert_allclose(sim[:, 0], table.tops, atol=1e-9)
    np.testing.assert_allclose(sim[:, 1], table.heights, atol=1e-9)


def test_profile_text_round_trips_and_follows_prusaslicer_rules():
    table = stepped_table(6.0)
    values = threemf.layer_height_profile(table.tops, table.heights)
    text = threemf.format_layer_height_profile(values, 1)
    assert re.fullmatch(r"object_id=1\|[-0-9.e;]+\n", text)
    np.testing.assert_array_equal(threemf.parse_layer_height_profile(text)[1], values)
    # PrusaSlicer drops a profile of two pairs: so does the reader, and the writer refuses it
    assert threemf.parse_layer_height_profile("object_id=1|0;0.2;6;0.2\n") == {}
    with pytest.raises(ValueError):
        threemf.format_layer_height_profile(np.array([0, 0.2, 6, 0.2]))


# ---------------------------------------------------------------------------------------------
# the archive


@pytest.fixture(scope="module")
def box_project(mk3s):
    mesh = box_mesh()
    table = stepped_table(5.0)
    return threemf.build_project(mesh.vertices, mesh.faces, table.tops, table.heights, mk3s, "box", 0.07, 0.25), table


def test_archive_holds_prusaslicer_files_sorted_with_fixed_times(box_project):
    project, _ = box_project
    with zipfile.ZipFile(io.BytesIO(project.data)) as archive:
        infos = archive.infolist()
        assert archive.testzip() is None
    names = [i.filename for i in infos]
    assert names == sorted(names)
    assert set(names) == {"[Content_Types].xml", "_rels/.rels", "3D/3dmodel.model", "Metadata/Slic3r_PE.config",
                          "Metadata/Slic3r_PE_model.config", "Metadata/Slic3r_PE_layer_heights_profile.txt"}
    assert {i.date_time for i in infos} == {threemf.ZIP_DATE_TIME}
    files = read_archive(project.data)
    rels = ET.fromstring(files["_rels/.rels"])
    assert [r.get("Target") for r in rels] == ["/3D/3dmodel.model"]
    ET.fromstring(files["[Content_Types].xml"])
    ET.fromstring(files["Metadata/Slic3r_PE_model.config"])


def test_same_input_same_bytes(mk3s, box_project):
    mesh, (project, table) = box_mesh(), box_project
    again = threemf.build_project(mesh.vertices, mesh.faces, table.tops, table.heights, mk3s, "box", 0.07, 0.25)
    assert again.data == project.data


def test_mesh_is_centred_on_the_bed_resting_on_it(mk3s, box_project):
    project, _ = box_project
    model = ET.fromstring(read_archive(project.data)["3D/3dmodel.model"])
    verts = np.array([[float(v.get(k)) for k in "xyz"] for v in model.iterfind(".//m:vertex", NS)])
    tris = np.array([[int(t.get(k)) for k in ("v1", "v2", "v3")] for t in model.iterfind(".//m:triangle", NS)])
    assert tris.shape == (12, 3) and tris.max() < len(verts)
    item = model.find(".//m:build/m:item", NS)
    assert item.get("objectid") == "1"
    t = np.array([float(v) for v in item.get("transform").split()]).reshape(4, 3)
    np.testing.assert_allclose(t[:3], np.eye(3))
    world = verts + t[3]
    lo, hi = world.min(axis=0), world.max(axis=0)
    np.testing.assert_allclose((lo[:2] + hi[:2]) / 2, [125.0, 105.0], atol=1e-6)  # MK3S bed 250 × 210
    np.testing.assert_allclose([lo[2], hi[2]], [0.0, 5.0], atol=1e-6)


def test_layer_profile_ends_at_the_object_height(box_project):
    project, table = box_project
    files = read_archive(project.data)
    model = ET.fromstring(files["3D/3dmodel.model"])
    z = np.array([float(v.get("z")) for v in model.iterfind(".//m:vertex", NS)], dtype=np.float32)
    profile = threemf.parse_layer_height_profile(files["Metadata/Slic3r_PE_layer_heights_profile.txt"].decode())[1]
    assert len(profile) > 4
    assert abs(profile[-2] - float(z.max() - z.min())) < threemf.PROFILE_TOP_TOLERANCE
    np.testing.assert_array_equal(profile, threemf.layer_height_profile(table.tops, table.heights))


def test_print_config_matches_the_profile_and_the_table(mk3s, box_project):
    project, table = box_project
    text = read_archive(project.data)["Metadata/Slic3r_PE.config"].decode()
    lines = text.splitlines()
    assert lines[0].startswith("; generated by stl2gcode")
    assert all(len(line) >= 10 and line.startswith("; ") for line in lines[2:])
    cfg = threemf.parse_print_config(text)
    assert cfg == project.config  # PrusaSlicer's reader gets every key
    assert cfg["first_layer_height"] == "0.2"
    assert cfg["layer_height"] == "0.25"
    assert float(cfg["min_layer_height"]) <= table.heights[1:].min() + 1e-9
    assert float(cfg["max_layer_height"]) >= table.heights[1:].max() - 1e-9
    assert cfg["variable_layer_height"] == "1"
    assert cfg["bed_shape"] == "0x0,250x0,250x210,0x210"
    assert cfg["nozzle_diameter"] == "0.4" and cfg["filament_diameter"] == "1.75"
    assert (cfg["temperature"], cfg["first_layer_temperature"], cfg["bed_temperature"]) == ("210", "215", "60")
    assert cfg["gcode_flavor"] == "marlin2" and cfg["use_relative_e_distances"] == "1" and cfg["layer_gcode"] == "G92 E0"
    assert "\\n" in cfg["start_gcode"] and "{first_layer_temperature[0]}" in cfg["start_gcode"]
    # travel: our combing is PrusaSlicer's avoid crossing perimeters, its detour cap in mm; wipe on retract
    assert (cfg["avoid_crossing_perimeters"], cfg["avoid_crossing_perimeters_max_detour"]) == ("1", "0")
    assert cfg["wipe"] == str(int(mk3s.retraction.wipe))


def test_config_keys_are_prusaslicer_25_keys(tmp_path, box_project):
    exe = require_program("prusa-slicer")
    subprocess.run([exe, "--datadir", str(tmp_path / "ps"), "--save", str(tmp_path / "all.ini")], capture_output=True, timeout=60)
    known = {line.split(" = ")[0] for line in (tmp_path / "all.ini").read_text().splitlines() if " = " in line}
    assert set(box_project[0].config) - known == set()


def test_gcode_templates_in_prusaslicer_macro_language(mk3s):
    profile = mk3s.with_overrides(['printer.name="Box [v2]"'])
    out = threemf.to_prusaslicer_gcode(
        "M104 S{first_layer_temperature}\nG1 Z{park_z}\nG1 X{bed_center_x} ; {printer_name} {{lit}} [raw]\n", profile
    )
    assert out == ('M104 S{first_layer_temperature[0]}\nG1 Z{min(max_layer_z + 10, max_print_height)}\n'
                   'G1 X125 ; Box {"["}v2] {"{"}lit{"}"} {"["}raw]\n')
    with pytest.raises(UserError, match="unknown placeholder"):
        threemf.to_prusaslicer_gcode("G1 Z{no_such_thing}", profile)


def test_part_larger_than_the_bed_is_a_user_error(mk3s):
    mesh = box_mesh((300.0, 10.0, 5.0))
    table = stepped_table(5.0)
    with pytest.raises(UserError, match="bed"):
        threemf.build_project(mesh.vertices, mesh.faces, table.tops, table.heights, mk3s, "big", 0.07, 0.25)


# ---------------------------------------------------------------------------------------------
# PrusaSlicer slices our 3MF with our layers


def test_prusaslicer_follows_a_hand_made_table(tmp_path, mk3s):
    """A table with steps PrusaSlicer would never choose (0.25 → 0.1 → 0.15 → 0.25) on a plain box."""
    mesh = box_mesh()
    table = stepped_table(5.0)
    project = threemf.build_project(mesh.vertices, mesh.faces, table.tops, table.heights, mk3s, "box", 0.07, 0.25)
    (tmp_path / "box.3mf").write_bytes(project.data)
    gcode = run_prusaslicer(tmp_path / "box.3mf", tmp_path / "box.gcode", *FAST, datadir=tmp_path / "ps")
    assert_follows(prusaslicer_layers(gcode), table)


def test_prusaslicer_silently_drops_a_profile_that_misses_the_top(tmp_path, mk3s):
    """Why the last z must be the object height: 0.01 mm off and PrusaSlicer prints uniform layers, which
    the "follows" check catches."""
    mesh = box_mesh()
    table = stepped_table(5.0)
    project = threemf.build_project(mesh.vertices, mesh.faces, table.tops, table.heights, mk3s, "box", 0.07, 0.25)
    files = read_archive(project.data)
    values = project.profile_values.copy()
    values[-2] += 0.01
    files[threemf.LAYER_HEIGHTS_PROFILE_FILE] = threemf.format_layer_height_profile(values).encode()
    (tmp_path / "off.3mf").write_bytes(threemf.zip_bytes(files))
    ps = prusaslicer_layers(run_prusaslicer(tmp_path / "off.3mf", tmp_path / "off.gcode", *FAST, datadir=tmp_path / "ps"))
    np.testing.assert_allclose(ps[1:-1, 1], 0.25, atol=1e-6)  # the config's layer_height everywhere
    with pytest.raises(AssertionError):
        assert_follows(ps, table)


def test_export_is_deterministic(tmp_path, mk3s, trestle_stl):
    options = analyse(trestle_stl, mk3s)
    threemf.export_3mf(trestle_stl, tmp_path / "a.3mf", mk3s, options)
    threemf.export_3mf(trestle_stl, tmp_path / "b.3mf", mk3s, options)
    assert (tmp_path / "a.3mf").read_bytes() == (tmp_path / "b.3mf").read_bytes()


def test_export_3mf_end_to_end_on_a_fixture_part(tmp_path, mk3s, trestle_stl):
    """`stl2gcode export-3mf` on the trestle; PrusaSlicer slices it with the 3MF's own settings."""
    from holeopt.analyze import analyze
    from holeopt.mesh import load_stl

    options = analyse(trestle_stl, mk3s)
    out = tmp_path / "trestle.3mf"
    summary = threemf.export_3mf(trestle_stl, out, mk3s, options)
    table = analyze(load_stl(trestle_stl), options).table
    assert summary["layers"] == table.count
    gcode = run_prusaslicer(out, tmp_path / "trestle.gcode", datadir=tmp_path / "ps")
    assert_follows(prusaslicer_layers(gcode), table)
    # PrusaSlicer took its settings from Slic3r_PE.config (its config footer echoes them)
    for line in ("; bed_shape = 0x0,250x0,250x210,0x210", "; first_layer_temperature = 215", "; variable_layer_height = 1",
                 "; gcode_flavor = marlin2", "; first_layer_height = 0.2", f"; max_layer_height = {summary['max_layer_height']:g}"):
        assert line in gcode, line
    assert "M104 S215" in gcode and "{" not in gcode.split("; prusaslicer_config = begin")[0]


@pytest.mark.slow
@pytest.mark.parametrize("path", model_params())
def test_prusaslicer_follows_our_table_on_real_parts(tmp_path, mk3s, path):
    from holeopt.analyze import analyze
    from holeopt.mesh import load_stl

    require_program("prusa-slicer")
    options = analyse(path, mk3s)
    out = tmp_path / f"{path.stem}.3mf"
    threemf.export_3mf(path, out, mk3s, options)
    table = analyze(load_stl(path), options).table
    gcode = run_prusaslicer(out, tmp_path / f"{path.stem}.gcode", *FAST, datadir=tmp_path / "ps")
    assert_follows(prusaslicer_layers(gcode), table)


def test_cli_runner_writes_the_project(tmp_path, trestle_stl, capsys):
    import argparse

    parser = argparse.ArgumentParser()
    threemf.add_arguments(parser)
    out = tmp_path / "t.3mf"
    assert threemf.run_export_3mf(parser.parse_args([str(trestle_stl), "-o", str(out), "--orient", "keep"])) == 0
    assert "wrote" in capsys.readouterr().out
    assert zipfile.is_zipfile(out)
    with pytest.raises(UserError, match=".3mf"):
        threemf.run_export_3mf(parser.parse_args([str(trestle_stl), "-o", str(tmp_path / "t.zip")]))


# ---------------------------------------------------------------------------------------------
# post-processing script


PS_ENV = {
    "SLIC3R_BED_SHAPE": "0x0,220x0,220x220,0x220",
    "SLIC3R_NOZZLE_DIAMETER": "0.6",
    "SLIC3R_FILAMENT_DIAMETER": "1.75",
    "SLIC3R_LAYER_HEIGHT": "0.2",
    "SLIC3R_FIRST_LAYER_HEIGHT": "0.3",
    "SLIC3R_MIN_LAYER_HEIGHT": "0.1",
    "SLIC3R_MAX_LAYER_HEIGHT": "0",
    "SLIC3R_TEMPERATURE": "230",
    "SLIC3R_FIRST_LAYER_TEMPERATURE": "235",
    "SLIC3R_BED_TEMPERATURE": "85",
    "SLIC3R_GCODE_FLAVOR": "marlin2",
    "SLIC3R_FILL_PATTERN": "stars",
    "SLIC3R_START_GCODE": "G28 ; home\\nM109 S[first_layer_temperature]\\n",
    "SLIC3R_PP_HOST": "File",
    "SLIC3R_PP_OUTPUT_NAME": "/sd/part.gcode",
    "HOME": "/root",
}


def test_environment_maps_onto_our_profile_through_the_ini_reader(tmp_path):
    settings = postprocess.settings_from_environment(PS_ENV)
    assert "pp_host" not in settings and "home" not in settings
    assert settings["first_layer_height"] == "0.3"
    profile, _, warnings = postprocess.profile_from_environment(PS_ENV, None, None)
    p, m = profile.printer, profile.material
    assert p.bed_size == (220.0, 220.0) and p.nozzle_diameter == 0.6 and p.first_layer_height == 0.3
    assert p.max_layer_height == pytest.approx(0.45)  # PrusaSlicer: 0 = 75 % of the nozzle
    assert (m.temperature, m.first_layer_temperature, m.bed_temperature) == (230.0, 235.0, 85.0)
    assert p.start_gcode == "G28 ; home\nM109 S{first_layer_temperature}\n"
    assert profile.print.infill_pattern == "triangles" and "stars" in warnings[0]
    # the adapter's ini reads exactly like a PrusaSlicer export of the same settings
    from gcodegen.profile import read_prusaslicer_ini

    (tmp_path / "adapter.ini").write_text(postprocess.settings_as_ini(settings))
    (tmp_path / "export.ini").write_text("# generated by PrusaSlicer 2.5.0\n" + "".join(f"{k} = {v}\n" for k, v in settings.items()))
    assert read_prusaslicer_ini(tmp_path / "adapter.ini") == read_prusaslicer_ini(tmp_path / "export.ini")


def test_unmapped_flavour_needs_and_takes_a_set_override():
    env = dict(PS_ENV, SLIC3R_GCODE_FLAVOR="reprap")
    with pytest.raises(UserError, match="gcode_flavor = reprap"):
        postprocess.profile_from_environment(env, None, None)
    profile, _, _ = postprocess.profile_from_environment(env, None, None, ["printer.flavor=klipper"])
    assert profile.printer.flavor == "klipper"


def test_prusaslicer_layer_height_is_the_analysis_d_max():
    profile, settings, _ = postprocess.profile_from_environment(PS_ENV, None, None)
    args = postprocess.build_parser().parse_args(["--model", "x.stl", "f.gcode"])
    options = options_module.analysis_options_for(args, profile, d_max_default=postprocess._layer_height(settings))
    assert (options.d_min, options.d_max, options.first_layer) == (0.1, 0.2, 0.3)


@pytest.fixture
def gcode_file(tmp_path):
    path = tmp_path / "part.gcode"
    path.write_text("; generated by PrusaSlicer 2.5.0\nG28\n")
    return path


def test_replaces_the_gcode_in_place(tmp_path, gcode_file, monkeypatch, capsys):
    calls = []

    def fake_slice_file(stl, out, profile, options):
        calls.append((stl, out, profile.printer.nozzle_diameter, options.d_max))
        Path(out).write_text("; generated by stl2gcode test\n")
        return {"layers": 1}

    monkeypatch.setattr(postprocess, "pipeline_slice_file", lambda: fake_slice_file)
    stl = tmp_path / "part.stl"
    stl.write_bytes(b"solid x\nendsolid x\n")
    assert postprocess.main(["--model", str(stl), str(gcode_file)], PS_ENV) == 0
    assert gcode_file.read_text() == "; generated by stl2gcode test\n"
    assert calls[0][0] == str(stl) and calls[0][2:] == (0.6, 0.2)
    assert os.path.dirname(calls[0][1]) == str(tmp_path)  # temp file beside the G-code, renamed over it
    assert sorted(p.name for p in tmp_path.iterdir()) == ["part.gcode", "part.stl"]


@pytest.mark.parametrize("failure", ["user", "bug", "empty"])
def test_any_failure_leaves_prusaslicers_gcode_untouched(tmp_path, gcode_file, monkeypatch, capsys, failure):
    def failing_slice_file(stl, out, profile, options):
        Path(out).write_text("half written")
        if failure == "user":
            raise UserError("the part does not fit")
        if failure == "bug":
            raise ZeroDivisionError("oops\nsecond line")
        Path(out).write_text("")
        return {}

    monkeypatch.setattr(postprocess, "pipeline_slice_file", lambda: failing_slice_file)
    stl = tmp_path / "part.stl"
    stl.write_bytes(b"solid x\nendsolid x\n")
    before = gcode_file.read_bytes()
    code = postprocess.main(["--model", str(stl), str(gcode_file)], PS_ENV)
    err = capsys.readouterr().err
    assert code != 0
    assert gcode_file.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["part.gcode", "part.stl"]
    assert len(err.strip().splitlines()) == 1 and "unchanged" in err and "/sd/part.gcode" in err


@pytest.mark.parametrize("argv, message", [
    (["--model", "/no/such/part.stl", "GCODE"], "no such file"),
    (["--model", "MODEL"], "no G-code file given"),
])
def test_bad_arguments_fail_cleanly(tmp_path, gcode_file, capsys, argv, message):
    stl = tmp_path / "part.stl"
    stl.write_bytes(b"solid x\nendsolid x\n")
    argv = [str(gcode_file) if a == "GCODE" else str(stl) if a == "MODEL" else a for a in argv]
    before = gcode_file.read_bytes()
    assert postprocess.main(argv, PS_ENV) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
    assert gcode_file.read_bytes() == before


def test_no_prusaslicer_environment_is_a_user_error(tmp_path, gcode_file, capsys):
    stl = tmp_path / "part.stl"
    stl.write_bytes(b"solid x\nendsolid x\n")
    assert postprocess.main(["--model", str(stl), str(gcode_file)], {"HOME": "/root"}) == 2
    assert "SLIC3R_" in capsys.readouterr().err


def _script_command() -> list[str]:
    """How PrusaSlicer should call the post-processor: the console script if installed, else `python -m`."""
    script = Path(sys.executable).with_name("stl2gcode-postprocess")
    return [str(script)] if script.exists() else [sys.executable, "-m", "plugin.prusaslicer.postprocess"]


def _post_process_ini(tmp_path: Path, model: Path, extra: dict | None = None) -> Path:
    """A PrusaSlicer .ini whose post_process runs our script. The value is shell words (PrusaSlicer runs
    it with $SHELL -c, appending the quoted G-code path), written as a C-style quoted string so that
    spaces, ';' and quotes in paths survive PrusaSlicer's own parsing."""
    extra = extra or {}
    command = " ".join(shlex.quote(w) for w in [*_script_command(), "--model", str(model)])
    quoted = '"' + command.replace("\\", "\\\\").replace('"', '\\"') + '"'
    ini = tmp_path / "post process.ini"
    # first_layer_height: PrusaSlicer's built-in 0.35 mm on its 0.4 mm nozzle is more than the 0.8 × nozzle
    # stl2gcode allows (its vendor profiles print 0.2 mm)
    ini.write_text(f"post_process = {quoted}\ngcode_flavor = marlin2\nfill_pattern = gyroid\nfirst_layer_height = 0.2\n"
                   + "".join(f"{k} = {v}\n" for k, v in extra.items()))
    return ini


def _prusaslicer_with_script(tmp_path: Path, model: Path, stl: Path, extra: dict | None = None):
    exe = require_program("prusa-slicer")
    out = tmp_path / "out dir" / "part.gcode"
    out.parent.mkdir()
    result = subprocess.run(
        [exe, "--datadir", str(tmp_path / "ps"), "--loglevel", "1", "--load", str(_post_process_ini(tmp_path, model, extra)),
         *FAST, "--export-gcode", str(stl), "--output", str(out)],
        capture_output=True, text=True, timeout=600, cwd=tmp_path,
    )
    return result, out


@pytest.fixture(scope="module")
def plate_stl(tmp_path_factory):
    pytest.importorskip("manifold3d")
    from tests.fixtures.parts import plate_through_holes, save_part

    path = tmp_path_factory.mktemp("plate with space") / "plate.stl"
    save_part(path, plate_through_holes())
    return path


def test_prusaslicer_runs_the_script_and_gets_our_gcode(tmp_path, plate_stl):
    try:
        postprocess.pipeline_slice_file()
    except UserError as exc:
        pytest.skip(f"the slicing pipeline is not there yet: {exc}")
    result, out = _prusaslicer_with_script(tmp_path, plate_stl, plate_stl)
    assert result.returncode == 0, result.stderr[-2000:]
    text = out.read_text()
    assert text.startswith("; generated by stl2gcode"), text[:200]
    assert "PrusaSlicer" not in text.splitlines()[0]
    assert "; hole_aware = yes" in text


def test_prusaslicer_stock_mk3s_gcode_through_the_script(tmp_path, plate_stl):
    """PrusaSlicer's stock MK3S start and end G-code ({if}, regular expressions, arithmetic) no longer stop
    the post-processor: they are evaluated for our print (tests/fixtures/prusaslicer_mk3s.ini)."""
    ini = REPO / "tests" / "fixtures" / "prusaslicer_mk3s.ini"
    extra = dict(line.split(" = ", 1) for line in ini.read_text().split("\n") if " = " in line and not line.startswith("#"))
    for key in ("gcode_flavor", "first_layer_height"):
        extra.pop(key)
    result, out = _prusaslicer_with_script(tmp_path, plate_stl, plate_stl, extra)
    assert result.returncode == 0, result.stderr[-2000:]
    lines = out.read_text().split("\n")
    assert lines[0].startswith("; generated by stl2gcode")
    assert 'M862.3 P "MK3S" ; printer model check' in lines and "M907 E430 ; set extruder motor current" in lines
    top = max(float(l[3:]) for l in lines if l.startswith(";Z:"))
    assert f"G1 Z{top + 1:g} F720 ; Move print head up" in lines  # our print's max_layer_z, not PrusaSlicer's


def test_prusaslicer_keeps_its_gcode_when_the_script_fails(tmp_path, plate_stl):
    result, out = _prusaslicer_with_script(tmp_path, tmp_path / "missing part.stl", plate_stl)
    assert result.returncode != 0
    assert out.read_text().startswith("; generated by PrusaSlicer")
    assert "stl2gcode-postprocess: error: --model" in result.stderr + result.stdout


# ---------------------------------------------------------------------------------------------
# PrusaSlicer's G-code viewer on our G-code

#: PrusaSlicer 2.5's feature-type colours (GCodeViewer's Extrusion_Role_Colors × 255), as its legend draws them
VIEWER_COLOURS = {
    "Perimeter": (255, 230, 77),
    "External perimeter": (255, 125, 56),
    "Overhang perimeter": (31, 31, 255),
    "Internal infill": (176, 48, 41),
    "Solid infill": (150, 84, 204),
    "Top solid infill": (240, 64, 64),
    "Bridge infill": (77, 128, 186),
    "Skirt/Brim": (0, 135, 110),
    "Support material": (0, 255, 0),
    "Custom": (94, 209, 148),
}


def en_us_locale(tmp: Path) -> dict:
    """LOCPATH/LANG for an en_US.UTF-8 locale built in `tmp`: without one, PrusaSlicer opens a modal
    "switching to language en_US failed" dialog in front of everything."""
    localedef = require_program("localedef")
    result = subprocess.run([localedef, "-i", "en_US", "-f", "UTF-8", str(tmp / "en_US.UTF-8")], capture_output=True, text=True)
    if not (tmp / "en_US.UTF-8").is_dir():
        pytest.skip(f"localedef could not build en_US.UTF-8 (apt install locales): {result.stderr.strip()[-200:]}")
    return {"LOCPATH": str(tmp), "LANG": "en_US.UTF-8", "LC_ALL": "en_US.UTF-8"}


def test_prusaslicer_gcode_viewer_draws_our_features(tmp_path):
    """PrusaSlicer's own G-code viewer (`prusa-slicer --gcodeviewer`, real OpenGL under Xvfb) opens our
    G-code: its legend lists exactly our feature types, in its colours, and it draws the toolpaths."""
    exe = require_program("prusa-slicer")
    require_program("xvfb-run")
    from plugin.cli import main

    gcode = tmp_path / "bracket.gcode"
    assert main([str(Path(__file__).parent.parent / "examples" / "bracket.stl"), "-o", str(gcode)]) == 0
    ours = set(re.findall(r"^;TYPE:(.+)$", gcode.read_text(), re.M))
    assert {"Perimeter", "External perimeter", "Internal infill", "Skirt/Brim"} <= ours <= set(VIEWER_COLOURS)

    screen, datadir, locales = tmp_path / "screen", tmp_path / "datadir", tmp_path / "locales"
    for folder in (screen, datadir, locales):
        folder.mkdir()
    env = {**os.environ, **en_us_locale(locales)}
    proc = subprocess.Popen(
        ["xvfb-run", "-a", "-s", f"-screen 0 1280x900x24 -fbdir {screen}", exe, "--datadir", str(datadir),
         "--gcodeviewer", str(gcode)],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )
    found: dict[str, int] = {}
    shades = 0
    try:
        deadline = time.time() + 150
        while time.time() < deadline and proc.poll() is None:
            time.sleep(2.0)
            frame = screen / "Xvfb_screen0"
            if not frame.exists():
                continue
            rgb = read_xwd(frame)
            found = {name: int((rgb == colour).all(axis=2).sum()) for name, colour in VIEWER_COLOURS.items()}
            lit = rgb[(rgb[..., 0].astype(int) - rgb[..., 1:].max(axis=2) > 60)]  # red-orange toolpaths, shaded
            shades = len(np.unique(lit, axis=0))
            if all(found[name] >= 150 for name in ours) and shades > 200:
                break
    finally:
        os.killpg(proc.pid, 15)
        proc.wait(timeout=30)
    # each legend swatch is 14 × 14 pixels of the type's exact colour; the legend lists only types in the file
    assert {name for name, count in found.items() if count >= 150} == ours, found
    assert shades > 200, f"{shades} shades of the toolpaths' colours: the 3D view drew nothing"
