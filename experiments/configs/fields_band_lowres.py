"""Fine-tune the shipped fields prior (v4.2, joint DGCNN + near-band head) towards low
resolutions (issue 13): 48-80 voxel shapes of all 18 families, with a replay folder at 48-192
voxels so that 96-192 is not forgotten.

    prs data make --split train --shapes 300 --seed 5 --families all --resolution 48 80 \
        --max-patches 16 --stages raw --workers 2 --out DATA_LOW
    prs data make --split train --shapes 150 --seed 6 --families all --resolution 48 192 \
        --max-patches 16 --stages raw --workers 2 --out DATA_REPLAY
    prs train --config experiments/configs/fields_band_lowres.py --data DATA_LOW DATA_REPLAY \
        --init prs_jax/weights/fields.msgpack --workdir RUN --export W

fields_band's model and losses (it must be, to start from the shipped weights); the learning
rate is the usual fine-tuning choice, 3e-4 instead of 1e-3, and the budget 3000 steps of batch 8
(~25 min on 2 CPU cores). Seeds 5 and 6 are disjoint from the shipped prior's training folders
(0, 1, 2) and from the calibration folder (9).
"""
import importlib.util
from pathlib import Path

from prs_jax.train.config import TrainConfig

_spec = importlib.util.spec_from_file_location("fields_band", Path(__file__).with_name("fields_band.py"))
fields_band = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(fields_band)


def get_config(data_dir: str = "") -> TrainConfig:
    return fields_band.get_config(data_dir).replace(
        learning_rate=3e-4, decay_steps=1000, decay_rate=0.8, num_steps=3000, eval_every=500,
        eval_batches=32, checkpoint_every=250, patience=3)
