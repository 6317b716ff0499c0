"""Fine-tune the shipped fields prior (v4.3) with the dihedral-statistics inputs added.

    prs train --config experiments/configs/fields_dihedral_ft.py --data DATA_LOW DATA_REPLAY \
        --init prs_jax/weights/fields.msgpack --workdir RUN

The prior's first EdgeConv gets zero weights for the three new channels (max / mean / signed mean
turning angle per vertex, ``ops.vertex_dihedral_stats``), so training starts from exactly its
outputs. Same recipe as fields_band_lowres (lr 3e-4, 3000 steps of batch 8, the same two folders).

Its control is ``get_control``: fields_band_lowres again, from the same weights on the same data,
so the two differ only by the inputs. Both at once, with the fixed-resolution validation folders:

    python experiments/sweep.py experiments/configs/fields_dihedral_ft.py:get_control \
        --data DATA_LOW DATA_REPLAY --workdir RUNS/dihedral_ft --steps 3000 \
        --val v1_64=VAL_V1_64 extra_64=VAL_EXTRA_64 v1_96=... extra_96=...
"""
from pathlib import Path

from prs_jax.train.config import TrainConfig, load_config_file

fields_band_lowres = load_config_file(Path(__file__).with_name("fields_band_lowres.py"))
SHIPPED = str(Path(__file__).resolve().parents[2] / "prs_jax" / "weights" / "fields.msgpack")


def get_control(data_dir: str = "") -> TrainConfig:
    # no early stop, so that both entries train the whole budget
    return fields_band_lowres.get_config(data_dir).replace(init_from=SHIPPED, patience=0)


def get_config(data_dir: str = "") -> TrainConfig:
    cfg = get_control(data_dir)
    return cfg.replace(model={**cfg.model, "dihedral_stats": True})


def sweep():
    """Entries over get_control(): the control and the one with the new inputs."""
    base = get_control().model
    return [dict(name="control"), dict(name="dihedral_stats", model={**base, "dihedral_stats": True})]
