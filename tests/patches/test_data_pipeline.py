"""Patches and shards (prs_jax.patches): patch graphs and covers with known answers, shard contents,
determinism and resume, the numpy patch geometry against the jitted mesh core."""

import json

import numpy as np
import pytest

from prs_jax.coarse import make_coarse
from prs_jax.fields import distance_direction_to_feature, feature_segments
from prs_jax.patches import extract_patches, poisson_disk_seeds
from prs_jax.patches.dataset import DataConfig, build_patches, make_dataset, make_shape_record
from prs_jax.shapes import generate_shape


def test_patch_edge_graph_holds_each_mesh_edge_once_with_its_length():
    from prs_jax.patches import edge_graph

    c = make_coarse(generate_shape(2), seed=2, resolution=32, collapse_fraction=None)
    g = edge_graph(c.verts, c.faces).tocoo()
    got = {(int(i), int(j)): w for i, j, w in zip(g.row, g.col, g.data) if i < j}
    want = {tuple(sorted((int(f[k]), int(f[(k + 1) % 3])))) for f in c.faces for k in range(3)}
    assert set(got) == want and g.nnz == 2 * len(want)
    i, j = np.array(list(got)).T
    np.testing.assert_allclose(list(got.values()), np.linalg.norm(c.verts[i] - c.verts[j], axis=1))


def test_patches_are_capped_connected_and_map_back():
    shape = generate_shape(1)
    c = make_coarse(shape, seed=1, resolution=64)
    lam = c.voxel_size
    seeds = poisson_disk_seeds(c.verts, 16 * lam, seed=0)
    d = np.linalg.norm(c.verts[seeds][:, None] - c.verts[seeds][None], axis=2)
    np.fill_diagonal(d, np.inf)
    assert d.min() >= 16 * lam
    patches = extract_patches(c.verts, c.faces, seeds[:10], radius=32 * lam, max_verts=300)
    assert len(patches) == 10
    for p in patches:
        assert len(p.vert_ids) <= 300
        assert p.seed_vertex in p.vert_ids
        np.testing.assert_array_equal(p.vert_ids[p.faces], c.faces[p.face_ids])
        assert np.linalg.norm(c.verts[p.vert_ids] - c.verts[p.seed_vertex], axis=1).max() \
            <= 32 * lam + 1e-9


def test_patches_from_local_subgraphs_equal_the_whole_graph_ones():
    """extract_patches runs each chunk's Dijkstra on the vertices in the chunk's box grown by
    the radius; the patches (in seed order) must be those of the nearest max_verts vertices by
    edge-path distance on the whole mesh."""
    from scipy.sparse.csgraph import dijkstra

    from prs_jax.patches import edge_graph

    c = make_coarse(generate_shape(1), seed=1, resolution=64)
    lam = c.voxel_size
    seeds = poisson_disk_seeds(c.verts, 8 * lam, seed=3)[:40]
    patches = extract_patches(c.verts, c.faces, seeds, radius=12 * lam, max_verts=150, chunk=7)
    assert [p.seed_vertex for p in patches] == [int(s) for s in seeds]
    dist = dijkstra(edge_graph(c.verts, c.faces), indices=seeds, limit=12 * lam)
    for p, row in zip(patches, dist):
        reach = np.nonzero(np.isfinite(row))[0]
        near = set(reach[np.argsort(row[reach], kind="stable")[:150]].tolist())
        kept = set(np.unique(c.faces[p.face_ids]).tolist())
        assert kept <= near and len(kept) >= 0.9 * len(near)
        # every face whose three vertices are among the nearest is in the patch
        full = np.all(np.isin(c.faces, list(near)), axis=1)
        assert set(np.nonzero(full)[0].tolist()) == set(p.face_ids.tolist())


def test_patches_of_the_short_first_search_equal_the_full_radius_ones():
    """extract_patches searches to a short radius first and only the seeds that find fewer than
    max_verts vertices there search to the full radius: the patches must be those of one search
    to the full radius, with no seed falling back (the default), some, or all of them."""
    from prs_jax.patches import _nearest_vertices, edge_graph, first_search_radius

    c = make_coarse(generate_shape(3), seed=3, resolution=64)
    lam = c.voxel_size
    seeds = poisson_disk_seeds(c.verts, 6 * lam, seed=1)[:60]
    full = extract_patches(c.verts, c.faces, seeds, radius=32 * lam, max_verts=300, search_radius=np.inf)
    g = edge_graph(c.verts, c.faces)
    default = first_search_radius(c.verts, c.faces, 300)
    assert default < 32 * lam
    for first in (None, 0.75 * default, 2 * lam):
        got = extract_patches(c.verts, c.faces, seeds, radius=32 * lam, max_verts=300, search_radius=first)
        assert len(got) == len(full)
        for a, b in zip(got, full):
            assert a.seed_vertex == b.seed_vertex
            np.testing.assert_array_equal(a.vert_ids, b.vert_ids)
            np.testing.assert_array_equal(a.face_ids, b.face_ids)
            np.testing.assert_array_equal(a.faces, b.faces)
    short = [len(x) < 300 for x in _nearest_vertices(c.verts, g, seeds, 0.75 * default, 300, 64)]
    assert 0 < sum(short) < len(seeds)       # the middle case really mixes both searches
    assert not any(len(x) < 300 for x in _nearest_vertices(c.verts, g, seeds, default, 300, 64))


def test_shard_patches_hold_restricted_fields_and_maps():
    cfg = DataConfig(patch_size=500, resolution_range=(48, 48))
    shape = generate_shape(2)
    c = make_coarse(shape, seed=2, resolution=48)
    out = build_patches(c.verts, c.faces, c.gt_verts, c.gt_faces, c.gt_feature_edges,
                        c.voxel_size, config=cfg, seed=0, shape_id=2)
    P = len(out["verts"])
    assert P > 3
    for i in range(P):
        n = out["n_verts"][i]
        vid = out["vert_ids"][i, :n]
        back = out["verts"][i, :n] * c.voxel_size + c.verts[out["seed_vertex"][i]]
        np.testing.assert_allclose(back, c.verts[vid], atol=1e-5)
        assert np.all(out["vert_ids"][i, n:] == -1)
        assert np.all(out["faces"][i, out["n_faces"][i]:] == 512)
    # restricted features: a patch's distance can only be >= the full-mesh distance
    segs = feature_segments(c.gt_verts, c.gt_feature_edges)
    full_d, _, _ = distance_direction_to_feature(c.verts, segs, c.voxel_size)
    for i in range(P):
        n = out["n_verts"][i]
        assert np.all(out["distance"][i, :n] >= full_d[out["vert_ids"][i, :n]] - 1e-5)
    near = out["distance"] < 4
    assert near.any()


def test_shards_are_deterministic(tmp_path):
    cfg = DataConfig(patch_size=500, resolution_range=(40, 48))
    a = make_shape_record("train", 4, cfg)["data"]
    b = make_shape_record("train", 4, cfg)["data"]
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_dataset_seed_selects_disjoint_shapes():
    a = make_shape_record("val", 0, DataConfig(resolution_range=(32, 32), seed=0))["meta"]
    b = make_shape_record("val", 0, DataConfig(resolution_range=(32, 32), seed=1))["meta"]
    assert a["seed"] != b["seed"] and a["seed"] == 10_000_000 and b["seed"] == 11_000_000
    with pytest.raises(ValueError, match="0..9"):
        make_shape_record("val", 0, DataConfig(seed=10))


def test_make_dataset_resumes_and_logs_failures(tmp_path, monkeypatch):
    cfg = DataConfig(patch_size=500, resolution_range=(40, 40))
    res = make_dataset(tmp_path, split="val", n_shapes=2, config=cfg, progress=None)
    assert res["made"] + res["failed"] == 2
    again = make_dataset(tmp_path, split="val", n_shapes=2, config=cfg, progress=None)
    assert again["made"] == 0 and again["skipped"] == res["made"]
    with pytest.raises(ValueError, match="different data config"):
        make_dataset(tmp_path, split="val", n_shapes=2, progress=None,
                     config=DataConfig(patch_size=2000, resolution_range=(40, 40)))

    import prs_jax.patches.dataset as ds

    def boom(*a, **k):
        raise RuntimeError("synthetic failure")

    monkeypatch.setattr(ds, "make_shape_record", boom)
    res = make_dataset(tmp_path, split="val", n_shapes=1, start=5, config=cfg, progress=None)
    assert res["failed"] == 1
    lines = (tmp_path / "errors.jsonl").read_text().strip().splitlines()
    assert "synthetic failure" in json.loads(lines[-1])["error"]


def test_fields_labels_make_the_same_shards_without_the_surface_improvement():
    """--labels fields: every array equal to the full run's except improvement (0) and its mask
    (False); the config records it, and the default config's JSON stays what it was."""
    full = make_shape_record("train", 4, DataConfig(patch_size=500, resolution_range=(40, 48)))["data"]
    bare = make_shape_record("train", 4, DataConfig(patch_size=500, resolution_range=(40, 48),
                                                    labels="fields"))["data"]
    assert full.keys() == bare.keys()
    for k in full:
        if k in ("improvement", "improvement_mask"):
            continue
        np.testing.assert_array_equal(full[k], bare[k], err_msg=k)
    assert full["improvement_mask"].any() and not bare["improvement_mask"].any()
    assert not bare["improvement"].any()
    assert "labels" not in DataConfig().to_json()
    assert DataConfig(labels="fields").to_json()["labels"] == "fields"
    with pytest.raises(ValueError, match="labels must be one of"):
        DataConfig(labels="flip")


def test_the_flip_trainer_refuses_a_fields_only_folder(tmp_path, capsys):
    from prs_jax.cli import main

    out = tmp_path / "bare"
    res = make_dataset(out, split="train", n_shapes=2, progress=None,
                       config=DataConfig(patch_size=500, resolution_range=(40, 40), labels="fields"))
    assert res["made"] == 2
    code = main(["train", "--config", "experiments/configs/flip_small.py", "--data", str(out),
                 "--workdir", str(tmp_path / "run"), "--steps", "2"])
    err = capsys.readouterr().err
    assert code == 2 and "made with --labels fields" in err, err
    assert "internal error" not in err


def test_numpy_patch_geometry_equals_the_jitted_mesh_core():
    """patches.inputs computes each patch's topology, cotangent weights and normals in numpy
    (no compiled program); they must be the mesh core's definitions."""
    import jax

    from prs_jax.mesh import PaddedMesh, compute_topology, cotangent_weights, vertex_normals
    from prs_jax.patches import capacities_for
    from prs_jax.patches.inputs import patch_geometry

    c = make_coarse(generate_shape(2), seed=2, resolution=48)
    seeds = poisson_disk_seeds(c.verts, 16 * c.voxel_size, seed=0)
    patches = extract_patches(c.verts, c.faces, seeds[:6], radius=32 * c.voxel_size, max_verts=500)
    nv_cap, nf_cap, ne_cap = capacities_for(500)

    @jax.jit
    def core(verts, faces, n_verts, n_faces):
        mesh = PaddedMesh(verts=verts, faces=faces, n_verts=n_verts, n_faces=n_faces,
                          error=jax.numpy.int32(0), edge_capacity=ne_cap)
        topo = compute_topology(mesh)
        return (topo.edges, topo.n_edges, topo.edge_opposite, topo.edge_neighbors,
                topo.edge_face_count, cotangent_weights(mesh, topo), vertex_normals(mesh), topo.error)

    # every patch alone against the core, and all of them in one batch
    rows = []
    for p in patches:
        n, m = len(p.vert_ids), len(p.faces)
        pv = np.zeros((nv_cap, 3), np.float32)
        pv[:n] = (c.verts[p.vert_ids] - c.verts[p.seed_vertex]) / c.voxel_size
        pf = np.full((nf_cap, 3), nv_cap, np.int32)
        pf[:m] = p.faces
        rows.append((pv, pf, n, m))
    batch = patch_geometry(*(np.stack(x) for x in zip(*rows)), ne_cap)
    open_patches = 0
    for i, (pv, pf, n, m) in enumerate(rows):
        want = [np.asarray(x) for x in core(pv, pf, np.int32(n), np.int32(m))]
        alone = patch_geometry(pv[None], pf[None], [n], [m], ne_cap)
        for got in ([x[0] for x in alone], [x[i] for x in batch]):
            for name, a, b in zip(("edges", "n_edges", "opposite", "neighbors", "count"), want[:5], got[:5]):
                np.testing.assert_array_equal(b, a, err_msg=name)
            np.testing.assert_allclose(got[5], want[5], rtol=1e-4, atol=1e-5, err_msg="cot weights")
            np.testing.assert_allclose(got[6], want[6], rtol=1e-5, atol=1e-6, err_msg="normals")
            assert int(got[7]) == int(want[7])
            assert got[5].dtype == np.float32 and got[6].dtype == np.float32
        # a patch's rows in the batch are the bits it gets alone
        for a, b in zip(alone, batch):
            np.testing.assert_array_equal(b[i], a[0])
        open_patches += int(np.sum(want[4][: int(want[1])] == 1) > 0)
    assert open_patches > 0      # patches have a boundary: the one-face edges are exercised


def test_patch_inputs_drop_oversized_and_broken_patches_and_keep_the_rest_as_they_are(monkeypatch):
    """patch_inputs in chunks: a patch over the capacities and a non-manifold one (a fin of
    three faces on one edge) are dropped, ``kept`` names the others, and their rows are what
    they get without the dropped patches, across a chunk boundary."""
    from prs_jax.patches import Patch
    from prs_jax.patches import inputs as I

    c = make_coarse(generate_shape(2), seed=2, resolution=48)
    lam = c.voxel_size
    seeds = poisson_disk_seeds(c.verts, 16 * lam, seed=0)
    good = extract_patches(c.verts, c.faces, seeds[:5], radius=32 * lam, max_verts=500)
    big = Patch(seed_vertex=int(c.faces[0, 0]), vert_ids=np.arange(600), face_ids=np.zeros(0, np.int64),
                faces=np.zeros((0, 3), np.int64))
    p = good[0]
    a, b = p.faces[0, 0], p.faces[0, 1]
    fin = Patch(seed_vertex=p.seed_vertex, vert_ids=p.vert_ids, face_ids=p.face_ids,
                faces=np.concatenate([p.faces, [[a, b, p.faces[1, 2]], [b, a, p.faces[2, 2]]]]))
    assert len(fin.faces) <= I.capacities_for(500)[1]      # dropped by its topology, not its size
    mixed = [good[0], big, good[1], fin, *good[2:]]
    monkeypatch.setattr(I, "GEOMETRY_CHUNK", 3)  # the broken patch and a good one share a chunk
    got = I.patch_inputs(c.verts, mixed, lam, patch_size=500)
    monkeypatch.undo()
    want = I.patch_inputs(c.verts, good, lam, patch_size=500)
    np.testing.assert_array_equal(got["kept"], [0, 2, 4, 5, 6])
    assert set(got) == set(want)
    for k in want:
        if k != "kept":
            np.testing.assert_array_equal(got[k], want[k], err_msg=k)
