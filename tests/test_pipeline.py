"""The remeshing pipeline: oracle improves the measures; every output keeps the invariants."""

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from prs_jax.coarse import make_coarse
from prs_jax.mesh import allocate, check_invariants
from prs_jax.mesh.invariants import output_violations
from prs_jax.metrics import surface_measures
from prs_jax.priors.providers import OracleProvider
from prs_jax.remesh.pipeline import FieldProvider, RemeshConfig, estimate_voxel_size, remesh
from prs_jax.shapes import box_shape, generate_shape, split_seed
from tests.shared_data import require_shared_data, shared_mesh_paths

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


def assert_valid_output(out, v_in, f_in):
    s = check_invariants(allocate(out["verts"], out["faces"])).summary()
    s_in = check_invariants(allocate(*out["prepared"])).summary()
    assert output_violations(s, s_in, same_vertices=out.get("collapsed") is None) == []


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
    assert not rep["prepare"]["collapsed"]      # the default: no collapse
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
        voxel_size=c.voxel_size, collapse_fraction=None, flip=False, post=False), log=quiet)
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
    base = dict(voxel_size=c.voxel_size, guard=None)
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
    base = dict(voxel_size=c.voxel_size, guard=None)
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


def test_remesh_seed_reaches_the_learned_patch_covering():
    """`prs remesh --seed` is real: RemeshConfig.seed seeds the learned provider's patch seeds."""
    from prs_jax.patches import poisson_disk_seeds
    from prs_jax.priors.providers import LearnedProvider

    base = LearnedProvider([], None)
    other = base.for_config(RemeshConfig(seed=7, snap_threshold=1.5))
    assert other.inference.seed == 7 and other.snap_band == 1.5 and other is not base
    assert base.inference.seed == 0 and base.snap_band == 2.0
    oracle = OracleProvider(*[np.zeros((3, 3)), np.array([[0, 1, 2]]), np.zeros((0, 2), int)])
    assert oracle.for_config(RemeshConfig(seed=7)) is oracle   # deterministic: unchanged
    pts = np.random.default_rng(0).uniform(size=(400, 3))
    a = poisson_disk_seeds(pts, 0.1, seed=base.inference.seed)
    b = poisson_disk_seeds(pts, 0.1, seed=other.inference.seed)
    assert not np.array_equal(np.sort(a), np.sort(b))


def test_inference_settings_come_from_the_model_cards():
    """Training and inference cannot drift apart: patch size and radius are read from the cards."""
    from prs_jax.priors.inference import InferenceConfig
    from prs_jax.priors.providers import LearnedProvider
    from prs_jax.priors.weights import Prior

    card = {"data": {"settings": {"patch_size": 2000, "patch_radius": 24.0, "epsilon": 4.0}}}
    fields = Prior(None, None, None, card)
    provider = LearnedProvider([fields], None)
    assert provider.inference.patch_size == 2000 and provider.inference.radius == 24.0
    assert InferenceConfig.from_cards([fields], batch_size=2).batch_size == 2
    assert InferenceConfig.from_cards([Prior(None, None, None)]) == InferenceConfig()   # no card
    other = Prior(None, None, None, {"data": {"settings": {"patch_size": 500}}})
    with pytest.raises(ValueError, match="disagree on patch_size"):
        InferenceConfig.from_cards([fields, other])
    model, params, config = fields            # still unpacks as (model, params, config)
    assert model is None and fields.card is card


def test_prior_outputs_do_not_depend_on_the_thread_count(monkeypatch):
    """Batches run concurrently (one thread per core); each patch is computed on its own, so
    1 and 3 threads give the same numbers, bit for bit, with an odd batch count."""
    from prs_jax.patches.inputs import patch_inputs
    from prs_jax.priors import load_priors_dir
    from prs_jax.priors.inference import InferenceConfig, dense_patches, inference_threads, run_model

    fields, flip = load_priors_dir("default")
    c = make_coarse(generate_shape(split_seed("val", 1)), seed=0, resolution=40, collapse_fraction=None)
    cfg = InferenceConfig.from_cards(fields + [flip])
    inp = patch_inputs(c.mc_verts, dense_patches(c.mc_verts, c.mc_faces, c.voxel_size, cfg),
                       c.voxel_size, patch_size=cfg.patch_size)
    assert len(inp["kept"]) > 4
    for prior in (fields[0], flip):
        one = run_model(prior, inp, 2, threads=1)
        three = run_model(prior, inp, 2, threads=3)
        assert one.keys() == three.keys()
        for k in one:
            assert one[k].shape[0] == len(inp["kept"])
            np.testing.assert_array_equal(one[k], three[k])
    monkeypatch.setenv("PRS_INFERENCE_THREADS", "3")
    assert inference_threads() == 3
    monkeypatch.setenv("PRS_INFERENCE_THREADS", "zero")
    with pytest.raises(ValueError, match="PRS_INFERENCE_THREADS"):
        inference_threads()


def test_flip_prior_skips_planar_patches_only():
    """The flip prior does not run on patches with no bend above 1° (no flip can change a normal
    there): on a rotated flat box at 80 voxels some patches are skipped, every edge at a bend keeps
    the coverage it had, and the flip decisions at the bends barely move (the mean over patches
    loses only planar patches' votes)."""
    import dataclasses

    from prs_jax.mesh.host import edge_keys, nonflat_vertices
    from prs_jax.priors import load_priors_dir
    from prs_jax.priors.inference import InferenceConfig, predict_improvement
    from prs_jax.shapes import box_shape

    _, flip = load_priors_dir("default")
    c = make_coarse(box_shape((1.0, 0.9, 0.2)), seed=3, resolution=80, collapse_fraction=None)
    cfg = InferenceConfig.from_cards([flip])
    skip = predict_improvement(flip, c.mc_verts, c.mc_faces, c.voxel_size, cfg)
    full = predict_improvement(flip, c.mc_verts, c.mc_faces, c.voxel_size,
                               dataclasses.replace(cfg, flip_skip_flat_deg=None))
    assert skip["skipped"] > 0 and full["skipped"] == 0
    np.testing.assert_array_equal(edge_keys(skip["edges"]), edge_keys(full["edges"]))
    bent = nonflat_vertices(c.mc_verts, c.mc_faces, 1.0)[skip["edges"]].all(1)
    assert bent.any() and ((skip["count"] > 0) | (full["count"] == 0))[bent].all()
    agree = ((skip["probability"] > 0.5) == (full["probability"] > 0.5))[bent]
    assert agree.mean() > 0.97



def test_the_card_band_calibration_maps_the_probability_and_changes_no_decision():
    """The shipped card's monotone map calibrates FeatureFields.band_probability; the snap fields
    (which threshold the head's own probability) are bit for bit those without the map."""
    import copy

    from prs_jax.priors import load_priors_dir
    from prs_jax.priors.providers import LearnedProvider
    from prs_jax.priors.weights import apply_map, card_map

    fields, flip = load_priors_dir("default")
    cal = card_map(fields, "band_calibration")
    assert cal is not None
    x, y = cal
    assert np.all(np.diff(x) > 0) and np.all(np.diff(y) >= 0) and 0 <= y[0] and y[-1] <= 1
    grid = np.linspace(0, 1, 101)
    assert np.all(np.diff(apply_map(grid, cal)) >= 0)
    np.testing.assert_array_equal(apply_map(grid, None), grid)
    c = make_coarse(generate_shape(split_seed("val", 2)), seed=0, resolution=40, collapse_fraction=None)
    with_map = LearnedProvider(fields, flip)
    without = copy.copy(with_map)
    without.band_calibration = None
    a = with_map.fields(c.mc_verts, c.mc_faces, c.voxel_size)
    b = without.fields(c.mc_verts, c.mc_faces, c.voxel_size)
    np.testing.assert_array_equal(a.distance, b.distance)
    np.testing.assert_array_equal(a.direction, b.direction)
    np.testing.assert_allclose(a.band_probability, np.clip(apply_map(b.band_probability, cal), 0, 1), atol=1e-6)
    assert np.abs(a.band_probability - b.band_probability).max() > 0.05
    # the saved learned distance is the network's fused output, not the band-gated one
    from prs_jax.priors.inference import predict_fields

    raw = predict_fields(fields, c.mc_verts, c.mc_faces, c.voxel_size, with_map.inference)
    np.testing.assert_allclose(a.learned_distance, raw["distance"], atol=1e-6)
    assert a.learned_distance.min() < 2.0       # some vertices are predicted near a feature


def test_the_card_distance_calibration_maps_each_patch_before_fusion():
    """predict_fields applies the card's distance map to every patch's d̂ before fusing (a linear
    map commutes with the weighted fusion, so halving the map halves the fused distances), and a
    card without one gives the head's own."""
    from prs_jax.priors import load_priors_dir
    from prs_jax.priors.inference import InferenceConfig, predict_fields
    from prs_jax.priors.weights import Prior, card_map

    fields, _ = load_priors_dir("default")
    cal = card_map(fields, "distance_calibration")
    assert cal is not None and np.all(np.diff(cal[0]) > 0) and np.all(np.diff(cal[1]) >= 0)
    (model, params, config), card = fields[0], dict(fields[0].card)
    card.pop("distance_calibration")
    raw = [Prior(model, params, config, card)]
    half = [Prior(model, params, config, dict(card, distance_calibration=dict(x=[0.0, 100.0], y=[0.0, 50.0])))]
    c = make_coarse(generate_shape(split_seed("val", 2)), seed=0, resolution=40, collapse_fraction=None)
    cfg = InferenceConfig.from_cards(fields)
    a = predict_fields(raw, c.mc_verts, c.mc_faces, c.voxel_size, cfg)
    b = predict_fields(half, c.mc_verts, c.mc_faces, c.voxel_size, cfg)
    s = predict_fields(fields, c.mc_verts, c.mc_faces, c.voxel_size, cfg)
    hit = a["count"] > 0
    assert hit.mean() > 0.5 and a["excluded"] == b["excluded"]
    np.testing.assert_allclose(b["distance"][hit], 0.5 * a["distance"][hit], rtol=1e-5, atol=1e-6)
    assert np.abs(s["distance"] - a["distance"])[hit].max() > 0.05
    np.testing.assert_array_equal(s["direction"], a["direction"])


def test_fit_distance_map_undoes_a_known_bias():
    """The PAV map of E[d | d̂] recovers d̂ - 0.2 from noisy estimates biased by +0.2λ, and is monotone."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "fit_patch_calibration", Path(__file__).resolve().parents[1] / "experiments" / "fit_patch_calibration.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    rng = np.random.default_rng(0)
    d = rng.uniform(0.0, 4.0, 200_000)
    dhat = d + 0.2 + rng.normal(0, 0.01, d.shape)
    x, y = mod.fit_distance_map(dhat, d)
    assert x[0] == 0 and np.all(np.diff(x) > 0) and np.all(np.diff(y) >= 0) and y.min() >= 0
    grid = np.linspace(0.5, 4.0, 50)
    np.testing.assert_allclose(np.interp(grid, x, y), grid - 0.2, atol=0.03)
    m = mod.distance_measures(np.interp(dhat, x, y), d)
    assert m["recall"] > 0.98 > mod.distance_measures(dhat, d)["recall"]


@pytest.mark.parametrize("key", ["band_calibration", "distance_calibration"])
def test_a_corrupt_calibration_in_the_card_is_refused_on_load(tmp_path, key):
    """A model card whose band or distance map is not monotone is a corrupt card: one-line PriorsError."""
    import json
    import shutil

    from prs_jax.priors import PriorsError, load_prior_file

    src = Path(__file__).resolve().parents[1] / "prs_jax" / "weights" / "fields.msgpack"
    dst = tmp_path / "fields.msgpack"
    shutil.copy(src, dst)
    card = json.loads(Path(str(src) + ".json").read_text())
    card[key]["y"] = card[key]["y"][::-1]
    Path(str(dst) + ".json").write_text(json.dumps(card))
    with pytest.raises(PriorsError, match=f"{key} is not a monotone map") as err:
        load_prior_file(dst)
    assert "\n" not in str(err.value)
    del card[key]
    Path(str(dst) + ".json").write_text(json.dumps(card))
    assert load_prior_file(dst).card.get(key) is None


def test_the_parameter_structure_check_is_cached_and_still_refuses_mismatched_weights(tmp_path, monkeypatch):
    """load_priors traces the model once per cache folder to learn its parameter shapes; a later
    load reads them from the cache (no trace), still refuses weights whose shapes differ, and a
    damaged cache entry never refuses good weights."""
    import json
    import shutil

    from flax import serialization

    from prs_jax.priors import weights

    monkeypatch.setenv("PRS_JAX_CACHE_DIR", str(tmp_path / "cache"))
    src = Path(__file__).resolve().parents[1] / "prs_jax" / "weights" / "fields.msgpack"
    dst = tmp_path / "fields.msgpack"
    shutil.copy(src, dst)
    shutil.copy(str(src) + ".json", str(dst) + ".json")
    weights.load_priors(str(dst))
    assert len(list((tmp_path / "cache" / "prs_param_shapes").glob("*.json"))) == 1

    def no_trace(*a, **k):
        raise AssertionError("traced the model although its shapes are cached")

    traced = weights._abstract_params
    monkeypatch.setattr(weights, "_abstract_params", no_trace)
    prior = weights.load_priors(str(dst))
    monkeypatch.setattr(weights, "_abstract_params", traced)
    entry = next((tmp_path / "cache" / "prs_param_shapes").glob("*.json"))
    good = entry.read_text()
    entry.write_text("{}")                       # valid JSON, wrong structure
    weights.load_priors(str(dst))
    assert entry.read_text() == good             # re-derived and rewritten
    params = serialization.msgpack_restore(dst.read_bytes())
    layer = next(iter(params))
    name = next(iter(params[layer]))
    leaf = params[layer][name]
    if hasattr(leaf, "items"):
        key = next(iter(leaf))
        leaf[key] = np.zeros(np.shape(leaf[key])[:-1] + (np.shape(leaf[key])[-1] + 1,), np.float32)
    else:
        params[layer][name] = np.zeros(np.shape(leaf) + (1,), np.float32)
    dst.write_bytes(serialization.msgpack_serialize(params))
    card = json.loads(Path(str(dst) + ".json").read_text())
    del card["sha256"]                            # the shape check, not the checksum, must refuse them
    Path(str(dst) + ".json").write_text(json.dumps(card))
    with pytest.raises(ValueError, match="do not match the model"):
        weights.load_priors(str(dst))
    assert prior.card["task"] == "joint"


def test_test_time_augmentation_of_the_fields_priors():
    """InferenceConfig.tta runs every patch in more rotations and averages: tta=1 is the plain
    call bit for bit, tta=3 gives unit directions and finite distances that differ from it (the
    network is not exactly rotation invariant), the same for the same seed; tta < 1 is refused."""
    import dataclasses

    from prs_jax.priors import load_priors_dir
    from prs_jax.priors.inference import InferenceConfig, predict_fields
    from prs_jax.priors.providers import LearnedProvider

    fields, flip = load_priors_dir("default")
    c = make_coarse(generate_shape(split_seed("val", 1)), seed=0, resolution=36, collapse_fraction=None)
    cfg = InferenceConfig.from_cards(fields)
    plain = predict_fields(fields, c.mc_verts, c.mc_faces, c.voxel_size, cfg)
    one = predict_fields(fields, c.mc_verts, c.mc_faces, c.voxel_size, dataclasses.replace(cfg, tta=1))
    three = predict_fields(fields, c.mc_verts, c.mc_faces, c.voxel_size, dataclasses.replace(cfg, tta=3))
    again = predict_fields(fields, c.mc_verts, c.mc_faces, c.voxel_size, dataclasses.replace(cfg, tta=3))
    np.testing.assert_array_equal(one["distance"], plain["distance"])
    hit = three["count"] > 0
    assert np.all(np.isfinite(three["distance"]))
    np.testing.assert_allclose(np.linalg.norm(three["direction"][hit], axis=1), 1.0, atol=1e-5)
    assert np.abs(three["distance"] - plain["distance"])[hit].max() > 1e-3
    # averaged directions stay close to the plain ones where the network is sure (near features)
    near = hit & (plain["distance"] < 1.0)
    cos = np.sum(three["direction"][near] * plain["direction"][near], axis=1)
    assert near.sum() > 10 and np.median(cos) > 0.9
    np.testing.assert_array_equal(again["distance"], three["distance"])
    assert LearnedProvider(fields, flip, tta=3).inference.tta == 3
    with pytest.raises(ValueError, match="tta"):
        LearnedProvider(fields, flip, tta=0)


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
