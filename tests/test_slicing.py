"""gcodegen.slicing: analytic slice areas, orientation, vertex-on-plane, gap closing, speed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcodegen.slicing import close_gaps, loops_to_polygons, signed_area, slice_loops, slice_mesh
from holeopt.mesh import mesh_from_triangles

m3 = pytest.importorskip("manifold3d")


def to_mesh(manifold):
    data = manifold.to_mesh64()  # double precision, as manifold computes its own sections
    vertices = np.asarray(data.vert_properties)[:, :3].astype(np.float64)
    return mesh_from_triangles(vertices[np.asarray(data.tri_verts)])


def box_triangles(x=20.0, y=10.0, z=5.0):
    v = np.array([[0, 0, 0], [x, 0, 0], [x, y, 0], [0, y, 0], [0, 0, z], [x, 0, z], [x, y, z], [0, y, z]], float)
    f = [[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4],
         [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]]
    return v[np.array(f)]


def octahedron():
    v = np.array([[1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    f = []
    for k in range(4):
        a, b = k, (k + 1) % 4
        f.append([a, b, 4])
        f.append([b, a, 5])
    return v[np.array(f)] + np.array([0.0, 0.0, 1.0])  # resting on z = 0, equator at z = 1


def regular_polygon_area(n, r):
    return 0.5 * n * r * r * math.sin(2 * math.pi / n)


def rel(a, b):
    return abs(a - b) / abs(b)


def test_box_areas_and_orientation():
    mesh = mesh_from_triangles(box_triangles())
    z = np.array([0.5, 2.5, 4.999])
    polys = slice_mesh(mesh, z)
    for p in polys:
        assert rel(p.area, 200.0) < 1e-9
        assert len(p.geoms) == 1 and len(p.geoms[0].interiors) == 0
    loops = slice_loops(mesh, z).loops
    assert all(len(ls) == 1 and signed_area(ls[0]) > 0 for ls in loops)  # outer contour CCW


def test_plane_exactly_through_vertices():
    mesh = mesh_from_triangles(box_triangles())
    # a vertex on the plane counts as above it: bottom face -> nothing, top face -> the full face
    areas = [p.area for p in slice_mesh(mesh, [0.0, 5.0, 5.0 + 1e-9, -1.0])]
    assert areas[0] == 0.0 and rel(areas[1], 200.0) < 1e-9 and areas[2] == 0.0 and areas[3] == 0.0
    octa = mesh_from_triangles(octahedron())
    # the equator plane passes through four vertices
    for z in (1.0, 0.5, 1.5, 0.25, 1.0 + 1e-12):
        expected = 2.0 * (1.0 - abs(z - 1.0)) ** 2
        (p,) = slice_mesh(octa, [z])
        assert rel(p.area, expected) < 1e-6
    assert slice_mesh(octa, [2.0])[0].area == 0.0  # touching the apex only


def test_triangular_prism():
    tri = [[0.0, 0.0], [12.0, 0.0], [3.0, 7.0]]
    mesh = to_mesh(m3.Manifold.extrude(m3.CrossSection([tri]), 8.0))
    for p in slice_mesh(mesh, np.linspace(0.1, 7.9, 9)):
        assert rel(p.area, 0.5 * 12 * 7) < 1e-6


def test_plate_with_polygonal_holes():
    n, r = 12, 2.5
    plate = m3.Manifold.cube([30.0, 20.0, 4.0])
    for cx, cy in ((8.0, 10.0), (22.0, 10.0)):
        plate = plate - m3.Manifold.cylinder(10.0, r, r, n).translate([cx, cy, -3.0])
    mesh = to_mesh(plate)
    expected = 600.0 - 2 * regular_polygon_area(n, r)
    polys = slice_mesh(mesh, np.linspace(0.05, 3.95, 7))
    for p in polys:
        assert rel(p.area, expected) < 1e-6
        assert len(p.geoms) == 1 and len(p.geoms[0].interiors) == 2
    loops = slice_loops(mesh, [2.0]).loops[0]
    signs = sorted(np.sign([signed_area(loop) for loop in loops]))
    assert signs == [-1, -1, 1]  # holes clockwise, contour counter-clockwise


def test_sphere_polyhedron_matches_manifold_sections():
    sphere = m3.Manifold.sphere(10.0, 48).translate([0.0, 0.0, 10.0])
    mesh = to_mesh(sphere)
    z = np.array([0.3, 2.0, 7.77, 10.0, 13.1, 19.6])
    for zz, p in zip(z, slice_mesh(mesh, z)):
        assert rel(p.area, sphere.slice(float(zz)).area()) < 1e-6


def test_nested_islands_and_unsorted_planes():
    outer = m3.Manifold.cube([20.0, 20.0, 3.0])
    ring = outer - m3.Manifold.cube([16.0, 16.0, 10.0]).translate([2.0, 2.0, -1.0])
    pin = m3.Manifold.cube([4.0, 4.0, 3.0]).translate([8.0, 8.0, 0.0])
    mesh = to_mesh(ring + pin)
    z = np.array([2.5, 0.5, 1.5])
    polys = slice_mesh(mesh, z)
    for p in polys:
        assert rel(p.area, 400.0 - 256.0 + 16.0) < 1e-9
        assert len(p.geoms) == 2
    assert [len(x) for x in slice_loops(mesh, z).loops] == [3, 3, 3]


def test_non_manifold_shared_edge():
    # two boxes sharing only a vertical edge: four facets on that edge
    a = box_triangles(10.0, 10.0, 5.0)
    b = box_triangles(10.0, 10.0, 5.0) + np.array([10.0, 10.0, 0.0])
    sliced = slice_loops(mesh_from_triangles(np.concatenate([a, b])), [2.5])
    assert sliced.chains_dropped == 0
    (p,) = slice_mesh(mesh_from_triangles(np.concatenate([a, b])), [2.5])
    assert rel(p.area, 200.0) < 1e-9


def test_gap_closing_and_dropped_chains():
    cube = m3.Manifold.cube([10.0, 10.0, 10.0]).refine(20)  # facets ~0.5 mm
    tris = np.asarray(cube.to_mesh().vert_properties)[:, :3][np.asarray(cube.to_mesh().tri_verts)]
    centroids = tris.mean(axis=1)
    side = np.flatnonzero(np.isclose(tris[:, :, 0], 10.0).all(axis=1) & (np.abs(centroids[:, 2] - 5.0) < 0.3))
    open_mesh = mesh_from_triangles(np.delete(tris, side[:2], axis=0))
    sliced = slice_loops(open_mesh, [4.9, 5.0, 5.1])
    assert sliced.gaps_closed > 0 and sliced.chains_dropped == 0
    for p in map(loops_to_polygons, sliced.loops):
        assert rel(p.area, 100.0) < 1e-9
    # a stray facet gives an open chain that cannot close: dropped and counted
    stray = np.array([[[30.0, 0.0, 4.0], [32.0, 0.0, 6.0], [30.0, 3.0, 6.0]]])
    sliced = slice_loops(mesh_from_triangles(np.concatenate([tris, stray])), [5.0])
    assert sliced.chains_dropped == 1 and len(sliced.loops[0]) == 1 and sliced.warnings


def test_flipped_facet_still_closes():
    cube = m3.Manifold.cube([10.0, 10.0, 10.0]).refine(20).to_mesh()
    tris = np.asarray(cube.vert_properties)[:, :3][np.asarray(cube.tri_verts)]
    hit = np.flatnonzero((tris[:, :, 2].min(axis=1) < 5.2) & (tris[:, :, 2].max(axis=1) > 5.2))[0]
    tris[hit] = tris[hit][[0, 2, 1]]
    (p,) = slice_mesh(mesh_from_triangles(tris), [5.2])
    assert rel(p.area, 100.0) < 1e-9


def test_close_gaps_reverses_chains():
    a = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.3, 10.0]])
    b = np.array([[0.0, 9.8], [0.0, 0.2]])[::-1]  # runs the wrong way
    closed, joins, dropped = close_gaps([a, b], 0.5)
    assert len(closed) == 1 and dropped == 0 and joins == 2
    assert rel(abs(signed_area(closed[0])), 100.0) < 0.02


def test_deterministic():
    mesh = to_mesh(m3.Manifold.sphere(5.0, 32).translate([0, 0, 5]))
    z = np.linspace(0.1, 9.9, 25)
    a = slice_loops(mesh, z).loops
    b = slice_loops(mesh, z).loops
    assert all(len(x) == len(y) and all(np.array_equal(u, v) for u, v in zip(x, y)) for x, y in zip(a, b))


def test_moderate_mesh_matches_manifold_sections():
    sphere = m3.Manifold.sphere(20.0, 200).translate([0, 0, 20])
    mesh = to_mesh(sphere)
    assert len(mesh.faces) > 15000
    z = np.linspace(0.05, 39.95, 400)
    polys = slice_mesh(mesh, z)  # its speed is measured in bench/, against PrusaSlicer and CuraEngine
    for k in (3, 200, 396):
        assert rel(polys[k].area, sphere.slice(float(z[k])).area()) < 1e-6


@pytest.mark.parametrize("z", [[], [100.0]])
def test_empty(z):
    mesh = mesh_from_triangles(box_triangles())
    out = slice_mesh(mesh, z)
    assert len(out) == len(z) and all(p.is_empty for p in out)


def test_slicing_in_workers_gives_the_same_polygons(monkeypatch):
    import shapely

    from gcodegen import slicing

    mesh = to_mesh(m3.Manifold.sphere(5.0, 32).translate([0, 0, 5]))
    z = np.r_[np.linspace(0.1, 9.9, 40), 5.0, 0.2]  # unsorted, one plane twice
    here = slice_mesh(mesh, z, jobs=1)
    monkeypatch.setattr(slicing, "PARALLEL_SLICE_WORK", 1)  # this small mesh would otherwise stay in-process
    forked = slice_mesh(mesh, z, jobs=2)
    assert len(forked) == len(here) == 42
    assert all(shapely.to_wkb(a) == shapely.to_wkb(b) for a, b in zip(forked, here))
    assert all(not p.is_empty for p in forked)
