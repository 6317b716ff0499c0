"""Signed distance to a closed triangle mesh on a regular grid (host-side numpy + libigl).

Not jittable. The sign comes from libigl's angle-weighted pseudonormal test
(``igl.signed_distance`` with ``SIGNED_DISTANCE_TYPE_PSEUDONORMAL``), which requires a closed,
consistently oriented manifold (negative inside, positive outside).

Grid convention
---------------
Grid point ``(i, j, k)`` sits at ``origin + voxel_size * (i, j, k)`` (world units); the array
is indexed ``grid[i, j, k]`` with axes x, y, z. The grid covers the mesh bounding box plus
``padding`` voxels on every side, and the origin is shifted by half a voxel so that faces lying
on the bounding box (every axis-aligned face of an unrotated shape) fall between grid planes,
never on them.

Narrow band (the default)
-------------------------
Values are exact where ``|sdf| < band`` and clamped to ``sign * band`` elsewhere (a truncated
SDF with the correct sign everywhere). Points are culled without evaluating them using the
1-Lipschitz bound ``|sdf(p)| >= |sdf(c)| - |p - c|`` from the corners ``c`` of a 4x coarser
lattice (itself computed the same way, recursively, with a wider band): a point whose bound
reaches ``band`` is filled with the sign of the corner that proves it (that corner's ball of
radius ``|sdf(c)|`` contains no surface). Marching cubes only reads cells with a sign change,
whose corners lie within ``sqrt(3) * voxel_size`` of the surface, so any ``band >=
sqrt(3) * voxel_size`` gives marching cubes identical input to the dense grid.
"""

from __future__ import annotations

import math

import igl
import numpy as np

__all__ = ["signed_distance_grid", "grid_shape", "signed_distance_at", "MAX_GRID_SIDE", "SIGNS"]

MAX_GRID_SIDE = 1024  # grid points along any axis; beyond this memory and time explode
_COARSE_FACTOR = 4
_DENSE_BELOW = 40  # lattices at most this many points per side are evaluated densely
_CHUNK_POINTS = 1 << 21  # points per igl call (bounds the temporary memory to ~130 MB)


SIGNS = ("pseudonormal", "winding")
"""How the sign is found: libigl's angle-weighted pseudonormal test (exact for a closed,
consistently oriented manifold) or the generalized winding number (robust to holes, cracks and
self-intersections: what a user's CAD export often has)."""


def signed_distance_at(points: np.ndarray, verts: np.ndarray, faces: np.ndarray, *,
                       sign: str = "pseudonormal") -> np.ndarray:
    """f64[P] signed distance of ``points`` f64[P, 3] to the mesh; ``sign`` in :data:`SIGNS`."""
    if sign not in SIGNS:
        raise ValueError(f"sign must be one of {', '.join(SIGNS)}, not {sign!r}")
    kind = (igl.SignedDistanceType.SIGNED_DISTANCE_TYPE_PSEUDONORMAL if sign == "pseudonormal"
            else igl.SignedDistanceType.SIGNED_DISTANCE_TYPE_WINDING_NUMBER)
    points = np.ascontiguousarray(points, dtype=np.float64)
    verts = np.ascontiguousarray(verts, dtype=np.float64)
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    out = np.empty(len(points), np.float64)
    for start in range(0, len(points), _CHUNK_POINTS):
        chunk = points[start : start + _CHUNK_POINTS]
        s, _, _, _ = igl.signed_distance(chunk, verts, faces, kind)
        out[start : start + len(chunk)] = s
    return out


def grid_shape(
    verts: np.ndarray, voxel_size: float, padding: int = 3, max_side: int = MAX_GRID_SIDE
) -> tuple[np.ndarray, tuple[int, int, int]]:
    """Origin f64[3] and shape (nx, ny, nz) of the grid for a mesh's bounding box.

    Raises:
      ValueError: non-positive voxel size, or a side longer than ``max_side`` points.
    """
    if not (voxel_size > 0 and math.isfinite(voxel_size)):
        raise ValueError(f"voxel_size must be a positive number, got {voxel_size}")
    lo = np.min(verts, axis=0)
    hi = np.max(verts, axis=0)
    origin = lo - (padding + 0.5) * voxel_size
    shape = tuple(int(x) for x in np.ceil((hi - lo) / voxel_size - 1e-9).astype(np.int64)
                  + 2 * padding + 2)
    if max(shape) > max_side:
        raise ValueError(
            f"SDF grid would be {shape[0]}x{shape[1]}x{shape[2]} points (voxel size "
            f"{voxel_size:.3g}, bounding box {np.round(hi - lo, 4).tolist()}); at most "
            f"{max_side} per side are allowed: pass a larger voxel_size or a smaller resolution"
        )
    return origin, shape  # type: ignore[return-value]


def _lattice_points(origin: np.ndarray, voxel_size: float, idx: np.ndarray) -> np.ndarray:
    # one formula for every code path, so dense and narrow-band evaluate bitwise-equal points
    return origin[None, :] + voxel_size * idx.astype(np.float64)


def _dense(verts, faces, origin, voxel_size, shape, sign="pseudonormal") -> np.ndarray:
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), axis=-1)
    values = signed_distance_at(_lattice_points(origin, voxel_size, idx.reshape(-1, 3)),
                                verts, faces, sign=sign)
    return values.reshape(shape)


def _narrow_band(verts, faces, origin, voxel_size, shape, band, sign="pseudonormal") -> np.ndarray:
    """Truncated SDF (|values| <= band) on the lattice, exact where |sdf| < band."""
    if max(shape) <= _DENSE_BELOW:
        return np.clip(_dense(verts, faces, origin, voxel_size, shape, sign), -band, band)
    f = _COARSE_FACTOR
    n = np.asarray(shape)
    nc = (n - 2) // f + 2  # coarse points: f * (nc - 1) >= n - 1
    coarse_band = band + f * math.sqrt(3.0) * voxel_size
    coarse = _narrow_band(verts, faces, origin, f * voxel_size, tuple(int(x) for x in nc),
                          coarse_band, sign)
    # corners of every coarse cell, [cx, cy, cz, 8]
    offsets = np.array([[a, b, c] for a in (0, 1) for b in (0, 1) for c in (0, 1)])
    ncell = nc - 1
    corner_vals = np.stack(
        [coarse[o[0] : o[0] + ncell[0], o[1] : o[1] + ncell[1], o[2] : o[2] + ncell[2]]
         for o in offsets], axis=-1)
    cell_diag = f * math.sqrt(3.0) * voxel_size
    strongest = np.argmax(np.abs(corner_vals), axis=-1)
    strongest_val = np.take_along_axis(corner_vals, strongest[..., None], axis=-1)[..., 0]
    # default fill: every point of a cell gets the sign of the cell's strongest corner (exact for
    # cells that are skipped; overwritten below for cells that are refined)
    cell_sign = np.where(strongest_val >= 0, band, -band)
    cell_of = [np.minimum(np.arange(n[a]) // f, ncell[a] - 1) for a in range(3)]
    grid = cell_sign[np.ix_(*cell_of)].astype(np.float64)
    refine = np.argwhere(np.abs(strongest_val) < band + cell_diag)  # [R, 3] cells to refine
    if len(refine) == 0:
        return grid
    # local offsets 0..f in each axis; a point belongs to the cell whose local offset is < f,
    # except on the last cell of an axis, which also owns offset f
    loc = np.stack(np.meshgrid(*[np.arange(f + 1)] * 3, indexing="ij"), -1).reshape(-1, 3)
    dist = voxel_size * np.linalg.norm(loc[:, None, :] - f * offsets[None, :, :], axis=-1)  # [m,8]
    per_chunk = max(1, (1 << 19) // len(loc))  # cells per chunk: ~4 MB per [k, m] array
    for start in range(0, len(refine), per_chunk):
        cells = refine[start : start + per_chunk]  # [k, 3]
        fine = cells[:, None, :] * f + loc[None, :, :]  # [k, m, 3]
        owned = np.all((loc[None] < f) | (cells[:, None, :] == ncell - 1), axis=-1)
        owned &= np.all(fine < n, axis=-1)
        cv = corner_vals[cells[:, 0], cells[:, 1], cells[:, 2]]  # [k, 8]
        bound_per_corner = np.abs(cv)[:, None, :] - dist[None, :, :]  # [k, m, 8]
        best = np.argmax(bound_per_corner, axis=-1)  # [k, m]
        lower = np.take_along_axis(bound_per_corner, best[..., None], axis=-1)[..., 0]
        best_sign = np.take_along_axis(np.broadcast_to(cv[:, None, :], bound_per_corner.shape),
                                       best[..., None], axis=-1)[..., 0]
        fill_pts = fine[owned & (lower >= band)]
        grid[fill_pts[:, 0], fill_pts[:, 1], fill_pts[:, 2]] = np.where(
            best_sign[owned & (lower >= band)] >= 0, band, -band)
        eval_pts = fine[owned & (lower < band)]
        if len(eval_pts):
            vals = signed_distance_at(_lattice_points(origin, voxel_size, eval_pts), verts, faces, sign=sign)
            grid[eval_pts[:, 0], eval_pts[:, 1], eval_pts[:, 2]] = np.clip(vals, -band, band)
    return grid


def signed_distance_grid(
    verts: np.ndarray,
    faces: np.ndarray,
    voxel_size: float,
    *,
    padding: int = 3,
    band: float | None = None,
    dense: bool = False,
    max_side: int = MAX_GRID_SIDE,
    sign: str = "pseudonormal",
) -> tuple[np.ndarray, np.ndarray]:
    """Signed distance to a closed oriented mesh on a regular grid (host-side, not jittable).

    Args:
      verts: f64[V, 3] world coordinates.
      faces: int[F, 3] outward (CCW) triangles of a closed manifold.
      voxel_size: λ, the grid spacing in world units.
      padding: grid points added beyond the bounding box on each side (plus half a voxel).
      band: narrow-band half-width in world units (default 2λ); must be >= sqrt(3)·λ so that
        marching cubes sees exact values in every cell it triangulates.
      dense: evaluate every grid point exactly, without clamping (the slow reference).
      max_side: refuse grids with more points along an axis (ValueError).
      sign: :data:`SIGNS`; "winding" for meshes that are open or not consistently oriented.

    Returns:
      grid: f64[nx, ny, nz] signed distances (negative inside); narrow band: exact where
        ``|sdf| < band``, ``±band`` (correct sign) elsewhere.
      origin: f64[3] world position of ``grid[0, 0, 0]``.
    """
    verts = np.asarray(verts, np.float64)
    faces = np.asarray(faces, np.int64)
    origin, shape = grid_shape(verts, voxel_size, padding, max_side)
    if dense:
        return _dense(verts, faces, origin, voxel_size, shape, sign), origin
    band = 2.0 * voxel_size if band is None else float(band)
    if band < math.sqrt(3.0) * voxel_size * (1 - 1e-12):
        raise ValueError(
            f"band {band:.3g} is narrower than sqrt(3) * voxel_size = "
            f"{math.sqrt(3) * voxel_size:.3g}; marching cubes would read clamped values"
        )
    return _narrow_band(verts, faces, origin, voxel_size, shape, band, sign), origin
