"""`stl2gcode report`: the HTML report, its figures (checked for content, not just existence) and the page
rendered by headless Chromium (all images decoded, no console message, a screenshot that is not blank)."""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import re
import subprocess

import numpy as np
import pytest

from holeopt.errors import UserError
from tests.conftest import require_program
from tests.fixtures.parts import all_parts, save_part

pytest.importorskip("matplotlib")

from plugin.report import add_arguments, run_report  # noqa: E402
from plugin.report import figures  # noqa: E402

PART = "trestle"
FAST = ["--layer-height", "0.2"]  # uniform runs at 0.2 mm keep the three slicing runs to a few seconds


def _args(argv):
    parser = argparse.ArgumentParser()
    parser.add_argument("--debug", action="store_true")
    add_arguments(parser)
    return parser.parse_args(argv)


@pytest.fixture(scope="module")
def report_run(tmp_path_factory):
    """`stl2gcode report PART.stl -o OUT` through the command's front door: (OUT, what it printed)."""
    from plugin import cli

    base = tmp_path_factory.mktemp("report")
    stl = base / f"{PART}.stl"
    save_part(stl, all_parts()[PART]())
    out = base / "out"
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert cli.main(["report", str(stl), "-o", str(out)] + FAST) == 0
    return out, printed.getvalue()


@pytest.fixture(scope="module")
def report_dir(report_run):
    return report_run[0]


@pytest.fixture(scope="module")
def doc(report_dir):
    return json.loads((report_dir / "report.json").read_text(encoding="utf-8"))


@pytest.fixture(scope="module")
def analysis():
    from holeopt.analyze import AnalyzeOptions, analyze
    from holeopt.mesh import mesh_from_triangles

    return analyze(mesh_from_triangles(all_parts()[PART]().triangles, PART), AnalyzeOptions())


def _image(path):
    from matplotlib.image import imread

    img = imread(str(path))
    assert img.ndim == 3 and img.shape[2] in (3, 4)
    return img[..., :3].astype(np.float64)


def _content(img) -> tuple[float, int]:
    """(fraction of pixels that are not near-white, number of distinct colours at 4 bits per channel)."""
    ink = (img < 0.94).any(axis=2)
    q = np.floor(img * 15.999).astype(np.int64)
    keys = q[..., 0] * 256 + q[..., 1] * 16 + q[..., 2]
    return float(ink.mean()), int(len(np.unique(keys)))


def _colour_fraction(img, hex_colour: str, tol: float = 0.06) -> float:
    rgb = np.array([int(hex_colour[i:i + 2], 16) / 255.0 for i in (1, 3, 5)])
    return float((np.abs(img - rgb).max(axis=2) < tol).mean())


# ------------------------------------------------------------------------------------------------
# the files and their numbers


def test_report_writes_page_figures_and_numbers(report_dir, doc):
    names = sorted(os.listdir(report_dir))
    assert names == sorted(["report.html", "report.json"] + list(doc["figures"]))
    assert len(doc["figures"]) == 5
    assert len(doc["holes"]) == 4  # the trestle's six walls: two of them counterbores, steps of CH1 and CH2
    keys = [c["key"] for c in doc["cases"]]
    assert keys == ["original_uniform", "optimal_uniform", "optimal_adaptive"]
    orig, opt_u, opt_a = doc["cases"]
    # the seed's comparison: the optimum lowers the WVE and the measured hole error; thin layers at the holes
    # (fewer layers than uniform ones at the minimum height) lower it again against coarse uniform layers
    assert opt_u["wve"] == opt_a["wve"] == doc["orientation"]["wve"] < orig["wve"] == doc["orientation"]["wve_original"]
    assert orig["fidelity"]["ve_twin"] > opt_u["fidelity"]["ve_twin"] > opt_a["fidelity"]["ve_twin"]
    assert orig["layer_height_max"] == opt_u["layer_height_max"] == pytest.approx(0.2)
    assert opt_a["layer_height_min"] < 0.1
    height = doc["part"]["bbox_max"][0] - doc["part"]["bbox_min"][0]  # the trestle lies on its side (θy = 90°)
    assert (doc["orientation"]["theta_x"], doc["orientation"]["theta_y"]) == (0.0, 90.0)
    # fewer layers than a uniform print at the minimum height (the holes' ranges are at it: near-vertical walls
    # come out worse at thicker layers; the rest of the part is thicker)
    assert opt_a["layers"] < 0.8 * height / doc["options"]["d_min"]
    for c in doc["cases"]:
        assert c["filament_mm"] > 100 and c["estimated_time_s"] > 60
        fid = c["fidelity"]
        assert 0 <= fid["mean_abs_dev"] < 0.5 and fid["mean_abs_dev"] <= fid["max_abs_dev"]
        assert fid["ve_twin"] > 0 and fid["ve_model"] >= 0
        assert len(c["holes"]) == 4 and all(h["d_fit"] is not None for h in c["holes"])
    assert sum(h["most_important"] for h in doc["holes"]) == 1
    # the hole-adaptive run keeps each hole's cusp within the threshold
    # every hole layer keeps its cusp under δ, but a layer at the minimum height (d_min · |n_z| > δ where δ < d_min)
    assert opt_a["max_cusp_holes"] <= max(doc["options"]["cusp"], doc["options"]["d_min"]) + 1e-9


def test_per_hole_fidelity_against_both_baselines(report_dir, doc):
    """Each hole's twin-measured error and pin in the hole-adaptive run, beside the uniform run at the same
    orientation and the part as shipped — in report.json and as a table in the page."""
    rows = doc["hole_fidelity"]
    assert [r["name"] for r in rows] == [h["name"] for h in doc["holes"]]
    by_key = {c["key"]: c for c in doc["cases"]}
    for i, r in enumerate(rows):
        assert r["error"] == by_key["optimal_adaptive"]["holes"][i]["vol_error"]
        assert r["uniform_error"] == by_key["optimal_uniform"]["holes"][i]["vol_error"]
        assert r["as_shipped_error"] == by_key["original_uniform"]["holes"][i]["vol_error"]
        assert r["vs_uniform"] == pytest.approx(r["error"] / r["uniform_error"], rel=1e-3)
        assert r["vs_as_shipped"] == pytest.approx(r["error"] / r["as_shipped_error"], rel=1e-3)
        # a pin a little under the design Ø passes; the printed layers over the hole are within the table's limits
        assert 0.8 * r["diameter"] < r["pin_diameter"] <= r["diameter"] + 0.1
        assert doc["options"]["d_min"] - 1e-6 <= r["layer_min"] <= r["layer_max"] <= doc["options"]["d_max"] + 1e-6
        assert 0 < r["floor"] < r["error"] + r["uniform_error"]
        if abs(r["tilt_deg"]) < 1:  # near-vertical holes are printed at the finest layer: not worse than uniform
            assert r["layer_max"] == pytest.approx(doc["options"]["d_min"], abs=1e-3) or r["layer_min"] < r["layer_max"]
    page = (report_dir / "report.html").read_text(encoding="utf-8")
    table = page[page.index('<table id="hole-fidelity">'):]
    table = table[:table.index("</table>")]
    assert table.count("<tr") == len(rows) + 1


def test_html_is_self_contained(report_dir, doc):
    page = (report_dir / "report.html").read_text(encoding="utf-8")
    srcs = re.findall(r'<img[^>]*\ssrc="([^"]*)"', page)
    assert len(srcs) == 5 and all(s.startswith("data:image/png;base64,") for s in srcs)
    assert not re.search(r'(src|href)="(https?:)?//', page)
    import html

    assert "Content-Security-Policy" in page and "default-src 'none'; img-src data:;" in html.unescape(page)
    # the embedded images are the PNG files beside the page
    import base64

    for name, src in zip(doc["figures"], srcs):
        assert base64.b64decode(src.split(",", 1)[1]) == (report_dir / name).read_bytes()
    for c in doc["cases"]:
        assert c["label"] in page
    assert 'id="summary"' in page and 'id="holes"' in page


# ------------------------------------------------------------------------------------------------
# the figures' content


@pytest.mark.parametrize("name, min_ink, min_colours", [
    ("fig08_holes.png", 0.15, 60),
    ("fig09_wve.png", 0.25, 60),
    ("fig10_layers.png", 0.10, 12),
    ("fig11_cusp.png", 0.03, 12),
    ("fig14_virtual_print.png", 0.08, 12),
])
def test_figure_has_content(report_dir, name, min_ink, min_colours):
    img = _image(report_dir / name)
    assert img.shape[0] >= 400 and img.shape[1] >= 700
    ink, colours = _content(img)
    assert ink >= min_ink, f"{name}: only {ink:.1%} of the pixels are drawn"
    assert colours >= min_colours, f"{name}: only {colours} colours"


def test_virtual_print_shows_all_three_runs(report_dir):
    img = _image(report_dir / "fig14_virtual_print.png")
    for colour in figures.CASE_COLOURS:
        assert _colour_fraction(img, colour) > 0.01, f"no {colour} layers in the virtual print figure"


def test_hole_figure_colours_every_hole(report_dir, doc):
    img = _image(report_dir / "fig08_holes.png")
    for colour in figures.hole_colours(len(doc["holes"])):
        hexc = "#" + "".join(f"{int(round(v * 255)):02x}" for v in colour[:3])
        assert _colour_fraction(img, hexc, tol=0.03) > 1e-4, f"hole colour {hexc} missing (legend or mesh)"


def test_wve_landscape_agrees_with_the_analysis(analysis):
    from holeopt.orientation import direction_for_angles, facet_coefficients, wve

    angles, values = figures.wve_landscape(analysis, n=61)
    o = analysis.orientation
    assert values.shape == (61, 61) and np.all(np.isfinite(values))
    assert values.min() >= o.wve - 1e-9  # the analysis' optimum is a global minimum of the same objective
    assert values[0, 0] == pytest.approx(o.wve_original, rel=1e-9)  # (0°, 0°) is the original orientation
    # the grid is [θy, θx]: check one off-diagonal point against a direct evaluation
    w = analysis.weights
    counted = [h for h in analysis.holes if h.id not in w.rest_ids]
    coef = facet_coefficients(len(analysis.mesh.faces), [h.facets for h in counted], [w.omega[h.id] for h in counted],
                              analysis.options.sigma1)
    direct = wve(analysis.mesh.normals, analysis.mesh.areas, coef, direction_for_angles(angles[10], angles[40])[None, :],
                 analysis.options.layer_thickness, analysis.options.objective)[0]
    assert values[40, 10] == pytest.approx(direct, rel=1e-12)


def test_figures_are_deterministic(analysis):
    assert figures.figure_wve(analysis) == figures.figure_wve(analysis)
    assert figures.figure_holes(analysis) == figures.figure_holes(analysis)


def test_mesh_section_of_a_box():
    from tests.fixtures.parts import box, to_triangles

    tri = to_triangles(box((0, 0, 0), (10, 6, 4)))
    vertices = tri.reshape(-1, 3)
    faces = np.arange(len(vertices)).reshape(-1, 3)
    seg = figures.mesh_section(vertices, faces, figures.SectionPlane(1, 2.5))  # XZ section at y = 2.5
    length = np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1).sum()
    assert length == pytest.approx(2 * (10 + 4))
    assert seg[..., 0].min() == pytest.approx(0) and seg[..., 0].max() == pytest.approx(10)
    assert seg[..., 1].min() == pytest.approx(0) and seg[..., 1].max() == pytest.approx(4)


# ------------------------------------------------------------------------------------------------
# errors and the CLI


def test_output_that_is_a_file_is_a_user_error(tmp_path):
    stl = tmp_path / "p.stl"
    save_part(stl, all_parts()["tilted_hole"]())
    target = tmp_path / "taken"
    target.write_text("x")
    with pytest.raises(UserError, match="not a folder"):
        run_report(_args([str(stl), "-o", str(target)]))
    with pytest.raises(UserError, match="--layer-height"):
        run_report(_args([str(stl), "-o", str(tmp_path / "r"), "--layer-height", "0"]))
    assert not (tmp_path / "r").exists()


def test_cli_subcommand(report_run, tmp_path):
    from plugin import cli

    out_dir, printed = report_run
    assert "report.html" in printed and "optimal / hole-adaptive" in printed
    assert (out_dir / "report.html").is_file()
    assert cli.main(["report", str(tmp_path / "missing.stl"), "-o", str(tmp_path / "x")]) == 2


# ------------------------------------------------------------------------------------------------
# the page in a browser


CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--hide-scrollbars", "--enable-logging=stderr", "--v=0", "--virtual-time-budget=10000"]


def _chromium(exe, tmp_path, tag, *args):
    profile = tmp_path / f"chromium-{tag}"
    profile.mkdir()
    return subprocess.run([exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", *args],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path)


def test_page_renders_in_chromium(report_dir, tmp_path):
    exe = require_program("chromium")
    url = (report_dir / "report.html").resolve().as_uri()
    run = _chromium(exe, tmp_path, "dom", "--dump-dom", url)
    assert run.returncode == 0, run.stderr[-2000:]
    assert 'data-report-ready="yes"' in run.stdout, "not every <img> decoded: " + str(re.findall(r'data-images-loaded="[^"]*"', run.stdout))
    assert 'data-images-loaded="5/5"' in run.stdout
    console = [line for line in run.stderr.splitlines() if ":CONSOLE" in line or "Uncaught" in line]
    assert not console, "console messages:\n" + "\n".join(console)

    shot = tmp_path / "page.png"
    run = _chromium(exe, tmp_path, "shot", f"--screenshot={shot}", "--window-size=1280,4000", url)
    assert run.returncode == 0 and shot.is_file(), run.stderr[-2000:]
    img = _image(shot)
    assert img.shape[:2] == (4000, 1280)
    ink, colours = _content(img)
    assert ink > 0.15 and colours > 100, f"screenshot looks blank: {ink:.1%} drawn, {colours} colours"
    top = img[:1300]  # the tables and the first figure are above the fold
    assert _content(top)[0] > 0.05
