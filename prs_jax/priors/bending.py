"""Flip scores from the mesh alone: the drop in total absolute bending (beyond the paper).

After the snap, the vertices near a feature sit on it, but the edges between them need not run
along it: an edge that crosses the feature bends both its triangles, and the flip onto the
feature's diagonal concentrates the bend in one edge on the feature. The total absolute bending
``B = sum_e |e| * theta_e`` (edge length times the angle between its two faces' normals, the L1
discrete mean curvature of Dyn, Hormann, Kim and Levin, "Optimizing 3D triangulations using
discrete curvature analysis", 2001) is lowest when the creases lie on edges, so the isolated
flip of edge ``(a, b)`` is scored by how much it lowers ``B`` over the five edges it touches (the
flipped edge and the quad's four outer edges). No training, no ground truth: it scores every
interior edge from the current mesh, as the flip prior does, in the units of ``λ`` (length in λ
times radians).

Host side (numpy), vectorised over edges.
"""

from __future__ import annotations

import numpy as np

from prs_jax.fields.improvement import edge_flip_quads, flip_folds_or_shrinks, flipped_triangles, triangle_normals_areas
from prs_jax.mesh.host import edge_lookup, rows_at

__all__ = ["bending_improvement"]


def _angle(n1, n2):
    return np.arccos(np.clip(np.einsum("...d,...d->...", n1, n2), -1.0, 1.0))


def bending_improvement(verts, faces, voxel_size: float, *, min_area_rel: float = 1e-3, quads=None,
                        topology=None):
    """The drop in total absolute bending of every interior edge's isolated flip.

    Args:
      verts ``f[V, 3]``, faces ``i[F, 3]``: a consistently oriented mesh; voxel_size: λ.
      min_area_rel: a flip that makes a face smaller than this times the mean face area, or
        folds one against the old faces, is invalid.
      quads: optional precomputed :func:`prs_jax.fields.edge_flip_quads`.
      topology: optional :class:`~prs_jax.mesh.MeshTopology` of the padded mesh (passed to
        :func:`~prs_jax.fields.edge_flip_quads` when ``quads`` is not given).
    Returns:
      ``edges i64[E, 2]`` and ``improvement f64[E]`` (λ · rad; positive: the flip lowers the
      bending; -inf where the flip is invalid).
    """
    v = np.asarray(verts, np.float64)
    f = np.asarray(faces, np.int64)
    q = edge_flip_quads(v, f, topology=topology) if quads is None else quads
    edges, ef, opp = q["edges"], q["faces"], q["opposite"]
    score = np.full(len(edges), -np.inf)
    idx = np.nonzero(q["valid"])[0]
    if len(idx) == 0:
        return edges, score
    fn, fa = triangle_normals_areas(rows_at(v, f))
    # row gathers (mesh.host.rows_at): x[i, 0] on a [N, 2] array is numpy's slow indexing path
    e_idx, o_idx, f_idx = rows_at(edges, idx), rows_at(opp, idx), rows_at(ef, idx)
    a, b = e_idx[:, 0], e_idx[:, 1]
    c, d = o_idx[:, 0], o_idx[:, 1]
    f0, f1 = f_idx[:, 0], f_idx[:, 1]      # f0 = (a, b, c), f1 = (b, a, d)
    sides = q.get("sides")
    if sides is not None:
        side_edges = rows_at(sides, idx).T  # (b c), (c a) of f0; (a d), (d b) of f1
    else:
        side_edges = [edge_lookup(edges, np.stack([x, y], 1)) for x, y in ((b, c), (c, a), (a, d), (d, b))]

    def other_face(pos, face):
        """The face across side edge ``pos`` from ``face`` (-1: boundary or unknown)."""
        g = rows_at(ef, np.maximum(pos, 0))
        g0, g1 = g[:, 0], g[:, 1]
        return np.where(pos >= 0, np.where(g0 == face, g1, g0), -1)

    def length(x, y):
        return np.linalg.norm(rows_at(v, x) - rows_at(v, y), axis=1)

    def bend(nf, g, side_length):
        """|side| * angle between the normal ``nf`` and face ``g``'s (0 across a boundary)."""
        return np.where(g >= 0, side_length * _angle(nf, rows_at(fn, np.maximum(g, 0))), 0.0)

    g_bc, g_ca = other_face(side_edges[0], f0), other_face(side_edges[1], f0)
    g_ad, g_db = other_face(side_edges[2], f1), other_face(side_edges[3], f1)
    l_bc, l_ca, l_ad, l_db = length(b, c), length(c, a), length(a, d), length(d, b)
    n0, n1 = rows_at(fn, f0), rows_at(fn, f1)
    before = (length(a, b) * _angle(n0, n1)
              + bend(n0, g_bc, l_bc) + bend(n0, g_ca, l_ca) + bend(n1, g_ad, l_ad) + bend(n1, g_db, l_db))
    tris = flipped_triangles(v, e_idx, o_idx)                # t0 = (a, d, c), t1 = (d, b, c)
    nt, at = triangle_normals_areas(tris)
    t0, t1 = nt[:, 0], nt[:, 1]
    after = (length(c, d) * _angle(t0, t1)
             + bend(t0, g_ad, l_ad) + bend(t0, g_ca, l_ca) + bend(t1, g_db, l_db) + bend(t1, g_bc, l_bc))
    # geometric validity, as for the GT improvement: no tiny face, no fold against the old faces
    invalid = flip_folds_or_shrinks(nt, at, np.stack([n0, n1], 1), fa.mean(), min_area_rel)
    score[idx] = np.where(invalid, -np.inf, (before - after) / float(voxel_size))
    return edges, score
