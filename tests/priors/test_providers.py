"""Field providers (prs_jax.priors.providers): the remesh seed reaches the learned provider's patch
covering, and the card's band calibration maps the probability without changing a decision."""

import numpy as np

from prs_jax.coarse import make_coarse
from prs_jax.priors.providers import OracleProvider
from prs_jax.remesh.pipeline import RemeshConfig
from prs_jax.shapes import generate_shape, split_seed


def test_remesh_seed_reaches_the_learned_patch_covering():
    """`prs remesh --seed` is real: RemeshConfig.seed seeds the learned provider's patch seeds."""
    from prs_jax.patches import poisson_disk_seeds
    from prs_jax.priors.providers import LearnedProvider

    base = LearnedProvider([], None)
    other = base.for_config(RemeshConfig(seed=7, snap_threshold=1.5))
    assert other.inference.seed == 7 and other.snap_band == 1.5 and other is not base
    assert base.inference.seed == 0 and base.snap_band == 2.0
    oracle = OracleProvider(*[np.zeros((3, 3)), np.array([[0, 1, 2]]), np.zeros((0, 2), int)])
    assert oracle.for_config(RemeshConfig(seed=7)) is oracle   # deterministic: unchanged
    pts = np.random.default_rng(0).uniform(size=(400, 3))
    a = poisson_disk_seeds(pts, 0.1, seed=base.inference.seed)
    b = poisson_disk_seeds(pts, 0.1, seed=other.inference.seed)
    assert not np.array_equal(np.sort(a), np.sort(b))


def test_the_card_band_calibration_maps_the_probability_and_changes_no_decision():
    """The shipped card's monotone map calibrates FeatureFields.band_probability; the snap fields
    (which threshold the head's own probability) are bit for bit those without the map."""
    import copy

    from prs_jax.priors import load_priors_dir
    from prs_jax.priors.providers import LearnedProvider
    from prs_jax.priors.weights import apply_map, card_map

    fields, flip = load_priors_dir("default")
    cal = card_map(fields, "band_calibration")
    assert cal is not None
    x, y = cal
    assert np.all(np.diff(x) > 0) and np.all(np.diff(y) >= 0) and 0 <= y[0] and y[-1] <= 1
    grid = np.linspace(0, 1, 101)
    assert np.all(np.diff(apply_map(grid, cal)) >= 0)
    np.testing.assert_array_equal(apply_map(grid, None), grid)
    c = make_coarse(generate_shape(split_seed("val", 2)), seed=0, resolution=40, collapse_fraction=None)
    with_map = LearnedProvider(fields, flip)
    without = copy.copy(with_map)
    without.band_calibration = None
    a = with_map.fields(c.mc_verts, c.mc_faces, c.voxel_size)
    b = without.fields(c.mc_verts, c.mc_faces, c.voxel_size)
    np.testing.assert_array_equal(a.distance, b.distance)
    np.testing.assert_array_equal(a.direction, b.direction)
    np.testing.assert_allclose(a.band_probability, np.clip(apply_map(b.band_probability, cal), 0, 1), atol=1e-6)
    assert np.abs(a.band_probability - b.band_probability).max() > 0.05
    # the saved learned distance is the network's fused output, not the band-gated one
    from prs_jax.priors.inference import predict_fields

    raw = predict_fields(fields, c.mc_verts, c.mc_faces, c.voxel_size, with_map.inference)
    np.testing.assert_allclose(a.learned_distance, raw["distance"], atol=1e-6)
    assert a.learned_distance.min() < 2.0       # some vertices are predicted near a feature
