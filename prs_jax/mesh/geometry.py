"""Jitted geometry on a :class:`PaddedMesh`: normals, areas, angles, dihedrals, cotangent weights.

All functions are pure, jittable and padding-safe: padded faces gather vertex ``Vc`` through a
zero pad row, give zero normals/areas, and are masked out of every reduction. Lengths are in the
mesh's units (λ when the mesh was scaled by the voxel size). ``sqrt``/``normalize`` are guarded so
gradients stay finite on degenerate faces.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from prs_jax.mesh.padded import PaddedMesh
from prs_jax.mesh.topology import MeshTopology

# Squared-norm floor below which a vector counts as zero: near f32's smallest normal number, so
# that the guard is scale independent in practice (tiny but valid faces keep their normals).
TINY_SQ = 1e-35   # |x|² below this counts as zero (f32 normals of degenerate faces)
_TINY_SQ = TINY_SQ


def safe_norm(x: jax.Array, axis: int = -1, keepdims: bool = False, eps: float = _TINY_SQ) -> jax.Array:
    """Euclidean norm with a finite gradient at zero; 0 where ``|x|² <= eps``.

    The one definition for the mesh core and the networks (which pass ``eps=1e-12``: their
    inputs are in λ units, so anything below 1e-6 λ is noise).
    """
    sq = jnp.sum(x * x, axis=axis, keepdims=keepdims)
    pos = sq > eps
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), 0.0)


def safe_normalize(x: jax.Array, axis: int = -1, eps: float = _TINY_SQ) -> jax.Array:
    """``x / |x|``, zero where ``|x|² <= eps`` (finite gradients)."""
    n = safe_norm(x, axis=axis, keepdims=True, eps=eps)
    return jnp.where(n > 0, x / jnp.where(n > 0, n, 1.0), 0.0)


def safe_atan2(y: jax.Array, x: jax.Array) -> jax.Array:
    """``atan2(y, x)`` that is 0 with a zero (not NaN) gradient at ``y == x == 0``
    (padded or collapsed corners)."""
    ok = (y != 0) | (x != 0)
    return jnp.where(ok, jnp.arctan2(jnp.where(ok, y, 0.0), jnp.where(ok, x, 1.0)), 0.0)


def padded_verts(mesh: PaddedMesh) -> jax.Array:
    """``f32[Vc+1, 3]``: vertices with a zero row at the sentinel index ``Vc``."""
    return jnp.concatenate([mesh.verts, jnp.zeros((1, 3), mesh.verts.dtype)], 0)


def face_corners(mesh: PaddedMesh) -> jax.Array:
    """``f32[Fc, 3, 3]``: the corner positions of each face (zeros for padded faces)."""
    return padded_verts(mesh)[mesh.faces]


def face_cross(mesh: PaddedMesh) -> jax.Array:
    """``f32[Fc, 3]``: ``(b - a) x (c - a)``, twice the area-weighted normal."""
    p = face_corners(mesh)
    return jnp.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])


def face_areas(mesh: PaddedMesh) -> jax.Array:
    """``f32[Fc]`` triangle areas; 0 on padding."""
    return 0.5 * safe_norm(face_cross(mesh)) * mesh.face_mask


def face_normals(mesh: PaddedMesh) -> jax.Array:
    """``f32[Fc, 3]`` unit outward normals (right-hand rule on CCW faces); 0 on padding/degenerate."""
    return safe_normalize(face_cross(mesh)) * mesh.face_mask[:, None]


def vertex_normals(mesh: PaddedMesh) -> jax.Array:
    """``f32[Vc, 3]`` area-weighted unit vertex normals; 0 on padded or isolated vertices."""
    n = face_cross(mesh) * mesh.face_mask[:, None]
    acc = jnp.zeros_like(mesh.verts)
    for i in range(3):
        acc = acc.at[mesh.faces[:, i]].add(n, mode="drop")
    return safe_normalize(acc) * mesh.vert_mask[:, None]


def corner_angles(mesh: PaddedMesh) -> jax.Array:
    """``f32[Fc, 3]`` interior angle (radians) at each corner; 0 on padding."""
    p = face_corners(mesh)
    a = p
    b = jnp.roll(p, -1, axis=1)
    c = jnp.roll(p, -2, axis=1)
    u = b - a
    w = c - a
    cos_num = jnp.sum(u * w, -1)
    sin_num = safe_norm(jnp.cross(u, w))
    ang = safe_atan2(sin_num, cos_num)
    return ang * mesh.face_mask[:, None]


def edge_lengths(mesh: PaddedMesh, topology: MeshTopology) -> jax.Array:
    """``f32[Ec]`` lengths of the unique edges; 0 on padding."""
    pv = padded_verts(mesh)
    e = topology.edges
    return safe_norm(pv[e[:, 1]] - pv[e[:, 0]]) * topology.edge_mask


def dihedral_angles(mesh: PaddedMesh, topology: MeshTopology, *, signed: bool = False) -> jax.Array:
    """``f32[Ec]`` angle (radians) between the two face normals at each interior edge.

    0 means flat, π a fold back onto itself. With ``signed=True`` concave (reflex) edges are
    negative: the sign of ``(n0 x n1) . (hi - lo)`` for the lo->hi face ``f0``. Boundary and padded
    edges give 0.
    """
    fn = jnp.concatenate([face_normals(mesh), jnp.zeros((1, 3), mesh.verts.dtype)], 0)
    n0 = fn[topology.edge_faces[:, 0]]
    n1 = fn[topology.edge_faces[:, 1]]
    cosv = jnp.sum(n0 * n1, -1)
    sinv = safe_norm(jnp.cross(n0, n1))
    ang = safe_atan2(sinv, cosv)
    if signed:
        pv = padded_verts(mesh)
        d = pv[topology.edges[:, 1]] - pv[topology.edges[:, 0]]
        s = jnp.sum(jnp.cross(n0, n1) * d, -1)
        ang = jnp.where(s < 0, -ang, ang)
    return jnp.where(topology.interior_edge_mask, ang, 0.0)


def sharp_edges(mesh: PaddedMesh, topology: MeshTopology, *, angle_deg: float = 30.0) -> jax.Array:
    """``bool[Ec]`` interior edges whose dihedral angle exceeds ``angle_deg`` degrees."""
    return topology.interior_edge_mask & (
        dihedral_angles(mesh, topology) > jnp.deg2rad(angle_deg))


def cotangent_weights(mesh: PaddedMesh, topology: MeshTopology) -> jax.Array:
    """``f32[Ec]`` cotangent Laplacian weight ``0.5 (cot α + cot β)`` of each edge.

    α, β are the angles opposite the edge in its (one or two) incident faces; boundary edges
    have a single term. Degenerate corners contribute 0 rather than ±inf.
    """
    pv = padded_verts(mesh)
    e = topology.edges
    has = topology.edge_faces < mesh.face_capacity                     # [Ec, 2]
    opp = topology.edge_opposite                                        # [Ec, 2]
    a = pv[e[:, 0]][:, None, :]
    b = pv[e[:, 1]][:, None, :]
    o = pv[opp]                                                         # [Ec, 2, 3]
    u = a - o
    w = b - o
    cos_num = jnp.sum(u * w, -1)
    sin_num = safe_norm(jnp.cross(u, w))
    ok = has & (sin_num > 0)
    cot = jnp.where(ok, cos_num / jnp.where(ok, sin_num, 1.0), 0.0)
    return 0.5 * jnp.sum(cot, -1) * topology.edge_mask
