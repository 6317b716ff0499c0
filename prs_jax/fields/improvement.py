"""Normals consistency ``nc`` and the surface improvement field ``s`` (eq. 2, appendix).

Host side (numpy + ``igl.point_mesh_squared_distance``), vectorised over faces and edges.

Sampling: every triangle gets the same stratified barycentric pattern of ``k*k`` points (the
centroids of its ``k x k`` subdivision), and per-face averages are combined with **area** weights.
That is the expectation of the paper's uniform sampling (``n_f`` proportional to area,
``w_i = n_i / (n_1 + n_2)``) without its sampling noise, so ``s`` is deterministic and a flip's
two new faces are sampled exactly as densely as the old ones.

Sign convention: the paper writes ``s(e) = nc(e') - nc(e)`` and calls it an *improvement* with
positive labels ``s > α_s``; since ``nc`` measures normal *deviation*, we store
``s(e) = nc(e) - nc(e')`` so that positive values mean "the flip improves normals".
"""

from __future__ import annotations

import igl
import numpy as np

from prs_jax.mesh import allocate
from prs_jax.mesh.host import edge_lookup, rows_at
from prs_jax.mesh.topology import host_topology
from prs_jax.metrics.sampling import closest_points, sample_surface


def barycentric_pattern(k: int) -> np.ndarray:
    """``f64[k*k, 3]`` barycentric centroids of the k x k subdivision of a triangle."""
    pts = []
    for i in range(k):
        for j in range(k - i):
            # upward sub-triangle (i, j), (i+1, j), (i, j+1)
            pts.append(((i + 1 / 3), (j + 1 / 3)))
            if i + j < k - 1:  # downward sub-triangle (i+1, j), (i, j+1), (i+1, j+1)
                pts.append(((i + 2 / 3), (j + 2 / 3)))
    uv = np.array(pts) / k
    return np.stack([1 - uv.sum(1), uv[:, 0], uv[:, 1]], -1)


def triangle_normals_areas(tri: np.ndarray):
    """Unit normals ``f64[..., 3]`` and areas ``f64[...]`` of triangles ``f[..., 3, 3]``."""
    cr = np.cross(tri[..., 1, :] - tri[..., 0, :], tri[..., 2, :] - tri[..., 0, :])
    norm = np.linalg.norm(cr, axis=-1)
    n = cr / np.where(norm > 0, norm, 1.0)[..., None]
    return n, 0.5 * norm


def flip_folds_or_shrinks(new_normals, new_areas, old_normals, mean_area: float, min_area_rel: float):
    """``bool[E]``: isolated flips that are geometrically invalid: a new face (``new_normals
    f[E, 2, 3]``, ``new_areas f[E, 2]``) folds against the two old faces' mean normal
    (``old_normals f[E, 2, 3]``) or is smaller than ``min_area_rel * mean_area``."""
    folds = (np.einsum("ekd,ed->ek", new_normals, old_normals.sum(1)) <= 0).any(1)
    tiny = (new_areas <= min_area_rel * max(mean_area, 1e-300)).any(1)
    return folds | tiny


class GTQuery:
    """Closest-point queries against the GT mesh, returning GT face normals."""

    def __init__(self, gt_verts, gt_faces):
        self.v = np.ascontiguousarray(gt_verts, dtype=np.float64)
        self.f = np.ascontiguousarray(gt_faces, dtype=np.int64)
        self.n, _ = triangle_normals_areas(self.v[self.f])

    def closest(self, points: np.ndarray):

        sq, fid, cp = igl.point_mesh_squared_distance(np.ascontiguousarray(points), self.v, self.f)
        return np.asarray(sq), np.asarray(fid).reshape(-1), np.asarray(cp)

    def normals_at(self, points: np.ndarray) -> np.ndarray:
        return self.n[self.closest(points)[1]]


def triangle_normal_consistency(tri: np.ndarray, gt: GTQuery, *, k: int = 3):
    """``nc`` of arbitrary triangles ``f[T, 3, 3]`` against the GT: mean over ``k*k`` samples of
    ``|n_tri - n_gt(closest(p))|`` (range [0, 2]). Returns ``(nc f64[T], area f64[T])``."""
    bary = barycentric_pattern(k)                                  # [S, 3]
    n, area = triangle_normals_areas(tri)
    pts = np.einsum("sc,tcd->tsd", bary, tri).reshape(-1, 3)        # [T*S, 3]
    ngt = gt.normals_at(pts).reshape(len(tri), len(bary), 3)
    dev = np.linalg.norm(n[:, None, :] - ngt, axis=2).mean(1)
    return dev, area


def face_normal_consistency(verts, faces, gt_verts, gt_faces, *, k: int = 3):
    """``nc(f)`` for every coarse face (appendix eq.), ``f64[F]``, and face areas ``f64[F]``."""
    v = np.asarray(verts, np.float64)
    f = np.asarray(faces, np.int64)
    return triangle_normal_consistency(v[f], GTQuery(gt_verts, gt_faces), k=k)


def edge_flip_quads(verts, faces, *, topology=None):
    """Unique edges and, for each, the flip configuration (host side, via the jitted core).

    Returns a dict of numpy arrays over the ``E`` real edges: ``edges i64[E,2]`` (lo, hi),
    ``faces i64[E,2]`` (f0 where the edge runs lo->hi, f1; -1 if missing), ``opposite i64[E,2]``
    (c in f0, d in f1; -1 if missing), ``interior bool[E]``, ``valid bool[E]``: interior edge
    whose flipped diagonal (c, d) does not exist yet and with ``c != d``, and ``sides i64[E, 4]``:
    the edges (b c), (c a) of f0 and (a d), (d b) of f1 (-1 if missing).

    ``topology`` (optional): the :class:`~prs_jax.mesh.MeshTopology` of a padded mesh whose
    first rows are exactly ``verts`` and ``faces`` (the remeshing loop has it on the device), so
    it is not computed again.
    """
    if topology is None:
        mesh = allocate(verts, faces)
        topology = host_topology(mesh)
        fc, vc = mesh.face_capacity, mesh.vert_capacity
    else:
        fc, vc = topology.face_edges.shape[0], topology.valence.shape[0]
    ne = int(topology.n_edges)
    # everything on the host from here: eager slices of device arrays compile a program each
    edges = np.asarray(topology.edges)[:ne].astype(np.int64)
    ef = np.asarray(topology.edge_faces)[:ne].astype(np.int64)
    opp = np.asarray(topology.edge_opposite)[:ne].astype(np.int64)
    sides = np.asarray(topology.edge_neighbors)[:ne].astype(np.int64)
    interior = (np.asarray(topology.edge_face_count)[:ne] == 2) & ~np.asarray(topology.edge_same_direction)[:ne]
    ef = np.where(ef == fc, -1, ef)
    opp = np.where(opp == vc, -1, opp)
    sides = np.where(sides >= ne, -1, sides)          # Ec marks a missing side
    c, d = opp[:, 0], opp[:, 1]
    exists = edge_lookup(edges, np.stack([np.maximum(c, 0), np.maximum(d, 0)], 1)) >= 0
    valid = interior & (c >= 0) & (d >= 0) & (c != d) & ~exists
    return dict(edges=edges, faces=ef, opposite=opp, interior=interior, valid=valid, sides=sides)


def flipped_triangles(verts, edges, opposite) -> np.ndarray:
    """``f[E, 2, 3, 3]``: the two triangles ``(a, d, c)`` and ``(d, b, c)`` replacing the faces of
    edge ``(a, b)`` (``a -> b`` in f0 = (a, b, c), f1 = (b, a, d)); orientation is preserved."""
    v = np.asarray(verts, np.float64)
    a, b = edges[:, 0], edges[:, 1]
    c, d = np.maximum(opposite[:, 0], 0), np.maximum(opposite[:, 1], 0)
    # one gather of the six corners: stacking gathered corners copies each twice
    return rows_at(v, np.stack([a, d, c, d, b, c], 1)).reshape(len(a), 2, 3, 3)


def surface_improvement(verts, faces, gt_verts, gt_faces, *, k: int = 3, quads=None,
                        min_area_rel: float = 1e-8, face_nc=None, edge_subset=None):
    """Surface improvement ``s(e) = nc(e) - nc(e')`` of every edge's isolated flip (vectorised).

    Args:
      verts, faces: coarse mesh (world units). gt_verts, gt_faces: GT mesh.
      k: samples per triangle are ``k*k``.
      quads: optional precomputed :func:`edge_flip_quads`.
      min_area_rel: flips creating a face with area below ``min_area_rel * mean face area``
        (or folding a face against the old ones) are invalid.
      edge_subset: optional ``bool[E]`` over the sorted unique edges: only these edges are
        evaluated (the others get improvement 0, mask False and ``nc`` 0), and ``face_nc`` only
        on their faces (0 elsewhere). The values of the evaluated edges are exactly those of a
        full call; the data pipeline uses it to label only the edges its patches hold.
    Returns:
      dict: ``edges i64[E,2]``, ``improvement f32[E]`` (0 where invalid), ``mask bool[E]``
      (valid flips), ``nc_edge f64[E]``, ``nc_flipped f64[E]``, ``face_nc f64[F]``.
    """
    v = np.asarray(verts, np.float64)
    f = np.asarray(faces, np.int64)
    q = edge_flip_quads(v, f) if quads is None else quads
    gt = GTQuery(gt_verts, gt_faces)
    ef = q["faces"]
    if edge_subset is not None:
        edge_subset = np.asarray(edge_subset, bool)
        if edge_subset.shape != (len(q["edges"]),):
            raise ValueError(f"edge_subset must be bool[{len(q['edges'])}], got {edge_subset.shape}")
    if face_nc is None and edge_subset is None:
        face_nc, face_area = triangle_normal_consistency(v[f], gt, k=k)
    else:
        face_area = triangle_normals_areas(v[f])[1]
    if face_nc is None:          # only the faces of the evaluated edges
        need = np.zeros(len(f), bool)
        sel = ef[edge_subset]
        need[sel[sel >= 0]] = True
        face_nc = np.zeros(len(f))
        face_nc[need] = triangle_normal_consistency(v[f[need]], gt, k=k)[0]
    has = ef >= 0
    a_old = np.where(has, face_area[np.maximum(ef, 0)], 0.0)
    nc_old = np.where(has, face_nc[np.maximum(ef, 0)], 0.0)
    nc_edge = (a_old * nc_old).sum(1) / np.maximum(a_old.sum(1), 1e-300)

    valid = q["valid"].copy()
    if edge_subset is not None:
        valid &= edge_subset
    idx = np.nonzero(valid)[0]
    tris = flipped_triangles(v, q["edges"][idx], q["opposite"][idx])     # [Ev, 2, 3, 3]
    nc_new, area_new = triangle_normal_consistency(tris.reshape(-1, 3, 3), gt, k=k)
    nc_new = nc_new.reshape(-1, 2)
    area_new = area_new.reshape(-1, 2)
    # geometric validity: no (near) degenerate new face, no fold against the old faces
    n_new, _ = triangle_normals_areas(tris)
    n_old, _ = triangle_normals_areas(v[f[np.maximum(ef[idx], 0)]])
    ok = ~flip_folds_or_shrinks(n_new, area_new, n_old, face_area.mean(), min_area_rel)
    nc_flip = np.zeros(len(q["edges"]))
    nc_flip[idx] = (area_new * nc_new).sum(1) / np.maximum(area_new.sum(1), 1e-300)
    valid[idx] = ok
    s = np.where(valid, nc_edge - nc_flip, 0.0)
    if edge_subset is not None:
        nc_edge = np.where(edge_subset, nc_edge, 0.0)
    return dict(edges=q["edges"], improvement=s.astype(np.float32), mask=valid,
                nc_edge=nc_edge, nc_flipped=np.where(valid, nc_flip, 0.0), face_nc=face_nc)


def surface_improvement_reference(verts, faces, gt_verts, gt_faces, edge_index: int, *,
                                  k: int = 3) -> float | None:
    """Slow reference for one edge: build the flipped mesh explicitly and recompute ``nc`` of the
    two affected faces from scratch. Returns None when the flip is invalid (tests only)."""
    v = np.asarray(verts, np.float64)
    f = np.asarray(faces, np.int64).copy()
    edges = np.unique(np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), 1), axis=0)
    a, b = edges[edge_index]
    f0 = f1 = None
    for fi, face in enumerate(f):
        for i in range(3):
            if face[i] == a and face[(i + 1) % 3] == b:
                f0, c = fi, face[(i + 2) % 3]
            if face[i] == b and face[(i + 1) % 3] == a:
                f1, d = fi, face[(i + 2) % 3]
    if f0 is None or f1 is None or c == d:
        return None
    if any({c, d} == {x, y} for x, y in edges):
        return None
    gt = GTQuery(gt_verts, gt_faces)
    old = v[f[[f0, f1]]]
    nc_o, ar_o = triangle_normal_consistency(old, gt, k=k)
    f[f0] = [a, d, c]
    f[f1] = [d, b, c]
    new = v[f[[f0, f1]]]
    nc_n, ar_n = triangle_normal_consistency(new, gt, k=k)
    return float((ar_o * nc_o).sum() / ar_o.sum() - (ar_n * nc_n).sum() / ar_n.sum())


def correspondence_maps(verts, faces, gt_verts, gt_faces, *, n_samples: int = 100_000,
                        seed: int = 0):
    """``π_c→g`` and ``π_g→c``: uniform samples on one mesh mapped to the closest face of the other.

    Returns a dict: ``coarse_points, coarse_face, coarse_to_gt_face`` and
    ``gt_points, gt_face, gt_to_coarse_face`` (face indices ``i64``), plus the dense per-face
    summaries ``coarse_face_to_gt_faces`` (list of arrays of GT faces hit from each coarse face).
    """

    cp, cf, _ = sample_surface(verts, faces, n_samples, seed=seed)
    gp, gf, _ = sample_surface(gt_verts, gt_faces, n_samples, seed=seed + 1)
    _, c2g, _ = closest_points(cp, gt_verts, gt_faces)
    _, g2c, _ = closest_points(gp, verts, faces)
    return dict(coarse_points=cp, coarse_face=np.asarray(cf), coarse_to_gt_face=np.asarray(c2g),
                gt_points=gp, gt_face=np.asarray(gf), gt_to_coarse_face=np.asarray(g2c))
