"""Loading exported priors: ``(model, params, config)`` from a ``.msgpack`` and its model card."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import flax
import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization

from prs_jax.mesh.io import atomic_write_bytes
from prs_jax.nn.config import TrainConfig
from prs_jax.nn.registry import build_model
from prs_jax.runtime import compilation_cache_dir


class Prior(tuple):
    """``(model, params, config)`` of one exported prior, with its model card as ``.card``.

    Unpacks as the 3-tuple the inference code uses; ``card`` carries what the weights were
    trained on (``card["data"]["settings"]``: patch size, patch radius, ...), so inference can
    match it (:meth:`prs_jax.priors.inference.InferenceConfig.from_cards`).
    """

    def __new__(cls, model, params, config, card: dict | None = None):
        self = super().__new__(cls, (model, params, config))
        self.card = card or {}
        return self


def load_priors(path: str) -> Prior:
    """:class:`Prior` from ``export_weights`` output (``path`` = the msgpack file)."""
    with open(path + ".json") as f:
        card = json.load(f)
    config = TrainConfig.from_dict(card["config"])
    model = build_model(config)
    with open(path, "rb") as f:
        params = serialization.msgpack_restore(f.read())
    # check the structure against a fresh abstract init (no compute; cached per model, below)
    got = _structure(params, lambda x: [list(np.shape(x)), str(np.asarray(x).dtype)])
    if got != _expected_structure(model, config, card["config"]):
        raise ValueError(f"weights {path} do not match the model in their card ({config.task}, {config.model})")
    if card.get("band_calibration"):
        _check_band_calibration(card["band_calibration"])
    if card.get("distance_calibration"):
        _check_distance_calibration(card["distance_calibration"])
    return Prior(model, params, config, card)


def _check_band_calibration(cal) -> None:
    """A card's ``band_calibration`` must be knots with x strictly increasing in [0, 1] and y
    non-decreasing in [0, 1]; anything else is a corrupt card (ValueError, one line)."""
    try:
        x, y = np.asarray(cal["x"], np.float64), np.asarray(cal["y"], np.float64)
    except (KeyError, TypeError, ValueError):
        raise ValueError("its band_calibration is not a map of knots x and y") from None
    if (x.ndim != 1 or x.shape != y.shape or len(x) < 2 or not np.all(np.isfinite(x)) or not np.all(np.isfinite(y))
            or np.any(np.diff(x) <= 0) or np.any(np.diff(y) < 0) or x[0] < 0 or x[-1] > 1 or y[0] < 0 or y[-1] > 1):
        raise ValueError("its band_calibration is not a monotone map of [0, 1] into [0, 1] "
                         "(x increasing, y non-decreasing)")


def _check_distance_calibration(cal) -> None:
    """A card's ``distance_calibration`` must be knots with x strictly increasing from 0 and y
    non-decreasing and non-negative (λ units); anything else is a corrupt card (ValueError)."""
    try:
        x, y = np.asarray(cal["x"], np.float64), np.asarray(cal["y"], np.float64)
    except (KeyError, TypeError, ValueError):
        raise ValueError("its distance_calibration is not a map of knots x and y") from None
    if (x.ndim != 1 or x.shape != y.shape or len(x) < 2 or not np.all(np.isfinite(x)) or not np.all(np.isfinite(y))
            or np.any(np.diff(x) <= 0) or np.any(np.diff(y) < 0) or x[0] < 0 or y[0] < 0):
        raise ValueError("its distance_calibration is not a monotone map of distances (x increasing from 0, "
                         "y non-decreasing and non-negative)")


def _structure(tree, leaf):
    """``tree`` (nested mappings of arrays) as plain nested dicts with ``leaf(x)`` at the leaves."""
    if hasattr(tree, "items"):
        return {str(k): _structure(v, leaf) for k, v in tree.items()}
    return leaf(tree)


def _expected_structure(model, config: TrainConfig, config_dict: dict) -> dict:
    """Shapes and dtypes of the parameters ``model`` initialises (nested dicts of
    ``[shape, dtype]``), from an abstract init: ``jax.eval_shape`` of ``model.init``, which traces
    the whole network (about 0.2 s per prior, paid by every CLI call). The result is kept beside
    JAX's compilation cache (:func:`prs_jax.runtime.compilation_cache_dir`, subfolder
    ``prs_param_shapes``) under a key of the model config, the jax and flax versions and the
    source of ``prs_jax.nn``, so a second call reads it instead; no cache folder: always traced."""
    folder = compilation_cache_dir()
    path = None
    if folder is not None:
        h = hashlib.sha256(json.dumps(config_dict, sort_keys=True, default=str).encode())
        h.update(f"jax {jax.__version__} flax {flax.__version__}".encode())
        for src in sorted((Path(__file__).resolve().parents[1] / "nn").glob("*.py")):
            h.update(src.read_bytes())
        path = folder / "prs_param_shapes" / f"{h.hexdigest()[:32]}.json"
        try:
            return json.loads(path.read_text())
        except (OSError, ValueError):
            pass
    want = _structure(_abstract_params(model, config), lambda x: [list(x.shape), str(x.dtype)])
    if path is not None:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_bytes(path, json.dumps(want).encode())
        except OSError:
            pass            # a read-only cache only costs the trace next time
    return want


def _abstract_params(model, config: TrainConfig):
    b, e = 1, 16
    n = max(8, int(config.model.get('k', 16)) + 1)
    if config.task == "flip":
        fn = lambda: model.init(jax.random.PRNGKey(0), jnp.zeros((b, n, 3)), edge_quads=jnp.zeros((b, e, 4), jnp.int32),
                                edge_neighbors=jnp.zeros((b, e, 4), jnp.int32), edge_mask=jnp.ones((b, e), bool))
    else:
        fn = lambda: model.init(jax.random.PRNGKey(0), jnp.zeros((b, n, 3)), mask=jnp.ones((b, n), bool),
                                normals=jnp.zeros((b, n, 3)))
    return jax.eval_shape(fn)["params"]


def card_band_calibration(priors):
    """``(x, y)``: the monotone map from the fused band-head probability to a calibrated one, from
    the first card that has one (``experiments/fit_band_calibration.py`` writes it as
    ``band_calibration``), or None."""
    for prior in priors:
        card = getattr(prior, "card", None) or {}
        cal = card.get("band_calibration")
        if cal:
            return np.asarray(cal["x"], np.float64), np.asarray(cal["y"], np.float64)
    return None


def calibrate_band(prob, calibration) -> np.ndarray:
    """The calibrated ``P(d <= 2λ)``: ``prob`` mapped through ``calibration = (x, y)`` (knots
    with x increasing and y non-decreasing, linear between them, flat beyond), or ``prob``
    unchanged when there is no map."""
    p = np.asarray(prob, np.float64)
    if calibration is None:
        return p
    x, y = calibration
    return np.clip(np.interp(p, x, y), 0.0, 1.0)


def card_distance_calibration(priors):
    """``(x, y)``: the monotone map from the distance head's per-patch d̂ to E[d | d̂] (λ), from the
    first card that has one (``experiments/fit_patch_calibration.py`` writes it as
    ``distance_calibration``), or None."""
    for prior in priors:
        card = getattr(prior, "card", None) or {}
        cal = card.get("distance_calibration")
        if cal:
            return np.asarray(cal["x"], np.float64), np.asarray(cal["y"], np.float64)
    return None


def calibrate_distance(dist, calibration) -> np.ndarray:
    """``dist`` (λ) mapped through ``calibration = (x, y)`` (linear between knots, flat beyond),
    in float32 and the input's shape, or ``dist`` unchanged when there is no map."""
    if calibration is None:
        return dist
    x, y = calibration
    d = np.asarray(dist)
    return np.interp(d.astype(np.float64), x, y).astype(np.float32).reshape(d.shape)


def card_band_threshold(priors, default: float = 0.5) -> float:
    """The operating threshold of the first prior whose card has a band head's
    ``band_threshold`` (``experiments/finish_priors.py`` writes it), else ``default``."""
    for prior in priors:
        card = getattr(prior, "card", None) or {}
        if "band_threshold" in card:
            return float(card["band_threshold"])
    return default
