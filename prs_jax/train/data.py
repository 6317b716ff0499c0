"""Shard loader for patch datasets (host-side numpy, not jittable).

A dataset directory holds ``shard_*.npz``; every shard holds P patches padded to capacities
(Nv, Nf, Ne) with sentinel == capacity (see the module docstring of ``prs_jax.train.synthetic``
for the keys). The split into train / val is by ``shape_id`` (so no shape leaks across), seeded;
if that leaves a split empty it falls back to a per-patch split.

Iteration order is a pure function of (seed, epoch): each epoch shuffles the shard order and the
patches within each shard, then streams them in batches of B (batches may span two shards, the
epoch's last partial batch is dropped). The iterator position is two integers (epoch, cursor),
which the trainer checkpoints, so a resumed run sees exactly the batches it would have seen.
"""
from __future__ import annotations

import glob
import json
import os
from collections import OrderedDict

import numpy as np

from prs_jax.nn.registry import add_masks  # noqa: F401 - re-exported for old callers

KEYS = ("verts", "normals", "n_verts", "n_faces", "n_edges", "faces", "edges", "edge_quads",
        "edge_neighbors", "distance", "direction", "improvement", "improvement_mask", "cot_weights",
        "voxel_size", "shape_id")


class DataError(ValueError):
    """Training data that cannot serve the run (one line: what is wrong and what to do)."""


def _folder_labels(folder: str) -> str:
    """The labels a data folder was made with (its config.json; "all" before the option)."""
    path = os.path.join(folder, "config.json")
    if not os.path.exists(path):
        return "all"
    with open(path) as fh:
        return json.load(fh).get("labels", "all")


class ShardDataset:
    """One split of one or several shard directories. ``split`` in {'train', 'val', 'all'}.

    ``data_dir`` is a folder, or several joined by ``os.pathsep`` (``A:B``; what ``prs train
    --data A B`` passes), e.g. a shipped dataset plus new families. The validation split is drawn
    over the shapes of all of them (shape ids of different dataset seeds are disjoint).
    """

    def __init__(self, data_dir: str, *, split: str = "train", val_fraction: float = 0.1, seed: int = 0,
                 cache_shards: int = 2):
        folders = [d for d in str(data_dir).split(os.pathsep) if d]
        self.paths = []
        self.labels: dict[str, str] = {}     # folder -> "all" or "fields" (DataConfig.labels)
        for d in folders:
            found = sorted(glob.glob(os.path.join(d, "shard_*.npz")))
            if not found:
                raise FileNotFoundError(f"no shard_*.npz in {d!r}: make the data first (prs data make --out {d})")
            self.paths += found
            self.labels[d] = _folder_labels(d)
        if not self.paths:
            raise FileNotFoundError(f"no shard_*.npz in {data_dir!r}")
        shape_ids = []
        for path in self.paths:
            with np.load(path) as z:
                missing = [k for k in KEYS if k not in z.files]
                if missing:
                    raise ValueError(f"shard {path} lacks keys {missing}")
                shape_ids.append(np.asarray(z["shape_id"]))
        items = np.concatenate([np.stack([np.full(len(s), i), np.arange(len(s))], 1)
                                for i, s in enumerate(shape_ids)])
        sids = np.concatenate(shape_ids)
        rng = np.random.default_rng(seed)
        uniq = np.unique(sids)
        n_val = int(round(val_fraction * len(uniq)))
        if 0 < n_val < len(uniq):
            val_shapes = rng.permutation(uniq)[:n_val]
            is_val = np.isin(sids, val_shapes)
        else:
            is_val = np.zeros(len(sids), bool)
            is_val[rng.permutation(len(sids))[: int(round(val_fraction * len(sids)))]] = True
        if split == "train":
            items = items[~is_val]
        elif split == "val":
            items = items[is_val]
        elif split != "all":
            raise ValueError(f"split must be 'train', 'val' or 'all', not {split!r}")
        self.items = items  # [P, 2] (shard index, row)
        self.split = split
        self._cache: OrderedDict[int, dict] = OrderedDict()
        self._cache_size = cache_shards

    def __len__(self) -> int:
        return len(self.items)

    def _shard(self, i: int) -> dict:
        if i in self._cache:
            self._cache.move_to_end(i)
            return self._cache[i]
        with np.load(self.paths[i]) as z:
            data = {k: np.asarray(z[k]) for k in KEYS}
        self._cache[i] = data
        if len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        return data

    def gather(self, items: np.ndarray) -> dict:
        """Stack the patches ``items`` i32[B, 2] into a batch dict (shard order kept)."""
        parts = {k: [] for k in KEYS}
        for s, r in items:
            sh = self._shard(int(s))
            for k in KEYS:
                parts[k].append(sh[k][r])
        return {k: np.stack(v) for k, v in parts.items()}

    def epoch_order(self, epoch: int, seed: int) -> np.ndarray:
        """The epoch's patch order: shards shuffled, then rows shuffled within each shard."""
        rng = np.random.default_rng([seed, epoch])
        order = []
        for s in rng.permutation(len(self.paths)):
            rows = self.items[self.items[:, 0] == s]
            order.append(rows[rng.permutation(len(rows))])
        return np.concatenate(order) if order else self.items[:0]


class BatchIterator:
    """Infinite seeded batch stream over a ShardDataset with a checkpointable position."""

    def __init__(self, dataset: ShardDataset, batch_size: int, *, seed: int = 0, knn_k: int | None = None):
        if len(dataset) < batch_size:
            raise ValueError(f"split {dataset.split!r} has {len(dataset)} patches < batch size {batch_size}")
        self.dataset, self.batch_size, self.seed, self.knn_k = dataset, batch_size, seed, knn_k
        self.epoch, self.cursor = 0, 0
        self._order_epoch, self._order = None, None

    def state(self) -> dict:
        return {"epoch": int(self.epoch), "cursor": int(self.cursor)}

    def restore(self, state: dict) -> None:
        self.epoch, self.cursor = int(state["epoch"]), int(state["cursor"])

    def __iter__(self):
        return self

    def __next__(self) -> dict:
        if self._order_epoch != self.epoch:
            self._order, self._order_epoch = self.dataset.epoch_order(self.epoch, self.seed), self.epoch
        if self.cursor + self.batch_size > len(self._order):
            self.epoch, self.cursor = self.epoch + 1, 0
            return next(self)
        items = self._order[self.cursor: self.cursor + self.batch_size]
        self.cursor += self.batch_size
        return add_masks(self.dataset.gather(items), knn_k=self.knn_k)


def iterate_once(dataset: ShardDataset, batch_size: int, *, knn_k: int | None = None):
    """All patches of a split in stored order, in batches (the last one padded by repetition;
    ``batch['valid']`` bool[B] marks the real ones)."""
    items = dataset.items
    for s in range(0, len(items), batch_size):
        chunk = items[s: s + batch_size]
        valid = np.ones(batch_size, bool)
        if len(chunk) < batch_size:
            valid[len(chunk):] = False
            chunk = np.concatenate([chunk, np.repeat(chunk[-1:], batch_size - len(chunk), 0)])
        batch = add_masks(dataset.gather(chunk), knn_k=knn_k)
        batch["valid"] = valid
        yield batch
