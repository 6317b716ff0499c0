"""Flip improvement labels (prs_jax.fields.improvement): the sign on a crease, the vectorised labels
against the slow reference, an edge subset against the full call."""

import numpy as np
import pytest

from prs_jax.coarse import make_coarse
from prs_jax.fields import surface_improvement, surface_improvement_reference
from prs_jax.shapes import generate_shape


def _ridge_gt():
    v = np.array([[-1, -1, 0], [0, -1, 1], [1, -1, 0], [-1, 1, 0], [0, 1, 1], [1, 1, 0]], float)
    f = np.array([[0, 1, 4], [0, 4, 3], [1, 2, 5], [1, 5, 4]])
    return v, f


def test_surface_improvement_sign_on_a_crease():
    gv, gf = _ridge_gt()
    # coarse quad A=(0,-1,1), B=(0,1,1) on the crease, C=(-1,0,0), D=(1,0,0)
    v = np.array([[0, -1, 1], [0, 1, 1], [-1, 0, 0], [1, 0, 0]], float)
    across = np.array([[2, 3, 1], [3, 2, 0]])          # diagonal C-D crosses the crease
    along = np.array([[0, 3, 1], [0, 1, 2]])           # diagonal A-B lies on the crease
    s_across = surface_improvement(v, across, gv, gf)
    s_along = surface_improvement(v, along, gv, gf)
    i_cd = int(np.nonzero((s_across["edges"] == [2, 3]).all(1))[0][0])
    i_ab = int(np.nonzero((s_along["edges"] == [0, 1]).all(1))[0][0])
    assert s_across["mask"][i_cd] and s_across["improvement"][i_cd] > 0.3
    assert s_along["mask"][i_ab] and s_along["improvement"][i_ab] < -0.3
    # boundary edges are invalid flips with value 0
    assert s_across["mask"].sum() == 1 and np.all(s_across["improvement"][~s_across["mask"]] == 0)


def test_vectorised_improvement_equals_slow_reference():
    shape = generate_shape(3)
    c = make_coarse(shape, seed=3, resolution=40)
    s = surface_improvement(c.verts, c.faces, c.gt_verts, c.gt_faces)
    rng = np.random.default_rng(0)
    order = np.argsort(-s["improvement"])
    picks = np.concatenate([order[:5], rng.choice(len(order), 15, replace=False)])
    checked = 0
    for e in picks:
        ref = surface_improvement_reference(c.verts, c.faces, c.gt_verts, c.gt_faces, int(e))
        if ref is None:
            assert not s["mask"][e]
            continue
        if s["mask"][e]:
            np.testing.assert_allclose(s["improvement"][e], ref, atol=1e-5)
            checked += 1
    assert checked >= 10


def test_improvement_on_an_edge_subset_equals_the_full_call():
    # the data pipeline labels only the edges its patches hold; those labels must be the
    # full call's, and every other edge must come back unlabelled
    c = make_coarse(generate_shape(3), seed=3, resolution=40, collapse_fraction=None)
    full = surface_improvement(c.verts, c.faces, c.gt_verts, c.gt_faces)
    subset = np.random.default_rng(1).random(len(full["edges"])) < 0.25
    part = surface_improvement(c.verts, c.faces, c.gt_verts, c.gt_faces, edge_subset=subset)
    np.testing.assert_array_equal(part["edges"], full["edges"])
    for key in ("improvement", "nc_edge", "nc_flipped"):
        np.testing.assert_array_equal(part[key][subset], full[key][subset])
    np.testing.assert_array_equal(part["mask"], full["mask"] & subset)
    assert full["mask"][subset].sum() > 100 and not part["improvement"][~subset].any()
    with pytest.raises(ValueError, match="edge_subset"):
        surface_improvement(c.verts, c.faces, c.gt_verts, c.gt_faces, edge_subset=subset[:-1])
