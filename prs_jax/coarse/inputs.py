"""Marching-cubes inputs for PRS from a user's own mesh or sampled grid (host numpy; ``prs mc``).

PRS remeshes the MC33 mesh of a signed distance field, so a CAD tessellation (long thin
triangles) or a scan has to become one first. Two sources:

* :func:`mc_from_mesh`: a triangle mesh (STL/OBJ/PLY/OFF). Its signed distance is sampled on a
  grid of the requested resolution with the benchmark's own narrow-band SDF
  (:func:`~prs_jax.coarse.sdf.signed_distance_grid`), signed by libigl's pseudonormal test when
  the mesh is closed and consistently oriented, and by the generalized winding number otherwise
  (open or cracked exports); then MC33 (:func:`~prs_jax.coarse.extract.marching_cubes_33`).
* :func:`mc_from_grid`: a sampled SDF (negative inside) or an occupancy grid (1 inside), what
  neural-field users have, with its voxel size and origin.

Both return an :class:`MCInput` whose :meth:`~MCInput.sidecar` is the small JSON that ``prs mc``
writes beside the mesh (``OUT.json`` for ``OUT.obj``): λ, origin, grid shape and source.
``prs remesh`` reads it (:func:`read_sidecar`), so λ is exact instead of estimated.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from prs_jax.coarse.extract import marching_cubes_33
from prs_jax.coarse.sdf import MAX_GRID_SIDE, SIGNS, signed_distance_grid
from prs_jax.mesh.host import validate_arrays
from prs_jax.mesh.info import invariant_summary
from prs_jax.shapes import signed_volume

__all__ = ["MCInput", "SIDECAR_FORMAT", "mc_from_mesh", "mc_from_grid", "load_grid", "sidecar_path",
           "read_sidecar"]

SIDECAR_FORMAT = "prs_jax/mc-input/1"


@dataclasses.dataclass
class MCInput:
    """An MC33 mesh made for PRS, and how it was made.

    Attributes:
      verts, faces: the mesh (``f64[V, 3]``, ``i32[F, 3]``, outward).
      voxel_size: λ in world units.  origin: ``f64[3]`` of grid point (0, 0, 0).
      grid_shape: points per axis.  source: what it was made from (a path or a description).
      sign: how the inside was told from the outside (``pseudonormal``, ``winding``,
        ``sdf``, ``occupancy``).  notes: what was changed on the way (one line each).
    """

    verts: np.ndarray
    faces: np.ndarray
    voxel_size: float
    origin: np.ndarray
    grid_shape: tuple
    source: str
    sign: str
    notes: list = dataclasses.field(default_factory=list)

    def sidecar(self) -> dict:
        return dict(format=SIDECAR_FORMAT, voxel_size=float(self.voxel_size),
                    origin=[float(x) for x in self.origin], grid_shape=[int(x) for x in self.grid_shape],
                    source=str(self.source), sign=self.sign, extractor="MC33 (scikit-image, lewiner)",
                    vertices=int(len(self.verts)), faces=int(len(self.faces)), notes=list(self.notes))


def _closed_and_oriented(verts, faces) -> bool:
    s = invariant_summary(verts, faces)
    return s["boundary_edges"] == 0 and s["nonmanifold_edges"] == 0 and s["inconsistent_edges"] == 0


def mc_from_mesh(verts, faces, *, resolution: int | None = None, voxel_size: float | None = None,
                 sign: str = "auto", source: str = "mesh", max_side: int = MAX_GRID_SIDE) -> MCInput:
    """The MC33 mesh of a triangle mesh's signed distance (module docstring).

    Args:
      verts, faces: the mesh.  resolution: voxels along the longest side of its bounding box;
        or voxel_size: λ in world units (exactly one of the two).
      sign: ``auto`` (pseudonormal when closed and consistently oriented, else winding number),
        or one of :data:`~prs_jax.coarse.sdf.SIGNS`.
      max_side: refuse grids with more points along an axis.

    Raises:
      ValueError: bad sizes (one line, with what to pass instead), or nothing to extract.
    """
    v, f = validate_arrays(verts, faces)
    v = v.astype(np.float64)
    f = f.astype(np.int64)
    if (resolution is None) == (voxel_size is None):
        raise ValueError("pass exactly one of resolution (voxels along the longest side) or voxel_size")
    extent = float(np.max(v.max(0) - v.min(0)))
    if not extent > 0:
        raise ValueError("the mesh has no extent (all vertices coincide)")
    if resolution is not None:
        if not 8 <= int(resolution) <= max_side - 8:
            raise ValueError(f"resolution must be between 8 and {max_side - 8} voxels, got {resolution}")
        lam = extent / int(resolution)
    else:
        lam = float(voxel_size)
        if not (np.isfinite(lam) and lam > 0):
            raise ValueError(f"voxel size must be a positive number, got {voxel_size}")
    notes = []
    if sign == "auto":
        sign = "pseudonormal" if _closed_and_oriented(v, f) else "winding"
        if sign == "winding":
            notes.append("the mesh is open or not consistently oriented: inside told by the winding number")
    if sign not in SIGNS:
        raise ValueError(f"sign must be auto or one of {', '.join(SIGNS)}, not {sign!r}")
    if sign == "pseudonormal" and signed_volume(v, f) < 0:
        f = f[:, ::-1]
        notes.append("the mesh was inside out (negative volume): its faces were reversed")
    grid, origin = signed_distance_grid(v, f, lam, max_side=max_side, sign=sign)
    mv, mf = marching_cubes_33(grid, origin, lam)
    return MCInput(mv, mf, lam, origin, tuple(grid.shape), source, sign, notes)


def load_grid(path) -> np.ndarray:
    """The 3-D array of a ``.npy`` file, or of a ``.npz`` file's ``sdf``, ``occupancy`` or
    ``grid`` entry (or its only one). Raises ValueError (one line) otherwise."""
    path = Path(path)
    try:
        data = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as err:
        raise ValueError(f"{path}: cannot read a numpy grid ({err})") from None
    if isinstance(data, np.lib.npyio.NpzFile):
        names = list(data.files)
        pick = next((n for n in ("sdf", "occupancy", "grid") if n in names), names[0] if len(names) == 1 else None)
        if pick is None:
            raise ValueError(f"{path}: holds {', '.join(names)}; name the grid sdf, occupancy or grid")
        data = data[pick]
    grid = np.asarray(data)
    if grid.ndim != 3 or min(grid.shape) < 2:
        raise ValueError(f"{path}: expected a 3-D grid, got an array of shape {grid.shape}")
    return grid


def mc_from_grid(grid, *, voxel_size: float, origin=(0.0, 0.0, 0.0), kind: str = "auto",
                 source: str = "grid") -> MCInput:
    """The MC33 mesh of a sampled SDF (negative inside) or occupancy grid (1 inside).

    ``grid[i, j, k]`` is at ``origin + voxel_size * (i, j, k)``. ``kind``: ``sdf``,
    ``occupancy`` or ``auto`` (occupancy when every value is 0 or 1 or the array is boolean).
    The grid is padded by one outside layer, so a surface that touches the border is closed; an
    SDF that is positive inside (its border mostly negative) is negated, and says so."""
    g = np.asarray(grid)
    lam = float(voxel_size)
    if not (np.isfinite(lam) and lam > 0):
        raise ValueError(f"voxel size must be a positive number, got {voxel_size}")
    o = np.asarray(origin, np.float64).reshape(3)
    if not np.all(np.isfinite(g.astype(np.float64))):
        raise ValueError("the grid holds NaN or infinite values")
    if kind == "auto":
        kind = "occupancy" if g.dtype == bool or np.all((g == 0) | (g == 1)) else "sdf"
    notes = []
    if kind == "occupancy":
        field = 0.5 - g.astype(np.float64)           # negative inside, level 0
    elif kind == "sdf":
        field = g.astype(np.float64)
        border = np.concatenate([field[[0, -1]].ravel(), field[:, [0, -1]].ravel(), field[:, :, [0, -1]].ravel()])
        if np.mean(border < 0) > 0.5:
            field = -field
            notes.append("the SDF was positive inside (its border is mostly negative): it was negated")
    else:
        raise ValueError(f"grid kind must be auto, sdf or occupancy, not {kind!r}")
    outside = float(max(np.abs(field).max(), lam))
    padded = np.pad(field, 1, constant_values=outside)
    mv, mf = marching_cubes_33(padded, o - lam, lam)
    return MCInput(mv, mf, lam, o, tuple(g.shape), source, kind, notes)


def sidecar_path(mesh_path) -> Path:
    """``OUT.json`` for ``OUT.obj``."""
    return Path(mesh_path).with_suffix(".json")


def read_sidecar(mesh_path) -> dict | None:
    """The sidecar ``prs mc`` wrote beside ``mesh_path``, or None when there is none (a JSON
    file of another kind, such as a ``--report``, is not a sidecar)."""
    p = sidecar_path(mesh_path)
    if not p.is_file():
        return None
    try:
        data = json.loads(p.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict) or data.get("format") != SIDECAR_FORMAT:
        return None
    lam = data.get("voxel_size")
    if not (isinstance(lam, (int, float)) and np.isfinite(lam) and lam > 0):
        return None
    return data
