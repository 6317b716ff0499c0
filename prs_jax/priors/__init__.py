"""Priors: run trained models over a full mesh, fuse overlapping predictions, refine targets.

Shipped weights live in ``prs_jax/weights/``: ``fields.msgpack`` (distance + direction DGCNN)
and ``flip.msgpack`` (surface-improvement MeshCNN), each with a JSON model card beside it.
"""

from __future__ import annotations

from pathlib import Path

WEIGHTS_DIR = Path(__file__).resolve().parents[1] / "weights"


class PriorsError(ValueError):
    """Missing, corrupt or incompatible priors (one-line message)."""


def load_prior_file(path, *, task: str | None = None):
    """``(model, params, config)`` from an exported ``.msgpack`` (+ ``.json`` card); ``task``:
    ``"fields"`` or ``"flip"``, the role the caller loads it for (checked against the card)."""
    from prs_jax.priors.weights import load_priors  # lazy: keeps `import prs_jax.priors` light

    path = Path(path)
    if not path.exists():
        raise PriorsError(f"priors file {path} does not exist")
    if not Path(str(path) + ".json").exists():
        raise PriorsError(f"priors file {path} has no model card {path}.json beside it")
    try:
        return load_priors(str(path), task=task)
    except Exception as exc:  # msgpack/flax raise many types on corrupt input
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise PriorsError(f"cannot load priors {path}: {msg}; re-export or retrain them "
                          "(experiments/train_priors.sh)") from None


def load_priors_dir(folder=None, *, need_flip: bool = True):
    """Field priors (list) and flip prior from a folder holding ``fields.msgpack`` (or
    ``distance.msgpack`` + ``direction.msgpack``) and ``flip.msgpack``."""
    folder = WEIGHTS_DIR if folder in (None, "default") else Path(folder)
    if not folder.is_dir():
        raise PriorsError(f"priors folder {folder} does not exist")
    if (folder / "fields.msgpack").exists():
        fields = [load_prior_file(folder / "fields.msgpack", task="fields")]
    elif (folder / "distance.msgpack").exists() and (folder / "direction.msgpack").exists():
        fields = [load_prior_file(folder / "distance.msgpack", task="fields"),
                  load_prior_file(folder / "direction.msgpack", task="fields")]
    else:
        raise PriorsError(f"no field priors in {folder} (expected fields.msgpack); "
                          "train them with experiments/train_priors.sh")
    flip = None
    if (folder / "flip.msgpack").exists():
        flip = load_prior_file(folder / "flip.msgpack", task="flip")
    elif need_flip:
        raise PriorsError(f"no flip prior in {folder} (expected flip.msgpack); "
                          "pass --no-flip or train it with experiments/train_priors.sh")
    return fields, flip
