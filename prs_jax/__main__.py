"""``python -m prs_jax ...`` is the ``prs`` command."""

import sys

from prs_jax.cli import main

sys.exit(main())
