"""Mesh core: PaddedMesh, topology, geometry, invariants, against known answers and references."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from prs_jax import mesh as M
from tests import meshes
from tests.shared_data import require_shared_data, shared_mesh_paths

JIT_MODES = [pytest.param(True, id="jit"), pytest.param(False, id="nojit")]


def run(fn, *args, jit=True, **kw):
    if jit:
        return jax.jit(fn, static_argnames=tuple(kw))(*args, **kw)
    with jax.disable_jit():
        return fn(*args, **kw)


def analyse(mesh, jit=True):
    def f(m):
        t = M.compute_topology(m)
        return dict(topo=t, normals=M.face_normals(m), areas=M.face_areas(m),
                    vnormals=M.vertex_normals(m), angles=M.corner_angles(m),
                    dihedral=M.dihedral_angles(m, t), cot=M.cotangent_weights(m, t),
                    lengths=M.edge_lengths(m, t), report=M.check_invariants(m, t))
    return run(f, mesh, jit=jit)


def signed_volume(v, f):
    p = v[f]
    return np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6


# ----------------------------------------------------------------------------- known answers
@pytest.mark.parametrize("jit", JIT_MODES)
def test_single_triangle(jit):
    v, f = meshes.triangle()
    r = analyse(M.allocate(v, f), jit)
    t = r["topo"]
    assert int(t.n_edges) == 3
    assert np.asarray(t.boundary_edge_mask).sum() == 3
    np.testing.assert_allclose(r["areas"][0], 0.5, rtol=1e-6)
    np.testing.assert_allclose(r["normals"][0], [0, 0, 1], atol=1e-6)
    np.testing.assert_allclose(np.sort(np.asarray(r["angles"][0])),
                               np.sort([np.pi / 2, np.pi / 4, np.pi / 4]), atol=1e-6)
    s = r["report"].summary()
    assert s["euler_characteristic"] == 1 and s["valid"]
    # boundary edges have one neighbour pair only
    nb = np.asarray(t.edge_neighbors[:3])
    assert np.all(nb[:, 2:] == t.edge_capacity)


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


@pytest.mark.parametrize("jit", JIT_MODES)
def test_tetrahedron(jit):
    v, f = meshes.tetrahedron()
    assert signed_volume(v, f) > 0
    r = analyse(M.allocate(v, f), jit)
    t = r["topo"]
    assert int(t.n_edges) == 6
    assert np.asarray(t.interior_edge_mask).sum() == 6
    assert np.all(np.asarray(t.valence)[:4] == 3)
    # angle between normals of a regular tetrahedron: pi - arccos(1/3)
    np.testing.assert_allclose(r["dihedral"][:6], np.pi - np.arccos(1 / 3), atol=1e-5)
    s = r["report"].summary()
    assert s["valid"] and s["euler_characteristic"] == 2 and s["boundary_edges"] == 0


@pytest.mark.parametrize("jit", JIT_MODES)
def test_cube(jit):
    v, f = meshes.cube()
    assert signed_volume(v, f) > 0
    mesh = M.allocate(v, f)
    r = analyse(mesh, jit)
    t = r["topo"]
    assert int(t.n_edges) == 18
    sharp = run(lambda m: M.sharp_edges(m, M.compute_topology(m)), mesh, jit=jit)
    assert int(np.asarray(sharp).sum()) == 12
    d = np.asarray(r["dihedral"][:18])
    assert np.isclose(d, np.pi / 2, atol=1e-5).sum() == 12
    assert np.isclose(d, 0, atol=1e-5).sum() == 6
    s = r["report"].summary()
    assert s["valid"] and s["euler_characteristic"] == 2
    # outward normals: the face normal points away from the cube centre
    centroids = v[f].mean(1) - 0.5
    dots = np.einsum("ij,ij->i", np.asarray(r["normals"][:12]), centroids)
    assert np.all(dots > 0)
    # signed dihedral: all cube edges are convex (positive)
    sd = run(lambda m: M.dihedral_angles(m, M.compute_topology(m), signed=True), mesh, jit=jit)
    assert np.all(np.asarray(sd)[:18] >= -1e-6)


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


# ----------------------------------------------------------------------- references (trimesh/igl)
def _reference_check(v, f):
    import igl
    import trimesh

    tm = trimesh.Trimesh(v, f, process=False)
    mesh = M.allocate(v, f)
    r = analyse(mesh, jit=True)
    t = r["topo"]
    ne = int(t.n_edges)
    ours = np.asarray(t.edges[:ne])
    ref = np.unique(np.sort(tm.edges, axis=1), axis=0)
    np.testing.assert_array_equal(ours, ref)
    nf = len(f)
    np.testing.assert_allclose(np.asarray(r["areas"][:nf]), tm.area_faces, rtol=1e-4, atol=1e-9)
    # f32 normals/angles of needle faces are ill conditioned: compare well-shaped faces only
    longest = np.max(np.linalg.norm(v[f] - v[f][:, [1, 2, 0]], axis=2), axis=1)
    good = tm.area_faces > 1e-3 * longest ** 2
    np.testing.assert_allclose(np.asarray(r["normals"][:nf])[good], tm.face_normals[good],
                               atol=2e-4)
    # igl reference for corner angles and the cotangent matrix
    ang = igl.internal_angles(v, f)
    np.testing.assert_allclose(np.asarray(r["angles"][:nf])[good], ang[good], atol=2e-4)
    L = igl.cotmatrix(v, f).tocoo()
    Ld = {(min(i, j), max(i, j)): w for i, j, w in zip(L.row, L.col, L.data) if i < j}
    cot = np.asarray(r["cot"][:ne])
    ref_cot = np.array([Ld.get((a, b), 0.0) for a, b in ours])
    # compare only edges whose faces are well shaped (cot of a needle is ill conditioned in f32)
    np.testing.assert_allclose(cot, ref_cot, rtol=2e-3, atol=2e-3 * np.abs(ref_cot).max())
    # dihedral angles vs trimesh face adjacency angles
    adj = np.sort(tm.face_adjacency_edges, axis=1)
    lookup = {tuple(e): i for i, e in enumerate(ours)}
    idx = np.array([lookup[tuple(e)] for e in adj])
    ok = good[tm.face_adjacency].all(1)
    np.testing.assert_allclose(np.asarray(r["dihedral"])[idx][ok], tm.face_adjacency_angles[ok],
                               atol=2e-3)
    # vertex normals: area weighted like igl's PER_VERTEX_NORMALS_WEIGHTING_TYPE_AREA
    vn_ref = igl.per_vertex_normals(v, f, igl.PER_VERTEX_NORMALS_WEIGHTING_TYPE_AREA)
    vn = np.asarray(r["vnormals"][: len(v)])
    finite = np.isfinite(vn_ref).all(1) & (np.linalg.norm(vn_ref, axis=1) > 0.5)
    np.testing.assert_allclose(vn[finite], vn_ref[finite], atol=2e-3)
    # topology summary vs trimesh
    s = r["report"].summary()
    ref_boundary = trimesh.grouping.group_rows(np.sort(tm.edges, axis=1), require_count=1)
    assert s["boundary_edges"] == len(ref_boundary)
    assert (s["boundary_edges"] == 0 and s["nonmanifold_edges"] == 0) == tm.is_watertight
    assert (s["inconsistent_edges"] == 0) == tm.is_winding_consistent or not tm.is_watertight


@pytest.mark.parametrize("which", ["tetrahedron", "cube", "icosphere", "grid"])
def test_against_reference_on_synthetic(which):
    v, f = getattr(meshes, which)()
    _reference_check(v, f)


@pytest.mark.parametrize("path", shared_mesh_paths() or [None],
                         ids=lambda p: p.name if p else "absent")
def test_against_reference_on_real_meshes(path):
    if path is None:
        require_shared_data()
    v, f = M.load_mesh(path)
    _reference_check(v, f)


# ----------------------------------------------------------------------- padding invariance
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


# ----------------------------------------------------------------------- overflow and buckets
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


def test_edge_overflow_sets_error_bit():
    v, f = meshes.icosphere(2)
    mesh = M.allocate(v, f, edge_capacity=100)
    t = jax.jit(M.compute_topology)(mesh)
    assert int(t.error) & M.ERROR_EDGE_OVERFLOW
    assert int(t.n_edges) == 100
    assert t.edges.shape == (100, 2)
    ok = jax.jit(M.compute_topology)(M.allocate(v, f))
    assert int(ok.error) == 0 and int(ok.n_edges) == 480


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


# ----------------------------------------------------------------------- edge lookup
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


# ----------------------------------------------------------------------- invariants
def test_invariants_detect_each_violation():
    v, f = meshes.cube()
    base = M.check_invariants(M.allocate(v, f)).summary()
    assert base["valid"]

    flipped = f.copy()
    flipped[0] = flipped[0, ::-1]
    s = M.check_invariants(M.allocate(v, flipped)).summary()
    assert not s["valid"] and s["inconsistent_edges"] == 3

    dup = np.concatenate([f, f[:1, [1, 2, 0]]])
    s = M.check_invariants(M.allocate(v, dup)).summary()
    assert not s["valid"] and s["duplicate_faces"] == 2 and s["nonmanifold_edges"] == 3

    degenerate = np.concatenate([f, [[0, 0, 1]]])
    s = M.check_invariants(M.allocate(v, degenerate)).summary()
    assert not s["valid"] and s["degenerate_faces"] == 1

    vv = np.concatenate([v, [[0.5, 0.5, -1.0]]])
    fin = np.concatenate([f, [[0, 2, 8]]])             # third face on edge (0, 2)
    s = M.check_invariants(M.allocate(vv, fin)).summary()
    assert not s["valid"] and s["nonmanifold_edges"] >= 1

    open_f = f[1:]
    s = M.check_invariants(M.allocate(v, open_f)).summary()
    assert s["valid"] and s["boundary_edges"] == 3 and s["euler_characteristic"] == 1

    # minimum angle bound flags needles
    needle = np.array([[0, 0, 0], [1, 0, 0], [0.5, 1e-3, 0]], float)
    s = M.check_invariants(M.allocate(needle, [[0, 1, 2]]), min_angle_deg=1.0).summary()
    assert s["degenerate_faces"] == 1
    s = M.check_invariants(M.allocate(needle, [[0, 1, 2]]), min_angle_deg=0.0).summary()
    assert s["degenerate_faces"] == 0


def test_gradients_are_finite_on_degenerate_faces():
    v = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]], float)
    f = np.array([[0, 1, 2]])
    mesh = M.allocate(v, f)

    def loss(verts):
        m = mesh.replace(verts=verts)
        return M.face_normals(m).sum() + M.corner_angles(m).sum() + M.face_areas(m).sum()

    g = jax.grad(loss)(mesh.verts)   # jax_debug_nans is on: a NaN anywhere would raise
    assert np.all(np.isfinite(np.asarray(g)))


# ----------------------------------------------------------------------- io
def test_load_merges_binary_stl_soup(tmp_path):
    import trimesh

    v, f = meshes.cube()
    soup = trimesh.Trimesh(v[f].reshape(-1, 3), np.arange(36).reshape(12, 3), process=False)
    p = tmp_path / "soup.stl"
    soup.export(p)
    lv, lf = M.load_mesh(p)
    assert len(lv) == 8 and len(lf) == 12


def _edge_face_counts(faces):
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    return np.unique(e, axis=0, return_counts=True)[1]


def test_load_keeps_coincident_vertices_of_an_indexed_mesh_apart_when_welding_pinches(tmp_path):
    """Two closed cubes touching along an edge, as marching cubes makes where the SDF is exactly
    0 at grid corners: indexed (PLY) they stay two manifold sheets; as a soup (STL) the copies
    are welded, and the shared edge then has four faces (refused downstream as non-manifold)."""
    import trimesh

    v, f = meshes.cube()
    v = np.asarray(v, np.float64)
    v = (v - v.min(0)) / np.ptp(v, 0)                        # unit cube at the origin
    two_v = np.concatenate([v, v + [1.0, 1.0, 0.0]])         # they share the edge x = y = 1
    two_f = np.concatenate([f, np.asarray(f) + len(v)])
    indexed = tmp_path / "two.ply"
    trimesh.Trimesh(two_v, two_f, process=False).export(indexed)
    lv, lf = M.load_mesh(indexed)
    assert len(lv) == 16 and len(lf) == 24
    assert _edge_face_counts(lf).max() == 2
    soup = tmp_path / "two.stl"
    trimesh.Trimesh(two_v[two_f].reshape(-1, 3), np.arange(72).reshape(24, 3), process=False).export(soup)
    sv, sf = M.load_mesh(soup)
    assert len(sv) == 14 and _edge_face_counts(sf).max() == 4
    # an indexed mesh's coincident vertices that weld cleanly (a seam) are still merged
    seam_v = np.concatenate([v, v[:1]])
    seam_f = np.asarray(f).copy()
    seam_f[seam_f == 0] = np.where(np.arange((seam_f == 0).sum()) % 2 == 0, 0, len(v))
    wv, wf = M.merge_vertices(seam_v, seam_f)
    assert len(wv) == 8 and _edge_face_counts(wf).max() == 2


def test_save_is_atomic_and_protects_input(tmp_path):
    v, f = meshes.cube()
    p = tmp_path / "cube.ply"
    M.save_mesh(p, v, f)
    before = p.read_bytes()
    with pytest.raises(M.MeshError):
        M.save_mesh(p, v, f, protect=[p])
    assert p.read_bytes() == before
    with pytest.raises(M.MeshError):
        M.save_mesh(tmp_path / "missing_dir" / "x.ply", v, f)
    assert [x.name for x in tmp_path.iterdir()] == ["cube.ply"]
    lv, lf = M.load_mesh(p)
    assert len(lv) == 8 and len(lf) == 12


def test_output_violations_flags_each_broken_invariant():
    from prs_jax.mesh.invariants import output_violations

    ref = M.check_invariants(M.allocate(*meshes.cube())).summary()
    assert output_violations(ref, ref) == []
    for key, value in (("nonmanifold_edges", 1), ("inconsistent_edges", 2), ("duplicate_faces", 1),
                       ("error", 4), ("degenerate_faces", ref["degenerate_faces"] + 1),
                       ("n_verts", ref["n_verts"] - 1), ("euler_characteristic", 0),
                       ("boundary_edges", 3)):
        broken = output_violations(dict(ref, **{key: value}), ref)
        assert len(broken) == 1 and key in broken[0], (key, broken)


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


def test_host_vertex_normals_are_unit_outward_and_respect_the_face_mask():
    """mesh.host.vertex_normals on a closed box: every normal is unit and points away from the
    centre; with a face mask, a vertex none of whose faces is kept gets a zero normal."""
    import trimesh

    from prs_jax.mesh.host import vertex_normals

    box = trimesh.creation.box((1.0, 2.0, 3.0))
    v, f = np.asarray(box.vertices), np.asarray(box.faces)
    n = vertex_normals(v, f)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-12)
    assert np.all(np.einsum("ij,ij->i", n, v - v.mean(0)) > 0)
    keep = ~np.isin(f, [0]).any(1)           # drop every face of vertex 0
    m = vertex_normals(v, f, keep)
    assert np.all(m[0] == 0) and np.allclose(np.linalg.norm(m[1:], axis=1), 1.0)


def test_edge_lookup_finds_undirected_edges_and_reports_missing_ones():
    from prs_jax.mesh.host import edge_lookup, surface_distance

    edges = np.array([[3, 1], [0, 2], [2, 5], [4, 0]])
    query = np.array([[1, 3], [2, 0], [5, 2], [0, 4], [1, 2], [7, 7]])
    assert edge_lookup(edges, query).tolist() == [0, 1, 2, 3, -1, -1]
    assert edge_lookup(np.zeros((0, 2), int), query).tolist() == [-1] * 6
    # distance to a unit square in z = 0: the height above it, or the Euclidean distance beside it
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    d = surface_distance(np.array([[0.5, 0.5, 2.0], [2.0, 0.5, 0.0], [0.2, 0.3, -0.5]]), v, f)
    assert np.allclose(d, [2.0, 1.0, 0.5])


def test_edge_face_pairs_gives_each_interior_edge_its_two_faces_and_marks_the_rest():
    from prs_jax.mesh.host import edge_face_pairs

    v, f = meshes.icosphere(1)
    f = np.asarray(f, np.int64)
    open_f = f[1:]                          # drop one face: its three edges become boundary edges
    edges, f1, f2 = edge_face_pairs(open_f)
    assert len(edges) == 3 * len(f) // 2
    two = f1 >= 0
    assert int((~two).sum()) == 3 and np.all(f2[~two] == -1)
    # each pair: two different faces that both hold the edge
    for (a, b), x, y in zip(edges[two], f1[two], f2[two]):
        assert x != y and {a, b} <= set(open_f[x]) and {a, b} <= set(open_f[y])
    # the dropped face's edges are the ones without a pair
    dropped = {tuple(sorted(e)) for e in [(f[0, 0], f[0, 1]), (f[0, 1], f[0, 2]), (f[0, 2], f[0, 0])]}
    assert {tuple(e) for e in edges[~two]} == dropped


def test_unique_rows_is_numpys_row_unique():
    """Same rows, order, inverse and counts as np.unique(axis=0), which merge_vertices used."""
    from prs_jax.mesh.host import unique_rows

    rng = np.random.default_rng(3)
    cases = [rng.integers(0, 4, (500, 3)).astype(np.float64),      # many repeats
             np.array([[0.0, 1.0, 2.0], [-0.0, 1.0, 2.0], [1.0, 1.0, 1.0]]),   # -0.0 equals 0.0
             rng.normal(size=(2000, 3)), rng.integers(0, 30, (4000, 2)), np.zeros((0, 3))]
    for rows in cases:
        u, inv, cnt = np.unique(rows, axis=0, return_inverse=True, return_counts=True)
        u2, inv2, cnt2 = unique_rows(rows)
        assert np.array_equal(u, u2) and np.array_equal(inv.reshape(-1), inv2)
        assert np.array_equal(cnt, cnt2)
    assert len(unique_rows(cases[1])[0]) == 2


def test_obj_polygon_scan_counts_face_lines_with_a_fourth_vertex(tmp_path):
    from prs_jax.mesh.io import _polygon_faces_in_text

    p = tmp_path / "m.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 \nf 1/1 2/2 3/3 4/4\r\n"
                 "f 1 2 3\nf  1 2 3\t4\nf 1 2\n3 4\n")
    assert _polygon_faces_in_text(p) == 2


# ----------------------------------------------------------------------- host topology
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


# ----------------------------------------------------------------------- numpy OBJ / PLY paths
def _trimesh_load(path):
    from prs_jax.mesh import io

    v, f = io._load_with_trimesh(path)
    return io.merge_vertices(*io.validate_arrays(v, f))


@pytest.mark.parametrize("name, text, plain", [
    ("crlf.obj", "# made by hand\r\nv 0 0 0\r\nv 1 0 0\r\nv 0 1 0\r\nv 0 0 1\r\n\r\n"
                 "f 1 3 2\r\nf 1 2 4\r\nf 2 3 4\r\nf 1 4 3\r\n", True),
    ("spaces.obj", "v 0 0 0\nv 1  0 0\nv 0 1 0  \nv 0 0 1.0e0\nf 1 3 2\nf 1 2 4\nf 2 3 4 \nf 1 4 3\n", True),
    ("normals.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nvn 0 0 1\n"
                    "f 1 3 2\nf 1 2 4\nf 2 3 4\nf 1 4 3\n", False),
    ("negative.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf -4 -2 -3\nf 1 2 4\nf 2 3 4\nf 1 4 3\n", False),
    ("slashes.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1//1 3//1 2//1\nf 1 2 4\nf 2 3 4\nf 1 4 3\n", False),
    ("group.obj", "o part\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 2 3 4\nf 1 4 3\n", False),
])
def test_the_plain_obj_reader_takes_only_plain_files_and_agrees_with_trimesh(tmp_path, name, text, plain):
    from prs_jax.mesh import io

    path = tmp_path / name
    path.write_bytes(text.encode())
    assert (io._read_plain_obj(path) is not None) == plain
    v, f = io.load_mesh(path)
    tv, tf = _trimesh_load(path)
    np.testing.assert_array_equal(v, tv)
    np.testing.assert_array_equal(f, tf)


def test_the_plain_obj_reader_takes_tabs_which_trimesh_refuses(tmp_path):
    from prs_jax.mesh import io

    path = tmp_path / "tabs.obj"
    path.write_text("v\t0 0 0\nv 1\t0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 2 3 4\nf\t1 4 3\n")
    v, f = io.load_mesh(path)
    want_v, want_f = io.merge_vertices(np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]),
                                       np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]]))
    np.testing.assert_array_equal(v, want_v)
    np.testing.assert_array_equal(f, want_f)


def test_the_plain_obj_reader_agrees_with_trimesh_on_a_marching_cubes_mesh(tmp_path):
    from prs_jax.coarse import make_coarse
    from prs_jax.mesh import io
    from prs_jax.shapes import generate_shape

    c = make_coarse(generate_shape(3), seed=3, resolution=40)
    io.save_mesh(tmp_path / "mc.obj", c.mc_verts, c.mc_faces)           # the numpy OBJ writer
    assert io._read_plain_obj(tmp_path / "mc.obj") is not None
    import trimesh

    theirs = trimesh.Trimesh(vertices=c.mc_verts, faces=c.mc_faces, process=False).export(file_type="obj")
    ours = (tmp_path / "mc.obj").read_text()
    assert ours.startswith("#") and ours.split("\n", 1)[1] == theirs.split("\n", 1)[1]   # same after the comment
    v, f = io.load_mesh(tmp_path / "mc.obj")
    tv, tf = _trimesh_load(tmp_path / "mc.obj")
    np.testing.assert_array_equal(v, tv)
    np.testing.assert_array_equal(f, tf)
    # the numpy PLY writer: trimesh's layout byte for byte after the header's comment line,
    # and trimesh reads back the same arrays
    io.save_mesh(tmp_path / "mc.ply", v, f)
    ours = (tmp_path / "mc.ply").read_bytes()
    theirs = trimesh.Trimesh(vertices=v, faces=f, process=False).export(file_type="ply")
    assert ours.split(b"end_header\n", 1)[1] == theirs.split(b"end_header\n", 1)[1]
    drop_comment = lambda h: [line for line in h.split(b"\n") if not line.startswith(b"comment")]  # noqa: E731
    assert drop_comment(ours.split(b"end_header\n")[0]) == drop_comment(theirs.split(b"end_header\n")[0])
    back = trimesh.load(str(tmp_path / "mc.ply"), process=False, force="mesh")
    np.testing.assert_array_equal(np.asarray(back.vertices), v.astype(np.float32).astype(np.float64))
    np.testing.assert_array_equal(np.asarray(back.faces), f)


def test_remeshing_an_obj_into_a_ply_or_an_obj_never_imports_trimesh(tmp_path):
    import subprocess
    import sys

    from prs_jax.coarse import make_coarse
    from prs_jax.mesh import io
    from prs_jax.shapes import generate_shape

    c = make_coarse(generate_shape(1), seed=1, resolution=32)
    io.save_mesh(tmp_path / "in.obj", c.mc_verts, c.mc_faces)
    code = ("import sys; from prs_jax.cli import main; rc = main(['remesh', sys.argv[1], '-o', sys.argv[2], '-q']); "
            "print('TRIMESH' if 'trimesh' in sys.modules else 'NO-TRIMESH'); sys.exit(rc)")
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path / "in.obj"), str(tmp_path / "out.ply")],
                         capture_output=True, text=True, env={**__import__("os").environ, "PRS_JAX_CACHE_DIR": "off"})
    assert out.returncode == 0, out.stderr[-2000:]
    assert "NO-TRIMESH" in out.stdout, out.stdout
    assert (tmp_path / "out.ply").stat().st_size > 0
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path / "in.obj"), str(tmp_path / "out.obj")],
                         capture_output=True, text=True, env={**__import__("os").environ, "PRS_JAX_CACHE_DIR": "off"})
    assert out.returncode == 0 and "NO-TRIMESH" in out.stdout, (out.stdout, out.stderr[-2000:])
