"""PaddedMesh (prs_jax.mesh.padded): padding changes no result, capacity buckets, overflow bits,
bounded recompilation."""

import jax
import numpy as np
import pytest

from prs_jax import mesh as M
from tests.support import meshes
from tests.support.mesh_analysis import analyse


def _compare_padded(v, f, jit):
    small = M.allocate(v, f)
    big = M.allocate(v, f, vert_capacity=len(v) + 37, face_capacity=len(f) + 53,
                     edge_capacity=small.edge_capacity + 71)
    # garbage in padded vertex slots must not influence real ones
    big = big.replace(verts=big.verts.at[len(v):].set(1e3))
    a, b = analyse(small, jit), analyse(big, jit)
    ne, nf, nv = int(a["topo"].n_edges), len(f), len(v)
    assert int(b["topo"].n_edges) == ne
    for key in ("edges", "edge_face_count"):
        np.testing.assert_array_equal(np.asarray(getattr(a["topo"], key))[:ne],
                                      np.asarray(getattr(b["topo"], key))[:ne])
    oa = np.asarray(a["topo"].edge_opposite[:ne])
    ob = np.asarray(b["topo"].edge_opposite[:ne])
    np.testing.assert_array_equal(np.where(oa == small.vert_capacity, -1, oa),
                                  np.where(ob == big.vert_capacity, -1, ob))
    # face ids agree, sentinels differ only by capacity
    fa = np.asarray(a["topo"].edge_faces[:ne])
    fb = np.asarray(b["topo"].edge_faces[:ne])
    np.testing.assert_array_equal(np.where(fa == small.face_capacity, -1, fa),
                                  np.where(fb == big.face_capacity, -1, fb))
    np.testing.assert_array_equal(np.asarray(a["topo"].valence[:nv]),
                                  np.asarray(b["topo"].valence[:nv]))
    for key, n in (("normals", nf), ("areas", nf), ("angles", nf), ("vnormals", nv),
                   ("dihedral", ne), ("cot", ne), ("lengths", ne)):
        np.testing.assert_allclose(np.asarray(a[key])[:n], np.asarray(b[key])[:n], atol=1e-6)
    # padded slots are inert
    assert np.all(np.asarray(b["areas"])[nf:] == 0)
    assert np.all(np.asarray(b["vnormals"])[nv:] == 0)
    assert np.all(np.asarray(b["topo"].edges)[ne:] == big.vert_capacity)
    assert np.all(np.asarray(b["topo"].valence)[nv:] == 0)
    assert a["report"].summary() == b["report"].summary()


@pytest.mark.parametrize("which", ["quad", "cube", "icosphere", "grid"])
def test_padding_invariance(which):
    v, f = getattr(meshes, which)()
    _compare_padded(v, f, jit=True)


# Op by op (no jit) only on the tiny meshes: the same code paths, a tenth of the time
# (the icosphere and grid ran 70 s each without jit).
@pytest.mark.parametrize("which", ["quad", "cube"])
def test_padding_invariance_without_jit(which):
    v, f = getattr(meshes, which)()
    _compare_padded(v, f, jit=False)


def test_bucket_capacity_fits_and_is_coarse():
    sizes = [1, 16, 17, 100, 1000, 4097, 123457]
    for n in sizes:
        c = M.bucket_capacity(n)
        assert c >= n and c <= max(16, int(n * 1.5) + 1)
    buckets = {M.bucket_capacity(n) for n in range(1025, 2049)}
    assert len(buckets) == 2
    with pytest.raises(M.MeshError):
        M.bucket_capacity(1 << 30)


def test_allocate_overflow_sets_error_bit_and_stays_in_bounds():
    v, f = meshes.icosphere(2)
    mesh = M.allocate(v, f, face_capacity=100)
    assert int(mesh.error) & M.ERROR_FACE_OVERFLOW
    assert bool(mesh.did_overflow)
    assert mesh.faces.shape == (100, 3) and int(mesh.n_faces) == 100
    small_v = M.allocate(v, f, vert_capacity=50)
    assert int(small_v.error) & M.ERROR_VERT_OVERFLOW
    assert int(np.asarray(small_v.faces).max()) <= 50      # sentinel, never out of bounds


def test_allocate_picks_a_bucket_that_fits():
    v, f = meshes.icosphere(3)
    mesh = M.allocate(v, f)
    assert mesh.vert_capacity >= len(v) and mesh.face_capacity >= len(f)
    assert int(mesh.error) == 0
    t = jax.jit(M.compute_topology)(mesh)
    assert int(t.error) == 0


def test_recompilation_is_bounded():
    traces = []

    @jax.jit
    def topo(m):
        traces.append(1)
        return M.compute_topology(m)

    # 20 meshes whose face counts spread over a factor of 4 (a typical patch dataset)
    rng = np.random.default_rng(0)
    for i in range(20):
        n = int(rng.integers(12, 24))
        m = int(rng.integers(12, 24))
        v, f = meshes.grid(int(n), int(m))
        out = topo(M.allocate(v, f))
        assert int(out.n_edges) == (n - 1) * m + n * (m - 1) + (n - 1) * (m - 1)
    assert len(traces) <= 5, f"traced {len(traces)} times for 20 meshes"
