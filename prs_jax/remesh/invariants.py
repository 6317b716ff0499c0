"""Remesh-specific invariants: vectorised checks of proposed edits, with a reason per edit.

Every stage proposes many edits at once (one per vertex for snaps, one per edge for flips),
checks them all here in parallel and applies only those whose reason is ``Reason.OK``. Nothing
here raises; everything is jittable. :class:`RemeshLimits` is a frozen (hashable) dataclass, so
it is passed to jitted functions as a static argument.

Quality rule ("do no harm"): an edit may not create a face whose area is ``<= min_area_rel``
times the mean face area (``DEGENERATE``) or whose smallest corner angle is ``<= min_angle_deg``
(``NEEDLE``). A face that was already below a bound before the edit (coarse meshes from marching
cubes carry slivers) may stay below it only if the edit does not make that measure smaller; for
a flip the "before" value is the minimum over the two old faces of the quad.

Normal rule: a snap may not rotate any incident face normal by more than
``max_normal_rotation_deg`` (60 degrees by default; a flipped orientation is a 180-degree
rotation). A flip replaces the quad's two faces, so each new face is compared with the nearer of
the two old normals and must lie within ``max_flip_rotation_deg`` of it (90 degrees: a new face
may not point against both old faces, which catches the fold-over of a non-convex quad while
allowing the legitimate flips across a sharp crease, where the new faces align with the two
sides); in addition the two new faces may not fold onto each other by more than
``max_flip_fold_deg`` unless the old pair was folded at least as much. Violations are
``NORMAL_FLIP``.
"""

from __future__ import annotations

import dataclasses
import enum

import jax
import jax.numpy as jnp
import numpy as np

from prs_jax.mesh import geometry
from prs_jax.mesh.padded import PaddedMesh


class Reason(enum.IntEnum):
    """Why an edit was not applied (``OK`` when it was, or would be)."""

    OK = 0
    DEGENERATE = 1     # new face area <= min_area_rel * mean area, or a repeated vertex
    NEEDLE = 2         # new face corner angle <= min_angle_deg
    NORMAL_FLIP = 3    # face normal rotated past the bound, orientation flipped, fold-over
    BOUNDARY = 4       # boundary edge / boundary vertex: never edited
    EDGE_EXISTS = 5    # the flipped edge's new diagonal is already an edge
    NONMANIFOLD = 6    # edge with > 2 faces or inconsistently oriented faces
    CONFLICT = 7       # valid alone but clashes with a simultaneous edit (withdrawn)
    VALENCE = 8        # a vertex would drop below the minimum valence
    PROTECTED = 9      # edge on the predicted feature (postprocess never flips it)
    INACTIVE = 10      # padded slot or non-finite input: not a real edit


N_REASONS = len(Reason)
REASON_NAMES = {r.value: r.name.lower() for r in Reason}


@dataclasses.dataclass(frozen=True)
class RemeshLimits:
    """Bounds checked on every proposed edit (hashable: pass as a static jit argument).

    Attributes:
      min_angle_deg: needle bound on the smallest corner angle of a new face.
      min_area_rel: degenerate bound on a new face's area, relative to the mean face area.
      max_normal_rotation_deg: snaps: largest rotation of an incident face normal.
      max_flip_rotation_deg: flips: largest angle between a new face normal and the nearer of
        the quad's two old normals.
      max_flip_fold_deg: flips: largest angle between the two new face normals (a fin) unless
        the old pair was folded at least as much.
      min_valence: smallest valence of an interior vertex after a flip (boundary vertices: 2).
    """

    min_angle_deg: float = 1.0
    min_area_rel: float = 1e-6
    max_normal_rotation_deg: float = 60.0
    max_flip_rotation_deg: float = 90.0
    max_flip_fold_deg: float = 150.0
    min_valence: int = 3


# --------------------------------------------------------------------------- triangle measures
def triangle_measures(p0: jax.Array, p1: jax.Array, p2: jax.Array):
    """Area, smallest corner angle (radians) and unit normal of triangles ``(p0, p1, p2)``.

    ``p*: f32[..., 3]`` (CCW seen from outside). Returns ``(area f32[...], min_angle f32[...],
    normal f32[..., 3])``; a collapsed triangle gives area 0, angle 0 and a zero normal. NaN free.
    """
    # Component-wise (structure of arrays): XLA's CPU code for [..., 3] arrays with cross
    # products and last-axis sums is about 3x slower than on separate x, y, z arrays, and this
    # runs on every edge in every flip iteration. Same formulas as geometry.safe_norm /
    # safe_normalize / safe_atan2 and jnp.cross.
    pts = [tuple(p[..., k] for k in range(3)) for p in (p0, p1, p2)]

    def sub(a, b):
        return tuple(x - y for x, y in zip(a, b))

    def cross(u, w):
        return (u[1] * w[2] - u[2] * w[1], u[2] * w[0] - u[0] * w[2], u[0] * w[1] - u[1] * w[0])

    def norm(c):
        sq = c[0] * c[0] + c[1] * c[1] + c[2] * c[2]
        pos = sq > geometry.TINY_SQ
        return jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), 0.0)

    c = cross(sub(pts[1], pts[0]), sub(pts[2], pts[0]))
    n = norm(c)
    area = 0.5 * n
    safe = jnp.where(n > 0, n, 1.0)
    normal = jnp.stack([jnp.where(n > 0, ck / safe, 0.0) for ck in c], -1)
    angles = []
    for i in range(3):
        a, b, cc = pts[i], pts[(i + 1) % 3], pts[(i + 2) % 3]
        u, w = sub(b, a), sub(cc, a)
        angles.append(geometry.safe_atan2(norm(cross(u, w)), u[0] * w[0] + u[1] * w[1] + u[2] * w[2]))
    min_angle = jnp.minimum(jnp.minimum(angles[0], angles[1]), angles[2])
    return area, min_angle, normal


def mean_face_area(mesh: PaddedMesh) -> jax.Array:
    """``f32[]`` mean area of the real faces (the reference for ``min_area_rel``)."""
    areas = geometry.face_areas(mesh)
    return jnp.sum(areas) / jnp.maximum(mesh.n_faces, 1).astype(areas.dtype)


def quality_reason(area_new, angle_new, area_old, angle_old, *, min_area,
                   limits: RemeshLimits) -> jax.Array:
    """``i32[...]``: ``DEGENERATE``, ``NEEDLE`` or ``OK`` under the do-no-harm quality rule."""
    min_angle = np.deg2rad(limits.min_angle_deg)
    small = area_new <= min_area
    bad_area = small & ~((area_old <= min_area) & (area_new >= area_old))
    sharp = angle_new <= min_angle
    bad_angle = sharp & ~((angle_old <= min_angle) & (angle_new >= angle_old))
    return jnp.where(bad_area, Reason.DEGENERATE,
                     jnp.where(bad_angle, Reason.NEEDLE, Reason.OK)).astype(jnp.int32)


def rotated_past(normal_new: jax.Array, normal_ref: jax.Array, max_deg: float) -> jax.Array:
    """``bool[...]``: unit normals more than ``max_deg`` apart (False where either is zero)."""
    valid = (jnp.sum(normal_new * normal_new, -1) > 0) & (jnp.sum(normal_ref * normal_ref, -1) > 0)
    return valid & (jnp.sum(normal_new * normal_ref, -1) < np.cos(np.deg2rad(max_deg)))


# ------------------------------------------------------------------------------ per-edit checks
def snap_face_reasons(mesh: PaddedMesh, new_verts: jax.Array, *,
                      limits: RemeshLimits) -> jax.Array:
    """``i32[Fc]``: reason each real face fails after moving the vertices to ``new_verts``.

    Faces whose corners did not move get ``OK``. Checks: do-no-harm quality (area relative to
    the mean face area *before* the edit) and normal rotation past
    ``max_normal_rotation_deg`` (``NORMAL_FLIP``). Jittable.
    """
    zero = jnp.zeros((1, 3), mesh.verts.dtype)
    old = jnp.concatenate([mesh.verts, zero], 0)[mesh.faces]           # [Fc, 3, 3]
    new = jnp.concatenate([new_verts, zero], 0)[mesh.faces]
    touched = jnp.any(jnp.any(old != new, axis=-1), axis=-1) & mesh.face_mask
    a0, t0, n0 = triangle_measures(old[:, 0], old[:, 1], old[:, 2])
    a1, t1, n1 = triangle_measures(new[:, 0], new[:, 1], new[:, 2])
    min_area = limits.min_area_rel * mean_face_area(mesh)
    reason = quality_reason(a1, t1, a0, t0, min_area=min_area, limits=limits)
    flip = rotated_past(n1, n0, limits.max_normal_rotation_deg)
    reason = jnp.where((reason == Reason.OK) & flip, Reason.NORMAL_FLIP, reason)
    return jnp.where(touched, reason, Reason.OK).astype(jnp.int32)


def flip_geometry_reasons(pa, pb, pc, pd, *, min_area, limits: RemeshLimits) -> jax.Array:
    """``i32[...]``: geometric reason the flip of edge ``(a, b)`` fails.

    The quad is ``f0 = (a, b, c)`` (running ``a -> b``) and ``f1 = (b, a, d)``; the flip makes
    ``(c, d, b)`` and ``(d, c, a)``. ``p*: f32[..., 3]``. Checks the new faces' quality against
    the old pair (do-no-harm), each new normal against the nearer old normal
    (``max_flip_rotation_deg``) and the new fold angle (``max_flip_fold_deg``).
    """
    ao0, to0, no0 = triangle_measures(pa, pb, pc)
    ao1, to1, no1 = triangle_measures(pb, pa, pd)
    an0, tn0, nn0 = triangle_measures(pc, pd, pb)
    an1, tn1, nn1 = triangle_measures(pd, pc, pa)
    area_old = jnp.minimum(ao0, ao1)
    angle_old = jnp.minimum(to0, to1)
    r0 = quality_reason(an0, tn0, area_old, angle_old, min_area=min_area, limits=limits)
    r1 = quality_reason(an1, tn1, area_old, angle_old, min_area=min_area, limits=limits)
    # a degenerate new face outranks a needle
    quality = jnp.where((r0 == Reason.DEGENERATE) | (r1 == Reason.DEGENERATE),
                        Reason.DEGENERATE, jnp.maximum(r0, r1))
    valid0 = jnp.sum(no0 * no0, -1) > 0
    valid1 = jnp.sum(no1 * no1, -1) > 0

    def off(nn):
        # past the bound from both old normals (a zero old normal is no reference)
        far0 = ~valid0 | rotated_past(nn, no0, limits.max_flip_rotation_deg)
        far1 = ~valid1 | rotated_past(nn, no1, limits.max_flip_rotation_deg)
        return far0 & far1 & (valid0 | valid1)

    cos_fold = np.cos(np.deg2rad(limits.max_flip_fold_deg))
    new_dot = jnp.sum(nn0 * nn1, -1)
    old_dot = jnp.sum(no0 * no1, -1)
    fold = (new_dot < cos_fold) & (new_dot < old_dot)
    normal_bad = off(nn0) | off(nn1) | fold
    return jnp.where(quality != Reason.OK, quality,
                     jnp.where(normal_bad, Reason.NORMAL_FLIP, Reason.OK)).astype(jnp.int32)


# ------------------------------------------------------------------------------------ reports
def count_reasons(reason: jax.Array, mask: jax.Array) -> jax.Array:
    """``i32[N_REASONS]``: how many masked edits have each reason (jittable)."""
    r = jnp.where(mask, reason, N_REASONS)
    return jnp.zeros((N_REASONS,), jnp.int32).at[r].add(1, mode="drop")


def reason_counts_to_dict(counts, *, skip_ok: bool = True) -> dict:
    """Host side: ``{reason name: count}`` for the non-zero counts."""
    counts = np.asarray(counts)
    return {REASON_NAMES[i]: int(c) for i, c in enumerate(counts)
            if c and not (skip_ok and i == Reason.OK)}
