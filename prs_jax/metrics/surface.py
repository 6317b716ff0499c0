"""Mesh-based measures: distance and normals Precision / Recall / F-score, Chamfer, Hausdorff.

Follows the five-step procedure of the paper's appendix ("Computing Mesh-based Performance
Measures") exactly:

1. sample the reconstruction and the GT mesh densely and uniformly by area;
2. find each sample's closest point on the counterpart mesh (libigl AABB tree, exact);
3. for the near-feature measures (superscript δ, δ = 2λ) keep only GT samples within δ of the GT
   sharp features, and reconstruction samples whose *closest GT point* is within δ of the GT
   features (exact point-to-segment distances);
4. take distances in 3D (|sample - closest point|) or in normal space (the angle between the
   sample's face normal and the normal of the counterpart face holding the closest point);
5. report the percentage of samples whose distance is below the threshold (strictly lower):
   λ/16 in 3D, 10° for normals.

Precision uses the reconstruction's samples (accuracy: how much of the reconstruction lies near
the GT), recall the GT's samples (completeness); F is their harmonic mean (0 when both are 0).

Normal convention: the angle is *oriented* (in [0°, 180°]): both meshes are expected to be
consistently oriented with outward normals, so a flipped face counts as 180° wrong. Pass
``oriented=False`` to measure the unoriented angle (in [0°, 90°]) instead.

All functions here are host-side numpy (+ libigl, scipy); none is jittable.
Units: λ = ``voxel_size`` (the sampling distance); thresholds, δ, Chamfer and Hausdorff are in λ.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from prs_jax.metrics.features import point_segment_distance_auto
from prs_jax.metrics.sampling import closest_points, face_areas, face_normals, sample_surface
from prs_jax.params import PAPER

__all__ = ["feature_segments", "surface_measures", "format_table", "HIGHER_IS_BETTER",
           "LOWER_IS_BETTER"]


def feature_segments(verts, feature_edges):
    """GT sharp-feature segments ``f64[K, 2, 3]``.

    ``feature_edges`` is either ``i[K, 2]`` vertex-index pairs of sharp edges of the mesh with
    vertices ``verts``, or already ``f[K, 2, 3]`` segment end points (exact feature curves that
    need not be mesh edges). An empty input gives an empty ``[0, 2, 3]`` array.
    """
    fe = np.asarray(feature_edges)
    if fe.size == 0:
        return np.zeros((0, 2, 3))
    if fe.ndim == 3 and fe.shape[1:] == (2, 3):
        return fe.astype(np.float64)
    if fe.ndim == 2 and fe.shape[1] == 2:
        return np.asarray(verts, dtype=np.float64)[fe.astype(np.int64)]
    raise ValueError(f"feature_edges must be i[K, 2] or f[K, 2, 3], got shape {fe.shape}")


def _angle_deg(n_a, n_b, oriented=True):
    cos = np.einsum("ij,ij->i", n_a, n_b)
    if not oriented:
        cos = np.abs(cos)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def _percent_below(values, threshold, keep=None):
    if keep is not None:
        values = values[keep]
    if len(values) == 0:
        return math.nan
    return 100.0 * float(np.mean(values < threshold))


def _fscore(p, r):
    if math.isnan(p) or math.isnan(r):
        return math.nan
    return 0.0 if p + r == 0 else 2.0 * p * r / (p + r)


def _sample_count(verts, faces, voxel_size, n_samples, samples_per_area, max_samples):
    if samples_per_area is None:
        return int(n_samples)
    area = face_areas(verts, faces).sum() / voxel_size**2  # in λ^2
    return int(min(max(math.ceil(area * samples_per_area), 1000), max_samples))


def surface_measures(rec_verts, rec_faces, gt_verts, gt_faces, gt_feature_edges, voxel_size, *,
                     n_samples: int = 200_000, samples_per_area: float | None = None,
                     max_samples: int = 2_000_000, seed: int = 0, delta: float = PAPER.near_feature_band,
                     dist_threshold: float = PAPER.distance_threshold,
                     angle_threshold_deg: float = PAPER.normals_threshold_deg,
                     oriented: bool = True, return_samples: bool = False) -> dict:
    """Distance / normals P, R, F globally and near GT sharp features, plus Chamfer / Hausdorff.

    Args:
      rec_verts, rec_faces: the reconstruction, ``f[V, 3]`` / ``i[F, 3]`` (unpadded).
      gt_verts, gt_faces: the ground truth.
      gt_feature_edges: the GT sharp features, ``i[K, 2]`` edges of the GT mesh or ``f[K, 2, 3]``
        segments (see :func:`feature_segments`); K = 0 makes the near-feature measures NaN.
      voxel_size: λ, in mesh units.
      n_samples: samples per mesh (used unless ``samples_per_area`` is given).
      samples_per_area: if given, each mesh gets ``ceil(area / λ^2 * samples_per_area)`` samples
        (at least 1000, at most ``max_samples``), so the density is resolution-independent.
      seed: the reconstruction is sampled with ``seed``, the GT with ``seed + 1``.
      delta: the near-feature band δ, in λ (2 in the paper).
      dist_threshold: the 3D threshold, in λ (1/16 in the paper).
      angle_threshold_deg: the normals threshold in degrees (10 in the paper).
      oriented: measure oriented normal angles (default; see the module docstring).
      return_samples: also return the per-sample arrays under ``"samples"``.

    Returns:
      A dict of floats. With suffix ``s`` = ``"inf"`` (global) and ``f"{delta:g}l"`` (e.g.
      ``"2l"``, within δ of the features): ``P_s, R_s, F_s`` (distance, percent), ``PN_s, RN_s,
      FN_s`` (normals, percent); ``n_rec_s, n_gt_s`` (sample counts used); ``chamfer`` (mean of
      the two directions' mean distances, λ) and ``hausdorff`` (the larger of the two directions'
      maximum sample distances, λ; sample-based, so a lower bound of the true one). With
      ``return_samples``, ``samples`` holds ``rec_points,
      rec_dist, rec_angle, rec_near, gt_points, gt_dist, gt_angle, gt_near`` (distances in λ,
      angles in degrees).

    Host-side; cost is dominated by 2 x ``n_samples`` closest-point queries.
    """
    lam = float(voxel_size)
    if not lam > 0:
        raise ValueError(f"voxel_size must be positive, got {voxel_size}")
    rec_verts = np.asarray(rec_verts, dtype=np.float64)
    gt_verts = np.asarray(gt_verts, dtype=np.float64)
    segments = feature_segments(gt_verts, gt_feature_edges)

    # (1) dense uniform samples on both meshes
    n_rec = _sample_count(rec_verts, rec_faces, lam, n_samples, samples_per_area, max_samples)
    n_gt = _sample_count(gt_verts, gt_faces, lam, n_samples, samples_per_area, max_samples)
    rec_p, _, rec_n = sample_surface(rec_verts, rec_faces, n_rec, seed)
    gt_p, _, gt_n = sample_surface(gt_verts, gt_faces, n_gt, seed + 1)

    # (2) closest points on the counterpart
    rec_sq, rec_fi, rec_c = closest_points(rec_p, gt_verts, gt_faces)
    gt_sq, gt_fi, _ = closest_points(gt_p, rec_verts, rec_faces)

    # (3) near-feature selection, both sides judged by the distance of a point *on the GT*
    if len(segments):
        band = delta * lam
        gt_near = point_segment_distance_auto(gt_p, segments)[0] <= band
        rec_near = point_segment_distance_auto(rec_c, segments)[0] <= band
    else:
        gt_near = np.zeros(n_gt, dtype=bool)
        rec_near = np.zeros(n_rec, dtype=bool)

    # (4) distances in 3D (in λ) and in normal space (degrees)
    rec_d = np.sqrt(np.maximum(rec_sq, 0.0)) / lam
    gt_d = np.sqrt(np.maximum(gt_sq, 0.0)) / lam
    rec_a = _angle_deg(rec_n, face_normals(gt_verts, gt_faces)[rec_fi], oriented)
    gt_a = _angle_deg(gt_n, face_normals(rec_verts, rec_faces)[gt_fi], oriented)

    # (5) percentages under the thresholds
    out: dict = {}
    near_suffix = f"{delta:g}l"
    for suffix, keep_rec, keep_gt in (("inf", None, None), (near_suffix, rec_near, gt_near)):
        p = _percent_below(rec_d, dist_threshold, keep_rec)
        r = _percent_below(gt_d, dist_threshold, keep_gt)
        pn = _percent_below(rec_a, angle_threshold_deg, keep_rec)
        rn = _percent_below(gt_a, angle_threshold_deg, keep_gt)
        out.update({f"P_{suffix}": p, f"R_{suffix}": r, f"F_{suffix}": _fscore(p, r),
                    f"PN_{suffix}": pn, f"RN_{suffix}": rn, f"FN_{suffix}": _fscore(pn, rn),
                    f"n_rec_{suffix}": int(n_rec if keep_rec is None else keep_rec.sum()),
                    f"n_gt_{suffix}": int(n_gt if keep_gt is None else keep_gt.sum())})
    out["chamfer"] = 0.5 * (float(rec_d.mean()) + float(gt_d.mean()))
    out["hausdorff"] = max(float(rec_d.max()), float(gt_d.max()))
    if return_samples:
        out["samples"] = dict(rec_points=rec_p, rec_dist=rec_d, rec_angle=rec_a,
                              rec_near=rec_near, gt_points=gt_p, gt_dist=gt_d, gt_angle=gt_a,
                              gt_near=gt_near)
    return out


# ----------------------------------------------------------------------------------------------
# Tables
# ----------------------------------------------------------------------------------------------

#: Column-name prefixes where larger values are better (the P/R/F family, recalls, IoU).
HIGHER_IS_BETTER = ("P_", "R_", "F_", "PN_", "RN_", "FN_", "recall", "iou")
#: Column names where smaller values are better.
LOWER_IS_BETTER = ("chamfer", "hausdorff", "rmse", "rmse_v", "lpips_v", "fpr", "median", "q90")


def _direction(column: str) -> str | None:
    if column.startswith(HIGHER_IS_BETTER):
        return "max"
    if column.startswith(LOWER_IS_BETTER):
        return "min"
    return None


def format_table(rows: Sequence[dict], columns: Sequence[str | tuple[str, str]], *,
                 name_key: str = "method", digits: int = 1, header: dict | None = None) -> str:
    """A markdown table of result rows, best value per column in bold, second best underlined.

    Args:
      rows: one dict per method; ``row[name_key]`` names it (first column).
      columns: keys to show; each a name (its direction is inferred: P/R/F-like keys are
        higher-better, ``chamfer``, ``hausdorff``, ``rmse*``, ``lpips*``, ``fpr`` lower-better,
        others are not ranked) or ``(name, "max" | "min" | None)`` to say so explicitly.
      digits: decimals shown. NaN / missing values show as ``-`` and are never ranked.
      header: optional display names for columns.

    Returns:
      Markdown text; second-best uses ``<u>...</u>`` (GitHub renders it underlined).
    """
    cols = [(c, _direction(c)) if isinstance(c, str) else (c[0], c[1]) for c in columns]
    header = header or {}
    lines = ["| " + " | ".join([name_key] + [header.get(c, c) for c, _ in cols]) + " |",
             "| " + " | ".join(["---"] + ["---:"] * len(cols)) + " |"]
    marks = {}
    for c, direction in cols:
        vals = [row.get(c, math.nan) for row in rows]
        finite = sorted({round(float(v), digits) for v in vals
                         if v is not None and np.isfinite(v)}, reverse=(direction == "max"))
        if direction is not None:
            marks[c] = (finite[0] if finite else None,
                        finite[1] if len(finite) > 1 else None)
    for row in rows:
        cells = [str(row.get(name_key, ""))]
        for c, direction in cols:
            v = row.get(c, math.nan)
            if v is None or not np.isfinite(v):
                cells.append("-")
                continue
            text = f"{float(v):.{digits}f}"
            if c in marks:
                best, second = marks[c]
                if round(float(v), digits) == best:
                    text = f"**{text}**"
                elif round(float(v), digits) == second:
                    text = f"<u>{text}</u>"
            cells.append(text)
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
