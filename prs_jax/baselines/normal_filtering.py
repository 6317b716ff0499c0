"""Feature-preserving normal filtering of a mesh (post-processing of MC33), vectorised numpy.

Host-side, not jittable. Both filters alternate a face-normal filtering step with the vertex
update of Sun et al. 2007 / Zheng et al. 2010 (each vertex moves so that its incident faces
become orthogonal to their filtered normals):

    x_i <- x_i + 1/|F_i| sum_{f in F_i} n_f (n_f . (c_f - x_i))

* :func:`bilateral_normal_filter` — Zheng, Fu, Au, Tai, "Bilateral Normal Filtering for Mesh
  Denoising" (TVCG 2010), local iterative scheme:
  ``n_i <- normalize(sum_{j in N(i)} A_j W_s(|c_i - c_j|) W_r(|n_i - n_j|) n_j)``, Gaussian
  weights, N(i) the faces sharing a vertex with face i (and i itself); σ_s = the mean distance
  between the centroids of edge-adjacent faces, σ_r = 0.35; 20 normal iterations, then 10
  vertex iterations.
* :func:`guided_normal_filter` — Zhang, Deng, Zhang, Bouaziz, Liu, "Guided Mesh Normal
  Filtering" (PG 2015), local scheme: per face a guidance normal, the area-weighted mean normal
  of the most consistent patch containing it (patches = vertex rings with their centre face;
  consistency H(P) = max pairwise normal difference x max / (eps + sum) of the normal
  differences across the patch's inner edges); then a joint bilateral filter whose range weight
  compares guidance normals. Defaults follow the authors' released implementation: neighbours
  within 2 x the mean adjacent-centroid distance (found here with a KD-tree ball on centroids
  rather than their ring-grown region), σ_s = 1 x that mean distance, σ_r = 0.35, 20 normal
  iterations, each followed by 10 vertex iterations (the vertices are updated immediately,
  and guidance, centroids and σ_s are recomputed from the updated mesh every iteration).

Connectivity is unchanged, so a closed oriented manifold stays one (vertices only move).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from prs_jax.coarse import marching_cubes_33
from prs_jax.mesh import host

__all__ = ["bilateral_normal_filter", "guided_normal_filter", "update_vertices",
           "face_normals_areas"]


def face_normals_areas(verts, faces):
    """Unit face normals f64[F, 3] and areas f64[F] (degenerate faces get a zero normal)."""
    return host.face_normals(verts, faces)[0], host.face_areas(verts, faces)


def _vertex_ring_pairs(faces, n_verts):
    """(i, j) pairs of faces sharing at least one vertex, i == j included (COO, sorted by i)."""
    nf = len(faces)
    inc = sp.csr_matrix((np.ones(3 * nf), (np.repeat(np.arange(nf), 3), faces.reshape(-1))),
                        shape=(nf, n_verts))
    adj = (inc @ inc.T).tocoo()
    order = np.lexsort((adj.col, adj.row))
    return adj.row[order].astype(np.int64), adj.col[order].astype(np.int64)


def _edge_adjacent_pairs(faces):
    """(i, j) pairs of faces sharing an edge, both directions (manifold edges only)."""
    nf = len(faces)
    he = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    owner = np.tile(np.arange(nf), 3)
    key = np.sort(he, axis=1)
    key = key[:, 0].astype(np.int64) * (int(faces.max()) + 1) + key[:, 1]
    order = np.argsort(key, kind="stable")
    k, o = key[order], owner[order]
    same = k[1:] == k[:-1]
    first = np.concatenate([[False], same[:-1]])  # start of a run of > 2: skip
    last = np.concatenate([same[1:], [False]])
    pair = same & ~first & ~last
    a, b = o[:-1][pair], o[1:][pair]
    return np.concatenate([a, b]), np.concatenate([b, a])


def _centroids(verts, faces):
    return verts[faces].mean(axis=1)


def _mean_adjacent_distance(centroids, ea, eb):
    if len(ea) == 0:
        return 1.0
    return float(np.linalg.norm(centroids[ea] - centroids[eb], axis=1).mean())


def update_vertices(verts, faces, normals, iterations: int = 10):
    """Vertex update towards faces orthogonal to ``normals`` (see the module docstring)."""
    v = np.asarray(verts, np.float64).copy()
    nf = len(faces)
    fidx = np.repeat(np.arange(nf), 3)
    vidx = faces.reshape(-1)
    valence = np.bincount(vidx, minlength=len(v)).astype(np.float64)
    valence[valence == 0] = 1.0
    nn = normals[fidx]
    for _ in range(iterations):
        c = _centroids(v, faces)[fidx]
        step = nn * np.einsum("ij,ij->i", nn, c - v[vidx])[:, None]
        v += np.stack([np.bincount(vidx, step[:, k], minlength=len(v)) for k in range(3)],
                      1) / valence[:, None]
    return v


def _weighted_normal_sum(i, j, weight, normals, nf):
    out = np.stack([np.bincount(i, weight * normals[j, k], minlength=nf) for k in range(3)], 1)
    return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-300)


def bilateral_normal_filter(sdf_grid=None, origin=None, voxel_size=None, *, mc_verts=None,
                            mc_faces=None, sigma_r: float = 0.35, sigma_s_scale: float = 1.0,
                            normal_iterations: int = 20, vertex_iterations: int = 10, **params):
    """BNF of the MC33 mesh (computed from the grid when ``mc_verts`` is None). See module doc.

    Returns ``(verts f64[V, 3], faces i32[F, 3])`` with the input connectivity.
    """
    verts, faces = _mc_input(sdf_grid, origin, voxel_size, mc_verts, mc_faces)
    nf = len(faces)
    i, j = _vertex_ring_pairs(faces, len(verts))
    ea, eb = _edge_adjacent_pairs(faces)
    normals, areas = face_normals_areas(verts, faces)
    cen = _centroids(verts, faces)
    sigma_s = sigma_s_scale * _mean_adjacent_distance(cen, ea, eb)
    ws = areas[j] * np.exp(-0.5 * np.sum((cen[i] - cen[j]) ** 2, 1) / sigma_s**2)
    for _ in range(normal_iterations):
        wr = np.exp(-0.5 * np.sum((normals[i] - normals[j]) ** 2, 1) / sigma_r**2)
        normals = _weighted_normal_sum(i, j, ws * wr, normals, nf)
    return update_vertices(verts, faces, normals, vertex_iterations), faces.astype(np.int32)


def _patch_structure(pi, pj, ea, eb, nf, chunk: int = 1 << 22):
    """Index arrays of the guidance patches, fixed over iterations (connectivity is fixed).

    Patch P_k = faces ``pj[pi == k]`` (pi sorted). Returns the chunks of member pairs (for the
    max pairwise normal difference) and the (inner edge, patch) incidences.
    """
    starts = np.searchsorted(pi, np.arange(nf + 1))
    sizes = np.diff(starts).astype(np.int64)
    n_pairs = sizes * (sizes + 1) // 2  # member pairs (a <= b), >= 1 (the centre face)
    csum = np.concatenate([[0], np.cumsum(n_pairs)])
    bounds = [0]
    while bounds[-1] < nf:  # patch ranges with about ``chunk`` member pairs each
        nxt = int(np.searchsorted(csum, csum[bounds[-1]] + chunk, side="right")) - 1
        bounds.append(min(nf, max(nxt, bounds[-1] + 1)))
    pair_chunks = []
    for k0, k1 in zip(bounds[:-1], bounds[1:]):
        sz = sizes[k0:k1]
        rep = np.repeat(np.arange(k0, k1), sz * sz)
        local = np.arange(int((sz * sz).sum())) - np.repeat(np.cumsum(sz * sz) - sz * sz, sz * sz)
        s_rep = np.repeat(sz, sz * sz)
        ia, ib = local // s_rep, local % s_rep
        keep = ia <= ib
        a = pj[starts[rep[keep]] + ia[keep]].astype(np.int32)
        b = pj[starts[rep[keep]] + ib[keep]].astype(np.int32)
        seg = (np.cumsum(n_pairs[k0:k1]) - n_pairs[k0:k1])
        pair_chunks.append((k0, k1, a, b, seg))
    member = sp.csr_matrix((np.ones(len(pi)), (pi, pj)), shape=(nf, nf))
    half = ea < eb
    ua, ub = ea[half], eb[half]
    # P_k holds a iff k is in ring(a) (symmetric), so an edge (a, b) is inner to the patches in
    # ring(a) and ring(b) both
    both = member[ua].multiply(member[ub]).tocoo()
    order = np.argsort(both.col, kind="stable")
    patch_of = both.col[order].astype(np.int64)
    patches, first = np.unique(patch_of, return_index=True)
    return dict(pair_chunks=pair_chunks, ua=ua, ub=ub,
                edge_of=both.row[order].astype(np.int64), patch_of=patch_of,
                inner_patches=patches, inner_first=first)


def _patch_consistency(pi, pj, structure, normals, areas, nf):
    """Per patch: H(P) = max pairwise difference x max / (eps + sum) of inner-edge
    differences (Zhang et al. 2015, eq. 3), and the area-weighted mean normal."""
    mean = _weighted_normal_sum(pi, pj, areas[pj], normals, nf)
    max_diff = np.zeros(nf)
    for k0, k1, a, b, seg in structure["pair_chunks"]:
        d = np.linalg.norm(normals[a] - normals[b], axis=1)
        max_diff[k0:k1] = np.maximum.reduceat(d, seg)
    d_edge = np.linalg.norm(normals[structure["ua"]] - normals[structure["ub"]], axis=1)
    e_idx, k_idx = structure["edge_of"], structure["patch_of"]
    sum_tv = np.bincount(k_idx, d_edge[e_idx], minlength=nf)
    max_tv = np.zeros(nf)
    if len(e_idx):
        max_tv[structure["inner_patches"]] = np.maximum.reduceat(d_edge[e_idx],
                                                                 structure["inner_first"])
    return max_diff * max_tv / (sum_tv + 1e-9), mean


def guided_normal_filter(sdf_grid=None, origin=None, voxel_size=None, *, mc_verts=None,
                         mc_faces=None, sigma_r: float = 0.35, sigma_s_scale: float = 1.0,
                         radius_scale: float = 2.0, normal_iterations: int = 20,
                         vertex_iterations: int = 10, **params):
    """GNF of the MC33 mesh (computed from the grid when ``mc_verts`` is None). See module doc.

    Returns ``(verts f64[V, 3], faces i32[F, 3])`` with the input connectivity.
    """
    verts, faces = _mc_input(sdf_grid, origin, voxel_size, mc_verts, mc_faces)
    nf = len(faces)
    pi, pj = _vertex_ring_pairs(faces, len(verts))  # guidance patches (sorted by pi)
    ea, eb = _edge_adjacent_pairs(faces)
    cen = _centroids(verts, faces)
    radius = radius_scale * _mean_adjacent_distance(cen, ea, eb)
    structure = _patch_structure(pi, pj, ea, eb, nf)
    pairs = cKDTree(cen).query_pairs(radius, output_type="ndarray")
    ni = np.concatenate([pairs[:, 0], pairs[:, 1], np.arange(nf)])
    nj = np.concatenate([pairs[:, 1], pairs[:, 0], np.arange(nf)])
    v = np.asarray(verts, np.float64)
    for _ in range(normal_iterations):
        normals, areas = face_normals_areas(v, faces)
        cen = _centroids(v, faces)
        sigma_s = sigma_s_scale * _mean_adjacent_distance(cen, ea, eb)
        h, patch_mean = _patch_consistency(pi, pj, structure, normals, areas, nf)
        # guidance of face i: the mean normal of the most consistent patch P_k with k in ring(i)
        order = np.lexsort((h[pj], pi))  # within each face's ring, lowest H first
        first = np.searchsorted(pi[order], np.arange(nf))
        guide = patch_mean[pj[order][first]]
        ws = np.exp(-0.5 * np.sum((cen[ni] - cen[nj]) ** 2, 1) / sigma_s**2)
        wr = np.exp(-0.5 * np.sum((guide[ni] - guide[nj]) ** 2, 1) / sigma_r**2)
        filtered = _weighted_normal_sum(ni, nj, areas[nj] * ws * wr, normals, nf)
        v = update_vertices(v, faces, filtered, vertex_iterations)
    return v, faces.astype(np.int32)


def _mc_input(sdf_grid, origin, voxel_size, mc_verts, mc_faces):
    if mc_verts is not None and mc_faces is not None:
        return np.asarray(mc_verts, np.float64), np.asarray(mc_faces, np.int64)
    if sdf_grid is None:
        raise ValueError("pass an SDF grid or the MC33 mesh (mc_verts, mc_faces)")

    v, f = marching_cubes_33(sdf_grid, origin, voxel_size)
    return v, f.astype(np.int64)
