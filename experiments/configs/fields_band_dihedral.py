"""The decisive test of the dihedral-statistics inputs: the v4.2 recipe from scratch
(fields_band: joint DGCNN + near-band head, the same three data folders, the same seed and
budget: 12000 steps of batch 8), with ``model.dihedral_stats`` on. Its control is the shipped
prior's base, v4.2, trained by exactly this recipe without them, so the two differ only by the
inputs. v4.3 is v4.2 fine-tuned at low resolution; if this run beats v4.2, the same fine-tune
follows (fields_dihedral_ft's recipe without the zero-init step).

    prs data make ...                                      # the four fields folders of
                                                           # experiments/train_priors.sh
    prs train --config experiments/configs/fields_band_dihedral.py \
        --data DATA/fields_v1 DATA/fields_extra DATA/fields_all --workdir RUNS/fields_dihedral \
        --steps 12000
    prs eval-priors --data DATA/fields_val --priors RUNS/fields_dihedral/...   # against v4.2

At the 3,000-step sweep budget these inputs gave the lowest band FPR at recall 0.95 of every
input set (sweep_fields_inputs.md); fine-tuned into v4.3 they gave nothing (sweep_dihedral_ft.md).
"""
from pathlib import Path

from prs_jax.train.config import TrainConfig, load_config_file

fields_band = load_config_file(Path(__file__).with_name("fields_band.py"))


def get_config(data_dir: str = "") -> TrainConfig:
    base = fields_band.get_config(data_dir)
    return base.replace(model={**base.model, "dihedral_stats": True}, num_steps=12000)
