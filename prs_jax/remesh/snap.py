"""Snap vertices onto predicted sharp features: ``v <- v + d̂(v) · λ · r̂(v)`` where ``d̂ <= 2``.

Units: the fields are given **in units of λ** (the voxel size), as the networks predict them:
``distance f32[Vc]`` is the distance to the nearest feature divided by λ, ``direction
f32[Vc, 3]`` points towards it (normalised here; its length is ignored). The displacement in
world units is ``distance · voxel_size · direction``; ``threshold`` is in λ too (the paper's
α_prox = 2λ).

All near vertices move at once. Then every face touching a moved vertex is checked
(:func:`prs_jax.remesh.invariants.snap_face_reasons`: degenerate, needle, normal rotated past
``limits.max_normal_rotation_deg`` or flipped). Withdrawal policy, to a fixed point inside a
``lax.while_loop``: for each violating face, the moved corner with the **largest displacement**
goes back to its old position (the smallest edit that can fix the face, so that the other
corners keep their snaps); after ``max_rounds`` such rounds, every moved corner of a still
violating face goes back. Each round withdraws at least one move, and the unedited mesh passes
every check by construction, so the loop terminates with a mesh whose edited faces all pass.
Boundary vertices (and vertices of non-manifold edges) never move. The topology is untouched,
so the vertex count and the Euler characteristic are unchanged by construction.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from prs_jax.mesh import geometry
from prs_jax.mesh.padded import PaddedMesh
from prs_jax.mesh.topology import MeshTopology
from prs_jax.remesh.invariants import Reason, RemeshLimits, count_reasons, snap_face_reasons
from prs_jax.remesh.report import StageReport
from prs_jax.runtime import exported_jit


def boundary_vertices(mesh: PaddedMesh, topology: MeshTopology) -> jax.Array:
    """``bool[Vc]``: vertices on a boundary or non-manifold edge (never moved by snaps)."""
    e = topology.edges
    fixed = topology.edge_mask & (topology.edge_face_count != 2)
    ids = jnp.where(fixed[:, None], e, mesh.vert_capacity)
    return jnp.zeros((mesh.vert_capacity,), bool).at[ids.reshape(-1)].set(True, mode="drop")


@exported_jit(static_argnames=("limits", "max_rounds"))
def snap_vertices(mesh: PaddedMesh, topology: MeshTopology, distance: jax.Array,
                  direction: jax.Array, *, voxel_size=1.0, threshold=2.0,
                  limits: RemeshLimits = RemeshLimits(), max_rounds: int = 8,
                  confidence: jax.Array | None = None, min_confidence=0.5):
    """Snap near-feature vertices onto the feature (jitted; see the module docstring).

    Args:
      mesh, topology: the mesh and its :func:`~prs_jax.mesh.compute_topology`.
      distance: ``f32[Vc]`` distance to the feature in λ.  direction: ``f32[Vc, 3]`` towards it.
      voxel_size: λ in world units.  threshold: snap where ``distance <= threshold`` (in λ).
      limits: static :class:`RemeshLimits`.  max_rounds: static; largest-displacement-first
        rounds before whole faces are withdrawn.
      confidence: optional ``f32[Vc]``; vertices with ``confidence < min_confidence`` are skipped.
    Returns:
      ``(mesh, StageReport)``; only ``verts`` changes. ``iterations`` counts withdrawal rounds;
      ``extra``: ``unsure`` (near vertices skipped for low confidence, not proposed),
      ``moved bool[Vc]`` and ``reason i32[Vc]`` (why a proposed vertex did not move, ``OK``
      otherwise; a vertex withdrawn for several faces keeps the largest code).
    """
    vc = mesh.vert_capacity
    verts = mesh.verts
    dist = distance.astype(verts.dtype)
    finite = jnp.isfinite(dist) & jnp.all(jnp.isfinite(direction), axis=-1)
    dist = jnp.where(finite, dist, 0.0)
    unit = geometry.safe_normalize(jnp.where(finite[:, None], direction, 0.0).astype(verts.dtype))
    near = mesh.vert_mask & finite & (dist <= threshold)
    sure = (jnp.ones((vc,), bool) if confidence is None
            else jnp.nan_to_num(confidence, nan=-jnp.inf) >= min_confidence)
    proposed = near & sure
    fixed = boundary_vertices(mesh, topology)
    reason0 = jnp.where(proposed & fixed, Reason.BOUNDARY, Reason.OK).astype(jnp.int32)
    moving0 = proposed & ~fixed
    disp = (dist * voxel_size)[:, None] * unit
    target = verts + disp
    disp_len = jnp.concatenate([geometry.safe_norm(disp), jnp.full((1,), -1.0, verts.dtype)])
    faces = mesh.faces

    def face_reasons(moving):
        return snap_face_reasons(mesh, jnp.where(moving[:, None], target, verts), limits=limits)

    def cond(state):
        _, _, _, fr = state
        return jnp.any(fr != Reason.OK)

    def body(state):
        moving, reason, rounds, fr = state
        bad = fr != Reason.OK
        moving_pad = jnp.concatenate([moving, jnp.zeros((1,), bool)])
        corner_moved = moving_pad[faces]                                    # [Fc, 3]
        corner_len = jnp.where(corner_moved, disp_len[faces], -1.0)
        largest = jax.nn.one_hot(jnp.argmax(corner_len, axis=1), 3, dtype=bool)
        pick = jnp.where(rounds < max_rounds, largest & corner_moved, corner_moved)
        pick = pick & bad[:, None]
        ids = jnp.where(pick, faces, vc).reshape(-1)
        revert = jnp.zeros((vc,), bool).at[ids].set(True, mode="drop")
        codes = jnp.where(pick, fr[:, None], Reason.OK).reshape(-1).astype(jnp.int32)
        reason = reason.at[ids].max(codes, mode="drop")
        moving = moving & ~revert
        return moving, reason, rounds + 1, face_reasons(moving)

    state0 = (moving0, reason0, jnp.int32(0), face_reasons(moving0))
    moving, reason, rounds, _ = jax.lax.while_loop(cond, body, state0)
    new_verts = jnp.where(moving[:, None], target, verts)
    report = StageReport(
        proposed=jnp.sum(proposed.astype(jnp.int32)),
        applied=jnp.sum(moving.astype(jnp.int32)),
        rejected=count_reasons(reason, proposed & ~moving),
        iterations=rounds, seconds=jnp.float32(0),
        extra=dict(unsure=jnp.sum((near & ~sure).astype(jnp.int32)), moved=moving,
                   reason=jnp.where(proposed, reason, Reason.OK)))
    return mesh.replace(verts=new_verts), report
