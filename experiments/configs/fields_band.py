"""The v4 fields prior: fields_cpu's joint DGCNN plus the near-feature band head, from scratch,
on every shape family (docs/decisions/band-head.md).

    prs data make --split train --shapes 700 --seed 2 --families all --resolution 48 192 \
        --max-patches 16 --workers 2 --out DATA_V4
    prs train --config experiments/configs/fields_band.py --data DATA_V2 DATA_EXTRA DATA_V4 \
        --workdir RUN --export W

The band head is a per-vertex logit of P(d <= 2λ), trained by plain BCE (weight 1, next to the
log-L2 distance and direction losses), so its probability stays calibrated; the operating
threshold is picked afterwards on held-out shapes (experiments/finish_priors.py writes it into the
card as ``band_threshold``). Same network and budget as the v2 prior (8000 steps of batch 8,
~1 h on 2 CPU cores), so the two compare at equal cost.
"""
from pathlib import Path

from prs_jax.train.config import TrainConfig, load_config_file

fields_cpu = load_config_file(Path(__file__).with_name("fields_cpu.py"))


def get_config(data_dir: str = "") -> TrainConfig:
    return fields_cpu.get_config(data_dir).replace(band_weight=1.0, num_steps=8000, eval_every=1000,
                                                   eval_batches=32, checkpoint_every=250)


def sweep():
    """Band-head ablations (heads and losses), as overrides of get_config()."""
    return [dict(name="no_band_head", band_weight=0.0),
            dict(name="band_bce", band_weight=1.0),
            dict(name="band_bce_pos3", band_weight=1.0, band_pos_weight=3.0),
            dict(name="band_bce_w0.3", band_weight=0.3)]
