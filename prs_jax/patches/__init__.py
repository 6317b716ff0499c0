"""Patches: Poisson-disk seeds, connected sub-meshes around them, padding into fixed buckets.

Paper Section 3.1 ("Patch and Feature Selection") and the appendix parameters: seeds at mean
spacing ``16 λ``, patches within ``32 λ`` of each seed capped at ``n_v`` vertices (500 or 2000).
Host side (numpy/scipy); the per-patch topology, at one fixed capacity per patch size, is the
mesh core's computed in numpy for many patches at once (:mod:`prs_jax.patches.inputs`).

Choices (documented here, tested in tests/patches/test_data_pipeline.py):

* Distance from the seed is the shortest-path distance along mesh edges (Dijkstra bounded by the
  radius), so patches never jump across thin walls. The ``n_v`` nearest vertices are kept.
* The patch holds every face whose three vertices are kept; vertices left without a face are
  dropped. Maps back to the full mesh (``vert_ids``, ``face_ids``) are stored with each patch.
* Poisson-disk seeds: dart throwing in random (seeded) order over mesh vertices with a KD-tree,
  accepting a vertex when no accepted seed is closer than the spacing.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from prs_jax.mesh.host import face_areas, rows_at, unique_edges, vertex_faces

PATCH_CAPACITIES = {
    # n_v: (vertex, face, edge) capacities
    500: (512, 1024, 1600),
    2000: (2048, 4096, 6272),
}


def capacities_for(n_v: int) -> tuple[int, int, int]:
    """Fixed padding buckets for patches of at most ``n_v`` vertices."""
    if n_v in PATCH_CAPACITIES:
        return PATCH_CAPACITIES[n_v]
    vc = int(2 ** np.ceil(np.log2(n_v)))
    return vc, 2 * vc, int(3.1 * vc)


def poisson_disk_seeds(verts: np.ndarray, spacing: float, *, seed: int,
                       max_seeds: int = 1000) -> np.ndarray:
    """Indices of seed vertices, no two closer than ``spacing`` (world units).

    Dart throwing over the vertices in a seeded random order (a vertex-restricted Poisson disk
    sample); stops at ``max_seeds``. Deterministic in ``seed``.
    """

    v = np.asarray(verts, np.float64)
    order = np.random.default_rng(seed).permutation(len(v))
    tree = cKDTree(v)
    blocked = np.zeros(len(v), bool)
    seeds = []
    for i in order:
        if blocked[i]:
            continue
        seeds.append(i)
        if len(seeds) >= max_seeds:
            break
        blocked[tree.query_ball_point(v[i], spacing)] = True
    return np.asarray(seeds, np.int64)


def edge_graph(verts, faces):
    """Sparse (CSR) graph of the mesh edges weighted by their lengths (for geodesic balls)."""
    e = unique_edges(faces)[0]
    w = np.linalg.norm(verts[e[:, 0]] - verts[e[:, 1]], axis=1)
    w = np.maximum(w, 1e-12)
    n = len(verts)
    g = coo_matrix((np.concatenate([w, w]), (np.concatenate([e[:, 0], e[:, 1]]),
                                            np.concatenate([e[:, 1], e[:, 0]]))), shape=(n, n))
    return g.tocsr()


def _ranges(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Concatenation of ``arange(lo[i], hi[i])`` for all i (vectorised)."""
    n = hi - lo
    total = int(n.sum())
    if total == 0:
        return np.zeros(0, np.int64)
    starts = np.repeat(lo - np.concatenate([[0], np.cumsum(n)[:-1]]), n)
    return starts + np.arange(total)


@dataclasses.dataclass(frozen=True)
class Patch:
    """One patch: indices into the full mesh. ``faces`` are local (into ``vert_ids``)."""

    seed_vertex: int
    vert_ids: np.ndarray   # i64[n]
    face_ids: np.ndarray   # i64[m]
    faces: np.ndarray      # i64[m, 3] local indices


def first_search_radius(v, f, max_verts: int, margin: float = 1.5) -> float:
    """``margin`` times the radius of a flat disc holding ``max_verts`` vertices at the mesh's mean
    area per vertex: the nearest ``max_verts`` vertices of a seed almost always lie inside it."""
    if not len(f) or not len(v):
        return np.inf
    area = float(face_areas(v, f).sum())
    return margin * float(np.sqrt(max_verts * area / max(len(v), 1) / np.pi))


def _nearest_vertices(v, g, seeds, limit: float, max_verts: int, chunk: int) -> list:
    """Per seed, the global ids of its at most ``max_verts`` nearest vertices within edge-path
    distance ``limit`` (ties at the cut broken by id)."""
    out: list = [None] * len(seeds)
    # Seeds are taken in chunks of nearby ones (raster order of cells of two limits), and each
    # chunk's Dijkstra runs on the sub-graph of the vertices within ``limit`` (Euclidean) of
    # one of its seeds: a path no longer than the limit never leaves that ball, so the
    # distances are the same as on the whole graph, but the cost and the dense [chunk, V]
    # distance rows no longer grow with the mesh (the covering was quadratic in its size).
    by_x = np.argsort(v[:, 0], kind="stable")
    xs = v[by_x, 0]
    cell = np.floor(v[seeds] / (2 * limit)).astype(np.int64)      # [S, 3], also when S = 0
    order = np.lexsort((cell[:, 2], cell[:, 1], cell[:, 0]))
    pad = limit * (1 + 1e-9)
    for start in range(0, len(seeds), chunk):
        which = order[start:start + chunk]
        block = seeds[which]
        # the chunk's bounding box grown by the limit holds every seed's ball: the slab of
        # x-sorted vertices, then y and z
        lo, hi = v[block].min(0) - pad, v[block].max(0) + pad
        slab = by_x[np.searchsorted(xs, lo[0]):np.searchsorted(xs, hi[0], side="right")]
        yz = rows_at(v, slab)[:, 1:]
        inside = np.all((yz >= lo[1:]) & (yz <= hi[1:]), axis=1)
        sub = np.sort(slab[inside])
        local_seed = np.searchsorted(sub, block)
        dist = dijkstra(g[sub][:, sub], indices=local_seed, limit=limit)
        for row, at in zip(dist, which):
            cand = np.nonzero(np.isfinite(row))[0]
            if len(cand) > max_verts:    # ties at the cut keep the lower ids (``sub`` is sorted)
                cand = cand[np.argsort(row[cand], kind="stable")[:max_verts]]
            out[at] = sub[cand]
    return out


def extract_patches(verts, faces, seeds, *, radius: float, max_verts: int,
                    chunk: int = 64, graph=None, search_radius: float | None = None,
                    faces_of=None) -> list[Patch]:
    """Connected sub-meshes within ``radius`` (edge-path distance) of each seed, capped at
    ``max_verts`` vertices (the nearest ones). Returns one :class:`Patch` per seed (patches with
    fewer than 3 faces are skipped). ``graph``: the mesh's :func:`edge_graph`, when the caller
    extracts several batches from one mesh.

    The search first runs to ``search_radius`` (default :func:`first_search_radius`, about 15λ for
    500-vertex patches on a marching-cubes mesh, where ``radius`` is 32λ): a seed that finds
    ``max_verts`` vertices there has found its nearest ones, exactly; the others search again
    to ``radius``. The patches are those of a single search to ``radius``
    (tests/patches/test_data_pipeline.py), for about a fifth of the ball. ``faces_of``: the
    mesh's :func:`~prs_jax.mesh.host.vertex_faces` (with ``graph`` and ``search_radius``, what a caller that
    extracts several batches from one mesh computes once)."""

    v = np.asarray(verts, np.float64)
    f = np.asarray(faces, np.int64)
    g = edge_graph(v, f) if graph is None else graph
    seeds = np.asarray(seeds, np.int64)
    first = first_search_radius(v, f, max_verts) if search_radius is None else float(search_radius)
    first = min(first, float(radius))
    near = _nearest_vertices(v, g, seeds, first, max_verts, chunk)
    if first < radius:
        redo = np.asarray([i for i, c in enumerate(near) if len(c) < max_verts], np.int64)
        if len(redo):
            for i, c in zip(redo, _nearest_vertices(v, g, seeds[redo], float(radius), max_verts, chunk)):
                near[i] = c
    # vertex -> incident faces (CSR), so a patch's faces are found from its own vertices: the
    # cost per patch is its size, not the mesh's (a full face scan per patch made the covering
    # quadratic in the mesh size)
    corner_face, vf_start = vertex_faces(f, len(v)) if faces_of is None else faces_of
    patches = []
    for s, cand in zip(seeds, near):
        # a face is listed once per corner at a kept vertex: the faces listed three times are
        # those with every corner kept (after one sort, a run of three)
        listed = np.sort(corner_face[_ranges(vf_start[cand], vf_start[cand + 1])])
        face_ids = listed[2:][listed[2:] == listed[:-2]]
        if len(face_ids) < 3:
            continue
        pf = rows_at(f, face_ids)
        used = np.unique(pf)
        # local ids by binary search in the sorted ``used`` (a V-sized lookup table per
        # patch made the covering quadratic in the mesh size)
        patches.append(Patch(seed_vertex=int(s), vert_ids=used, face_ids=face_ids,
                             faces=np.searchsorted(used, pf)))
    return patches                # in the order of the seeds
