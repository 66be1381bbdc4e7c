"""Hole-aware layer table (holeopt.layers): paper eqs. 30–33 and their guarantees."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from holeopt.errors import UserError
from holeopt.layers import (
    FLAT_CLUSTER_TOL,
    Z_EPS,
    LayerTable,
    _StabMax,
    cusp_heights,
    flat_face_heights,
    flat_faces,
    hole_aware_layers,
    layer_counts,
    uniform_layers,
)
from holeopt.mesh import mesh_from_triangles

TOL = 1e-9
#: examples per property test; raise it (e.g. LAYERS_EXAMPLES=3000) for a deeper search
EXAMPLES = int(os.environ.get("LAYERS_EXAMPLES", "150"))


# ---------------------------------------------------------------------------------------------
# geometry


def box(lo, hi) -> np.ndarray:
    """(12, 3, 3) outward-wound triangles of an axis-aligned box."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    c = np.array([[(lo, hi)[i & 1][0], (lo, hi)[(i >> 1) & 1][1], (lo, hi)[(i >> 2) & 1][2]] for i in range(8)])
    quads = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
    return np.array([t for a, b, cc, d in quads for t in ([c[a], c[b], c[cc]], [c[a], c[cc], c[d]])])


def cylinder(center, radius, length, axis="z", segments=64) -> np.ndarray:
    """(2·segments, 3, 3) triangles of an open cylinder wall (a hole's wall) along `axis`."""
    t = np.linspace(0.0, 2.0 * np.pi, segments + 1)
    u, v = radius * np.cos(t), radius * np.sin(t)
    h = length / 2.0
    tris = []
    for i in range(segments):
        p = [(u[i], v[i], -h), (u[i + 1], v[i + 1], -h), (u[i + 1], v[i + 1], h), (u[i], v[i], h)]
        tris += [[p[0], p[2], p[1]], [p[0], p[3], p[2]]]
    tris = np.array(tris, float)
    if axis == "x":
        tris = tris[..., [2, 0, 1]]
    return tris + np.asarray(center, float)


def slanted(z0, z1, nz, x0=0.0) -> np.ndarray:
    """(3, 3) triangle spanning z0..z1 whose unit normal has |n_z| = nz (0 ≤ nz < 1)."""
    sin_a = math.sqrt(1.0 - nz * nz)
    w = np.array([-nz, 0.0, sin_a])  # in the plane, going up
    p0 = np.array([x0, 0.0, z0])
    return np.array([p0, p0 + w * (z1 - z0) / sin_a, p0 + [0.0, 1.0, 0.0]])


def flat(z, x0=0.0, size=1.0) -> np.ndarray:
    p0 = np.array([x0, 0.0, z])
    return np.array([p0, p0 + [size, 0.0, 0.0], p0 + [0.0, size, 0.0]])


def assemble(*groups):
    """Mesh of the triangle groups, and the facet indices of each group."""
    tris, index, offset = [], [], 0
    for g in groups:
        g = np.asarray(g, float).reshape(-1, 3, 3)
        tris.append(g)
        index.append(np.arange(offset, offset + len(g)))
        offset += len(g)
    return mesh_from_triangles(np.concatenate(tris)), index


def brute_max_nz(mesh, bottoms, tops, facets=None):
    """(L,) max |n_z| of the non-flat facets cut by each layer, −1 where none: O(F·L) reference."""
    zv = mesh.vertices[:, 2][mesh.faces]
    lo, hi = zv.min(1), zv.max(1)
    nz = np.abs(mesh.normals[:, 2])
    keep = mesh.valid & (nz < math.cos(math.radians(1.0)))
    if facets is not None:
        sel = np.zeros(len(lo), bool)
        sel[facets] = True
        keep &= sel
    lo, hi, nz = lo[keep] + Z_EPS, hi[keep] - Z_EPS, nz[keep]
    cut = (lo[None, :] < tops[:, None]) & (hi[None, :] > bottoms[:, None]) & (hi > lo)[None, :]
    return np.where(cut, nz[None, :], -1.0).max(1, initial=-1.0)


def check_table(table: LayerTable, height: float):
    assert table.count >= 1
    assert table.bottoms[0] == 0.0
    assert table.tops[-1] == height
    assert np.all(table.bottoms[1:] == table.tops[:-1])
    assert np.all(table.heights > 0)
    np.testing.assert_allclose(table.tops - table.heights, table.bottoms, atol=1e-12)


def in_range(table, a, b):
    """Mask of layers inside [a, b]."""
    return (table.bottoms >= a - TOL) & (table.tops <= b + TOL)


# ---------------------------------------------------------------------------------------------
# LayerTable and uniform layers


def test_layer_table_properties():
    t = LayerTable.from_tops([0.2, 0.5, 0.6])
    assert t.count == 3
    np.testing.assert_allclose(t.heights, [0.2, 0.3, 0.1])
    np.testing.assert_array_equal(t.bottoms, [0.0, 0.2, 0.5])
    assert t.as_pairs() == [[0.2, 0.2], [0.5, pytest.approx(0.3)], [0.6, pytest.approx(0.1)]]
    assert all(isinstance(v, float) for pair in t.as_pairs() for v in pair)
    with pytest.raises(ValueError):
        LayerTable(np.array([0.2, 0.5]), np.array([0.2, 0.2]))  # not contiguous
    with pytest.raises(ValueError):
        t.tops[0] = 1.0  # read-only


def test_uniform_layers():
    t = uniform_layers(20.0, 0.1)
    assert t.count == 200 and t.tops[-1] == 20.0
    np.testing.assert_allclose(t.heights, 0.1, atol=1e-9)
    t = uniform_layers(20.0, 0.3, first_layer_height=0.2)  # 0.2 + 66·0.3 = 20.0
    assert t.count == 67 and t.heights[0] == 0.2 and t.tops[-1] == 20.0
    t = uniform_layers(10.05, 0.3, 0.2)  # 0.2 + 32·0.3 = 9.8, then a trimmed 0.25
    assert t.tops[-1] == 10.05 and t.heights[-1] == pytest.approx(0.25)
    t = uniform_layers(1.0 + 5e-4, 0.2, 0.2)  # remainder 0.5 µm < epsilon: merged into the last layer
    assert t.count == 5 and t.heights[-1] == pytest.approx(0.2005)
    t = uniform_layers(0.15, 0.1, 0.2)  # shorter than the first layer
    assert t.count == 1 and t.tops[-1] == 0.15
    for bad in ((0.0, 0.1), (10.0, 0.0), (10.0, -1.0), (float("nan"), 0.1)):
        with pytest.raises(UserError):
            uniform_layers(*bad)


# ---------------------------------------------------------------------------------------------
# the cusp rule


def test_vertical_hole_gets_d_max():
    mesh, (_, hole) = assemble(box([-5, -5, 0], [5, 5, 10]), cylinder([0, 0, 5], 2.0, 10.0, "z"))
    table, misaligned = hole_aware_layers(mesh, [hole], 0.1, 0.3, 0.1)
    check_table(table, 10.0)
    assert table.heights[0] == 0.2  # default first layer
    assert misaligned == ()
    np.testing.assert_allclose(table.heights[1:-1], 0.3)
    assert 0.1 - TOL <= table.heights[-1] <= 0.3 + TOL


def horizontal_hole_part(height=20.0, diameter=6.0, length=13.0, segments=128):
    return assemble(
        box([0, -10, 0], [length, 10, height]), cylinder([length / 2, 0, height / 2], diameter / 2, length, "x", segments)
    )


def test_horizontal_hole_thin_at_top_and_bottom_thick_at_equator():
    mesh, (_, hole) = horizontal_hole_part()
    table, _ = hole_aware_layers(mesh, [hole], 0.1, 0.3, 0.1, rest="max")
    check_table(table, 20.0)
    assert 7.0 in table.tops and 13.0 in table.tops and 7.0 in table.bottoms  # hole range ends are boundaries
    inside = in_range(table, 7.0, 13.0)
    mid = (table.bottoms + table.tops) / 2
    near_ends = inside & (np.abs(mid - 10.0) > 2.8)
    equator = inside & (np.abs(mid - 10.0) < 0.8)
    assert near_ends.sum() >= 4 and np.all(table.heights[near_ends] < 0.12)
    assert equator.any() and np.all(table.heights[equator] == pytest.approx(0.3))
    rest = table.heights[~inside][1:]  # the rest at d_max but for each zone's last layer (first layer aside)
    assert np.sum(np.abs(rest - 0.3) > 1e-9) <= 2 and np.all((rest >= 0.1 - TOL) & (rest <= 0.3 + TOL))
    _, per_hole = cusp_heights(mesh, table, [hole])
    assert np.nanmax(per_hole) <= 0.1 + 1e-9
    # heights follow d = δ/|n_z| (eq. 31): smaller towards the ends, symmetric within a few layers
    lower = table.heights[inside & (mid < 10.0)]
    assert np.all(np.diff(lower[: len(lower) // 2]) >= -1e-9)


def test_seed_like_layer_count(capsys):
    """Horizontal Ø6 hole 13 mm long in a 20 mm tall part, d 0.1–0.3, δ 0.1 (paper: 200 → 120 for the trestle)."""
    mesh, (_, hole) = horizontal_hole_part()
    table, _ = hole_aware_layers(mesh, [hole], 0.1, 0.3, 0.1, first_layer_height=0.1)
    counts = layer_counts(20.0, table, 0.1)
    with capsys.disabled():
        print(f"\nseed-like: uniform {counts.uniform} layers at 0.1 mm, hole-aware {counts.adaptive} "
              f"({100 * counts.reduction:.1f} % fewer)")
    assert counts.uniform == 200
    assert counts.adaptive < 0.6 * counts.uniform
    # the hole alone needs ~1/3 of a 6 mm band at 0.3 and the rest by δ/|n_z|: well above 6/0.3 = 20
    assert in_range(table, 7.0, 13.0).sum() > 25


def test_flat_hole_facets_do_not_force_d_min():
    """A blind hole's flat bottom and a horizontal rim are boundaries, not staircases."""
    wall = cylinder([0, 0, 6], 2.0, 8.0, "z")  # z 2..10
    bottom = np.array([[[0, 0, 2.0], [2, 0, 2.0], [0, 2, 2.0]], [[0, 0, 2.0], [0, 2, 2.0], [-2, 0, 2.0]]])
    rim = np.array([[[2, 0, 10.0], [3, 0, 10.0], [2, 1, 10.0]]])
    mesh, (_, w, b, r) = assemble(box([-5, -5, 0], [5, 5, 10]), wall, bottom, rim)
    table, _ = hole_aware_layers(mesh, [np.concatenate([w, b, r])], 0.1, 0.3, 0.1, flat_heights=[2.0])
    np.testing.assert_allclose(table.heights[in_range(table, 2.0, 10.0)][:-1], 0.3)
    assert 2.0 in table.tops
    _, per_hole = cusp_heights(mesh, table, [np.concatenate([w, b, r])])
    assert np.nanmax(per_hole) == 0.0


def test_overlapping_holes_take_the_minimum():
    a = [slanted(z, z + 0.5, 0.0, x0=0.0) for z in np.arange(2.0, 8.0, 0.5)]  # vertical wall, z 2..8
    b = [slanted(z, z + 0.5, 0.5, x0=5.0) for z in np.arange(5.0, 12.0, 0.5)]  # |n_z| 0.5 → 0.2, z 5..12
    c = [slanted(z, z + 0.5, 0.8, x0=9.0) for z in np.arange(6.0, 7.0, 0.5)]  # |n_z| 0.8 → 0.125, z 6..7
    mesh, (_, ha, hb, hc) = assemble(box([0, 0, 0], [1, 1, 14]), a, b, c)
    table, _ = hole_aware_layers(mesh, [ha, hb, hc], 0.1, 0.3, 0.1)
    check_table(table, 14.0)
    for z in (2.0, 5.0, 6.0, 7.0, 8.0, 12.0):
        assert np.any(np.abs(table.tops - z) < 1e-9), z
    h = table.heights
    assert np.all(h[in_range(table, 2.0, 5.0)][:-1] == pytest.approx(0.3))  # only the vertical hole
    assert np.all(h[in_range(table, 5.0, 6.0)][:-1] == pytest.approx(0.2))  # min(0.3, 0.2)
    assert np.all(h[in_range(table, 6.0, 7.0)][:-1] == pytest.approx(0.125))  # min(0.3, 0.2, 0.125)
    assert np.all(h[in_range(table, 7.0, 12.0)][:-1] == pytest.approx(0.2))
    _, per_hole = cusp_heights(mesh, table, [ha, hb, hc])
    assert np.nanmax(per_hole) <= 0.1 + 1e-9
    assert np.all(np.isnan(per_hole[2][in_range(table, 0.0, 6.0)]))  # NaN where the hole has no facet


def test_layer_crossing_a_hole_boundary_is_cut():
    """Fig. 6: hole ends at awkward heights are met exactly; the zone below is re-split, not thinned."""
    hole = [slanted(z0, z1, 0.6) for z0, z1 in ((3.37, 5.0), (5.0, 7.91))]
    mesh, (_, h) = assemble(box([0, 0, 0], [1, 1, 10.0]), hole)
    table, _ = hole_aware_layers(mesh, [h], 0.1, 0.3, 0.1)
    check_table(table, 10.0)
    assert np.any(table.tops == 3.37) and np.any(table.tops == 7.91)
    assert np.all(table.heights[1:] >= 0.1 - TOL) and np.all(table.heights <= 0.3 + TOL)
    # no layer straddles a hole end
    for z in (3.37, 7.91):
        assert not np.any((table.bottoms < z - TOL) & (table.tops > z + TOL))


def test_last_layer_redistribution():
    """Zone 0.2..1.15 at d_max: greedy 0.3, 0.3, 0.3, 0.05 → the last two share 0.35."""
    mesh, (_, h) = assemble(box([0, 0, 0], [1, 1, 5.0]), [slanted(1.15, 3.0, 0.0)])
    table, _ = hole_aware_layers(mesh, [h], 0.1, 0.3, 0.1, first_layer_height=0.2)
    zone = in_range(table, 0.2, 1.15) & (table.bottoms >= 0.2 - TOL)
    np.testing.assert_allclose(table.heights[zone], [0.3, 0.3, 0.175, 0.175])
    assert np.all(table.heights[1:] >= 0.1 - TOL)


def test_redistribution_keeps_the_cusp_rule_in_steep_zones():
    """All layers forced near d_min, remainder < d_min: fixed by the capped tail, cusp rule kept."""
    facets = [slanted(z, z + 0.05, 0.95, x0=0.01 * k) for k, z in enumerate(np.arange(1.0, 2.23, 0.05))]
    mesh, (_, h) = assemble(box([0, 0, 0], [1, 1, 4.0]), facets)
    top = float(mesh.vertices[:, 2][mesh.faces[h]].max())
    table, _ = hole_aware_layers(mesh, [h], 0.1, 0.3, 0.1, first_layer_height=0.2)
    check_table(table, 4.0)
    assert np.any(np.abs(table.tops - top) < 1e-12)
    assert np.all(table.heights[1:] >= 0.1 - TOL)
    _, per_hole = cusp_heights(mesh, table, [h])
    thick = table.heights > 0.1 + TOL
    assert np.all(np.nan_to_num(per_hole[0][thick]) <= 0.1 + 1e-9)


def test_rest_cusp_follows_all_facets():
    chamfer = [slanted(z, z + 1.0, 0.7, x0=3.0) for z in np.arange(5.0, 9.0, 1.0)]  # not a hole
    mesh, (_, hole, ch) = assemble(box([0, 0, 0], [1, 1, 10.0]), [slanted(1.0, 3.0, 0.0)], chamfer)
    t_max, _ = hole_aware_layers(mesh, [hole], 0.1, 0.3, 0.1, rest="max")
    t_cusp, _ = hole_aware_layers(mesh, [hole], 0.1, 0.3, 0.1, rest="cusp")
    np.testing.assert_allclose(t_max.heights[in_range(t_max, 5.0, 9.0)], 0.3)
    sel = in_range(t_cusp, 5.2, 8.8)
    np.testing.assert_allclose(t_cusp.heights[sel], 0.1 / 0.7)
    all_cusp, _ = cusp_heights(mesh, t_cusp, [hole])
    assert all_cusp[1:].max() <= 0.1 + 1e-9
    with pytest.raises(UserError):
        hole_aware_layers(mesh, [hole], 0.1, 0.3, 0.1, rest="fine")


# ---------------------------------------------------------------------------------------------
# flat faces


def stepped_part():
    """Two stacked boxes (flat faces at 3.33 and 7.77) with a vertical hole wall z 1..7.77."""
    return assemble(box([0, 0, 0], [10, 10, 3.33]), box([2, 2, 3.33], [8, 8, 7.77]), cylinder([5, 5, 4.385], 1.0, 6.77))


def test_flat_face_heights():
    mesh, _ = stepped_part()
    np.testing.assert_allclose(flat_face_heights(mesh), [3.33, 7.77])
    z, area = flat_faces(mesh)
    np.testing.assert_allclose(area, [100.0 + 36.0, 36.0])  # 3.33: A's top and B's bottom
    tilted = slanted(5.0, 5.0 + 0.5 * math.sin(math.radians(0.5)), math.cos(math.radians(0.5)))
    steep = slanted(5.0, 5.0 + 0.5 * math.sin(math.radians(2.0)), math.cos(math.radians(2.0)))
    mesh, _ = assemble(box([0, 0, 0], [1, 1, 9.0]), [tilted], [steep], [flat(6.0), flat(6.00004, x0=2.0, size=2.0)])
    z = flat_face_heights(mesh)
    assert len(z) == 3  # the 0.5° facet, the 6.0 cluster, the top; not the 2° facet, not the bed
    assert z[1] == pytest.approx((6.0 * 0.5 + 6.00004 * 2.0) / 2.5)  # area-weighted
    assert z[-1] == 9.0


def test_flat_heights_become_boundaries():
    mesh, (_, _, hole) = stepped_part()
    without, _ = hole_aware_layers(mesh, [hole], 0.1, 0.3, 0.1, first_layer_height=0.2)
    assert not np.any(np.abs(without.tops - 3.33) < 1e-9)  # 3.33 − 1 = 2.33 is no multiple of 0.3
    table, misaligned = hole_aware_layers(mesh, [hole], 0.1, 0.3, 0.1, flat_heights=flat_face_heights(mesh))
    assert misaligned == ()
    assert np.any(np.abs(table.tops - 3.33) < 1e-12) and table.tops[-1] == 7.77
    assert np.all(table.heights[1:] >= 0.1 - TOL) and np.all(table.heights <= 0.3 + TOL)


def test_flat_heights_closer_than_d_min_report_the_misalignment():
    # two flats 0.04 apart: the larger keeps its boundary, the smaller is reported
    mesh, (_, hole, _) = assemble(
        box([0, 0, 0], [1, 1, 6.0]), [slanted(1.0, 2.0, 0.0)], [flat(3.30, size=4.0), flat(3.34, x0=5.0, size=1.0)]
    )
    table, misaligned = hole_aware_layers(mesh, [hole], 0.1, 0.3, 0.1, flat_heights=flat_face_heights(mesh))
    check_table(table, 6.0)
    assert np.any(np.abs(table.tops - 3.30) < 1e-12)
    assert len(misaligned) == 1
    z_wanted, z_got, area = misaligned[0]
    assert z_wanted == pytest.approx(3.34) and z_got == pytest.approx(3.30) and area == pytest.approx(0.5)
    assert np.all(table.heights[1:] >= 0.1 - TOL) and np.all(table.heights <= 0.3 + TOL)
    assert table.report.misaligned == misaligned


def test_flat_beats_hole_boundary_and_first_layer_loses_lower_flats():
    # hole ends at 2.0, flat at 2.05: the flat wins, the hole end is reported; a flat at 0.1 is inside layer 1
    mesh, (_, hole, _, _) = assemble(
        box([0, 0, 0], [1, 1, 5.0]), [slanted(1.0, 2.0, 0.3)], [flat(2.05)], [flat(0.1, x0=3)]
    )
    table, misaligned = hole_aware_layers(mesh, [hole], 0.1, 0.3, 0.1, 0.2, flat_face_heights(mesh))
    assert np.any(np.abs(table.tops - 2.05) < 1e-12)
    assert [m[0] for m in misaligned] == [pytest.approx(0.1)]
    assert [(round(z, 6), i) for z, _, i in table.report.misaligned_hole_bounds] == [(2.0, 0)]
    # the layer over the dropped hole end still obeys the hole's cusp rule
    _, per_hole = cusp_heights(mesh, table, [hole])
    assert np.nanmax(per_hole[0][1:]) <= 0.1 + 1e-9


def test_narrow_height_band_with_d_max_below_twice_d_min():
    """d 0.1–0.15: a 0.17 mm zone fits no layer count; its hole end is dropped, the table stays valid."""
    mesh, (_, hole) = assemble(box([0, 0, 0], [1, 1, 3.0]), [slanted(1.0, 2.0, 0.0)])
    table, _ = hole_aware_layers(mesh, [hole], 0.1, 0.15, 0.1, first_layer_height=0.83)
    check_table(table, 3.0)
    assert np.all(table.heights[1:] >= 0.1 - TOL) and np.all(table.heights[1:] <= 0.15 + TOL)
    assert len(table.report.misaligned_hole_bounds) == 1


# ---------------------------------------------------------------------------------------------
# inputs


def test_inputs_and_edge_cases():
    mesh, (_, hole) = assemble(box([0, 0, 0], [1, 1, 5.0]), [slanted(1.0, 2.0, 0.5)])

    class HoleLike:
        facets = hole

    a, _ = hole_aware_layers(mesh, [hole], 0.1, 0.3, 0.1)
    b, _ = hole_aware_layers(mesh, [HoleLike()], 0.1, 0.3, 0.1)
    np.testing.assert_array_equal(a.tops, b.tops)
    np.testing.assert_array_equal(a.report.hole_ranges, [[1.0, 2.0]])
    c, _ = hole_aware_layers(mesh, [], 0.1, 0.3, 0.1)
    assert c.heights[0] == 0.2 and np.allclose(c.heights[1:], 0.3)
    for kwargs in ({"d_min": 0.0}, {"d_min": 0.3, "d_max": 0.2}, {"cusp": 0.0}, {"first_layer_height": -1.0}):
        with pytest.raises(UserError):
            hole_aware_layers(mesh, [hole], **{"d_min": 0.1, "d_max": 0.3, "cusp": 0.1, **kwargs})
    lifted, _ = assemble(box([0, 0, 1], [1, 1, 5.0]))
    with pytest.raises(ValueError, match="rest_on_bed"):
        hole_aware_layers(lifted, [], 0.1, 0.3, 0.1)
    thin, _ = assemble(box([0, 0, 0], [1, 1, 0.25]))
    t, _ = hole_aware_layers(thin, [], 0.1, 0.3, 0.1, first_layer_height=0.2)
    assert t.count == 1 and t.tops[-1] == 0.25 and t.report.exceptions
    t, _ = hole_aware_layers(thin, [], 0.1, 0.3, 0.1, first_layer_height=0.3)
    assert t.count == 1 and t.tops[-1] == 0.25 and not t.report.exceptions


# ---------------------------------------------------------------------------------------------
# properties


@st.composite
def hole_scenes(draw):
    height = draw(st.floats(1.0, 12.0))
    holes = []
    for _ in range(draw(st.integers(0, 3))):
        a, b = sorted(draw(st.floats(0.0, height)) for _ in range(2))
        facets = []
        for _ in range(draw(st.integers(1, 5))):
            z0, z1 = sorted(draw(st.floats(a, b)) for _ in range(2))
            if z1 - z0 < 1e-3:
                continue
            nz = draw(st.one_of(st.sampled_from([0.0, 0.3, 0.7, 0.95, 0.999]), st.floats(0.0, 0.999)))
            facets.append((z0, z1, nz))
        if draw(st.booleans()):
            facets.append((a, a, 1.0))  # a flat bottom
        if facets:
            holes.append(facets)
    d_min = draw(st.floats(0.05, 0.2))
    d_max = d_min * draw(st.floats(1.0, 4.0))
    params = dict(
        d_min=d_min,
        d_max=d_max,
        cusp=draw(st.floats(0.02, 0.3)),
        first_layer_height=draw(st.one_of(st.none(), st.floats(0.1, 0.4))),
        rest=draw(st.sampled_from(["max", "cusp"])),
    )
    flats = draw(st.lists(st.floats(0.01, height), max_size=4))
    return height, holes, params, flats


def scene_mesh(height, holes, flats):
    groups, x = [box([-2, -2, 0], [-1, -1, height])], 0.0
    for facets in holes:
        g = []
        for z0, z1, nz in facets:
            g.append(flat(z0, x0=x) if nz == 1.0 else slanted(z0, z1, nz, x0=x))
            x += 0.5
        groups.append(g)
    groups.append([flat(z, x0=x + 2 * k) for k, z in enumerate(flats)] or np.zeros((0, 3, 3)))
    mesh, index = assemble(*groups)
    return mesh, index[1:-1]


@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(hole_scenes(), st.booleans())
def test_table_properties(scene, use_flats):
    height, holes, params, flats = scene
    mesh, hole_facets = scene_mesh(height, holes, flats)
    flat_z = flat_face_heights(mesh) if use_flats else None
    table, misaligned = hole_aware_layers(mesh, hole_facets, flat_heights=flat_z, **params)
    d_min, d_max, delta = params["d_min"], params["d_max"], params["cusp"]
    check_table(table, float(mesh.vertices[:, 2].max()))  # the mesh's height (a slanted facet may end 1 ulp off)
    report = table.report
    if report.exceptions:  # only a part shorter than first layer + d_min, or an unfillable stretch
        assert table.count == 1 or d_max < 2 * d_min or delta < d_min
        return
    h = table.heights[1:]
    assert np.all(h >= d_min - 1e-9) and np.all(h <= d_max + 1e-9)
    # every hole's cusp ≤ δ wherever the layer is thicker than d_min (first layer aside)
    thick = table.heights > d_min + 1e-9
    thick[0] = False
    for facets in hole_facets:
        m = brute_max_nz(mesh, table.bottoms, table.tops, facets)
        assert np.all(table.heights[thick] * np.maximum(m[thick], 0) <= delta + 1e-9)
    if params["rest"] == "cusp":
        ranges = report.hole_ranges
        outside = ~np.any((table.bottoms[:, None] < ranges[:, 1]) & (table.tops[:, None] > ranges[:, 0]), axis=1)
        m = brute_max_nz(mesh, table.bottoms, table.tops)
        sel = thick & outside
        assert np.all(table.heights[sel] * np.maximum(m[sel], 0) <= delta + 1e-9)
    # flats: on a boundary, or reported with the nearest boundary
    boundaries = np.concatenate([[0.0], table.tops])
    reported = {round(m[0], 9) for m in misaligned}
    for z in flat_z if flat_z is not None else []:
        near = np.abs(boundaries - z).min()
        assert near <= FLAT_CLUSTER_TOL or round(float(z), 9) in reported
    for z_wanted, z_got, _ in misaligned:
        assert abs(z_got - z_wanted) == pytest.approx(np.abs(boundaries - z_wanted).min())


@settings(max_examples=max(EXAMPLES // 2, 1), deadline=None)
@given(hole_scenes())
def test_cusp_heights_match_brute_force(scene):
    height, holes, params, flats = scene
    mesh, hole_facets = scene_mesh(height, holes, flats)
    table, _ = hole_aware_layers(mesh, hole_facets, **params)
    all_cusp, per_hole = cusp_heights(mesh, table, hole_facets)
    assert all_cusp.shape == (table.count,) and per_hole.shape == (len(hole_facets), table.count)
    ref = brute_max_nz(mesh, table.bottoms, table.tops)
    np.testing.assert_allclose(all_cusp, table.heights * np.maximum(ref, 0), atol=1e-12)
    for i, facets in enumerate(hole_facets):
        ref = brute_max_nz(mesh, table.bottoms, table.tops, facets)
        np.testing.assert_allclose(per_hole[i], np.where(ref >= 0, table.heights * ref, np.nan), atol=1e-12)


@settings(max_examples=max(EXAMPLES // 2, 1), deadline=None)
@given(
    st.lists(st.tuples(st.floats(0, 5), st.floats(0, 2), st.floats(0, 1)), min_size=1, max_size=30),
    st.floats(-0.5, 5.5),
    st.floats(0.01, 0.3),
)
def test_longest_layer_is_the_largest_admissible(facets, p, delta):
    """`longest` = the fixed point of "start at the limit and shrink to the facets cut"."""
    lo = np.array([f[0] for f in facets])
    hi = lo + np.array([f[1] for f in facets])
    nz = np.array([f[2] for f in facets])
    s = _StabMax(lo, hi, nz)
    limit = 0.3
    d = s.longest(p, limit, delta)

    def ok(dd):
        cut = (lo + Z_EPS < p + dd) & (hi - Z_EPS > p) & (hi - lo > 2 * Z_EPS)
        return dd * (nz[cut].max() if cut.any() else 0.0) <= delta + 1e-12

    assert 0 < d <= limit and ok(d - 1e-12)  # (d may end exactly on a facet's end, up to rounding)
    if d < limit:
        assert not ok(d + 2 * Z_EPS + 1e-9)  # largest, up to the Z_EPS margin


def test_layer_table_on_200k_facets():
    """A 200k-facet part gets its table (its speed is measured in bench/bench_analyze.py)."""
    segments = 12_500  # 8 holes × 25 000 facets
    groups = [box([0, -60, 0], [40, 60, 100])]
    groups += [cylinder([20, -45 + 12 * k, 8 + 11 * k], 3.0, 40.0, "x", segments) for k in range(8)]
    tris = np.concatenate(groups)
    mesh = mesh_from_triangles(tris)
    holes = [np.arange(12 + k * 2 * segments, 12 + (k + 1) * 2 * segments) for k in range(8)]
    table, _ = hole_aware_layers(mesh, holes, 0.05, 0.2, 0.05, rest="cusp")
    every, per_hole = cusp_heights(mesh, table, holes)
    assert table.count > 700
    assert every.shape == (table.count,) and per_hole.shape == (8, table.count)


def test_fine_hole_run_ends_on_a_blind_end_that_is_no_multiple_of_d_min_away():
    """A vertical blind hole printed at d_min (fine_holes) from z = 1.23 to the top at 5.0 (3.77 mm: 53.86 × 0.07):
    both its ends are layer boundaries, with layers at most 1/16 thicker than d_min on its wall — before, the
    zone was infeasible and the blind end fell inside a layer (endstop-block's bridge into its hole)."""
    from holeopt.layers import FINE_STRETCH

    d_min = 0.07
    mesh, (_, wall, _) = assemble(box([-5, -5, 0], [5, 5, 5.0]), cylinder([0, 0, 3.115], 1.5, 3.77), [flat(1.23, x0=-0.5)])
    table, misaligned = hole_aware_layers(mesh, [wall], d_min, 0.25, 0.1, 0.2, flat_face_heights(mesh), fine_holes=[0])
    check_table(table, 5.0)
    assert misaligned == () and table.report.misaligned_hole_bounds == ()
    assert np.min(np.abs(table.tops - 1.23)) < 1e-9
    fine = in_range(table, 1.23, 5.0)
    assert fine.sum() >= 50
    assert np.all(table.heights[fine] >= d_min - 1e-9)
    assert np.all(table.heights[fine] <= d_min * (1 + FINE_STRETCH) + 1e-9)
    assert np.sum(table.heights[fine] > d_min + 1e-9) <= 16  # only the run's tail stretches
