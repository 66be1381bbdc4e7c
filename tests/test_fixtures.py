"""The CSG test parts are what they claim: closed manifolds whose hole truths match their facets."""

from __future__ import annotations

import functools
import math
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("manifold3d", reason="the CSG fixtures need manifold3d: pip install -e '.[test]'")

from holeopt.mesh import load_stl, mesh_from_triangles  # noqa: E402
from tests.fixtures import parts as P  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
NAMES = sorted(P.all_parts())

#: walls crossed by another surface: their facets are split, so no 2-per-segment count
SPLIT = {
    ("tube_radial_hole", "bore"),
    ("tube_radial_hole", "radial"),
    ("cross_bores", "bore_x"),
    ("cross_bores", "bore_y"),
    ("trestle", "CH5"),
    ("trestle", "CH6"),
}
#: walls ending on a curved or oblique surface: depth is the ideal-circle value (see the builders)
IDEAL_DEPTH = {("tube_radial_hole", "radial"), ("trestle", "CH6"), ("tilted_hole", "tilted")}


@functools.lru_cache(maxsize=None)
def part(name: str) -> P.Part:
    return P.all_parts()[name]()


@functools.lru_cache(maxsize=None)
def facets(name: str, hole: str) -> np.ndarray:
    p = part(name)
    return P.truth_facets(p.triangles, p.hole(hole))


def each_hole(name: str, check) -> None:
    """Run `check(name, hole_name)` on every hole of part `name`; fail naming each hole that fails.
    Parts are built here, inside the test, so a broken builder fails its own part's tests only."""
    failures = []
    for h in part(name).holes:
        try:
            check(name, h.name)
        except AssertionError as exc:
            failures.append(f"{name}/{h.name}: {exc}")
    assert not failures, "\n".join(failures)


def facet_areas(triangles: np.ndarray) -> np.ndarray:
    return np.linalg.norm(np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0]), axis=1) / 2


# ---------------------------------------------------------------------------------------------- solids


@pytest.mark.parametrize("name", NAMES)
def test_part_is_closed_outward_manifold(name):
    p = part(name)
    assert p.triangles.dtype == np.float64 and p.triangles.ndim == 3 and p.triangles.shape[1:] == (3, 3)
    mesh = mesh_from_triangles(p.triangles, source=name)
    assert mesh.warnings == ()
    assert (mesh.edge_face_count == 2).all()
    assert mesh.valid.all()
    assert mesh.volume > 0
    assert len(mesh.faces) == len(p.triangles)  # welding keeps facet order and count
    assert p.description


@pytest.mark.parametrize("name", NAMES)
def test_parts_are_deterministic(name):
    again = P.all_parts()[name]()
    assert again.triangles.tobytes() == part(name).triangles.tobytes()


def test_plate_volume_is_exact():
    """Volume of the plate minus regular-polygon prisms: the geometry is what the docstring says."""
    p = part("plate_through_holes")
    prisms = sum(h.segments / 2 * h.radius**2 * math.sin(2 * math.pi / h.segments) * h.depth for h in p.holes)
    assert mesh_from_triangles(p.triangles).volume == pytest.approx(60 * 30 * 6 - prisms, rel=1e-9)


# ---------------------------------------------------------------------------------------------- truths


def _check_truth_is_well_formed(name, hole):
    h = part(name).hole(hole)
    assert h.axis.shape == (3,) and h.center.shape == (3,)
    assert np.linalg.norm(h.axis) == pytest.approx(1.0, abs=1e-12)
    assert h.axis[np.argmax(np.abs(h.axis))] > 0
    assert h.diameter > 0 and h.depth > 0 and 24 <= h.segments <= 128


def _check_truth_facets_lie_on_the_wall(name, hole):
    p = part(name)
    h = p.hole(hole)
    f = facets(name, hole)
    assert len(f) > 0
    tri = p.triangles[f]
    rel = tri - h.center
    radial = rel - (rel @ h.axis)[..., None] * h.axis
    sagitta = h.radius * (1 - math.cos(math.pi / h.segments))
    eps = 1e-4 * max(h.diameter, 1.0)
    centroid_r = np.linalg.norm(radial.mean(axis=1), axis=1)
    assert np.all(np.abs(centroid_r - h.radius) <= sagitta + eps)
    corner_r = np.linalg.norm(radial, axis=2)
    assert np.all((corner_r >= h.apothem - eps) & (corner_r <= h.radius + eps))
    # normals face the axis
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert np.all(np.einsum("ij,ij->i", n, radial.mean(axis=1)) < 0)


def _check_truth_facet_count_and_strictness(name, hole):
    p = part(name)
    h = p.hole(hole)
    f = facets(name, hole)
    strict = P.truth_facets(p.triangles, h, include_split=False)
    assert set(strict) <= set(f)
    if (name, hole) in SPLIT:
        assert len(f) > len(strict)  # the crossing surface splits some wall facets
    else:
        assert len(f) == 2 * h.segments  # manifold3d: each prism side is one quad = 2 triangles
        assert np.array_equal(f, strict)


def _check_depth_is_the_wall_extent(name, hole):
    p = part(name)
    h = p.hole(hole)
    lo, hi = P.wall_extent(p.triangles, facets(name, hole), h)
    if (name, hole) in IDEAL_DEPTH:
        sag = 0.02 * h.diameter  # the faceted end curves differ from the ideal ones by about a sagitta
        assert hi - lo == pytest.approx(h.depth, abs=sag)
        assert (lo + hi) / 2 == pytest.approx(0.0, abs=sag)
    else:
        assert lo == pytest.approx(-h.depth / 2, abs=1e-6)
        assert hi == pytest.approx(h.depth / 2, abs=1e-6)


def _ideal_area(radius: float, length) -> float:
    """∫ r·length(φ) dφ over the circle: the area of an ideal cylindrical wall whose axial length at
    angle φ is length(φ) (vectorised callable)."""
    phi = np.linspace(0.0, 2 * math.pi, 20001)[:-1]
    return float(radius * np.mean(length(phi)) * 2 * math.pi)


def _expected_area(name: str, hole: str) -> tuple[float, float]:
    """(expected wall area mm², relative tolerance). Exact for unsplit prism walls; an ideal-circle
    integral scaled by the polygon's perimeter ratio for split walls."""
    h = part(name).hole(hole)
    n, r = h.segments, h.radius
    perimeter = 2 * n * r * math.sin(math.pi / n)
    polygon = perimeter / (2 * math.pi * r)
    if (name, hole) not in SPLIT:
        if name == "tilted_hole":
            return perimeter * 8.0 / abs(h.axis[2]), 1e-9  # parallelograms of axial length t / cos θ
        return perimeter * h.depth, 1e-9
    sq = lambda v: np.sqrt(np.clip(v, 0.0, None))  # noqa: E731
    a_rad = 2.5
    cases = {
        ("cross_bores", "bore_y"): (3.0, lambda f: 30 - 2 * sq(25 - 9 * np.sin(f) ** 2)),
        ("cross_bores", "bore_x"): (5.0, lambda f: 30 - 2 * sq(9 - 25 * np.sin(f) ** 2)),
        ("tube_radial_hole", "bore"): (8.0, lambda f: 30 - np.where(np.cos(f) > 0, 2 * sq(a_rad**2 - 64 * np.sin(f) ** 2), 0)),
        ("tube_radial_hole", "radial"): (a_rad, lambda f: sq(144 - (a_rad * np.cos(f)) ** 2) - sq(64 - (a_rad * np.cos(f)) ** 2)),
        ("trestle", "CH5"): (3.0, lambda f: 13 - np.where(np.sin(f) > 0, 2 * sq(0.64 - 9 * np.cos(f) ** 2), 0)),
        ("trestle", "CH6"): (0.8, lambda f: 5 - sq(9 - 0.64 * np.sin(f) ** 2)),
    }
    radius, length = cases[(name, hole)]
    return _ideal_area(radius, length) * polygon, 0.01


def _check_truth_facets_cover_the_whole_wall(name, hole):
    """The area of the truth facets equals the wall's area: no wall facet is missing."""
    p = part(name)
    area = facet_areas(p.triangles[facets(name, hole)]).sum()
    expected, rel = _expected_area(name, hole)
    assert area == pytest.approx(expected, rel=rel)


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize(
    "check",
    [
        _check_truth_is_well_formed,
        _check_truth_facets_lie_on_the_wall,
        _check_truth_facet_count_and_strictness,
        _check_depth_is_the_wall_extent,
        _check_truth_facets_cover_the_whole_wall,
    ],
    ids=lambda check: check.__name__.removeprefix("_check_"),
)
def test_every_hole_truth(name, check):
    each_hole(name, check)


@pytest.mark.parametrize("name", NAMES)
def test_holes_do_not_share_facets(name):
    p = part(name)
    seen: set[int] = set()
    for h in p.holes:
        f = set(facets(name, h.name).tolist())
        assert not (f & seen), h.name
        seen |= f


def test_convex_cylinders_are_not_holes():
    """A truth laid on a boss or a tube's outside selects nothing: those walls face away."""
    boss = part("boss_plate")
    assert boss.holes == ()
    for x, r, h, n in ((10.0, 4.0, 6.0, 32), (30.0, 6.0, 4.0, 64), (50.0, 3.0, 20.0, 96)):
        fake = P.HoleTruth("boss", np.array([0.0, 0.0, 1.0]), np.array([x, 15.0, 4.0 + h / 2]), 2 * r, h, n)
        assert len(P.truth_facets(boss.triangles, fake)) == 0
        flipped = P.HoleTruth("boss", np.array([0.0, 0.0, -1.0]), fake.center, 2 * r, h, n)
        assert len(P.truth_facets(boss.triangles, flipped)) == 0
    tube = part("tube_radial_hole")
    outside = P.HoleTruth("outside", np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 15.0]), 24.0, 30.0, 96)
    assert len(P.truth_facets(tube.triangles, outside)) == 0


def test_chamfers_and_fillets_are_not_wall():
    """The rims' facets are outside every truth: only the cylinder counts."""
    for name in ("plate_chamfered_holes", "plate_filleted_holes"):
        p = part(name)
        for h in p.holes:
            f = facets(name, h.name)
            along = (p.triangles[f] - h.center) @ h.axis
            assert np.abs(along).max() <= h.depth / 2 + 1e-9
            # facets touching the hole above/below the wall (the rim) are not in the truth
            rel = p.triangles - h.center
            ax = rel @ h.axis
            rad = np.linalg.norm(rel - ax[..., None] * h.axis, axis=2)
            rim = np.flatnonzero((rad.max(axis=1) < h.radius + 2.0) & (np.abs(ax.mean(axis=1)) > h.depth / 2 + 1e-6))
            assert len(rim) > 0 and not set(rim) & set(f)


# ---------------------------------------------------------------------------------------------- seed parts


def test_trestle_matches_table_2():
    p = part("trestle")
    lo, hi = p.triangles.reshape(-1, 3).min(axis=0), p.triangles.reshape(-1, 3).max(axis=0)
    assert np.allclose(lo, 0) and np.allclose(hi, [20, 20, 35])
    table = {  # name: (axis, Ø, depth)
        "CH1": ((0, 1, 0), 7.2, 1.0), "CH2": ((0, 1, 0), 3.6, 4.0), "CH3": ((0, 1, 0), 7.2, 1.0),
        "CH4": ((0, 1, 0), 3.6, 4.0), "CH5": ((1, 0, 0), 6.0, 13.0), "CH6": ((0, 0, 1), 1.6, 2.11),
    }
    assert [h.name for h in p.holes] == list(table)
    for h in p.holes:
        axis, d, depth = table[h.name]
        assert np.allclose(h.axis, axis) and h.diameter == d and h.depth == pytest.approx(depth, abs=0.005)
    assert np.allclose(np.cross(p.hole("CH1").axis, p.hole("CH2").center - p.hole("CH1").center), 0)  # coaxial


def test_gearbox_matches_table_3():
    p = part("gearbox")
    lo, hi = p.triangles.reshape(-1, 3).min(axis=0), p.triangles.reshape(-1, 3).max(axis=0)
    assert np.allclose(lo, 0) and np.allclose(hi, [31.2, 27.6, 12.53])
    table = {"CH1": ((0, 0, 1), 4.8, 1.8), "CH2": ((0, 0, 1), 3.6, 9.6),
             "CH3": ((0.8223, 0, -0.5691), 3.6, 3.0), "CH4": ((0, 1, 0), 3.6, 9.6)}
    for name, (axis, d, depth) in table.items():
        h = p.hole(name)
        assert np.allclose(h.axis, axis, atol=1e-4) and h.diameter == d and h.depth == pytest.approx(depth)
    bolts = [h for h in p.holes if h.name.startswith("bolt")]
    assert len(bolts) == 4


def _overhang_area(triangles: np.ndarray, u: np.ndarray) -> float:
    """Area of facets facing down more than 45° when building along u, not lying on the bed, mm²."""
    n = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    area = np.linalg.norm(n, axis=1) / 2
    height = triangles @ u
    height -= height.min()
    down = (n @ u < -math.cos(math.radians(45)) * 2 * area) & (height.min(axis=1) > 1e-6)
    return float(area[down].sum())


def _wve(p: P.Part, weights: dict[str, float], u: np.ndarray, d: float = 0.1, sigma1: float = 0.8) -> float:
    """Paper eq. (22) for build direction u (3,)."""
    tri = p.triangles
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = np.linalg.norm(n, axis=1) / 2
    n /= 2 * area[:, None]
    w = np.full(len(tri), 1 - sigma1)
    for name, wi in weights.items():
        w[facets(p.name, name)] = sigma1 * wi
    return float((d * np.abs(n @ u) / 2 * area * w).sum())


def test_gearbox_optimum_pair_differs_in_support():
    """As in the paper, the WVE optimum is u = ±Y ((90°, 0°) / (90°, 180°)) and +Y needs clearly
    less support than −Y (the build-time tie-break picks (90°, 0°))."""
    p = part("gearbox")
    weights = {"CH1": 0.0631, "CH2": 0.3123, "CH3": 0.3123, "CH4": 0.3123}
    # coarse sphere of directions (one hemisphere suffices: WVE(u) = WVE(−u))
    t, s = np.meshgrid(np.radians(np.arange(0, 91, 5.0)), np.radians(np.arange(0, 360, 5.0)), indexing="ij")
    dirs = np.stack([np.sin(t) * np.cos(s), np.sin(t) * np.sin(s), np.cos(t)], axis=-1).reshape(-1, 3)
    values = np.array([_wve(p, weights, u) for u in dirs])
    best = dirs[np.argmin(values)]
    assert abs(best[1]) == pytest.approx(1.0, abs=1e-9)
    y = np.array([0.0, 1.0, 0.0])
    assert _overhang_area(p.triangles, y) < 0.5 * _overhang_area(p.triangles, -y)
    z = np.array([0.0, 0.0, 1.0])
    assert _overhang_area(p.triangles, z) < 0.5 * _overhang_area(p.triangles, -z)


def _tfn_grid(text: str):
    data = tomllib.loads(text)
    return data, np.array(data["judgments"]["matrix"], dtype=float)


def test_seed_requirements_carry_the_papers_matrices():
    third, seventh = 1 / 3, 1 / 7
    q1_row1 = [[1, 1, 1], [0.25, third, 0.5], [1, 1, 1], [0.25, third, 0.5], [0.125, seventh, 1 / 6], [1, 1, 1]]
    q1_row5 = [[6, 7, 8], [4, 5, 6], [6, 7, 8], [4, 5, 6], [1, 1, 1], [6, 7, 8]]
    data, q1 = _tfn_grid(P.seed_requirements("trestle"))
    assert data["judgments"]["order"] == ["CH1", "CH2", "CH3", "CH4", "CH5", "CH6"]
    assert q1.shape == (6, 6, 3)
    assert np.allclose(q1[0], q1_row1, atol=1e-4) and np.allclose(q1[4], q1_row5)
    assert np.allclose(q1[1], q1[3]) and np.allclose(q1[0], q1[2]) and np.allclose(q1[0], q1[5])
    data2, q2 = _tfn_grid(P.seed_requirements("gearbox"))
    assert data2["judgments"]["order"] == ["CH1", "CH2", "CH3", "CH4"]
    assert np.allclose(q2[0], [[1, 1, 1]] + [[1 / 6, 0.2, 0.25]] * 3, atol=1e-4)
    assert np.allclose(q2[1:, 0], [4, 5, 6]) and np.allclose(q2[1:, 1:], 1)
    assert set(data2["holes"]) == {"CH1", "CH2", "CH3", "CH4"}  # bolts carry no requirement
    with pytest.raises(KeyError):
        P.seed_requirements("bracket")


@pytest.mark.parametrize("name,text", [
    ("trestle", lambda: P.seed_requirements("trestle")),
    ("gearbox", lambda: P.seed_requirements("gearbox")),
    ("bracket", lambda: (REPO / "examples" / "bracket_requirements.toml").read_text()),
])
def test_requirements_name_points_on_the_axes(name, text):
    data, q = _tfn_grid(text())
    p = part(name)
    n = len(data["judgments"]["order"])
    assert q.shape == (n, n, 3)
    # reciprocal: q_ji = (1/u, 1/m, 1/l) of q_ij
    assert np.allclose(q.transpose(1, 0, 2)[..., ::-1] * q, 1, atol=1e-3)  # 4-decimal rounding
    for key, sel in data["holes"].items():
        h = p.hole(key)
        near = np.array(sel["near"], dtype=float)
        off = near - h.center
        assert np.linalg.norm(off - (off @ h.axis) * h.axis) < 1e-3
        assert abs(off @ h.axis) <= h.depth / 2
        assert sel["diameter"] == pytest.approx(h.diameter)


# ---------------------------------------------------------------------------------------------- files


def test_bundled_bracket_is_current(tmp_path):
    """examples/bracket.stl and its TOML are what make_examples.py writes now: the same bytes with the
    manifold3d version that wrote the bundled file (its header names it), the same part with any other."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_examples", REPO / "examples" / "make_examples.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    stl, toml = module.write_examples(tmp_path)
    bundled = REPO / "examples" / "bracket.stl"
    assert toml.read_text() == (REPO / "examples" / "bracket_requirements.toml").read_text()
    mesh, fresh = load_stl(bundled), load_stl(stl)
    assert mesh.warnings == () and len(mesh.faces) < 20_000
    lo, hi = mesh.bbox
    assert np.allclose(hi - lo, [60, 40, 30])
    if stl.read_bytes()[:80] == bundled.read_bytes()[:80]:
        assert stl.read_bytes() == bundled.read_bytes()
    else:  # another manifold3d: the same solid, perhaps tessellated a little differently
        assert np.allclose(fresh.bbox, mesh.bbox, atol=1e-6)
        assert fresh.volume == pytest.approx(mesh.volume, rel=1e-3)
    pinned = re.search(r"^manifold3d==(\S+)", (REPO / "constraints.txt").read_text(), re.M).group(1)
    assert bundled.read_bytes()[:80].decode().rstrip() == f"stl2gcode example bracket, built with manifold3d {pinned}"


def test_truths_survive_the_float32_stl(tmp_path):
    """After a binary-STL round trip (float32 corners) the truths still select the same facets."""
    for name in ("tilted_hole", "trestle"):
        p = part(name)
        P.save_part(tmp_path / f"{name}.stl", p)
        mesh = load_stl(tmp_path / f"{name}.stl")
        assert mesh.warnings == ()
        for h in p.holes:
            assert np.array_equal(P.truth_facets(mesh.triangles, h), facets(name, h.name))


def test_large_plate_for_the_benchmark():
    p = P.large_plate()
    assert len(p.triangles) >= 200_000
    mesh = mesh_from_triangles(p.triangles)
    assert mesh.warnings == () and (mesh.edge_face_count == 2).all()
    for h in p.holes[:: len(p.holes) // 4]:
        assert len(P.truth_facets(p.triangles, h)) == 2 * 128
