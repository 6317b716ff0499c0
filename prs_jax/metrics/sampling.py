"""Uniform surface sampling and closest-point queries (host-side numpy + libigl).

Steps (1) and (2) of the paper's five-step procedure for mesh-based measures (appendix
"Computing Mesh-based Performance Measures"). Nothing here is jittable: these are host-side
evaluation utilities on unpadded numpy meshes.

Conventions: ``verts f[V, 3]``, ``faces i[F, 3]`` with counter-clockwise (outward, for closed
meshes) orientation; face normals follow the right-hand rule ``(v1 - v0) x (v2 - v0)``.
"""

from __future__ import annotations

import igl
import numpy as np

from prs_jax.mesh import host

__all__ = ["face_normals", "face_areas", "sample_surface", "closest_points"]


def _as_mesh(verts, faces):
    verts = np.ascontiguousarray(verts, dtype=np.float64)
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    if verts.ndim != 2 or verts.shape[1] != 3:
        raise ValueError(f"verts must have shape [V, 3], got {verts.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"faces must have shape [F, 3], got {faces.shape}")
    if len(faces) == 0:
        raise ValueError("the mesh has no faces")
    if faces.min() < 0 or faces.max() >= len(verts):
        raise ValueError("faces index out of range of verts (padded mesh? strip padding first)")
    return verts, faces


def face_normals(verts, faces):
    """Unit face normals ``f64[F, 3]`` (right-hand rule); degenerate faces get a zero normal."""
    return host.face_normals(*_as_mesh(verts, faces))[0]


def face_areas(verts, faces):
    """Face areas ``f64[F]`` (units of the vertices, squared)."""
    return host.face_areas(*_as_mesh(verts, faces))


def sample_surface(verts, faces, n: int, seed: int = 0):
    """Sample ``n`` points uniformly by area on a triangle mesh.

    Faces are drawn with probability proportional to area, then a point uniformly inside the
    face (the square-root barycentric trick). Deterministic in ``seed`` (numpy ``Generator``).

    Args:
      verts: ``f[V, 3]``; faces: ``i[F, 3]``; n: number of samples; seed: integer seed.

    Returns:
      ``(points f64[n, 3], face_index i64[n], normals f64[n, 3])`` where ``normals`` are the unit
      normals of the sampled faces. Host-side numpy, not jittable.
    """
    verts, faces = _as_mesh(verts, faces)
    area = face_areas(verts, faces)
    total = area.sum()
    if not total > 0:
        raise ValueError("the mesh has zero area")
    rng = np.random.default_rng(seed)
    cdf = np.cumsum(area / total)
    face_index = np.searchsorted(cdf, rng.random(n) * cdf[-1], side="right")
    face_index = np.minimum(face_index, len(faces) - 1).astype(np.int64)
    u = rng.random((n, 2))
    su = np.sqrt(u[:, 0])
    w0, w1, w2 = 1.0 - su, su * (1.0 - u[:, 1]), su * u[:, 1]
    tri = verts[faces[face_index]]
    points = w0[:, None] * tri[:, 0] + w1[:, None] * tri[:, 1] + w2[:, None] * tri[:, 2]
    normals = face_normals(verts, faces)[face_index]
    return points, face_index, normals


def closest_points(points, verts, faces):
    """Closest points on a triangle mesh (libigl's AABB tree, exact).

    Args:
      points: ``f[N, 3]`` query points; verts: ``f[V, 3]``; faces: ``i[F, 3]``.

    Returns:
      ``(sq_dist f64[N], face_index i64[N], closest f64[N, 3])``: squared Euclidean distances,
      the face holding each closest point, and the closest points. Host-side, not jittable.
    """
    verts, faces = _as_mesh(verts, faces)
    points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    sq_dist, face_index, closest = igl.point_mesh_squared_distance(points, verts, faces)
    return np.asarray(sq_dist), np.asarray(face_index, dtype=np.int64), np.asarray(closest)
