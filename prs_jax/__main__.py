"""``python -m prs_jax ...`` is the ``prs`` command."""

from prs_jax.cli import run

run()
