"""Choosing among symmetric optimal orientations by build time and support (paper §5: the gearbox's
(90°, 0°) is taken over (90°, 180°) "because it has fewer supports")."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("manifold3d")

from gcodegen.profile import load_profile
from holeopt.analyze import AnalyzeOptions
from holeopt.mesh import save_stl
from plugin.cli import main
from gcodegen.tiebreak import TIE_TOLERANCE, Candidate, orientation_candidates, pick_fastest
from plugin.slice_cli import slice_file
from tests.fixtures.parts import TO_X, TO_Z, box, cylinder, gearbox, subtract, to_triangles, union

FAST = AnalyzeOptions(objective="seed", d_min=0.1, d_max=0.3, first_layer=0.2, policy="holes-only")


@pytest.fixture(scope="module")
def gearbox_stl(tmp_path_factory):
    path = tmp_path_factory.mktemp("tiebreak") / "gearbox.stl"
    save_stl(path, gearbox().triangles)
    return path


def test_gearbox_support_decides_between_plus_and_minus_y(gearbox_stl, tmp_path, capsys):
    out, summary = tmp_path / "g.gcode", tmp_path / "g.json"
    code = main([str(gearbox_stl), "-o", str(out), "--summary", str(summary), "--objective", "seed",
                 "--support", "everywhere", "--min-layer", "0.1", "--orient", "holes-only"])
    assert code == 0
    doc = json.loads(summary.read_text())
    o = doc["orientation"]
    cands = o["candidates"]
    assert len(cands) == 2
    assert {(c["theta_x"], c["theta_y"]) for c in cands} == {(90.0, 0.0), (90.0, 180.0)}
    assert cands[0]["wve"] == pytest.approx(cands[1]["wve"])
    chosen = [c for c in cands if c["chosen"]]
    other = [c for c in cands if not c["chosen"]][0]
    assert len(chosen) == 1
    chosen = chosen[0]
    # the paper's choice: u = +Y, (90°, 0°), with less support and less time
    assert (chosen["theta_x"], chosen["theta_y"]) == (90.0, 0.0)
    assert np.allclose(chosen["build_direction"], [0, 1, 0], atol=1e-9)
    assert chosen["support_volume_mm3"] < 0.5 * other["support_volume_mm3"]
    assert chosen["estimated_time_s"] < other["estimated_time_s"]
    assert (o["theta_x"], o["theta_y"]) == (90.0, 0.0)
    assert "fastest" in o["choice_reason"]
    # what was written is the winner's G-code
    g = doc["gcode"]
    assert g["estimated_time_s"] == pytest.approx(chosen["estimated_time_s"], abs=1e-3)
    assert g["support"]["volume_mm3"] == pytest.approx(chosen["support_volume_mm3"], abs=1e-3)
    text = out.read_text()
    assert "theta_x=90.000 theta_y=0.000" in text and ";TYPE:Support material" in text
    printed = capsys.readouterr().out
    assert "orientation candidates" in printed and "θy =  180.00°" in printed and "orientation choice" in printed


def test_gearbox_without_support_skips_the_tiebreak(gearbox_stl, tmp_path):
    out = tmp_path / "n.gcode"
    doc = slice_file(str(gearbox_stl), str(out), load_profile("prusa_mk3s", "pla"), FAST)
    o = doc["orientation"]
    assert len(o["candidates"]) == 1 and o["candidates"][0]["chosen"]
    assert o["candidates"][0]["support_volume_mm3"] == 0.0
    assert "support none" in o["choice_reason"] and "2 symmetric optima" in o["choice_reason"]
    assert (o["theta_x"], o["theta_y"]) == (90.0, 0.0)  # the WVE optimum as the search returned it
    assert ";TYPE:Support material" not in out.read_text()


def test_flat_face_beats_resting_on_a_boss(tmp_path):
    """A plate with a Ø10 boss on top and a through hole: u = +Z stands on the flat face, u = −Z on
    the boss with the plate overhanging all round; the same WVE, so the support decides."""
    part = union([box((0, 0, 0), (30, 30, 4)), cylinder((20, 15, 3.0), TO_Z, 5.0, 7.0, 48)])
    part = subtract(part, [cylinder((7, 15, -1), TO_Z, 2.0, 6.0, 36)])
    stl = tmp_path / "boss.stl"
    save_stl(stl, to_triangles(part))
    profile = load_profile("prusa_mk3s", "pla", ["print.support=buildplate"])
    options = AnalyzeOptions(d_min=0.2, d_max=0.3, first_layer=0.2, policy="holes-only")
    doc = slice_file(str(stl), str(tmp_path / "b.gcode"), profile, options)
    cands = doc["orientation"]["candidates"]
    dirs = {tuple(np.round(c["build_direction"], 6)): c for c in cands}
    assert (0.0, 0.0, 1.0) in dirs and (0.0, 0.0, -1.0) in dirs
    up, down = dirs[(0.0, 0.0, 1.0)], dirs[(0.0, 0.0, -1.0)]
    assert up["chosen"] and not down["chosen"]
    assert up["support_volume_mm3"] == 0.0 and down["support_volume_mm3"] > 500
    assert up["estimated_time_s"] < down["estimated_time_s"]
    assert np.allclose(doc["orientation"]["build_direction"], [0, 0, 1], atol=1e-9)
    # a printable placement never rests on the boss: only the flat face is a candidate, nothing is sliced twice
    auto = slice_file(str(stl), str(tmp_path / "a.gcode"), profile, AnalyzeOptions(d_min=0.2, d_max=0.3, first_layer=0.2))
    assert len(auto["orientation"]["candidates"]) == 1
    assert np.allclose(auto["orientation"]["build_direction"], [0, 0, 1], atol=1e-9)
    upside = next(c for c in auto["orientation"]["placement"]["candidates"] if c["label"].startswith("upside down"))
    assert not upside["chosen"] and upside["refused"]


def test_printable_equals_are_sliced_and_the_fastest_is_written(tmp_path):
    """Two resting faces equally good for the holes (±X of a cube with a hole along X and a notch
    along one top edge, so they differ) are both sliced, with supports off too, and the faster is
    written: the paper's build-time tie-break. Mirror twins (the cube without the notch) are one."""
    notched = subtract(box((0, 0, 0), (20, 20, 20)), [cylinder((-1, 10, 10), TO_X, 4.0, 22, 64), box((16, -1, 16), (21, 21, 21))])
    stl = tmp_path / "cube.stl"
    save_stl(stl, to_triangles(notched))
    doc = slice_file(str(stl), str(tmp_path / "c.gcode"), load_profile("prusa_mk3s", "pla"),
                     AnalyzeOptions(d_min=0.2, d_max=0.3, first_layer=0.2))
    o = doc["orientation"]
    assert len(o["candidates"]) >= 2 and sum(c["chosen"] for c in o["candidates"]) == 1
    chosen = next(c for c in o["candidates"] if c["chosen"])
    assert chosen["estimated_time_s"] == min(c["estimated_time_s"] for c in o["candidates"])
    # the reason names the side the written G-code stands on (the chosen one, not the first of the equals)
    side = "−X" if chosen["build_direction"][0] > 0.5 else "+X"  # u = the part direction that points up
    assert f"{side} side down" in o["choice_reason"] and "sliced with support 'none'" in o["choice_reason"]
    twins = subtract(box((0, 0, 0), (20, 20, 20)), [cylinder((-1, 10, 10), TO_X, 4.0, 22, 64)])
    save_stl(stl, to_triangles(twins))
    doc = slice_file(str(stl), str(tmp_path / "t.gcode"), load_profile("prusa_mk3s", "pla"),
                     AnalyzeOptions(d_min=0.2, d_max=0.3, first_layer=0.2))
    assert len(doc["orientation"]["candidates"]) == 1 and "turned" in doc["orientation"]["choice_reason"]


def test_choose_breaks_time_ties_by_support():
    r = lambda t, v: Candidate(0.0, 0.0, np.eye(3), np.array([0.0, 0.0, 1.0]), 1.0, t, v, 10)  # noqa: E731
    best, why = pick_fastest([r(1000.0, 50.0), r(1000.0 * (1 + TIE_TOLERANCE / 2), 10.0)])
    assert best == 1 and "least support" in why
    best, why = pick_fastest([r(1000.0, 50.0), r(1000.0 * (1 + 2 * TIE_TOLERANCE), 10.0)])
    assert best == 0 and "fastest" in why
    best, _ = pick_fastest([r(1000.0, 10.0), r(1000.0, 10.0)])
    assert best == 0  # full tie: the earlier candidate (the WVE order)


def test_candidates_add_antipodes_and_respect_the_limit():
    from holeopt.orientation import Alternative, direction_for_angles

    alts = tuple(
        Alternative(tx, ty, direction_for_angles(tx, ty), 1.0, anti)
        for tx, ty, anti in ((90.0, 0.0, (90.0, 180.0)), (0.0, 30.0, None), (45.0, 60.0, None), (10.0, 20.0, None))
    )
    cands = orientation_candidates(SimpleNamespace(alternatives=alts))
    assert len(cands) == 6
    assert [(c.theta_x, c.theta_y) for c in cands[:2]] == [(90.0, 0.0), (90.0, 180.0)]
    for c in cands:  # each rotation turns its build direction onto +z
        assert np.allclose(c.rotation @ c.build_direction, [0, 0, 1], atol=1e-9)
    assert np.allclose(cands[3].build_direction, -cands[2].build_direction, atol=1e-9)
    assert len(orientation_candidates(SimpleNamespace(alternatives=alts), limit=100)) == 8


def test_typed_result_on_the_gearbox(gearbox_stl):
    """The library call itself: both symmetric optima sliced, (90°, 0°) chosen with its G-code, in user words."""
    import dataclasses

    from gcodegen.pipeline import bed_placement
    from gcodegen.tiebreak import TieBreak, choose_by_build_time
    from holeopt.analyze import analyze
    from holeopt.mesh import load_stl

    profile = load_profile("prusa_mk3s", "pla", ["print.support=everywhere"])
    analysis = analyze(load_stl(gearbox_stl), FAST, check_oriented=lambda m: bed_placement(m, profile))
    tie = choose_by_build_time(analysis, profile)
    assert isinstance(tie, TieBreak) and tie.compared and len(tie.candidates) == 2 and tie.total == 2
    win, other = tie.winner, tie.candidates[1 - tie.chosen]
    assert (win.theta_x, win.theta_y) == (90.0, 0.0) and (other.theta_x, other.theta_y) == (90.0, 180.0)
    assert win.estimated_time_s < other.estimated_time_s and win.support_volume_mm3 < other.support_volume_mm3
    assert win.layers == tie.result.layers > 0
    assert tie.result.estimated_time_s == win.estimated_time_s and tie.result.path == ""  # nothing written
    assert (tie.analysis.orientation.theta_x, tie.analysis.orientation.theta_y) == (90.0, 0.0)
    assert tie.reason.startswith("2 symmetric optima sliced with support 'everywhere'; chose the fastest")
    with pytest.raises(dataclasses.FrozenInstanceError):
        tie.chosen = 1
    # supports off: the symmetric optima are not sliced; the caller slices and fills in the numbers
    plain = load_profile("prusa_mk3s", "pla")
    kept = choose_by_build_time(analysis, plain)
    assert not kept.compared and kept.result is None and len(kept.candidates) == 1 and kept.total == 2
    assert kept.winner.estimated_time_s is None and "runs only with supports on" in kept.reason
