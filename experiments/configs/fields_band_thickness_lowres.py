"""v5's low-resolution fine-tune (fields_band_dihedral_lowres: the seed-5 48-80 voxel folder and
the seed-6 48-192 replay, lr 3e-4, 3000 steps of batch 8) applied to the thin-wall-input run
(fields_band_thickness.py's export):

    prs train --config experiments/configs/fields_band_thickness_lowres.py --data DATA/ft_low \
        DATA/ft_replay --init RUNS/fields_thick.msgpack --workdir RUNS/fields_thick_ft --export W
"""
from pathlib import Path

from prs_jax.train.config import TrainConfig, load_config_file

fields_band_dihedral_lowres = load_config_file(Path(__file__).with_name("fields_band_dihedral_lowres.py"))


def get_config(data_dir: str = "") -> TrainConfig:
    base = fields_band_dihedral_lowres.get_config(data_dir)
    return base.replace(model={**base.model, "wall_thickness": True})
