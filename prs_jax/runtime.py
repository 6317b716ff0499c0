"""Process-wide JAX settings shared by the command line, tests and scripts.

:func:`enable_compilation_cache` turns on JAX's persistent compilation cache, so a second
``prs`` call (or a second test worker) loads compiled stages from disk instead of recompiling
them. The folder is ``$PRS_JAX_CACHE_DIR``, else ``$XDG_CACHE_HOME/prs_jax/jax`` (by default
``~/.cache/prs_jax/jax``); ``PRS_JAX_CACHE_DIR=off`` disables it.
"""

from __future__ import annotations

import os
from pathlib import Path

# Cache every compilation that takes longer than this (JAX's default, 1 s, misses most stages).
MIN_COMPILE_SECONDS_TO_CACHE = 0.1


def compilation_cache_dir() -> Path | None:
    """The folder the cache uses, or None when disabled by ``PRS_JAX_CACHE_DIR=off``."""
    env = os.environ.get("PRS_JAX_CACHE_DIR")
    if env is not None:
        return None if env.strip().lower() in ("off", "0", "none", "") else Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "prs_jax" / "jax"


def enable_compilation_cache() -> Path | None:
    """Point JAX's persistent compilation cache at :func:`compilation_cache_dir`.

    Returns the folder, or None when disabled or not writable (then JAX compiles as usual).
    Call before the first compilation.
    """
    import jax  # lazy: `prs --help` must not pay for importing jax

    folder = compilation_cache_dir()
    if folder is None:
        return None
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    if not os.access(folder, os.W_OK):
        return None
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_SECONDS_TO_CACHE)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    # No size cap: JAX's LRU eviction (active when the filelock package is importable, which Ray
    # brings in) races between processes sharing the folder (batch --jobs N, test workers) and
    # warns "Error writing persistent compilation cache entry ... FileNotFoundError ...-atime".
    # The cache stays unbounded (a few hundred MB here); delete the folder to reclaim it.
    return folder
