"""Tiny synthetic training shards (host-side numpy), for the tests only (moved out of the package).

Patches are cut from a grid-triangulated cube whose 12 edges are the sharp features. They follow
the shard data contract of ``prs_jax.train.data`` exactly (padding sentinel == capacity), so tests
never depend on the real data pipeline.
"""
from __future__ import annotations

import os

import numpy as np

from prs_jax.coarse.pipeline import rotation_from_rng
from prs_jax.params import TRUNCATION


def cube_grid_mesh(n: int = 12, size: float = 12.0) -> tuple[np.ndarray, np.ndarray]:
    """A closed, outward-oriented cube surface, each side an n x n grid of split quads.

    Returns verts f32[V, 3] (cube [-size/2, size/2]^3, so the grid spacing is size/n), faces i32[F, 3].
    """
    g = np.linspace(-0.5, 0.5, n + 1) * size
    verts, faces = [], []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            a1, a2 = [i for i in range(3) if i != axis]
            base = len(verts)
            for i in range(n + 1):
                for j in range(n + 1):
                    p = np.zeros(3)
                    p[axis], p[a1], p[a2] = sign * size / 2, g[i], g[j]
                    verts.append(p)
            for i in range(n):
                for j in range(n):
                    q = [base + i * (n + 1) + j, base + (i + 1) * (n + 1) + j,
                         base + (i + 1) * (n + 1) + j + 1, base + i * (n + 1) + j + 1]
                    faces += [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]
    verts = np.asarray(verts)
    faces = np.asarray(faces)
    # merge duplicated vertices along cube edges
    key = np.round(verts * 1e4).astype(np.int64)
    _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    verts, faces = verts[first], inv.reshape(-1)[faces]
    # orient outward: flip faces whose normal points to the centre
    tri = verts[faces]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    flip = np.sum(nrm * tri.mean(1), axis=1) < 0
    faces[flip] = faces[flip][:, ::-1]
    return verts.astype(np.float32), faces.astype(np.int32)


def mesh_topology(faces: np.ndarray):
    """Edges, quads (u, v, w_left, w_right) and MeshCNN neighbours (a, b, c, d) of an oriented mesh.

    Face 1 of edge (u, v) is the face traversing u -> v; a, b are its edges (v, w_left), (w_left, u)
    (counter-clockwise from e); face 2 traverses v -> u, c, d = (u, w_right), (w_right, v).
    Missing entries are -1 (callers replace them by their sentinel). Host-side, slow but obvious.
    """
    half = {}
    for fi, (i, j, k) in enumerate(faces):
        for a, b, c in ((i, j, k), (j, k, i), (k, i, j)):
            half[(int(a), int(b))] = int(c)
    edge_id, edges = {}, []
    for (a, b) in half:
        key = (min(a, b), max(a, b))
        if key not in edge_id:
            edge_id[key] = len(edges)
            edges.append((a, b) if (a, b) in half else (b, a))
    edges = np.asarray(edges, np.int64).reshape(-1, 2)
    quads = np.full((len(edges), 4), -1, np.int64)
    nbrs = np.full((len(edges), 4), -1, np.int64)
    eid = lambda a, b: edge_id[(min(a, b), max(a, b))]
    for k, (u, v) in enumerate(edges):
        quads[k, :2] = u, v
        wl = half.get((u, v))
        wr = half.get((v, u))
        if wl is not None:
            quads[k, 2] = wl
            nbrs[k, 0], nbrs[k, 1] = eid(v, wl), eid(wl, u)
        if wr is not None:
            quads[k, 3] = wr
            nbrs[k, 2], nbrs[k, 3] = eid(u, wr), eid(wr, v)
    return edges, quads, nbrs


def cot_weights(verts: np.ndarray, quads: np.ndarray) -> np.ndarray:
    """0.5 * (cot α + cot β) per edge from its quad (missing opposite vertex contributes 0)."""
    w = np.zeros(len(quads))
    for s in (2, 3):
        ok = quads[:, s] >= 0
        p = verts[quads[ok, s]]
        a, b = verts[quads[ok, 0]] - p, verts[quads[ok, 1]] - p
        cot = np.sum(a * b, 1) / np.maximum(np.linalg.norm(np.cross(a, b), axis=1), 1e-12)
        w[ok] += 0.5 * cot
    return w


def cube_edge_distance(p: np.ndarray, half: float):
    """Analytic distance and closest point on the 12 edges of the cube [-half, half]^3, for
    points p [N, 3] (the reference the data-pipeline tests check against)."""
    best_d, best_q = np.full(len(p), np.inf), np.zeros_like(p)
    for axis in range(3):
        others = [i for i in range(3) if i != axis]
        for s1 in (-half, half):
            for s2 in (-half, half):
                q = np.empty_like(p)
                q[:, axis] = np.clip(p[:, axis], -half, half)
                q[:, others[0]], q[:, others[1]] = s1, s2
                d = np.linalg.norm(q - p, axis=1)
                better = d < best_d
                best_d[better], best_q[better] = d[better], q[better]
    return best_d, best_q


def _random_rotation(rng):

    return rotation_from_rng(rng)


def make_patches(n_patches: int, *, nv: int = 128, nf: int = 256, ne: int = 384, radius: float = 4.5,
                 grid: int = 12, noise: float = 0.05, seed: int = 0, shape_id: int = 0) -> dict:
    """Random padded patches (dict of arrays following the shard contract) from the cube mesh."""
    rng = np.random.default_rng(seed)
    size = float(grid)  # voxel size λ = 1 grid cell
    verts0, faces0 = cube_grid_mesh(grid, size)
    vnorm0 = np.zeros_like(verts0)
    tri = verts0[faces0]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    for c in range(3):
        np.add.at(vnorm0, faces0[:, c], fn)
    vnorm0 /= np.linalg.norm(vnorm0, axis=1, keepdims=True)
    out = {k: [] for k in ("verts", "normals", "n_verts", "n_faces", "n_edges", "faces", "edges",
                           "edge_quads", "edge_neighbors", "distance", "direction", "improvement",
                           "improvement_mask", "cot_weights", "voxel_size", "shape_id")}
    while len(out["verts"]) < n_patches:
        seed_v = rng.integers(len(verts0))
        jitter = verts0 + rng.normal(scale=noise, size=verts0.shape)
        inside = np.linalg.norm(verts0 - verts0[seed_v], axis=1) <= radius
        fkeep = np.all(inside[faces0], axis=1)
        used = np.unique(faces0[fkeep])
        if len(used) > nv or fkeep.sum() > nf or len(used) < 8:
            continue
        remap = -np.ones(len(verts0), np.int64)
        remap[used] = np.arange(len(used))
        faces = remap[faces0[fkeep]]
        edges, quads, nbrs = mesh_topology(faces)
        if len(edges) > ne:
            continue
        rot = _random_rotation(rng)
        p_world = jitter[used]
        d, q = cube_edge_distance(p_world, size / 2)
        direction = (q - p_world) / np.maximum(d, 1e-12)[:, None]
        d = np.minimum(d, TRUNCATION)
        direction[d >= TRUNCATION] = 0.0
        p = (p_world - verts0[seed_v]) @ rot.T
        cw = cot_weights(p, quads)
        # a learnable stand-in for the surface improvement: large where the edge crosses a ridge
        dmid = 0.5 * (d[quads[:, 0]] + d[quads[:, 1]])
        interior = np.all(quads[:, 2:] >= 0, axis=1)
        improvement = np.where(interior, 0.3 * np.exp(-dmid) - 0.05 + rng.normal(scale=0.01, size=len(edges)), 0.0)

        def pad(a, cap, fill, dtype):
            r = np.full((cap,) + a.shape[1:], fill, dtype)
            r[: len(a)] = a
            return r

        quads_s = np.where(quads >= 0, quads, nv)
        nbrs_s = np.where(nbrs >= 0, nbrs, ne)
        out["verts"].append(pad(p, nv, 0.0, np.float32))
        out["normals"].append(pad(vnorm0[used] @ rot.T, nv, 0.0, np.float32))
        out["n_verts"].append(len(used))
        out["n_faces"].append(len(faces))
        out["n_edges"].append(len(edges))
        out["faces"].append(pad(faces, nf, nv, np.int32))
        out["edges"].append(pad(edges, ne, nv, np.int32))
        out["edge_quads"].append(pad(quads_s, ne, nv, np.int32))
        out["edge_neighbors"].append(pad(nbrs_s, ne, ne, np.int32))
        out["distance"].append(pad(d, nv, 0.0, np.float32))
        out["direction"].append(pad(direction @ rot.T, nv, 0.0, np.float32))
        out["improvement"].append(pad(improvement, ne, 0.0, np.float32))
        out["improvement_mask"].append(pad(interior, ne, False, bool))
        out["cot_weights"].append(pad(cw, ne, 0.0, np.float32))
        out["voxel_size"].append(1.0)
        out["shape_id"].append(shape_id)
    res = {k: np.asarray(v) for k, v in out.items()}
    for k in ("n_verts", "n_faces", "n_edges", "shape_id"):
        res[k] = res[k].astype(np.int32)
    res["voxel_size"] = res["voxel_size"].astype(np.float32)
    return res


def write_synthetic_shards(out_dir: str, *, n_shards: int = 2, patches_per_shard: int = 16,
                           n_shapes: int = 4, seed: int = 0, **patch_kwargs) -> list[str]:
    """Write ``shard_00000.npz`` ... with random cube patches; shape ids cycle over n_shapes."""
    os.makedirs(out_dir, exist_ok=True)
    paths = []
    for s in range(n_shards):
        parts = []
        per_shape = max(1, patches_per_shard // n_shapes)
        count = 0
        while count < patches_per_shard:
            m = min(per_shape, patches_per_shard - count)
            sid = (s * n_shapes + len(parts)) % max(n_shapes * n_shards, 1)
            parts.append(make_patches(m, seed=seed * 1000 + s * 100 + len(parts), shape_id=sid, **patch_kwargs))
            count += m
        shard = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
        path = os.path.join(out_dir, f"shard_{s:05d}.npz")
        np.savez(path, **shard)
        paths.append(path)
    return paths
