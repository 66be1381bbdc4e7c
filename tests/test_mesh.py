"""STL loading: binary and ASCII, welding, adjacency, and every bad input a user can give."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from holeopt.errors import UserError
from holeopt.mesh import load_stl, mesh_from_triangles, save_stl


def box_triangles(size=(2.0, 3.0, 4.0)) -> np.ndarray:
    """(12, 3, 3) outward-wound triangles of an axis-aligned box with a corner at the origin."""
    x, y, z = size
    v = np.array([[0, 0, 0], [x, 0, 0], [x, y, 0], [0, y, 0], [0, 0, z], [x, 0, z], [x, y, z], [0, y, z]], float)
    f = [[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4],
         [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]]
    return v[np.array(f)]


def write_ascii(path, triangles):
    lines = ["solid test"]
    for t in triangles:
        lines += ["facet normal 0 0 0", "outer loop"] + [f"vertex {p[0]} {p[1]} {p[2]}" for p in t]
        lines += ["endloop", "endfacet"]
    path.write_text("\n".join(lines + ["endsolid test"]) + "\n")


def test_binary_and_ascii_give_the_same_closed_mesh(tmp_path):
    tris = box_triangles()
    save_stl(tmp_path / "b.stl", tris)
    write_ascii(tmp_path / "a.stl", tris)
    for name in ("a.stl", "b.stl"):
        mesh = load_stl(tmp_path / name)
        assert len(mesh.faces) == 12 and len(mesh.vertices) == 8
        assert (mesh.edge_face_count == 2).all() and len(mesh.edges) == 18
        assert mesh.volume == pytest.approx(24.0, rel=1e-6)
        assert mesh.warnings == ()
        # facet order is the STL's: facet 2 is the top face
        assert mesh.normals[2] == pytest.approx([0, 0, 1])


def test_inside_out_mesh_is_flipped_with_a_warning():
    mesh = mesh_from_triangles(box_triangles()[:, [0, 2, 1]])
    assert mesh.volume > 0
    assert any("inside out" in w for w in mesh.warnings)


def test_open_and_flipped_facets_are_counted_not_fatal():
    tris = box_triangles()
    opened = mesh_from_triangles(tris[1:])
    assert any("1 open" in w or "3 open" in w for w in opened.warnings)
    flipped = tris.copy()
    flipped[3] = flipped[3][[0, 2, 1]]
    mesh = mesh_from_triangles(flipped)
    assert any("opposite winding" in w for w in mesh.warnings)


def test_welding_merges_float32_noise_but_not_distinct_points():
    tris = box_triangles()
    noisy = tris + np.random.default_rng(0).normal(scale=1e-9, size=tris.shape)
    assert len(mesh_from_triangles(noisy).vertices) == 8


@pytest.mark.parametrize(
    "content, message",
    [
        (b"", "empty"),
        (b"hello, this is not a mesh at all" * 3, "not an STL"),
        (b"solid x\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0\n", "malformed ASCII STL"),
        (b"solid x\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 one 0\nendloop\nendfacet\n",
         "not three numbers"),
        (b"solid x\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\nendloop\n", "malformed"),
        (b"solid x\nendsolid x\n", "zero facets"),
        (b"\0" * 80 + struct.pack("<I", 0), "zero facets"),
    ],
)
def test_bad_files_give_one_line_errors(tmp_path, content, message):
    path = tmp_path / "bad.stl"
    path.write_bytes(content)
    with pytest.raises(UserError, match=message) as info:
        load_stl(path)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("name", ["x-end-idler.stl", "z-axis-top.stl", "endstop-block.stl"])
def test_ascii_models_read_as_numpy_stl_reads_them(name):
    from tests.conftest import MODELS

    path = MODELS / name
    if not path.exists():
        pytest.skip(f"{path} not found (../shared/models is not beside the repo)")
    import io

    import stl
    from stl import mesh as npstl

    from holeopt.mesh import parse_stl_bytes

    data = path.read_bytes()
    triangles, _ = parse_stl_bytes(data, name)
    reference = npstl.Mesh.from_file(name, fh=io.BytesIO(data), mode=stl.Mode.ASCII, speedups=False)
    np.testing.assert_array_equal(triangles, reference.vectors.astype(np.float64))


def test_missing_file_and_folder(tmp_path):
    with pytest.raises(UserError, match="no such file"):
        load_stl(tmp_path / "missing.stl")
    with pytest.raises(UserError, match="is a folder"):
        load_stl(tmp_path)


def test_nan_and_degenerate_facets(tmp_path):
    tris = box_triangles()
    tris[4, 1, 2] = np.nan
    save_stl(tmp_path / "nan.stl", tris)
    with pytest.raises(UserError, match="NaN or infinite"):
        load_stl(tmp_path / "nan.stl")
    flat = np.zeros((5, 3, 3))
    flat[:, 1, 0] = 1.0
    flat[:, 2, 0] = 2.0  # collinear corners: zero area
    save_stl(tmp_path / "flat.stl", flat)
    with pytest.raises(UserError, match="degenerate"):
        load_stl(tmp_path / "flat.stl")


def test_some_degenerate_facets_are_reported_and_ignored():
    tris = np.concatenate([box_triangles(), [[[0, 0, 0], [1, 0, 0], [2, 0, 0]]]])
    mesh = mesh_from_triangles(tris)
    assert not mesh.valid[-1] and mesh.valid[:-1].all()
    assert any("1 degenerate" in w for w in mesh.warnings)
    assert mesh.normals[-1] == pytest.approx([0, 0, 0])


def test_transformed_rests_on_bed_and_keeps_facet_order():
    mesh = mesh_from_triangles(box_triangles())
    rot = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], float)  # 90° about X
    moved = mesh.transformed(rot)
    lo, hi = moved.bbox
    assert lo[2] == pytest.approx(0) and hi[2] == pytest.approx(3.0)
    assert moved.normals[2] == pytest.approx(rot @ mesh.normals[2])
