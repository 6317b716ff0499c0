"""The model registry: build a network from its config, feed it a batch, apply it.

Shared by training (``prs_jax.train``) and inference (``prs_jax.priors``), so inference needs
neither the trainer nor orbax. Host-side batch preparation (:func:`add_masks`) is numpy.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
from scipy.spatial import cKDTree

from prs_jax.nn.config import TrainConfig
from prs_jax.nn.models import DGCNN, MeshCNN

TASKS = ("distance", "direction", "joint", "flip")


def build_model(config: TrainConfig):
    if config.task not in TASKS:
        raise ValueError(f"task must be one of {TASKS}, not {config.task!r}")
    if config.task == "flip":
        kw = dict(config.model)
        if kw.get("pool_to") is not None:
            kw["pool_to"] = tuple(kw["pool_to"])
        if "widths" in kw:
            kw["widths"] = tuple(kw["widths"])
        return MeshCNN(**kw)
    heads = {"distance": ("distance",), "direction": ("direction",), "joint": ("distance", "direction")}
    band = ("band",) if config.band_weight > 0 and config.task in ("distance", "joint") else ()
    return DGCNN(heads=heads[config.task] + band, **config.model)


def model_keys(task: str) -> tuple[str, ...]:
    """The keys ``config.model`` may hold for ``task``: the fields of its network (MeshCNN for
    'flip', DGCNN otherwise), less ``heads`` (derived from the task) and flax's own fields."""
    if task not in TASKS:
        raise ValueError(f"task must be one of {TASKS}, not {task!r}")
    cls = MeshCNN if task == "flip" else DGCNN
    return tuple(f.name for f in dataclasses.fields(cls) if f.init and f.name not in ("heads", "parent", "name"))


def uses_pipeline_knn(config: TrainConfig) -> bool:
    return config.task != "flip" and config.knn_in_pipeline and not config.model.get("dynamic", False)


def knn_k(config: TrainConfig) -> int | None:
    return int(config.model.get("k", 16)) if uses_pipeline_knn(config) else None


_DGCNN_KEYS = ("verts", "normals", "vertex_mask", "edges", "cot_weights", "edge_mask", "distance", "direction")
_FLIP_KEYS = ("verts", "edge_quads", "edge_neighbors", "edge_mask", "improvement", "improvement_mask")


def device_batch(config: TrainConfig, batch: dict) -> dict:
    """The arrays of a host batch that the task's step needs, as jnp arrays."""
    if config.task == "flip":
        keys = _FLIP_KEYS
    else:
        keys = (_DGCNN_KEYS + (("neighbors",) if "neighbors" in batch else ())
                + (("edge_quads",) if config.model.get("dihedral_stats") else ()))
    # device_put: jnp.asarray compiles a small program per shape and dtype
    return jax.device_put({k: batch[k] for k in keys})


def apply_model(model, params, config: TrainConfig, batch: dict) -> dict:
    if config.task == "flip":
        logits = model.apply({"params": params}, batch["verts"], edge_quads=batch["edge_quads"],
                             edge_neighbors=batch["edge_neighbors"], edge_mask=batch["edge_mask"])
        return {"flip_logits": logits}
    extra = (dict(edge_quads=batch["edge_quads"], edge_mask=batch["edge_mask"])
             if config.model.get("dihedral_stats") else {})
    return model.apply({"params": params}, batch["verts"], mask=batch["vertex_mask"],
                       normals=batch["normals"], neighbors=batch.get("neighbors"), **extra)


def add_masks(batch: dict, *, knn_k: int | None = None) -> dict:
    """Derive vertex/edge masks from the counts; optionally add a KD-tree xyz k-NN graph.

    Adds vertex_mask bool[B, Nv], edge_mask bool[B, Ne] and (knn_k) neighbors i32[B, Nv, k]
    following ``prs_jax.nn.ops.knn``'s conventions (self included; padded points never chosen;
    padded queries and missing slots hold the query index).
    """
    nv, ne = batch["verts"].shape[1], batch["edges"].shape[1]
    out = dict(batch)
    out["vertex_mask"] = np.arange(nv)[None] < batch["n_verts"][:, None]
    out["edge_mask"] = np.arange(ne)[None] < batch["n_edges"][:, None]
    if knn_k:
        b = len(batch["verts"])
        nb = np.broadcast_to(np.arange(nv, dtype=np.int32)[None, :, None], (b, nv, knn_k)).copy()
        for i in range(b):
            n = int(batch["n_verts"][i])
            if n == 0:
                continue
            kk = min(knn_k, n)
            _, idx = cKDTree(batch["verts"][i, :n]).query(batch["verts"][i, :n], k=kk)
            nb[i, :n, :kk] = np.asarray(idx).reshape(n, kk)
        out["neighbors"] = nb
    return out
