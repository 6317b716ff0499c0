"""Mesh topology (prs_jax.mesh.topology): edges and neighbourhoods with known answers, edge overflow,
edge lookup, connected components, the radix sort, and the host topology equal to the jitted one."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from prs_jax import mesh as M
from tests.support import meshes
from tests.support.mesh_analysis import JIT_MODES, analyse, run


@pytest.mark.parametrize("jit", JIT_MODES)
def test_quad_topology_and_neighbourhood(jit):
    v, f = meshes.quad()
    mesh = M.allocate(v, f)
    r = analyse(mesh, jit)
    t = r["topo"]
    edges = np.asarray(t.edges[: int(t.n_edges)])
    assert edges.tolist() == [[0, 1], [0, 2], [0, 3], [1, 2], [2, 3]]
    diag = 1
    assert np.asarray(t.edge_face_count)[diag] == 2
    assert np.asarray(t.interior_edge_mask).sum() == 1
    # face 0 = (0,1,2) runs 0->2? no: it runs 2->0, so the lo->hi face is face 1 = (0,2,3)
    assert np.asarray(t.edge_faces)[diag].tolist() == [1, 0]
    assert np.asarray(t.edge_opposite)[diag].tolist() == [3, 1]
    # neighbours: face 1 after (0->2): (2,3) then (3,0); face 0 after (2->0): (0,1) then (1,2)
    assert np.asarray(t.edge_neighbors)[diag].tolist() == [4, 2, 0, 3]
    np.testing.assert_allclose(r["dihedral"][diag], 0.0, atol=1e-6)
    # cot weight of the diagonal: both opposite angles are 90 degrees -> 0
    np.testing.assert_allclose(r["cot"][diag], 0.0, atol=1e-6)
    # boundary edge (0,1): opposite angle 45 degrees -> 0.5 * cot(45) = 0.5
    np.testing.assert_allclose(r["cot"][0], 0.5, atol=1e-6)
    assert np.asarray(t.valence)[:4].tolist() == [3, 2, 3, 2]


def test_neighbourhood_is_consistent_on_sphere():
    v, f = meshes.icosphere(2)
    mesh = M.allocate(v, f)
    t = jax.jit(M.compute_topology)(mesh)
    ne = int(t.n_edges)
    edges = np.asarray(t.edges[:ne])
    ef = np.asarray(t.edge_faces[:ne])
    nb = np.asarray(t.edge_neighbors[:ne])
    fe = np.asarray(t.face_edges)
    for e in range(ne):
        for s in range(2):
            a, b = nb[e, 2 * s], nb[e, 2 * s + 1]
            face_edges = set(fe[ef[e, s]].tolist())
            assert face_edges == {e, a, b}
        # a shares the edge's end vertex 'to' of face 0's traversal (CCW order after the edge)
        lo, hi = edges[e]
        assert hi in edges[nb[e, 0]]  # face 0 runs lo->hi, so the next edge starts at hi
        assert lo in edges[nb[e, 2]]  # face 1 runs hi->lo, so the next edge starts at lo


def test_edge_overflow_sets_error_bit():
    v, f = meshes.icosphere(2)
    mesh = M.allocate(v, f, edge_capacity=100)
    t = jax.jit(M.compute_topology)(mesh)
    assert int(t.error) & M.ERROR_EDGE_OVERFLOW
    assert int(t.n_edges) == 100
    assert t.edges.shape == (100, 2)
    ok = jax.jit(M.compute_topology)(M.allocate(v, f))
    assert int(ok.error) == 0 and int(ok.n_edges) == 480


@pytest.mark.parametrize("jit", JIT_MODES)
def test_edge_lookup(jit):
    v, f = meshes.icosphere(1)
    mesh = M.allocate(v, f)
    t = jax.jit(M.compute_topology)(mesh)
    ne = int(t.n_edges)
    e = np.asarray(t.edges[:ne])
    idx = run(M.find_edges, t.edges, t.n_edges, jnp.asarray(e[:, 1]), jnp.asarray(e[:, 0]),
              jit=jit)
    np.testing.assert_array_equal(np.asarray(idx), np.arange(ne))
    existing = {tuple(x) for x in e}
    rng = np.random.default_rng(0)
    q = rng.integers(0, len(v), size=(500, 2))
    q = q[q[:, 0] != q[:, 1]]
    got = np.asarray(run(M.edge_exists, t, jnp.asarray(q[:, 0]), jnp.asarray(q[:, 1]), jit=jit))
    want = np.array([tuple(sorted(x)) in existing for x in q])
    np.testing.assert_array_equal(got, want)


def test_connected_components():
    v1, f1 = meshes.cube()
    v2, f2 = meshes.tetrahedron()
    v = np.concatenate([v1, v2 + 5])
    f = np.concatenate([f1, f2 + len(v1)])
    mesh = M.allocate(v, f)
    t = M.compute_topology(mesh)
    labels, n = jax.jit(M.connected_components)(mesh, t)
    assert int(n) == 2
    lab = np.asarray(labels)
    assert len(set(lab[:8])) == 1 and len(set(lab[8:12])) == 1 and lab[0] != lab[8]


def test_radix_lexsort_pairs_equals_lexsort():
    # the topology's half-edge sort: stable (lo, hi) order by single-key radix passes above
    # RADIX_MIN_SIZE elements, plain lexsort below
    from prs_jax.mesh.topology import RADIX_MIN_SIZE, lexsort_pairs

    rng = np.random.default_rng(5)
    for n, vmax in ((RADIX_MIN_SIZE + 123, 40_000), (RADIX_MIN_SIZE * 2, 3), (1000, 50), (70_000, 2**20)):
        lo = rng.integers(0, vmax + 1, n).astype(np.int32)
        hi = rng.integers(0, vmax + 1, n).astype(np.int32)
        lo[: n // 3] = vmax                       # a block of sentinel ties, as padding makes
        got = np.asarray(jax.jit(lexsort_pairs, static_argnums=2)(jnp.asarray(lo), jnp.asarray(hi), vmax))
        np.testing.assert_array_equal(got, np.lexsort((hi, lo)))


def _bad_meshes():
    """Meshes that exercise every branch of the topology: closed, open, padded capacities,
    edge overflow, a fin (three faces on one edge), inconsistent orientation, a collapsed face."""
    v, f = meshes.icosphere(2)
    yield "closed", M.allocate(v, f)
    yield "padded", M.allocate(v, f, vert_capacity=400, face_capacity=700, edge_capacity=1200)
    yield "overflow", M.allocate(v, f, edge_capacity=100)
    gv, gf = meshes.grid(7, 6)
    yield "open", M.allocate(gv, gf)
    cv, cf = meshes.cube()
    fin_v = np.concatenate([cv, [[0.5, 0.5, 3.0]]])
    fin_f = np.concatenate([cf, [[cf[0, 0], cf[0, 1], len(cv)]]])       # a third face on an edge
    yield "fin", M.allocate(fin_v, fin_f)
    flipped = cf.copy()
    flipped[3] = flipped[3, ::-1]                                          # one face reversed
    yield "inconsistent", M.allocate(cv, flipped)
    collapsed = cf.copy()
    collapsed[5] = [collapsed[5, 0], collapsed[5, 0], collapsed[5, 2]]     # a repeated vertex
    yield "collapsed face", M.allocate(cv, collapsed)
    yield "one face", M.allocate(cv, cf[:1])


def test_host_topology_equals_the_jitted_one_array_for_array():
    from prs_jax.mesh.topology import compute_topology_jit, host_topology

    for name, mesh in _bad_meshes():
        want = compute_topology_jit(mesh)
        got = host_topology(mesh)
        for field in dataclasses.fields(want):
            a, b = np.asarray(getattr(want, field.name)), np.asarray(getattr(got, field.name))
            assert a.dtype == b.dtype and a.shape == b.shape, (name, field.name, a.dtype, b.dtype)
            np.testing.assert_array_equal(b, a, err_msg=f"{name}: {field.name}")
        # the same avals, so a stage compiled for one takes the other without a new program
        assert jax.tree.map(lambda x: jax.typeof(x), want) == jax.tree.map(lambda x: jax.typeof(x), got)


def test_host_topology_of_a_marching_cubes_mesh_matches_after_the_radix_sort():
    # above RADIX_MIN_SIZE half-edges the jitted sort is the radix path: same order required
    from prs_jax.mesh.topology import RADIX_MIN_SIZE, compute_topology_jit, host_topology

    v, f = meshes.grid(150, 150)
    assert 3 * len(f) >= RADIX_MIN_SIZE
    mesh = M.allocate(v, f)
    want, got = compute_topology_jit(mesh), host_topology(mesh)
    for field in dataclasses.fields(want):
        np.testing.assert_array_equal(np.asarray(getattr(got, field.name)),
                                      np.asarray(getattr(want, field.name)), err_msg=field.name)


def test_batched_host_topology_gives_each_mesh_what_it_gets_alone():
    # the patch inputs compute all patches' topology in one call: every mesh's rows (fins,
    # collapsed faces, open and overflowing meshes among them) must be its own result
    from prs_jax.mesh.topology import topology_arrays, topology_arrays_batch

    small = [(name, m) for name, m in _bad_meshes() if int(m.n_faces) <= 60]
    vc = max(int(m.n_verts) for _, m in small)
    fc = max(int(m.n_faces) for _, m in small) + 3
    ec = 30                                       # the open grid overflows, the cubes fit
    faces, counts, errors = [], [], []
    for _, m in small:
        f = np.full((fc, 3), vc, np.int32)
        n = int(m.n_faces)
        f[:n] = np.asarray(m.faces)[:n]
        faces.append(f)
        counts.append(n)
        errors.append(int(m.error))
    batch = topology_arrays_batch(np.stack(faces), counts, vc, ec, errors)
    overflowed = 0
    for i, (name, _) in enumerate(small):
        alone = topology_arrays(faces[i], counts[i], vc, ec, errors[i])
        for a, b in zip(alone, batch):
            assert np.asarray(a).dtype == b.dtype, name
            np.testing.assert_array_equal(b[i], a, err_msg=name)
        overflowed += bool(int(alone[-1]) & M.ERROR_EDGE_OVERFLOW)
    assert 0 < overflowed < len(small)
    assert any(int(batch[-1][i]) & M.ERROR_NONMANIFOLD_EDGE for i in range(len(small)))
