"""Support areas (gcodegen.supports): where overhangs need support and where not, the XY and Z gaps,
build-plate-only columns, interface layers, the volume, and ;TYPE:Support material in the G-code."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely

pytest.importorskip("manifold3d")

from gcodegen.pipeline import make_gcode
from gcodegen.profile import load_profile
from gcodegen.regions import CLEAN_DISTANCE, RegionParams, plan_layers
from gcodegen.slicing import slice_mesh
from gcodegen.supports import SupportPlan, support_regions
from holeopt.errors import UserError
from holeopt.layers import uniform_layers
from holeopt.mesh import mesh_from_triangles
from tests.fixtures.parts import TO_Z, box, cylinder, subtract, to_triangles, union

H = 0.2  # layer height of the uniform tables here


def _sliced(solid, height: float = H):
    mesh = mesh_from_triangles(to_triangles(solid))
    top = float(mesh.bbox[1][2])
    table = uniform_layers(top, height, height)
    outlines = slice_mesh(mesh, table.tops - table.heights / 2.0)
    return mesh, table, outlines


def _plan(solid, mode="everywhere", **kw) -> tuple:
    mesh, table, outlines = _sliced(solid)
    return support_regions(outlines, table.tops, table.heights, mode=mode, **kw), table, outlines, mesh


def _area(plan: SupportPlan) -> float:
    return sum(g.area for g in plan.regions + plan.interface if g is not None)


def t_shape():
    """A 10 × 10 stem to z = 10 under a 30 × 30 × 2 plate: a horizontal overhang on all four sides."""
    return union([box((10, 10, 0), (20, 20, 10)), box((0, 0, 10), (30, 30, 12))])


def slope(alpha_from_horizontal: float):
    """20 × 20 block x ∈ [0, 30] whose underside rises at `alpha` from the horizontal from x = 10."""
    a = math.radians(alpha_from_horizontal)
    n = (-math.sin(a), 0.0, math.cos(a))
    return box((0, 0, 0), (30, 20, 20)).trim_by_plane(n, -math.sin(a) * 10.0)


def test_horizontal_overhang_gets_support_down_to_the_bed():
    plan, table, outlines, _ = _plan(t_shape())
    assert plan.volume_mm3 > 0 and plan.overhang_area_mm2 > 700  # 30² − 10² = 800 mm² of overhang
    below = np.flatnonzero(table.tops <= 10.0 - 0.2 + 1e-9)
    first = [k for k in range(len(table.tops)) if plan.regions[k] is not None or plan.interface[k] is not None]
    assert first[0] == 0 and max(first) == below[-1]  # from the bed up to one z gap under the plate
    area0 = plan.regions[0].area
    assert 800 - 4 * 31 < area0 < 800  # the ring minus the XY gap round the stem
    # nothing in or above the plate
    assert all(plan.regions[k] is None for k in range(len(table.tops)) if table.tops[k] > 10.0)
    # interface: the two layers under the plate, denser lines elsewhere
    assert plan.interface[below[-1]] is not None and plan.interface[below[-2]] is not None
    assert plan.interface[below[-3]] is None and plan.regions[below[-3]] is not None
    # volume = Σ area · h
    assert plan.volume_mm3 == pytest.approx(_area(plan) * H, rel=1e-9)


def test_z_gap_is_a_distance():
    plan, table, _, _ = _plan(t_shape(), z_gap=0.6, interface_layers=0)
    top = max(k for k in range(len(table.tops)) if plan.regions[k] is not None)
    assert table.tops[top] == pytest.approx(10.0 - 0.6)
    touching, _, _, _ = _plan(t_shape(), z_gap=0.0)
    top0 = max(k for k in range(len(table.tops)) if touching.interface[k] is not None)
    assert table.tops[top0] == pytest.approx(10.0)


@pytest.mark.parametrize("alpha, needs", [(30.0, True), (45.0, False), (60.0, False), (90.0, False)])
def test_slopes(alpha, needs):
    """Default 45° from vertical: a 30° (from horizontal) underside needs support, 45° and 60° do not,
    nor does a vertical wall (alpha 90: a plain box)."""
    solid = box((0, 0, 0), (30, 20, 20)) if alpha == 90.0 else slope(alpha)
    plan, _, _, _ = _plan(solid)
    if needs:
        assert plan.volume_mm3 > 100
        assert plan.regions[0] is not None
        lo, _, hi, _ = plan.regions[0].bounds
        assert lo > 10.0 - 0.01 and hi < 30.0  # under the slope only
    else:
        assert plan.volume_mm3 == 0.0 and plan.overhang_area_mm2 == 0.0


def test_angle_setting_changes_what_needs_support():
    steep, _, _, _ = _plan(slope(60.0), angle_deg=10.0)  # only 10° from vertical printed unsupported
    assert steep.volume_mm3 > 100
    none, _, _, _ = _plan(slope(30.0), angle_deg=70.0)
    assert none.volume_mm3 == 0.0


def test_no_support_inside_a_vertical_hole():
    solid = subtract(box((0, 0, 0), (30, 30, 15)), [cylinder((15, 15, -1), TO_Z, 4.0, 17.0, 48)])
    plan, _, _, _ = _plan(solid)
    assert plan.volume_mm3 == 0.0 and all(r is None for r in plan.regions + plan.interface)


def test_xy_gap_holds_for_areas_and_paths():
    xy, w = 0.8, 0.45
    plan, table, outlines, _ = _plan(t_shape(), xy_gap=xy)
    params = RegionParams(support_xy_distance=xy, extrusion_width=w)
    layers = plan_layers(outlines, table.tops, table.heights, params, plan.regions)
    checked = 0
    for k, layer in enumerate(layers):
        outline = outlines[k]
        if outline.is_empty:
            continue
        for region in (plan.regions[k], plan.interface[k]):
            if region is not None:
                assert region.distance(outline) >= xy - CLEAN_DISTANCE - 1e-3  # vertex cleaning and round-join chords
        pts = [p.points for p in layer.paths if p.kind == "support"]
        if pts:
            pts = np.concatenate(pts)
            d = shapely.distance(outline, shapely.points(pts))
            assert d.min() >= xy - w / 2 - 1e-6
            checked += 1
    assert checked > 10


def test_buildplate_drops_columns_standing_on_the_part():
    shelf = union([box((0, 0, 0), (30, 30, 2)), box((12, 12, 2), (18, 18, 10)), box((5, 5, 10), (25, 25, 12))])
    every, table, outlines, _ = _plan(shelf, "everywhere")
    plate, _, _, _ = _plan(shelf, "buildplate")
    assert every.volume_mm3 > 100 and plate.volume_mm3 == 0.0
    # everywhere: the column stands on the base plate's top (z = 2) one z gap above it
    low = min(k for k in range(len(table.tops)) if every.regions[k] is not None or every.interface[k] is not None)
    assert table.tops[low] - table.heights[low] == pytest.approx(2.0 + 0.2)
    # a plate that overhangs the base too: buildplate keeps only the columns beside the base
    wide = union([box((0, 0, 0), (30, 30, 2)), box((12, 12, 2), (18, 18, 10)), box((-5, 5, 10), (25, 25, 12))])
    part, _, _, _ = _plan(wide, "buildplate")
    assert part.volume_mm3 > 0 and part.regions[0] is not None
    lo, _, hi, _ = part.regions[0].bounds
    assert lo >= -5.0 and hi <= 0.0  # only x < 0, outside the base plate (minus the XY gap)


def test_none_mode_and_bad_settings():
    _, table, outlines = _sliced(t_shape())
    plan = support_regions(outlines, table.tops, table.heights, mode="none")
    assert plan.volume_mm3 == 0.0 and all(r is None for r in plan.regions)
    with pytest.raises(UserError, match="support 'sometimes'"):
        support_regions(outlines, table.tops, table.heights, mode="sometimes")
    with pytest.raises(UserError, match="support_angle"):
        support_regions(outlines, table.tops, table.heights, angle_deg=90.0)


def test_gcode_has_support_types_only_when_on():
    mesh, table, _ = _sliced(t_shape(), 0.3)
    off = make_gcode(mesh, table, load_profile("prusa_mk3s", "pla"), None)
    on = make_gcode(mesh, table, load_profile("prusa_mk3s", "pla", ["print.support=everywhere"]), None)
    assert ";TYPE:Support material" not in off.text and off.support_volume_mm3 == 0.0
    assert ";TYPE:Support material\n" in on.text and ";TYPE:Support material interface" in on.text
    assert on.support_volume_mm3 > 1000
    assert on.per_type_s.get("Support material", 0) > 0 and on.estimated_time_s > off.estimated_time_s
    summary = on.summary()["support"]
    assert summary["mode"] == "everywhere" and summary["volume_mm3"] == pytest.approx(on.support_volume_mm3, abs=1e-3)
    assert off.summary()["support"]["mode"] == "none"
