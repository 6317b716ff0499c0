"""Fine-tune the shipped fields prior (v4.3) with the dihedral-statistics inputs added (issue 13).

    prs train --config experiments/configs/fields_dihedral_ft.py --data DATA_LOW DATA_REPLAY \
        --init prs_jax/weights/fields.msgpack --workdir RUN

The prior's first EdgeConv gets zero weights for the three new channels (max / mean / signed mean
turning angle per vertex, ``ops.vertex_dihedral_stats``), so training starts from exactly its
outputs. Same recipe as fields_band_lowres (lr 3e-4, 3000 steps of batch 8, the same two folders);
its control is ``fields_band_lowres`` run again from the same weights on the same data, so the two
differ only by the inputs.
"""
from pathlib import Path

from prs_jax.train.config import TrainConfig, load_config_file

fields_band_lowres = load_config_file(Path(__file__).with_name("fields_band_lowres.py"))


def get_config(data_dir: str = "") -> TrainConfig:
    cfg = fields_band_lowres.get_config(data_dir)
    return cfg.replace(model={**cfg.model, "dihedral_stats": True})
