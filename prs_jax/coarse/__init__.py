"""prs_jax.coarse: coarse (aliased) meshes from ground truth, host-side numpy (not jittable).

* :func:`signed_distance_grid` — SDF of a closed mesh on a regular grid of spacing λ, narrow
  band by Lipschitz culling on a coarser lattice (``dense=True`` for the reference).
* :func:`marching_cubes_33` — MC33 (scikit-image, Lewiner) with outward faces, float64 vertices.
* :func:`collapse_short_edges` — shortest-edge collapse (libigl) to a face fraction.
* :func:`make_coarse` — rotation, adaptive λ, SDF, MC33 and collapse in one call, returning a
  :class:`CoarseSample`.
"""

from prs_jax.coarse.extract import collapse_short_edges, marching_cubes_33
from prs_jax.coarse.pipeline import (
    CoarseSample,
    adaptive_voxel_size,
    characteristic_size,
    coarse_with_faces,
    feature_curve_extents,
    make_coarse,
    random_rotation,
    split_cases,
)
from prs_jax.coarse.sdf import MAX_GRID_SIDE, grid_shape, signed_distance_at, signed_distance_grid

__all__ = [
    "MAX_GRID_SIDE",
    "CoarseSample",
    "adaptive_voxel_size",
    "characteristic_size",
    "collapse_short_edges",
    "feature_curve_extents",
    "grid_shape",
    "coarse_with_faces",
    "make_coarse",
    "split_cases",
    "marching_cubes_33",
    "random_rotation",
    "signed_distance_at",
    "signed_distance_grid",
]
