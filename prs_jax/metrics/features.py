"""Distances to sharp-feature curves, and measures of estimated feature fields.

Two groups of functions live here.

* Exact point-to-segment distances (host-side numpy, not jittable): the sharp features of a
  ground-truth (GT) shape are polylines, stored as segments ``f[S, 2, 3]``. They are used by the
  near-feature mesh measures (:mod:`prs_jax.metrics.surface`) and by the training-data pipeline
  for the distance-to-feature field (eq. 1 of the paper).

  - :func:`point_segment_distance` - brute force over all segments, chunked so memory stays
    bounded; the slow, obvious reference, and fast enough for a few thousand segments.
  - :func:`point_segment_distance_kdtree` - exact as well, accelerated by a KD-tree over points
    sampled densely along the segments: a ball around each query that provably holds a sample
    of every segment that could be nearest gives the candidates (see its docstring).
  - :func:`point_segment_distance_igl` - libigl's AABB tree over the segments (exact, C++).
  - :func:`point_segment_distance_auto` - picks one by problem size (or by ``method=``).

* Field-estimation measures from the appendix "Distance-/Direction-to-Feature Prediction
  Evaluation" (the measures of DEF, Matveev et al. 2022): :func:`distance_field_measures`,
  :func:`direction_field_measures`, the surface-improvement segmentation IoU :func:`flip_iou`,
  and :func:`snap_target_error`. These are pure array functions that accept numpy *or* jax arrays
  (the array module is picked from the inputs) and are jittable when given jax arrays. They reduce
  over the last point axis, so a batch of padded patches ``[B, N]`` with a mask ``bool[B, N]``
  gives per-patch values ``[B]``; the paper reports the mean over patches (use ``nanmean``:
  measures whose denominator is empty are NaN, never a division by zero).

* Feature classes of a GT mesh's feature edges: :func:`feature_dihedral` (the angle between the
  two faces' normals, and the side the air is on), :func:`edge_convexity` and
  :func:`feature_side_width` (how wide the smooth sides are: a facet narrower than a voxel is a
  feature marching cubes cannot show), for diagnostics by class of edge.

Units: λ is the sampling distance (linear voxel size). Distances are in the units of the inputs
unless a function says it divides by ``voxel_size``.
"""

from __future__ import annotations

import igl
import jax.numpy as jnp
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from prs_jax.mesh.host import edge_face_pairs, edge_lookup, face_normals

__all__ = [
    "point_segment_distance",
    "point_segment_distance_kdtree",
    "point_segment_distance_igl",
    "point_segment_distance_auto",
    "distance_field_measures",
    "direction_field_measures",
    "flip_iou",
    "snap_target_error",
]


# ----------------------------------------------------------------------------------------------
# Exact point-to-segment distances (numpy, host side)
# ----------------------------------------------------------------------------------------------

def _check_points_segments(points, segments):
    points = np.asarray(points, dtype=np.float64)
    segments = np.asarray(segments, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must have shape [N, 3], got {points.shape}")
    if segments.ndim != 3 or segments.shape[1:] != (2, 3):
        raise ValueError(f"segments must have shape [S, 2, 3], got {segments.shape}")
    if len(segments) == 0:
        raise ValueError("segments is empty: the distance to an empty feature set is undefined")
    return points, segments


def _closest_on_segments(points, a, ab, ab2):
    """Closest points on segments ``a + t ab`` to ``points``; all arrays broadcast together.

    ``points`` [..., 3], ``a``/``ab`` [..., 3], ``ab2`` [...] = |ab|^2. Degenerate segments
    (ab2 == 0) are points. Returns (squared distance [...], closest [..., 3]).
    """
    ap = points - a
    t = np.einsum("...k,...k->...", ap, ab) / np.where(ab2 > 0, ab2, 1.0)
    t = np.clip(np.where(ab2 > 0, t, 0.0), 0.0, 1.0)
    closest = a + t[..., None] * ab
    diff = points - closest
    return np.einsum("...k,...k->...", diff, diff), closest


def _pair_sq_dist(points, a, ab, ab2):
    """Squared distances ``[n, s]`` between points ``[n, 3]`` and segments, by two GEMMs.

    Expands |p - a - t ab|^2 so only [n, s] temporaries are made. The expansion loses a few
    digits to cancellation, so it is used only to *choose* the nearest segment; the caller
    recomputes the chosen distance exactly. Coordinates are centred first to limit the loss.
    """
    centre = points.mean(0)
    p = points - centre
    a = a - centre
    pa = p @ a.T  # [n, s]
    pab = p @ ab.T  # [n, s]
    aab = np.einsum("sk,sk->s", a, ab)
    t = np.clip((pab - aab) / np.where(ab2 > 0, ab2, 1.0), 0.0, 1.0)
    p2 = np.einsum("nk,nk->n", p, p)[:, None]
    a2 = np.einsum("sk,sk->s", a, a)
    # |p - a|^2 - 2 t (p - a).ab + t^2 |ab|^2
    return p2 - 2.0 * pa + a2 - 2.0 * t * (pab - aab) + t * t * ab2


def point_segment_distance(points, segments, *, max_pairs: int = 4_000_000):
    """Exact distance from each point to the nearest of a set of 3D segments (brute force).

    Args:
      points: ``f[N, 3]`` query points.
      segments: ``f[S, 2, 3]`` segment end points (S >= 1); degenerate segments act as points.
      max_pairs: memory bound: at most this many (point, segment) pairs are held at once
        (about 50 bytes each).

    Returns:
      ``(dist f64[N], closest f64[N, 3], seg_index i64[N])``: the Euclidean distance (same units
      as the inputs), the closest point on the feature set, and the index of the segment that
      holds it. The nearest segment is chosen on an expanded (GEMM) form of the squared
      distance, then its distance and closest point are recomputed exactly; between segments
      whose distances agree to ~1e-12 relative to the coordinates' magnitude, either may be
      chosen (the distance is then the same to that precision).

    Cost O(N S); host-side numpy, not jittable. The reference for the faster methods.
    """
    points, segments = _check_points_segments(points, segments)
    n, s = len(points), len(segments)
    a = segments[:, 0]
    ab = segments[:, 1] - segments[:, 0]
    ab2 = np.einsum("sk,sk->s", ab, ab)
    index = np.empty(n, dtype=np.int64)
    seg_chunk = min(s, max_pairs)
    point_chunk = max(1, max_pairs // seg_chunk)
    for p0 in range(0, n, point_chunk):
        p = points[p0:p0 + point_chunk]
        best = np.full(len(p), np.inf)
        best_i = np.zeros(len(p), dtype=np.int64)
        for s0 in range(0, s, seg_chunk):
            sl = slice(s0, s0 + seg_chunk)
            d2 = _pair_sq_dist(p, a[sl], ab[sl], ab2[sl])  # [n_c, s_c]
            j = np.argmin(d2, axis=1)
            dj = d2[np.arange(len(p)), j]
            better = dj < best
            best = np.where(better, dj, best)
            best_i = np.where(better, j + s0, best_i)
        index[p0:p0 + len(p)] = best_i
    dist2, closest = _closest_on_segments(points, a[index], ab[index], ab2[index])
    return np.sqrt(dist2), closest, index


def _sample_segments(segments, spacing):
    """Points along each segment, consecutive ones at most ``spacing`` apart (ends included)."""
    length = np.linalg.norm(segments[:, 1] - segments[:, 0], axis=1)
    count = np.maximum(np.ceil(length / spacing).astype(np.int64), 1) + 1  # samples per segment
    seg_of = np.repeat(np.arange(len(segments)), count)
    start = np.cumsum(count) - count
    t = (np.arange(count.sum()) - start[seg_of]) / (count[seg_of] - 1)
    pts = segments[seg_of, 0] + t[:, None] * (segments[seg_of, 1] - segments[seg_of, 0])
    return pts, seg_of


def point_segment_distance_kdtree(points, segments, *, spacing: float | None = None,
                                  max_samples: int = 2_000_000, max_k: int = 1024,
                                  max_pairs: int = 4_000_000):
    """Exact point-to-segment distances, accelerated by a KD-tree over segment samples.

    Each segment is sampled with consecutive samples at most ``h = spacing`` apart, so every
    point of a segment lies within ``h/2`` of one of its own samples. For a query point ``p``
    with nearest sample at distance ``U`` (an upper bound of the true distance ``D``), any
    segment at distance ``D_s <= U`` has a sample within ``U + h/2``; so the segments owning the
    samples in the ball of radius ``U + h/2`` are the only candidates, and the exact distance to
    them is the answer. The ball's sample count ``m`` is counted first, then the ``m`` nearest
    samples are fetched (points grouped by ``m`` rounded up to a power of two). Points with
    ``m > max_k`` fall back to brute force. The result equals :func:`point_segment_distance`
    (up to exact ties between segments).

    Args:
      points: ``f[N, 3]``; segments: ``f[S, 2, 3]`` (S >= 1).
      spacing: sample spacing ``h``; default the median segment length, raised if needed so at
        most about ``max_samples`` samples are made.
      max_k: the largest candidate count handled through the tree.
      max_pairs: memory bound on (point, candidate) pairs held at once.

    Returns:
      ``(dist f64[N], closest f64[N, 3], seg_index i64[N])`` as :func:`point_segment_distance`.

    Host-side numpy + scipy, not jittable. Fast when features are dense polylines and queries
    lie near them (the distance-to-feature field); the cost per point grows like
    ``sqrt(D / h)`` with its distance ``D`` from the features.
    """
    points, segments = _check_points_segments(points, segments)
    n, s = len(points), len(segments)
    length = np.linalg.norm(segments[:, 1] - segments[:, 0], axis=1)
    if spacing is None:
        spacing = float(np.median(length))
        spacing = max(spacing, float(length.sum()) / max(max_samples - 2 * s, 1), 1e-12)
    spacing = float(spacing)
    samples, seg_of = _sample_segments(segments, spacing)
    tree = cKDTree(samples)
    a = segments[:, 0]
    ab = segments[:, 1] - segments[:, 0]
    ab2 = np.einsum("sk,sk->s", ab, ab)

    upper, _ = tree.query(points, k=1)
    # a hair of slack so rounding can never drop the sample that defines the ball
    radius = upper + 0.5 * spacing + 1e-9 * (1.0 + upper)
    count = np.asarray(tree.query_ball_point(points, radius, return_length=True))
    count = np.minimum(np.maximum(count, 1), len(samples))
    bucket = 1 << np.ceil(np.log2(count)).astype(np.int64)
    bucket = np.minimum(bucket, len(samples))

    dist2 = np.empty(n)
    closest = np.empty((n, 3))
    index = np.empty(n, dtype=np.int64)
    slow = bucket > max_k
    for kq in np.unique(bucket[~slow]):
        todo = np.nonzero(bucket == kq)[0]
        step = max(1, max_pairs // int(kq))
        for c0 in range(0, len(todo), step):
            part = todo[c0:c0 + step]
            _, nb = tree.query(points[part], k=int(kq))
            nb = nb.reshape(len(part), int(kq))  # [m, kq]
            cand = seg_of[nb]  # candidate segment per neighbour (duplicates are harmless)
            d2, c = _closest_on_segments(points[part, None, :], a[cand], ab[cand], ab2[cand])
            best = np.argmin(d2, axis=1)
            rows = np.arange(len(part))
            dist2[part] = d2[rows, best]
            closest[part] = c[rows, best]
            index[part] = cand[rows, best]
    if slow.any():
        todo = np.nonzero(slow)[0]
        d, c, i = point_segment_distance(points[todo], segments, max_pairs=max_pairs)
        dist2[todo] = d * d
        closest[todo] = c
        index[todo] = i
    return np.sqrt(dist2), closest, index


def point_segment_distance_igl(points, segments):
    """Exact point-to-segment distances through libigl's AABB tree (edges as 2-column "faces").

    Same result as :func:`point_segment_distance` (up to exact ties); host-side, not jittable.
    Usually the fastest choice for points far from the features or sparse segment sets.
    """
    points, segments = _check_points_segments(points, segments)
    verts = np.ascontiguousarray(segments.reshape(-1, 3))
    edges = np.arange(len(verts), dtype=np.int64).reshape(-1, 2)
    sq, index, closest = igl.point_mesh_squared_distance(np.ascontiguousarray(points), verts,
                                                         edges)
    return np.sqrt(np.maximum(sq, 0.0)), np.asarray(closest), np.asarray(index, dtype=np.int64)


def point_segment_distance_auto(points, segments, *, method: str = "auto", **kwargs):
    """Exact point-to-segment distances by the method that suits the problem size.

    ``method``: ``"brute"`` (:func:`point_segment_distance`), ``"kdtree"``
    (:func:`point_segment_distance_kdtree`), ``"igl"`` (:func:`point_segment_distance_igl`), or
    ``"auto"``: brute force for small problems (N S <= 2e6), else igl. Extra keyword arguments
    go to the chosen method. Same result as :func:`point_segment_distance`; not jittable.
    """
    points, segments = _check_points_segments(points, segments)
    if method == "auto":
        method = "brute" if len(points) * len(segments) <= 2_000_000 else "igl"
    if method == "brute":
        return point_segment_distance(points, segments, **kwargs)
    if method == "kdtree":
        return point_segment_distance_kdtree(points, segments, **kwargs)
    if method == "igl":
        return point_segment_distance_igl(points, segments, **kwargs)
    raise ValueError(f"unknown method {method!r}: use 'auto', 'brute', 'kdtree' or 'igl'")


# ----------------------------------------------------------------------------------------------
# Field-estimation measures (numpy or jax, jittable with jax inputs)
# ----------------------------------------------------------------------------------------------

def _xp(*arrays):
    """The array module of the inputs: jax.numpy if any input is a jax array, else numpy."""
    for x in arrays:
        if type(x).__module__.startswith("jax") or hasattr(x, "aval"):
            return jnp
    return np


def _safe_ratio(xp, num, den):
    """``num / den``, NaN exactly where the denominator (a count) is 0, without warnings.

    NaN is made only by the division itself (0 / 0), never from a NaN constant, so under
    ``jax_debug_nans`` a jitted call raises only when a measure really is undefined.
    """
    if xp is np:
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.asarray(num, dtype=np.float64) / den
    return num / den


def _nan_if_empty(xp, value, count):
    """``value`` where ``count > 0``, NaN (made as 0 / 0) where ``count == 0``."""
    return xp.where(count > 0, value, _safe_ratio(xp, count * 0, count))


def _masked_quantile(xp, values, mask, q):
    """Linear-interpolated ``q``-quantile of ``values[mask]`` along the last axis (numpy's
    default method), NaN for an empty mask; sort-based, so jittable and NaN-free otherwise."""
    count = xp.sum(mask, axis=-1)
    ordered = xp.sort(xp.where(mask, values, xp.inf), axis=-1)
    pos = q * xp.maximum(count - 1, 0)
    lo = xp.floor(pos).astype(count.dtype)
    hi = xp.minimum(lo + 1, xp.maximum(count - 1, 0))
    # an empty row reads +inf padding: replace it by 0 before any arithmetic
    v_lo = xp.where(count > 0, xp.take_along_axis(ordered, lo[..., None], axis=-1)[..., 0], 0.0)
    v_hi = xp.where(count > 0, xp.take_along_axis(ordered, hi[..., None], axis=-1)[..., 0], 0.0)
    return _nan_if_empty(xp, v_lo + (pos - lo) * (v_hi - v_lo), count)


def distance_field_measures(pred, gt, mask=None, voxel_size: float = 1.0, threshold=None):
    """Recall(T), FPR(T) and RMSE of an estimated distance-to-feature field (appendix, DEF).

    With ``ŷ = pred < T`` and ``y = gt < T`` (T = λ = ``voxel_size`` unless ``threshold`` is given,
    both in input units):

    * ``recall = |ŷ ∧ y| / |y|`` - vertices within T of the feature that are predicted so;
    * ``fpr = |ŷ ∧ ¬y| / |¬y|`` - the standard false-positive rate, FP / (FP + TN);
    * ``rmse = sqrt(mean((pred - gt)^2)) / voxel_size`` - in units of λ.

    Args:
      pred, gt: ``f[..., N]`` predicted and true distances (same units as ``voxel_size``).
      mask: ``bool[..., N]`` valid vertices (padding excluded); default all valid.

    Returns:
      ``dict(recall, fpr, rmse)`` of arrays of shape ``[...]`` (scalars for 1-D inputs); NaN where
      the respective set is empty. Numpy in, numpy out; jax in, jax out; jittable.
    """
    xp = _xp(pred, gt, mask)
    pred = xp.asarray(pred)
    gt = xp.asarray(gt)
    mask = xp.ones(gt.shape, dtype=bool) if mask is None else xp.asarray(mask, dtype=bool)
    t = voxel_size if threshold is None else threshold
    pos_pred = pred < t
    pos_true = gt < t
    tp = xp.sum(pos_pred & pos_true & mask, axis=-1)
    fp = xp.sum(pos_pred & ~pos_true & mask, axis=-1)
    n_pos = xp.sum(pos_true & mask, axis=-1)
    n_neg = xp.sum(~pos_true & mask, axis=-1)
    n = xp.sum(mask, axis=-1)
    sq = xp.where(mask, (pred - gt) ** 2, 0.0)
    rmse = xp.sqrt(_safe_ratio(xp, xp.sum(sq, axis=-1), n)) / voxel_size
    return dict(recall=_safe_ratio(xp, tp, n_pos), fpr=_safe_ratio(xp, fp, n_neg), rmse=rmse)


def _normalize(xp, v, eps=1e-12):
    norm = xp.sqrt(xp.sum(v * v, axis=-1, keepdims=True))
    return xp.where(norm > eps, v / xp.where(norm > eps, norm, 1.0), 0.0)


def direction_field_measures(pred, gt, mask=None, threshold_deg: float = 10.0):
    """Recall(T), FPR(T) and RMSE of an estimated direction-to-feature field (appendix).

    Both fields are normalised to unit length first (a zero vector stays zero, and its angle to
    anything is then 90°; mask such vertices out, e.g. those lying on the feature).

    * ``recall = |{v: angle(r̂(v), r(v)) < T}| / |V|`` (T = ``threshold_deg`` degrees);
    * ``fpr = 1 - recall`` (the paper's definition for directions);
    * ``rmse = sqrt(mean(|r̂ - r|^2))`` over unit vectors (dimensionless, in [0, 2]);
    * ``mean_angle_deg`` - the mean angular error, for convenience.

    Args:
      pred, gt: ``f[..., N, 3]``; mask: ``bool[..., N]`` (default all valid).

    Returns:
      ``dict(recall, fpr, rmse, mean_angle_deg)`` of shape ``[...]``; NaN for an empty mask.
      Numpy or jax (jittable).
    """
    xp = _xp(pred, gt, mask)
    pred = _normalize(xp, xp.asarray(pred))
    gt = _normalize(xp, xp.asarray(gt))
    mask = (xp.ones(gt.shape[:-1], dtype=bool) if mask is None
            else xp.asarray(mask, dtype=bool))
    cos = xp.clip(xp.sum(pred * gt, axis=-1), -1.0, 1.0)
    angle = xp.degrees(xp.arccos(cos))
    n = xp.sum(mask, axis=-1)
    hit = xp.sum((angle < threshold_deg) & mask, axis=-1)
    recall = _safe_ratio(xp, hit, n)
    sq = xp.where(mask, xp.sum((pred - gt) ** 2, axis=-1), 0.0)
    return dict(recall=recall, fpr=1.0 - recall,
                rmse=xp.sqrt(_safe_ratio(xp, xp.sum(sq, axis=-1), n)),
                mean_angle_deg=_safe_ratio(xp, xp.sum(xp.where(mask, angle, 0.0), axis=-1), n))


def flip_iou(pred, target, mask=None, *, threshold: float = 0.5, logits: bool = False):
    """Intersection-over-union of the positive class of the surface-improvement segmentation.

    An edge is predicted positive ("flip improves the surface") when ``pred > threshold``
    (probabilities) or ``pred > 0`` (``logits=True``). ``IoU = |P ∧ T| / |P ∨ T|`` over the
    masked edges.

    Args:
      pred: ``f[..., E]`` probabilities or logits; target: ``bool[..., E]`` (true labels,
        e.g. ``s > α_s``); mask: ``bool[..., E]`` valid edges.

    Returns:
      IoU of shape ``[...]``; NaN where neither prediction nor target has a positive edge.
      Numpy or jax (jittable).
    """
    xp = _xp(pred, target, mask)
    pred = xp.asarray(pred)
    target = xp.asarray(target, dtype=bool)
    mask = xp.ones(target.shape, dtype=bool) if mask is None else xp.asarray(mask, dtype=bool)
    positive = pred > (0.0 if logits else threshold)
    inter = xp.sum(positive & target & mask, axis=-1)
    union = xp.sum((positive | target) & mask, axis=-1)
    return _safe_ratio(xp, inter, union)


def snap_target_error(verts, pred_d, pred_r, true_closest, near_mask, *,
                      voxel_size: float = 1.0):
    """Error of the snap targets ``v + d̂ r̂`` against the true closest feature points ``q(v)``.

    Args:
      verts: ``f[..., N, 3]`` vertex positions; pred_d: ``f[..., N]`` predicted distances;
      pred_r: ``f[..., N, 3]`` predicted directions (used as given: pass unit vectors);
      true_closest: ``f[..., N, 3]`` the closest points on the GT features; near_mask:
      ``bool[..., N]`` the vertices to evaluate (e.g. those with d̂ <= 2λ, which get snapped).
      voxel_size: λ; errors are reported in units of λ.

    Returns:
      ``dict(error, median, q90, mean, max, count)``: ``error f[..., N]`` per vertex (0 outside
      the mask) and statistics over the masked vertices of the last axis (quantiles
      interpolated linearly, as numpy's default; NaN if no vertex is masked in). Numpy or jax
      (jittable; NaN-free unless a mask is empty).
    """
    xp = _xp(verts, pred_d, pred_r, true_closest, near_mask)
    target = xp.asarray(verts) + xp.asarray(pred_d)[..., None] * xp.asarray(pred_r)
    diff = target - xp.asarray(true_closest)
    err = xp.sqrt(xp.sum(diff * diff, axis=-1)) / voxel_size
    mask = xp.asarray(near_mask, dtype=bool)
    count = xp.sum(mask, axis=-1)
    err = xp.where(mask, err, 0.0)
    return dict(error=err,
                median=_masked_quantile(xp, err, mask, 0.5),
                q90=_masked_quantile(xp, err, mask, 0.9),
                mean=_safe_ratio(xp, xp.sum(err, axis=-1), count),
                max=_nan_if_empty(xp, xp.max(err, axis=-1, initial=0.0), count),
                count=count)


# ------------------------------------------------------------------------------ feature classes
def feature_dihedral(gt_verts, gt_faces, feature_edges):
    """Dihedral angle (degrees, between the two face normals) of every GT feature edge, and the
    unit sum of the two normals (the side the air is on); NaN / 0 where the edge does not have
    two faces."""
    n, _ = face_normals(gt_verts, gt_faces)
    edges, f1, f2 = edge_face_pairs(gt_faces)
    pos = edge_lookup(edges, np.asarray(feature_edges, np.int64).reshape(-1, 2))
    a, b = f1[np.maximum(pos, 0)], f2[np.maximum(pos, 0)]
    ok = (pos >= 0) & (a >= 0)
    a, b = np.maximum(a, 0), np.maximum(b, 0)
    ang = np.where(ok, np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", n[a], n[b]), -1, 1))), np.nan)
    bis = np.where(ok[:, None], n[a] + n[b], 0.0)
    return ang, bis / np.maximum(np.linalg.norm(bis, axis=1, keepdims=True), 1e-12)


def edge_convexity(gt_verts, gt_faces, feature_edges) -> np.ndarray:
    """``bool[E]``: True where a feature edge is convex (the far corner of one of its faces lies
    behind the other face's plane); False for concave edges and edges without two faces."""
    n, _ = face_normals(gt_verts, gt_faces)
    edges, f1, f2 = edge_face_pairs(gt_faces)
    e = np.asarray(feature_edges, np.int64).reshape(-1, 2)
    pos = edge_lookup(edges, e)
    a, b = np.maximum(f1[np.maximum(pos, 0)], 0), f2[np.maximum(pos, 0)]
    fb = np.asarray(gt_faces)[np.maximum(b, 0)]
    far = np.where((fb != e[:, :1]) & (fb != e[:, 1:]), fb, -1).max(axis=1)
    side = np.einsum("ij,ij->i", gt_verts[np.maximum(far, 0)] - gt_verts[e[:, 0]], n[a])
    return (pos >= 0) & (b >= 0) & (far >= 0) & (side < 0)


def feature_side_width(gt_verts, gt_faces, feature_edges, *, max_deg: float = 1.0,
                       max_pairs: int = 4_000_000) -> np.ndarray:
    """``f64[E, 2]``: how wide each of a GT feature edge's two sides is, in world units: the
    largest distance from the edge's line of a vertex of the smooth region each of its faces lies
    in (faces joined across edges whose normals agree within ``max_deg``, so a finely tessellated
    curved side is one region, and a coarse one's strips are regions of their own). A side
    narrower than a voxel is a facet that marching cubes cannot show (a coarse CAD fillet's
    strip, a small chamfer): the edge's other feature lies within that width. NaN where the edge
    does not have two faces. ``max_pairs`` bounds the (edge, region vertex) pairs held at once."""
    v = np.asarray(gt_verts, np.float64)
    f = np.asarray(gt_faces, np.int64)
    e = np.asarray(feature_edges, np.int64).reshape(-1, 2)
    n, _ = face_normals(v, f)
    edges, f1, f2 = edge_face_pairs(f)
    two = f2 >= 0                                   # the face pairs across manifold edges
    a, b = f1[two], f2[two]
    flat = np.einsum("ij,ij->i", n[a], n[b]) >= np.cos(np.deg2rad(max_deg))
    region = connected_components(coo_matrix((np.ones(int(flat.sum())), (a[flat], b[flat])),
                                             shape=(len(f), len(f))), directed=False)[1]
    # each region's vertices, grouped: unique (region, vertex) keys sorted by region
    key = np.unique(np.repeat(region, 3) * len(v) + f.ravel())
    reg_of, vert_of = key // len(v), key % len(v)
    starts = np.searchsorted(reg_of, np.arange(region.max() + 2))
    pos = edge_lookup(edges, e)
    ok = (pos >= 0) & (f1[np.maximum(pos, 0)] >= 0) & (f2[np.maximum(pos, 0)] >= 0)
    side_face = np.stack([f1[np.maximum(pos, 0)], f2[np.maximum(pos, 0)]], 1).ravel()   # [2E]
    side_region = region[np.maximum(side_face, 0)]
    size = starts[side_region + 1] - starts[side_region]
    width = np.zeros(2 * len(e))
    p0 = np.repeat(v[e[:, 0]], 2, axis=0)
    t = np.repeat(v[e[:, 1]] - v[e[:, 0]], 2, axis=0)
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-300)
    # sides in chunks of at most max_pairs (edge side, region vertex) pairs
    bounds = np.searchsorted(np.cumsum(size), np.arange(0, size.sum() + max_pairs, max_pairs), side="right")
    for lo, hi in zip(np.r_[0, bounds[:-1]], bounds):
        if hi <= lo:
            continue
        s = np.arange(lo, hi)
        sz = size[s]
        row = np.repeat(s, sz)
        offset = np.arange(len(row)) - np.repeat(np.cumsum(sz) - sz, sz)
        rel = v[vert_of[starts[side_region[row]] + offset]] - p0[row]
        dist = np.linalg.norm(rel - np.einsum("pd,pd->p", rel, t[row])[:, None] * t[row], axis=1)
        width[s] = np.maximum.reduceat(dist, np.cumsum(sz) - sz)     # every region has vertices
    return np.where(np.repeat(ok, 2), width, np.nan).reshape(-1, 2)
