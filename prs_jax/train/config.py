"""Training configuration: :class:`prs_jax.nn.config.TrainConfig` (it lives in ``nn`` because the
model card of shipped weights stores it, and inference must read it without the trainer), and
:func:`apply_overrides`, how a config's ``sweep()`` entry changes it."""

from __future__ import annotations

import importlib.util
from pathlib import Path

from prs_jax.nn.config import TrainConfig
from prs_jax.nn.registry import model_keys

__all__ = ["TrainConfig", "apply_overrides", "load_config_file"]


def load_config_file(path):
    """The module of a config file, loaded by path (``prs train --config FILE`` loads configs
    this way, so a config builds on a sibling with ``load_config_file(Path(__file__).with_name(
    "fields_cpu.py"))``; ``experiments/configs`` is not a package)."""
    path = Path(path)
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def apply_overrides(config: TrainConfig, overrides: dict) -> TrainConfig:
    """``config`` with the override dict of a sweep entry applied.

    Top-level keys are TrainConfig fields; ``model`` is a dict merged into ``config.model``
    (a full model dict replaces it; keys must be fields of the task's network, see
    :func:`prs_jax.nn.registry.model_keys`); ``name`` is ignored. Raises ValueError (one line,
    naming the key) for an unknown key.
    """
    fields = set(TrainConfig.__dataclass_fields__)
    top = {k: v for k, v in overrides.items() if k != "name"}
    for key in top:
        if key not in fields:
            raise ValueError(f"unknown override key {key!r} (not a TrainConfig field)")
    model = top.pop("model", None)
    if model is not None and not isinstance(model, dict):
        raise ValueError(f"override 'model' must be a dict of model keys, not {type(model).__name__}")
    config = config.replace(**top)
    merged = {**config.model, **(model or {})}
    allowed = model_keys(config.task)
    for key in merged:
        if key not in allowed:
            what = "unknown model key" if key in (model or {}) else "model key of the base config"
            raise ValueError(f"{what} {key!r} does not fit task {config.task!r} "
                             f"(model keys: {', '.join(allowed)})")
    return config.replace(model=merged)
