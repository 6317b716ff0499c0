"""Fine-tune the shipped fields prior (v2) on its data plus the five newer shape families.

    prs data make --split train --shapes 200 --seed 1 --families extra --resolution 48 192 \
        --max-patches 48 --out DATA_EXTRA
    prs train --config experiments/configs/fields_finetune.py --data DATA_V2 DATA_EXTRA \
        --init prs_jax/weights/fields.msgpack --workdir RUN --export W

The model is fields_cpu's (it must be, to start from the shipped weights); the learning rate is
lower (3e-4 instead of 1e-3, the usual fine-tuning choice) and the budget shorter (3000 steps of
batch 8, ~15-25 min on 2 CPU cores).
"""
from pathlib import Path

from prs_jax.train.config import TrainConfig, load_config_file

fields_cpu = load_config_file(Path(__file__).with_name("fields_cpu.py"))


# the fine-tuning recipe (fields_band_lowres.py applies it to the band model too)
FINETUNE = dict(learning_rate=3e-4, decay_steps=1000, decay_rate=0.8, num_steps=3000, eval_every=500,
                eval_batches=32, checkpoint_every=250, patience=3)


def get_config(data_dir: str = "") -> TrainConfig:
    return fields_cpu.get_config(data_dir).replace(**FINETUNE)
