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


CARD_FORMAT = "prs_jax.priors/1"
"""The model-card format this code reads; any other is refused (a newer card needs newer code)."""


def load_priors(path: str, *, task: str | None = None) -> Prior:
    """:class:`Prior` from ``export_weights`` output (``path`` = the msgpack file).

    Refused (ValueError, one line): a card of another format, a card whose task is not
    ``task`` (when given: ``"flip"`` for the flip prior; anything else is a fields prior), bytes
    whose sha256 differs from the card's (when the card has one), weights that do not match the
    card's model, and weights holding NaN or infinite values."""
    with open(path + ".json") as f:
        card = json.load(f)
    if card.get("format") != CARD_FORMAT:
        raise ValueError(f"its card has format {card.get('format')!r}; this version reads {CARD_FORMAT!r}")
    card_task = card.get("task", card.get("config", {}).get("task"))
    if task is not None and (card_task == "flip") != (task == "flip"):
        raise ValueError(f"its card is a {card_task!r} prior, not a {task} prior")
    config = TrainConfig.from_dict(card["config"])
    model = build_model(config)
    with open(path, "rb") as f:
        blob = f.read()
    if card.get("sha256") and hashlib.sha256(blob).hexdigest() != card["sha256"]:
        raise ValueError("its bytes do not match the sha256 in its card (the file is damaged or was replaced)")
    params = serialization.msgpack_restore(blob)
    if not all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree_util.tree_leaves(params)):
        raise ValueError("its weights hold NaN or infinite values")
    # check the structure against a fresh abstract init (no compute; cached per model, below)
    got = _structure(params, lambda x: [list(np.shape(x)), str(np.asarray(x).dtype)])
    # a cached structure that disagrees is re-derived before the weights are refused, so a stale
    # or damaged cache file can never reject good weights
    if got != _expected_structure(model, config, card["config"]) and \
            got != _expected_structure(model, config, card["config"], refresh=True):
        raise ValueError(f"weights {path} do not match the model in their card ({config.task}, {config.model})")
    for key in CARD_MAPS:
        if card.get(key):
            _check_map(key, card[key])
    return Prior(model, params, config, card)


# the monotone maps a card may hold (name -> the largest x and y allowed; None: unbounded)
CARD_MAPS = {"band_calibration": 1.0, "distance_calibration": None}


def _check_map(key: str, cal) -> None:
    """A card's ``key`` map must be knots with x strictly increasing from 0 and y non-decreasing
    from 0 (within [0, 1] for the band map); anything else is a corrupt card (ValueError, one
    line)."""
    try:
        x, y = np.asarray(cal["x"], np.float64), np.asarray(cal["y"], np.float64)
    except (KeyError, TypeError, ValueError):
        raise ValueError(f"its {key} is not a map of knots x and y") from None
    top = CARD_MAPS[key]
    if (x.ndim != 1 or x.shape != y.shape or len(x) < 2 or not np.all(np.isfinite(x)) or not np.all(np.isfinite(y))
            or np.any(np.diff(x) <= 0) or np.any(np.diff(y) < 0) or x[0] < 0 or y[0] < 0
            or (top is not None and (x[-1] > top or y[-1] > top))):
        into = "[0, 1] into [0, 1]" if top == 1.0 else "non-negative values into non-negative values"
        raise ValueError(f"its {key} is not a monotone map of {into} (x increasing, y non-decreasing)")


def _structure(tree, leaf):
    """``tree`` (nested mappings of arrays) as plain nested dicts with ``leaf(x)`` at the leaves."""
    if hasattr(tree, "items"):
        return {str(k): _structure(v, leaf) for k, v in tree.items()}
    return leaf(tree)


def _expected_structure(model, config: TrainConfig, config_dict: dict, *, refresh: bool = False) -> dict:
    """Shapes and dtypes of the parameters ``model`` initialises (nested dicts of
    ``[shape, dtype]``), from an abstract init: ``jax.eval_shape`` of ``model.init``, which traces
    the whole network (about 0.2 s per prior, paid by every CLI call). The result is kept beside
    JAX's compilation cache (:func:`prs_jax.runtime.compilation_cache_dir`, subfolder
    ``prs_param_shapes``) under a key of the model config, the jax and flax versions and the
    source of ``prs_jax.nn``, so a second call reads it instead; no cache folder: always traced.
    ``refresh`` traces again and rewrites the entry."""
    folder = compilation_cache_dir()
    path = None
    if folder is not None:
        h = hashlib.sha256(json.dumps(config_dict, sort_keys=True, default=str).encode())
        h.update(f"jax {jax.__version__} flax {flax.__version__}".encode())
        for src in sorted((Path(__file__).resolve().parents[1] / "nn").glob("*.py")):
            h.update(src.read_bytes())
        path = folder / "prs_param_shapes" / f"{h.hexdigest()[:32]}.json"
        try:
            if not refresh:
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
        def abstract_init():
            return model.init(jax.random.PRNGKey(0), jnp.zeros((b, n, 3)), edge_quads=jnp.zeros((b, e, 4), jnp.int32),
                              edge_neighbors=jnp.zeros((b, e, 4), jnp.int32), edge_mask=jnp.ones((b, e), bool))
    else:
        dihedral = bool(config.model.get("dihedral_stats"))

        def abstract_init():   # every array made inside: eval_shape traces them (eager jnp ops would compile)
            extra = (dict(edge_quads=jnp.zeros((b, e, 4), jnp.int32), edge_mask=jnp.ones((b, e), bool))
                     if dihedral else {})
            return model.init(jax.random.PRNGKey(0), jnp.zeros((b, n, 3)), mask=jnp.ones((b, n), bool),
                              normals=jnp.zeros((b, n, 3)), **extra)
    return jax.eval_shape(abstract_init)["params"]


def card_map(priors, key: str):
    """``(x, y)``: the monotone map ``key`` of :data:`CARD_MAPS` from the first card that has it,
    or None. ``band_calibration`` (``experiments/fit_band_calibration.py``) maps the fused
    band-head probability to a calibrated P(d <= 2λ); ``distance_calibration``
    (``experiments/fit_patch_calibration.py``) maps the distance head's per-patch d̂ (λ) to the
    inverse of its median response, a median-unbiased distance."""
    for prior in priors:
        cal = (getattr(prior, "card", None) or {}).get(key)
        if cal:
            return np.asarray(cal["x"], np.float64), np.asarray(cal["y"], np.float64)
    return None


def apply_map(values, calibration) -> np.ndarray:
    """``values`` through ``calibration = (x, y)`` (linear between the knots, flat beyond), as
    float64 of the same shape; unchanged (as float64) when there is no map."""
    v = np.asarray(values, np.float64)
    return v if calibration is None else np.interp(v, *calibration)


def card_band_threshold(priors, default: float = 0.5) -> float:
    """The operating threshold of the first prior whose card has a band head's
    ``band_threshold`` (``experiments/finish_priors.py`` writes it), else ``default``."""
    for prior in priors:
        card = getattr(prior, "card", None) or {}
        if "band_threshold" in card:
            return float(card["band_threshold"])
    return default
