"""Extended marching cubes: the sheet and loop helpers on hand-built triangles, the feature
flip on a quad with a known answer, and on a rotated box a closed, valid mesh that is sharper
than its MC33 input."""

import numpy as np
import pytest

from prs_jax.baselines.emc import _boundary_loop, _feature_point, _flip_feature_edges, _sheets, extended_marching_cubes
from prs_jax.coarse import marching_cubes_33, random_rotation, signed_distance_grid
from prs_jax.mesh import allocate, check_invariants
from prs_jax.metrics import surface_measures
from prs_jax.shapes.procedural import box_shape


def test_sheets_and_loops():
    fan = np.array([[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]])
    other = np.array([[7, 8, 9]])
    parts = _sheets(np.concatenate([fan, other]))
    assert sorted(map(len, parts)) == [1, 4]
    assert _boundary_loop(fan) == [0, 1, 2, 3]
    # a sheet whose boundary is two loops (an annulus) is not fanned
    annulus = np.array([[0, 1, 4], [1, 5, 4], [1, 2, 5], [2, 6, 5], [2, 3, 6], [3, 7, 6],
                        [3, 0, 7], [0, 4, 7]])
    assert _boundary_loop(annulus) is None


def test_feature_point_on_an_edge_and_a_corner():
    # two planes x = 1 and y = 2 meeting along the line (1, 2, z)
    p = np.array([[1.0, 0.3, 0.1], [1.0, 0.8, 0.9], [0.2, 2.0, 0.4], [0.7, 2.0, 0.6]])
    n = np.array([[1.0, 0, 0], [1.0, 0, 0], [0, 1.0, 0], [0, 1.0, 0]])
    x, kind = _feature_point(p, n, np.cos(np.radians(30)), np.cos(np.radians(30)))
    assert kind == 1
    np.testing.assert_allclose(x[:2], [1.0, 2.0], atol=1e-9)
    assert 0.1 <= x[2] <= 0.9  # along the edge: the mass point's z (rank 2)
    p3 = np.vstack([p, [[0.5, 0.5, 3.0]]])
    n3 = np.vstack([n, [[0, 0, 1.0]]])
    x, kind = _feature_point(p3, n3, np.cos(np.radians(30)), np.cos(np.radians(30)))
    assert kind == 2
    np.testing.assert_allclose(x, [1.0, 2.0, 3.0], atol=1e-9)
    flat = np.array([[0, 0, 1.0]] * 3)
    assert _feature_point(p[:3], flat, np.cos(np.radians(30)), 0.5)[1] == 0


def test_feature_flip_known_answer():
    # quad u=0, d=3, v=1, c=2 split along (0, 1); 2 and 3 are feature points
    faces = np.array([[0, 1, 2], [1, 0, 3]])
    is_feature = np.array([False, False, True, True])
    out = _flip_feature_edges(faces, is_feature)
    edges = {tuple(sorted(e)) for t in out for e in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0]))}
    assert (2, 3) in edges and (0, 1) not in edges
    np.testing.assert_array_equal(out, [[0, 3, 2], [1, 2, 3]])
    # no flip when one opposite vertex is not a feature point
    out = _flip_feature_edges(faces, np.array([False, False, True, False]))
    np.testing.assert_array_equal(out, faces)


@pytest.fixture(scope="module")
def rotated_box_case():
    s = box_shape((1.0, 0.8, 0.6))
    v = s.verts @ random_rotation(3).T
    lam = 1 / 24
    grid, origin = signed_distance_grid(v, s.faces, lam, band=3 * lam)
    return s, v, lam, grid, origin, marching_cubes_33(grid, origin, lam)


def test_emc_closed_and_sharper_than_mc33(rotated_box_case):
    s, v0, lam, grid, origin, (mv, mf) = rotated_box_case
    v, f = extended_marching_cubes(grid, origin, lam, mc_verts=mv, mc_faces=mf)
    rep = check_invariants(allocate(v, f)).summary()
    assert rep["valid"] and rep["boundary_edges"] == 0 and rep["euler_characteristic"] == 2
    assert len(v) > len(mv)  # feature points were inserted
    mc = surface_measures(mv, mf, v0, s.faces, s.feature_edges, lam, n_samples=30_000)
    emc = surface_measures(v, f, v0, s.faces, s.feature_edges, lam, n_samples=30_000)
    no_flip = surface_measures(*extended_marching_cubes(grid, origin, lam, flip=False), v0,
                               s.faces, s.feature_edges, lam, n_samples=30_000)
    assert emc["F_2l"] > mc["F_2l"] + 3 and emc["FN_2l"] > mc["FN_2l"] + 5, (emc, mc)
    assert emc["FN_2l"] > no_flip["FN_2l"]  # the flips align the mesh with the features
    # the 8 box corners get closer vertices than MC33's (not exact: the SDF-gradient normals
    # are blurred near a corner, where the medial axis meets the surface)
    corners = np.array([[x, y, z] for x in (-.5, .5) for y in (-.4, .4) for z in (-.3, .3)])
    corners = corners @ random_rotation(3).T

    def corner_error(verts):
        return np.min(np.linalg.norm(verts[None] - corners[:, None], axis=-1), axis=1).max()

    assert corner_error(v) < 0.6 * lam
    assert corner_error(v) < 0.8 * corner_error(mv), (corner_error(v), corner_error(mv))
