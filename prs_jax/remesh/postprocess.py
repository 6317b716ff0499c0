"""Postprocess (paper, appendix "Details on Mesh Refinement"): fix triangles that agree with
none of their edge neighbours by flipping one of their edges.

A face is *misaligned* when the largest dot product between its unit normal and the normals of
its (up to three) edge-sharing neighbours is below ``dot_threshold`` (0.95). Every edge of a
misaligned face is a candidate; all candidates are evaluated in parallel.

Objective. The paper keeps flips that "improve the sum of such dot products computed over all
three sides". We take the sum over **all** faces of their three-sided sums, i.e. twice the sum
over interior edges of the dot product of the edge's two face normals. A flip changes only the
five edges of its quad, so its gain is ``Σ_new − Σ_old`` over those five edges (the diagonal
and the four sides, each side's outer face unchanged). Summing only the two quad faces'
three-sided sums instead would count the diagonal twice and ignore the outer faces' own sums
(which change by the same side terms); with that weighting the flip that repairs a chamfer
across a 90-degree crease has a negative gain (diagonal -1.4, sides +1.2) and is never made.

Positive-gain candidates are chosen as an independent set whose conflicts are the 2-ring
(:func:`~prs_jax.remesh.flip.second_ring_conflicts`): quads of simultaneous flips share no
edge, so their gains add up exactly and every iteration strictly raises the objective. Edges
marked protected (on the predicted feature) are never flipped: on dense meshes the
postprocess otherwise re-flattens true sharp edges (``docs/design-notes.md``). Iterates to a fixed point or
``max_iters``, inside one ``lax.while_loop`` (:func:`postprocess_loop`).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from prs_jax.mesh.padded import PaddedMesh
from prs_jax.mesh.topology import MeshTopology, host_topology
from prs_jax.remesh.alignment import (  # re-exported: the alignment primitives' public names
    MIN_GAIN,
    ProtectedFn,
    alignment_gain,
    misaligned_faces,
)
from prs_jax.remesh.edit_loop import POST_EXTRA, edit_loop, keep_extra
from prs_jax.remesh.flip_ops import (
    after_flips,
    flip_edges,
    flip_validity,
    independent_edge_set,
    resolve_simultaneous_flips,
)
from prs_jax.remesh.invariants import Reason, RemeshLimits, count_reasons
from prs_jax.remesh.report import StageReport

_topology = host_topology   # numpy: no compiled program for the sort (mesh.topology.host_topology)


@functools.partial(jax.jit, static_argnames=("limits",))
def postprocess_step(mesh: PaddedMesh, topology: MeshTopology, protected: jax.Array,
                     dot_threshold, *, limits: RemeshLimits = RemeshLimits()):
    """One postprocess iteration (jitted). ``protected: bool[Ec]`` aligned to ``topology``.

    Returns ``(mesh, topology, protected, stats)`` with the protection carried over by vertex
    pair to the new topology; ``stats`` is a :class:`StageReport` whose ``extra`` holds
    ``misaligned`` (faces), ``no_gain`` and ``deferred`` (candidates) and ``gain`` (the summed
    gain of the applied flips).
    """
    misaligned, _ = misaligned_faces(mesh, topology, dot_threshold)
    mis = jnp.concatenate([misaligned, jnp.zeros((1,), bool)])
    f0, f1 = topology.edge_faces[:, 0], topology.edge_faces[:, 1]
    proposed = topology.edge_mask & (mis[f0] | mis[f1])
    # only proposals are candidates, and only their reasons are counted
    ok, reason = flip_validity(mesh, topology, limits=limits, where=proposed)
    reason = jnp.where(protected & topology.edge_mask, Reason.PROTECTED, reason)
    ok = ok & ~protected
    gain = alignment_gain(mesh, topology, where=proposed & ok)   # only candidates need it
    positive = gain > MIN_GAIN
    candidates = proposed & ok & positive
    picked = independent_edge_set(gain, candidates, topology, ring=2)
    final = resolve_simultaneous_flips(mesh, topology, picked, gain, limits=limits)
    new_mesh = flip_edges(mesh, topology, final)
    new_topology, new_protected = after_flips(topology, new_mesh, final, protected, False)
    why = jnp.where(ok, jnp.where(picked & ~final, Reason.CONFLICT, Reason.OK), reason)
    stats = StageReport(
        proposed=jnp.sum(proposed.astype(jnp.int32)),
        applied=jnp.sum(final.astype(jnp.int32)),
        rejected=count_reasons(why, proposed & (why != Reason.OK)),
        iterations=jnp.int32(1), seconds=jnp.float32(0),
        extra=dict(misaligned=jnp.sum(misaligned.astype(jnp.int32)),
                   no_gain=jnp.sum((proposed & ok & ~positive).astype(jnp.int32)),
                   deferred=jnp.sum((candidates & ~picked).astype(jnp.int32)),
                   gain=jnp.sum(jnp.where(final, gain, 0.0))))
    return new_mesh, new_topology, new_protected, stats


def postprocess_loop(mesh: PaddedMesh, topology: MeshTopology, protected_edges: jax.Array,
                     protected_vertices: jax.Array, dot_threshold, max_iters, *,
                     protected_fn: ProtectedFn | None = None, limits: RemeshLimits = RemeshLimits(),
                     return_topology: bool = False):
    """All postprocess iterations as one ``lax.while_loop`` (no host round trips).

    An edge is protected when ``protected_edges`` marks it (carried to later topologies by
    vertex pair), when both its endpoints are ``protected_vertices`` (re-evaluated every
    iteration, so edges created on the feature are protected too), or when the static
    ``protected_fn(mesh, topology)`` marks it. Stops at the first iteration that applies
    nothing (at least one runs) or after ``max_iters``. Returns ``(mesh, StageReport)``, the
    counts summed over the iterations (with ``return_topology``, ``(mesh, topology,
    StageReport)``: the returned mesh's topology, the loop's own); ``extra`` adds
    ``misaligned_first`` / ``misaligned_last`` (faces before the first / the last iteration),
    ``min_gain`` (smallest summed gain of an iteration that applied flips; +inf when none did)
    and ``rejected_first``.

    Each iteration makes the flips of :func:`postprocess_step`; the loop is
    :func:`~prs_jax.remesh.edit_loop.edit_loop`, the program the flip sets run too (compiled
    once for both).
    """
    mesh, topology, report = edit_loop(mesh, topology, np.zeros((topology.edge_capacity,), np.float32),
                                       protected_edges, protected_vertices, dot_threshold, max_iters,
                                       np.bool_(True), limits=limits, protected_fn=protected_fn)
    report = keep_extra(report, POST_EXTRA)
    return (mesh, topology, report) if return_topology else (mesh, report)


def postprocess(mesh: PaddedMesh, *, dot_threshold: float = 0.95,
                protected_edges: jax.Array | ProtectedFn | None = None,
                protected_vertices: jax.Array | None = None, max_iters: int = 20,
                limits: RemeshLimits = RemeshLimits(), topology: MeshTopology | None = None,
                return_topology: bool = False):
    """Flip edges of misaligned faces while the summed neighbour alignment rises.

    Args:
      mesh: the refined mesh.
      dot_threshold: faces whose best neighbour dot is below it are misaligned.
      protected_edges: edges never flipped: ``bool[Ec]`` aligned to ``compute_topology(mesh)``
        (carried to later topologies by vertex pair), or a jax-traceable callable ``(mesh,
        topology) -> bool[Ec]`` re-evaluated every iteration (static: one compilation per
        callable), or ``None``.
      protected_vertices: ``bool[Vc]``: edges between two of them are never flipped
        (re-evaluated every iteration; what the pipeline passes: the snapped vertices).
      max_iters: iteration cap.  limits: :class:`RemeshLimits`.
      topology: the mesh's :func:`~prs_jax.mesh.compute_topology` when the caller has it
        (computed otherwise).
    Returns:
      ``(mesh, StageReport)``; see :func:`postprocess_loop`. With ``return_topology``, ``(mesh,
      topology, StageReport)``, the topology being that of the returned mesh (no sort).
    """
    topology = _topology(mesh) if topology is None else topology
    protected_fn = protected_edges if callable(protected_edges) else None
    carried = _bool_mask(None if protected_fn is not None else protected_edges,
                         topology.edge_capacity, "protected_edges")
    pv = _bool_mask(protected_vertices, mesh.vert_capacity, "protected_vertices")
    return postprocess_loop(mesh, topology, carried, pv, np.float32(dot_threshold), np.int32(max_iters),
                            protected_fn=protected_fn, limits=limits, return_topology=return_topology)


def _bool_mask(values, size: int, name: str):
    """``values`` as ``bool[size]`` (all False for None), checked. Host values stay numpy, which
    the jitted loop takes as they are: ``jnp.asarray`` or ``jnp.zeros`` here would each compile
    a small program in every new process."""
    out = np.zeros((size,), bool) if values is None else (
        values if isinstance(values, jax.Array) else np.asarray(values))
    if out.shape != (size,):
        raise ValueError(f"{name} must be bool[{size}], got shape {out.shape}")
    return out if out.dtype == bool else out.astype(bool)
