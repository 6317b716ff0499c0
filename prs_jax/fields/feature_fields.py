"""Distance- and direction-to-feature fields (eq. 1). Host side, not jittable."""

from __future__ import annotations

import numpy as np

from prs_jax.metrics.features import point_segment_distance_auto
from prs_jax.params import PAPER, TRUNCATION


def feature_segments(verts: np.ndarray, feature_edges: np.ndarray) -> np.ndarray:
    """``f64[K, 2, 3]`` segment end points of feature edges ``i[K, 2]`` (indices into ``verts``)."""
    fe = np.asarray(feature_edges, dtype=np.int64).reshape(-1, 2)
    return np.asarray(verts, dtype=np.float64)[fe]


def distance_direction_to_feature(points: np.ndarray, segments: np.ndarray, voxel_size: float, *,
                                  epsilon: float = TRUNCATION):
    """Eq. 1 at ``points`` against feature ``segments``.

    Args:
      points: ``f[N, 3]`` coarse vertices (world units).
      segments: ``f[K, 2, 3]`` GT feature segments (world units); may be empty.
      voxel_size: λ (world units).
      epsilon: truncation radius ε in units of λ (paper: 4).
    Returns:
      ``distance f32[N]`` in λ, ``min(|q(v) - v|, ε)``;
      ``direction f32[N, 3]`` unit ``q(v) - v`` where ``distance < ε``, else 0;
      ``closest f64[N, 3]`` the exact closest feature point ``q(v)`` (world units; the point
      itself where there is no feature).
    """
    pts = np.asarray(points, dtype=np.float64)
    n = len(pts)
    segs = np.asarray(segments, dtype=np.float64).reshape(-1, 2, 3)
    if len(segs) == 0 or n == 0:
        return (np.full(n, epsilon, np.float32), np.zeros((n, 3), np.float32), pts.copy())
    dist, closest, _ = point_segment_distance_auto(pts, segs)
    d = np.minimum(np.asarray(dist) / voxel_size, epsilon)
    vec = closest - pts
    norm = np.linalg.norm(vec, axis=1, keepdims=True)
    near = (d < epsilon) & (norm[:, 0] > 0)
    direction = np.where(near[:, None], vec / np.where(norm > 0, norm, 1.0), 0.0)
    return d.astype(np.float32), direction.astype(np.float32), closest


def snap_targets(points: np.ndarray, distance: np.ndarray, direction: np.ndarray,
                 voxel_size: float) -> np.ndarray:
    """``v + d·λ·r``: where the snap rule moves each vertex (world units)."""
    return (np.asarray(points, np.float64)
            + np.asarray(distance, np.float64)[:, None] * voxel_size * np.asarray(direction))


def ground_truth_snap(points: np.ndarray, gt_verts: np.ndarray, gt_feature_edges: np.ndarray,
                      voxel_size: float, *, band: float = PAPER.snap_band):
    """The ground truth's snap, as the oracle and the diagnostics use it: ``(distance f32[N] λ,
    near bool[N] (distance <= band λ, the paper's snap band), truth f64[N, 3] (the exact snap
    targets), segments f64[K, 2, 3])`` for ``points`` against the feature edges of the GT mesh."""
    seg = feature_segments(gt_verts, gt_feature_edges)
    d, r, _ = distance_direction_to_feature(points, seg, voxel_size)
    return d, d <= band, snap_targets(points, d, r, voxel_size), seg
