"""One compiled program for both flip loops: the flip sets' iterations and the postprocess.

A flip-set iteration (:func:`~prs_jax.remesh.flip.flip_step`) and a postprocess iteration
(:func:`~prs_jax.remesh.postprocess.postprocess_step`) differ only in how they propose edges
and rank them:

* flip set: edges whose score ŝ is above the threshold and whose quad no earlier iteration of
  the set modified, ranked by ŝ, conflicts the 1-ring;
* postprocess: edges of misaligned faces that are not protected and whose alignment gain is
  positive, ranked by the gain, conflicts the 2-ring.

Everything else is the same: the validity checks, the joint resolution of simultaneous flips,
the flips themselves, the new topology and the per-edge value carried to it. Compiled as two
programs those shared parts were compiled twice, and XLA's compilation of the two loops was
8.6 s of a first 100k-face call on 2 cores (4.4 s and 4.2 s; the rest of the edit stages took
3.2 s). :func:`edit_loop` is the one program: ``is_post`` (a traced flag) picks the proposal and
ranking branch (``lax.cond``), so both loops run the same compiled executable and a first call
compiles the shared parts once. The results are those of the two step functions, which stay as
the reference (tests compare them).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from prs_jax.mesh.padded import PaddedMesh
from prs_jax.mesh.topology import MeshTopology
from prs_jax.remesh.alignment import MIN_GAIN, ProtectedFn, _vertex_protection, alignment_gain, misaligned_faces
from prs_jax.remesh.flip_ops import (
    _modified_faces,
    after_flips,
    flip_edges,
    flip_validity,
    independent_edge_set,
    resolve_simultaneous_flips,
)
from prs_jax.remesh.invariants import N_REASONS, Reason, RemeshLimits, count_reasons
from prs_jax.remesh.report import StageReport
from prs_jax.runtime import exported_jit

FLIP_EXTRA = ("stale", "deferred", "sets")
"""The ``extra`` keys of a flip set's report."""
POST_EXTRA = ("misaligned", "no_gain", "deferred", "gain", "misaligned_first", "misaligned_last",
              "min_gain", "rejected_first")
"""The ``extra`` keys of the postprocess's report."""


def _i32_sum(mask):
    return jnp.sum(mask.astype(jnp.int32))


def edit_step(mesh: PaddedMesh, topology: MeshTopology, carried: jax.Array, modified: jax.Array,
              threshold, is_post, protected_vertices: jax.Array, *, limits: RemeshLimits,
              protected_fn: ProtectedFn | None = None):
    """One iteration of a flip set (``is_post`` False) or of the postprocess (True); jittable.

    ``carried f32[Ec]`` is the flip set's score ŝ, or the postprocess's carried protection (1.0 =
    protected); ``modified bool[Fc]`` the faces the flip set changed so far; ``threshold`` the
    score threshold or the postprocess's dot threshold; ``protected_vertices bool[Vc]``: edges
    between two of them are protected (postprocess only). Returns ``(mesh, topology, carried,
    modified, stats)``, ``stats.extra`` holding the keys of both reports.
    """
    ec = topology.edge_capacity
    f0, f1 = topology.edge_faces[:, 0], topology.edge_faces[:, 1]
    score = jnp.where(jnp.isfinite(carried), carried, -jnp.inf)

    def flip_proposals(_):
        mod = jnp.concatenate([modified, jnp.zeros((1,), bool)])
        stale = mod[f0] | mod[f1]
        above = topology.edge_mask & (score > threshold)
        return above & ~stale, jnp.zeros((ec,), bool), _i32_sum(above & stale), jnp.int32(0)

    def post_proposals(_):
        misaligned, _ = misaligned_faces(mesh, topology, threshold)
        mis = jnp.concatenate([misaligned, jnp.zeros((1,), bool)])
        protected = (carried > 0.5) | _vertex_protection(topology, protected_vertices)
        if protected_fn is not None:
            protected = protected | protected_fn(mesh, topology)
        return (topology.edge_mask & (mis[f0] | mis[f1]), protected, jnp.int32(0),
                _i32_sum(misaligned))

    proposed, protected, stale, misaligned = jax.lax.cond(is_post, post_proposals, flip_proposals, None)
    # only proposals are candidates, and only their reasons are counted
    ok, reason = flip_validity(mesh, topology, limits=limits, where=proposed)
    reason = jnp.where(protected & topology.edge_mask, Reason.PROTECTED, reason)
    ok = ok & ~protected

    def flip_pick(_):
        candidates = proposed & ok
        return score, candidates, independent_edge_set(score, candidates, topology), jnp.int32(0)

    def post_pick(_):
        gain = alignment_gain(mesh, topology, where=proposed & ok)   # only candidates need it
        positive = gain > MIN_GAIN
        candidates = proposed & ok & positive
        picked = independent_edge_set(gain, candidates, topology, ring=2)
        return gain, candidates, picked, _i32_sum(proposed & ok & ~positive)

    priority, candidates, picked, no_gain = jax.lax.cond(is_post, post_pick, flip_pick, None)
    final = resolve_simultaneous_flips(mesh, topology, picked, priority, limits=limits)
    new_mesh = flip_edges(mesh, topology, final)
    values = jnp.where(is_post, protected.astype(jnp.float32), score)
    fill = jnp.where(is_post, jnp.float32(0.0), jnp.float32(-jnp.inf))
    new_topology, new_carried = after_flips(topology, new_mesh, final, values, fill)
    why = jnp.where(ok, jnp.where(picked & ~final, Reason.CONFLICT, Reason.OK), reason)
    stats = StageReport(
        proposed=_i32_sum(proposed), applied=_i32_sum(final),
        # applied edges are OK, so this equals the flip step's "proposed and not applied"
        rejected=count_reasons(why, proposed & (why != Reason.OK)),
        iterations=jnp.int32(1), seconds=jnp.float32(0),
        extra=dict(stale=stale, deferred=_i32_sum(candidates & ~picked), sets=jnp.int32(0),
                   misaligned=misaligned, no_gain=no_gain,
                   gain=jnp.where(is_post, jnp.sum(jnp.where(final, priority, 0.0)), 0.0)))
    return new_mesh, new_topology, new_carried, _modified_faces(modified, topology, final), stats


@exported_jit(static_argnames=("limits", "protected_fn"))
def edit_loop(mesh: PaddedMesh, topology: MeshTopology, score: jax.Array, protected_edges: jax.Array,
              protected_vertices: jax.Array, threshold, max_iters, is_post, *,
              limits: RemeshLimits = RemeshLimits(), protected_fn: ProtectedFn | None = None):
    """The iterations of one flip set (``is_post`` False: ``score f32[Ec]``, ``threshold`` on ŝ)
    or of the postprocess (True: ``protected_edges bool[Ec]``, ``protected_vertices bool[Vc]``,
    ``threshold`` the dot threshold) as one ``lax.while_loop`` (jitted, no host round trips).

    The argument the mode does not use is ignored (pass zeros of its shape: every call then has
    the same signature, so both loops share one compiled program). Stops at the first iteration
    that applies nothing (at least one runs) or after ``max_iters``. Returns ``(mesh,
    StageReport)`` with the counts summed over the iterations and the ``extra`` keys of both
    reports (:data:`FLIP_EXTRA`, :data:`POST_EXTRA`); :func:`~prs_jax.remesh.flip.flip_iterations`
    and :func:`~prs_jax.remesh.postprocess.postprocess_loop` keep their own. Also returns the
    loop's last topology, which is :func:`~prs_jax.mesh.compute_topology` of the returned mesh
    (array for array: the loop updates it after every iteration's flips), so the stage after the
    loop need not sort the edges again (about 70 ms at 100k faces): ``(mesh, topology, report)``.
    """
    carried0 = jnp.where(is_post, protected_edges.astype(jnp.float32), score.astype(jnp.float32))

    def cond(state):
        _, _, _, _, rep, last = state
        return (rep.iterations < max_iters) & ((rep.iterations == 0) | (last > 0))

    def body(state):
        m, t, carried, modified, rep, _ = state
        m, t, carried, modified, stats = edit_step(m, t, carried, modified, threshold, is_post,
                                                   protected_vertices, limits=limits,
                                                   protected_fn=protected_fn)
        first = rep.iterations == 0
        min_gain = jnp.where(stats.applied > 0, jnp.minimum(rep.extra["min_gain"], stats.extra["gain"]),
                             rep.extra["min_gain"])
        merged = rep.merge(stats,
                           misaligned_first=jnp.where(first, stats.extra["misaligned"],
                                                      rep.extra["misaligned_first"]),
                           misaligned_last=stats.extra["misaligned"], min_gain=min_gain,
                           rejected_first=jnp.where(first, stats.rejected, rep.extra["rejected_first"]))
        return m, t, carried, modified, merged, stats.applied

    rep0 = StageReport.zeros(stale=jnp.int32(0), deferred=jnp.int32(0), sets=jnp.int32(0),
                             misaligned=jnp.int32(0), no_gain=jnp.int32(0), gain=jnp.float32(0),
                             misaligned_first=jnp.int32(0), misaligned_last=jnp.int32(0),
                             min_gain=jnp.float32(jnp.inf),
                             rejected_first=jnp.zeros((N_REASONS,), jnp.int32))
    state0 = (mesh, topology, carried0, jnp.zeros((mesh.face_capacity,), bool), rep0, jnp.int32(0))
    mesh, topology, _, _, report, _ = jax.lax.while_loop(cond, body, state0)
    return mesh, topology, report


def keep_extra(report: StageReport, keys) -> StageReport:
    """``report`` with only the ``extra`` entries ``keys`` (no computation: a host-side pick)."""
    return StageReport(proposed=report.proposed, applied=report.applied, rejected=report.rejected,
                       iterations=report.iterations, seconds=report.seconds,
                       extra={k: report.extra[k] for k in keys})


__all__ = ["edit_step", "edit_loop", "keep_extra", "FLIP_EXTRA", "POST_EXTRA"]
