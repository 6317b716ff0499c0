"""Baselines on tiny boxes: closed and outward; DC sharper than MC33; normal filters denoise."""

import numpy as np
import pytest

from prs_jax.baselines import BASELINES, NOT_RUN, dual_contouring
from prs_jax.baselines.dual_contouring import trilinear
from prs_jax.baselines.normal_filtering import bilateral_normal_filter, face_normals_areas, guided_normal_filter
from prs_jax.coarse import marching_cubes_33, random_rotation, signed_distance_grid
from prs_jax.mesh import allocate, check_invariants
from prs_jax.metrics import surface_measures
from prs_jax.shapes.procedural import box_shape

SIZE = (1.0, 0.8, 0.6)


def _box_case(rotate: bool, resolution: int = 24):
    s = box_shape(SIZE)
    rot = random_rotation(3) if rotate else np.eye(3)
    v = s.verts @ rot.T
    lam = 1.0 / resolution
    grid, origin = signed_distance_grid(v, s.faces, lam, band=3 * lam)
    mv, mf = marching_cubes_33(grid, origin, lam)
    return dict(gt=(v, s.faces, s.feature_edges), grid=grid, origin=origin, lam=lam,
                mc=(mv, mf), rot=rot)


@pytest.fixture(scope="module")
def rotated_box():
    return _box_case(True)


@pytest.fixture(scope="module")
def aligned_box():
    return _box_case(False)


def _volume(v, f):
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def test_registry_names():
    for name in ("MC33", "MC33 + collapse", "MC", "DC", "EMC", "BNF", "GNF"):
        assert name in BASELINES
    for name in ("NMC", "GCN-Denoiser"):
        assert name in NOT_RUN and NOT_RUN[name]
    for name in ("NDC", "NDC-mesh"):  # run when its weights are found
        assert (name in BASELINES) != (name in NOT_RUN)
    assert not set(BASELINES) & set(NOT_RUN)


@pytest.mark.parametrize("name", sorted(BASELINES))
def test_baseline_closed_outward_on_box(name, rotated_box):
    c = rotated_box
    v, f = BASELINES[name](c["grid"], c["origin"], c["lam"], mc_verts=c["mc"][0],
                           mc_faces=c["mc"][1])
    assert v.dtype == np.float64 and f.dtype == np.int32 and f.shape[1] == 3
    rep = check_invariants(allocate(v, f)).summary()
    assert rep["boundary_edges"] == 0, rep
    if name not in ("DC", "NDC", "NDC-mesh"):  # dual methods may be non-manifold (the benchmark reports it)
        assert rep["valid"], rep
    true_volume = float(np.prod(SIZE))
    assert _volume(v, f) == pytest.approx(true_volume, rel=0.08)  # positive: outward


def _distance_to_box_edges(v, half):
    """Distance from points to the 12 edges of the axis-aligned box [-half, half]."""
    best = np.full(len(v), np.inf)
    for axis in range(3):
        o = [a for a in range(3) if a != axis]
        for s1 in (-1, 1):
            for s2 in (-1, 1):
                q = np.empty_like(v)
                q[:, axis] = np.clip(v[:, axis], -half[axis], half[axis])
                q[:, o[0]], q[:, o[1]] = s1 * half[o[0]], s2 * half[o[1]]
                best = np.minimum(best, np.linalg.norm(v - q, axis=1))
    return best


def test_baselines_extract_mc33_themselves(aligned_box):
    """Exact answers on an axis-aligned box: the SDF is linear across every face, so MC33
    vertices away from the edges lie exactly on the face planes and the bounding box is exact."""
    c = aligned_box
    half = 0.5 * np.asarray(SIZE)
    for name in ("MC33", "BNF"):
        v, f = BASELINES[name](c["grid"], c["origin"], c["lam"])
        if name == "MC33":   # extracting itself gives exactly the shared MC33 extraction
            np.testing.assert_array_equal(v, c["mc"][0])
            np.testing.assert_array_equal(f, c["mc"][1])
        far = _distance_to_box_edges(v, half) > 2 * c["lam"]
        assert far.sum() > len(v) // 2
        on_plane = np.min(np.abs(np.abs(v[far]) - half), axis=1)
        # MC33 is exact there; the bilateral filter moves flat-face vertices a little (its
        # vertex update spreads the edge corrections), never by more than a quarter voxel
        tol = 1e-6 if name == "MC33" else 0.25 * c["lam"]
        assert on_plane.max() < tol, (name, on_plane.max())
        np.testing.assert_allclose(np.abs(v).max(0), half, atol=tol)
        assert np.all(np.abs(v) <= half + tol)
        # the chamfered edges cost volume, but at most the edge band: 12 edges x λ² cross-section
        lost = float(np.prod(SIZE)) - _volume(v, f)
        assert 0 < lost < 4 * sum(SIZE) * c["lam"] ** 2, (name, lost)


def test_dc_manifold_on_axis_aligned_box(aligned_box):
    c = aligned_box
    v, f = dual_contouring(c["grid"], c["origin"], c["lam"])
    rep = check_invariants(allocate(v, f)).summary()
    assert rep["valid"] and rep["boundary_edges"] == 0 and rep["euler_characteristic"] == 2
    # the corners of the box get closer vertices than MC33's (which sit on grid edges); not
    # exact: the SDF-gradient normals are blurred near the corner (medial axis inside)
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    corners = corners * 0.5 * np.asarray(SIZE)

    def corner_error(verts):
        return np.min(np.linalg.norm(verts[None] - corners[:, None], axis=-1), axis=1).max()

    assert corner_error(v) < 0.5 * c["lam"]
    assert corner_error(v) < 0.8 * corner_error(c["mc"][0])


def test_dc_sharper_than_mc33(rotated_box):
    c = rotated_box
    gv, gf, fe = c["gt"]
    mc = surface_measures(*c["mc"], gv, gf, fe, c["lam"], n_samples=30_000)
    dc = surface_measures(*dual_contouring(c["grid"], c["origin"], c["lam"]), gv, gf, fe,
                          c["lam"], n_samples=30_000)
    assert dc["FN_2l"] > mc["FN_2l"] + 3.0
    assert dc["F_2l"] > mc["F_2l"]


def test_trilinear_reproduces_linear_functions(rng):
    idx = np.stack(np.meshgrid(*[np.arange(5)] * 3, indexing="ij"), -1).astype(float)
    values = idx @ np.array([1.0, -2.0, 0.5]) + 3.0
    pts = rng.uniform(0, 4, size=(50, 3))
    np.testing.assert_allclose(trilinear(values, pts), pts @ np.array([1.0, -2.0, 0.5]) + 3.0)


def _axis_normal_error(v, f):
    """Mean angle (deg) between face normals and the nearest box axis (GT of an aligned box)."""
    n, _ = face_normals_areas(v, f)
    ideal = np.zeros_like(n)
    k = np.argmax(np.abs(n), axis=1)
    ideal[np.arange(len(n)), k] = np.sign(n[np.arange(len(n)), k])
    return float(np.degrees(np.arccos(np.clip(np.sum(n * ideal, 1), -1, 1))).mean())


@pytest.mark.parametrize("fn", [bilateral_normal_filter, guided_normal_filter])
def test_normal_filters_reduce_noise(fn, aligned_box, rng):
    c = aligned_box
    mv, mf = c["mc"]
    noisy = mv + rng.normal(scale=0.15 * c["lam"], size=mv.shape)
    before = _axis_normal_error(noisy, mf)
    v, f = fn(mc_verts=noisy, mc_faces=mf)
    np.testing.assert_array_equal(f, mf)  # connectivity unchanged
    after = _axis_normal_error(v, f)
    assert after < 0.6 * before, (before, after)
    assert _volume(v, f) == pytest.approx(float(np.prod(SIZE)), rel=0.08)
