"""Host-side numpy mesh helpers (prs_jax.mesh.host): vertex normals, edge lookup, edge-face pairs, row
unique, face adjacency."""

import numpy as np
import pytest

from tests.support import meshes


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


def test_shared_surface_trees_build_one_tree_per_mesh_and_follow_no_later_change():
    """Within mesh.host.shared_surface_trees, an equal mesh (even another array) reuses the
    tree; a moved vertex, shared=False or leaving the block builds a new one; a kept tree
    still measures the mesh it was built for after the caller changes its arrays."""
    from prs_jax.mesh.host import shared_surface_trees, surface_distance_to

    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    p = np.array([[0.5, 0.5, 2.0]])
    with shared_surface_trees():
        first = surface_distance_to(v, f)
        assert surface_distance_to(v.copy(), f.astype(np.int32)) is first
        assert surface_distance_to(v, f, shared=False) is not first
        moved = v.copy()
        moved[2, 2] = 0.5
        assert surface_distance_to(moved, f) is not first
        v[:, 2] = 1.0                                  # the caller changes its array in place
        assert np.allclose(first(p), [2.0])            # the kept tree measures the mesh it had
        assert surface_distance_to(v, f) is not first
    assert surface_distance_to(v, f) is not surface_distance_to(v, f)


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


def test_row_gathers_and_sorted_search_equal_numpy_indexing():
    """rows_at, rows_where and sorted_contains give what fancy indexing, boolean indexing and
    np.isin give, for rows and flat arrays, repeated and negative indices, and empty inputs."""
    from prs_jax.mesh.host import rows_at, rows_where, sorted_contains

    rng = np.random.default_rng(3)
    faces = rng.integers(0, 50, (200, 3))
    verts = rng.random((50, 3))
    index = np.concatenate([rng.integers(-200, 200, 300), [0, 0, -1]])
    np.testing.assert_array_equal(rows_at(faces, index), faces[index])
    np.testing.assert_array_equal(rows_at(verts, faces), verts[faces])        # [F, 3, 3] corners
    np.testing.assert_array_equal(rows_at(verts[:, 0], faces[:, 0]), verts[faces[:, 0], 0])
    mask = rng.random(200) < 0.3
    np.testing.assert_array_equal(rows_where(faces, mask), faces[mask])
    np.testing.assert_array_equal(rows_where(faces[:, 1], mask), faces[mask, 1])
    assert rows_at(faces, np.zeros(0, np.int64)).shape == (0, 3)
    assert rows_where(verts, np.zeros(50, bool)).shape == (0, 3)
    keys = np.unique(rng.integers(0, 1000, 300))
    query = rng.integers(-5, 1005, 2000)
    np.testing.assert_array_equal(sorted_contains(keys, query), np.isin(query, keys))
    assert sorted_contains(keys[:0], query).sum() == 0 and len(sorted_contains(keys, query[:0])) == 0
    with pytest.raises(IndexError):
        rows_at(faces, np.array([200]))


def test_unique_keys_and_edge_keys_equal_numpy():
    """unique_keys gives np.unique's values, inverse and counts (sorted, with repeats, one key,
    none); edge_keys gives the same key to both orientations of an edge and orders the keys as
    the sorted pairs."""
    from prs_jax.mesh.host import edge_keys, unique_keys

    rng = np.random.default_rng(5)
    for keys in (rng.integers(-40, 40, 500), np.arange(7), np.array([3]), np.zeros(0, np.int64),
                 np.repeat(rng.integers(0, 10**12, 50), 4)):
        expected = np.unique(keys, return_inverse=True, return_counts=True)
        for got, want in zip(unique_keys(keys), expected):
            np.testing.assert_array_equal(got, want)
            assert got.dtype == want.dtype
    pairs = rng.integers(0, 1 << 30, (400, 2))
    np.testing.assert_array_equal(edge_keys(pairs), edge_keys(pairs[:, ::-1]))
    ordered = np.sort(pairs, axis=1)
    lex = np.lexsort((ordered[:, 1], ordered[:, 0]))
    assert np.all(np.diff(edge_keys(pairs)[lex]) >= 0)


def test_face_adjacency_pairs_every_shared_edge_once():
    """mesh.host.face_adjacency on an icosphere (every edge in two faces) and on an open grid:
    the pairs are trimesh's face adjacency, each once, and the faces of a pair share two
    vertices."""
    import trimesh

    from prs_jax.mesh.host import face_adjacency

    for v, f in (meshes.icosphere(2), meshes.grid(6, 5)):
        a, b = face_adjacency(f)
        got = {tuple(sorted(p)) for p in zip(a.tolist(), b.tolist())}
        assert len(got) == len(a)
        want = {tuple(sorted(p)) for p in trimesh.Trimesh(v, f, process=False).face_adjacency.tolist()}
        assert got == want
        shared = [len(set(f[i]) & set(f[j])) for i, j in zip(a, b)]
        assert set(shared) == {2}


def test_vertex_faces_lists_each_vertexs_faces_in_order():
    """mesh.host.vertex_faces: vertex k's slice holds exactly the faces with k as a corner, in
    ascending order; a vertex after the last used one gets an empty slice."""
    from prs_jax.mesh.host import vertex_faces

    v, f = meshes.icosphere(1)
    corner_face, start = vertex_faces(f, len(v) + 2)
    assert len(start) == len(v) + 3
    for k in range(len(v) + 2):
        got = corner_face[start[k]:start[k + 1]]
        want = np.flatnonzero((f == k).any(1))
        np.testing.assert_array_equal(got, want)
