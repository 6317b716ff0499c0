"""Feature fields (prs_jax.fields.feature_fields): the distance and direction to the features of a cube
match the analytic ones."""

import numpy as np
import pytest

from prs_jax.coarse import make_coarse
from prs_jax.fields import distance_direction_to_feature, feature_segments
from prs_jax.shapes import box_shape
from tests.support.synthetic import cube_edge_distance


@pytest.mark.parametrize("rotate", [False, True])
def test_distance_field_on_a_cube_matches_the_analytic_distance(rotate):
    box = box_shape((1.0, 1.0, 1.0))
    c = make_coarse(box, seed=5, resolution=24, rotate=rotate, collapse_fraction=None)
    lam = c.voxel_size
    segs = feature_segments(c.gt_verts, c.gt_feature_edges)
    d, r, q = distance_direction_to_feature(c.verts, segs, lam)
    # back to the box frame: gt = (shape - centre) R^T + centre
    centre = 0.5 * (box.verts.min(0) + box.verts.max(0))
    p = (c.verts - centre) @ c.rotation + 0
    h = 0.5 * (box.verts.max(0) - box.verts.min(0))[0]
    ref, ref_q = cube_edge_distance(p, h)
    np.testing.assert_allclose(d, np.minimum(ref / lam, 4.0), atol=1e-4)
    near = ref / lam < 3.9
    assert near.sum() > 50
    # directions point to a nearest edge point (ties between edges allowed): the snap target
    # v + d r lies on the cube's edges
    target_box = p[near] + (d[near] * lam)[:, None] * (r[near] @ c.rotation)
    on_edge, _ = cube_edge_distance(target_box, h)
    assert on_edge.max() < 1e-4 * lam + 1e-9
    assert np.all(r[~near & (d >= 4)] == 0)
    np.testing.assert_allclose(np.linalg.norm(r[d < 4], axis=1), 1.0, atol=1e-5)


def test_ground_truth_snap_puts_band_vertices_on_the_cube_edges():
    """The oracle's snap: the vertices within 2λ of an edge (the snap band) get targets on the
    cube's edges, at the distance the field gives."""
    from prs_jax.fields import ground_truth_snap

    box = box_shape((1.0, 1.0, 1.0))
    c = make_coarse(box, seed=5, resolution=24, collapse_fraction=None)
    lam = c.voxel_size
    d, near, truth, seg = ground_truth_snap(c.mc_verts, c.gt_verts, c.gt_feature_edges, lam)
    assert seg.shape == (len(c.gt_feature_edges), 2, 3)
    np.testing.assert_array_equal(near, d <= 2.0)
    assert 0.1 < near.mean() < 0.9
    centre = 0.5 * (box.verts.min(0) + box.verts.max(0))
    h = 0.5 * (box.verts.max(0) - box.verts.min(0))[0]
    on_edge, _ = cube_edge_distance((truth[near] - centre) @ c.rotation, h)
    assert on_edge.max() < 1e-4 * lam
    np.testing.assert_allclose(np.linalg.norm(truth - c.mc_verts, axis=1)[near] / lam, d[near], atol=1e-4)
