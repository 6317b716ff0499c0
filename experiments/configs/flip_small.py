"""A smaller flip prior for speed: MeshCNN widths (32, 64) instead of v3's
(32, 64, 64), otherwise flip_cpu's settings (no pooling, BCE, clipped gradients).

The flip prior is the largest stage of a warm `prs remesh` (7.6 s of 22.4 s at 100k faces, the
network 5.5 s; the command-line table measured at b03e0d4, in git history). Widths (32, 64) cost
5.5 ms per 500-vertex patch against v3's 9.6 (experiments/results/bench_flip_model.md). Same
data, steps and seed as v3, so the two compare:

    prs data make --split train --shapes 140 --out DATA --stages snapped --resolution 48 192 \
        --max-patches 48 --workers 2
    prs train --config experiments/configs/flip_small.py --data DATA --workdir RUN --steps 4000
"""
import dataclasses
from pathlib import Path

from prs_jax.train.config import TrainConfig, load_config_file

flip_cpu = load_config_file(Path(__file__).with_name("flip_cpu.py"))


def get_config(data_dir: str = "") -> TrainConfig:
    base = flip_cpu.get_config(data_dir)
    return dataclasses.replace(base, model={**base.model, "widths": (32, 64)})
