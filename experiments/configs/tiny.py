"""Tiny CPU config for tests and smoke runs (seconds).

    .venv/bin/python -c "from experiments.configs import tiny as c; from prs_jax.train.trainer \
        import Trainer; Trainer(c.get_config(data_dir='DATA'), 'runs/tiny').train()"
"""
from prs_jax.train.config import TrainConfig


def get_config(task: str = "joint", data_dir: str = "") -> TrainConfig:
    model = (dict(widths=(8, 16), pool_to=None) if task == "flip"
             else dict(depth=2, width=16, k=8, head_width=32))
    return TrainConfig(task=task, data_dir=data_dir, model=model, batch_size=4, val_fraction=0.25,
                       learning_rate=5e-3, decay_steps=100, decay_rate=0.9, num_steps=40, log_every=10,
                       eval_every=20, eval_batches=2, checkpoint_every=20, seed=0)


def sweep():
    return [dict(task=t) for t in ("distance", "direction", "joint", "flip")]
