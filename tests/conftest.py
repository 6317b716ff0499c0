"""Shared test setup. Shared by every test module: append fixtures, do not replace this file."""

import os
import sys
import tempfile

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))  # experiments.configs
# Strict default: any NaN produced inside jax raises (tests that need NaNs switch it off).
jax.config.update("jax_debug_nans", True)
# One persistent compilation cache per pytest run, shared by the xdist workers (the controller
# makes it before it starts them, and they inherit the variable): a stage compiled by one worker
# is loaded by the other. A fresh folder each run, so the measured test time stays a cold one.
if "PYTEST_XDIST_WORKER" not in os.environ and "PRS_JAX_CACHE_DIR" not in os.environ:
    os.environ["PRS_JAX_CACHE_DIR"] = tempfile.mkdtemp(prefix="prs-jax-test-cache-")
from prs_jax.runtime import enable_compilation_cache  # noqa: E402

enable_compilation_cache()


@pytest.fixture
def keys():
    """Eight seeded PRNG keys."""
    return jax.random.split(jax.random.PRNGKey(0), 8)


@pytest.fixture
def np_rng():
    return np.random.default_rng(0)


@pytest.fixture
def rng():
    """Seeded numpy generator: tests are reproducible."""
    return np.random.default_rng(1234)


def pytest_unconfigure(config):
    """The controller removes the run's compilation cache (workers leave it alone)."""
    folder = os.environ.get("PRS_JAX_CACHE_DIR", "")
    if "PYTEST_XDIST_WORKER" not in os.environ and "prs-jax-test-cache-" in folder:
        import shutil

        shutil.rmtree(folder, ignore_errors=True)
