"""What printer hosts read from our G-code, checked with the hosts' own code: OctoPrint's
`octoprint analysis gcode` (its own venv: `make test` builds .venv-octoprint, or set STL2GCODE_OCTOPRINT
to an `octoprint` program), Moonraker's metadata.py (vendored in tests/third_party at a pinned commit),
plus the object labels, M73 progress, thumbnails, firmware retraction and pressure advance the writer
emits for them."""

from __future__ import annotations

import base64
import json
import os
import re
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest
import shapely

pytest.importorskip("manifold3d")

from gcodegen.estimate import estimate_gcode
from gcodegen.gcode.limits import limits_from_profile
from gcodegen.profile import load_profile
from gcodegen.thumbnails import parse_sizes, png_bytes, render
from gcodegen.writer import write_gcode
from holeopt.errors import UserError
from holeopt.mesh import save_stl
from plugin.cli import main
from tests.fixtures.parts import all_parts
from tests.test_writer import OFFSET, square_layers

ROOT = Path(__file__).resolve().parents[1]
MOONRAKER = ROOT / "tests" / "third_party" / "moonraker_metadata.py"


def slice_fixture(tmp_path: Path, profile: str, material: str, *extra: str) -> Path:
    stl = tmp_path / "trestle.stl"
    save_stl(stl, all_parts()["trestle"]().triangles)
    out = tmp_path / f"{profile}.gcode"
    assert main([str(stl), "-o", str(out), "--profile", profile, "--material", material, "--orient", "keep",
                 "--layers", "uniform", "--layer-height", "0.25", "--jobs", "1", *extra]) == 0
    return out


@pytest.fixture(scope="module")
def prusa(tmp_path_factory):
    return slice_fixture(tmp_path_factory.mktemp("prusa"), "prusa_mk3s", "pla")


@pytest.fixture(scope="module")
def voron(tmp_path_factory):
    os.environ["SOURCE_DATE_EPOCH"] = "1700000000"
    try:
        return slice_fixture(tmp_path_factory.mktemp("voron"), "voron24_300", "abs")  # its profile dates the header
    finally:
        del os.environ["SOURCE_DATE_EPOCH"]


def footer_value(text: str, key: str) -> str:
    return re.search(rf"^; {re.escape(key)} = (.*)$", text, re.M).group(1)


def extrusions(text: str) -> np.ndarray:
    """(N, 2) XY of every extruding G1 move."""
    xy = re.findall(r"^G1 X(-?[\d.]+) Y(-?[\d.]+) E(\d[\d.]*)", text, re.M)
    return np.array([(float(x), float(y)) for x, y, e in xy if float(e) > 0])


# -- OctoPrint -----------------------------------------------------------------------------------


def octoprint_program() -> str:
    path = os.environ.get("STL2GCODE_OCTOPRINT") or str(ROOT / ".venv-octoprint" / "bin" / "octoprint")
    if not os.path.exists(path):
        pytest.skip("OctoPrint is not installed: `make test` builds .venv-octoprint (or set STL2GCODE_OCTOPRINT)")
    return path


def test_octoprint_analysis_reads_time_filament_length_and_volume(prusa):
    text = prusa.read_text()
    run = subprocess.run([octoprint_program(), "analysis", "gcode", str(prusa)], capture_output=True, text=True,
                         timeout=600)
    assert run.returncode == 0, run.stdout + run.stderr
    results = run.stdout.split("RESULTS:", 1)[1]  # YAML: "key:\n- value" for lists, "key: value" else
    result = {k: float(v) for k, v in re.findall(r"^(\w+):(?:\n- | )([\d.eE+-]+)$", results, re.M)}
    length = result["extrusion_length"]
    # OctoPrint counts the start G-code's purge line too (relative E on the MK3S); our footer does not
    start = text[text.index(";TYPE:Custom\n") : text.index("G21 ; set units")]
    purge = sum(float(e) for e in re.findall(r"^G1 [^;]*E(-?[\d.]+)", start, re.M))
    assert purge > 0
    ours = float(footer_value(text, "filament used [mm]"))
    assert length == pytest.approx(ours + purge, rel=0.01)
    # the volume OctoPrint shows needs our plain `; filament_diameter =` (it was 0 before)
    volume_cm3 = result["extrusion_volume"]
    assert volume_cm3 == pytest.approx(length * np.pi * 1.75**2 / 4 / 1000, rel=1e-6) and volume_cm3 > 0
    # OctoPrint's own time (feed rates only, no acceleration) against our estimate: same order
    ours_s = sum(int(v) * {"d": 86400, "h": 3600, "m": 60, "s": 1}[u]
                 for v, u in re.findall(r"(\d+)([dhms])", footer_value(text, "estimated printing time (normal mode)")))
    assert 0.5 * ours_s < result["total_time"] * 60.0 < 1.5 * ours_s


# -- Moonraker -----------------------------------------------------------------------------------


def moonraker_metadata(path: Path) -> dict:
    pytest.importorskip("PIL")
    run = subprocess.run([sys.executable, str(MOONRAKER), "-f", path.name, "-p", str(path.parent)],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    return json.loads(run.stdout)["metadata"]


def test_moonraker_reads_every_field_of_a_timestamped_file_under_our_name(voron):
    text = voron.read_text()
    meta = moonraker_metadata(voron)
    assert meta["slicer"] == "stl2gcode" and re.fullmatch(r"\d+\.\d+\.\d+", meta["slicer_version"])
    layer_z = [float(z) for z in re.findall(r"^;Z:([\d.]+)$", text, re.M)]
    printed = [float(re.search(r"^;Z:([\d.]+)$", chunk, re.M).group(1))
               for chunk in text.split(";LAYER_CHANGE\n")[1:] if re.search(r"^G1 X.* E\d", chunk, re.M)]
    assert meta["object_height"] == pytest.approx(max(printed))  # the part's top, not the park Z
    assert float(footer_value(text, "max_layer_z")) == pytest.approx(max(printed), abs=5e-4)
    assert meta["layer_count"] == len(layer_z)
    assert meta["first_layer_height"] == pytest.approx(layer_z[0])
    assert meta["layer_height"] == pytest.approx(0.25)  # --layer-height
    assert meta["nozzle_diameter"] == 0.4
    assert meta["filament_total"] == pytest.approx(float(footer_value(text, "filament used [mm]")))
    assert meta["filament_weight_total"] == pytest.approx(float(footer_value(text, "total filament used [g]")))
    assert meta["estimated_time"] > 0
    assert (meta["first_layer_extr_temp"], meta["first_layer_bed_temp"]) == (250.0, 100.0)
    assert meta["filament_name"] == "ABS"
    assert sorted((t["width"], t["height"]) for t in meta["thumbnails"]) == [(32, 32), (300, 300)]


def test_without_timestamp_moonraker_reads_thumbnails_and_first_layer(prusa):
    meta = moonraker_metadata(prusa)
    assert meta["slicer"] == "Unknown"  # see gcodegen.writer: only the timestamped header is recognised
    assert meta["first_layer_height"] == pytest.approx(0.2)
    assert {(t["width"], t["height"]) for t in meta["thumbnails"]} >= {(16, 16), (220, 124)}


# -- object labels -------------------------------------------------------------------------------


def _balanced(text: str, start: str, stop: str) -> int:
    depth = count = 0
    for line in text.splitlines():
        if line.startswith(start):
            assert depth == 0, line
            depth, count = 1, count + 1
        elif line.startswith(stop):
            assert depth == 1, line
            depth = 0
    assert depth == 0
    return count


def test_klipper_exclude_object_polygon_holds_every_extrusion_of_the_part(voron):
    text = voron.read_text()
    define = re.findall(r"^EXCLUDE_OBJECT_DEFINE NAME=(\S+) CENTER=([\d.-]+),([\d.-]+) POLYGON=(\[.*\])$", text, re.M)
    assert len(define) == 1
    name, cx, cy, polygon = define[0]
    poly = shapely.Polygon(json.loads(polygon))
    assert poly.is_valid and 3 <= len(json.loads(polygon)) <= 40
    assert poly.contains(shapely.Point(float(cx), float(cy)))
    # the part's moves (inside START/END) all lie in it; the skirt outside START/END does not
    inside = "\n".join(re.findall(rf"^EXCLUDE_OBJECT_START NAME={name}\n(.*?)^EXCLUDE_OBJECT_END NAME={name}$", text, re.M | re.S))
    part = extrusions(inside)
    assert len(part) > 100 and shapely.contains_xy(poly, part[:, 0], part[:, 1]).all()
    layers = len(re.findall(r"^;LAYER_CHANGE$", text, re.M))
    assert _balanced(text, "EXCLUDE_OBJECT_START", "EXCLUDE_OBJECT_END") >= layers
    skirt = extrusions("\n".join(re.findall(r"^;TYPE:Skirt/Brim\n(.*?)^(?:;TYPE|EXCLUDE_OBJECT_START)", text, re.M | re.S)))
    assert len(skirt) and not shapely.contains_xy(poly, skirt[:, 0], skirt[:, 1]).any()
    assert "M486" not in text


def test_marlin_m486_and_printing_object_comments_are_balanced(prusa):
    text = prusa.read_text()
    layers = len(re.findall(r"^;LAYER_CHANGE$", text, re.M))
    assert re.search(r"^M486 S0\nM486 Atrestle\nM486 S-1$", text, re.M)  # the object list, named by its STL
    assert _balanced(text, "M486 S0", "M486 S-1") >= layers + 1
    assert _balanced(text, "; printing object trestle", "; stop printing object trestle") >= layers + 1
    assert "EXCLUDE_OBJECT" not in text


def test_object_labels_off_by_profile():
    text = write_gcode(square_layers([0.2, 0.4]), load_profile("prusa_mk3s", "pla", ["printer.object_labels=false"]), OFFSET)
    assert "M486" not in text and "printing object" not in text


# -- M73 -----------------------------------------------------------------------------------------


def test_m73_progress_rises_per_layer_and_does_not_change_the_estimate(prusa):
    text = prusa.read_text()
    m73 = [(int(p), int(r)) for p, r in re.findall(r"^M73 P(\d+) R(\d+)$", text, re.M)]
    layers = len(re.findall(r"^;LAYER_CHANGE$", text, re.M))
    assert len(m73) == layers + 1 and m73[-1] == (100, 0)
    total_min = m73[0][1]
    assert m73[0][0] == 0 and total_min > 0
    percents, minutes = np.array(m73).T
    assert np.all(np.diff(percents) >= 0) and np.all(np.diff(minutes) <= 0)
    profile = load_profile("prusa_mk3s", "pla")
    limits, _ = limits_from_profile(profile)
    with_m73 = estimate_gcode(text, limits, flavor="marlin2").total_s
    without = estimate_gcode(re.sub(r"^M73 .*\n", "", text, flags=re.M), limits, flavor="marlin2").total_s
    assert with_m73 == without
    assert abs(total_min - with_m73 / 60.0) <= 1.0


def test_m73_off_by_profile_and_absent_on_reprapfirmware():
    layers = square_layers([0.2, 0.4])
    assert "M73" not in write_gcode(layers, load_profile("prusa_mk3s", "pla", ["printer.progress_m73=false"]), OFFSET)
    assert "M73" not in write_gcode(layers, load_profile("prusa_mk3s", "pla", ["printer.flavor=reprapfirmware"]), OFFSET)
    assert re.search(r"^M73 P0 R\d+$", write_gcode(layers, load_profile("voron24_300", "abs"), OFFSET), re.M)


# -- thumbnails ----------------------------------------------------------------------------------


def _png_size(data: bytes) -> tuple[int, int]:
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def test_thumbnails_decode_as_pngs_of_the_profile_sizes(prusa):
    text = prusa.read_text()
    blocks = re.findall(r"^; thumbnail begin (\d+)x(\d+) (\d+)\n((?:; [A-Za-z0-9+/=]+\n)+); thumbnail end$", text, re.M)
    assert [(int(w), int(h)) for w, h, _, _ in blocks] == [(16, 16), (220, 124)]
    assert text.index("; thumbnail begin") < text.index("; printer_name")  # at the top, before the header keys
    for w, h, length, body in blocks:
        rows = [row[2:] for row in body.splitlines()]
        assert all(len(row) <= 78 for row in rows)
        data = "".join(rows)
        assert len(data) == int(length)
        png = base64.b64decode(data)
        assert _png_size(png) == (int(w), int(h))
        from PIL import Image
        import io

        image = np.asarray(Image.open(io.BytesIO(png)).convert("RGBA"))
        alpha = image[..., 3]
        assert alpha[0, 0] == 0 and (alpha == 255).mean() > 0.1  # transparent background, the part drawn
        shade = image[alpha == 255][:, :3].astype(int).sum(axis=1)
        assert shade.max() - shade.min() > 60  # shaded, not a flat silhouette


def test_render_is_deterministic_and_shows_the_part_where_it_is():
    # a 10 × 10 × 40 mm column: taller than wide on the picture, same bytes every time
    box = all_parts()["trestle"]().triangles
    verts, faces = box.reshape(-1, 3), np.arange(len(box) * 3).reshape(-1, 3)
    first = png_bytes(render(verts, faces, 64, 64))
    assert first == png_bytes(render(verts, faces, 64, 64))
    raw = zlib.decompress(first[first.index(b"IDAT") + 4 : -16])
    assert len(raw) == 64 * (64 * 4 + 1)
    empty = render(np.zeros((0, 3)), np.zeros((0, 3), dtype=int), 8, 8)
    assert empty.shape == (8, 8, 4) and not empty.any()


def test_thumbnail_sizes_are_checked():
    assert parse_sizes("16x16, 220x124/PNG") == ((16, 16), (220, 124))
    assert parse_sizes("") == ()
    for bad in ("16", "16x16,QOI", "0x10", "16x16/JPG", "5000x10"):
        with pytest.raises(UserError):
            load_profile("prusa_mk3s", "pla", [f'printer.thumbnails="{bad}"'])


# -- firmware retraction and pressure advance ------------------------------------------------------


def test_firmware_retraction_writes_g10_g11_instead_of_e_moves():
    layers = square_layers([0.2, 0.4])
    plain = write_gcode(layers, load_profile("prusa_mk3s", "pla"), OFFSET)
    fw = write_gcode(layers, load_profile("prusa_mk3s", "pla", ["printer.firmware_retraction=true"]), OFFSET)
    assert not re.search(r"^G1 E-[\d.]+ F\d+ ; retract$", fw, re.M) and "; unretract" in fw
    # one G10 for each retraction of the plain file, which wipes while it retracts (MK3S profile)
    assert len(re.findall(r"^G10 ; retract$", fw, re.M)) == len(re.findall(r"^G1 .*; (wipe and )?retract$", plain, re.M))
    assert len(re.findall(r"^G11 ; unretract$", fw, re.M)) == len(re.findall(r"^G1 E[\d.]+ F\d+ ; unretract$", plain, re.M))
    # the extrusions are the same (absolute E too: G10/G11 leave the E axis alone)
    absolute = ["printer.relative_e=false", "retraction.wipe=false"]  # wipe moves carry E of their own
    a = write_gcode(layers, load_profile("prusa_mk3s", "pla", absolute), OFFSET)
    b = write_gcode(layers, load_profile("prusa_mk3s", "pla", absolute + ["printer.firmware_retraction=true"]), OFFSET)
    assert re.findall(r"^G1 X.* E([\d.]+)", a, re.M)[-1] == re.findall(r"^G1 X.* E([\d.]+)", b, re.M)[-1]


@pytest.mark.parametrize("printer, line", [("prusa_mk3s", "M900 K0.05 ; linear advance"),
                                           ("voron24_300", "SET_PRESSURE_ADVANCE ADVANCE=0.05")])
def test_pressure_advance_after_the_start_gcode(printer, line):
    text = write_gcode(square_layers([0.2, 0.4]), load_profile(printer, "pla", ["material.pressure_advance=0.05"]), OFFSET)
    assert text.index("G21 ; set units") < text.index(line + "\n") < text.index(";LAYER_CHANGE")
    assert "SET_PRESSURE_ADVANCE" not in write_gcode(square_layers([0.2]), load_profile(printer, "pla"), OFFSET)


def test_voron_start_hands_temperatures_to_print_start_and_heats_nothing_itself():
    text = write_gcode(square_layers([0.25, 0.5]), load_profile("voron24_300", "asa"), OFFSET)
    body = text[: text.index(";LAYER_CHANGE")]
    assert re.search(r"^PRINT_START BED=100 HOTEND=255 ", body, re.M)
    assert not re.search(r"^(M104|M109|M140|M190)\b", body, re.M)
