"""Joint distance + direction DGCNN for ~1-2 h on 2 CPU cores (the cpu_default for the fields).

Sizing (experiments/results/bench_nn.md, k = 16, shared 2-core CPU): a 4-block width-64 DGCNN
with a fixed xyz k-NN graph (KD-tree in the loader) and the factored EdgeConv takes ~25 ms per
patch per Adam step at 500 vertices (~0.2 s per batch of 8) and ~190 ms at 2000 vertices (~1.5 s
per batch). 12k steps of batch 8 at ~500 vertices is ~0.7-1 h with loading and validation; with
2000-vertex patches use num_steps ~4k (~1.7 h).
k = 16 instead of the paper's 128: k costs linearly and 128 is out of reach on CPU.

    .venv/bin/python -c "from experiments.configs import fields_cpu as c; from prs_jax.train.trainer \
        import Trainer; Trainer(c.get_config(data_dir='DATA'), 'runs/fields_cpu').train()"
"""
from prs_jax.train.config import TrainConfig


def get_config(data_dir: str = "") -> TrainConfig:
    return TrainConfig(
        task="joint", data_dir=data_dir,
        model=dict(depth=4, width=64, k=16, dynamic=False, factored=True, use_normals=True, head_width=128),
        batch_size=8, val_fraction=0.1, learning_rate=1e-3, decay_steps=1000, decay_rate=0.9,
        num_steps=12000, log_every=50, eval_every=1000, eval_batches=16, checkpoint_every=500,
        patience=4, seed=0)


def get_config_distance(data_dir: str = "") -> TrainConfig:
    """Separate distance model (the paper's final choice: supervised by distances only)."""
    return get_config(data_dir).replace(task="distance")


def get_config_direction(data_dir: str = "") -> TrainConfig:
    return get_config(data_dir).replace(task="direction")


def sweep():
    """Table 1 / appendix ablations, as overrides of get_config() (model keys nested in 'model')."""
    base = get_config().model
    runs = []
    for depth, width in ((2, 32), (4, 64), (6, 64), (4, 128)):
        runs.append(dict(name=f"capacity_d{depth}_w{width}", model={**base, "depth": depth, "width": width}))
    for k in (8, 16, 32, 64):
        runs.append(dict(name=f"k{k}", model={**base, "k": k}))
    runs.append(dict(name="dynamic_graph", model={**base, "dynamic": True}, knn_in_pipeline=False))
    runs.append(dict(name="positions_only", model={**base, "use_normals": False}))
    for task in ("distance", "direction", "joint"):
        runs.append(dict(name=f"supervision_{task}", task=task))
    runs.append(dict(name="loss_plain_l2", task="distance", distance_log=False, laplacian_weight=0.0))
    runs.append(dict(name="loss_log_l2_no_lap", task="distance", laplacian_weight=0.0))
    runs.append(dict(name="loss_log_l2_lap", task="distance", laplacian_weight=0.1))
    return runs
