"""Remeshing stages as pure jitted functions over a :class:`~prs_jax.mesh.PaddedMesh`.

* :func:`snap_vertices`: move near-feature vertices onto the feature (fields in λ).
* :func:`flip_set` / :func:`flip_sets`: sets of parallel, independent edge flips driven by a
  surface-improvement field; :func:`flip_edges`, :func:`flip_validity`,
  :func:`independent_edge_set` are the jitted building blocks.
* :func:`postprocess`: flip edges of faces that agree with none of their neighbours.

Every edit is checked by the vectorised invariants in :mod:`prs_jax.remesh.invariants`
(:class:`RemeshLimits`, :class:`Reason`); each stage returns ``(mesh, StageReport)``, one pytree
with proposed, applied, rejected-by-reason, iterations and seconds (:mod:`prs_jax.remesh.report`).
"""

from prs_jax.remesh.flip import (
                                       carry_edge_values,
                                       flip_edges,
                                       flip_iterations,
                                       flip_set,
                                       flip_sets,
                                       flip_step,
                                       flip_validity,
                                       independent_edge_set,
                                       quad_vertices,
                                       resolve_simultaneous_flips,
                                       second_ring_conflicts,
)
from prs_jax.remesh.invariants import (
                                       N_REASONS,
                                       REASON_NAMES,
                                       Reason,
                                       RemeshLimits,
                                       count_reasons,
                                       flip_geometry_reasons,
                                       mean_face_area,
                                       quality_reason,
                                       reason_counts_to_dict,
                                       snap_face_reasons,
                                       triangle_measures,
)
from prs_jax.remesh.postprocess import alignment_gain, misaligned_faces, postprocess, postprocess_loop, postprocess_step
from prs_jax.remesh.report import StageReport
from prs_jax.remesh.snap import boundary_vertices, snap_vertices

__all__ = [name for name in dir() if not name.startswith("_")]
