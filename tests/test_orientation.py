"""Tests of holeopt.orientation: rotation convention, WVE (eq. 22), exact search vs GA vs references."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from holeopt.errors import UserError
from holeopt.orientation import (
    FLAT_TOLERANCE_DEG,
    angles_for_direction,
    direction_for_angles,
    facet_coefficients,
    optimize_orientation,
    per_group_ve,
    rotation_for_direction,
    rotation_matrix,
    wve,
)

EZ = np.array([0.0, 0.0, 1.0])
D = 0.1  # layer thickness of the WVE objective, mm


# ---------------------------------------------------------------------------------------------
# Test parts as (normals, areas) — no mesh needed
# ---------------------------------------------------------------------------------------------


def cube(size: float = 1.0):
    """Axis-aligned cube, 2 triangles per face."""
    n = np.repeat(np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float), 2, axis=0)
    return n, np.full(12, size * size / 2)


def ring(axis, segments: int, diameter: float, depth: float, inward: bool = True, phase: float = 0.5):
    """Wall facets of a `segments`-sided cylinder about `axis` (2 triangles per side)."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    helper = np.array([1.0, 0, 0]) if abs(axis[0]) < 0.9 else np.array([0, 1.0, 0])
    e1 = np.cross(axis, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    phi = (np.arange(segments) + phase) * 2 * np.pi / segments
    n = np.outer(np.cos(phi), e1) + np.outer(np.sin(phi), e2)
    if inward:
        n = -n
    side = math.pi * diameter / segments * depth
    return np.repeat(n, 2, axis=0), np.full(2 * segments, side / 2)


def plate_with_vertical_holes(length=60.0, width=40.0, thickness=4.0, holes=4, diameter=6.0, segments=32):
    """A plate lying on XY with `holes` vertical through holes. Returns (normals, areas, hole facet sets)."""
    normals, areas, hole_sets = [], [], []
    count = 0
    top_area = length * width - holes * math.pi * diameter**2 / 4
    for n, a in (([0, 0, 1], top_area), ([0, 0, -1], top_area), ([1, 0, 0], width * thickness),
                 ([-1, 0, 0], width * thickness), ([0, 1, 0], length * thickness), ([0, -1, 0], length * thickness)):
        normals.append(np.repeat([n], 4, axis=0).astype(float))
        areas.append(np.full(4, a / 4))
        count += 4
    for _ in range(holes):
        n, a = ring(EZ, segments, diameter, thickness)
        normals.append(n)
        areas.append(a)
        hole_sets.append(np.arange(count, count + len(n)))
        count += len(n)
    return np.vstack(normals), np.concatenate(areas), hole_sets


def fibonacci_sphere(count: int) -> np.ndarray:
    """(count, 3) nearly uniform unit vectors on the upper half-sphere (WVE(u) = WVE(−u))."""
    i = np.arange(count) + 0.5
    z = 1.0 - i / count
    r = np.sqrt(1.0 - z * z)
    phi = np.pi * (1.0 + 5**0.5) * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def dense_reference(normals, areas, coefficients, objective, count=20000, refine=6):
    """Dense reference search: a Fibonacci half-sphere, then a shrinking pattern search on the sphere
    from the best few points. Returns (best value, its direction, grid spacing in rad)."""
    grid = fibonacci_sphere(count)
    values = wve(normals, areas, coefficients, grid, D, objective)
    spacing = math.sqrt(2 * math.pi / count)
    best_v, best_u = math.inf, None
    floor = 1e-14 * float(values.max())
    for start in np.argsort(values)[:refine]:
        u, v, step = grid[start], values[start], spacing
        for _ in range(2000):
            if step < 1e-10:
                break
            e1 = np.cross(u, [1.0, 0, 0] if abs(u[0]) < 0.9 else [0, 1.0, 0])
            e1 /= np.linalg.norm(e1)
            e2 = np.cross(u, e1)
            angles = np.linspace(0, 2 * np.pi, 16, endpoint=False)
            trial = u + step * (np.outer(np.cos(angles), e1) + np.outer(np.sin(angles), e2))
            trial /= np.linalg.norm(trial, axis=1)[:, None]
            tv = wve(normals, areas, coefficients, trial, D, objective)
            k = int(np.argmin(tv))
            if tv[k] < v - floor:  # a real improvement, not rounding noise
                u, v = trial[k], tv[k]
            else:
                step *= 0.5
        if v < best_v:
            best_v, best_u = v, u
    return best_v, best_u, spacing


def brute_force_minimum(normals, areas, coefficients, objective):
    """Global minimum by evaluating every candidate point of the arrangement (independent of the
    branch-and-bound): great-circle vertices n_i × n_k, and for flat-aware the cap centres ±n_j,
    great∩small and small∩small circle intersections and the stationary point of every small-circle
    arc between breakpoints. Points on a 1° circle are taken 1e-9 rad inside the cap."""
    norm = np.linalg.norm(normals, axis=1)
    n = normals / norm[:, None]
    weights = coefficients * areas * norm
    cands = []
    i, k = np.triu_indices(len(n), 1)
    v = np.cross(n[i], n[k])
    ok = np.linalg.norm(v, axis=1) > 1e-12
    cands.append(v[ok])
    if objective == "flat-aware":
        rho = math.radians(FLAT_TOLERANCE_DEG) - 1e-9
        c0, s0 = math.cos(rho), math.sin(rho)
        centres = np.vstack([n, -n])
        cands.append(n)

        def on_circle(m, a, b, phi):
            return c0 * m + s0 * (np.outer(np.cos(phi), a) + np.outer(np.sin(phi), b))

        for j, m in enumerate(n):
            a = np.cross(m, [1.0, 0, 0] if abs(m[0]) < 0.9 else [0, 1.0, 0])
            a /= np.linalg.norm(a)
            b = np.cross(m, a)
            phis = []
            # with a great circle g: c0 m·g + s0 (cos φ a·g + sin φ b·g) = 0
            for g in n:
                A, B, C = s0 * (a @ g), s0 * (b @ g), c0 * (m @ g)
                R = math.hypot(A, B)
                if R > abs(C) + 1e-15:
                    base, off = math.atan2(B, A), math.acos(-C / R)
                    phis += [base + off, base - off]
            # with another small circle around q: u·q = c0
            for q in centres:
                if abs(q @ m) > 1 - 1e-15:
                    continue
                A, B, C = s0 * (a @ q), s0 * (b @ q), c0 * (m @ q) - c0
                R = math.hypot(A, B)
                if R > abs(C) + 1e-15:
                    base, off = math.atan2(B, A), math.acos(-C / R)
                    phis += [base + off, base - off]
            phis = np.sort(np.mod(phis, 2 * np.pi))
            cands.append(on_circle(m, a, b, phis) if len(phis) else np.zeros((0, 3)))
            mids = 0.5 * (phis + np.append(phis[1:], phis[:1] + 2 * np.pi)) if len(phis) else np.array([0.0])
            for p in on_circle(m, a, b, mids):
                dots = n @ p
                active = np.abs(dots) < math.cos(math.radians(FLAT_TOLERANCE_DEG))
                grad = ((np.sign(dots) * active * weights)[:, None] * n).sum(axis=0)
                tang = grad - (grad @ m) * m
                if np.linalg.norm(tang) > 1e-300:
                    cands.append((c0 * m - s0 * tang / np.linalg.norm(tang))[None, :])
    pts = np.vstack([c for c in cands if len(c)])
    values = wve(normals, areas, coefficients, pts, D, objective)
    k = int(np.argmin(values))
    return float(values[k]), pts[k] / np.linalg.norm(pts[k])


def axis_angle(u, v) -> float:
    """Angle between two axes (up to sign), degrees."""
    c = abs(float(np.dot(u, v)) / (np.linalg.norm(u) * np.linalg.norm(v)))
    return math.degrees(math.acos(min(1.0, c)))


# ---------------------------------------------------------------------------------------------
# Rotation convention
# ---------------------------------------------------------------------------------------------


def test_rotation_convention():
    assert np.allclose(rotation_matrix(0, 0), np.eye(3))
    # eqs. 18–20: Tr = Ry(θy)·Rx(θx)
    tx, ty = math.radians(30), math.radians(50)
    rx = np.array([[1, 0, 0], [0, math.cos(tx), -math.sin(tx)], [0, math.sin(tx), math.cos(tx)]])
    ry = np.array([[math.cos(ty), 0, math.sin(ty)], [0, 1, 0], [-math.sin(ty), 0, math.cos(ty)]])
    assert np.allclose(rotation_matrix(30, 50), ry @ rx)
    rng = np.random.default_rng(0)
    for tx, ty in rng.uniform(0, 180, size=(50, 2)):
        tr = rotation_matrix(tx, ty)
        u = direction_for_angles(tx, ty)
        assert np.allclose(tr.T @ EZ, u)  # u = Trᵀ·e_z
        assert np.allclose(tr @ u, EZ)  # the part turned by Tr builds along u
        assert u[0] <= 1e-15  # [0°, 180°]² reaches the half-sphere u_x ≤ 0
    # the paper's gearbox pair: one axis, two signs
    assert np.allclose(direction_for_angles(90, 0), [0, 1, 0])
    assert np.allclose(direction_for_angles(90, 180), [0, -1, 0])
    assert np.allclose(direction_for_angles(0, 90), [-1, 0, 0])


def test_angles_for_direction_round_trip_and_flag():
    rng = np.random.default_rng(1)
    for u in rng.normal(size=(200, 3)):
        u /= np.linalg.norm(u)
        a = angles_for_direction(u)
        assert 0 <= a.theta_x <= 180 and 0 <= a.theta_y <= 180
        got = direction_for_angles(a.theta_x, a.theta_y)
        assert a.flipped == (u[0] > 0)
        assert np.allclose(got, -u if a.flipped else u, atol=1e-12)
        r = rotation_for_direction(u)
        assert np.allclose(r @ u, EZ, atol=1e-12)  # R·u = e_z for either sign
        assert np.allclose(r @ r.T, np.eye(3)) and np.isclose(np.linalg.det(r), 1.0)
        if a.flipped:  # R = Ry(180°)·Tr(θx, θy)
            assert np.allclose(r, rotation_matrix(a.theta_x, a.theta_y + 180))
        else:
            assert np.allclose(r, rotation_matrix(a.theta_x, a.theta_y))
    # special cases: ±Z, the gimbal lock at ∓X, both signs of an axis in the YZ plane
    assert angles_for_direction([0, 0, 1]) == (0.0, 0.0, False)
    assert angles_for_direction([0, 0, -1]) == (180.0, 0.0, False)
    assert angles_for_direction([-1, 0, 0]) == (0.0, 90.0, False)
    assert angles_for_direction([1, 0, 0]) == (0.0, 90.0, True)
    assert tuple(angles_for_direction([0, 1, 0]))[:2] == pytest.approx((90.0, 0.0))
    assert tuple(angles_for_direction([0, -1, 0]))[:2] == pytest.approx((90.0, 180.0))
    with pytest.raises(ValueError):
        angles_for_direction([0, 0, 0])


# ---------------------------------------------------------------------------------------------
# The objective
# ---------------------------------------------------------------------------------------------


def test_cube_wve_seed_at_axes():
    n, a = cube()
    c = np.ones(len(n))
    # seed: two faces of area 1 with |n·u| = 1 → d·2/2 = d at each axis
    assert np.allclose(wve(n, a, c, np.eye(3), D, "seed"), D)
    # the diagonal: six faces at |n·u| = 1/√3 → d/2·6/√3 = √3·d
    assert np.isclose(wve(n, a, c, [[1, 1, 1]], D, "seed")[0], math.sqrt(3) * D)
    # flat-aware: the faces square to u lie flat, the others are vertical → 0
    assert np.allclose(wve(n, a, c, np.eye(3), D, "flat-aware"), 0.0)
    # a direction 0.5° off an axis keeps the faces flat; 2° off does not
    tilt = lambda deg: [math.sin(math.radians(deg)), 0, math.cos(math.radians(deg))]  # noqa: E731
    assert wve(n, a, c, [tilt(0.5)], D, "flat-aware")[0] == pytest.approx(D / 2 * 2 * math.sin(math.radians(0.5)))
    assert wve(n, a, c, [tilt(2.0)], D, "flat-aware")[0] == pytest.approx(
        D / 2 * 2 * (math.sin(math.radians(2)) + math.cos(math.radians(2))))


def test_wve_matches_eq22_and_is_chunked():
    rng = np.random.default_rng(2)
    n = rng.normal(size=(300, 3))
    n[:10] = 0.0  # degenerate facets contribute nothing
    a = rng.uniform(0, 2, 300)
    c = rng.uniform(0, 1, 300)
    u = rng.normal(size=(20000, 3))  # more directions than one block
    got = wve(n, a, c, u, 0.2, "seed")
    un = u / np.linalg.norm(u, axis=1)[:, None]
    ref = 0.2 / 2 * (np.abs(un @ n.T) * (c * a)).sum(axis=1)
    assert np.allclose(got, ref)
    with pytest.raises(UserError):
        wve(n, a, c, u[:1], 0.0)
    with pytest.raises(UserError):
        wve(n, a, c, u[:1], 0.1, "steps")


def test_facet_coefficients():
    c = facet_coefficients(10, [np.array([0, 1, 2]), np.array([2, 3])], [0.25, 0.75], 0.8)
    assert np.allclose(c[[0, 1]], 0.8 * 0.25)
    assert np.isclose(c[2], 0.8 * 0.75)  # in two holes: the larger
    assert np.isclose(c[3], 0.8 * 0.75)
    assert np.allclose(c[4:], 0.2)  # σ2 = 1 − σ1 on the rest
    assert np.allclose(facet_coefficients(3, [], [], 0.8), 0.2)
    with pytest.raises(UserError):
        facet_coefficients(3, [], [], 1.5)
    with pytest.raises(ValueError):
        facet_coefficients(3, [np.array([5])], [1.0], 0.8)


def test_per_group_ve():
    n, a, holes = plate_with_vertical_holes()
    u = np.array([1.0, 0, 0])
    ve = per_group_ve(n, a, holes, u, D, "seed")
    for g, v in zip(holes, ve):
        assert v == pytest.approx(D / 2 * float((np.abs(n[g] @ u) * a[g]).sum()))
    # vertical hole walls have no staircase when building along Z
    assert per_group_ve(n, a, holes, EZ, D, "flat-aware") == pytest.approx([0.0] * len(holes), abs=1e-12)
    # a facet listed twice counts once
    assert per_group_ve(n, a, [np.array([0, 0])], u, D, "seed") == per_group_ve(n, a, [np.array([0])], u, D, "seed")


# ---------------------------------------------------------------------------------------------
# Optimisation
# ---------------------------------------------------------------------------------------------


def test_cylinder_hole_along_x_builds_along_x():
    walls, wall_areas = ring([1, 0, 0], 64, 8.0, 20.0)
    rng = np.random.default_rng(3)
    rest = rng.normal(size=(40, 3))  # the rest of the part, weightless at σ1 = 1
    n = np.vstack([walls, rest])
    a = np.concatenate([wall_areas, rng.uniform(1, 5, 40)])
    c = facet_coefficients(len(n), [np.arange(len(walls))], [1.0], sigma1=1.0)
    for objective in ("seed", "flat-aware"):
        o = optimize_orientation(n, a, c, objective=objective)
        assert axis_angle(o.build_direction, [1, 0, 0]) < 1e-6
        assert o.wve == pytest.approx(0.0, abs=1e-12)
        assert (o.theta_x, o.theta_y) == (0.0, 90.0)  # u = −X: the gimbal-lock θx is 0
        assert o.certified
    g = optimize_orientation(n, a, c, search="ga", objective="seed")
    assert axis_angle(g.build_direction, [1, 0, 0]) < 2.0
    assert g.wve >= o.wve - 1e-12


def test_orientation_fields_are_consistent():
    n, a, holes = plate_with_vertical_holes()
    c = facet_coefficients(len(n), holes, [0.25] * 4, 0.8)
    o = optimize_orientation(n, a, c, layer_thickness=0.2, objective="seed", sigma1=0.8)
    assert o.search == "exact" and o.objective == "seed" and o.layer_thickness == 0.2 and o.sigma1 == 0.8
    assert np.allclose(o.rotation, rotation_matrix(o.theta_x, o.theta_y))
    assert np.allclose(o.build_direction, o.rotation.T @ EZ)
    assert o.wve == pytest.approx(wve(n, a, c, [o.build_direction], 0.2, "seed")[0], rel=1e-12)
    assert o.wve_original == pytest.approx(wve(n, a, c, [EZ], 0.2, "seed")[0], rel=1e-12)
    assert o.alternatives[0].wve == o.wve and (o.alternatives[0].theta_x, o.alternatives[0].theta_y) == (o.theta_x, o.theta_y)
    assert o.certified and 0.0 <= o.error_bound < 1e-9 * o.wve_original
    fixed = optimize_orientation(n, a, c, objective="seed", fixed=(30.0, 40.0))
    assert fixed.search == "fixed" and (fixed.theta_x, fixed.theta_y) == (30.0, 40.0)
    assert fixed.wve == pytest.approx(wve(n, a, c, [direction_for_angles(30, 40)], D, "seed")[0])
    with pytest.raises(UserError):
        optimize_orientation(n, a, c, search="random")


def test_flat_plate_flat_aware_lies_flat_seed_stands_on_edge():
    """Plate 60 × 40 × 4 mm with four vertical Ø6 holes (32 segments), σ1 = 0.8, ω = 1/4, d = 0.1.

    flat-aware: u = ±Z, WVE 0 (top and bottom flat, sides and hole walls vertical).
    seed: the plate's 2 × 2343 mm² of top and bottom cost σ2·d/2·4687 = 46.9 mm³ at Z, so it stands on
    edge: u = ±X, WVE = σ2·d/2·(2·160 mm² of X sides) + σ1·d/2·Σω·A·|n·X| of the walls ≈ 3.2 + 2.4.
    """
    n, a, holes = plate_with_vertical_holes()
    c = facet_coefficients(len(n), holes, [0.25] * 4, 0.8)
    flat = optimize_orientation(n, a, c, objective="flat-aware")
    assert axis_angle(flat.build_direction, EZ) < 1e-9
    assert flat.wve == pytest.approx(0.0, abs=1e-9)
    assert flat.certified
    seed = optimize_orientation(n, a, c, objective="seed")
    assert abs(seed.build_direction[2]) < 1e-9  # on edge
    assert axis_angle(seed.build_direction, [1, 0, 0]) < 1e-9
    walls = sum(0.8 * 0.25 * D / 2 * float((np.abs(n[h] @ [1, 0, 0]) * a[h]).sum()) for h in holes)
    assert seed.wve == pytest.approx(0.2 * D / 2 * 2 * 160 + walls)
    assert seed.wve_original == pytest.approx(0.2 * D / 2 * 2 * (2400 - 4 * math.pi * 9))
    assert seed.wve < seed.wve_original / 5


def test_symmetric_optima_are_alternatives():
    n, a = cube()
    o = optimize_orientation(n, a, np.ones(12), objective="seed")
    assert len(o.alternatives) == 3  # the three axes, each once (up to sign)
    assert [(x.theta_x, x.theta_y) for x in o.alternatives] == [(0.0, 0.0), (0.0, 90.0), (90.0, 0.0)]
    assert all(x.wve == pytest.approx(D) for x in o.alternatives)
    # +Y and −Y are one axis: (90°, 0°) with the paper's (90°, 180°) as its antipode
    assert o.alternatives[2].antipode_angles == pytest.approx((90.0, 180.0))
    assert o.alternatives[1].antipode_angles is None  # −X only: +X needs θ outside [0°, 180°]
    # two equally weighted holes at ±45° in the XZ plane: build along either
    h1, a1 = ring([1, 0, 1], 48, 5.0, 10.0)
    h2, a2 = ring([-1, 0, 1], 48, 5.0, 10.0)
    n2, a2_ = np.vstack([h1, h2]), np.concatenate([a1, a2])
    c2 = facet_coefficients(len(n2), [np.arange(96), np.arange(96, 192)], [0.5, 0.5], 1.0)
    o2 = optimize_orientation(n2, a2_, c2, objective="seed")
    assert len(o2.alternatives) == 2
    dirs = [x.build_direction for x in o2.alternatives]
    assert sorted(min(axis_angle(d, [1, 0, 1]), axis_angle(d, [-1, 0, 1])) for d in dirs) == pytest.approx([0, 0], abs=1e-6)
    assert axis_angle(dirs[0], dirs[1]) == pytest.approx(90.0)
    assert o2.alternatives[0].wve == pytest.approx(o2.alternatives[1].wve, rel=1e-9)


def test_ga_is_deterministic_and_exact_is_never_worse():
    rng = np.random.default_rng(4)
    n, a, holes = plate_with_vertical_holes()
    cases = [(n, a, facet_coefficients(len(n), holes, [0.25] * 4, 0.8)), (*cube(), np.ones(12))]
    for _ in range(3):
        k = int(rng.integers(4, 30))
        cases.append((rng.normal(size=(k, 3)), rng.uniform(0.1, 2, k), rng.uniform(0, 1, k)))
    for normals, areas, coefficients in cases:
        for objective in ("seed", "flat-aware"):
            exact = optimize_orientation(normals, areas, coefficients, objective=objective)
            ga = optimize_orientation(normals, areas, coefficients, objective=objective, search="ga", seed=7)
            again = optimize_orientation(normals, areas, coefficients, objective=objective, search="ga", seed=7)
            assert (ga.theta_x, ga.theta_y, ga.wve) == (again.theta_x, again.theta_y, again.wve)
            assert ga.search == "ga" and not ga.certified and ga.error_bound == math.inf
            assert exact.certified
            assert exact.wve <= ga.wve + 1e-12 * max(1.0, ga.wve)


def test_rank_deficient_and_weightless_inputs():
    # only ±Z facets: every horizontal direction gives 0 (seed); Z itself gives 0 (flat-aware)
    n = np.array([[0, 0, 1.0], [0, 0, -1.0]])
    a = np.array([3.0, 3.0])
    for objective in ("seed", "flat-aware"):
        o = optimize_orientation(n, a, np.ones(2), objective=objective)
        assert o.wve == pytest.approx(0.0, abs=1e-12) and o.certified
    o = optimize_orientation(n, a, np.zeros(2))
    assert (o.theta_x, o.theta_y, o.wve) == (0.0, 0.0, 0.0) and o.certified


def test_result_does_not_depend_on_facet_order():
    rng = np.random.default_rng(5)
    n, a, holes = plate_with_vertical_holes(holes=3)
    c = facet_coefficients(len(n), holes, [0.5, 0.3, 0.2], 0.8)
    n = n + 1e-7 * rng.normal(size=n.shape)  # like float32 STL normals
    perm = rng.permutation(len(n))
    for objective in ("seed", "flat-aware"):
        o1 = optimize_orientation(n, a, c, objective=objective)
        o2 = optimize_orientation(n[perm], a[perm], c[perm], objective=objective)
        assert (o1.theta_x, o1.theta_y) == (o2.theta_x, o2.theta_y)
        assert o1.wve == pytest.approx(o2.wve, rel=1e-12)


def test_noisy_near_duplicate_normals_are_certified():
    """Many facets of one flat face whose normals differ by float32-like noise: the search must still
    close its bound (the tree over normals opens the tight clusters)."""
    rng = np.random.default_rng(6)
    n, a, holes = plate_with_vertical_holes()
    top = np.repeat([[0, 0, 1.0], [0, 0, -1.0]], 3000, axis=0) + 1e-6 * rng.normal(size=(6000, 3))
    n = np.vstack([n, top])
    a = np.concatenate([a, np.full(6000, 0.4)])
    c = facet_coefficients(len(n), holes, [0.25] * 4, 0.8)
    for objective in ("seed", "flat-aware"):
        o = optimize_orientation(n, a, c, objective=objective)
        assert o.certified and o.error_bound <= 1e-6 * max(o.wve, o.wve_original)
        ref, _, _ = dense_reference(n, a, c, objective, count=4000, refine=3)
        assert o.wve <= ref + 1e-9


# ---------------------------------------------------------------------------------------------
# Exact vs dense reference and brute force (hypothesis)
# ---------------------------------------------------------------------------------------------


@st.composite
def normal_sets(draw):
    """Small random normal sets; half of them clustered (several normals within a few degrees, so
    1° caps and great circles cross near each other)."""
    seed = draw(st.integers(0, 2**32 - 1))
    k = draw(st.integers(2, 9))
    clustered = draw(st.booleans())
    rng = np.random.default_rng(seed)
    n = rng.normal(size=(k, 3))
    if clustered:
        centres = rng.normal(size=(2, 3))
        n = centres[rng.integers(0, 2, k)] / 1.0 + 0.04 * rng.normal(size=(k, 3))
        n /= np.linalg.norm(n, axis=1)[:, None]
    a = rng.uniform(0.1, 2.0, k)
    c = rng.uniform(0.05, 1.0, k)
    return n, a, c


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(normal_sets())
def test_exact_matches_dense_reference_seed(case):
    n, a, c = case
    o = optimize_orientation(n, a, c, objective="seed")
    assert o.certified
    assert o.wve == pytest.approx(wve(n, a, c, [o.build_direction], D, "seed")[0], rel=1e-12)
    ref, _, spacing = dense_reference(n, a, c, "seed")
    lipschitz = D / 2 * float((c * a * np.linalg.norm(n, axis=1)).sum())
    assert o.wve <= ref + 1e-9 * lipschitz  # never worse than the dense search
    assert o.wve >= ref - lipschitz * spacing  # and equal to it within its resolution
    brute, _ = brute_force_minimum(n, a, c, "seed")
    assert o.wve == pytest.approx(brute, rel=1e-9, abs=1e-9 * lipschitz)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(normal_sets())
def test_exact_matches_brute_force_flat_aware(case):
    n, a, c = case
    o = optimize_orientation(n, a, c, objective="flat-aware")
    assert o.certified
    assert o.wve == pytest.approx(wve(n, a, c, [o.build_direction], D, "flat-aware")[0], rel=1e-12)
    total = D / 2 * float((c * a * np.linalg.norm(n, axis=1)).sum())
    brute, _ = brute_force_minimum(n, a, c, "flat-aware")
    assert o.wve == pytest.approx(brute, rel=1e-7, abs=1e-8 * total)
    ref, _, _ = dense_reference(n, a, c, "flat-aware", count=8000, refine=3)
    assert o.wve <= ref + 1e-8 * total


def test_alternatives_within_tolerance():
    n, a = cube()
    a = a.copy()
    a[:4] *= 1.0005  # the ±X faces 0.05 % bigger: X builds 0.05 % worse, within 0.1 %
    o = optimize_orientation(n, a, np.ones(12), objective="seed")
    assert len(o.alternatives) == 3
    assert o.alternatives[-1].wve == pytest.approx(D * 1.0005)
    a[:4] *= 1.01 / 1.0005  # 1 % bigger: no longer an alternative
    o = optimize_orientation(n, a, np.ones(12), objective="seed")
    assert len(o.alternatives) == 2
    assert all(axis_angle(x.build_direction, [1, 0, 0]) > 1 for x in o.alternatives)
    o = optimize_orientation(n, a, np.ones(12), objective="seed", alternatives_tolerance=0.02)
    assert len(o.alternatives) == 3


def test_budget_exhaustion_reports_a_valid_bound(monkeypatch):
    import holeopt.orientation as orientation

    rng = np.random.default_rng(8)
    n = rng.normal(size=(3000, 3))  # a sphere-like cloud: a flat landscape, hard to prune
    a = rng.uniform(0.5, 1.5, 3000)
    c = np.ones(3000)
    full = optimize_orientation(n, a, c, objective="seed")
    assert full.certified
    monkeypatch.setattr(orientation, "_WORK_BUDGET", 3000)
    cut = optimize_orientation(n, a, c, objective="seed")
    assert not cut.certified
    assert math.isfinite(cut.error_bound) and cut.error_bound > 0
    assert cut.wve >= full.wve - 1e-12
    assert cut.wve - cut.error_bound <= full.wve + 1e-12  # the bound really bounds the optimum


def test_tree_evaluation_matches_dense_sum():
    """The normals tree evaluates the objective exactly, also at node centres and on the axes."""
    import holeopt.orientation as orientation

    nu, nv = 48, 24  # a UV sphere: symmetric nodes whose centres sit exactly on the axes
    th = (np.arange(nu) + 0.5) * 2 * np.pi / nu
    ph = (np.arange(nv) + 0.5) * np.pi / nv
    T, P = np.meshgrid(th, ph, indexing="ij")
    n = np.stack([np.sin(P) * np.cos(T), np.sin(P) * np.sin(T), np.cos(P)], -1).reshape(-1, 3)
    rng = np.random.default_rng(9)
    n = np.vstack([n, rng.normal(size=(3000, 3))])
    w = rng.uniform(0.1, 1.0, len(n))
    unit = n / np.linalg.norm(n, axis=1)[:, None]
    dirs, merged, _, _ = orientation._merge(unit, w, 1e-9)
    u = rng.normal(size=(60, 3))
    u = np.vstack([np.eye(3), u / np.linalg.norm(u, axis=1)[:, None], unit[:20]])
    for flat in (False, True):
        prob = orientation._Problem(dirs, merged, flat, 1e-9)
        tree = prob.values(u)
        tree = prob.values(u)  # again, with the nodes built by the first call
        dense = orientation._objective(dirs, merged, u, flat)
        assert np.allclose(tree, dense, rtol=1e-12, atol=1e-12 * merged.sum())


# ---------------------------------------------------------------------------------------------
# Tiny cells crossed by many great circles: the tangent-plane walk (_planar_leaf)
# ---------------------------------------------------------------------------------------------


def _cell_vertex_minimum(orientation, nd, wt, g, face, s0, t0, h):
    """min over a cell of g·u + Σ w|n·u| by enumerating every vertex of its circles and edges."""
    circles = np.vstack([nd, orientation._edge_normals(face, s0, t0, h)])
    i, k = np.triu_indices(len(circles), 1)
    v = np.cross(circles[i], circles[k])
    norm = np.linalg.norm(v, axis=1)
    v = v[norm > 0] / norm[norm > 0, None]
    v *= np.sign(v[:, orientation._FACES[face][0]])[:, None]
    v = v[orientation._inside_cell(v, face, s0, t0, h, tol=1e-15)]
    return float((v @ g + np.abs(v @ nd.T) @ wt).min())


def test_planar_leaf_matches_vertex_enumeration():
    """The walk in the tangent plane finds the minimum of the cell's planar model, which on the sphere
    is the cell's minimum up to the cell's curvature, and a valid lower bound (tight on tiny cells),
    for lines through a small disc anywhere in (or beside) the cell, some exactly concurrent."""
    import holeopt.orientation as orientation

    rng = np.random.default_rng(11)
    for trial in range(100):
        face = int(rng.integers(0, 3))
        h = 2.0 ** -int(rng.integers(9, 23))  # r from 1.4e-3 down to 1.7e-7
        s0, t0 = int(rng.integers(-3, 3)) * h, int(rng.integers(-3, 3)) * h
        c, r = orientation._cell_geometry(np.array([face]), np.array([s0]), np.array([t0]), np.array([h]))
        c, r = c[0], float(r[0])
        k = int(rng.integers(100, 300))
        axes = orientation._FACES[face]
        centre = np.zeros(3)
        centre[axes] = [1.0, s0 + rng.uniform(-0.5, 1.5) * h, t0 + rng.uniform(-0.5, 1.5) * h]
        spread = h * 10.0 ** rng.uniform(-4, 0)
        through = centre + spread * rng.normal(size=(k, 3))
        if trial % 3 == 0:
            through[: k // 2] = centre
        nd = np.cross(rng.normal(size=(k, 3)), through)
        nd /= np.linalg.norm(nd, axis=1)[:, None]
        wt = rng.uniform(0.1, 1.0, k)
        far = rng.normal(size=(int(rng.integers(1, 50)), 3))  # terms keeping one sign on the cell
        far = far[np.abs(far @ c) > 2.0 * r * np.linalg.norm(far, axis=1)]
        g = (np.sign(far @ c) * rng.uniform(0.0, 3.0, len(far))) @ far  # so h = Σ w |·| ≥ 0 on the cell
        u, lower, _ = orientation._planar_leaf(nd, wt, g, c, r, face, s0, t0, h)
        exact = _cell_vertex_minimum(orientation, nd, wt, g, face, s0, t0, h)
        scale = float(np.abs(g).sum() + wt.sum())
        assert orientation._inside_cell(u[None], face, s0, t0, h)[0]
        assert u @ g + np.abs(u @ nd.T) @ wt <= exact / math.cos(r) + 1e-14 * scale
        assert lower <= exact + 1e-14 * scale  # a valid bound ...
        if r <= orientation._TINY_RADIUS:
            assert lower >= exact - 1e-12 * scale  # ... tight on tiny cells


@pytest.mark.parametrize("seed", [0, 1])
def test_near_concurrent_great_circles_match_brute_force(seed, monkeypatch):
    """A tall tube on a tilted axis whose wall normals carry float32-like noise: ~300 great circles
    pass within 1e-6 rad of the axis, so the cells there are solved by the tangent-plane walk; the
    result is still the arrangement's exact minimum."""
    import holeopt.orientation as orientation

    solved = []
    walk = orientation._planar_leaf
    monkeypatch.setattr(orientation, "_planar_leaf", lambda *args: solved.append(walk(*args)) or solved[-1])
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    n, a = ring(axis, 150, 10.0, 60.0, phase=rng.uniform())
    n = np.vstack([n + 3e-7 * rng.normal(size=n.shape), rng.normal(size=(6, 3))])
    a = np.concatenate([a, rng.uniform(0.5, 2.0, 6)])
    c = np.ones(len(n))
    brute, _ = brute_force_minimum(n, a, c, "seed")
    for objective in ("seed", "flat-aware"):
        solved.clear()
        o = optimize_orientation(n, a, c, objective=objective)
        assert solved and all(s is not None for s in solved)
        assert o.certified and o.error_bound <= 1e-7 * o.wve
        assert o.wve == pytest.approx(brute, rel=1e-12)  # no facet lies within 1° of horizontal there
        assert axis_angle(o.build_direction, axis) < 1e-5


def test_minimum_at_an_axis_keeps_its_angles():
    """Many vertical walls meet at +Z, a corner of the cells around it, where the tangent-plane walk
    ends: its point must be +Z exactly, whose angles are (0°, 0°), not one 1e-20 off, which
    angles_for_direction turns into −Z as (180°, 0°) (the part upside down)."""
    import holeopt.orientation as orientation

    rng = np.random.default_rng(12)
    phi = rng.uniform(0.0, 2.0 * np.pi, 300)
    walls = np.stack([np.cos(phi), np.sin(phi), np.zeros(300)], axis=1)
    wt = rng.uniform(0.5, 2.0, 300)
    g = np.array([0.0, 0.0, 40.0])  # the tops and bottoms, far from their cells' circles
    for s0, t0, h in ((-2.0**-11, 0.0, 2.0**-11), (0.0, 0.0, 2.0**-11), (-2.0**-12, -2.0**-12, 2.0**-12)):
        c, r = orientation._cell_geometry(np.array([2]), np.array([s0]), np.array([t0]), np.array([h]))
        u, _, _ = orientation._planar_leaf(walls, wt, g, c[0], float(r[0]), 2, s0, t0, h)
        assert u.tolist() == [0.0, 0.0, 1.0]
        a = angles_for_direction(u)
        assert (a.theta_x, a.theta_y, a.flipped) == (0.0, 0.0, False)
