"""Prior weights and model cards (prs_jax.priors.weights): a corrupt calibration is refused on load, and
the parameter-structure check is cached and still refuses mismatched weights."""

from pathlib import Path

import numpy as np
import pytest


@pytest.mark.parametrize("key", ["band_calibration", "distance_calibration"])
def test_a_corrupt_calibration_in_the_card_is_refused_on_load(tmp_path, key):
    """A model card whose band or distance map is not monotone is a corrupt card: one-line PriorsError."""
    import json
    import shutil

    from prs_jax.priors import PriorsError, load_prior_file

    src = Path(__file__).resolve().parents[2] / "prs_jax" / "weights" / "fields.msgpack"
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
    src = Path(__file__).resolve().parents[2] / "prs_jax" / "weights" / "fields.msgpack"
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
