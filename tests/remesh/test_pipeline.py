"""The remeshing pipeline: oracle improves the measures; every output keeps the invariants."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from prs_jax.coarse import make_coarse
from prs_jax.mesh import allocate, check_invariants
from prs_jax.metrics import surface_measures
from prs_jax.priors.providers import OracleProvider
from prs_jax.remesh.pipeline import FieldProvider, RemeshConfig, estimate_voxel_size, remesh
from prs_jax.shapes import box_shape, generate_shape, split_seed
from tests.support.remesh_checks import assert_valid_output
from tests.support.shared_data import require_shared_data, shared_mesh_paths

quiet = lambda *a, **k: None  # noqa: E731


class RandomProvider(FieldProvider):
    """Adversarial fields: random distances, directions and flip scores (invariant stress)."""

    flip_threshold = 0.0

    def __init__(self, seed):
        self.rng = np.random.default_rng(seed)

    def fields(self, verts, faces, lam):
        n = len(verts)
        d = self.rng.uniform(0, 3, n).astype(np.float32)
        r = self.rng.normal(size=(n, 3))
        r /= np.linalg.norm(r, axis=1, keepdims=True)
        return dict(distance=d, direction=r.astype(np.float32))

    def improvement(self, verts, faces, lam):
        from prs_jax.shapes.cad_shape import unique_edges

        e = unique_edges(np.asarray(faces))[0]
        return e, self.rng.normal(size=len(e)).astype(np.float32)


def test_voxel_size_estimate_is_close_on_mc_meshes():
    for seed in (1, 2):
        c = make_coarse(generate_shape(seed), seed=seed, resolution=48, collapse_fraction=None)
        est = estimate_voxel_size(c.mc_verts, c.mc_faces)
        assert abs(est / c.voxel_size - 1) < 0.06


def test_oracle_pipeline_restores_sharp_features():
    seed = split_seed("test", 1)
    c = make_coarse(generate_shape(seed), seed=seed, resolution=48, collapse_fraction=None)
    gt = (c.gt_verts, c.gt_faces, c.gt_feature_edges)
    out = remesh(c.mc_verts, c.mc_faces, OracleProvider(*gt), RemeshConfig(voxel_size=c.voxel_size),
                 log=quiet)
    assert_valid_output(out, c.mc_verts, c.mc_faces)
    before = surface_measures(c.mc_verts, c.mc_faces, *gt, c.voxel_size, n_samples=40_000)
    after = surface_measures(out["verts"], out["faces"], *gt, c.voxel_size, n_samples=40_000)
    assert after["FN_2l"] > before["FN_2l"] + 15
    assert after["F_2l"] > before["F_2l"] + 10
    assert after["FN_2l"] > 92 and after["F_2l"] > 92   # R48, no collapse: 94 / 97
    rep = out["report"]
    assert rep["snap"]["applied"] > 0 and rep["flip"]["applied"] > 0
    assert not rep["prepare"]["collapsed"]      # the default: no uniform collapse before the priors
    assert rep["guard"]["frozen_fraction"] < 0.05   # the guard leaves right edits alone


def test_stages_switch_off():
    c = make_coarse(box_shape((1.0, 0.7, 0.5)), seed=2, resolution=24, collapse_fraction=None)
    gt = OracleProvider(c.gt_verts, c.gt_faces, c.gt_feature_edges)
    off = remesh(c.mc_verts, c.mc_faces, gt, RemeshConfig(
        voxel_size=c.voxel_size, collapse_fraction=None, snap=False, flip=False, post=False),
        log=quiet)
    np.testing.assert_array_equal(off["faces"], c.mc_faces)
    np.testing.assert_allclose(off["verts"], c.mc_verts, atol=1e-6)
    snap_only = remesh(c.mc_verts, c.mc_faces, gt, RemeshConfig(
        voxel_size=c.voxel_size, collapse_fraction=None, collapse=None, flip=False, post=False), log=quiet)
    np.testing.assert_array_equal(snap_only["faces"], c.mc_faces)
    assert "flip" not in snap_only["report"] and "post" not in snap_only["report"]
    assert snap_only["report"]["snap"]["applied"] > 0


def test_second_pass_and_corner_snap():
    """passes=2 reruns the stages on pass 1's output (reported as snap2...); snap_corners puts a
    vertex exactly on each corner of a rotated box; a provider without corners is left alone."""
    c = make_coarse(box_shape((1.0, 0.7, 0.5)), seed=4, resolution=32, collapse_fraction=None)
    gt = (c.gt_verts, c.gt_faces, c.gt_feature_edges)
    oracle = OracleProvider(*gt)
    corners = oracle.corners(None, None, None)
    assert len(corners) == 8  # a box: 8 vertices of degree 3 in the feature graph
    base = dict(voxel_size=c.voxel_size, guard=None, collapse=None)   # the input's vertices: corners by index
    one = remesh(c.mc_verts, c.mc_faces, oracle, RemeshConfig(**base), log=quiet)
    two = remesh(c.mc_verts, c.mc_faces, oracle, RemeshConfig(**base, passes=2, snap_corners=True),
                 log=quiet)
    assert_valid_output(two, c.mc_verts, c.mc_faces)
    rep = two["report"]
    assert {"snap2", "flip2", "post2", "corners", "corners2"} <= set(rep)
    assert rep["corners"]["applied"] >= 6   # invariants may refuse a move (here 7 of 8, then 8)

    def corner_gap(out):
        from scipy.spatial import cKDTree
        return cKDTree(out["verts"]).query(corners)[0] / c.voxel_size

    assert np.sum(corner_gap(two) < 1e-4) >= 7 and np.sum(corner_gap(one) < 1e-4) == 0
    m1 = surface_measures(one["verts"], one["faces"], *gt, c.voxel_size, n_samples=40_000)
    m2 = surface_measures(two["verts"], two["faces"], *gt, c.voxel_size, n_samples=40_000)
    assert m2["F_2l"] >= m1["F_2l"] - 0.5
    no_corners = RandomProvider(0)
    out = remesh(c.mc_verts, c.mc_faces, no_corners, RemeshConfig(**base, snap_corners=True), log=quiet)
    assert "corners" not in out["report"]
    with pytest.raises(ValueError, match="passes"):
        remesh(c.mc_verts, c.mc_faces, oracle, RemeshConfig(**base, passes=0), log=quiet)


def test_resnap_moves_refused_vertices_onto_their_targets_after_the_flips():
    """The re-snap (default on) gives the vertices the first snap refused a second try after the
    flips: every vertex it moves ends exactly on its target, no other vertex moves, and the
    output keeps the invariants. Without it the same vertices stay where the snap left them."""
    c = make_coarse(box_shape((1.0, 0.7, 0.5)), seed=0, resolution=32, collapse_fraction=None)
    oracle = OracleProvider(c.gt_verts, c.gt_faces, c.gt_feature_edges)
    base = dict(voxel_size=c.voxel_size, guard=None, collapse=None)   # vertices compared by index
    on = remesh(c.mc_verts, c.mc_faces, oracle, RemeshConfig(**base), log=quiet)
    off = remesh(c.mc_verts, c.mc_faces, oracle, RemeshConfig(**base, resnap=False), log=quiet)
    assert_valid_output(on, c.mc_verts, c.mc_faces)
    assert "resnap" in on["report"] and "resnap" not in off["report"]
    applied = on["report"]["resnap"]["applied"]
    assert applied > 0
    v, lam = on["prepared"][0], c.voxel_size
    f = on["fields"]
    near = f.distance <= 2.0
    target = v + (np.where(near, f.distance, 0.0) * lam)[:, None] * f.direction

    def at_target(out):
        return near & (np.linalg.norm(out["verts"] - target, axis=1) < 1e-4 * lam)

    moved = np.linalg.norm(on["verts"] - off["verts"], axis=1) > 1e-7
    assert moved.sum() == applied                       # only the re-snapped vertices differ
    assert np.all(at_target(on)[moved]) and not np.any(at_target(off)[moved])


def test_a_provider_that_scores_no_edge_flips_nothing():
    from prs_jax.mesh.topology import compute_topology_jit
    from prs_jax.remesh.pipeline import aligned_scores

    c = make_coarse(box_shape((1.0, 0.7, 0.5)), seed=0, resolution=16, collapse_fraction=None)
    topo = compute_topology_jit(allocate(c.mc_verts, c.mc_faces))
    out = aligned_scores(np.zeros((0, 2), np.int64), np.zeros(0, np.float32), topo)
    assert out.shape == (topo.edge_capacity,) and np.all(np.isneginf(out))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_fields_never_break_invariants(seed):
    c = make_coarse(generate_shape(seed), seed=seed, resolution=32, collapse_fraction=None)
    out = remesh(c.mc_verts, c.mc_faces, RandomProvider(seed), RemeshConfig(
        voxel_size=c.voxel_size), log=quiet)
    assert_valid_output(out, c.mc_verts, c.mc_faces)


@pytest.mark.slow   # 125 s: the slow job runs it
@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), noise=st.floats(0.0, 0.4), n_flips=st.integers(0, 200),
       squash=st.booleans())
def test_perturbed_meshes_keep_invariants(seed, noise, n_flips, squash):
    """Hypothesis-generated perturbations: vertex noise, random flips, tiny faces."""
    import jax

    from prs_jax.mesh import compute_topology
    from prs_jax.remesh.flip import flip_edges, flip_validity, independent_edge_set

    c = make_coarse(box_shape((1.0, 0.9, 0.6)), seed=seed, resolution=20, collapse_fraction=None)
    rng = np.random.default_rng(seed)
    v = c.mc_verts + rng.normal(size=c.mc_verts.shape) * noise * c.voxel_size
    if squash:   # tiny faces: pull a few vertices almost onto a neighbour
        f = c.mc_faces
        idx = rng.choice(len(f), 20, replace=False)
        v[f[idx, 0]] = v[f[idx, 1]] + 1e-4 * c.voxel_size
    mesh = allocate(v, c.mc_faces)
    if n_flips:
        topo = jax.jit(compute_topology)(mesh)
        ok, _ = flip_validity(mesh, topo)
        score = jax.numpy.asarray(rng.normal(size=topo.edge_capacity), jax.numpy.float32)
        sel = independent_edge_set(score, ok & (score > 2.0 - n_flips / 100), topo)
        mesh = flip_edges(mesh, topo, sel)
    pv, pf = mesh.to_numpy()
    if not check_invariants(allocate(pv, pf)).summary()["nonmanifold_edges"] == 0:
        return
    provider = RandomProvider(seed) if seed % 2 else OracleProvider(
        c.gt_verts, c.gt_faces, c.gt_feature_edges)
    try:
        out = remesh(pv, pf, provider, RemeshConfig(voxel_size=c.voxel_size, require_mc_like=False),
                     log=quiet)
    except ValueError as exc:  # refused input must say why in one line
        assert "\n" not in str(exc)
        return
    assert_valid_output(out, pv, pf)


@pytest.mark.slow
@pytest.mark.parametrize("path", shared_mesh_paths() or [None],
                         ids=lambda p: p.name if p else "absent")
def test_real_meshes_remesh_with_valid_output(path):
    if path is None:
        require_shared_data()
    from prs_jax.shapes import load_mesh_with_dihedral_features

    shape = load_mesh_with_dihedral_features(path)
    try:
        c = make_coarse(shape, seed=0, resolution=64, collapse_fraction=None)
    except ValueError as exc:
        pytest.skip(f"{path.name}: cannot build a coarse mesh: {exc}")
    out = remesh(c.mc_verts, c.mc_faces, OracleProvider(c.gt_verts, c.gt_faces,
                                                        c.gt_feature_edges),
                 RemeshConfig(voxel_size=c.voxel_size), log=quiet)
    assert_valid_output(out, c.mc_verts, c.mc_faces)


def test_an_inside_out_input_is_reoriented_and_said():
    """A closed input whose faces point inwards is turned the right way out (and logged): the
    output encloses a positive volume and is valid against the reoriented input."""
    c = make_coarse(box_shape((1.0, 0.8, 0.6)), seed=2, resolution=16, collapse_fraction=None)
    f_in = np.asarray(c.mc_faces)[:, ::-1]

    class Nothing(FieldProvider):
        def fields(self, verts, faces, lam):
            return dict(distance=np.full(len(verts), 4.0, np.float32), direction=np.zeros((len(verts), 3), np.float32))

    said = []
    out = remesh(c.mc_verts, f_in, Nothing(), RemeshConfig(voxel_size=c.voxel_size, flip=False), log=said.append)
    assert out["report"]["prepare"]["reoriented"] and any("inside out" in m for m in said)
    t = out["verts"][out["faces"]]
    assert np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() > 0
    ok = remesh(c.mc_verts, c.mc_faces, Nothing(), RemeshConfig(voxel_size=c.voxel_size, flip=False), log=said.append)
    assert not ok["report"]["prepare"]["reoriented"]


def test_a_stage_added_to_the_edit_list_runs_in_order_with_its_report_and_callback(monkeypatch):
    """EDIT_STAGES is the edit: a stage appended to it runs after the others through the one
    wrapper (its report stored and logged, its callback called with the mesh it leaves), and a
    stage whose ``applies`` is False is skipped."""
    import prs_jax.remesh.pipeline as pipeline

    seen, calls = [], []

    def count(state, ctx):
        seen.append(sorted(state.report))          # the reports of the stages before it
        return {"count": {"faces": int(state.mesh.n_faces)}}

    extra = (pipeline.EditStage("count", lambda ctx: True, count, callback="count"),
             pipeline.EditStage("never", lambda ctx: False, lambda state, ctx: {"never": {}}))
    monkeypatch.setattr(pipeline, "EDIT_STAGES", pipeline.EDIT_STAGES + extra)
    c = make_coarse(box_shape((1.0, 0.7, 0.5)), seed=1, resolution=20, collapse_fraction=None)
    out = remesh(c.mc_verts, c.mc_faces, OracleProvider(c.gt_verts, c.gt_faces, c.gt_feature_edges),
                 RemeshConfig(voxel_size=c.voxel_size, guard=None, collapse=None), log=quiet,
                 stage_callback=lambda name, v, f: calls.append((name, len(f))))
    rep = out["report"]
    assert seen and {"snap", "flip", "post"} <= set(seen[0])
    assert rep["count"]["faces"] == len(out["faces"]) and "never" not in rep
    assert [name for name, _ in calls][-1] == "count" and calls[-1][1] == len(out["faces"])
