"""Experiment configs as code: each module has get_config() -> TrainConfig and sweep()."""
