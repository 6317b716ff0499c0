"""Ground-truth guidance fields on a coarse mesh (paper Section 3.1, eqs. 1-2, appendix).

* :func:`distance_direction_to_feature` - eq. 1: ``d^ε`` (per vertex, in λ, truncated at ε = 4)
  and ``r^ε`` (unit where ``d < ε``, else 0) against the GT feature curves as exact segments.
* :func:`face_normal_consistency` - the appendix estimate of ``nc(f)``.
* :func:`surface_improvement` - ``s(e)`` for the isolated flip of every interior edge at once.
* :func:`correspondence_maps` - ``π_c→g`` and ``π_g→c`` by sampling and closest points.

Host side (numpy + libigl AABB queries), vectorised over elements (no per-edge Python loops).
"""

from prs_jax.fields.feature_fields import (
    distance_direction_to_feature,
    feature_segments,
    ground_truth_snap,
    snap_targets,
)
from prs_jax.fields.improvement import (
                                           correspondence_maps,
                                           edge_flip_quads,
                                           face_normal_consistency,
                                           surface_improvement,
                                           surface_improvement_reference,
)

__all__ = [
    "distance_direction_to_feature", "feature_segments", "ground_truth_snap", "snap_targets", "correspondence_maps",
    "edge_flip_quads", "face_normal_consistency", "surface_improvement",
    "surface_improvement_reference",
]
