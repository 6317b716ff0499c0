"""Tests of prs_jax.train: loader, trainer (learning, exact resume, checkpoint errors), evaluation."""
import os

import jax
import numpy as np
import pytest

from experiments.configs import tiny
from prs_jax.train.data import BatchIterator, ShardDataset
from prs_jax.train.evaluate import evaluate, export_weights, load_priors
from prs_jax.train.trainer import CheckpointError, Trainer
from tests.support.synthetic import write_synthetic_shards

QUIET = dict(print_fn=lambda *a, **k: None)


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    d = str(tmp_path_factory.mktemp("shards"))
    write_synthetic_shards(d, n_shards=2, patches_per_shard=16, n_shapes=4, seed=0)
    return d


def _params_equal(a, b):
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    return len(la) == len(lb) and all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb))


def test_loader_split_and_seeded_order(data_dir):
    train = ShardDataset(data_dir, split="train", val_fraction=0.25)
    val = ShardDataset(data_dir, split="val", val_fraction=0.25)
    assert len(train) + len(val) == 32 and len(val) > 0
    assert not set(train.gather(train.items)["shape_id"]) & set(val.gather(val.items)["shape_id"])
    a, b = BatchIterator(train, 4, seed=1, knn_k=6), BatchIterator(train, 4, seed=1, knn_k=6)
    first = [next(a)["shape_id"] for _ in range(3)]
    state = a.state()
    nxt = next(a)
    b.restore(state)
    np.testing.assert_array_equal(next(b)["verts"], nxt["verts"])
    assert [x.tolist() for x in first] != [next(BatchIterator(train, 4, seed=2))["shape_id"].tolist()] * 3
    nb, n = nxt["neighbors"], nxt["n_verts"]
    assert nb.shape == (4, 128, 6) and all((nb[i, : n[i]] < n[i]).all() for i in range(4))


@pytest.mark.parametrize("task", ["joint", "flip"])
def test_tiny_config_learns(task, data_dir, tmp_path):
    cfg = tiny.get_config(task, data_dir).replace(num_steps=36, eval_every=0, checkpoint_every=1000, log_every=4)
    tr = Trainer(cfg, str(tmp_path / task), **QUIET)
    fixed = tr.example_batch()  # the same patches before and after: per-batch losses are noisy
    before = float(tr._loss_fn(tr.state["params"], fixed)["loss"])
    tr.train()
    after = float(tr._loss_fn(tr.state["params"], fixed)["loss"])
    assert after < 0.8 * before, (before, after)
    assert os.path.exists(tmp_path / task / "metrics.csv") and os.path.exists(tmp_path / task / "metrics.json")


def test_exact_resume(data_dir, tmp_path):
    cfg = tiny.get_config("joint", data_dir).replace(num_steps=20, eval_every=5, checkpoint_every=100, log_every=5)
    lines = []
    full = Trainer(cfg, str(tmp_path / "full"), print_fn=lambda s, **k: lines.append(s))
    full.train()
    assert any(line.startswith("step 5/20 loss") and "steps/s ETA" in line for line in lines)
    part = Trainer(cfg, str(tmp_path / "part"), **QUIET)
    part.train(10)  # "interrupted" after 10 steps (checkpoint written at the stop)
    resumed = Trainer(cfg, str(tmp_path / "part"), **QUIET)
    assert resumed.step == 10 and resumed.iterator.state() == part.iterator.state()
    resumed.train()
    assert resumed.step == 20
    assert _params_equal(full.state["params"], resumed.state["params"])
    assert _params_equal(full.state["opt_state"], resumed.state["opt_state"])
    np.testing.assert_array_equal(full.state["rng"], resumed.state["rng"])
    assert [r["step"] for r in full.records] == [r["step"] for r in resumed.records]


def test_checkpoint_errors(data_dir, tmp_path):
    cfg = tiny.get_config("joint", data_dir).replace(num_steps=2, eval_every=0, log_every=1)
    wd = str(tmp_path / "run")
    Trainer(cfg, wd, **QUIET).train()
    # incompatible: another architecture
    other = cfg.replace(model={**cfg.model, "width": 24})
    with pytest.raises(CheckpointError, match="incompatible checkpoint"):
        Trainer(other, wd, **QUIET)
    # corrupt: garble every file of the state item
    for root, _, files in os.walk(os.path.join(wd, "checkpoints", "2", "state")):
        for f in files:
            with open(os.path.join(root, f), "wb") as fh:
                fh.write(b"\x00garbage")
    with pytest.raises(CheckpointError) as err:
        Trainer(cfg, wd, **QUIET)
    assert "\n" not in str(err.value) and "checkpoint" in str(err.value)


def test_evaluate_export_load(data_dir, tmp_path):
    cfg = tiny.get_config("joint", data_dir).replace(num_steps=4, eval_every=4, log_every=2)
    wd = str(tmp_path / "run")
    tr = Trainer(cfg, wd, **QUIET)
    tr.train()
    card = export_weights(wd, str(tmp_path / "joint.msgpack"))
    assert card["task"] == "joint" and card["n_params"] > 0 and os.path.getsize(tmp_path / "joint.msgpack") < 1e6
    model, params, config = load_priors(str(tmp_path / "joint.msgpack"))
    m = evaluate([(model, params, config)], tr.val_set, batch_size=4, max_batches=2)
    for k in ("distance_recall", "distance_fpr", "distance_rmse", "distance_rmse_q95", "direction_recall",
              "direction_fpr", "direction_rmse", "direction_angle_q95", "snap_target_error_median"):
        assert k in m and np.isfinite(m[k]), (k, m)
    assert 0 <= m["distance_recall"] <= 1


def test_band_measures_count_the_near_feature_band():
    from prs_jax.train.evaluate import field_measures

    batch = dict(valid=np.array([True, False]), vertex_mask=np.array([[1, 1, 1, 1, 0]] * 2, bool),
                 distance=np.array([[0.5, 1.5, 3.0, 4.0, 0.1]] * 2, np.float32))
    pred = dict(distance=np.array([[0.5, 2.5, 1.0, 4.0, 3.0]] * 2, np.float32))
    m = field_measures([(batch, pred)])
    # band d <= 2λ: vertices 0, 1 (found: 0); outside: 2, 3 (wrongly in: 2); padding and the
    # invalid second patch do not count
    assert m["band_recall"] == 0.5 and m["band_fpr"] == 0.5
    assert m["distance_recall"] == 1.0 and m["distance_fpr"] == 0.0    # Recall(λ), FPR(λ): d̂ < λ


def test_grad_clip_is_wired_into_the_optimizer():
    """grad_clip=c gives clip-by-global-norm(c) then Adam: the same updates as that chain,
    different from plain Adam once gradients exceed c (Adam alone is scale-invariant per step,
    but its moments mix a huge batch's direction into the following steps)."""
    import jax.numpy as jnp
    import optax

    from prs_jax.nn.config import TrainConfig
    from prs_jax.train.trainer import make_optimizer

    rng = np.random.default_rng(0)
    params = {"w": jnp.zeros(6)}
    grads = [{"w": jnp.asarray(rng.normal(size=6) * scale)} for scale in (1e6, 0.5, 0.5, 0.5)]

    def run(tx):
        state, out = tx.init(params), []
        for g in grads:
            upd, state = tx.update(g, state, params)
            out.append(np.asarray(upd["w"]))
        return np.stack(out)

    cfg = TrainConfig(grad_clip=1.0)
    reference = optax.chain(optax.clip_by_global_norm(1.0),
                            optax.adam(optax.exponential_decay(cfg.learning_rate, cfg.decay_steps,
                                                               cfg.decay_rate)))
    np.testing.assert_allclose(run(make_optimizer(cfg)[0]), run(reference), rtol=1e-6)
    plain = run(make_optimizer(TrainConfig())[0])
    assert not np.allclose(plain[1:], run(reference)[1:], rtol=1e-3)


def test_fine_tune_from_exported_prior_and_several_data_folders(data_dir, tmp_path):
    cfg = tiny.get_config("joint", data_dir).replace(num_steps=4, eval_every=4, log_every=2)
    tr = Trainer(cfg, str(tmp_path / "base"), **QUIET)
    tr.train()
    export_weights(str(tmp_path / "base"), str(tmp_path / "base.msgpack"))
    _, exported, _ = load_priors(str(tmp_path / "base.msgpack"))
    # a second folder of shapes (other ids): both are read, and the split covers both
    more = str(tmp_path / "more")
    write_synthetic_shards(more, n_shards=1, patches_per_shard=8, n_shapes=2, seed=1)
    both = os.pathsep.join([data_dir, more])
    assert len(ShardDataset(both, split="all")) == 32 + 8
    tuned = Trainer(cfg.replace(data_dir=both, init_from=str(tmp_path / "base.msgpack")), str(tmp_path / "tuned"),
                    **QUIET)
    assert tuned.step == 0 and _params_equal(tuned.state["params"], exported)
    fresh = Trainer(cfg, str(tmp_path / "fresh"), **QUIET)
    assert not _params_equal(fresh.state["params"], exported)  # not what a random init gives
    tuned.train()
    assert tuned.step == 4 and not _params_equal(tuned.state["params"], exported)
    with pytest.raises(CheckpointError, match="this run is"):  # another architecture
        Trainer(cfg.replace(model={**cfg.model, "width": 24}, init_from=str(tmp_path / "base.msgpack")),
                str(tmp_path / "other"), **QUIET)
    with pytest.raises(CheckpointError, match="cannot fine-tune"):
        Trainer(cfg.replace(init_from=str(tmp_path / "missing.msgpack")), str(tmp_path / "m"), **QUIET)
    with pytest.raises(FileNotFoundError, match="prs data make"):
        ShardDataset(os.pathsep.join([data_dir, str(tmp_path / "empty")]))


def test_fine_tune_may_add_the_dihedral_inputs_and_starts_from_the_same_outputs(data_dir, tmp_path):
    """A prior without the dihedral statistics fine-tunes into one with them: the new input rows
    start at zero, so before any step the outputs equal the prior's; nothing else may change."""
    from prs_jax.nn.registry import apply_model, device_batch

    cfg = tiny.get_config("joint", data_dir).replace(band_weight=1.0, num_steps=2, eval_every=0)
    cfg = cfg.replace(model={**cfg.model, "use_normals": True})
    Trainer(cfg, str(tmp_path / "base"), **QUIET).train()
    export_weights(str(tmp_path / "base"), str(tmp_path / "base.msgpack"))
    model0, params0, cfg0 = load_priors(str(tmp_path / "base.msgpack"))
    wide = cfg.replace(model={**cfg.model, "dihedral_stats": True}, init_from=str(tmp_path / "base.msgpack"))
    tuned = Trainer(wide, str(tmp_path / "tuned"), **QUIET)
    w = np.asarray(tuned.state["params"]["edge_conv_0"]["weight_self"])
    assert w.shape[0] == 9 and (w[6:] == 0).all()
    np.testing.assert_array_equal(w[:6], params0["edge_conv_0"]["weight_self"])
    batch = tuned.example_batch()
    before = apply_model(model0, params0, cfg0, device_batch(cfg0, batch))
    after = apply_model(tuned.model, tuned.state["params"], wide, device_batch(wide, batch))
    for k in ("distance", "band_logit"):
        np.testing.assert_allclose(np.asarray(after[k]), np.asarray(before[k]), atol=1e-5)
    tuned.train()
    assert np.abs(np.asarray(tuned.state["params"]["edge_conv_0"]["weight_self"])[6:]).max() > 0
    with pytest.raises(CheckpointError, match="this run is"):   # another change besides the inputs
        Trainer(wide.replace(model={**wide.model, "width": 24}), str(tmp_path / "other"), **QUIET)


def _two_step_prior(data_dir, tmp_path):
    """A joint prior trained for two steps, exported and loaded back: ``(trainer, prior)``."""
    cfg = tiny.get_config("joint", data_dir).replace(num_steps=2, eval_every=0, log_every=1)
    tr = Trainer(cfg, str(tmp_path / "run"), **QUIET)
    tr.train()
    export_weights(str(tmp_path / "run"), str(tmp_path / "w.msgpack"))
    return tr, load_priors(str(tmp_path / "w.msgpack"))


def test_measures_per_shape_family(data_dir, tmp_path):
    import json

    from prs_jax.train.evaluate import evaluate_by_family, shape_families

    tr, prior = _two_step_prior(data_dir, tmp_path)
    ds = ShardDataset(data_dir, split="all")
    ids = sorted({int(s) for s in ds.gather(ds.items)["shape_id"]})
    with pytest.raises(FileNotFoundError, match="shapes.jsonl"):
        shape_families(data_dir)
    meta = tmp_path / "meta"
    meta.mkdir()
    (meta / "shapes.jsonl").write_text("".join(
        json.dumps(dict(shape=f"{'gear' if i % 2 else 'plate'}_{i}", seed=i)) + "\n" for i in ids))
    fam = shape_families(str(meta))
    res = evaluate_by_family([prior], ds, fam, batch_size=4)
    assert set(res) == {"all", "gear", "plate"}
    assert res["gear"]["patches"] + res["plate"]["patches"] == len(ds)
    # the whole equals the families' vertex-weighted mix: recall lies between the two families'
    lo, hi = sorted([res["gear"]["band_recall"], res["plate"]["band_recall"]])
    assert lo - 1e-9 <= res["all"]["band_recall"] <= hi + 1e-9


def test_resolution_groups_are_exact_for_fixed_resolutions_and_binned_otherwise(tmp_path):
    import json

    from prs_jax.train.evaluate import shape_resolutions

    def folder(name, resolutions):
        d = tmp_path / name
        d.mkdir()
        (d / "shapes.jsonl").write_text("".join(
            json.dumps(dict(shape=f"plate_{i}", seed=i, resolution=r)) + "\n" for i, r in enumerate(resolutions)))
        return str(d)

    assert shape_resolutions(folder("fixed", [64, 96, 64])) == {0: "R64", 1: "R96", 2: "R64"}
    mixed = shape_resolutions(folder("mixed", [48, 80, 81, 100, 112, 150, 192]))
    assert mixed == {0: "R<=80", 1: "R<=80", 2: "R81-112", 3: "R81-112", 4: "R81-112",
                     5: "R113-160", 6: "R>160"}
    with pytest.raises(FileNotFoundError, match="per-resolution"):
        shape_resolutions(str(tmp_path / "nothing"))
    # the same shapes at another resolution in a second folder cannot be told apart by seed
    with pytest.raises(ValueError, match="two resolutions"):
        shape_resolutions([folder("a", [64, 64]), folder("b", [96, 96])])


def test_band_head_trains_exports_and_is_measured(data_dir, tmp_path):
    """band_weight > 0 adds a band logit to the joint model: its BCE falls in training, the
    exported prior keeps it, and the measures report recall/FPR, AUROC and a reliability table."""
    cfg = tiny.get_config("joint", data_dir).replace(band_weight=1.0, num_steps=36, eval_every=0,
                                                     checkpoint_every=1000, log_every=4)
    tr = Trainer(cfg, str(tmp_path / "band"), **QUIET)
    fixed = tr.example_batch()
    before = tr._loss_fn(tr.state["params"], fixed)
    tr.train()
    after = tr._loss_fn(tr.state["params"], fixed)
    assert float(after["band_loss"]) < 0.8 * float(before["band_loss"]), (before, after)
    export_weights(str(tmp_path / "band"), str(tmp_path / "band.msgpack"))
    prior = load_priors(str(tmp_path / "band.msgpack"))
    assert "band_out" in prior[1] and prior[2].band_weight == 1.0
    m = evaluate([prior], tr.val_set, batch_size=4)
    for k in ("band_head_recall", "band_head_fpr", "band_head_auroc", "band_head_ece",
              "band_head_threshold_at_target", "band_head_fpr_at_target"):
        assert k in m and np.isfinite(m[k]), (k, m)
    assert m["band_head_recall_at_target"] >= 0.95
    assert sum(row[4] for row in m["band_head_reliability"]) > 0
    # a prior without the head has none of these
    plain = Trainer(tiny.get_config("joint", data_dir).replace(num_steps=1, eval_every=0), str(tmp_path / "p"),
                    **QUIET)
    assert "band_out" not in plain.state["params"]


@pytest.mark.parametrize("inputs,width", [(("dihedral_stats",), 9), (("dihedral_stats", "wall_thickness"), 11)])
def test_extra_input_prior_trains_exports_and_runs_in_the_remesh_providers(data_dir, tmp_path, inputs, width):
    """A prior with the dihedral-statistics (and thin-wall) inputs goes the whole way: training,
    export, the abstract init of load_priors, evaluation, and full-mesh inference through the
    provider."""
    from prs_jax.coarse import make_coarse
    from prs_jax.priors.providers import LearnedProvider
    from prs_jax.shapes import generate_shape, split_seed

    cfg = tiny.get_config("joint", data_dir).replace(band_weight=1.0, num_steps=3, eval_every=0)
    cfg = cfg.replace(model={**cfg.model, "use_normals": True, **dict.fromkeys(inputs, True)})
    Trainer(cfg, str(tmp_path / "run"), **QUIET).train()
    export_weights(str(tmp_path / "run"), str(tmp_path / "w.msgpack"))
    prior = load_priors(str(tmp_path / "w.msgpack"))
    assert all(prior[2].model[k] for k in inputs) and prior[1]["edge_conv_0"]["weight_self"].shape[0] == width
    m = evaluate([prior], ShardDataset(data_dir, split="all"), batch_size=4)
    assert np.isfinite(m["band_head_auroc"]) and np.isfinite(m["distance_rmse"])
    c = make_coarse(generate_shape(split_seed("val", 0)), seed=0, resolution=32, collapse_fraction=None)
    fields = LearnedProvider([prior], None).fields(c.mc_verts, c.mc_faces, c.voxel_size)
    assert fields.distance.shape == (len(c.mc_verts),) and np.isfinite(fields.distance).all()


def test_band_measures_of_known_probabilities():
    from prs_jax.train.evaluate import band_measures

    label = np.array([1, 1, 1, 1, 0, 0, 0, 0], bool)
    prob = np.array([0.9, 0.8, 0.7, 0.3, 0.6, 0.2, 0.1, 0.05])
    m = band_measures(prob, label, threshold=0.5, recall_target=0.75)
    assert m["band_head_recall"] == 0.75 and m["band_head_fpr"] == 0.25
    # 15 of 16 (near, far) pairs are ordered right (0.3 < 0.6 is the one wrong)
    assert m["band_head_auroc"] == pytest.approx(15 / 16)
    assert m["band_head_threshold_at_target"] == pytest.approx(0.7) and m["band_head_fpr_at_target"] == 0.0
    # perfectly calibrated bins give ECE 0; this one is off in every bin
    assert 0 < m["band_head_ece"] < 1
    assert band_measures(np.array([0.0, 1.0]), np.array([False, True]))["band_head_ece"] == 0.0


def test_false_positive_shares_split_by_true_distance():
    from prs_jax.train.evaluate import false_positive_shares

    d = np.array([0.5, 2.5, 2.9, 3.5, 4.0, 9.0, 2.2])
    prob = np.array([0.9, 0.8, 0.7, 0.6, 0.9, 0.9, 0.1])   # the last far vertex is not marked
    assert false_positive_shares(prob, d, 0.5) == pytest.approx((2 / 5, 1 / 5, 2 / 5))
    assert false_positive_shares(prob, d, 0.95) == (0.0, 0.0, 0.0)   # no false positive


def test_threshold_at_recall_is_the_largest_that_reaches_it():
    from prs_jax.train.evaluate import threshold_at_recall

    label = np.array([1, 1, 1, 1, 0, 0], bool)
    prob = np.array([0.9, 0.8, 0.7, 0.3, 0.6, 0.2])
    assert threshold_at_recall(prob, label, 0.75) == pytest.approx(0.7)   # 3 of 4 positives
    assert threshold_at_recall(prob, label, 0.76) == pytest.approx(0.3)   # needs the fourth
    assert threshold_at_recall(prob, label, 0.95) == pytest.approx(0.3)
    for target in (0.25, 0.5, 0.75, 1.0):
        t = threshold_at_recall(prob, label, target)
        assert np.mean(prob[label] >= t) >= target
        assert np.mean(prob[label] > t) < target   # any larger threshold misses the target


def test_band_head_gates_the_learned_provider(data_dir, tmp_path):
    """With a band head, the provider calls a vertex near by P >= band_threshold: a threshold
    above 1 leaves no vertex that would snap, 0 makes every vertex near (refinement candidates)."""
    from prs_jax.coarse import make_coarse
    from prs_jax.priors.providers import LearnedProvider
    from prs_jax.shapes import generate_shape, split_seed

    cfg = tiny.get_config("joint", data_dir).replace(band_weight=1.0, num_steps=2, eval_every=0)
    Trainer(cfg, str(tmp_path / "run"), **QUIET).train()
    export_weights(str(tmp_path / "run"), str(tmp_path / "w.msgpack"))
    prior = load_priors(str(tmp_path / "w.msgpack"))
    c = make_coarse(generate_shape(split_seed("val", 0)), seed=0, resolution=32, collapse_fraction=None)
    lam = c.voxel_size
    none = LearnedProvider([prior], None, band_threshold=1.01).fields(c.mc_verts, c.mc_faces, lam)
    assert not (none.distance <= 2.0).any() and not none.refined.any()
    assert none.stats["band_fraction"] == 0.0
    every = LearnedProvider([prior], None, band_threshold=0.0).fields(c.mc_verts, c.mc_faces, lam)
    assert every.stats["band_fraction"] == 1.0
    assert LearnedProvider([prior], None).band_threshold == 0.5     # no card value: 0.5


def test_tta_rotations_and_their_average_undo_the_rotation():
    from prs_jax.train.evaluate import average_rotated, tta_rotations

    rots = tta_rotations(5, seed=3)
    np.testing.assert_array_equal(rots[0], np.eye(3))
    for r in rots:
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) > 0
    np.testing.assert_array_equal(tta_rotations(5, seed=3), rots)        # seeded
    assert not np.allclose(tta_rotations(5, seed=4)[1], rots[1])
    with pytest.raises(ValueError):
        tta_rotations(0)
    # an equivariant model: each rotated pass sees the direction rotated, the same distance;
    # the average must give back the unrotated direction, distance and band
    rng = np.random.default_rng(0)
    d = rng.normal(size=(2, 7, 3))
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    dist = rng.uniform(0, 3, size=(2, 7)).astype(np.float32)
    logit = rng.normal(size=(2, 7)).astype(np.float32)
    passes = [dict(distance=dist, band_logit=logit, direction=(d @ r.T).astype(np.float32)) for r in rots]
    out = average_rotated(passes, rots)
    np.testing.assert_allclose(out["direction"], d, atol=1e-5)
    np.testing.assert_allclose(out["distance"], dist, rtol=1e-6)
    np.testing.assert_allclose(out["band_logit"], logit, atol=1e-4)
    # without rotating back, the directions would not average to the original
    wrong = average_rotated(passes, np.stack([np.eye(3)] * len(rots)))
    assert np.abs(wrong["direction"] - d).max() > 0.1


def test_evaluate_with_tta_runs_every_rotation_and_keeps_the_measures_finite(data_dir, tmp_path):
    tr, prior = _two_step_prior(data_dir, tmp_path)
    plain = evaluate([prior], tr.val_set, batch_size=4, max_batches=2)
    aug = evaluate([prior], tr.val_set, batch_size=4, max_batches=2, tta=3)
    for k in ("distance_recall", "distance_rmse", "direction_recall", "snap_target_error_median"):
        assert np.isfinite(aug[k]), (k, aug)
    # an untrained network is not rotation invariant: the augmented estimate differs
    assert aug["distance_rmse"] != plain["distance_rmse"]
