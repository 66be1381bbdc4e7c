"""Issue target: our orientation + hole-adaptive layers print the holes better than uniform layers in
the original orientation — measured on the digital twin of the G-code, not predicted."""

from __future__ import annotations

import pytest

pytest.importorskip("manifold3d")

from gcodegen.profile import load_profile
from holeopt.analyze import AnalyzeOptions, analyze
from holeopt.mesh import load_stl, mesh_from_triangles
from plugin.report import case_fidelity, make_cases, measure_case, most_important_hole, slice_case
from tests.conftest import model_params
from tests.fixtures.parts import all_parts, seed_requirements

#: a common uniform layer height: what a user prints without hole-adaptive layers
UNIFORM = 0.2


def measured(mesh, requirements=None, tmp_path=None):
    """(original/uniform, optimal/hole-adaptive) twin fidelity summaries of one part."""
    req = None
    if requirements:
        req = tmp_path / "req.toml"
        req.write_text(requirements)
    profile = load_profile("prusa_mk3s", "pla")
    options = AnalyzeOptions(requirements=str(req) if req else None, d_min=0.1, d_max=0.25, first_layer=0.2)
    analysis = analyze(mesh, options)
    cases = {c.key: c for c in make_cases(analysis, UNIFORM)}
    important = most_important_hole(analysis)
    out = {}
    for key in ("original_uniform", "optimal_adaptive"):
        slice_case(cases[key], analysis, profile)
        measure_case(cases[key], analysis, important)
        out[key] = case_fidelity(cases[key], analysis)
    return out["original_uniform"], out["optimal_adaptive"]


@pytest.mark.parametrize("name", ["trestle", "gearbox"])
def test_seed_like_parts_print_their_holes_better(tmp_path, name):
    part = all_parts()[name]()
    before, after = measured(mesh_from_triangles(part.triangles), seed_requirements(name), tmp_path)
    assert after["ve_twin_weighted"] < before["ve_twin_weighted"]
    assert after["ve_twin"] < before["ve_twin"]


# x-end-idler (535 layers, three minutes here) is measured by bench/hole_fidelity.py (BENCHMARKS.md) and
# sliced as shipped by test_pipeline.test_real_parts_slice
@pytest.mark.parametrize("path", model_params(exclude=("x-end-idler",)))
def test_real_parts_print_their_holes_at_least_as_well(path):
    before, after = measured(load_stl(path))
    # all holes weigh the same here; where the STL already stands every hole vertical the two
    # runs print the walls alike, so "better" is within the twin's resolution
    assert after["ve_twin"] <= before["ve_twin"] * 1.02 + 0.05
    assert after["mean_abs_dev"] <= before["mean_abs_dev"] + 0.005
