"""Padded network inputs for a list of patches (shared by the data pipeline and inference).

Host side: the per-patch topology is computed by the jitted mesh core at one fixed capacity
``(Nv, Nf, Ne)``, so all patches of a size share one compilation.
"""

from __future__ import annotations

import jax
import numpy as np

from prs_jax.mesh import PaddedMesh, compute_topology, cotangent_weights, vertex_normals
from prs_jax.mesh.host import edge_keys  # noqa: F401 - re-exported for old callers
from prs_jax.patches import Patch, capacities_for

_TOPO_CACHE: dict = {}


def _patch_topology_fn(nv: int, nf: int, ne: int):


    @jax.jit
    def fn(verts, faces, n_verts, n_faces):
        mesh = PaddedMesh(verts=verts, faces=faces, n_verts=n_verts, n_faces=n_faces,
                          error=jax.numpy.int32(0), edge_capacity=ne)
        topo = compute_topology(mesh)
        return (topo.edges, topo.n_edges, topo.edge_opposite, topo.edge_neighbors,
                topo.edge_face_count, cotangent_weights(mesh, topo), vertex_normals(mesh),
                topo.error)

    return fn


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
    key = (nv_cap, nf_cap, ne_cap)
    if key not in _TOPO_CACHE:
        _TOPO_CACHE[key] = _patch_topology_fn(*key)
    topo_fn = _TOPO_CACHE[key]
    rows, kept = [], []
    for pi, p in enumerate(patches):
        n, m = len(p.vert_ids), len(p.faces)
        if n > nv_cap or m > nf_cap:
            continue
        centre = v[p.seed_vertex]
        pv = np.zeros((nv_cap, 3), np.float32)
        pv[:n] = (v[p.vert_ids] - centre) / lam
        pf = np.full((nf_cap, 3), nv_cap, np.int32)
        pf[:m] = p.faces
        # to numpy at once: slicing a device array by a per-patch length compiles a new
        # gather for every distinct length (seconds per CLI call)
        edges, n_edges, opp, nbr, count, cot, normals, err = (
            np.asarray(x) for x in topo_fn(pv, pf, np.int32(n), np.int32(m)))
        if int(err) != 0:
            continue
        ne = int(n_edges)
        edges = np.asarray(edges)
        eg = np.full((ne_cap, 2), -1, np.int64)
        eg[:ne] = p.vert_ids[edges[:ne]]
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
