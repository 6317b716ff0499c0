"""Training configuration (a plain, JSON-serialisable dataclass; configs as code live in
``experiments/configs/`` and return one of these from ``get_config()``)."""
from __future__ import annotations

import dataclasses
import json
from typing import Any


@dataclasses.dataclass
class TrainConfig:
    task: str = "distance"  # 'distance' | 'direction' | 'joint' | 'flip'
    data_dir: str = ""
    # model kwargs: DGCNN(depth, width, k, dynamic, factored, use_normals, head_width) or
    # MeshCNN(widths, pool_to, max_degree); heads are derived from the task
    model: dict = dataclasses.field(default_factory=dict)
    batch_size: int = 8
    val_fraction: float = 0.1
    knn_in_pipeline: bool = True  # fixed xyz graph from a KD-tree in the loader (DGCNN, not dynamic)
    learning_rate: float = 1e-3
    decay_steps: int = 1000
    decay_rate: float = 0.9
    # clip gradients to this global norm (None: no clipping, the setting the v1/v2 fields priors
    # were trained with)
    grad_clip: float | None = None
    num_steps: int = 1000
    log_every: int = 50
    eval_every: int = 500
    eval_batches: int = 8  # validation batches per evaluation (0: the whole split)
    checkpoint_every: int = 500
    keep_checkpoints: int = 2
    patience: int = 0  # evaluations without improvement before stopping; 0 disables early stopping
    seed: int = 0
    # Fine-tuning: start from the params of an exported prior (a .msgpack with its .json card, e.g.
    # prs_jax/weights/fields.msgpack) instead of a random init. Task and model must match; the
    # optimiser, schedule and step start fresh. A run that has checkpoints resumes from them.
    init_from: str = ""
    # Data-parallel training over all devices (a 1-D mesh, axis "data"): each batch is split along
    # its leading axis, params and optimiser state are replicated, XLA all-reduces the gradients.
    # batch_size is the global batch and must be divisible by the device count. With one device
    # (or False) training runs exactly as without it.
    data_parallel: bool = True
    # losses
    log_eps: float = 1e-2
    laplacian_weight: float = 0.1
    distance_log: bool = True
    direction_weight: float = 1.0  # joint loss = distance loss + direction_weight * direction loss
    # Near-feature band head (docs/decisions/band-head.md): > 0 adds a per-vertex logit of
    # P(d <= band_radius) to the distance/joint DGCNN, trained by BCE with this weight next to the
    # distance loss.
    # Plain (unweighted, band_pos_weight = 1) BCE keeps the probability calibrated; the operating
    # threshold is chosen on validation data and stored in the model card (band_threshold).
    band_weight: float = 0.0
    band_radius: float = 2.0   # λ: the snap band (PAPER.snap_band)
    band_pos_weight: float = 1.0
    flip_loss: str = "bce"  # 'bce' | 'wce'
    flip_threshold: float = 0.1

    def replace(self, **kw) -> "TrainConfig":
        return dataclasses.replace(self, **kw)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "TrainConfig":
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"unknown TrainConfig fields {sorted(unknown)}")
        return cls(**d)

    def model_fingerprint(self) -> str:
        """What must match for a checkpoint to be restorable (task and architecture)."""
        return json.dumps({"task": self.task, "model": self.model}, sort_keys=True)
