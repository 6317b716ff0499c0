"""Prior inference (prs_jax.priors.inference): settings from the model cards, outputs independent of the
thread count, the flip prior's planar skip, the card's distance calibration, test-time augmentation,
the network as an exported program."""

import numpy as np
import pytest

from prs_jax.coarse import make_coarse
from prs_jax.shapes import generate_shape, split_seed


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
    from prs_jax.priors.inference import InferenceConfig, dense_patches, run_model
    from prs_jax.runtime import host_threads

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
    assert host_threads() == 3
    monkeypatch.setenv("PRS_INFERENCE_THREADS", "zero")
    with pytest.raises(ValueError, match="PRS_INFERENCE_THREADS"):
        host_threads()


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


def test_the_fields_prior_skips_planar_patches_with_the_same_fields():
    """A planar patch is excluded from the fusion by what the network says there (no feature),
    so predict_fields skips it without changing any fused value: on a rotated flat box at 80
    voxels some patches are skipped and every output equals that of the run without the skip."""
    import dataclasses

    from prs_jax.priors import load_priors_dir
    from prs_jax.priors.inference import InferenceConfig, predict_fields
    from prs_jax.shapes import box_shape

    fields, _ = load_priors_dir("default")
    c = make_coarse(box_shape((1.0, 0.9, 0.2)), seed=3, resolution=80, collapse_fraction=None)
    cfg = InferenceConfig.from_cards(fields)
    skip = predict_fields(fields, c.mc_verts, c.mc_faces, c.voxel_size, cfg)
    full = predict_fields(fields, c.mc_verts, c.mc_faces, c.voxel_size,
                          dataclasses.replace(cfg, fields_skip_flat_deg=None))
    assert skip["skipped"] > 0 and full["skipped"] == 0
    assert (skip["patches"], skip["excluded"]) == (full["patches"], full["excluded"])
    for key in ("distance", "direction", "distance_spread", "direction_spread", "count", "band", "band_spread"):
        np.testing.assert_array_equal(skip[key], full[key], err_msg=key)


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


def test_the_network_runs_as_an_exported_program_named_by_its_whole_config(tmp_path, monkeypatch):
    """The priors' network is an exported program (traced once, across processes), keyed by the
    prior's whole config: another config never reuses it, and a network that its config does
    not build (a model made by hand) runs as a plain jit of itself. Outputs are the plain jit's."""
    import jax

    from prs_jax import runtime
    from prs_jax.nn.registry import build_model
    from prs_jax.patches.inputs import patch_inputs
    from prs_jax.priors import inference, load_priors_dir
    from prs_jax.priors.inference import InferenceConfig, dense_patches, run_model

    monkeypatch.setattr(runtime, "_EXPORT_DIR", tmp_path)
    # the programs this process loaded already (another test in this worker ran the network)
    # would answer from memory and write nothing to tmp_path
    monkeypatch.setattr(inference.prior_apply, "_calls", {})
    (fields,), _ = load_priors_dir("default")
    model, params, config = fields
    c = make_coarse(generate_shape(split_seed("val", 2)), seed=0, resolution=24, collapse_fraction=None)
    cfg = InferenceConfig.from_cards([fields])
    inp = patch_inputs(c.mc_verts, dense_patches(c.mc_verts, c.mc_faces, c.voxel_size, cfg),
                       c.voxel_size, patch_size=cfg.patch_size)
    exported = run_model(fields, inp, 2, threads=1)
    assert [p.name.split("-")[0] for p in tmp_path.rglob("*.jaxexport")] == ["prs_jax.priors.inference.prior_apply"]
    monkeypatch.setattr(runtime, "_EXPORT_DIR", None)            # the plain jit
    plain = run_model(fields, inp, 2, threads=1)
    for k in plain:
        np.testing.assert_array_equal(exported[k], plain[k])
    monkeypatch.setattr(runtime, "_EXPORT_DIR", tmp_path)
    other = config.replace(flip_threshold=config.flip_threshold + 0.5)
    run_model((build_model(other), params, other), inp, 2, threads=1)
    assert len(list(tmp_path.rglob("*.jaxexport"))) == 2         # its own program
    # a model its config does not build: not exported, its own outputs
    wider = build_model(config.replace(model={**config.model, "k": int(config.model.get("k", 16)) + 1}))
    assert wider != model
    calls = []
    monkeypatch.setattr(jax, "jit", lambda fn, **kw: calls.append(fn.__name__) or fn)
    run_model((wider, params, config), inp, 2, threads=1)
    assert calls == ["prior_apply_unexported"]
    assert len(list(tmp_path.rglob("*.jaxexport"))) == 2
