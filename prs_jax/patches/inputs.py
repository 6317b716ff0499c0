"""Padded network inputs for a list of patches (shared by the data pipeline and inference).

Host side, numpy: each patch's topology (:func:`~prs_jax.mesh.topology.topology_arrays_batch`,
the jitted ``compute_topology``'s arrays), cotangent weights and vertex normals at one fixed
capacity ``(Nv, Nf, Ne)``, for a few hundred patches per call. They were one jitted program per
capacity; its compilation was 1.9 s of a first ``prs remesh`` call (on the main thread, before
the priors could run) and its trace and cache load ~0.2 s of every later one, for ~1 ms of work
per patch. Then one numpy pass per patch, whose hundred calls cost more than their work; now a
few hundred patches per pass (``experiments/results/bench_patches_*.md``).
"""

from __future__ import annotations

import numpy as np

from prs_jax.mesh.geometry import TINY_SQ
from prs_jax.mesh.host import (
    edge_keys,  # noqa: F401 - re-exported for old callers
    rows_at,
    rows_where,
    vertex_normals,
)
from prs_jax.mesh.topology import topology_arrays_batch
from prs_jax.patches import Patch, capacities_for


def _safe_norm(x: np.ndarray) -> np.ndarray:
    """``mesh.geometry.safe_norm`` in numpy (f32) over the last axis (3 components): 0 where
    ``|x|² <= TINY_SQ``."""
    sq = x[..., 0] * x[..., 0] + x[..., 1] * x[..., 1] + x[..., 2] * x[..., 2]
    return np.where(sq > TINY_SQ, np.sqrt(np.where(sq > TINY_SQ, sq, 1.0)), 0.0).astype(np.float32)


def patch_geometry(pv: np.ndarray, pf: np.ndarray, n_verts, n_faces, edge_capacity: int):
    """Topology, cotangent weights and vertex normals of a batch of padded patches (``pv
    f32[P, Nv, 3]``, ``pf i32[P, Nf, 3]`` with sentinel ``Nv``, ``n_verts`` and ``n_faces``
    ``int[P]``): per patch, the jitted mesh core's ``compute_topology`` and ``cotangent_weights``
    in numpy, and the host's ``mesh.host.vertex_normals`` (float64, stored as float32);
    tests/patches/test_data_pipeline.py compares them with the jitted core. Returns ``(edges,
    n_edges, edge_opposite, edge_neighbors, edge_face_count, cot_weights, normals, error)``, each
    stacked over the patches."""
    n_patch, nv_cap, nf_cap = pv.shape[0], pv.shape[1], pf.shape[1]
    n_verts, n_faces = np.asarray(n_verts, np.int64), np.asarray(n_faces, np.int64)
    (edges, n_edges, edge_faces, _, opp, _, nbr, count, _, _, error) = topology_arrays_batch(
        pf, n_faces, nv_cap, edge_capacity)
    # every patch's rows with a sentinel row after them, as one flat table
    flat = np.concatenate([pv, np.zeros((n_patch, 1, 3), np.float32)], 1).reshape(-1, 3)
    base = (np.arange(n_patch) * (nv_cap + 1))[:, None, None]
    # cotangent weights: 0.5 (cot α + cot β) over the edge's (one or two) faces
    a, b = rows_at(flat, edges[..., :1] + base), rows_at(flat, edges[..., 1:] + base)
    o = rows_at(flat, opp + base)
    u, w = a - o, b - o
    # sums over the 3 components written out: numpy's reductions over a last axis of 3 cost
    # several times the arithmetic (the same sums, in the same order)
    cos_num = u[..., 0] * w[..., 0] + u[..., 1] * w[..., 1] + u[..., 2] * w[..., 2]
    sin_num = _safe_norm(np.cross(u, w))
    ok = (edge_faces < nf_cap) & (sin_num > 0)
    cot = np.where(ok, cos_num / np.where(ok, sin_num, 1.0), 0.0)
    cot = (0.5 * np.sum(cot, -1) * (np.arange(edge_capacity)[None] < n_edges[:, None])).astype(np.float32)
    # area-weighted unit normals of the real faces (the host definition, mesh.host.vertex_normals,
    # on all patches at once: each patch's vertices get their own faces' sums, in the same order)
    real = np.arange(nf_cap)[None] < n_faces[:, None]
    faces = (pf.astype(np.int64) + (np.arange(n_patch) * nv_cap)[:, None, None])[real]
    normals = vertex_normals(pv.reshape(-1, 3), faces).astype(np.float32).reshape(n_patch, nv_cap, 3)
    return edges, n_edges, opp, nbr, count, cot, normals, error


# patches per call of :func:`patch_geometry` (its temporaries stay a few tens of MB)
GEOMETRY_CHUNK = 256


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
    fits = [i for i, p in enumerate(patches) if len(p.vert_ids) <= nv_cap and len(p.faces) <= nf_cap]
    parts = [_padded_patches(v, [patches[i] for i in fits[s:s + GEOMETRY_CHUNK]], lam, (nv_cap, nf_cap, ne_cap))
             for s in range(0, len(fits), GEOMETRY_CHUNK)]
    good = np.concatenate([part.pop("good") for part in parts]) if parts else np.zeros(0, bool)
    if not good.any():
        return dict(kept=np.zeros(0, np.int64))
    # (a patch that fails the topology check is rare: the copy that drops it only then)
    out = {k: np.concatenate([part[k] for part in parts]) for k in parts[0]}
    out["kept"] = np.asarray(fits, np.int64)
    return out if good.all() else {k: rows_where(x, good) for k, x in out.items()}


def _padded_patches(v, patches: list[Patch], lam: float, capacities) -> dict:
    """:func:`patch_inputs`'s arrays of ``patches`` (all within the capacities), with ``good``:
    which passed the topology check."""
    nv_cap, nf_cap, ne_cap = capacities
    n_patch = len(patches)
    n = np.asarray([len(p.vert_ids) for p in patches], np.int64)
    m = np.asarray([len(p.faces) for p in patches], np.int64)
    seed = np.asarray([p.seed_vertex for p in patches], np.int64)
    vids = np.concatenate([p.vert_ids for p in patches]).astype(np.int64)
    # each vertex's and face's row in the flat [P * capacity] tables
    vrow = np.repeat(np.arange(n_patch) * nv_cap - (np.cumsum(n) - n), n) + np.arange(len(vids))
    frow = np.repeat(np.arange(n_patch) * nf_cap - (np.cumsum(m) - m), m) + np.arange(int(m.sum()))
    pv = np.zeros((n_patch * nv_cap, 3), np.float32)
    pv[vrow] = (rows_at(v, vids) - rows_at(v, np.repeat(seed, n))) / lam
    pv = pv.reshape(n_patch, nv_cap, 3)
    pf = np.full((n_patch * nf_cap, 3), nv_cap, np.int32)
    pf[frow] = np.concatenate([p.faces for p in patches])
    pf = pf.reshape(n_patch, nf_cap, 3)
    vid = np.full(n_patch * nv_cap + 1, -1, np.int64)       # and a -1 for the sentinel vertex
    vid[vrow] = vids
    edges, n_edges, opp, nbr, count, cot, normals, err = patch_geometry(pv, pf, n, m, ne_cap)
    # full-mesh ids of each patch edge; the padding edges hold the sentinel and get -1
    at = np.where(edges < nv_cap, edges + (np.arange(n_patch) * nv_cap)[:, None, None], n_patch * nv_cap)
    interior = (count == 2) & (np.arange(ne_cap)[None] < n_edges[:, None])
    return dict(
        verts=pv, normals=normals, n_verts=n.astype(np.int32), n_faces=m.astype(np.int32),
        n_edges=n_edges.astype(np.int32), faces=pf, edges=edges.astype(np.int32),
        edge_quads=np.concatenate([edges, opp], -1).astype(np.int32),
        edge_neighbors=nbr.astype(np.int32), cot_weights=cot.astype(np.float32),
        vert_ids=vid[:-1].reshape(n_patch, nv_cap).astype(np.int32), seed_vertex=seed.astype(np.int32),
        edge_global=vid[at], edge_interior=interior, good=err == 0)
