"""Mesh geometry (prs_jax.mesh.geometry): known answers on tiny meshes, trimesh/igl references, finite
gradients on degenerate faces."""

import jax
import numpy as np
import pytest

from prs_jax import mesh as M
from tests.support import meshes
from tests.support.mesh_analysis import JIT_MODES, analyse, run
from tests.support.shared_data import require_shared_data, shared_mesh_paths


def signed_volume(v, f):
    p = v[f]
    return np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6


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


def test_gradients_are_finite_on_degenerate_faces():
    v = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]], float)
    f = np.array([[0, 1, 2]])
    mesh = M.allocate(v, f)

    def loss(verts):
        m = mesh.replace(verts=verts)
        return M.face_normals(m).sum() + M.corner_angles(m).sum() + M.face_areas(m).sum()

    g = jax.grad(loss)(mesh.verts)   # jax_debug_nans is on: a NaN anywhere would raise
    assert np.all(np.isfinite(np.asarray(g)))
