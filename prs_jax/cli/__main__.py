"""``python -m prs_jax.cli ...`` is the ``prs`` command too."""

from prs_jax.cli.main import run

run()
