"""Face alignment: which faces agree with none of their edge neighbours, and what an edge flip
gains on the postprocess's objective (the primitives of :mod:`prs_jax.remesh.postprocess`,
which documents the objective; re-exported there).
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from prs_jax.mesh import geometry
from prs_jax.mesh.padded import PaddedMesh
from prs_jax.mesh.topology import MeshTopology
from prs_jax.remesh.flip_ops import evaluate_where
from prs_jax.remesh.invariants import triangle_measures

ProtectedFn = Callable[[PaddedMesh, MeshTopology], jax.Array]

# Gains below this are numerical noise, not an improvement (normals are f32).
MIN_GAIN = 1e-5


def _padded_normals(mesh: PaddedMesh) -> jax.Array:
    return jnp.concatenate([geometry.face_normals(mesh), jnp.zeros((1, 3), mesh.verts.dtype)], 0)


def _other_face(topology: MeshTopology, edge: jax.Array, face: jax.Array) -> jax.Array:
    """The face across ``edge`` from ``face`` (``Fc`` where none), elementwise."""
    fc = topology.face_edges.shape[0]
    ef = jnp.concatenate([topology.edge_faces, jnp.full((1, 2), fc, jnp.int32)], 0)
    pair = ef[edge]
    return jnp.where(pair[..., 0] == face, pair[..., 1], pair[..., 0])


def misaligned_faces(mesh: PaddedMesh, topology: MeshTopology, dot_threshold=0.95):
    """``(misaligned bool[Fc], best_dot f32[Fc])``: best normal dot with an edge neighbour
    (``-inf`` without neighbours; such faces are not misaligned). Jittable."""
    fc = mesh.face_capacity
    normals = _padded_normals(mesh)
    other = _other_face(topology, topology.face_edges, jnp.arange(fc)[:, None])   # [Fc, 3]
    has = other < fc
    # one coordinate at a time: XLA's CPU code for the [Fc, 3, 3] gather and its reduction
    # over the minor axis of 3 took 33-36 ms at 100k faces; three [Fc, 3] gathers take 9 ms
    nx, ny, nz = normals[:, 0], normals[:, 1], normals[:, 2]
    dot = nx[:fc, None] * nx[other] + ny[:fc, None] * ny[other] + nz[:fc, None] * nz[other]
    dots = jnp.where(has, dot, -jnp.inf)
    best = jnp.max(dots, axis=1)
    return mesh.face_mask & jnp.any(has, axis=1) & (best < dot_threshold), best


def _gain_at(mesh: PaddedMesh, topology: MeshTopology, e: jax.Array) -> jax.Array:
    """:func:`alignment_gain` of the edges ``e i32[K]`` (``Ec`` pads get 0)."""
    ec = topology.edge_capacity
    ep = jnp.clip(e, 0, ec - 1)
    a, b = topology.edges[ep, 0], topology.edges[ep, 1]
    c, d = topology.edge_opposite[ep, 0], topology.edge_opposite[ep, 1]
    pv = geometry.padded_verts(mesh)
    normals = _padded_normals(mesh)
    f0, f1 = topology.edge_faces[ep, 0], topology.edge_faces[ep, 1]
    n0, n1 = normals[f0], normals[f1]
    nb = topology.edge_neighbors[ep]                  # sides (b c), (c a) of f0; (a d), (d b) of f1
    o_bc = normals[_other_face(topology, nb[:, 0], f0)]
    o_ca = normals[_other_face(topology, nb[:, 1], f0)]
    o_ad = normals[_other_face(topology, nb[:, 2], f1)]
    o_db = normals[_other_face(topology, nb[:, 3], f1)]
    _, _, g0 = triangle_measures(pv[c], pv[d], pv[b])   # new f0, sides (d b), (b c)
    _, _, g1 = triangle_measures(pv[d], pv[c], pv[a])   # new f1, sides (c a), (a d)

    def dot(u, v):
        return jnp.sum(u * v, -1)

    old = dot(n0, n1) + dot(n0, o_bc) + dot(n0, o_ca) + dot(n1, o_ad) + dot(n1, o_db)
    new = dot(g0, g1) + dot(g0, o_bc) + dot(g1, o_ca) + dot(g1, o_ad) + dot(g0, o_db)
    return jnp.where(topology.interior_edge_mask[ep] & (e < ec), new - old, 0.0)


def alignment_gain(mesh: PaddedMesh, topology: MeshTopology, where: jax.Array | None = None) -> jax.Array:
    """``f32[Ec]``: change of the summed face-neighbour normal dots if each edge alone were
    flipped (see the module docstring); 0 on boundary and padded edges. Jittable.

    ``where bool[Ec]`` (optional): only those edges are evaluated (the others get 0), by
    :func:`~prs_jax.remesh.flip.evaluate_where`."""
    if where is None:
        return _gain_at(mesh, topology, jnp.arange(topology.edge_capacity, dtype=jnp.int32))
    return evaluate_where(lambda ids: _gain_at(mesh, topology, ids), where, 0.0,
                          mesh.verts.dtype)


def _vertex_protection(topology: MeshTopology, protected_vertices: jax.Array) -> jax.Array:
    """Edges whose two endpoints are protected vertices."""
    pv = jnp.concatenate([protected_vertices, jnp.zeros((1,), bool)])
    return topology.edge_mask & pv[topology.edges[:, 0]] & pv[topology.edges[:, 1]]


__all__ = ["MIN_GAIN", "ProtectedFn", "misaligned_faces", "alignment_gain"]
