"""`stl2gcode analyze`: the whole method on fixtures with known answers, its JSON, its errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("manifold3d")

from holeopt.mesh import save_stl
from plugin.cli import main
from tests.conftest import model_params
from tests.fixtures.parts import all_parts, seed_requirements

PARTS = all_parts()


def run_analyze(tmp_path, name, *extra, requirements=None):
    stl = tmp_path / f"{name}.stl"
    save_stl(stl, PARTS[name]().triangles)
    args = ["analyze", str(stl), "--json", str(tmp_path / "out.json"), *extra]
    if requirements:
        req = tmp_path / "req.toml"
        req.write_text(requirements)
        args += ["--requirements", str(req)]
    assert main(args) == 0
    return json.loads((tmp_path / "out.json").read_text())


def test_json_has_the_documented_keys(tmp_path):
    doc = run_analyze(tmp_path, "counterbore_block")
    assert set(doc["input"]) >= {"path", "facets", "bbox_min", "bbox_max"}
    for hole in doc["holes"]:
        assert set(hole) >= {"id", "name", "axis", "diameter", "depth", "center", "facets", "weight"}
    assert set(doc["weights"]) == {"method", "consistency_ratio"}
    assert set(doc["orientation"]) >= {"search", "objective", "theta_x", "theta_y", "rotation", "build_direction", "wve",
                                       "wve_original", "layer_thickness", "sigma1", "alternatives"}
    assert set(doc["layers"]) >= {"table", "uniform_count", "adaptive_count", "d_min", "d_max", "cusp"}
    table = np.array(doc["layers"]["table"])
    assert table[-1, 0] == pytest.approx(doc["input"]["bbox_max"][2] - doc["input"]["bbox_min"][2], abs=1e-6)


def test_trestle_turns_its_important_bore_vertical(tmp_path):
    """Paper: the trestle's optimum is (any θx, 90°) — CH5 (axis X, weight 0.5181) becomes vertical."""
    doc = run_analyze(tmp_path, "trestle", "--objective", "seed", "--orient", "holes-only", requirements=seed_requirements("trestle"))
    weights = {h["name"]: h["weight"] for h in doc["holes"]}
    weights |= {s["name"]: s["weight"] for h in doc["holes"] for s in h["steps"] if s["name"]}  # counterbores
    assert weights["CH5"] == pytest.approx(0.5181, abs=1e-4)
    assert weights["CH1"] == pytest.approx(0.0591, abs=1e-4)
    u = np.array(doc["orientation"]["build_direction"])
    assert abs(u[0]) == pytest.approx(1.0, abs=1e-6)
    assert doc["orientation"]["theta_y"] == pytest.approx(90.0, abs=1e-6)
    assert doc["orientation"]["wve"] < doc["orientation"]["wve_original"]
    ch5 = next(h for h in doc["holes"] if h["name"] == "CH5")
    assert ch5["ve"] == pytest.approx(0.0, abs=1e-9)


def test_gearbox_has_the_symmetric_pair_of_optima(tmp_path):
    """Paper: the gearbox's optimum is (90°, 0°) or (90°, 180°)."""
    doc = run_analyze(tmp_path, "gearbox", "--objective", "seed", "--orient", "holes-only", requirements=seed_requirements("gearbox"))
    o = doc["orientation"]
    assert abs(o["build_direction"][1]) == pytest.approx(1.0, abs=1e-6)
    assert o["theta_x"] == pytest.approx(90.0, abs=1e-6)
    bolts = [h for h in doc["holes"] if h["name"] is None]
    assert bolts and all(h["counted_as_rest"] for h in bolts)
    assert len(o["alternatives"]) >= 1


def test_ga_is_never_better_than_exact(tmp_path):
    exact = run_analyze(tmp_path, "gearbox", "--objective", "seed", "--orient", "holes-only")
    ga = run_analyze(tmp_path, "gearbox", "--objective", "seed", "--search", "ga", "--seed", "3", "--orient", "holes-only")
    assert exact["orientation"]["wve"] <= ga["orientation"]["wve"] + 1e-9


def test_flat_aware_keeps_a_plate_flat(tmp_path):
    doc = run_analyze(tmp_path, "plate_through_holes")
    assert abs(doc["orientation"]["build_direction"][2]) == pytest.approx(1.0, abs=1e-9)
    seed = run_analyze(tmp_path, "plate_through_holes", "--objective", "seed", "--orient", "holes-only")
    assert abs(seed["orientation"]["build_direction"][2]) < 0.5  # eq. 22 stands the plate on its edge


def test_unmatched_selector_lists_the_holes(tmp_path, capsys):
    stl = tmp_path / "p.stl"
    save_stl(stl, PARTS["counterbore_block"]().triangles)
    req = tmp_path / "req.toml"
    req.write_text('[holes.ghost]\nnear = [500.0, 500.0, 500.0]\n[holes.bore]\nnear = [0.0, 0.0, 0.0]\n'
                   '[judgments]\norder = ["ghost", "bore"]\nmatrix = [[[1,1,1],[1,1,1]],[[1,1,1],[1,1,1]]]\n')
    assert main(["analyze", str(stl), "--requirements", str(req)]) == 2
    err = capsys.readouterr().err
    assert "ghost" in err and "CH1" in err and len(err.strip().splitlines()) == 1


def test_bad_layer_limits_are_refused(tmp_path, capsys):
    stl = tmp_path / "p.stl"
    save_stl(stl, PARTS["blind_hole_block"]().triangles)
    assert main(["analyze", str(stl), "--min-layer", "0.3", "--max-layer", "0.1"]) == 2
    assert "--min-layer" in capsys.readouterr().err


def test_readable_report(tmp_path, capsys):
    run_analyze(tmp_path, "blind_hole_block")
    out = capsys.readouterr().out
    assert "Holes: 2" in out and "Orientation (exact, flat-aware)" in out and "hole-adaptive" in out


@pytest.mark.parametrize("path", model_params())
def test_real_parts_analyse(tmp_path, path):
    assert main(["analyze", str(path), "--json", str(tmp_path / "a.json")]) == 0
    doc = json.loads((tmp_path / "a.json").read_text())
    assert doc["holes"] and doc["layers"]["adaptive_count"] <= doc["layers"]["uniform_count"]
    assert doc["orientation"]["wve"] <= doc["orientation"]["wve_original"] + 1e-9
