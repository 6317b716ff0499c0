"""Iso-surface extraction baselines on an SDF grid: MC33, MC33 + collapse, classic MC.

All functions share the baseline signature ``(sdf_grid, origin, voxel_size, *, mc_verts=None,
mc_faces=None, **params) -> (verts f64[V, 3], faces i32[F, 3])``; host-side numpy, not
jittable. Grid convention as in :mod:`prs_jax.coarse.sdf` (negative inside, ``grid[i, j, k]``
at ``origin + λ (i, j, k)``); outputs are oriented outward (positive enclosed volume).
"""

from __future__ import annotations

import numpy as np

from prs_jax.coarse.extract import collapse_short_edges, marching_cubes_33

__all__ = ["mc33", "mc33_collapse", "mc_lorensen", "orient_outward"]


def orient_outward(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Faces reversed as a whole when the enclosed signed volume is negative."""
    a, b, c = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    if np.einsum("ij,ij->i", a, np.cross(b, c)).sum() < 0:
        return np.ascontiguousarray(faces[:, ::-1])
    return faces


def mc33(sdf_grid, origin, voxel_size, *, mc_verts=None, mc_faces=None, **params):
    """MC33 (Lewiner et al. 2003, scikit-image): the paper's MC33 row (reuses a given mesh)."""
    if mc_verts is not None and mc_faces is not None:
        return np.asarray(mc_verts, np.float64), np.asarray(mc_faces, np.int32)
    return marching_cubes_33(sdf_grid, origin, voxel_size)


def mc33_collapse(sdf_grid, origin, voxel_size, *, mc_verts=None, mc_faces=None,
                  face_fraction: float = 0.33, **params):
    """MC33 followed by the shortest-edge collapse to 33% of the faces (PRS's input)."""
    v, f = mc33(sdf_grid, origin, voxel_size, mc_verts=mc_verts, mc_faces=mc_faces)
    return collapse_short_edges(v, f, face_fraction)


def mc_lorensen(sdf_grid, origin, voxel_size, *, mc_verts=None, mc_faces=None, **params):
    """Classic marching cubes (Lorensen and Cline 1987; scikit-image ``method="lorensen"``).

    The classic tables resolve ambiguous faces inconsistently, so the result may have holes;
    the benchmark reports them (``watertight``) instead of repairing them. Vertices are
    re-interpolated in float64 like :func:`~prs_jax.coarse.marching_cubes_33`.
    """
    # marching_cubes_33 already checks the orientation and flips when needed
    return marching_cubes_33(sdf_grid, origin, voxel_size, method="lorensen")
