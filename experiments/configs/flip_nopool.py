"""The flip prior without MeshCNN's pooling level (flip_cpu's network otherwise).

On 500-vertex patches the pooling (a lax.while_loop of parallel edge collapses) is 61% of the
flip prior's inference time: 29.0 against 11.2 ms per patch on 2 CPU cores
(experiments/results/bench_flip_model.md). This config measures what dropping it costs.

    prs train --config experiments/configs/flip_nopool.py --data DATA/flip_train \
        --workdir runs/flip_nopool --steps 4000
"""
import importlib.util
from pathlib import Path

from prs_jax.train.config import TrainConfig

# `prs train --config FILE` loads this file by path, so the sibling config is loaded the same way
_spec = importlib.util.spec_from_file_location("flip_cpu", Path(__file__).with_name("flip_cpu.py"))
flip_cpu = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(flip_cpu)


def get_config(data_dir: str = "") -> TrainConfig:
    cfg = flip_cpu.get_config(data_dir)
    return cfg.replace(model={**cfg.model, "pool_to": None})
