"""experiments/fit_patch_calibration.py: the distance map it fits undoes a known bias."""

from pathlib import Path

import numpy as np


def test_fit_distance_map_undoes_a_known_bias():
    """The PAV map of E[d | d̂] recovers d̂ - 0.2 from noisy estimates biased by +0.2λ, and is monotone."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "fit_patch_calibration", Path(__file__).resolve().parents[2] / "experiments" / "fit_patch_calibration.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    rng = np.random.default_rng(0)
    d = rng.uniform(0.0, 4.0, 200_000)
    dhat = d + 0.2 + rng.normal(0, 0.01, d.shape)
    x, y = mod.fit_distance_map(dhat, d)
    assert x[0] == 0 and np.all(np.diff(x) > 0) and np.all(np.diff(y) >= 0) and y.min() >= 0
    grid = np.linspace(0.5, 4.0, 50)
    np.testing.assert_allclose(np.interp(grid, x, y), grid - 0.2, atol=0.03)
    m = mod.distance_measures(np.interp(dhat, x, y), d)
    assert m["recall"] > 0.98 > mod.distance_measures(dhat, d)["recall"]
