"""The ``prs`` command line (:mod:`prs_jax.cli.main`), one module per family of subcommands:
``remesh`` (with ``single`` for one file and ``batch`` for many), ``mc``, ``evaluate``, ``bench``
(and ``prs demo``), ``data``, ``train`` (and ``prs eval-priors``); ``common`` holds what they share
and ``errors`` the exit codes."""

from prs_jax.cli.errors import EXIT_BAD_INPUT, EXIT_INTERNAL, EXIT_INTERRUPTED, CLIError
from prs_jax.cli.main import build_parser, main, run

__all__ = ["main", "run", "build_parser", "CLIError", "EXIT_BAD_INPUT", "EXIT_INTERNAL", "EXIT_INTERRUPTED"]
