"""Padded network inputs for a list of patches (shared by the data pipeline and inference).

Host side, numpy: each patch's topology (:func:`~prs_jax.mesh.topology.topology_arrays`, the
jitted ``compute_topology``'s arrays), cotangent weights and vertex normals at one fixed capacity
``(Nv, Nf, Ne)``. They were one jitted program per capacity; its compilation was 1.9 s of a
first ``prs remesh`` call (on the main thread, before the priors could run) and its trace and
cache load ~0.2 s of every later one, for ~1 ms of work per patch.
"""

from __future__ import annotations

import numpy as np

from prs_jax.mesh.geometry import TINY_SQ
from prs_jax.mesh.host import (
    edge_keys,  # noqa: F401 - re-exported for old callers
    rows_at,
    vertex_normals,
)
from prs_jax.mesh.topology import topology_arrays
from prs_jax.patches import Patch, capacities_for


def _safe_norm(x: np.ndarray, keepdims: bool = False) -> np.ndarray:
    """``mesh.geometry.safe_norm`` in numpy (f32): 0 where ``|x|² <= TINY_SQ``."""
    sq = np.sum(x * x, axis=-1, keepdims=keepdims)
    return np.where(sq > TINY_SQ, np.sqrt(np.where(sq > TINY_SQ, sq, 1.0)), 0.0).astype(np.float32)


def patch_geometry(pv: np.ndarray, pf: np.ndarray, n_verts: int, n_faces: int, edge_capacity: int):
    """Topology, cotangent weights and vertex normals of one padded patch (``pv f32[Nv, 3]``,
    ``pf i32[Nf, 3]`` with sentinel ``Nv``): the jitted mesh core's ``compute_topology`` and
    ``cotangent_weights`` in numpy, and the host's ``mesh.host.vertex_normals`` (float64, stored
    as float32); tests/patches/test_data_pipeline.py compares them with the jitted core. Returns
    ``(edges, n_edges, edge_opposite, edge_neighbors, edge_face_count, cot_weights, normals,
    error)``."""
    nv_cap, nf_cap = pv.shape[0], pf.shape[0]
    (edges, n_edges, edge_faces, _, opp, _, nbr, count, _, _, error) = topology_arrays(
        pf, n_faces, nv_cap, edge_capacity)
    pvp = np.concatenate([pv, np.zeros((1, 3), np.float32)], 0)   # sentinel row
    # cotangent weights: 0.5 (cot α + cot β) over the edge's (one or two) faces
    a, b, o = rows_at(pvp, edges[:, 0])[:, None, :], rows_at(pvp, edges[:, 1])[:, None, :], rows_at(pvp, opp)
    u, w = a - o, b - o
    cos_num = np.sum(u * w, -1)
    sin_num = _safe_norm(np.cross(u, w))
    ok = (edge_faces < nf_cap) & (sin_num > 0)
    cot = np.where(ok, cos_num / np.where(ok, sin_num, 1.0), 0.0)
    cot = (0.5 * np.sum(cot, -1) * (np.arange(edge_capacity) < n_edges)).astype(np.float32)
    # area-weighted unit normals of the real faces (the host definition, mesh.host.vertex_normals)
    normals = np.zeros((nv_cap, 3), np.float32)
    normals[:n_verts] = vertex_normals(pv[:n_verts], pf[:n_faces])
    return edges, n_edges, opp, nbr, count, cot, normals, error


def patch_inputs(verts, patches: list[Patch], voxel_size: float, *, patch_size: int) -> dict:
    """Padded arrays of ``patches`` cut from a mesh with vertices ``verts`` (world units).

    Returns a dict of stacked arrays (see ``prs_jax.patches.dataset`` for the keys; no fields):
    ``verts`` (in λ, centred on the seed vertex), ``normals``, ``faces``, ``edges``,
    ``edge_quads``, ``edge_neighbors``, ``cot_weights``, counts, ``vert_ids`` (-1 padded),
    ``seed_vertex``, plus ``edge_global`` ``i64[P, Ne, 2]`` (full-mesh vertex ids of each patch
    edge, -1 padded) and ``edge_interior`` ``bool[P, Ne]`` (two faces inside the patch).
    Patches that do not fit the capacities or fail the topology check are dropped; ``kept``
    lists the indices of the patches that remain.
    """
    v = np.asarray(verts, np.float64)
    lam = float(voxel_size)
    nv_cap, nf_cap, ne_cap = capacities_for(patch_size)
    rows, kept = [], []
    for pi, p in enumerate(patches):
        n, m = len(p.vert_ids), len(p.faces)
        if n > nv_cap or m > nf_cap:
            continue
        centre = v[p.seed_vertex]
        pv = np.zeros((nv_cap, 3), np.float32)
        pv[:n] = (rows_at(v, p.vert_ids) - centre) / lam
        pf = np.full((nf_cap, 3), nv_cap, np.int32)
        pf[:m] = p.faces
        edges, n_edges, opp, nbr, count, cot, normals, err = patch_geometry(pv, pf, n, m, ne_cap)
        if int(err) != 0:
            continue
        ne = int(n_edges)
        edges = np.asarray(edges)
        eg = np.full((ne_cap, 2), -1, np.int64)
        eg[:ne] = rows_at(p.vert_ids, edges[:ne])
        interior = np.zeros(ne_cap, bool)
        interior[:ne] = np.asarray(count[:ne]) == 2
        vid = np.full(nv_cap, -1, np.int32)
        vid[:n] = p.vert_ids
        rows.append(dict(
            verts=pv, normals=np.asarray(normals, np.float32), n_verts=np.int32(n),
            n_faces=np.int32(m), n_edges=np.int32(ne), faces=pf, edges=edges.astype(np.int32),
            edge_quads=np.concatenate([edges, np.asarray(opp)], 1).astype(np.int32),
            edge_neighbors=np.asarray(nbr, np.int32), cot_weights=np.asarray(cot, np.float32),
            vert_ids=vid, seed_vertex=np.int32(p.seed_vertex), edge_global=eg,
            edge_interior=interior))
        kept.append(pi)
    if not rows:
        return dict(kept=np.zeros(0, np.int64))
    out = {k: np.stack([r[k] for r in rows]) for k in rows[0]}
    out["kept"] = np.asarray(kept, np.int64)
    return out
