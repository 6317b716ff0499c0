"""The feature-equipped shape type and host-side mesh checks shared by generator and loaders.

Everything here is numpy, runs on the host and is **not jittable**.

Conventions
-----------
* ``verts`` f64[V, 3], ``faces`` i32[F, 3] with counter-clockwise (outward) orientation: the face
  normal ``cross(v1 - v0, v2 - v0)`` points out of the solid.
* An *edge* is an unordered vertex pair stored as ``(min, max)``; ``feature_edges`` i32[K, 2]
  are mesh edges that are sharp (for procedural shapes: dihedral angle, i.e. the angle between
  the two adjacent face normals, above ``angle_deg`` = 30 degrees, the ABC convention).
* A *feature curve* is a maximal chain of feature edges through vertices of feature valence 2
  (the number of feature edges at the vertex). Chains break at vertices of valence != 2
  (corners, endpoints). A closed loop (every vertex of valence 2) is returned with its first
  vertex repeated at the end.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from prs_jax.mesh.host import edge_face_pairs, face_areas, face_normals, unique_edges  # noqa: F401 - re-exported

__all__ = [
    "CADShape",
    "unique_edges",
    "face_normals",
    "face_areas",
    "dihedral_feature_edges",
    "chain_feature_edges",
    "closed_manifold_problems",
    "signed_volume",
    "merge_duplicate_vertices",
]


@dataclasses.dataclass(frozen=True, eq=False)
class CADShape:
    """A triangle mesh with its sharp feature edges.

    Attributes:
      verts: f64[V, 3] vertex positions (for procedural shapes the bounding box is centred at the
        origin and its longest side is 1).
      faces: i32[F, 3] triangles, outward CCW orientation; for procedural shapes a watertight,
        consistently oriented 2-manifold with merged vertices.
      feature_edges: i32[K, 2] sharp mesh edges, each row sorted (min, max), rows sorted.
      name: human-readable identifier, e.g. ``"flange_17"`` or the file stem.
      seed: the generator seed (-1 for loaded meshes).
    """

    verts: np.ndarray
    faces: np.ndarray
    feature_edges: np.ndarray
    name: str
    seed: int

    @property
    def feature_segments(self) -> np.ndarray:
        """f64[K, 2, 3]: the end points of every feature edge."""
        return self.verts[self.feature_edges]

    def feature_curves(self) -> list[np.ndarray]:
        """Feature edges chained into polylines; see :func:`chain_feature_edges`."""
        return chain_feature_edges(self.feature_edges, len(self.verts))

    @property
    def n_verts(self) -> int:
        return int(self.verts.shape[0])

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])


def signed_volume(verts: np.ndarray, faces: np.ndarray) -> float:
    """Signed enclosed volume (divergence theorem); > 0 for a closed mesh with outward normals."""
    v = np.asarray(verts, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def dihedral_feature_edges(
    verts: np.ndarray, faces: np.ndarray, angle_deg: float = 30.0
) -> np.ndarray:
    """Sharp edges by the dihedral-angle rule (numpy, host-side, not jittable).

    An edge is sharp when it has exactly two incident faces, both non-degenerate, and the angle
    between their unit normals exceeds ``angle_deg`` (0 = flat, 180 = folded back). Boundary
    edges, non-manifold edges (> 2 faces) and edges next to zero-area faces are never sharp.

    Args:
      verts: f64[V, 3].
      faces: int[F, 3], consistently oriented (the angle uses signed normals).
      angle_deg: threshold in degrees.

    Returns:
      i32[K, 2] sharp edges, rows sorted (min, max), lexicographically sorted.
    """
    faces = np.asarray(faces, dtype=np.int64)
    if faces.shape[0] == 0:
        return np.zeros((0, 2), np.int32)
    normals, ok = face_normals(verts, faces)
    edges, f1, f2 = edge_face_pairs(faces)
    two = np.flatnonzero(f1 >= 0)
    f1, f2 = f1[two], f2[two]
    cos = np.einsum("ij,ij->i", normals[f1], normals[f2])
    sharp = (cos < np.cos(np.deg2rad(angle_deg))) & ok[f1] & ok[f2]
    return edges[two[sharp]].astype(np.int32)


def chain_feature_edges(feature_edges: np.ndarray, n_verts: int | None = None) -> list[np.ndarray]:
    """Chain feature edges into polylines (host-side python loop, not jittable).

    Chains break at vertices whose feature valence is not 2. Open chains run between two such
    vertices; closed loops (all vertices of valence 2) repeat their first vertex at the end.
    The result is deterministic: chains start from break vertices in increasing index order,
    then loops from their smallest unvisited edge.

    Args:
      feature_edges: int[K, 2].
      n_verts: number of mesh vertices (defaults to max index + 1).

    Returns:
      list of i32[L] vertex-index arrays, L >= 2; every feature edge is used exactly once.
    """
    fe = np.asarray(feature_edges, dtype=np.int64).reshape(-1, 2)
    if fe.shape[0] == 0:
        return []
    n = int(fe.max()) + 1 if n_verts is None else int(n_verts)
    valence = np.bincount(fe.reshape(-1), minlength=n)
    # adjacency lists: vertex -> [(neighbour, edge id)]
    order = np.argsort(np.concatenate([fe[:, 0], fe[:, 1]]), kind="stable")
    src = np.concatenate([fe[:, 0], fe[:, 1]])[order]
    dst = np.concatenate([fe[:, 1], fe[:, 0]])[order]
    eid = np.concatenate([np.arange(len(fe)), np.arange(len(fe))])[order]
    ptr = np.concatenate([[0], np.cumsum(np.bincount(src, minlength=n))])
    used = np.zeros(len(fe), bool)

    def walk(start: int, first_slot: int) -> list[int]:
        path = [start]
        slot = first_slot
        while True:
            e = int(eid[slot])
            used[e] = True
            v = int(dst[slot])
            path.append(v)
            if valence[v] != 2 or v == start:
                return path
            nxt = [s for s in range(ptr[v], ptr[v + 1]) if not used[eid[s]]]
            if not nxt:
                return path
            slot = nxt[0]

    curves: list[np.ndarray] = []
    breaks = np.flatnonzero((valence > 0) & (valence != 2))
    for v in breaks:
        for s in range(ptr[v], ptr[v + 1]):
            if not used[eid[s]]:
                curves.append(np.asarray(walk(int(v), s), np.int32))
    for e in range(len(fe)):
        if not used[e]:
            v = int(fe[e, 0])
            slot = next(s for s in range(ptr[v], ptr[v + 1]) if eid[s] == e)
            curves.append(np.asarray(walk(v, slot), np.int32))
    return curves


def closed_manifold_problems(verts: np.ndarray, faces: np.ndarray) -> list[str]:
    """What keeps (verts, faces) from being a closed, consistently oriented 2-manifold.

    Checks: non-empty; finite coordinates; indices in range; no repeated index in a face; every
    undirected edge in exactly two faces; every directed half-edge used once (so the two faces
    of an edge traverse it in opposite directions: consistent orientation); no unreferenced
    vertices; every vertex's fan is a single disk (no pinched / bow-tie vertices).

    Returns:
      A list of one-line problem descriptions; empty means OK.
    """
    v = np.asarray(verts)
    f = np.asarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        return [f"bad array shapes verts {v.shape} faces {f.shape}"]
    if len(f) == 0 or len(v) == 0:
        return ["mesh is empty"]
    problems = []
    if not np.all(np.isfinite(v)):
        problems.append("non-finite vertex coordinates")
    if f.min() < 0 or f.max() >= len(v):
        return problems + ["face index out of range"]
    if np.any((f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0])):
        problems.append("face with a repeated vertex")
    _, _, counts = unique_edges(f)
    if np.any(counts != 2):
        problems.append(
            f"{int(np.sum(counts == 1))} boundary and {int(np.sum(counts > 2))} non-manifold edges"
        )
    half = np.stack([f, np.roll(f, -1, axis=1)], axis=-1).reshape(-1, 2)
    _, hc = np.unique(half, axis=0, return_counts=True)
    if np.any(hc > 1):
        problems.append(f"{int(np.sum(hc > 1))} half-edges used twice (inconsistent orientation)")
    used = np.zeros(len(v), bool)
    used[f.reshape(-1)] = True
    if not used.all():
        problems.append(f"{int((~used).sum())} unreferenced vertices")
    if not problems and _count_link_components(f, len(v)) != len(v):
        # with every edge in two faces, each vertex's corners form cycles; more cycles than
        # vertices means some vertex joins two surface sheets (a pinched, bow-tie vertex)
        problems.append("pinched (non-manifold) vertices")
    return problems


def _count_link_components(f: np.ndarray, n_verts: int) -> int:
    """Total number of corner-fan components over all vertices (== V for a manifold)."""

    nf = len(f)
    # corner id c = 3 * face + j, at vertex f[face, j]. Two corners at the same vertex are
    # adjacent when their faces share the edge (v, w) through that vertex.
    corner_vert = f.reshape(-1)
    nxt = np.roll(f, -1, axis=1).reshape(-1)
    prv = np.roll(f, 1, axis=1).reshape(-1)
    # the corner's outgoing edge (v, next) is the incoming edge (prev, v) of the neighbouring corner
    key_out = corner_vert * n_verts + nxt
    key_in = corner_vert * n_verts + prv
    order_in = np.argsort(key_in)
    pos = np.searchsorted(key_in[order_in], key_out)
    pos = np.minimum(pos, len(key_in) - 1)
    match = key_in[order_in[pos]] == key_out
    a = np.arange(3 * nf)[match]
    b = order_in[pos[match]]
    g = coo_matrix((np.ones(len(a)), (a, b)), shape=(3 * nf, 3 * nf))
    n_comp, _ = connected_components(g, directed=False)
    return int(n_comp)


def merge_duplicate_vertices(
    verts: np.ndarray, faces: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Merge vertices with bitwise-identical coordinates (e.g. binary STL triangle soups).

    Returns:
      verts: f64[V', 3] unique vertices in order of first occurrence.
      faces: i64[F', 3] re-indexed faces, with faces that collapse to a repeated index dropped.
      old_to_new: i64[V] map from input to output vertex index.
    """
    v = np.ascontiguousarray(np.asarray(verts, dtype=np.float64))
    v = v + 0.0  # turn -0.0 into +0.0 so they merge
    _, first, inverse = np.unique(v, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    # renumber by first occurrence so the result does not depend on lexicographic order
    rank = np.empty(len(first), np.int64)
    rank[np.argsort(first, kind="stable")] = np.arange(len(first))
    old_to_new = rank[inverse]
    new_verts = v[np.sort(first)]
    f = old_to_new[np.asarray(faces, dtype=np.int64)]
    keep = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0])
    return new_verts, f[keep], old_to_new
