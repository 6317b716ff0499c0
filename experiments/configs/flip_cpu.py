"""MeshCNN surface-improvement classifier, ~20 min on 2 CPU cores (the cpu_default for flips;
the shipped v3 flip prior).

No pooling level. The paper pools 2280 -> 1200 edges on 2000-vertex patches; v2 pooled our
500-vertex patches (~1400 edges) to 900. That pooling was 67% of the flip prior's inference time
(experiments/results/bench_flip_model.md), and without it the same data, steps and seed gave a
better prior (flip IoU 0.696 -> 0.744; prs_jax/weights/README.md). ``sweep()``'s "pool_900" is v2.
Pooling is absolute (edges per patch), so pool_to must suit the shard's edge capacity.

    .venv/bin/python -c "from experiments.configs import flip_cpu as c; from prs_jax.train.trainer \
        import Trainer; Trainer(c.get_config(data_dir='DATA'), 'runs/flip_cpu').train()"
"""
from prs_jax.train.config import TrainConfig


def get_config(data_dir: str = "") -> TrainConfig:
    return TrainConfig(
        task="flip", data_dir=data_dir, model=dict(widths=(32, 64, 64), pool_to=None, max_degree=16),
        # grad_clip: the v2 (uncollapsed) flip data diverged at step ~1000 without it
        batch_size=8, val_fraction=0.1, learning_rate=1e-3, decay_steps=1000, decay_rate=0.9,
        grad_clip=1.0,
        num_steps=8000, log_every=50, eval_every=1000, eval_batches=16, checkpoint_every=500,
        patience=4, flip_loss="bce", seed=0)


def sweep():
    base = get_config().model
    return [
        dict(name="pool_900", model={**base, "pool_to": (900,)}),   # the v2 flip prior
        dict(name="pool_1600", model={**base, "pool_to": (1600,)}),
        dict(name="pool_1200", model={**base, "pool_to": (1200,)}),
        dict(name="pool_600", model={**base, "pool_to": (600,)}),
        dict(name="pool_1200_600", model={**base, "widths": (32, 64, 64), "pool_to": (1200, 600)}),
        dict(name="loss_wce", flip_loss="wce"),
        dict(name="loss_bce", flip_loss="bce"),
    ]
