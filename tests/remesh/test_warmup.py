"""The background compilation of the edit stages (remesh.warmup) never changes a result."""

import dataclasses

import numpy as np

from prs_jax.coarse import make_coarse
from prs_jax.mesh import allocate
from prs_jax.priors.providers import OracleProvider
from prs_jax.remesh.pipeline import RemeshConfig, remesh
from prs_jax.remesh.warmup import STAGES, StageWarmup, empty_like
from prs_jax.shapes import generate_shape, split_seed

quiet = lambda *a, **k: None  # noqa: E731


def _case():
    seed = split_seed("test", 2)
    c = make_coarse(generate_shape(seed), seed=seed, resolution=40, collapse_fraction=None)
    provider = OracleProvider(c.gt_verts, c.gt_faces, c.gt_feature_edges)
    return c, provider


def test_remesh_gives_the_same_mesh_with_and_without_the_warmup():
    c, provider = _case()
    cfg = RemeshConfig(voxel_size=c.voxel_size)
    with_warmup = remesh(c.mc_verts, c.mc_faces, provider, cfg, log=quiet)
    without = remesh(c.mc_verts, c.mc_faces, provider, dataclasses.replace(cfg, warmup=False), log=quiet)
    assert with_warmup["report"]["snap"]["applied"] > 0
    np.testing.assert_array_equal(with_warmup["verts"], without["verts"])
    np.testing.assert_array_equal(with_warmup["faces"], without["faces"])


def test_empty_like_keeps_the_capacities_and_drops_every_element():
    c, _ = _case()
    mesh = allocate(c.mc_verts, c.mc_faces)
    empty = empty_like(mesh)
    assert (empty.vert_capacity, empty.face_capacity, empty.edge_capacity) == (
        mesh.vert_capacity, mesh.face_capacity, mesh.edge_capacity)
    assert int(empty.n_verts) == 0 and int(empty.n_faces) == 0
    assert not np.asarray(empty.face_mask).any()


def test_a_failed_warmup_releases_every_stage_and_keeps_its_error(monkeypatch):
    import prs_jax.remesh.warmup as warmup

    def broken(*args, **kwargs):
        raise RuntimeError("compilation failed")

    monkeypatch.setattr(warmup, "flip_iterations", broken)
    c, _ = _case()
    warm = StageWarmup(c.mc_verts, c.mc_faces, c.voxel_size, RemeshConfig(flip_threshold=0.0))
    for stage in STAGES:          # none of them may leave its caller waiting
        warm.ready(stage)
    warm.join()
    assert isinstance(warm.error, RuntimeError)


def test_a_disabled_warmup_runs_nothing():
    c, _ = _case()
    warm = StageWarmup(c.mc_verts, c.mc_faces, c.voxel_size, RemeshConfig(), enabled=False)
    for stage in STAGES:
        warm.ready(stage)
    assert warm._thread is None and warm.error is None
