"""SDF grid, MC33, short-edge collapse and the coarse-mesh pipeline (prs_jax.coarse)."""

import math

import numpy as np
import pytest

from prs_jax.coarse import (
    adaptive_voxel_size,
    characteristic_size,
    collapse_short_edges,
    make_coarse,
    marching_cubes_33,
    random_rotation,
    signed_distance_at,
    signed_distance_grid,
)
from prs_jax.coarse import sdf as sdf_module
from prs_jax.shapes import box_shape, closed_manifold_problems, generate_shape, signed_volume


@pytest.fixture(scope="module")
def flange():
    return generate_shape(3, "flange")


def test_random_rotation_is_a_uniform_rotation():
    r = random_rotation(0)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)
    assert random_rotation(0).tobytes() == r.tobytes()
    assert not np.allclose(random_rotation(1), r)
    # the Haar mean of a rotation matrix is zero; E[R_00^2] = 1/3
    rs = np.stack([random_rotation(s) for s in range(3000)])
    assert np.abs(rs.mean(0)).max() < 0.05
    assert rs[:, 0, 0].var() == pytest.approx(1 / 3, abs=0.03)


def test_characteristic_size_of_a_box():
    b = box_shape((1.0, 0.5, 0.2))
    # 12 straight curves: four each of extent 1, 0.5, 0.2
    expected = np.quantile([1.0] * 4 + [0.5] * 4 + [0.2] * 4, 0.25)
    assert characteristic_size(b, 0.25) == pytest.approx(expected)
    assert adaptive_voxel_size(b, n_samples=80) == pytest.approx(expected / 80)


@pytest.mark.parametrize("dense_below", [8, 40])  # 8 forces two levels of coarse lattices
def test_narrow_band_matches_dense(flange, monkeypatch, dense_below):
    monkeypatch.setattr(sdf_module, "_DENSE_BELOW", dense_below)
    lam = 1.0 / 44
    dense, origin_d = signed_distance_grid(flange.verts, flange.faces, lam, dense=True)
    band = 2.0 * lam
    narrow, origin_n = signed_distance_grid(flange.verts, flange.faces, lam, band=band)
    assert origin_d.tobytes() == origin_n.tobytes() and dense.shape == narrow.shape
    assert max(dense.shape) > dense_below  # the culling path was exercised
    inside = np.abs(dense) < band
    np.testing.assert_array_equal(narrow[inside], dense[inside])
    np.testing.assert_array_equal(np.abs(narrow[~inside]), band)
    np.testing.assert_array_equal(np.sign(narrow), np.sign(dense))
    v_d, f_d = marching_cubes_33(dense, origin_d, lam)
    v_n, f_n = marching_cubes_33(narrow, origin_n, lam)
    np.testing.assert_array_equal(f_d, f_n)
    np.testing.assert_array_equal(v_d, v_n)


def test_band_too_narrow_and_grid_too_large(flange):
    with pytest.raises(ValueError, match="sqrt"):
        signed_distance_grid(flange.verts, flange.faces, 0.05, band=0.05)
    with pytest.raises(ValueError, match="per side"):
        signed_distance_grid(flange.verts, flange.faces, 1e-4)
    with pytest.raises(ValueError, match="per side"):
        make_coarse(flange, seed=0, voxel_size=1e-4)
    with pytest.raises(ValueError, match="per side"):
        make_coarse(flange, seed=0, resolution=5000)
    with pytest.raises(ValueError, match="not both"):
        make_coarse(flange, seed=0, voxel_size=0.1, resolution=10)


def test_marching_cubes_is_outward_and_float64_exact():
    b = box_shape((1.0, 0.7, 0.4))
    rot = random_rotation(3)
    verts = b.verts @ rot.T
    lam = 1.0 / 24
    grid, origin = signed_distance_grid(verts, b.faces, lam)
    v, f = marching_cubes_33(grid, origin, lam)
    assert v.dtype == np.float64 and f.dtype == np.int32
    assert closed_manifold_problems(v, f) == []
    vol = signed_volume(v, f)
    assert vol > 0 and vol == pytest.approx(0.28, rel=0.05)
    # on flat faces the SDF is exactly linear, so MC vertices lie on the GT surface to
    # float64 precision (float32 vertices would be ~1e-7 off)
    err = np.abs(signed_distance_at(v, verts, b.faces))
    assert np.median(err) < 1e-12


def test_marching_cubes_flips_an_inverted_sdf():
    b = box_shape()
    lam = 1.0 / 16
    grid, origin = signed_distance_grid(b.verts, b.faces, lam)
    v, f = marching_cubes_33(grid, origin, lam)
    v_inv, f_inv = marching_cubes_33(-grid, origin, lam)  # positive inside: faces get flipped
    assert signed_volume(v, f) > 0 and signed_volume(v_inv, f_inv) > 0
    assert signed_volume(v_inv, f_inv) == pytest.approx(signed_volume(v, f), rel=1e-3)
    with pytest.raises(ValueError, match="no sign change"):
        marching_cubes_33(np.ones((4, 4, 4)), np.zeros(3), 1.0)


@pytest.mark.parametrize("fraction", [0.33, 0.66])
def test_collapse_reaches_the_face_fraction_and_stays_watertight(flange, fraction):
    grid, origin = signed_distance_grid(flange.verts, flange.faces, 1.0 / 40)
    v, f = marching_cubes_33(grid, origin, 1.0 / 40)
    cv, cf = collapse_short_edges(v, f, fraction)
    assert abs(len(cf) / len(f) - fraction) <= 0.1 * fraction
    assert closed_manifold_problems(cv, cf) == []
    assert signed_volume(cv, cf) == pytest.approx(signed_volume(v, f), rel=0.02)
    with pytest.raises(ValueError):
        collapse_short_edges(v, f, 0.0)


def test_make_coarse_is_deterministic_and_consistent():
    shape = generate_shape(11, "bracket")
    a = make_coarse(shape, seed=4, resolution=40)
    b = make_coarse(shape, seed=4, resolution=40)
    for name in ("verts", "faces", "mc_verts", "mc_faces", "gt_verts", "rotation"):
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name
    assert a.voxel_size == b.voxel_size
    ext = a.gt_verts.max(0) - a.gt_verts.min(0)
    assert a.voxel_size == pytest.approx(ext.max() / 40)
    centre = 0.5 * (shape.verts.min(0) + shape.verts.max(0))
    np.testing.assert_allclose(a.gt_verts, (shape.verts - centre) @ a.rotation.T + centre)
    np.testing.assert_array_equal(a.gt_feature_edges, shape.feature_edges)
    assert a.shape_name == shape.name and a.seed == 4
    for v, f in ((a.verts, a.faces), (a.mc_verts, a.mc_faces)):
        assert closed_manifold_problems(v, f) == []
        assert signed_volume(v, f) > 0
    assert abs(len(a.faces) / len(a.mc_faces) - 0.33) < 0.033
    # MC vertices are within half a voxel diagonal of the GT surface
    d = np.abs(signed_distance_at(a.mc_verts, a.gt_verts, a.gt_faces))
    assert d.max() < 0.5 * math.sqrt(3) * a.voxel_size
    c = make_coarse(shape, seed=5, resolution=40)
    assert not np.allclose(c.rotation, a.rotation)


def test_make_coarse_adaptive_and_unrotated():
    shape = generate_shape(2, "wedge")
    s = make_coarse(shape, seed=0, n_samples=8, rotate=False, collapse_fraction=None)
    assert s.voxel_size == pytest.approx(adaptive_voxel_size(shape, n_samples=8))
    np.testing.assert_array_equal(s.rotation, np.eye(3))
    assert s.verts is s.mc_verts and s.faces is s.mc_faces
    np.testing.assert_array_equal(s.gt_verts, shape.verts)
