"""One trainer for the three PRS field estimators (task in {'distance','direction','joint','flip'}).

Adam with exponential learning-rate decay, a jitted train step, validation with early stopping,
orbax checkpoints that resume exactly (params, optimiser state, step, rng, data-iterator position
and early-stopping state are all saved), a progress line, and metrics as CSV + JSON.

    trainer = Trainer(config, workdir)   # resumes from workdir/checkpoints if present
    trainer.train()                      # up to config.num_steps (total, not additional)

Several devices (data parallel). With ``config.data_parallel`` (the default) the trainer uses every
device JAX sees: a 1-D mesh with axis ``"data"``; each batch is split along its leading axis
(``NamedSharding(mesh, P("data"))``), params and optimiser state are replicated (``P()``), and
the same jitted step runs on all of them, XLA inserting the gradient all-reduce. ``batch_size`` is
the global batch (it must be divisible by the device count; per device it is batch_size / n), so
a run gives the same losses on 1 or n devices up to float summation order, and checkpoints are
interchangeable between device counts (restore lays the arrays out for the current mesh).

- One machine, several GPUs: nothing to do, ``prs train ...`` as usual (``CUDA_VISIBLE_DEVICES``
  picks the GPUs). The first line printed says how many devices and the per-device batch.
- Several hosts: start the same program on every host and call ``jax.distributed.initialize()``
  before the Trainer is constructed (``prs train`` does not call it yet: a launcher script that
  does, then builds the Trainer; SLURM, Open MPI and Kubernetes are detected, elsewhere pass
  coordinator_address, num_processes, process_id); the mesh then spans the devices of all hosts.
  Every process reads the same seeded batch order and hands its devices their rows; orbax writes
  the checkpoints collectively; only process 0 writes config.json, metrics and best_params. The
  workdir must be on a file system all hosts share. (Multi-host is untested here; every host
  loads the full global batch from the shards, which costs I/O but keeps the batches identical.)
- CPU test of the sharded path: ``XLA_FLAGS=--xla_force_host_platform_device_count=2``
  (see tests/train/test_data_parallel.py).
"""
from __future__ import annotations

import csv
import functools
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax
import orbax.checkpoint as ocp
from flax import serialization
from jax.sharding import AxisType, NamedSharding
from jax.sharding import PartitionSpec as P

from prs_jax.nn import losses
from prs_jax.nn.config import TrainConfig
from prs_jax.nn.registry import TASKS, apply_model, build_model, device_batch, knn_k, uses_pipeline_knn  # noqa: F401
from prs_jax.train.data import BatchIterator, DataError, ShardDataset, add_masks, iterate_once


class CheckpointError(RuntimeError):
    """A checkpoint could not be restored (corrupt, or written for another model)."""


def compute_loss(params, model, config: TrainConfig, batch: dict):
    """(loss, metrics dict) of one batch for the configured task."""
    out = apply_model(model, params, config, batch)
    metrics = {}
    total = jnp.float32(0.0)
    if config.task in ("distance", "joint"):
        ld, parts = losses.distance_loss(
            out["distance"], batch["distance"], vertex_mask=batch["vertex_mask"], edges=batch["edges"],
            cot_weights=batch["cot_weights"], edge_mask=batch["edge_mask"], log_eps=config.log_eps,
            laplacian_weight=config.laplacian_weight, use_log=config.distance_log)
        total = total + ld
        metrics.update(distance_loss=ld, distance_l2=parts["l2"], distance_lap=parts["lap"])
        if "band_logit" in out:
            lb = losses.band_bce(out["band_logit"], batch["distance"], vertex_mask=batch["vertex_mask"],
                                 radius=config.band_radius, pos_weight=config.band_pos_weight)
            total = total + config.band_weight * lb
            metrics.update(band_loss=lb)
    if config.task in ("direction", "joint"):
        lr = losses.direction_loss(out["direction"], batch["direction"], vertex_mask=batch["vertex_mask"],
                                   distance=batch["distance"])
        total = total + (config.direction_weight if config.task == "joint" else 1.0) * lr
        metrics.update(direction_loss=lr)
    if config.task == "flip":
        mask = batch["improvement_mask"] & batch["edge_mask"]
        fn = {"bce": losses.flip_bce, "wce": losses.flip_wce}[config.flip_loss]
        lf = fn(out["flip_logits"], batch["improvement"], mask=mask, threshold=config.flip_threshold)
        total = total + lf
        metrics.update(flip_loss=lf)
    metrics["loss"] = total
    return total, metrics


def make_optimizer(config: TrainConfig):
    schedule = optax.exponential_decay(config.learning_rate, config.decay_steps, config.decay_rate)
    tx = optax.adam(schedule)
    if config.grad_clip is not None:
        tx = optax.chain(optax.clip_by_global_norm(float(config.grad_clip)), tx)
    return tx, schedule


def _train_step(model, tx, config, state, batch):
    rng, _ = jax.random.split(state["rng"])  # carried for stochastic extensions; advances every step
    (_, metrics), grads = jax.value_and_grad(compute_loss, has_aux=True)(state["params"], model, config, batch)
    updates, opt_state = tx.update(grads, state["opt_state"], state["params"])
    params = optax.apply_updates(state["params"], updates)
    return {"params": params, "opt_state": opt_state, "step": state["step"] + 1, "rng": rng}, metrics


def _fmt_eta(seconds: float) -> str:
    seconds = int(max(seconds, 0))
    return f"{seconds // 3600}:{seconds % 3600 // 60:02d}:{seconds % 60:02d}"


def data_parallel_mesh(config: TrainConfig):
    """The 1-D ("data",) mesh over all devices, or None for single-device training (one device,
    or ``config.data_parallel`` off). Raises ValueError (one line) when the batch does not split."""
    n = jax.device_count()
    if not config.data_parallel or n == 1:
        return None
    if config.batch_size % n:
        raise ValueError(f"batch_size {config.batch_size} is not divisible by the {n} devices of data-parallel "
                         f"training: use a multiple of {n}, or set data_parallel=False to train on one device")
    return jax.make_mesh((n,), ("data",), axis_types=(AxisType.Auto,))


def _global_array(x, sharding: NamedSharding) -> jax.Array:
    """A jax.Array with the value of the host array ``x`` (the same on every process), laid out by
    ``sharding``; each process only transfers the slices its own devices hold."""
    x = np.asarray(x)
    return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])


def _widen_first_layer(loaded: dict, fresh: dict) -> dict:
    """``loaded`` DGCNN params with zero input rows appended to ``edge_conv_0``'s weights up to
    ``fresh``'s input width (new input channels that start with no effect)."""
    layer = dict(loaded.get("edge_conv_0", {}))
    for name in ("weight_self", "weight_diff"):
        if name not in layer or name not in fresh.get("edge_conv_0", {}):
            continue
        w, want = np.asarray(layer[name]), fresh["edge_conv_0"][name].shape
        if w.ndim == 2 and w.shape[1] == want[1] and w.shape[0] < want[0]:
            layer[name] = np.concatenate([w, np.zeros((want[0] - w.shape[0], w.shape[1]), w.dtype)], 0)
    return {**loaded, "edge_conv_0": layer}


class Trainer:
    def __init__(self, config: TrainConfig, workdir: str, *, print_fn=print, resume: bool = True):
        self.config, self.workdir, self.print = config, workdir, print_fn
        self.mesh = data_parallel_mesh(config)
        self.replicated = None if self.mesh is None else NamedSharding(self.mesh, P())
        self.batch_sharding = None if self.mesh is None else NamedSharding(self.mesh, P("data"))
        self._batch_keys = None
        self.is_primary = jax.process_index() == 0  # writes config, metrics, best params
        os.makedirs(workdir, exist_ok=True)
        if self.is_primary:
            with open(os.path.join(workdir, "config.json"), "w") as f:
                json.dump(config.to_dict(), f, indent=1)
        n, platform = jax.device_count(), jax.devices()[0].platform
        if self.mesh is not None:
            self.print(f"data parallel: {n} {platform} devices, batch {config.batch_size} = "
                       f"{config.batch_size // n} per device", flush=True)
        else:
            self.print(f"single device ({platform}), batch {config.batch_size}"
                       + (f"; data_parallel=False leaves {n - 1} more devices idle" if n > 1 else ""), flush=True)
        self.model = build_model(config)
        self.tx, self.schedule = make_optimizer(config)
        self.train_set = ShardDataset(config.data_dir, split="train", val_fraction=config.val_fraction,
                                      seed=config.seed)
        self.val_set = ShardDataset(config.data_dir, split="val", val_fraction=config.val_fraction, seed=config.seed)
        if config.task == "flip":
            bare = [d for d, labels in self.train_set.labels.items() if labels == "fields"]
            if bare:
                raise DataError(f"{bare[0]} was made with --labels fields (no surface improvement "
                                 "labels); the flip prior needs data made with --labels all")
        self.iterator = BatchIterator(self.train_set, config.batch_size, seed=config.seed, knn_k=knn_k(config))
        self.state = self.init_state()
        self.best_val, self.bad_evals, self.records = float("inf"), 0, []
        self.train_seconds = 0.0
        step_fn = functools.partial(_train_step, self.model, self.tx, config)
        loss_fn = lambda p, b: compute_loss(p, self.model, config, b)[1]
        if self.mesh is None:
            self._step_fn = jax.jit(step_fn, donate_argnums=())
            self._loss_fn = jax.jit(loss_fn)
        else:  # the same functions; shardings only say where the arrays live (a prefix per argument)
            self.state = jax.tree_util.tree_map(lambda x: _global_array(x, self.replicated), self.state)
            self._step_fn = jax.jit(step_fn, in_shardings=(self.replicated, self.batch_sharding),
                                    out_shardings=(self.replicated, self.replicated), donate_argnums=())
            self._loss_fn = jax.jit(loss_fn, in_shardings=(self.replicated, self.batch_sharding),
                                    out_shardings=self.replicated)
        self.manager = ocp.CheckpointManager(
            os.path.abspath(os.path.join(workdir, "checkpoints")),
            options=ocp.CheckpointManagerOptions(max_to_keep=config.keep_checkpoints, create=True,
                                                 enable_async_checkpointing=False),
            item_names=("state", "meta"))
        if resume:
            self.restore()

    # ------------------------------------------------------------------------------ state
    def example_batch(self) -> dict:
        return self.to_device(self._example_host_batch())

    def _example_host_batch(self) -> dict:
        items = self.train_set.items[: self.config.batch_size]
        return add_masks(self.train_set.gather(items), knn_k=knn_k(self.config))

    def to_device(self, batch: dict) -> dict:
        """The arrays of a host batch that the step needs, on the device; data parallel: split
        along the batch axis over the mesh."""
        if self.batch_sharding is None:
            return device_batch(self.config, batch)
        if self._batch_keys is None:  # which keys the task uses (device_batch's choice, on empty slices)
            self._batch_keys = tuple(device_batch(self.config, {k: v[:0] for k, v in batch.items()}))
        return {k: _global_array(batch[k], self.batch_sharding) for k in self._batch_keys}

    def init_state(self) -> dict:
        rng, init_rng = jax.random.split(jax.random.PRNGKey(self.config.seed))
        b = device_batch(self.config, self._example_host_batch())  # one device; __init__ replicates
        if self.config.task == "flip":
            variables = self.model.init(init_rng, b["verts"], edge_quads=b["edge_quads"],
                                        edge_neighbors=b["edge_neighbors"], edge_mask=b["edge_mask"])
        else:
            extra = (dict(edge_quads=b["edge_quads"], edge_mask=b["edge_mask"])
                     if self.config.model.get("dihedral_stats") else {})
            variables = self.model.init(init_rng, b["verts"], mask=b["vertex_mask"], normals=b["normals"],
                                        neighbors=b.get("neighbors"), **extra)
        params = variables["params"]
        if self.config.init_from:
            params = self._init_params(params)
        return {"params": params, "opt_state": self.tx.init(params), "step": jnp.int32(0), "rng": rng}

    def _init_params(self, fresh):
        """The params of the exported prior ``config.init_from``, checked against this model."""
        path = self.config.init_from
        try:
            with open(path + ".json") as f:
                card = json.load(f)
            with open(path, "rb") as f:
                loaded = serialization.msgpack_restore(f.read())
        except (OSError, ValueError) as e:
            raise CheckpointError(f"cannot fine-tune from {path}: {type(e).__name__}: {_first_line(e)} "
                                  "(init_from needs an exported .msgpack with its .json model card)") from None
        their_model = dict(card.get("config", {}).get("model") or {})
        theirs = json.dumps({"task": card.get("config", {}).get("task"), "model": their_model}, sort_keys=True)
        # the one architecture change a fine-tune may make: adding the dihedral-statistics inputs.
        # Their first-layer weights get zero rows for the new channels, so the run starts from
        # exactly the prior's outputs and learns how much to use them.
        widen = bool(self.config.model.get("dihedral_stats")) and not their_model.get("dihedral_stats")
        if widen:
            their_model["dihedral_stats"] = True
            theirs = json.dumps({"task": card.get("config", {}).get("task"), "model": their_model}, sort_keys=True)
        if theirs != self.config.model_fingerprint():
            raise CheckpointError(f"cannot fine-tune from {path}: it is {theirs}, "
                                  f"this run is {self.config.model_fingerprint()}")
        loaded = loaded.get("params", loaded)
        if widen:
            loaded = _widen_first_layer(loaded, fresh)
        try:
            jax.tree_util.tree_map(_check_leaf, fresh, loaded)
        except Exception as e:  # noqa: BLE001 - structure or shape mismatch
            raise CheckpointError(f"cannot fine-tune from {path}: parameters do not fit this model "
                                  f"({type(e).__name__}: {_first_line(e)})") from None
        self.print(f"fine-tuning from {path} ({card.get('steps', '?')} steps, "
                   f"data {card.get('data', {}).get('folder', '?')})", flush=True)
        return jax.tree_util.tree_map(lambda a, b: jnp.asarray(b, a.dtype), fresh, loaded)

    @property
    def step(self) -> int:
        return int(self.state["step"])

    def save(self) -> None:
        meta = {"iterator": self.iterator.state(), "best_val": self.best_val, "bad_evals": self.bad_evals,
                "fingerprint": self.config.model_fingerprint(), "records": self.records,
                "train_seconds": self.train_seconds}
        self.manager.save(self.step, args=ocp.args.Composite(state=ocp.args.StandardSave(self.state),
                                                            meta=ocp.args.JsonSave(meta)), force=True)
        self.manager.wait_until_finished()

    def restore(self, step: int | None = None) -> bool:
        """Restore the latest (or given) checkpoint; False when there is none.

        Raises CheckpointError (one line) when it is corrupt or written for another model.
        """
        directory = self.manager.directory
        try:
            step = self.manager.latest_step() if step is None else step
        except Exception as e:  # noqa: BLE001 - orbax raises many types; report one clear line
            raise CheckpointError(f"cannot read checkpoints in {directory}: {type(e).__name__}: "
                                  f"{_first_line(e)}") from None
        if step is None:
            return False
        try:
            meta = self.manager.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"]
        except Exception as e:  # noqa: BLE001
            raise CheckpointError(f"corrupt checkpoint {directory}/{step}: metadata unreadable "
                                  f"({type(e).__name__}: {_first_line(e)})") from None
        fp = self.config.model_fingerprint()
        if meta.get("fingerprint") != fp:
            raise CheckpointError(f"incompatible checkpoint {directory}/{step}: written for {meta.get('fingerprint')}, "
                                  f"this run is {fp}")
        abstract = jax.tree_util.tree_map(ocp.utils.to_shape_dtype_struct, self.state)
        try:
            restored = self.manager.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore(abstract)))
            state = restored["state"]
            jax.tree_util.tree_map(_check_leaf, abstract, state)
        except Exception as e:  # noqa: BLE001
            raise CheckpointError(f"corrupt or incompatible checkpoint {directory}/{step}: "
                                  f"{type(e).__name__}: {_first_line(e)}") from None
        self.state = jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(self.state),
                                                  jax.tree_util.tree_leaves(state))
        self.iterator.restore(meta["iterator"])
        self.best_val, self.bad_evals = float(meta["best_val"]), int(meta["bad_evals"])
        self.records = [r for r in meta.get("records", []) if r["step"] <= step]
        self.train_seconds = float(meta.get("train_seconds", 0.0))
        return True

    # ---------------------------------------------------------------------------- training
    def validate(self) -> dict:
        sums, count = {}, 0.0
        for i, batch in enumerate(iterate_once(self.val_set, self.config.batch_size, knn_k=knn_k(self.config))):
            if self.config.eval_batches and i >= self.config.eval_batches:
                break
            w = float(batch["valid"].mean())
            m = jax.device_get(self._loss_fn(self.state["params"], self.to_device(batch)))
            for k, v in m.items():
                sums[k] = sums.get(k, 0.0) + w * float(v)
            count += w
        return {k: v / max(count, 1e-12) for k, v in sums.items()}

    def _log(self, record: dict) -> None:
        self.records.append(record)
        if not self.is_primary:
            return
        with open(os.path.join(self.workdir, "metrics.json"), "w") as f:
            json.dump(self.records, f, indent=0)
        with open(os.path.join(self.workdir, "metrics.csv"), "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["step", "split", "name", "value"])
            for r in self.records:
                for k, v in r.items():
                    if k not in ("step", "split"):
                        w.writerow([r["step"], r["split"], k, v])

    def train(self, num_steps: int | None = None) -> dict:
        """Train until ``num_steps`` total steps (default config.num_steps) or early stop.

        Returns {'step', 'stopped_early', 'best_val', 'last_train'}.
        """
        cfg = self.config
        total = cfg.num_steps if num_steps is None else num_steps
        stopped, last = False, {}
        t_last, s_last = time.perf_counter(), self.step
        while self.step < total and not stopped:
            t0 = time.perf_counter()
            batch = self.to_device(next(self.iterator))
            self.state, metrics = self._step_fn(self.state, batch)
            step = self.step  # blocks on the step
            self.train_seconds += time.perf_counter() - t0
            if step % cfg.log_every == 0 or step == total:
                last = {k: float(v) for k, v in jax.device_get(metrics).items()}
                now = time.perf_counter()
                sps = (step - s_last) / max(now - t_last, 1e-9)
                t_last, s_last = now, step
                self.print(f"step {step}/{total} loss {last['loss']:.4f} {sps:.2f} steps/s "
                           f"ETA {_fmt_eta((total - step) / max(sps, 1e-9))}", flush=True)
                self._log({"step": step, "split": "train", "lr": float(self.schedule(step)), **last})
            if cfg.eval_every and (step % cfg.eval_every == 0 or step == total) and len(self.val_set):
                val = self.validate()
                self._log({"step": step, "split": "val", **val})
                if val["loss"] < self.best_val:
                    self.best_val, self.bad_evals = val["loss"], 0
                    if self.is_primary:
                        with open(os.path.join(self.workdir, "best_params.msgpack"), "wb") as f:
                            f.write(serialization.to_bytes(jax.device_get(self.state["params"])))
                else:
                    self.bad_evals += 1
                    stopped = bool(cfg.patience) and self.bad_evals >= cfg.patience
                self.print(f"step {step} val loss {val['loss']:.4f} best {self.best_val:.4f}"
                           + (" (early stop)" if stopped else ""), flush=True)
            if step % cfg.checkpoint_every == 0 or step == total or stopped:
                self.save()
        return {"step": self.step, "stopped_early": stopped, "best_val": self.best_val, "last_train": last}


def _first_line(e: Exception) -> str:
    s = str(e).strip().splitlines()
    return s[0][:300] if s else ""


def _check_leaf(expected, got):
    if tuple(expected.shape) != tuple(np.shape(got)) or np.dtype(expected.dtype) != np.dtype(got.dtype):
        raise ValueError(f"leaf {tuple(np.shape(got))}/{np.dtype(got.dtype)} != expected "
                         f"{tuple(expected.shape)}/{np.dtype(expected.dtype)}")
