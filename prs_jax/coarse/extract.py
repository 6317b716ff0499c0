"""Iso-surface extraction (MC33) and short-edge collapse (host-side numpy, not jittable).

* :func:`marching_cubes_33` wraps ``skimage.measure.marching_cubes(method="lewiner")``
  (Lewiner et al. 2003, the MC33 topology tables). For an SDF that is negative inside it returns
  outward (CCW) faces; vertex positions are recomputed in float64 from the grid values
  (scikit-image returns float32).
* :func:`collapse_short_edges` wraps ``igl.decimate`` (shortest-edge-first collapses to the edge
  midpoint, with libigl's link-condition check, so a closed manifold stays one), the paper's
  "collapse short edges until 33% of the faces remain".
"""

from __future__ import annotations

import igl
import numpy as np
from skimage import measure

__all__ = ["marching_cubes_33", "collapse_short_edges"]


def _refine_edge_vertices(idx_f32: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Recompute MC vertices (in index units, f32[V, 3]) in float64 on their grid edges.

    Each MC vertex lies on one grid edge: two of its index coordinates are integers. The
    coordinate along the edge is re-interpolated linearly from the two end values in float64.
    Vertices whose edge cannot be told apart (the crossing within ~1e-4 voxels of a grid point)
    keep the float32 position.
    """
    idx = idx_f32.astype(np.float64)
    frac = np.abs(idx - np.round(idx))
    axis = np.argmax(frac, axis=1)
    ok = np.take_along_axis(frac, axis[:, None], axis=1)[:, 0] > 1e-4
    rows = np.flatnonzero(ok)
    if len(rows) == 0:
        return idx
    ax = axis[rows]
    base = np.round(idx[rows]).astype(np.int64)
    lo = base.copy()
    lo[np.arange(len(rows)), ax] = np.floor(idx[rows, ax]).astype(np.int64)
    hi = lo.copy()
    hi[np.arange(len(rows)), ax] += 1
    shape = np.asarray(grid.shape)
    inside = np.all((lo >= 0) & (hi < shape), axis=1)
    rows, ax, lo, hi = rows[inside], ax[inside], lo[inside], hi[inside]
    g0 = grid[lo[:, 0], lo[:, 1], lo[:, 2]]
    g1 = grid[hi[:, 0], hi[:, 1], hi[:, 2]]
    crossing = (np.sign(g0) != np.sign(g1)) & (g0 != g1)
    rows, ax, lo, g0, g1 = rows[crossing], ax[crossing], lo[crossing], g0[crossing], g1[crossing]
    t = g0 / (g0 - g1)
    out = idx.copy()
    refined = lo.astype(np.float64)
    refined[np.arange(len(rows)), ax] += t
    out[rows] = refined
    return out


def marching_cubes_33(
    grid: np.ndarray, origin: np.ndarray, voxel_size: float, level: float = 0.0,
    method: str = "lewiner",
) -> tuple[np.ndarray, np.ndarray]:
    """Zero level set of a signed distance grid by MC33 (host-side, not jittable).

    Args:
      grid: f[nx, ny, nz] signed distance, negative inside; grid[i, j, k] is at
        ``origin + voxel_size * (i, j, k)``.
      origin: f64[3] world position of grid[0, 0, 0].
      voxel_size: λ in world units.
      level: iso value.

    Returns:
      verts f64[V, 3] in world coordinates; faces i32[F, 3] oriented so that the enclosed
      signed volume is positive (outward, CCW, for a negative-inside SDF on a padded grid).
      Grid values exactly equal to ``level`` are nudged outward by
      1e-9·λ first, so no vertex lands on a grid point (which would create degenerate faces).

    Raises:
      ValueError: the grid has no sign change (nothing to extract).
    """
    g = np.asarray(grid, np.float64) - level
    g = np.where(g == 0.0, 1e-9 * voxel_size, g)
    if not (np.any(g < 0) and np.any(g > 0)):
        raise ValueError("SDF grid has no sign change; the surface is outside the grid or empty")
    # method="lewiner" is MC33; "lorensen" the classic tables (a baseline)
    v32, faces, _, _ = measure.marching_cubes(g, 0.0, method=method)
    idx = _refine_edge_vertices(v32, g)
    verts = np.asarray(origin, np.float64)[None, :] + voxel_size * idx
    faces = faces.astype(np.int32)
    # scikit-image's default gradient_direction="descent" yields outward faces for an SDF that
    # is negative inside; verify cheaply and flip if a future version changes the convention.
    a, b, c = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    if np.einsum("ij,ij->i", a, np.cross(b, c)).sum() < 0:
        faces = faces[:, ::-1].copy()
    return verts, faces


def collapse_short_edges(
    verts: np.ndarray, faces: np.ndarray, face_fraction: float = 0.33
) -> tuple[np.ndarray, np.ndarray]:
    """Collapse shortest edges (to midpoints) until ``face_fraction`` of the faces remain.

    Host-side (libigl ``decimate``), not jittable. libigl only performs collapses that pass the
    link condition, so a closed manifold input gives a closed manifold output; on meshes where
    collapses get blocked the result may keep more faces than the target.

    Args:
      verts: f64[V, 3]; faces: int[F, 3] closed, oriented manifold.
      face_fraction: in (0, 1]; 1 returns the input unchanged.

    Returns:
      verts f64[V', 3] (unreferenced vertices removed), faces i32[F', 3], same orientation.
    """
    if not 0.0 < face_fraction <= 1.0:
        raise ValueError(f"face_fraction must be in (0, 1], got {face_fraction}")
    faces = np.asarray(faces)
    if face_fraction == 1.0:
        return np.asarray(verts, np.float64), faces.astype(np.int32)
    target = max(4, int(round(face_fraction * len(faces))))
    u, g, _, _ = igl.decimate(
        np.asfortranarray(verts, dtype=np.float64), np.asfortranarray(faces, dtype=np.int32),
        target,
    )
    if len(g) == 0:
        raise ValueError(f"short-edge collapse failed (libigl decimate returned an empty mesh on "
                         f"{len(faces)} faces); the input is probably not an edge-manifold "
                         "closed mesh: check it with `prs info`")
    return np.ascontiguousarray(u, np.float64), np.ascontiguousarray(g, np.int32)
