"""Training configuration: :class:`prs_jax.nn.config.TrainConfig` (it lives in ``nn`` because the
model card of shipped weights stores it, and inference must read it without the trainer)."""

from prs_jax.nn.config import TrainConfig

__all__ = ["TrainConfig"]
