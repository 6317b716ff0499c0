"""The thin-wall input from scratch (docs/decisions/thin-wall-input.md): v5's base recipe
(fields_band_dihedral: joint DGCNN + near-band head + dihedral statistics, the same three data
folders, seed and budget: 12000 steps of batch 8) with ``model.wall_thickness`` on, two more
inputs per vertex: the distance to the opposite surface behind and in front of it inside the
patch, in λ (``ops.vertex_wall_thickness``). Aimed at the walls of about one voxel that v5 reads as
near-feature (experiments/results/shell_walls.md). Its control is v5's base, trained by this
recipe without them; the low-resolution fine-tune follows as for v5
(fields_band_thickness_lowres.py).

    prs train --config experiments/configs/fields_band_thickness.py \
        --data DATA/fields_v1 DATA/fields_extra DATA/fields_all --workdir RUNS/fields_thick \
        --export RUNS/fields_thick.msgpack

New inputs only help when trained from the start (v5's lesson: the dihedral statistics gave
nothing as a fine-tune, sweep_dihedral_ft.md, and the band target from scratch).
"""
from pathlib import Path

from prs_jax.train.config import TrainConfig, load_config_file

fields_band_dihedral = load_config_file(Path(__file__).with_name("fields_band_dihedral.py"))


def get_config(data_dir: str = "") -> TrainConfig:
    base = fields_band_dihedral.get_config(data_dir)
    return base.replace(model={**base.model, "wall_thickness": True})
