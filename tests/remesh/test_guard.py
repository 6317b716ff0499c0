"""The do-no-harm guard: harm is measured from the input alone, and harmed regions are left as
they were; the bounded collapse is skipped where it would leave the input."""

import jax
import numpy as np

from prs_jax.coarse import make_coarse
from prs_jax.mesh import allocate, compute_topology
from prs_jax.remesh.guard import GuardConfig, frozen_edge_mask, harm_region, measure_harm
from prs_jax.remesh.pipeline import FieldProvider, RemeshConfig, remesh
from prs_jax.shapes import box_shape
from tests.support.remesh_checks import assert_valid_output

quiet = lambda *a, **k: None  # noqa: E731


def _box(res=24):
    return make_coarse(box_shape((1.0, 0.8, 0.6)), seed=4, resolution=res, collapse_fraction=None)


class PushOutProvider(FieldProvider):
    """Harmful fields: every vertex with x above the centre "snaps" 1.5λ along its outward
    normal (off the surface), the rest stay; no flip improves."""

    flip_threshold = 0.0

    def fields(self, verts, faces, lam):
        centre = 0.5 * (verts.min(0) + verts.max(0))
        n = np.zeros_like(verts)
        tri = verts[faces]
        fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        for k in range(3):
            np.add.at(n, faces[:, k], fn)
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        harmful = verts[:, 0] > centre[0]
        d = np.where(harmful, 1.5, 4.0).astype(np.float32)
        return dict(distance=d, direction=n.astype(np.float32))

    def improvement(self, verts, faces, lam):
        from prs_jax.mesh.host import unique_edges

        e = unique_edges(np.asarray(faces))[0]
        return e, np.full(len(e), -np.inf, np.float32)


def test_measure_harm_is_zero_on_the_input_and_finds_a_pushed_vertex():
    c = _box()
    v, f, lam = c.mc_verts, c.mc_faces, c.voxel_size
    none = measure_harm(v, f, v, f, lam)
    assert none.count == 0 and none.sample_deviation.max() < 1e-9
    moved = v.copy()
    i = int(np.argmax(v[:, 0]))
    moved[i] += np.array([2.0 * lam, 0.0, 0.0])
    harm = measure_harm(v, f, moved, f, lam)
    assert harm.bad_vertices[i] and harm.bad_vertices.sum() == 1
    region = harm_region(harm, v, v, moved, lam, GuardConfig(radius=1.5))
    near = np.linalg.norm(v - v[i], axis=1) <= 1.5 * lam
    assert region[i] and region[near].all()
    assert region.sum() < len(v) // 4


def test_frozen_edge_mask_covers_exactly_the_quads_touching_frozen_vertices():
    c = _box(16)
    mesh = allocate(c.mc_verts, c.mc_faces)
    topo = jax.jit(compute_topology)(mesh)
    frozen = np.zeros(mesh.vert_capacity, bool)
    frozen[[0, 5]] = True
    mask = np.asarray(frozen_edge_mask(topo, frozen))
    ne = int(topo.n_edges)
    e = np.asarray(topo.edges[:ne])
    opp = np.asarray(topo.edge_opposite[:ne])
    quad = np.concatenate([e, opp], 1)
    expect = np.isin(quad, [0, 5]).any(1)
    np.testing.assert_array_equal(mask[:ne], expect)
    assert expect.sum() > 0


def _canonical(faces) -> set:
    """Faces as a set of vertex triples rotated to start at their smallest index (same
    orientation, any starting corner)."""
    return {tuple(np.roll(t, -int(np.argmin(t)))) for t in np.asarray(faces)}


def test_guard_leaves_harmed_regions_as_the_input_had_them():
    c = _box()
    v, f, lam = c.mc_verts, c.mc_faces, c.voxel_size
    # the uncollapsed pipeline: frozen vertices are compared with the input's by index
    off = remesh(v, f, PushOutProvider(), RemeshConfig(voxel_size=lam, guard=None, collapse=None), log=quiet)
    harm_off = measure_harm(v, f, off["verts"], off["faces"], lam)
    assert harm_off.count > 50            # the provider really harms
    on = remesh(v, f, PushOutProvider(), RemeshConfig(voxel_size=lam, collapse=None), log=quiet)
    assert_valid_output(on, v, f)
    harm_on = measure_harm(v, f, on["verts"], on["faces"], lam)
    assert harm_on.count == 0
    rep = on["report"]["guard"]
    assert rep["frozen"] > 0 and rep["remaining_bad_samples"] == 0 and rep["rounds"] >= 1
    frozen = on["frozen"]
    np.testing.assert_allclose(on["verts"][frozen], v[frozen], atol=1e-6)
    # every face around a frozen vertex is an input face
    touched = np.isin(on["faces"], np.flatnonzero(frozen)).any(1)
    assert _canonical(on["faces"][touched]) <= _canonical(f)


def test_bounded_collapse_is_skipped_when_it_would_leave_the_input():
    c = _box(20)
    v, f, lam = c.mc_verts, c.mc_faces, c.voxel_size
    cfg = dict(voxel_size=lam, snap=False, flip=False, post=False, guard=None)
    strict = remesh(v, f, PushOutProvider(), RemeshConfig(collapse_fraction=0.33, collapse_max_harm=0.0,
                                                          **cfg), log=quiet)
    assert not strict["report"]["prepare"]["collapsed"]
    assert strict["report"]["prepare"]["collapse_harm"] > 0
    loose = remesh(v, f, PushOutProvider(), RemeshConfig(collapse_fraction=0.33, collapse_max_harm=1.0,
                                                         **cfg), log=quiet)
    assert loose["report"]["prepare"]["collapsed"] and len(loose["faces"]) < 0.5 * len(f)
    default = remesh(v, f, PushOutProvider(), RemeshConfig(**cfg), log=quiet)
    assert not default["report"]["prepare"]["collapsed"] and len(default["faces"]) == len(f)


def test_bad_collapse_fraction_is_refused_in_one_line():
    import pytest

    from prs_jax.mesh import MeshError

    c = _box(12)
    for bad in (-1.0, 0.0, 1.5, float("nan")):
        with pytest.raises(MeshError, match="collapse fraction must be in") as exc:
            remesh(c.mc_verts, c.mc_faces, PushOutProvider(),
                   RemeshConfig(voxel_size=c.voxel_size, collapse_fraction=bad), log=quiet)
        assert "\n" not in str(exc.value)


def test_every_postprocess_call_of_a_rerun_protects_the_quads_of_frozen_vertices(monkeypatch):
    """The re-run's postprocess runs twice (after the flips, and after the resnap that follows
    it); each call's protected edges must be the frozen quads of *its* topology, not of the
    topology before the first call's flips."""
    import inspect

    import prs_jax.remesh.pipeline as pipeline

    calls, rounds = [], []
    real_post, real_edit = pipeline.postprocess, pipeline._edit

    def recording(mesh, **kw):
        calls.append((mesh, kw, rounds[-1]))
        return real_post(mesh, **kw)

    def edit(*a, **kw):
        # this round's frozen vertices, by name (not by position)
        rounds.append(inspect.signature(real_edit).bind(*a, **kw).arguments["frozen"])
        return real_edit(*a, **kw)

    monkeypatch.setattr(pipeline, "postprocess", recording)
    monkeypatch.setattr(pipeline, "_edit", edit)
    c = _box()
    v, f, lam = c.mc_verts, c.mc_faces, c.voxel_size
    out = remesh(v, f, PushOutProvider(), RemeshConfig(voxel_size=lam, flip_threshold=-1.0, collapse=None),
                 log=quiet)
    assert out["frozen"] is not None and out["frozen"].any()
    checked = 0
    for mesh, kw, frozen in calls:
        if frozen is None:                       # the first round: nothing frozen
            assert kw["protected_edges"] is None
            continue
        topo = compute_topology(mesh)
        for name in ("edges", "edge_opposite", "n_edges"):   # the topology it was given is the mesh's
            np.testing.assert_array_equal(np.asarray(getattr(kw["topology"], name)), np.asarray(getattr(topo, name)))
        pad = np.zeros(mesh.vert_capacity, bool)
        pad[: len(frozen)] = frozen
        np.testing.assert_array_equal(np.asarray(kw["protected_edges"]), np.asarray(frozen_edge_mask(topo, pad)))
        checked += 1
    assert checked >= 2


def test_harm_meter_queries_moved_points_and_matches_the_full_distances(monkeypatch):
    """Only points whose same-index vertex moved are queried; every deviation equals the full
    AABB query's within guard.STAY λ, and the bad masks are the same."""
    import prs_jax.remesh.guard as guard
    from prs_jax.mesh.host import surface_distance

    c = _box()
    v, f, lam = c.mc_verts, c.mc_faces, c.voxel_size
    out = remesh(v, f, PushOutProvider(), RemeshConfig(voxel_size=lam, guard=None, collapse=None), log=quiet)
    ov, of = out["verts"], out["faces"]
    asked = []
    real = guard.surface_distance_to

    def counting(verts, faces, **kw):
        query = real(verts, faces, **kw)
        return lambda pts: (asked.append(len(pts)), query(pts))[1]

    monkeypatch.setattr(guard, "surface_distance_to", counting)
    meter = guard.HarmMeter(v, f)
    harm = meter(ov, of, lam)
    moved = np.linalg.norm(ov - v, axis=1) > guard.STAY * lam
    assert 0 < moved.sum() < len(v) and asked == [moved.sum(), moved.sum()]
    ds = surface_distance(v, ov, of) / lam
    dv = surface_distance(ov, v, f) / lam
    np.testing.assert_allclose(harm.sample_deviation, ds, atol=guard.STAY)
    np.testing.assert_allclose(harm.vertex_deviation, dv, atol=guard.STAY)
    np.testing.assert_array_equal(harm.bad_samples, ds > 0.25)
    np.testing.assert_array_equal(harm.bad_vertices, dv > 0.75)
    assert harm.bad_samples.sum() > 0
    # a second output against the same meter builds no new input tree
    meter(v, f, lam)
    assert meter._tree is not None and len(asked) == 2
    # the output's vertices in another order: with source / owner the same points are skipped
    # and the deviations are the same
    perm = np.random.default_rng(0).permutation(len(ov))
    inverse = np.argsort(perm)
    del asked[:]
    shuffled = meter(ov[perm], inverse[of], lam, source=perm, owner=inverse)
    assert asked == [moved.sum(), moved.sum()]
    np.testing.assert_allclose(shuffled.sample_deviation, harm.sample_deviation, atol=1e-12)
    np.testing.assert_allclose(shuffled.vertex_deviation, harm.vertex_deviation[perm], atol=1e-12)
