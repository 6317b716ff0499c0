"""Coarse-mesh construction (paper Sec. 3.1 and appendix "Details on Data Construction").

GT shape --(random rotation)--> SDF on a grid of voxel size λ --(MC33)--> coarse mesh
--(shortest-edge collapse to 33% of the faces)--> training input. Host-side numpy, not jittable.

Adaptive sampling distance. The paper scales each shape by β_S so that λ·n = β_S·l_S for a
fixed λ, where l_S is the α_curve-quantile of the feature-curve extents. We keep the shape in
its own units and scale the grid instead: λ = l_S / n. The two are the same construction up to
a global scale (the coarse mesh in our units equals the paper's divided by β_S), and all
λ-relative quantities (ε = 4λ, snap radius 2λ, patch radius 32λ) carry over unchanged.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from prs_jax.coarse.extract import collapse_short_edges, marching_cubes_33
from prs_jax.coarse.sdf import MAX_GRID_SIDE, signed_distance_grid
from prs_jax.shapes.cad_shape import CADShape
from prs_jax.shapes.procedural import generate_shape, split_seed

__all__ = [
    "CoarseSample",
    "random_rotation",
    "feature_curve_extents",
    "characteristic_size",
    "adaptive_voxel_size",
    "coarse_with_faces",
    "make_coarse",
    "split_cases",
]


@dataclasses.dataclass(frozen=True, eq=False)
class CoarseSample:
    """A coarse mesh with its ground truth, all in the same (rotated) world frame.

    Attributes:
      verts, faces: f64[V, 3], i32[F, 3] coarse mesh (after collapse when requested; else equal
        to the MC mesh); outward orientation, closed manifold.
      mc_verts, mc_faces: the MC33 mesh before collapse.
      gt_verts, gt_faces, gt_feature_edges: the ground truth after the same rotation (about its
        bounding-box centre); i32[K, 2] feature edges index gt_verts.
      voxel_size: λ in world units (the SDF grid spacing).
      rotation: f64[3, 3], ``gt_verts = (shape.verts - c) @ rotation.T + c`` with c the shape's
        bounding-box centre.
      shape_name: name of the source shape; seed: the seed of the rotation.
    """

    verts: np.ndarray
    faces: np.ndarray
    mc_verts: np.ndarray
    mc_faces: np.ndarray
    gt_verts: np.ndarray
    gt_faces: np.ndarray
    gt_feature_edges: np.ndarray
    voxel_size: float
    rotation: np.ndarray
    shape_name: str
    seed: int


def random_rotation(seed: int) -> np.ndarray:
    """f64[3, 3] rotation drawn uniformly (Haar measure) on SO(3), deterministic in ``seed``.

    A normalised 4D Gaussian is a uniform unit quaternion; q and -q give the same rotation.
    """
    return rotation_from_rng(np.random.default_rng([int(seed), 0x5EED]))


def rotation_from_rng(rng: np.random.Generator) -> np.ndarray:
    """f64[3, 3] uniform rotation from a numpy generator (a normalised 4D Gaussian quaternion)."""
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def feature_curve_extents(shape: CADShape) -> np.ndarray:
    """f64[C]: l_γ = max over axes of (max - min) coordinate along each feature curve γ."""
    curves = shape.feature_curves()
    return np.array([float(np.ptp(shape.verts[c], axis=0).max()) for c in curves], np.float64)


def characteristic_size(shape: CADShape, alpha_curve: float = 0.25) -> float:
    """l_S: the ``alpha_curve``-quantile of the feature-curve extents (world units).

    Computed on the shape as given (before any random rotation), so λ does not depend on the
    rotation seed. Raises ValueError for a shape without feature edges.
    """
    extents = feature_curve_extents(shape)
    if extents.size == 0:
        raise ValueError(
            f"shape {shape.name!r} has no feature curves, so no characteristic size; pass "
            "voxel_size or resolution explicitly"
        )
    return float(np.quantile(extents, alpha_curve))


def adaptive_voxel_size(shape: CADShape, n_samples: int = 80, alpha_curve: float = 0.25) -> float:
    """λ = l_S / n: the voxel size at which the characteristic curve size spans n samples."""
    if n_samples <= 0:
        raise ValueError(f"n_samples must be positive, got {n_samples}")
    return characteristic_size(shape, alpha_curve) / float(n_samples)


def make_coarse(
    shape: CADShape,
    *,
    seed: int,
    voxel_size: float | None = None,
    resolution: int | None = None,
    n_samples: int = 80,
    alpha_curve: float = 0.25,
    rotate: bool = True,
    collapse_fraction: float | None = 0.33,
    band: float | None = None,
    max_side: int = MAX_GRID_SIDE,
) -> CoarseSample:
    """Build the coarse (aliased) mesh of a shape, as in paper Sec. 3.1 (host-side, not jittable).

    Args:
      shape: closed, outward-oriented ground truth.
      seed: seeds the random rotation; the result is bitwise deterministic in (shape, seed, args).
      voxel_size: λ in world units. Mutually exclusive with ``resolution``.
      resolution: voxels along the longest side of the rotated GT bounding box (the paper's
        128³ / 512³ grids); λ = longest side / resolution.
      n_samples, alpha_curve: used when neither is given: λ = :func:`adaptive_voxel_size`.
      rotate: apply :func:`random_rotation` (seed) about the bounding-box centre first.
      collapse_fraction: keep this fraction of the MC faces by shortest-edge collapse; None
        (or 1) keeps the MC mesh.
      band: narrow-band half-width of the SDF (default 2λ); see :func:`signed_distance_grid`.
      max_side: refuse grids with more points along an axis.

    Raises:
      ValueError: both voxel_size and resolution given, a non-positive value, or a grid above
        ``max_side`` points along an axis (with the grid size in the message).
    """
    if voxel_size is not None and resolution is not None:
        raise ValueError("pass either voxel_size or resolution, not both")
    verts = np.asarray(shape.verts, np.float64)
    rot = random_rotation(seed) if rotate else np.eye(3)
    centre = 0.5 * (verts.min(0) + verts.max(0))
    gt_verts = (verts - centre) @ rot.T + centre
    if resolution is not None:
        if int(resolution) <= 0:
            raise ValueError(f"resolution must be a positive integer, got {resolution}")
        if int(resolution) > max_side:
            raise ValueError(f"resolution {resolution} exceeds the maximum of {max_side} voxels "
                             "per side; use a smaller resolution")
        lam = float(np.max(gt_verts.max(0) - gt_verts.min(0))) / int(resolution)
    elif voxel_size is not None:
        lam = float(voxel_size)
    else:
        lam = adaptive_voxel_size(shape, n_samples, alpha_curve)
    grid, origin = signed_distance_grid(gt_verts, shape.faces, lam, band=band, max_side=max_side)
    mc_verts, mc_faces = marching_cubes_33(grid, origin, lam)
    if collapse_fraction is None or collapse_fraction == 1.0:
        cv, cf = mc_verts, mc_faces
    else:
        cv, cf = collapse_short_edges(mc_verts, mc_faces, collapse_fraction)
    return CoarseSample(
        verts=cv, faces=cf, mc_verts=mc_verts, mc_faces=mc_faces,
        gt_verts=gt_verts, gt_faces=np.asarray(shape.faces, np.int32),
        gt_feature_edges=np.asarray(shape.feature_edges, np.int32),
        voxel_size=lam, rotation=rot, shape_name=shape.name, seed=int(seed),
    )


def coarse_with_faces(shape: CADShape, faces: int, *, seed: int = 0,
                      probe_resolution: int = 64) -> tuple[CoarseSample, int]:
    """An uncollapsed MC33 mesh of ``shape`` with about ``faces`` faces, for scaling
    benchmarks: the face count grows with resolution², so one probe grid at
    ``probe_resolution`` calibrates it. Returns ``(sample, resolution)``."""
    if faces <= 0:
        raise ValueError(f"faces must be positive, got {faces}")
    probe = make_coarse(shape, seed=seed, resolution=probe_resolution, collapse_fraction=None)
    res = max(int(round(np.sqrt(faces / (len(probe.mc_faces) / probe_resolution ** 2)))), 8)
    return make_coarse(shape, seed=seed, resolution=res, collapse_fraction=None), res


def split_cases(split: str, n_shapes: int, *, resolution: int, collapse_fraction: float | None = None,
                first: int = 0, families=None):
    """Yield ``(shape, coarse)`` for shapes ``first .. first + n_shapes - 1`` of a split.

    The loop every experiment runs: shape ``i`` is ``generate_shape(split_seed(split, i))`` and its
    coarse mesh is rotated with the same seed (``make_coarse(shape, seed=seed, ...)``), so a table
    made by any script names the same inputs. ``families``: the families a seed draws from
    (default: the original ones, ``prs_jax.shapes.FAMILIES``). Host-side; not jittable.
    """
    for i in range(first, first + n_shapes):
        seed = split_seed(split, i)
        shape = generate_shape(seed) if families is None else generate_shape(seed, families=families)
        yield shape, make_coarse(shape, seed=seed, resolution=resolution,
                                 collapse_fraction=collapse_fraction)
