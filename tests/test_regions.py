"""gcodegen.regions and gcodegen.infill: perimeters, skins by thickness, infill, skirt, brim, order."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from shapely.geometry import LineString, MultiPolygon, Point, Polygon, box

from gcodegen.infill import Grid, Gyroid, Rectilinear, Triangles, scan_lines, total_length
from gcodegen.regions import CLEAN_DISTANCE, RegionParams, bead_spacing, offset, plan_layers

#: how far an offset boundary may be from the exact one: the vertex cleaning, plus 1 µm of chords
BOUNDARY_TOLERANCE = CLEAN_DISTANCE + 1e-3
from gcodegen.toolpath import KINDS
from holeopt.errors import UserError

W = 0.45


def mp(*geoms):
    parts = []
    for g in geoms:
        parts.extend(getattr(g, "geoms", [g]))
    return MultiPolygon(parts)


def plate_with_hole():
    return box(0, 0, 40, 30).difference(Point(20, 15).buffer(5, quad_segs=16))


def uniform(geom, n=6, h=0.2):
    heights = np.full(n, h)
    return [mp(geom)] * n, np.cumsum(heights), heights


def paths_of(layer, kind):
    return [p for p in layer.paths if p.kind == kind]


def vertices(paths):
    return np.vstack([p.points for p in paths]) if paths else np.zeros((0, 2))


def test_contract_types_and_kinds():
    polys, tops, heights = uniform(plate_with_hole())
    layers = plan_layers(polys, tops, heights)
    assert [layer.index for layer in layers] == list(range(6))
    assert np.allclose([layer.z_top for layer in layers], tops)
    assert np.allclose([layer.height for layer in layers], heights)
    for layer in layers:
        for path in layer.paths:
            assert path.kind in KINDS
            assert path.points.dtype == np.float64 and path.points.ndim == 2 and path.points.shape[1] == 2
            assert path.width > 0
            if path.closed:
                assert not np.array_equal(path.points[0], path.points[-1])
            pts = np.vstack([path.points, path.points[:1]]) if path.closed else path.points
            assert len(path.points) >= (3 if path.closed else 2)
            assert np.hypot(*np.diff(pts, axis=0).T).min() > 1e-4  # no micro-steps for the writer


def test_perimeters_inside_outline_external_at_half_width():
    outline = plate_with_hole()
    polys, tops, heights = uniform(outline)
    layer = plan_layers(polys, tops, heights)[3]
    boundary = outline.boundary
    ext = paths_of(layer, "external_perimeter")
    inner = paths_of(layer, "perimeter")
    assert len(ext) == 2 and len(inner) == 2  # outer contour and hole, 2 perimeters each
    for path in ext + inner:
        assert shapely.contains_xy(outline, path.points[:, 0], path.points[:, 1]).all()
    d_ext = shapely.distance(boundary, shapely.points(vertices(ext)))
    assert np.abs(d_ext - W / 2).max() < 1e-3
    sp = bead_spacing(W, 0.2)
    d_in = shapely.distance(boundary, shapely.points(vertices(inner)))
    assert np.abs(d_in - (W / 2 + sp)).max() < 1e-3
    # orientation: outer contour CCW, hole CW; the hole has its own perimeters
    areas = sorted(shapely.Polygon(p.points).area * (1 if shapely.is_ccw(shapely.LinearRing(p.points)) else -1)
                   for p in ext)
    assert areas[0] < 0 < areas[1]
    hole_loops = [p for p in ext + inner if Point(20, 15).distance(Point(p.points[0])) < 6.0]
    assert len(hole_loops) == 2


def test_hole_perimeters_have_no_more_vertices_than_the_hole():
    """Round joins put two points on every vertex they turn; the cleaning must merge them again, or
    every hole's loops (and its G-code lines) double."""
    hole_vertices = 64  # quad_segs=16
    polys, tops, heights = uniform(plate_with_hole())
    layer = plan_layers(polys, tops, heights)[2]
    loops = [p for p in layer.paths if p.kind in ("external_perimeter", "perimeter")]
    around_hole = [p for p in loops if Point(20, 15).distance(LineString(p.points)) < 7.0]
    assert len(around_hole) == 2
    for loop in around_hole:
        assert len(loop.points) <= hole_vertices + 2  # + the closing point and a seam split


@pytest.mark.parametrize("count", [1, 3, 4])
def test_perimeter_count(count):
    polys, tops, heights = uniform(box(0, 0, 20, 20), n=3)
    layer = plan_layers(polys, tops, heights, RegionParams(perimeters=count))[1]
    assert len(paths_of(layer, "external_perimeter")) == 1
    assert len(paths_of(layer, "perimeter")) == count - 1


def test_infill_where_fewer_perimeters_fit():
    # 2.2 mm wide: the external loop fits, the third does not; infill still fills the middle
    polys, tops, heights = uniform(box(0, 0, 30, 2.2), n=3)
    layer = plan_layers(polys, tops, heights, RegionParams(perimeters=4))[1]
    assert len(paths_of(layer, "perimeter")) < 3
    assert any(p.kind.endswith("infill") for p in layer.paths)


def test_perimeter_order_and_seams():
    polys, tops, heights = uniform(box(0, 0, 20, 20), n=5)
    last = plan_layers(polys, tops, heights, RegionParams(perimeters=3))[2]
    kinds = [p.kind for p in last.paths if "perimeter" in p.kind]
    assert kinds[-1] == "external_perimeter"  # inner loops first by default
    first = plan_layers(polys, tops, heights, RegionParams(perimeters=3, external_perimeters_first=True))[2]
    assert [p.kind for p in first.paths if "perimeter" in p.kind][0] == "external_perimeter"
    # aligned: the seam stays put from layer to layer
    layers = plan_layers(polys, tops, heights, RegionParams(seam="aligned"))
    starts = np.array([paths_of(layer, "external_perimeter")[0].points[0] for layer in layers])
    assert np.allclose(starts[1:], starts[1])  # layer 0 is wider (first_layer_width), so slightly off
    assert np.abs(starts[0] - starts[1]).max() < 0.05
    rear = plan_layers(polys, tops, heights, RegionParams(seam="rear"))
    for layer in rear:
        for p in paths_of(layer, "external_perimeter"):
            assert p.points[0][1] == p.points[:, 1].max()


def test_aligned_seam_on_round_part():
    disk = Point(0, 0).buffer(8, quad_segs=32)
    polys, tops, heights = uniform(disk, n=4)
    layers = plan_layers(polys, tops, heights)
    starts = np.array([paths_of(layer, "external_perimeter")[0].points[0] for layer in layers])
    assert np.ptp(starts[1:], axis=0).max() < 1e-9
    assert np.abs(starts[0] - starts[1]).max() < 0.05


def stepped_part():
    """A 40 × 30 block up to z = 6, a 20 × 20 block on top up to z = 12; heights cycle 0.1–0.3."""
    heights = np.r_[0.2, np.tile([0.1, 0.3, 0.2, 0.15], 15)]
    tops = np.cumsum(heights)
    base, top = box(0, 0, 40, 30), box(10, 5, 30, 25)
    polys = [mp(base if t <= 6.0 + 1e-9 else top) for t in tops]
    return polys, tops, heights


def kinds_near(layer, point, radius):
    here = Point(point)
    return {p.kind for p in layer.paths if LineString(p.points).distance(here) < radius}


def skin_span(layers, point, kinds, radius=0.4):
    """Thickness (mm) of the layers where `point` is covered by paths of `kinds`."""
    hit = [layer for layer in layers if kinds_near(layer, point, radius) & kinds]
    return sum(layer.height for layer in hit), hit


def test_skins_by_thickness_on_stepped_part():
    polys, tops, heights = stepped_part()
    params = RegionParams(top_thickness=0.8, bottom_thickness=0.6)
    layers = plan_layers(polys, tops, heights, params)
    solid = {"solid_infill", "top_solid_infill", "bridge_infill", "internal_bridge_infill"}
    step_surface = tops[tops <= 6.0 + 1e-9].max()  # the top of the last wide layer
    # on the step's exposed area: solid skin under z = 6 spanning >= 0.8 mm, not a layer count
    thickness, hit = skin_span([l for l in layers if l.z_top <= step_surface + 1e-9 and l.z_top > 1.0], (5, 5), solid)
    assert thickness >= 0.8 - 1e-9
    assert thickness < 0.8 + heights.max()
    assert min(l.z_top - l.height for l in hit) <= step_surface - 0.8 + 1e-9
    topmost = max(hit, key=lambda l: l.z_top)
    assert "top_solid_infill" in kinds_near(topmost, (5, 5), 0.4)
    assert abs(topmost.z_top - step_surface) < 1e-9
    # the same point in the middle of the base is sparse
    middle = [l for l in layers if 2.0 < l.z_top < 4.0]
    assert not any(kinds_near(l, (5, 5), 0.4) & solid for l in middle)
    # bottom skin from the bed spans >= 0.6 mm
    thickness, _ = skin_span([l for l in layers if l.z_top < 2.0], (5, 5), solid)
    assert 0.6 - 1e-9 <= thickness < 0.6 + heights.max()
    # top of the upper block: top skin >= 0.8 mm at (20, 15); under the step, the upper block's
    # area stays sparse (it is covered above)
    thickness, _ = skin_span([l for l in layers if l.z_top > 8.0], (20, 15), solid)
    assert 0.8 - 1e-9 <= thickness < 0.8 + heights.max()
    assert not any(kinds_near(l, (20, 15), 0.3) & solid for l in layers if 4.0 < l.z_top <= 6.0 - 1.0)


def test_window_intersection_matches_brute_force():
    from gcodegen.regions import _WindowIntersection

    rng = np.random.default_rng(1)
    items = [box(*rng.uniform(0, 3, 2), *rng.uniform(7, 10, 2)) for _ in range(30)]
    window = _WindowIntersection(items)
    lo = hi = 0
    for _ in range(40):
        hi = min(29, hi + int(rng.integers(0, 3)))
        lo = min(hi, lo + int(rng.integers(0, 3)))
        expected = items[lo]
        for item in items[lo + 1 : hi + 1]:
            expected = expected.intersection(item)
        # pyclipper works on a 1 nm grid: ≤ 0.5 nm × the perimeter (< 40 mm) of area may differ
        assert window.query(lo, hi).symmetric_difference(expected).area < 2e-5


def test_bridge_over_overhang():
    heights = np.full(10, 0.2)
    tops = np.cumsum(heights)
    polys = [mp(box(0, 0, 10, 10)) if t < 1.0 else mp(box(0, 0, 20, 10)) for t in tops]
    layers = plan_layers(polys, tops, heights)
    first_wide = layers[next(i for i, p in enumerate(polys) if p.area > 150)]
    assert "bridge_infill" in kinds_near(first_wide, (15, 5), 0.5)


def infill_boundary_distance(h, params):
    ext_sp, sp = bead_spacing(params.external_perimeter_width, h), bead_spacing(params.extrusion_width, h)
    last = params.external_perimeter_width / 2 + (ext_sp + sp) / 2
    return last + (sp / 2 + params.solid_infill_width / 2) * (1 - params.infill_overlap)


def test_infill_inside_inner_perimeter_plus_overlap():
    outline = plate_with_hole()
    polys, tops, heights = uniform(outline, n=12)
    params = RegionParams()
    layers = plan_layers(polys, tops, heights, params)
    reach = infill_boundary_distance(0.2, params)
    for layer in layers[1:]:
        fill = [p for p in layer.paths if p.kind.endswith("infill")]
        assert fill
        d = shapely.distance(outline.boundary, shapely.points(vertices(fill)))
        assert d.min() >= reach - BOUNDARY_TOLERANCE
        pts = vertices(fill)
        assert shapely.contains_xy(outline, pts[:, 0], pts[:, 1]).all()
        # anchoring: the infill reaches into the inner perimeter's bead (which ends at w/2 + sp + sp/2)
        sp = bead_spacing(W, 0.2)
        assert reach < W / 2 + sp + sp / 2 + W / 2


@pytest.mark.parametrize("density", [0.15, 0.3])
def test_sparse_density(density):
    polys, tops, heights = uniform(box(0, 0, 60, 60), n=12)
    params = RegionParams(infill_density=density, connect_infill=False)
    layer = plan_layers(polys, tops, heights, params)[6]
    sparse = paths_of(layer, "internal_infill")
    side = 60 - 2 * infill_boundary_distance(0.2, params)
    fraction = total_length([p.points for p in sparse]) * W / side**2
    assert abs(fraction - density) / density < 0.1
    # parallel lines at pitch width / density
    normal = np.array([math.cos(math.radians(135 if layer.index % 2 == 0 else 225)),
                       math.sin(math.radians(135 if layer.index % 2 == 0 else 225))])
    offsets = np.sort(np.unique(np.round([p.points[0] @ normal for p in sparse], 6)))
    assert np.allclose(np.diff(offsets), W / density, atol=1e-6)


def test_connected_zigzag_inside():
    region = box(0, 0, 30, 20).difference(Point(15, 10).buffer(4))
    lines = Rectilinear(angle=45).fill(region, 0, 0.1, 1.0)
    plain = Rectilinear(angle=45, connect=False).fill(region, 0, 0.1, 1.0)
    assert len(lines) < len(plain) / 3
    tolerant = region.buffer(1e-6)
    assert all(tolerant.covers(LineString(l)) for l in lines)


def test_scan_line_ends_know_their_ring_and_arc_position():
    region = box(0, 0, 30, 20).difference(Point(15, 10).buffer(4)).union(box(40, 0, 50, 10))
    scan = scan_lines(region, math.radians(30), 0.7)
    rings = shapely.get_rings(shapely.get_parts(region))
    assert len(scan.segments) > 20 and set(np.unique(scan.ring)) == {0, 1, 2}
    for (start, end), (ring_a, ring_b), (arc_a, arc_b) in zip(scan.segments, scan.ring, scan.arc):
        assert LineString(rings[ring_a].coords).interpolate(arc_a).distance(Point(start)) < 1e-9
        assert LineString(rings[ring_b].coords).interpolate(arc_b).distance(Point(end)) < 1e-9


@pytest.mark.parametrize("pattern", [Grid(), Triangles(), Gyroid(), Rectilinear()])
def test_patterns_inside_and_density(pattern):
    region = box(0, 0, 40, 30).difference(Point(20, 15).buffer(6))
    tolerant = region.buffer(1e-6)
    for layer_index, z in ((0, 0.1), (1, 0.3), (7, 1.5)):
        lines = pattern.fill(region, layer_index, z, 2.0)
        assert lines
        assert all(tolerant.covers(LineString(l)) for l in lines)
        coverage = total_length(lines) * 2.0 / region.area
        assert 0.8 < coverage < 1.25


def test_pattern_lines_stack_across_layers():
    # lines sit on a global lattice: another layer and a smaller region give lines on the same lattice
    for lines in (Grid(angle=30).fill(box(0, 0, 30, 30), 0, 0.2, 2.0),
                  Grid(angle=30).fill(box(3.3, 1.7, 25, 20), 3, 0.9, 2.0)):
        for line in lines:
            direction = (line[-1] - line[0]) / np.linalg.norm(line[-1] - line[0])
            normal = np.array([-direction[1], direction[0]])
            k = (line[0] @ normal) / 4.0  # pitch 2 · spacing
            assert abs(k - round(k)) < 1e-9


def test_sliced_stepped_part_end_to_end():
    m3 = pytest.importorskip("manifold3d")
    from gcodegen.slicing import slice_mesh
    from holeopt.mesh import mesh_from_triangles

    part = m3.Manifold.cube([30.0, 20.0, 3.0]) + m3.Manifold.cube([10.0, 10.0, 3.0]).translate([10.0, 5.0, 3.0])
    data = part.to_mesh64()
    mesh = mesh_from_triangles(np.asarray(data.vert_properties)[:, :3][np.asarray(data.tri_verts)])
    heights = np.r_[0.3, np.tile([0.1, 0.2, 0.3], 9), 0.1, 0.2]
    tops = np.cumsum(heights)
    assert abs(tops[-1] - 6.0) < 1e-9
    slices = slice_mesh(mesh, tops - heights / 2)
    layers = plan_layers(slices, tops, heights, RegionParams(top_thickness=0.7))
    solid = {"solid_infill", "top_solid_infill", "bridge_infill", "internal_bridge_infill"}
    thickness, hit = skin_span([l for l in layers if 1.5 < l.z_top <= 3.0 + 1e-9], (4, 4), solid)
    assert 0.7 - 1e-9 <= thickness < 0.7 + 0.3
    assert abs(max(l.z_top for l in hit) - 3.0) < 1e-9


@pytest.mark.parametrize("pattern", ["grid", "triangles", "gyroid"])
def test_planner_patterns(pattern):
    outline = plate_with_hole()
    polys, tops, heights = uniform(outline, n=10)
    layers = plan_layers(polys, tops, heights, RegionParams(infill_pattern=pattern))
    sparse = paths_of(layers[5], "internal_infill")
    assert sparse
    pts = vertices(sparse)
    d = shapely.distance(outline.boundary, shapely.points(pts))
    assert d.min() >= infill_boundary_distance(0.2, RegionParams()) - BOUNDARY_TOLERANCE


def test_skirt_at_distance_and_brim_width():
    outline = mp(box(0, 0, 20, 10), box(30, 0, 40, 10))
    polys, tops, heights = uniform(outline.geoms[0].union(outline.geoms[1]), n=3)
    polys = [outline] * 3
    wf = 0.5
    params = RegionParams(skirt_loops=2, skirt_distance=3.0, first_layer_width=wf, brim_width=0.0)
    layer0 = plan_layers(polys, tops, heights, params)[0]
    skirt = paths_of(layer0, "skirt")
    assert len(skirt) == 2 and all(p.width == wf for p in skirt)
    d = [shapely.distance(outline, shapely.points(p.points)) for p in skirt]
    sp = bead_spacing(wf, 0.2)
    assert abs(d[1].min() - (3.0 + wf / 2)) < 1e-3  # the inner loop: gap of skirt_distance
    assert abs(d[0].min() - (3.0 + wf / 2 + sp)) < 1e-3
    hull = outline.convex_hull
    assert all(Polygon(p.points).contains(hull) for p in skirt)
    assert not plan_layers(polys, tops, heights, params)[1].paths[0].kind == "skirt"
    # brim
    params = RegionParams(brim_width=3.0, first_layer_width=wf)
    layer0 = plan_layers(polys, tops, heights, params)[0]
    brim = paths_of(layer0, "brim")
    count = int(math.floor((3.0 - wf) / sp)) + 1
    assert len(brim) == 2 * count
    outer = max(shapely.distance(outline, shapely.points(p.points)).max() for p in brim)
    assert abs(outer - (wf / 2 + (count - 1) * sp)) < 1e-3
    assert 3.0 - sp < outer + wf / 2 <= 3.0 + 1e-9
    inner = min(shapely.distance(outline, shapely.points(p.points)).min() for p in brim)
    assert abs(inner - wf / 2) < 1e-3
    # skirt keeps its gap from the brim
    skirt = paths_of(layer0, "skirt")
    gap = shapely.distance(outline, shapely.points(skirt[0].points)).min()
    assert abs(gap - (outer + wf / 2 + 3.0 + wf / 2)) < 1e-3
    kinds = [p.kind for p in layer0.paths]
    assert kinds[0] == "skirt" and kinds[1] == "brim"
    assert max(i for i, k in enumerate(kinds) if k == "brim") < min(i for i, k in enumerate(kinds) if "perimeter" in k)
    assert all(p.width == wf for p in layer0.paths)


def test_skirt_min_length_adds_loops():
    polys, tops, heights = uniform(box(0, 0, 10, 10), n=2)
    layer0 = plan_layers(polys, tops, heights, RegionParams(skirt_loops=1, skirt_min_length=200.0))[0]
    skirt = paths_of(layer0, "skirt")
    lengths = [LineString(np.vstack([p.points, p.points[:1]])).length for p in skirt]
    assert sum(lengths) >= 200.0 and sum(lengths[1:]) < 200.0


def test_islands_printed_one_after_another():
    outline = mp(box(0, 0, 10, 10), box(50, 0, 60, 10), box(25, 30, 35, 40))
    polys, tops, heights = uniform(outline, n=8)
    layer = plan_layers(polys, tops, heights)[4]
    owner = [int(np.argmin([g.distance(Point(p.points[0])) for g in outline.geoms])) for p in layer.paths]
    changes = sum(1 for a, b in zip(owner, owner[1:]) if a != b)
    assert changes == 2  # each island's perimeters and infill together
    for j in set(owner):
        kinds = [p.kind for p, o in zip(layer.paths, owner) if o == j]
        last_perimeter = max(i for i, k in enumerate(kinds) if "perimeter" in k)
        first_fill = min(i for i, k in enumerate(kinds) if k.endswith("infill"))
        assert last_perimeter < first_fill


def test_supports():
    heights = np.full(6, 0.2)
    tops = np.cumsum(heights)
    outline = box(0, 0, 10, 10)
    polys = [mp(outline)] * 6
    support = [mp(box(-12, 0, -2, 10).union(box(0, 0, 10, 10)))] * 6
    layers = plan_layers(polys, tops, heights, RegionParams(), support_regions=support)
    sup = paths_of(layers[2], "support")
    assert sup
    pts = vertices(sup)
    assert shapely.distance(outline, shapely.points(pts)).min() >= 0.6 - 1e-6
    assert support[2].buffer(1e-6).covers(shapely.multipoints(pts))
    kinds = [p.kind for p in layers[2].paths]
    assert kinds.index("support") < min(i for i, k in enumerate(kinds) if "perimeter" in k)


def test_deterministic():
    polys, tops, heights = stepped_part()
    a = plan_layers(polys, tops, heights, RegionParams(brim_width=2.0, infill_pattern="gyroid"))
    b = plan_layers(polys, tops, heights, RegionParams(brim_width=2.0, infill_pattern="gyroid"))
    for la, lb in zip(a, b):
        assert len(la.paths) == len(lb.paths)
        for pa, pb in zip(la.paths, lb.paths):
            assert pa.kind == pb.kind and pa.closed == pb.closed and pa.width == pb.width
            assert np.array_equal(pa.points, pb.points)


def test_empty_layers_and_slivers():
    polys = [MultiPolygon(), mp(box(0, 0, 0.05, 0.05)), mp(box(0, 0, 5, 5))]
    layers = plan_layers(polys, np.array([0.2, 0.4, 0.6]), np.full(3, 0.2), RegionParams(skirt_loops=0))
    assert layers[0].paths == [] and layers[1].paths == []
    assert layers[2].paths


def test_bad_input():
    with pytest.raises(UserError):
        RegionParams(infill_pattern="honeycomb")
    with pytest.raises(UserError):
        RegionParams(infill_density=20)
    with pytest.raises(UserError):
        plan_layers([MultiPolygon()], np.array([0.2, 0.4]), np.array([0.2, 0.2]))


def test_offset_helper_round_trip():
    square = box(0, 0, 10, 10)
    grown = offset(square, 1.0)
    exact = 100 + 40 + math.pi
    assert abs(grown.area - exact) < grown.length * BOUNDARY_TOLERANCE  # the boundary moves by at most that
    assert grown.area < exact  # chords cut inside the round corners
    assert abs(offset(square, -1.0).area - 64.0) < 1e-9


def test_random_outlines_keep_paths_inside():
    hypothesis = pytest.importorskip("hypothesis")
    from hypothesis import strategies as st

    rect = st.tuples(st.floats(0, 20), st.floats(0, 20), st.floats(1.5, 12), st.floats(1.5, 12))

    @hypothesis.settings(max_examples=12, deadline=None, derandomize=True)
    @hypothesis.given(st.lists(rect, min_size=1, max_size=4), st.lists(rect, max_size=2))
    def check(solids, holes):
        shape = shapely.union_all([box(x, y, x + w, y + h) for x, y, w, h in solids])
        for x, y, w, h in holes:
            shape = shape.difference(Point(x + w / 2, y + h / 2).buffer(min(w, h) / 4, quad_segs=8))
        outline = mp(shape) if not shape.is_empty else MultiPolygon()
        layers = plan_layers([outline] * 3, np.array([0.2, 0.4, 0.6]), np.full(3, 0.2),
                             RegionParams(skirt_loops=0))
        grown = outline.buffer(1e-6)
        for layer in layers:
            for path in layer.paths:
                assert grown.covers(shapely.multipoints(path.points))
                if path.kind == "external_perimeter":
                    d = shapely.distance(outline.boundary, shapely.points(path.points))
                    assert d.min() > W / 2 - RegionParams().resolution - 1e-3

    check()


def _same_paths(a, b):
    assert len(a) == len(b)
    for la, lb in zip(a, b):
        assert [(p.kind, p.closed, p.width) for p in la.paths] == [(p.kind, p.closed, p.width) for p in lb.paths]
        for pa, pb in zip(la.paths, lb.paths):
            assert np.array_equal(pa.points, pb.points)


def test_worker_processes_do_not_change_the_paths():
    # 61 layers → 8 chunks of 8; supports and a brim exercise every per-layer step in the workers
    polys, tops, heights = stepped_part()
    support = [mp(box(-12, 0, -2, 10))] * len(polys)
    params = RegionParams(brim_width=2.0)
    one = plan_layers(polys, tops, heights, params, support_regions=support, jobs=1)
    _same_paths(one, plan_layers(polys, tops, heights, params, support_regions=support, jobs=2))
    _same_paths(one, plan_layers(polys, tops, heights, params, support_regions=support, jobs=3))
    assert any(p.kind == "support" for p in one[40].paths)


def test_skins_do_not_depend_on_chunk_boundaries(monkeypatch):
    # the skin over the step at z = 6 (layer 30, a chunk edge when chunks are 15 layers) is the same
    # whether its covering layers are planned in the same chunk or in the next one
    import gcodegen.parallel as parallel

    polys, tops, heights = stepped_part()
    params = RegionParams(top_thickness=0.8, bottom_thickness=0.6)
    whole = plan_layers(polys, tops, heights, params, jobs=1)
    for size in (5, 15):
        monkeypatch.setattr(parallel, "MIN_CHUNK_LAYERS", size)
        monkeypatch.setattr(parallel, "PLAN_CHUNKS", 100)
        assert len(parallel.layer_chunks(len(polys))) == -(-len(polys) // size)
        chunked = plan_layers(polys, tops, heights, params, jobs=1)
        for la, lb in zip(whole, chunked):
            for kind in ("top_solid_infill", "solid_infill", "bridge_infill", "internal_bridge_infill", "internal_infill",
                         "gap_fill", "thin_wall"):
                length_a = sum(total_length([p.points]) for p in paths_of(la, kind))
                length_b = sum(total_length([p.points]) for p in paths_of(lb, kind))
                assert abs(length_a - length_b) <= 1e-6 * max(1.0, length_a), (la.index, kind)


def test_jobs_from_the_environment(monkeypatch):
    from gcodegen.parallel import default_jobs

    monkeypatch.setenv("STL2GCODE_JOBS", "3")
    assert default_jobs() == 3
    for bad in ("two", "0"):
        monkeypatch.setenv("STL2GCODE_JOBS", bad)
        with pytest.raises(UserError, match="STL2GCODE_JOBS"):
            default_jobs()
    monkeypatch.delenv("STL2GCODE_JOBS")
    assert default_jobs() >= 1


# ----------------------------------------------------------------------------- gap fill, thin walls, bridges,
# overhangs, monotonic and narrow solid fill (issue 14)


def _fin_and_bar_stl(path):
    """A 20 × 10 × 1 mm base with a 1.2 mm fin and a 2 mm bar, 16 mm long and 4 mm tall, on it."""
    from holeopt.mesh import save_stl
    from tests.fixtures.parts import box as solid_box, to_triangles, union

    part = union([solid_box((0, 0, 0), (20, 10, 1)), solid_box((2, 3, 1), (18, 4.2, 5)), solid_box((2, 6, 1), (18, 8, 5))])
    save_stl(path, to_triangles(part))
    return path


UNIFORM_02 = ["--orient", "keep", "--layers", "uniform", "--layer-height", "0.2", "--first-layer", "0.2",
              "--min-layer", "0.2", "--set", "print.first_layer_width=0.45"]

PRUSA_INI = """layer_height = 0.2
first_layer_height = 0.2
perimeters = 2
perimeter_generator = classic
fill_density = 20%
fill_pattern = rectilinear
top_solid_layers = 4
bottom_solid_layers = 3
top_solid_min_thickness = 0
bottom_solid_min_thickness = 0
skirts = 1
extrusion_width = 0.45
first_layer_extrusion_width = 0.45
nozzle_diameter = 0.4
filament_diameter = 1.75
bed_shape = 0x0,250x0,250x210,0x210
"""


def _ours(tmp_path, stl, name, *extra):
    from plugin.cli import main

    out = tmp_path / f"{name}.gcode"
    assert main([str(stl), "-o", str(out), *UNIFORM_02, *extra]) == 0
    return out


def test_thin_fin_and_bar_are_filled(tmp_path):
    """A 1.2 mm fin (one loop fits, its core was empty) and a 2 mm bar (two loops, a gap between):
    by the independent bead rasteriser their must-be-solid area is filled as well as PrusaSlicer's
    classic generator fills it, and far better than without gap fill and thin walls."""
    from tests.reference.bead_raster import evaluate

    stl = _fin_and_bar_stl(tmp_path / "fins.stl")
    ours = evaluate(_ours(tmp_path, stl, "ours"), stl)
    without = evaluate(_ours(tmp_path, stl, "without", "--set", "print.gap_fill=false", "--set", "print.thin_walls=false"), stl)
    assert ours["narrow_mm2"] > 300  # the fin and the bar are the narrow regions
    assert ours["gap_narrow"] < 0.02 and ours["gap_solid"] < 0.01
    assert without["gap_narrow"] > 5 * ours["gap_narrow"]
    assert ours["outside"] <= without["outside"] + 0.002  # no over-fill outside the part
    text = (tmp_path / "ours.gcode").read_text()
    assert ";TYPE:Gap fill" in text


def test_thin_fin_and_bar_no_worse_than_prusaslicer(tmp_path):
    import subprocess

    from tests.conftest import require_program
    from tests.reference.bead_raster import evaluate

    exe = require_program("prusa-slicer")
    stl = _fin_and_bar_stl(tmp_path / "fins.stl")
    ini = tmp_path / "q.ini"
    ini.write_text(PRUSA_INI)
    theirs_path = tmp_path / "prusa.gcode"
    datadir = tmp_path / "datadir"
    datadir.mkdir()
    run = subprocess.run([exe, "--datadir", str(datadir), "--export-gcode", "--load", str(ini), str(stl), "--output",
                          str(theirs_path)], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    ours = evaluate(_ours(tmp_path, stl, "ours"), stl)
    theirs = evaluate(theirs_path, stl)
    assert ours["gap_narrow"] <= theirs["gap_narrow"] + 0.003, (ours["gap_narrow"], theirs["gap_narrow"])
    assert ours["gap_solid"] <= theirs["gap_solid"] + 0.003, (ours["gap_solid"], theirs["gap_solid"])


def _segment_angles(paths):
    """(directions in degrees 0–180, lengths) of every segment of `paths`."""
    seg = [np.diff(p.points, axis=0) for p in paths]
    d = np.vstack(seg) if seg else np.zeros((0, 2))
    return np.degrees(np.arctan2(d[:, 1], d[:, 0])) % 180.0, np.hypot(*d.T)


def test_bridge_over_a_5mm_gap_runs_across_as_round_beads():
    # two 4 mm pillars 5 mm apart (x 4..9), a deck from z = 3 on; the slot runs along y, 10 mm long
    pillars = mp(box(0, 0, 4, 10), box(9, 0, 13, 10))
    deck = mp(box(0, 0, 13, 10))
    n_low, n = 15, 20
    polys = [pillars] * n_low + [deck] * (n - n_low)
    heights = np.full(n, 0.2)
    params = RegionParams()
    layers = plan_layers(polys, np.cumsum(heights), heights, params)
    bridge = paths_of(layers[n_low], "bridge_infill")
    assert bridge
    angle, length = _segment_angles(bridge)
    mids = np.vstack([0.5 * (p.points[1:] + p.points[:-1]) for p in bridge])
    over = (mids[:, 0] > 4.5) & (mids[:, 0] < 8.5)
    across = (angle[over] < 5.0) | (angle[over] > 175.0)  # perpendicular to the slot: along x
    assert length[over][across].sum() >= 0.99 * length[over].sum()
    assert all(p.width == pytest.approx(params.nozzle_diameter * math.sqrt(params.bridge_flow_ratio)) for p in bridge)
    # the lines reach onto both pillars (anchored on both sides)
    xs = np.vstack([p.points for p in bridge])[:, 0]
    assert xs.min() < 4.0 - 0.5 and xs.max() > 9.0 + 0.5


def test_bridge_fan_and_round_bead_in_the_gcode():
    from gcodegen.profile import load_profile
    from gcodegen.toolpath import LayerPaths, Path
    from gcodegen.writer import write_gcode

    prof = load_profile("prusa_mk3s", "pla", overrides=["cooling.bridge_fan_speed=50", "cooling.disable_fan_first_layers=0"])
    line = np.array([[10.0, 10.0], [20.0, 10.0]])
    layer = LayerPaths(0, 0.2, 0.2, [Path("solid_infill", line, False, 0.45), Path("bridge_infill", line + [0, 1], False, 0.4),
                                     Path("solid_infill", line + [0, 2], False, 0.45)])
    text = write_gcode([layer], prof, (0.0, 0.0))
    body = text[text.index(";TYPE:Solid infill"):]
    bridge = body.index(";TYPE:Bridge infill")
    back = body.index(";TYPE:Solid infill", bridge)
    assert bridge < body.index("M106 S128") < body.index("G1 X", bridge) < back < body.index("M106 S255", back)
    # the bridge's E is that of a round 0.4 mm bead: π 0.4² / 4 per mm over the filament's section
    moves = [line for line in body[bridge:back].splitlines() if line.startswith("G1 X")]
    e = float(moves[0].split("E")[1].split()[0])
    assert e / 10.0 == pytest.approx((math.pi * 0.4**2 / 4) / (math.pi * 1.75**2 / 4), rel=2e-3)


def test_internal_bridge_over_sparse_infill_crosses_the_lines_below():
    polys, tops, heights = uniform(box(0, 0, 20, 20), n=30)
    params = RegionParams()
    layers = plan_layers(polys, tops, heights, params)
    first_skin = next(i for i, layer in enumerate(layers) if i > 5 and paths_of(layer, "internal_bridge_infill"))
    assert paths_of(layers[first_skin - 1], "internal_infill")  # it rests on sparse infill
    assert not paths_of(layers[first_skin - 1], "internal_bridge_infill")
    sparse_angle, sparse_len = _segment_angles(paths_of(layers[first_skin - 1], "internal_infill"))
    bridge_angle, bridge_len = _segment_angles(paths_of(layers[first_skin], "internal_bridge_infill"))
    main_sparse = sparse_angle[np.argmax(sparse_len)]
    main_bridge = bridge_angle[np.argmax(bridge_len)]
    assert abs(((main_bridge - main_sparse) % 180.0) - 90.0) < 1.0
    assert layers[first_skin].z_top > tops[-1] - params.top_thickness - 0.2  # the lowest layer of the top skin


def test_overhang_perimeter_on_a_60_degree_overhang(tmp_path):
    # a 10 × 10 mm column whose +x face leans out 60° from vertical from layer 5 on: 0.2 · tan 60° per layer
    h = 0.2
    n = 15
    grow = h * math.tan(math.radians(60.0))
    polys = [mp(box(0, 0, 10 + max(0, i - 4) * grow, 10)) for i in range(n)]
    heights = np.full(n, h)
    layers = plan_layers(polys, np.cumsum(heights), heights)
    over = [p for layer in layers[6:] for p in paths_of(layer, "overhang_perimeter")]
    assert over and all(0.5 < p.overhang <= 1.0 for p in over)
    for layer in layers[6:]:
        right = 10 + (layer.index - 4) * grow
        pts = vertices(paths_of(layer, "overhang_perimeter"))
        assert len(pts) and np.all(pts[:, 0] > right - 1.0)  # only on the leaning face
    assert not any(paths_of(layer, "overhang_perimeter") for layer in layers[:5])
    from gcodegen.profile import load_profile
    from gcodegen.writer import write_gcode

    prof = load_profile("prusa_mk3s", "pla", overrides=["cooling.min_layer_time=0"])
    text = write_gcode(layers, prof, (50.0, 50.0))
    feeds: dict[str, set] = {}
    kind, feed = None, None
    for line in text.splitlines():
        if line.startswith(";TYPE:"):
            kind = line[6:]
        elif line.startswith("G1 ") and " F" in line:
            feed = int(line.split(" F")[1].split()[0])
        if line.startswith("G1 X") and " E" in line and kind:
            feeds.setdefault(kind, set()).add(feed)
    assert feeds["Overhang perimeter"] == {int(round(prof.speeds.overhang_perimeter * 60))}  # all wholly over air
    assert int(round(prof.speeds.external_perimeter * 60)) in feeds["External perimeter"]


def _printed_lines(paths, direction):
    """The fill lines of `paths` in print order: each straight step at least 1 mm long along `direction`
    (a unit (2,) vector), as (order, across, lo, hi): its position across the lines and its extent along
    them, mm."""
    normal = np.array([-direction[1], direction[0]])
    rows = []
    for p in paths:
        for a, b in zip(p.points[:-1], p.points[1:]):
            along = (b - a) @ direction
            if abs(along) >= 1.0 and abs((b - a) @ normal) < 1e-6:
                rows.append((len(rows), float(a @ normal), float(min(a @ direction, b @ direction)),
                             float(max(a @ direction, b @ direction))))
    return np.array(rows)


def test_top_surface_is_monotonic_and_its_lines_are_linked_around_a_hole():
    """PrusaSlicer's monotonic fill: every line prints after the lines beside it on one side that it
    overlaps (a hole splits the sweep into a run on each side, printed one after the other), and the
    lines of a run are linked along the boundary into one path, not laid one by one."""
    polys, tops, heights = uniform(box(0, 0, 20, 20).difference(Point(10, 10).buffer(3)), n=10)
    layers = plan_layers(polys, tops, heights, RegionParams())
    for layer in (layers[-1], layers[0]):
        kind = "top_solid_infill" if layer is layers[-1] else "solid_infill"
        lines = [p for p in paths_of(layer, kind) if not p.closed]
        angle, length = _segment_angles(lines)
        main = math.radians(angle[np.argmax(length)])
        rows = _printed_lines(lines, np.array([math.cos(main), math.sin(main)]))
        assert len(rows) > 30
        across = np.unique(np.round(rows[:, 1], 3))
        pitch = float(np.median(np.diff(across)))
        order, pos, lo, hi = rows.T
        # pairs of lines side by side (one pitch apart) that overlap along the lines
        side = np.abs(np.abs(pos[:, None] - pos[None, :]) - pitch) < 1e-3
        overlap = (np.minimum(hi[:, None], hi[None, :]) - np.maximum(lo[:, None], lo[None, :])) > 1e-3
        i, j = np.nonzero(side & overlap & (pos[:, None] < pos[None, :]))
        assert len(i) > 20
        later = order[j] > order[i]
        assert later.all() or not later.any(), f"{kind}: the sweep goes back on {min(later.sum(), (~later).sum())} pairs"
        # the lines around the hole: one run below, one on each side, one above (and the few the hole's
        # tangents split off), each linked into one path
        assert len(lines) <= 8, f"{kind}: {len(lines)} paths for {len(rows)} lines"


def test_narrow_solid_ring_is_concentric():
    # a nut-trap-like floor: an annulus 2.1 mm wide around a 3 mm hole, three solid layers; with one
    # perimeter its solid fill is under three beads across
    ring = Point(0, 0).buffer(3.6, quad_segs=32).difference(Point(0, 0).buffer(1.5, quad_segs=32))
    polys, tops, heights = uniform(ring, n=3)
    layers = plan_layers(polys, tops, heights, RegionParams(perimeters=1, narrow_solid_fill="concentric"))
    solid = paths_of(layers[0], "solid_infill")
    assert solid and all(p.closed for p in solid)  # loops around the hole, no stubs across the ring
    radii = [np.hypot(*p.points.T) for p in solid]
    assert all(r.max() - r.min() < 0.05 for r in radii)  # concentric with the hole


def test_gap_fill_is_deterministic_and_keeps_hole_walls():
    from gcodegen.profile import load_profile
    from gcodegen.writer import write_gcode

    part = box(0, 0, 20, 10).difference(Point(5, 5).buffer(1.5, quad_segs=32)).union(box(20, 4, 30, 5.2))
    polys, tops, heights = uniform(part, n=5)
    prof = load_profile("prusa_mk3s", "pla")
    with_fill = plan_layers(polys, tops, heights, RegionParams())
    without = plan_layers(polys, tops, heights, RegionParams(gap_fill=False, thin_walls=False))
    assert write_gcode(with_fill, prof, (50.0, 50.0)) == write_gcode(plan_layers(polys, tops, heights, RegionParams()), prof,
                                                                     (50.0, 50.0))
    assert any(p.kind in ("gap_fill", "thin_wall") for layer in with_fill for p in layer.paths)
    for a, b in zip(with_fill, without):  # the loops (around the hole too) are the same with and without
        loops_a = [p.points for p in a.paths if p.kind in ("external_perimeter", "perimeter")]
        loops_b = [p.points for p in b.paths if p.kind in ("external_perimeter", "perimeter")]
        assert len(loops_a) == len(loops_b)
        assert all(np.array_equal(x, y) for x, y in zip(sorted(loops_a, key=len), sorted(loops_b, key=len)))


def test_gap_fill_beads_fill_their_gap_by_volume():
    """A gap w wide between its neighbours' bead edges gets w·h of plastic per mm of path (the
    h·(1 − π/4) overlap every pair of neighbouring beads shares is added to its width, as
    PrusaSlicer's gap fill does), so even the narrowest gap on the thickest layer has a positive
    cross-section."""
    from gcodegen.bead import cross_section_area
    from gcodegen.regions import RegionParams, _Bead, _gap_item

    narrowest = RegionParams().gap_fill_min_width
    skeleton = np.array([narrowest, 0.2, 0.45, 0.8])
    line = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0]])
    for h in (0.05, 0.2, 0.3):
        item = _gap_item(_Bead("gap_fill", line, skeleton), h)
        np.testing.assert_allclose(cross_section_area(item.widths, h), skeleton * h, rtol=1e-12)
        assert (cross_section_area(item.widths, h) > 0).all()
    # a thin wall reaches the part's surface on its sides (a hole's wall): exactly as wide as the wall
    np.testing.assert_array_equal(_gap_item(_Bead("thin_wall", line, skeleton), 0.2).widths, skeleton)


def test_voronoi_vertex_radius_is_the_distance_to_the_nearest_sample():
    # the gap fill's bead widths are twice these radii: each Voronoi vertex is as far from its
    # nearest sample as its circumradius (brute force over every sample)
    from gcodegen.regions import _unique_rows, voronoi_edges

    rng = np.random.default_rng(7)
    raw = np.round(rng.uniform(0.0, 5.0, (600, 2)), 2)  # rounded: duplicates, as on a densified ring
    samples = _unique_rows(raw)
    assert np.array_equal(samples, np.unique(raw, axis=0))
    ends, radius = voronoi_edges(samples)
    assert len(ends) > 1000
    tips = ends.reshape(-1, 2)
    nearest = np.sqrt(((tips[:, None, :] - samples[None, :, :]) ** 2).sum(axis=2)).min(axis=1)
    np.testing.assert_allclose(radius.reshape(-1), nearest, rtol=0.0, atol=1e-9)


def test_gap_skeleton_is_the_voronoi_edges_inside_the_gap_in_their_order():
    # gap fill drops the Voronoi triangles that fail the cheap tests before pairing their sides: the
    # edges left must be exactly those of the whole diagram that lie in the gap with both ends at
    # least the minimum radius from the samples, in the diagram's order (the beads follow that order)
    from gcodegen.regions import SKELETON_STEP, _inside_voronoi_edges, _unique_rows, voronoi_edges

    ring = Point(0, 0).buffer(5.0, quad_segs=64).difference(Point(0.3, 0).buffer(4.8, quad_segs=64))
    slot = box(-7.0, -0.06, -5.2, 0.06)  # a 0.12 mm sliver, and a wider pocket beside it
    gaps = MultiPolygon([ring, slot, box(6.0, -1.0, 7.0, 1.0)])
    samples = _unique_rows(shapely.get_coordinates(shapely.segmentize(shapely.boundary(gaps), SKELETON_STEP)))
    min_radius = 0.035
    ends, radius = voronoi_edges(samples)
    tips = ends.reshape(-1, 2)
    keep = (radius >= min_radius).all(axis=1) & shapely.contains_xy(gaps, tips[:, 0], tips[:, 1]).reshape(-1, 2).all(axis=1)
    keep[keep] = shapely.contains_properly(gaps, shapely.linestrings(ends[keep]))
    got_ends, got_radius = _inside_voronoi_edges(gaps, samples, min_radius)
    assert keep.sum() > 500
    np.testing.assert_array_equal(got_ends, ends[keep])
    np.testing.assert_array_equal(got_radius, radius[keep])


def test_zigzag_links_stay_inside_a_comb():
    # a comb (teeth 1 mm apart): the zig-zags may link along the back and inside a tooth, never across the slots
    comb = box(0, 0, 20, 2).union(shapely.union_all([box(x, 2, x + 1, 10) for x in range(0, 20, 2)]))
    lines = Rectilinear(angle=0.0, alternate=False).fill(comb, 0, 0.1, 0.45)
    assert lines and max(len(line) for line in lines) > 4
    tolerant = comb.buffer(1e-6)
    assert all(tolerant.covers(LineString(line)) for line in lines)
    # joining only adds links: every scan segment is still printed
    segments = Rectilinear(angle=0.0, alternate=False, connect=False).fill(comb, 0, 0.1, 0.45)
    printed = shapely.union_all([LineString(line) for line in lines]).buffer(1e-6)
    assert len(lines) < len(segments) and all(printed.covers(LineString(s)) for s in segments)


def test_gap_bead_skeleton_is_simplified_within_tolerance():
    """A gap bead along a 5 mm-radius ring, sampled every 0.05 mm with a slowly changing width, is
    written as a few dozen moves instead of hundreds, no dropped point farther than the tolerance
    from the simplified path in (x, y, weighted width)."""
    from gcodegen.regions import GAP_PATH_TOLERANCE, GAP_WIDTH_WEIGHT, _simplified

    angle = np.linspace(0.0, np.pi, 315)
    points = np.column_stack([5.0 * np.cos(angle), 5.0 * np.sin(angle), GAP_WIDTH_WEIGHT * (0.1 + 0.05 * np.sin(3 * angle))])
    keep = _simplified(points, GAP_PATH_TOLERANCE)
    assert keep[0] and keep[-1] and 10 < keep.sum() < 60
    kept = points[keep]
    for p in points[~keep]:  # distance to the nearest simplified segment
        a, b = kept[:-1], kept[1:]
        t = np.clip(((p - a) * (b - a)).sum(axis=1) / ((b - a) ** 2).sum(axis=1), 0.0, 1.0)
        assert np.min(np.linalg.norm(a + t[:, None] * (b - a) - p, axis=1)) <= GAP_PATH_TOLERANCE + 1e-12
