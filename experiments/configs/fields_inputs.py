"""Inputs and graph of the fields prior at low resolution: does the near-band head
separate better at 64 voxels with mesh-curvature inputs, without normals, or with another k?

The base is the shipped prior's network and losses (fields_band: joint DGCNN + band head,
positions and normals, k = 16), trained from scratch. The entries change one thing each:

    python experiments/sweep.py experiments/configs/fields_inputs.py --data DATA_LOW \
        --workdir RUNS/sweep_inputs --steps 2500 --val v1_64=VAL_V1_64 extra_64=VAL_EXTRA_64

DATA_LOW is the 48-80 voxel fine-tuning folder of the shipped prior (``prs data make --split
train --shapes 300 --seed 5 --families all --resolution 48 80 --max-patches 16 --stages raw``);
the --val folders are the validation shapes made at 64 voxels (experiments/results/
priors_by_resolution.md has their commands). All entries share the seed, the data order and the
budget, so the table compares them at equal cost.
"""
from pathlib import Path

from prs_jax.train.config import TrainConfig, load_config_file

fields_band = load_config_file(Path(__file__).with_name("fields_band.py"))


def get_config(data_dir: str = "") -> TrainConfig:
    # eval every 500 steps, so that best-validation params exist at a sweep's small budget;
    # no early stop: every entry runs the whole budget
    return fields_band.get_config(data_dir).replace(eval_every=500, eval_batches=32, patience=0,
                                                    checkpoint_every=250)


def sweep():
    base = get_config().model
    return [dict(name="base"),
            dict(name="dihedral_stats", model={**base, "dihedral_stats": True}),
            dict(name="positions_only", model={**base, "use_normals": False}),
            dict(name="k8", model={**base, "k": 8}),
            dict(name="k32", model={**base, "k": 32})]
