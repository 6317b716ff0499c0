"""Shared test setup. Shared by every test module: append fixtures, do not replace this file."""

import os
import sys

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))  # experiments.configs
# Strict default: any NaN produced inside jax raises (tests that need NaNs switch it off).
jax.config.update("jax_debug_nans", True)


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
