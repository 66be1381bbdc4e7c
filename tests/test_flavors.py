"""gcodegen.gcode.flavors: every flavour resolves, its names round-trip through PrusaSlicer (.ini
import, 3MF export sliced by the real prusa-slicer) and Cura (our ;FLAVOR: header, CuraEngine's,
the Cura plugin's settings mapping, inside Cura without gcodegen), and the writer writes what its
row says."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from gcodegen.estimate import detect_flavor, estimate_gcode
from gcodegen.gcode import flavors
from gcodegen.gcode.flavors import FLAVORS, NAMES, flavor
from gcodegen.profile import SCHEMA, load_profile, read_prusaslicer_ini
from gcodegen.toolpath import LayerPaths, Path
from gcodegen.writer import write_gcode
from holeopt.errors import UserError
from tests.conftest import REPO, require_program

SQUARE = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
#: PrusaSlicer 2.5 has no Klipper flavour: a Klipper printer's 3MF gets marlin2 (the G-code Klipper takes)
PRUSASLICER_25_LOSES = {"klipper": "marlin2"}


def _profile(name: str, *overrides: str):
    return load_profile("prusa_mk3s", "pla", [f"printer.flavor={name}", *overrides])


def _gcode(name: str, comment_style: str = "prusaslicer") -> str:
    """Two layers of a square for the MK3S with `name`'s flavour; the start G-code only homes, so the
    writer heats (PLA: 215 °C hotend, 60 °C bed)."""
    layers = [LayerPaths(i, 0.2 * (i + 1), 0.2, [Path("perimeter", SQUARE, True, 0.45)]) for i in range(2)]
    profile = _profile(name, 'printer.start_gcode="G28"')
    return write_gcode(layers, profile, (100.0, 100.0), comment_style=comment_style)


@pytest.mark.parametrize("row", FLAVORS, ids=NAMES)
def test_every_flavour_resolves_by_name_and_alias(row):
    assert flavor(row.name) is row and flavor(row.name.upper()) is row and flavor(row) is row
    for alias in row.aliases:
        assert flavor(alias) is row
    assert flavor(row.estimate_as).estimate_as == row.estimate_as  # the estimator reads it as a flavour it knows
    assert row.limits_commands in ("marlin", "klipper", "reprapfirmware") and row.m204 in ("P/R/T", "S/T", "S")
    assert row.object_labels in ("exclude_object", "m486", "m486_rrf", None) and row.progress in ("m73", None)
    assert row.pressure_advance is None or row.pressure_advance.count("{}") == 1


def test_names_are_unique_and_the_profile_schema_takes_them():
    keys = [k for f in FLAVORS for k in (f.name, *f.aliases)]
    assert len(keys) == len(set(keys))
    assert SCHEMA["printer"]["flavor"][2] == ("choice", NAMES) and SCHEMA["printer"]["flavor"][1] == NAMES[0]


def test_unknown_flavour_is_one_line_with_a_suggestion():
    with pytest.raises(UserError, match=r"printer.flavor must be one of marlin2, .*got 'klipers'; did you mean klipper\?"):
        flavor("klipers")
    with pytest.raises(UserError, match="did you mean marlin"):
        load_profile("prusa_mk3s", "pla", ["printer.flavor=marlim"])


@pytest.mark.parametrize("row", FLAVORS, ids=NAMES)
def test_the_writer_writes_what_the_row_says(row):
    text = _gcode(row.name)
    lines = text.splitlines()
    heating = [row.bed_set.format(t="60"), row.hotend_set.format(t="215"), *(line.format(t="60") for line in row.bed_wait),
               *(line.format(t="215") for line in row.hotend_wait)]
    at = lines.index(heating[0])
    assert lines[at : at + len(heating)] == heating
    limit_command = {"marlin": "M201 ", "klipper": "SET_VELOCITY_LIMIT ", "reprapfirmware": "M566 "}[row.limits_commands]
    assert any(line.startswith(limit_command) for line in lines)
    assert (row.select_tool in lines) if row.select_tool else not any(line.startswith("T0 ") for line in lines)
    # the estimator reads back the limits the writer sent, the way this flavour's firmware does
    est = estimate_gcode(text, flavor=row.name)
    assert est.limits_from_gcode and est.flavor == row.estimate_as
    assert detect_flavor(text) == row.estimate_as


@pytest.mark.parametrize("row", FLAVORS, ids=NAMES)
def test_prusaslicer_ini_import(tmp_path, row):
    for name in row.prusaslicer_names:
        ini = tmp_path / f"{name}.ini"
        ini.write_text(f"gcode_flavor = {name}\n")
        assert read_prusaslicer_ini(ini)["printer"]["flavor"] == row.name
    assert flavors.from_prusaslicer(row.prusaslicer).name == PRUSASLICER_25_LOSES.get(row.name, row.name)


def test_an_unknown_prusaslicer_flavour_names_the_known_ones(tmp_path):
    ini = tmp_path / "p.ini"
    ini.write_text("gcode_flavor = sailfish\n")
    with pytest.raises(UserError, match="gcode_flavor = sailfish is not supported; supported: klipper, marlin"):
        read_prusaslicer_ini(ini)


@pytest.mark.parametrize("row", FLAVORS, ids=NAMES)
def test_3mf_export_round_trips_through_prusaslicer(tmp_path, row):
    """The 3MF's gcode_flavor is what PrusaSlicer 2.5 slices with, and what we import back."""
    from plugin.prusaslicer import threemf
    from tests.test_prusaslicer import box_mesh, run_prusaslicer, stepped_table

    require_program("prusa-slicer")
    mesh, table = box_mesh(), stepped_table(5.0)
    project = threemf.build_project(mesh.vertices, mesh.faces, table.tops, table.heights, _profile(row.name), "box", 0.07, 0.25)
    assert project.config["gcode_flavor"] == row.prusaslicer
    path = tmp_path / "box.3mf"
    path.write_bytes(project.data)
    gcode = run_prusaslicer(path, tmp_path / "box.gcode", datadir=tmp_path / "ps")
    assert f"; gcode_flavor = {row.prusaslicer}" in gcode
    ini = tmp_path / "back.ini"
    ini.write_text(f"gcode_flavor = {row.prusaslicer}\n")
    assert read_prusaslicer_ini(ini)["printer"]["flavor"] == PRUSASLICER_25_LOSES.get(row.name, row.name)
    assert detect_flavor(gcode) == flavor(PRUSASLICER_25_LOSES.get(row.name, row.name)).estimate_as


@pytest.mark.parametrize("row", FLAVORS, ids=NAMES)
def test_cura_header_and_names(row):
    text = _gcode(row.name, comment_style="cura")
    assert text.startswith(f";FLAVOR:{row.cura}\n")
    # Cura has one Marlin flavour and none for Klipper: a Cura-style header names marlin2 for both Marlins
    # and Klipper, whose files the estimator still tells by their SET_VELOCITY_LIMIT
    assert flavors.from_cura(row.cura) in (row, flavor("marlin2"))
    expected = "klipper" if row.limits_commands == "klipper" else flavors.from_cura(row.cura).estimate_as
    assert detect_flavor(text) == expected
    for name in row.cura_names:
        assert flavors.from_cura(name) is row


def _plugin_settings():
    src = REPO / "plugin" / "cura" / "StlToGcodeHoles"
    sys.path.insert(0, str(src))
    try:
        import settings
    finally:
        sys.path.remove(str(src))
    return settings


@pytest.mark.parametrize("row", FLAVORS, ids=NAMES)
def test_cura_plugin_maps_every_cura_name(row):
    settings = _plugin_settings()
    for name in row.cura_names:
        mapped = settings.map_settings({"machine_gcode_flavor": name})
        assert mapped.printer["printer"]["flavor"] == row.name and not any("flavor" in n for n in mapped.notes)
    griffin = settings.map_settings({"machine_gcode_flavor": "Griffin"})
    assert griffin.printer["printer"]["flavor"] == NAMES[0] and any("'Griffin' has no stl2gcode equivalent" in n for n in griffin.notes)


def test_curaengine_flavour_headers_read_back(tmp_path):
    """CuraEngine's own ;FLAVOR: lines name our flavours (RepRap (RepRap) → reprapfirmware)."""
    exe = require_program("CuraEngine")
    resources = "/usr/share/cura/resources"
    definition = f"{resources}/definitions/creality_ender3.def.json"
    if not os.path.exists(definition):
        pytest.skip(f"{definition} missing (apt install cura)")
    from holeopt.mesh import save_stl
    from tests.test_estimate import _box_triangles

    stl = tmp_path / "box.stl"
    save_stl(stl, _box_triangles(10.0, 10.0, 2.0) + np.array([100.0, 100.0, 0.0]))
    env = dict(os.environ, CURA_ENGINE_SEARCH_PATH=f"{resources}/definitions:{resources}/extruders")
    for cura_name, ours in (("RepRap (Marlin/Sprinter)", "marlin2"), ("RepRap (RepRap)", "reprapfirmware")):
        out = tmp_path / "box.gcode"
        subprocess.run([exe, "slice", "-j", definition, "-s", f"machine_gcode_flavor={cura_name}", "-e0",
                        "-s", "machine_nozzle_size=0.4", "-l", str(stl), "-o", str(out)],
                       capture_output=True, check=True, timeout=300, env=env)
        first = out.read_text().splitlines()[0]
        assert first.startswith(";FLAVOR:")
        assert flavors.from_cura(first[len(";FLAVOR:"):]).name == ours


def test_installed_cura_plugin_reads_its_copy_of_the_table(tmp_path):
    """Inside Cura there is no gcodegen: the installed plugin imports the copy beside it."""
    from plugin import cura_install

    target = cura_install.install(tmp_path / "cura", "/bin/true")
    assert (target / "flavors.py").read_bytes() == (REPO / "gcodegen" / "gcode" / "flavors.py").read_bytes()
    probe = ("import sys; sys.path.insert(0, sys.argv[1]); from StlToGcodeHoles import settings; "
             "m = settings.map_settings({'machine_gcode_flavor': 'RepRap (RepRap)'}); "
             "print(m.printer['printer']['flavor'], 'gcodegen' in sys.modules, settings.flavors.__name__)")
    # -I -S: no PYTHONPATH, no site-packages (so neither this tree nor the editable install is importable)
    out = subprocess.run([sys.executable, "-I", "-S", "-c", probe, str(target.parent)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["reprapfirmware", "False", "StlToGcodeHoles.flavors"]
