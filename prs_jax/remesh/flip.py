"""Flip sets: the drivers of the parallel edge flips (the primitives are in
:mod:`prs_jax.remesh.flip_ops`, re-exported here).

:func:`flip_iterations` runs the iterations of one set as one program
(:func:`~prs_jax.remesh.edit_loop.edit_loop`, shared with the postprocess); :func:`flip_set` /
:func:`flip_sets` are thin host loops around it, since ŝ is re-estimated by the priors (a
network run on patches) at the start of each set.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from prs_jax.mesh.padded import PaddedMesh
from prs_jax.mesh.topology import MeshTopology, host_topology
from prs_jax.remesh.edit_loop import FLIP_EXTRA, edit_loop, keep_extra
from prs_jax.remesh.flip_ops import (  # re-exported: the flip primitives' public names
    ImprovementFn,
    after_flips,
    carry_edge_values,
    compact_size,
    conflict_lists,
    evaluate_where,
    flip_edges,
    flip_step,
    flip_validity,
    independent_edge_set,
    quad_vertices,
    resolve_simultaneous_flips,
    second_ring_conflicts,
)
from prs_jax.remesh.invariants import RemeshLimits
from prs_jax.remesh.report import StageReport

_topology = host_topology   # numpy: no compiled program for the sort (mesh.topology.host_topology)


def _score(improvement_fn, mesh, topology):
    s = improvement_fn(mesh, topology)
    # host scores go over with device_put (jnp.asarray compiles a program per shape and dtype)
    s = (jax.device_put(np.asarray(s, np.float32)) if not isinstance(s, jax.Array)
         else s if s.dtype == jnp.float32 else s.astype(jnp.float32))
    if s.shape != (topology.edge_capacity,):
        raise ValueError(f"improvement_fn must return f32[{topology.edge_capacity}] aligned to "
                         f"topology.edges, got shape {s.shape}")
    return s


def flip_iterations(mesh: PaddedMesh, topology: MeshTopology, score: jax.Array, threshold, max_iters, *,
                    limits: RemeshLimits = RemeshLimits(), return_topology: bool = False):
    """The iterations of one flip set as one ``lax.while_loop`` (no host round trips).

    Runs :func:`flip_step` until an iteration applies nothing or ``max_iters`` iterations ran
    (at least one). Returns ``(mesh, StageReport)``: the counts summed over the iterations;
    with ``return_topology``, ``(mesh, topology, StageReport)``, the topology being
    :func:`~prs_jax.mesh.compute_topology` of the returned mesh (the loop's own, no sort).
    The loop is :func:`~prs_jax.remesh.edit_loop.edit_loop`, the program the postprocess runs
    too (compiled once for both).
    """
    mesh, topology, report = edit_loop(mesh, topology, score, np.zeros((topology.edge_capacity,), bool),
                                       np.zeros((mesh.vert_capacity,), bool), threshold, max_iters,
                                       np.bool_(False), limits=limits, protected_fn=None)   # as the postprocess
    report = keep_extra(report, FLIP_EXTRA)
    return (mesh, topology, report) if return_topology else (mesh, report)


def flip_set(mesh: PaddedMesh, improvement_fn: ImprovementFn, *, threshold: float = 0.01,
             max_iters: int = 10, limits: RemeshLimits = RemeshLimits(),
             topology: MeshTopology | None = None, return_topology: bool = False):
    """One set of flips: ŝ from ``improvement_fn`` once, then :func:`flip_iterations`.

    ``improvement_fn(mesh, topology) -> f32[Ec]`` (ŝ aligned to ``topology.edges``) is a host
    function (the priors run on the host), evaluated once, at the start; iterations flip
    independent sets of fresh candidates until none is left or ``max_iters``.
    ``topology``: the mesh's :func:`~prs_jax.mesh.compute_topology` when the caller has it
    (computed otherwise). Returns ``(mesh, StageReport)`` with ``extra["sets"] == 1``; with
    ``return_topology``, ``(mesh, topology, StageReport)`` (the returned mesh's topology).
    """
    topology = _topology(mesh) if topology is None else topology
    score = _score(improvement_fn, mesh, topology)
    mesh, topology, report = flip_iterations(mesh, topology, score, np.float32(threshold), np.int32(max_iters),
                                             limits=limits, return_topology=True)
    report = dataclasses.replace(report, extra={**report.extra, "sets": np.int32(1)})
    return (mesh, topology, report) if return_topology else (mesh, report)


def flip_sets(mesh: PaddedMesh, improvement_fn: ImprovementFn, n_sets: int = 2, *,
              threshold: float = 0.01, max_iters: int = 10,
              limits: RemeshLimits = RemeshLimits(), topology: MeshTopology | None = None,
              return_topology: bool = False):
    """``n_sets`` flip sets (the paper does 2), re-estimating ŝ at the start of each (host loop:
    the estimate runs the priors). Each set starts from the topology the previous set's loop
    ended with (no sort in between). ``topology`` / ``return_topology`` as in
    :func:`flip_set`. Returns ``(mesh, StageReport)`` summed over the sets, or ``(mesh,
    topology, StageReport)``."""
    report = StageReport.zeros(stale=0, deferred=0, sets=0)
    for _ in range(n_sets):
        mesh, topology, rep = flip_set(mesh, improvement_fn, threshold=threshold, max_iters=max_iters,
                                       limits=limits, topology=topology, return_topology=True)
        report = report.merge(rep)
    if return_topology:
        return mesh, (_topology(mesh) if topology is None else topology), report
    return mesh, report


__all__ = ["flip_edges", "flip_validity", "independent_edge_set", "second_ring_conflicts", "conflict_lists",
           "resolve_simultaneous_flips", "carry_edge_values", "flip_step", "flip_set",
           "flip_sets", "flip_iterations", "quad_vertices", "after_flips", "compact_size", "evaluate_where",
           "ImprovementFn"]
