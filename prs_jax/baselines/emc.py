"""Extended Marching Cubes (Kobbelt, Botsch, Schwanecke, Seidel, SIGGRAPH 2001), host-side numpy.

EMC is marching cubes with a feature test per cell: where the surface normals at a cell's edge
intersections spread by more than the sharpness angle (30°, the paper's setting), the cell's
triangles are replaced by a fan around one new *feature point*, the minimiser of the quadric of
the tangent planes at the intersections, and edges between the fans of neighbouring feature
cells are then flipped so that the mesh follows the feature line. Here:

1. MC33 (:func:`prs_jax.coarse.marching_cubes_33`) gives the base triangulation; every MC
   triangle lies in one cell (its centroid's cell);
2. the normal at each MC vertex is the normalised SDF gradient (central differences on the
   grid, trilinearly interpolated; as in :mod:`~prs_jax.baselines.dual_contouring`);
3. per cell, each edge-connected component of its triangles is one sheet; a sheet is a feature
   when the largest angle between two of its normals exceeds ``sharp_angle``; it is a *corner*
   when some normal is also far from the plane of the two most different normals (Kobbelt's
   second test, ``corner_angle``), otherwise an *edge*;
4. the feature point solves the sheet's quadric ``sum_i (n_i . (x - p_i))^2`` by SVD about the
   mass point, keeping rank 2 for an edge and 3 for a corner (the truncation Kobbelt uses), and
   is clamped to the cell;
5. the sheet's triangles become a fan from the feature point to its boundary loop (sheets whose
   boundary is not a single loop are left as they are);
6. every edge whose two opposite vertices are both feature points is flipped to join them,
   unless that edge already exists.

The result is closed and oriented where MC33's is; flips are not checked for fold-overs (the
original method does not check them either), so the benchmark's invariant columns report what
happens.
"""

from __future__ import annotations

import numpy as np

from prs_jax.baselines.dual_contouring import trilinear
from prs_jax.coarse.extract import marching_cubes_33

__all__ = ["extended_marching_cubes"]


def _vertex_normals(grid: np.ndarray, idx: np.ndarray) -> np.ndarray:
    grad = np.stack(np.gradient(grid), axis=-1)
    n = trilinear(grad, idx)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)


def _sheets(tris: np.ndarray) -> list[np.ndarray]:
    """Edge-connected components of a handful of triangles (rows of ``tris``)."""
    n = len(tris)
    parent = list(range(n))

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    seen = {}
    for t, tri in enumerate(tris):
        for a, b in ((tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0])):
            key = (min(a, b), max(a, b))
            if key in seen:
                ra, rb = find(seen[key]), find(t)
                if ra != rb:
                    parent[ra] = rb
            else:
                seen[key] = t
    roots = np.array([find(i) for i in range(n)])
    return [np.flatnonzero(roots == r) for r in np.unique(roots)]


def _boundary_loop(tris: np.ndarray):
    """The oriented boundary of a triangle sheet as one vertex loop, or None when it is not a
    single simple loop."""
    directed = {}
    for tri in tris:
        for a, b in ((tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0])):
            directed[(int(a), int(b))] = True
    nxt = {}
    for a, b in directed:
        if (b, a) not in directed:
            if a in nxt:
                return None
            nxt[a] = b
    if not nxt:
        return None
    start = next(iter(nxt))
    loop = [start]
    while True:
        v = nxt.get(loop[-1])
        if v is None:
            return None
        if v == start:
            break
        loop.append(v)
        if len(loop) > len(nxt):
            return None
    return loop if len(loop) == len(nxt) else None


def _feature_point(p: np.ndarray, n: np.ndarray, sharp_cos: float, corner_cos: float):
    """(point, kind) of one sheet, kind 0 = no feature, 1 = edge, 2 = corner."""
    dots = n @ n.T
    i, j = np.unravel_index(np.argmin(dots), dots.shape)
    if dots[i, j] >= sharp_cos:
        return None, 0
    axis = np.cross(n[i], n[j])
    axis /= max(np.linalg.norm(axis), 1e-30)
    corner = np.max(np.abs(n @ axis)) > corner_cos
    rank = 3 if corner else 2
    mass = p.mean(0)
    b = np.einsum("ij,ij->i", n, p - mass)
    u, s, vt = np.linalg.svd(n, full_matrices=False)
    inv = np.zeros_like(s)
    inv[:rank] = 1.0 / np.maximum(s[:rank], 1e-12)
    x = mass + vt.T @ (inv * (u.T @ b))
    return x, 1 + int(corner)


def extended_marching_cubes(sdf_grid, origin, voxel_size, *, mc_verts=None, mc_faces=None,
                            sharp_angle: float = 30.0, corner_angle: float = 60.0,
                            flip: bool = True, **params):
    """EMC of the zero level set (the common baseline signature; see the module docstring).

    Args:
      sdf_grid, origin, voxel_size: the SDF grid (negative inside) and its placement.
      mc_verts, mc_faces: the MC33 mesh of this grid, when already extracted.
      sharp_angle: degrees; a sheet is a feature when two normals differ by more than this.
      corner_angle: degrees; a feature is a corner when a normal is further than
        ``90 - corner_angle`` from the plane of the two most different normals.
      flip: run step 6 (the feature-edge flips).

    Returns:
      verts f64[V, 3] (world), faces i32[F, 3] outward.
    """
    g = np.asarray(sdf_grid, np.float64)
    if mc_verts is None or mc_faces is None:
        mc_verts, mc_faces = marching_cubes_33(g, origin, voxel_size)
    origin = np.asarray(origin, np.float64)
    idx = (np.asarray(mc_verts, np.float64) - origin) / voxel_size  # index space
    faces = np.asarray(mc_faces, np.int64)
    normals = _vertex_normals(g, idx)
    n_cells = np.asarray(g.shape) - 1
    cell = np.clip(np.floor(idx[faces].mean(1)).astype(np.int64), 0, n_cells - 1)
    cell_lin = np.ravel_multi_index(tuple(cell.T), tuple(n_cells))

    # cheap screen: a cell can hold a feature only if a normal is far from the cell's mean
    sharp_cos = float(np.cos(np.radians(sharp_angle)))
    corner_cos = float(np.cos(np.radians(90.0 - corner_angle)))
    order = np.argsort(cell_lin, kind="stable")
    sorted_cells = cell_lin[order]
    starts = np.flatnonzero(np.r_[True, sorted_cells[1:] != sorted_cells[:-1]])
    ends = np.r_[starts[1:], len(order)]
    fn = normals[faces].sum(1)  # [F, 3] per-face sum of vertex normals
    cell_mean = np.add.reduceat(fn[order], starts, axis=0)
    cell_mean /= np.maximum(np.linalg.norm(cell_mean, axis=1, keepdims=True), 1e-30)
    per_face_min = np.min(np.einsum("fkc,fc->fk", normals[faces[order]],
                                    np.repeat(cell_mean, ends - starts, axis=0)), axis=1)
    cell_min = np.minimum.reduceat(per_face_min, starts)
    # two normals at angle > θ: at least one is > θ/2 from their bisector, hence from the mean
    # direction of a set containing both only approximately; screen loosely (θ/2 - 5°)
    screen = cell_min < np.cos(np.radians(max(sharp_angle / 2 - 5.0, 1.0)))

    verts = [idx]
    n_new = 0
    keep = np.ones(len(faces), bool)
    new_faces = []
    is_feature = np.zeros(len(idx), bool)
    for s, e in zip(starts[screen], ends[screen]):
        cell_faces = order[s:e]
        tris = faces[cell_faces]
        for sheet in _sheets(tris):
            st = tris[sheet]
            vids = np.unique(st)
            x, kind = _feature_point(idx[vids], normals[vids], sharp_cos, corner_cos)
            if kind == 0:
                continue
            loop = _boundary_loop(st)
            if loop is None:
                continue
            c = cell[cell_faces[0]]
            x = np.clip(x, c, c + 1.0)
            vnew = len(idx) + n_new
            n_new += 1
            verts.append(x[None])
            keep[cell_faces[sheet]] = False
            new_faces.extend((loop[k], loop[(k + 1) % len(loop)], vnew) for k in range(len(loop)))
    is_feature = np.r_[is_feature, np.ones(n_new, bool)]
    all_verts = np.concatenate(verts)
    out = np.concatenate([faces[keep], np.asarray(new_faces, np.int64).reshape(-1, 3)])
    if flip and n_new:
        out = _flip_feature_edges(out, is_feature)
    return origin[None, :] + voxel_size * all_verts, out.astype(np.int32)


def _flip_feature_edges(faces: np.ndarray, is_feature: np.ndarray) -> np.ndarray:
    """Flip every interior edge whose two opposite vertices are feature points (step 6)."""
    f = faces.copy()
    he_from = f.reshape(-1)
    he_to = np.roll(f, -1, axis=1).reshape(-1)
    opp = np.roll(f, -2, axis=1).reshape(-1)  # vertex opposite each half-edge
    lo, hi = np.minimum(he_from, he_to), np.maximum(he_from, he_to)
    key = lo * (int(f.max()) + 1) + hi
    order = np.argsort(key, kind="stable")
    ks = key[order]
    pair = np.flatnonzero(ks[1:] == ks[:-1])
    _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    valid = counts[inverse] == 2  # per half-edge: its edge has exactly two faces
    h1, h2 = order[pair], order[pair + 1]
    ok = valid[h1] & is_feature[opp[h1]] & is_feature[opp[h2]]
    h1, h2 = h1[ok], h2[ok]
    c, d = opp[h1], opp[h2]
    m = int(f.max()) + 1
    new_key = np.minimum(c, d) * m + np.maximum(c, d)
    ok = (c != d) & ~np.isin(new_key, key)         # the new edge must not exist already
    h1, h2, c, d, new_key = h1[ok], h2[ok], c[ok], d[ok], new_key[ok]
    # each new edge is made once (its first candidate); a face touched by two candidates flips
    # neither (cannot happen after step 5: a face holds at most one feature point)
    fa, fb = h1 // 3, h2 // 3
    first = np.zeros(len(h1), bool)
    first[np.unique(new_key, return_index=True)[1]] = True
    face_seen = np.concatenate([fa, fb])
    _, idx, cnt = np.unique(face_seen, return_index=True, return_counts=True)
    single = np.zeros(len(face_seen), bool)
    single[idx[cnt == 1]] = True
    once = single[: len(h1)] & single[len(h1):]  # faces touched by one candidate only
    keep = first & once
    fa, fb, c, d = fa[keep], fb[keep], c[keep], d[keep]
    u, v = he_from[h1[keep]], he_to[h1[keep]]      # fa = (u, v, c), fb = (v, u, d)
    f[fa] = np.stack([u, d, c], 1)
    f[fb] = np.stack([v, c, d], 1)
    return f
