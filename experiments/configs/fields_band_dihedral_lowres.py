"""v4.3's low-resolution fine-tune applied to the dihedral-input run: the same two
folders (seeds 5 and 6, 48-80 voxels plus a 48-192 replay), lr 3e-4, 3000 steps of batch 8,
starting from fields_band_dihedral's export instead of v4.2.

    prs train --config experiments/configs/fields_band_dihedral_lowres.py --data DATA_LOW DATA_REPLAY \
        --init RUNS/fields_dihedral.msgpack --workdir RUNS/fields_dihedral_ft --export W

Its control is v4.3 itself (fields_band_lowres from v4.2 on the same folders), so the two differ
by the inputs only, as the from-scratch runs do.
"""
from pathlib import Path

from prs_jax.train.config import TrainConfig, load_config_file

fields_band_lowres = load_config_file(Path(__file__).with_name("fields_band_lowres.py"))


def get_config(data_dir: str = "") -> TrainConfig:
    base = fields_band_lowres.get_config(data_dir)
    return base.replace(model={**base.model, "dihedral_stats": True})
