"""Flip scores from the drop in total absolute bending (priors/bending.py)."""

import numpy as np
import pytest

from prs_jax.mesh.host import edge_lookup, unique_edges
from prs_jax.priors.bending import bending_improvement
from prs_jax.priors.providers import OracleProvider


def _roof(n: int = 6, diagonal: str = "across"):
    """An n x n grid folded along the line x = y (z = -|x - y| / 2): a 53° crease. Every cell on
    the crease is split by the diagonal that crosses it ("across") or by the crease itself."""
    ij = np.stack(np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij"), -1).reshape(-1, 2)
    verts = np.c_[ij.astype(np.float64), -0.5 * np.abs(ij[:, 0] - ij[:, 1])]
    idx = lambda i, j: i * (n + 1) + j     # noqa: E731
    faces, crossing = [], []
    for i in range(n):
        for j in range(n):
            a, b, c, d = idx(i, j), idx(i + 1, j), idx(i + 1, j + 1), idx(i, j + 1)
            if i == j and diagonal == "across":       # split by (b, d), which crosses the crease
                faces += [(a, b, d), (b, c, d)]
                crossing.append((min(b, d), max(b, d)))
            else:                                     # split by (a, c): along the crease / planar
                faces += [(a, b, c), (a, c, d)]
    return verts, np.array(faces), crossing


def test_edges_across_a_crease_score_positive_and_others_do_not():
    verts, faces, crossing = _roof()
    edges, score = bending_improvement(verts, faces, 1.0)
    key = {tuple(e): s for e, s in zip(edges.tolist(), score)}
    across = np.array([key[e] for e in crossing])
    # the crossing diagonals of the inner crease cells (the corner cells' quads reach the boundary)
    assert np.all(across[1:-1] > 0.1)
    others = np.array([s for e, s in key.items() if e not in set(crossing) and np.isfinite(s)])
    assert len(others) > 20 and np.all(others <= 1e-9)


def test_a_crease_on_its_edges_gives_no_positive_score():
    verts, faces, _ = _roof(diagonal="along")
    _, score = bending_improvement(verts, faces, 1.0)
    assert np.isfinite(score).sum() > 20 and np.all(score[np.isfinite(score)] <= 1e-9)


def test_scores_scale_with_the_voxel_size_and_invalid_flips_are_minus_inf():
    verts, faces, _ = _roof()
    e1, s1 = bending_improvement(verts, faces, 1.0)
    e2, s2 = bending_improvement(verts * 2.0, faces, 2.0)
    assert np.array_equal(e1, e2)
    fin = np.isfinite(s1)
    assert np.array_equal(fin, np.isfinite(s2)) and np.allclose(s1[fin], s2[fin], atol=1e-9)
    # boundary edges (one face) cannot flip
    edges, _, counts = unique_edges(faces)
    boundary = edge_lookup(e1, edges[counts == 1])
    assert len(boundary) > 0 and np.all(boundary >= 0) and np.all(np.isneginf(s1[boundary]))


def test_scores_from_a_given_topology_or_looked_up_sides_are_the_same():
    """The remeshing loop passes its padded topology (larger capacities than a fresh one);
    quads without the side edges fall back to looking them up: all three give the same bits."""
    from prs_jax.fields.improvement import edge_flip_quads
    from prs_jax.mesh.padded import allocate
    from prs_jax.mesh.topology import compute_topology_jit

    verts, faces, _ = _roof(8)
    verts = verts + np.random.default_rng(0).normal(scale=0.05, size=verts.shape)
    e0, s0 = bending_improvement(verts, faces, 1.0)
    topo = compute_topology_jit(allocate(verts, faces, vert_capacity=128, face_capacity=256,
                                         edge_capacity=512))
    e1, s1 = bending_improvement(verts, faces, 1.0, topology=topo)
    quads = {k: v for k, v in edge_flip_quads(verts, faces).items() if k != "sides"}
    e2, s2 = bending_improvement(verts, faces, 1.0, quads=quads)
    assert np.isfinite(s0).sum() > 50 and (s0 > 0).sum() > 3
    for e, s in ((e1, s1), (e2, s2)):
        assert np.array_equal(e0, e) and np.array_equal(s0, s)


class _BendingOracle(OracleProvider):
    """Exact snap targets (the oracle's) with the bending drop as flip scores."""

    name, flip_threshold = "bending-oracle", 0.0

    def improvement(self, verts, faces, lam):
        return bending_improvement(verts, faces, lam)


def test_bending_flips_after_an_exact_snap_lower_the_normal_error_near_features():
    """On a box at 32 voxels, snapped onto its exact edges: flipping where the bending drops
    lowers the area-weighted normal deviation of the faces near the edges, against no flips, and
    keeps the output valid."""
    from prs_jax.coarse import make_coarse
    from prs_jax.fields import distance_direction_to_feature, face_normal_consistency, feature_segments
    from prs_jax.mesh import allocate, check_invariants
    from prs_jax.mesh.invariants import output_violations
    from prs_jax.remesh.pipeline import RemeshConfig, remesh
    from prs_jax.shapes import box_shape

    c = make_coarse(box_shape((1.0, 0.7, 0.5)), seed=5, resolution=32, collapse_fraction=None)
    lam = c.voxel_size
    segs = feature_segments(c.gt_verts, c.gt_feature_edges)
    outs = {}
    for flip in (False, True):
        config = RemeshConfig(voxel_size=lam, flip=flip, guard=None, collapse=None)
        provider = _BendingOracle(c.gt_verts, c.gt_faces, c.gt_feature_edges)
        out = remesh(c.mc_verts, c.mc_faces, provider, config, log=lambda *a, **k: None)
        v, f = out["verts"], out["faces"]
        summary = check_invariants(allocate(v, f)).summary()
        assert output_violations(summary, check_invariants(allocate(*out["prepared"])).summary()) == []
        nc, area = face_normal_consistency(v, f, c.gt_verts, c.gt_faces)
        d, _, _ = distance_direction_to_feature(v[f].mean(1), segs, lam)
        near = d <= 2.0
        applied = out["report"]["flip"]["applied"] if flip else 0
        outs[flip] = (np.sum(nc[near] * area[near]) / np.sum(area[near]), applied)
    assert outs[True][1] > 20                                  # measured 249 flips
    assert outs[True][0] < 0.8 * outs[False][0], outs          # measured 0.048 -> 0.032


def test_learned_provider_flips_by_bending_without_a_flip_prior():
    from prs_jax.coarse import make_coarse
    from prs_jax.priors.providers import LearnedProvider
    from prs_jax.shapes import box_shape

    c = make_coarse(box_shape((1.0, 0.7, 0.5)), seed=5, resolution=16, collapse_fraction=None)
    edges, score = LearnedProvider([], None).improvement(c.mc_verts, c.mc_faces, c.voxel_size)
    e2, s2 = bending_improvement(c.mc_verts, c.mc_faces, c.voxel_size)
    assert np.array_equal(edges, e2) and np.array_equal(score, s2)
    with pytest.raises(ValueError, match="no flip prior"):
        LearnedProvider([], None, flip_scores="learned").improvement(c.mc_verts, c.mc_faces, c.voxel_size)
    with pytest.raises(ValueError, match="flip_scores must be"):
        LearnedProvider([], None, flip_scores="curvature")
