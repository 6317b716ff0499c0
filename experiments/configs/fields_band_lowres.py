"""Fine-tune the shipped fields prior (v4.2, joint DGCNN + near-band head) towards low
resolutions: 48-80 voxel shapes of all 18 families, with a replay folder at 48-192
voxels so that 96-192 is not forgotten.

    prs data make --split train --shapes 300 --seed 5 --families all --resolution 48 80 \
        --max-patches 16 --stages raw --workers 2 --out DATA_LOW
    prs data make --split train --shapes 150 --seed 6 --families all --resolution 48 192 \
        --max-patches 16 --stages raw --workers 2 --out DATA_REPLAY
    prs train --config experiments/configs/fields_band_lowres.py --data DATA_LOW DATA_REPLAY \
        --init prs_jax/weights/fields.msgpack --workdir RUN --export W

fields_band's model and losses (it must be, to start from the shipped weights) with
fields_finetune's recipe (lr 3e-4 instead of 1e-3, 3000 steps of batch 8; 12 min here). Seeds 5
and 6 are disjoint from the shipped prior's training folders (0, 1, 2) and from the calibration
folder (9).
"""
from pathlib import Path

from prs_jax.train.config import TrainConfig, load_config_file

fields_band = load_config_file(Path(__file__).with_name("fields_band.py"))
fields_finetune = load_config_file(Path(__file__).with_name("fields_finetune.py"))


def get_config(data_dir: str = "") -> TrainConfig:
    return fields_band.get_config(data_dir).replace(**fields_finetune.FINETUNE)
