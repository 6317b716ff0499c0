"""Loading exported priors: ``(model, params, config)`` from a ``.msgpack`` and its model card."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization

from prs_jax.nn.config import TrainConfig
from prs_jax.nn.registry import build_model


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
    # check the structure against a fresh abstract init (no compute)
    expected = _abstract_params(model, config)
    got = jax.tree_util.tree_map(lambda x: (tuple(np.shape(x)), str(np.asarray(x).dtype)), params)
    want = jax.tree_util.tree_map(lambda x: (tuple(x.shape), str(x.dtype)), expected)
    if got != want:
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
