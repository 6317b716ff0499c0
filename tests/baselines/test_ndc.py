"""NDC (Neural Dual Contouring) in JAX: the network against a numpy reference, the block tiling
against one full-grid pass, weight errors, and known answers with the published weights (a
plane, a box) when ../shared/data/peers/ndc is present."""

import numpy as np
import pytest

from prs_jax.baselines import ndc
from prs_jax.baselines.dual_contouring import quads_to_triangles, sign_change_quads
from prs_jax.coarse import random_rotation, signed_distance_grid
from prs_jax.mesh import allocate, check_invariants
from prs_jax.shapes.procedural import box_shape


def _random_raw(rng, scale=0.15) -> dict:
    return {k: (scale * rng.standard_normal(shape)).astype(np.float32)
            for k, shape in ndc._expected_shapes().items()}


def _params_from_raw(tmp_path, raw) -> dict:
    path = tmp_path / "w.npz"
    np.savez(path, **raw)
    return ndc.load_ndc_params(path)


def _lrelu(x):
    return np.where(x >= 0, x, 0.01 * x)


def _reference_forward(raw, x):
    """Slow, obvious numpy forward pass in PyTorch layout (NCDHW, OIDHW), one block."""
    h = x[None].astype(np.float64)  # [C=1, D, H, W]

    def conv(h, w, b):
        k = w.shape[2]
        d, hh, ww = (s - k + 1 for s in h.shape[1:])
        out = np.zeros((w.shape[0], d, hh, ww))
        for i in range(k):
            for j in range(k):
                for m in range(k):
                    window = h[:, i:i + d, j:j + hh, m:m + ww]
                    out += np.einsum("oc,cdhw->odhw", w[:, :, i, j, m], window)
        return out + b[:, None, None, None]

    def layer(name):
        return raw[f"{name}.weight"], raw[f"{name}.bias"]

    for name, kind in ndc._LAYERS:
        if kind == "res":
            t = _lrelu(conv(h, *layer(f"{name}.conv_1")))
            h = _lrelu(h + conv(t, *layer(f"{name}.conv_2")))
        elif kind == "out":
            h = conv(h, *layer(name))
        else:
            h = _lrelu(conv(h, *layer(name)))
    return np.moveaxis(h, 0, -1)  # [D-6, H-6, W-6, 3]


def test_network_matches_numpy_reference(tmp_path, rng):
    raw = _random_raw(rng)
    params = _params_from_raw(tmp_path, raw)
    x = rng.uniform(-2, 2, size=(9, 8, 10)).astype(np.float32)
    got = np.asarray(ndc.ndc_network(params, x[None]))[0]
    want = _reference_forward(raw, x)
    assert got.shape == (3, 2, 4, 3)
    np.testing.assert_allclose(got, want, rtol=2e-4, atol=2e-5)


def test_blocks_equal_one_full_pass(tmp_path, rng):
    """Tiling into blocks with a halo (and skipping none) gives the full-grid answer."""
    params = _params_from_raw(tmp_path, _random_raw(rng))
    grid = rng.uniform(-3, 3, size=(11, 9, 13))
    full = np.clip(np.asarray(ndc.ndc_network(params, ndc.network_input(grid, 1.0)[None]))[0],
                   0, 1)[:-1, :-1, :-1]
    for block, batch in ((4, 3), (5, 1)):
        tiled = ndc.ndc_cell_offsets(grid, 1.0, params=params, block=block, batch=batch)
        np.testing.assert_allclose(tiled, full, atol=5e-4)  # float32 sums in another order
    # only requested cells' blocks run; the others are left at zero
    some = ndc.ndc_cell_offsets(grid, 1.0, params=params, block=4, cells=np.array([[0, 0, 0]]))
    np.testing.assert_allclose(some[:4, :4, :4], full[:4, :4, :4], atol=5e-4)
    assert not some[4:].any() and not some[:, 4:].any()


def test_constant_input_gives_constant_offsets(tmp_path, rng):
    """The network is translation invariant: a constant SDF gives one offset everywhere."""
    params = _params_from_raw(tmp_path, _random_raw(rng))
    off = ndc.ndc_cell_offsets(np.full((9, 9, 9), 0.7), 1.0, params=params, block=4)
    np.testing.assert_allclose(off, np.broadcast_to(off[0, 0, 0], off.shape), atol=1e-6)


def test_weight_errors(tmp_path, rng, monkeypatch):
    missing = tmp_path / "none.npz"
    with pytest.raises(ndc.NDCWeightsError, match="cannot read"):
        ndc.load_ndc_params(missing)
    corrupt = tmp_path / "corrupt.npz"
    corrupt.write_bytes(b"not a zip")
    with pytest.raises(ndc.NDCWeightsError, match="cannot read"):
        ndc.load_ndc_params(corrupt)
    raw = _random_raw(rng)
    raw["conv_1.weight"] = raw["conv_1.weight"][:, :, :1]
    bad = tmp_path / "bad.npz"
    np.savez(bad, **raw)
    with pytest.raises(ndc.NDCWeightsError, match="conv_1.weight has shape"):
        ndc.load_ndc_params(bad)
    raw = _random_raw(rng)
    del raw["res_4.conv_2.bias"]
    np.savez(bad, **raw)
    with pytest.raises(ndc.NDCWeightsError, match="lack res_4.conv_2.bias"):
        ndc.load_ndc_params(bad)
    monkeypatch.setenv("PRS_NDC_WEIGHTS", str(missing))
    with pytest.raises(ndc.NDCWeightsError, match="PRS_NDC_WEIGHTS"):
        ndc.find_ndc_weights()


def test_extraction_closed_outward_with_cell_centres():
    """The dual quads of a box's signs, with every vertex at its cell centre: closed, manifold,
    genus 0, outward."""
    s = box_shape((1.0, 0.8, 0.6))
    lam = 1 / 12
    grid, _ = signed_distance_grid(s.verts, s.faces, lam, band=3 * lam)
    q = sign_change_quads(grid < 0)
    assert q["complete"].all()  # the grid has a margin around the shape
    cells = np.unique(q["cells"].reshape(-1, 3), axis=0)
    n_cells = np.asarray(grid.shape) - 1
    lin = np.ravel_multi_index(tuple(cells.T), tuple(n_cells))
    x = cells + 0.5
    f = quads_to_triangles(q, lin, x, n_cells)
    rep = check_invariants(allocate(x, f)).summary()
    assert rep["valid"] and rep["boundary_edges"] == 0 and rep["euler_characteristic"] == 2
    a, b, c = x[f[:, 0]], x[f[:, 1]], x[f[:, 2]]
    assert np.einsum("ij,ij->i", a, np.cross(b, c)).sum() > 0
    with pytest.raises(ValueError, match="no vertex"):
        quads_to_triangles(q, lin[1:], x[1:], n_cells)


@pytest.fixture(scope="module")
def published_params():
    try:
        return ndc.load_ndc_params()
    except ndc.NDCWeightsError as exc:
        pytest.skip(f"NDC weights absent: {exc}")


def test_published_weights_plane(published_params):
    """A tilted plane's exact SDF: NDC's vertices lie on the plane (median 0.02, max 0.1 voxel)."""
    n = np.array([0.3, -0.5, 0.81])
    n /= np.linalg.norm(n)
    idx = np.stack(np.meshgrid(*[np.arange(20)] * 3, indexing="ij"), -1).astype(float)
    grid = (idx - 9.7) @ n  # voxel units, λ = 1
    v, f = ndc.neural_dual_contouring(grid, np.zeros(3), 1.0, params=published_params)
    assert len(f) > 500
    dist = np.abs((v - 9.7) @ n)
    assert np.median(dist) < 0.02 and dist.max() < 0.1, (np.median(dist), dist.max())


def test_published_weights_rotated_box(published_params):
    """A rotated box at 16 voxels: closed, outward, volume within 3%, vertices on the surface,
    and sharper near the edges than dual contouring's QEF."""
    from prs_jax.baselines import dual_contouring
    from prs_jax.metrics import surface_measures

    s = box_shape((1.0, 0.8, 0.6))
    v0 = s.verts @ random_rotation(5).T
    lam = 1 / 16
    grid, origin = signed_distance_grid(v0, s.faces, lam, band=3 * lam)
    v, f = ndc.neural_dual_contouring(grid, origin, lam, params=published_params)
    rep = check_invariants(allocate(v, f)).summary()
    assert rep["boundary_edges"] == 0, rep
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    volume = float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6)
    assert volume == pytest.approx(0.48, rel=0.03)
    m = surface_measures(v, f, v0, s.faces, s.feature_edges, lam, n_samples=20_000)
    d = surface_measures(*dual_contouring(grid, origin, lam), v0, s.faces, s.feature_edges, lam,
                         n_samples=20_000)
    assert m["F_2l"] > 80 and m["F_2l"] > d["F_2l"], (m["F_2l"], d["F_2l"])
