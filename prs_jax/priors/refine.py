"""Geometric refinement of snap targets (beyond the paper; a switch, off in the paper's config).

The priors say WHICH vertices are near a sharp feature (``d̂ <= 2λ``); this module computes WHERE
the feature is from the coarse mesh itself (``docs/design-notes.md``, the
refinement prototype):

1. Drop every face touching a near-feature vertex. The remaining faces fall apart into connected
   components: the smooth sides of the features. With ``side_normal_deg`` (the learned
   provider's default, 3°) a dropped face still joins a side through an adjacent face whose
   normal agrees within that angle, so a side that the band covers entirely (a gear tooth or
   fin narrower than 4λ) is still found.
2. For each near vertex, gather the side points (vertices of remaining faces) within ``radius``
   and group them by side. Fit a plane to each side by PCA (a least-squares plane through the
   local points). With ``split_rms`` (the providers' default, 0.1λ), a side that neither a
   plane nor a quadric fits inside the ball is split in two by its points' normals (2-means on
   the sphere) where both halves' normals are tight (``split_spread_deg``, 10°): a hole in the
   predicted band joins two sides into one global component, and the split separates them
   again where it matters, locally; a curved wall (wide normals) is never split.
3. Among the (up to three) nearest sides, take the pair whose intersection line passes closest
   to the vertex; the target is the closest point on that line. Pairs that meet at less than
   ``min_angle_deg`` are not a feature (e.g. the two faces of a thin wall) and give no target.
4. With ``facet_radius`` (the providers' default, 2λ), a vertex whose winning pair of plane
   sides has input vertices past both planes between them gets no target: a facet narrower
   than the band lies there, and the planes meet at the corner it cuts off.

Everything is vectorised numpy over (vertex, side) groups; no per-vertex Python loop. Host side,
not jittable. Units: world units; ``voxel_size`` is λ.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from prs_jax.mesh.host import (
    face_adjacency,
    face_areas,
    face_normals,
    rows_at,
    rows_where,
    surface_distance_to,
    vertex_normals,
)
from prs_jax.params import TRUNCATION
from prs_jax.runtime import host_threads

# The providers' max_surface_dist (λ, at a right angle). Marching cubes cuts a sharp edge by a
# fraction of a voxel: on 16 val shapes at 64 voxels (all families, GT band;
# experiments/surface_gate.py -> experiments/results/surface_gate_val.md) the targets within 0.05λ
# of the truth lie within 0.56λ of the MC33 surface at the 99th percentile and 0.61λ at the 99.9th;
# 0.65λ keeps 99.98% of them and withdraws 9% of the targets more than 0.5λ off.
REFINE_MAX_SURFACE_DIST = 0.65


@dataclasses.dataclass(frozen=True)
class RefineConfig:
    """The refinement settings the providers share: keywords of :func:`refine_snap_targets`
    (lengths in λ). The defaults were chosen on validation shapes; each has its decision record.

    Attributes:
      side_normal_deg: band faces whose normals agree within this angle join a side, so sides
        survive where the band covers them (``docs/decisions/side-normal-agreement.md``).
      small_radius: a second fit in balls of this radius where the 8λ ball's sides fit badly
        (``docs/decisions/two-ball-sizes.md``).
      split_rms: inside each ball, a side that fits worse than this and whose normals form two
        tight clusters is split in two (``docs/decisions/ball-local-side-split.md``).
      max_surface_dist: a target farther than this from the input mesh is withdrawn
        (:data:`REFINE_MAX_SURFACE_DIST`, ``docs/decisions/surface-gate.md``).
      max_side_rms: a side whose fit leaves a larger RMS residual gives no target (None: off).
      confirm_radius, confirm_tol: a target stands only where the fit in balls of
        ``confirm_radius`` λ finds one within ``confirm_tol`` λ of it (None: off; the two-ball
        rule of ``docs/decisions/dense-feature-refinement-attempts.md``).
      facet_radius: a target of two plane sides is withdrawn where the input's vertices within
        this many λ of it show a facet between the sides (:func:`_facet_doubts`,
        ``docs/decisions/facet-rule.md``).
    None switches a rule off.
    """

    side_normal_deg: float | None = 3.0
    small_radius: float | None = 4.0
    split_rms: float | None = 0.1
    max_surface_dist: float | None = REFINE_MAX_SURFACE_DIST
    max_side_rms: float | None = None
    confirm_radius: float | None = None
    confirm_tol: float = 0.05
    facet_radius: float | None = 2.0

    def kwargs(self) -> dict:
        """These settings as :func:`refine_snap_targets` keywords."""
        return dataclasses.asdict(self)


def _components(n: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Connected-component labels of ``n`` nodes joined by the pairs ``(a, b)``."""
    return connected_components(coo_matrix((np.ones(len(a)), (a, b)), shape=(n, n)), directed=False)[1]


def _face_components(faces: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """Labels of edge-connected components of the kept faces (-1 for dropped faces)."""
    f = np.asarray(faces, np.int64)
    idx = np.nonzero(keep)[0]
    labels = np.full(len(f), -1, np.int64)
    if len(idx) == 0:
        return labels
    labels[idx] = _components(len(idx), *face_adjacency(f[idx]))
    return labels


def _coplanar_components(verts, faces, keep, max_deg: float, min_faces: int = 3) -> np.ndarray:
    """Side labels of faces when band faces may join a side: adjacent faces are linked when both
    are kept (as in :func:`_face_components`) or when their normals agree within ``max_deg``
    (flat or gently curved runs inside the band, e.g. the top of a gear tooth narrower than the
    band). Band faces in components of fewer than ``min_faces`` faces get -1."""
    f = np.asarray(faces, np.int64)
    n, _ = face_normals(verts, f)
    area = face_areas(verts, f)
    ok_area = area > 1e-12 * np.median(area)    # slivers' normals are noise: they never link by normal
    a, b = face_adjacency(f)
    link = (keep[a] & keep[b]) | ((np.einsum("ij,ij->i", n[a], n[b]) >= np.cos(np.deg2rad(max_deg)))
                                  & ok_area[a] & ok_area[b])
    lab = _components(len(f), a[link], b[link])
    size = np.bincount(lab)
    return np.where(keep | (size[lab] >= min_faces), lab, -1)


def refine_snap_targets(verts, faces, near: np.ndarray, voxel_size: float, *,
                        radius: float = 8.0, min_points: int = 6, min_angle_deg: float = 20.0,
                        max_move: float = 2.5, n_sides: int = 3, hint=None,
                        hint_tolerance: float = 1.0, query=None, side_normal_deg: float | None = None,
                        max_side_rms: float | None = None, small_radius: float | None = None,
                        rms_switch: float = 0.05, split_rms: float | None = None,
                        split_gain: float = 0.5, split_spread_deg: float | None = 10.0,
                        max_surface_dist: float | None = None, confirm_radius: float | None = None,
                        confirm_tol: float = 0.05, facet_radius: float | None = None):
    """Snap targets for the ``near`` vertices from planes fitted to the sides of the feature.

    Args:
      verts: ``f[V, 3]``; faces: ``i[F, 3]``; near: ``bool[V]`` vertices predicted within 2λ.
      voxel_size: λ. radius, max_move: in λ (fit neighbourhood, largest accepted move).
      min_points: points a side needs within ``radius`` to be fitted.
      min_angle_deg: smallest angle between two side planes that counts as a feature.
      n_sides: how many nearest sides are paired (3 handles vertices near corners).
      query: optional ``bool[V]``: the vertices that get targets (default ``near``); ``near``
        then only decides which faces are dropped before the sides are found.
      side_normal_deg: when set, band faces whose normals agree within this angle with an
        adjacent face join its side (:func:`_coplanar_components`): sides survive where the
        band covers them, as on features closer than 4λ. None: sides are only the faces off
        the band (the original rule).
      split_rms: when set, sides are also split locally: inside each ball, a side whose fit
        leaves an RMS residual above this many λ (two sides joined through a hole in the band,
        which the global components cannot tell apart) is split in two by its points' normals,
        and the halves replace it when each fits better than ``split_gain`` times the whole and
        each half's normals lie within ``split_spread_deg`` of their mean on average (a crease
        gives two tight clusters; a cylinder wall that wraps round inside the ball two wide
        ones, whose planes would meet in a feature that is not there; None: no such check).
      max_side_rms: when set, a side whose fit (plane, or quadric where it is used) leaves an RMS
        residual above this many λ within the ball is not used (no target from it).
      max_surface_dist: when set, a pair of sides whose target lies farther than this many λ
        (at a right angle; times cos 45° / cos(θ/2) for sides whose outward normals differ by θ,
        since sharper edges are cut deeper) from the input surface is rejected, and another pair
        may win. Marching cubes cuts a sharp edge by a fraction of a voxel, so a true feature
        point lies close to the input mesh; two sides that meet well outside it (a chamfer or a
        thin wall's end face that the band covers, so its own side is missing) give a virtual
        edge that is not there.
      confirm_radius: when set, a target stands only where the fit in balls of this many λ
        finds one within ``confirm_tol`` λ of it: where the two balls disagree, the sides are
        not what the large ball took them for (two sides merged, a facet narrower than the
        band). With ``confirm_radius == small_radius`` the small ball's fits are reused.
      facet_radius: when set, the pair of plane sides that wins a vertex gives it no target
        where the input's vertices within this many λ of the target lie past both planes, as
        on a facet narrower than the band between them (:func:`_facet_doubts`): the planes'
        intersection is a virtual edge, and no other pair is a better guess.
      hint: optional ``f[V, 3]`` rough targets (the learned ``v + d̂ r̂``): the pair of sides whose
        target is nearest the hint wins, and a target farther than ``hint_tolerance`` λ from its
        hint is rejected. Without a hint the pair nearest the vertex wins.
    Returns:
      ``targets f64[V, 3]`` (the vertex itself where there is none) and ``ok bool[V]``.
    """

    v = np.asarray(verts, np.float64)
    f = np.asarray(faces, np.int64)
    near = np.asarray(near, bool)
    lam = float(voxel_size)
    targets = v.copy()
    ok = np.zeros(len(v), bool)
    if not near.any():
        return targets, ok
    keep = ~near[f].any(1)
    if side_normal_deg is None:
        flab = _face_components(f, keep)
    else:
        flab = _coplanar_components(v, f, keep, side_normal_deg)
    vlab = np.full(len(v), np.iinfo(np.int64).max)
    kept = np.nonzero(flab >= 0)[0]
    for c in range(3):
        np.minimum.at(vlab, f[kept, c], flab[kept])
    side = vlab < np.iinfo(np.int64).max
    side_idx = np.nonzero(side)[0]
    if len(side_idx) < min_points:
        return targets, ok
    tree = cKDTree(v[side_idx])
    # side points' normals from their side faces only: the band faces around a feature would
    # blend the two sides the split is meant to separate
    vn = vertex_normals(v, f, flab >= 0) if (split_rms is not None or max_surface_dist is not None) else None
    qi = np.nonzero(near if query is None else np.asarray(query, bool))[0]
    ref = v[qi] if hint is None else np.asarray(hint, np.float64)[qi]
    common = dict(min_points=min_points, min_angle_deg=min_angle_deg, max_move=max_move,
                  n_sides=n_sides, max_side_rms=max_side_rms, vn=vn, split_rms=split_rms,
                  split_gain=split_gain, split_spread_deg=split_spread_deg,
                  surface=None if max_surface_dist is None else (surface_distance_to(v, f), max_surface_dist * lam),
                  facets=None if facet_radius is None else (cKDTree(v), facet_radius * lam))
    best, best_x, best_rms = _targets_at(v, vlab, side_idx, tree, qi, ref, lam, radius, **common)
    if small_radius is not None and len(qi):
        # a second fit in a smaller ball, taken where the large ball's sides fit badly (a hole
        # or a curved feature whose side is not a height field over the large ball) and the
        # small ball's fit is better; where both fit, the large ball averages more points
        # (only the vertices where it can be taken are fitted again)
        cand = np.nonzero(~np.isfinite(best) | (best_rms > rms_switch * lam))[0]
        sb, sx, srms = _targets_at(v, vlab, side_idx, tree, qi[cand], ref[cand], lam, small_radius, **common)
        take = np.isfinite(sb) & (~np.isfinite(best[cand]) | (srms < best_rms[cand]))
        idx = cand[take]
        best[idx], best_x[idx], best_rms[idx] = sb[take], sx[take], srms[take]
    accept = np.isfinite(best)
    if hint is not None:
        accept &= best <= hint_tolerance * lam
    if confirm_radius is not None and accept.any():
        conf_b = np.full(len(qi), np.nan)
        conf_x = np.zeros((len(qi), 3))
        if small_radius is not None and confirm_radius == small_radius:
            conf_b[cand], conf_x[cand] = sb, sx       # the small ball's fits, already made
        todo = np.nonzero(accept & np.isnan(conf_b))[0]
        conf_b[todo], conf_x[todo], _ = _targets_at(v, vlab, side_idx, tree, qi[todo], ref[todo], lam,
                                                    confirm_radius, **common)
        accept &= np.isfinite(conf_b) & (np.linalg.norm(conf_x - best_x, axis=1) <= confirm_tol * lam)
    targets[qi[accept]] = best_x[accept]
    ok[qi[accept]] = True
    return targets, ok


# query vertices fitted at once: every query's fit is its own, so chunks give the same answer,
# and a chunk's temporaries (about 300 ball points per query, 28 sums each) stay near 75 MB
# instead of growing with the mesh (page faults on fresh memory cost more than the arithmetic:
# at 100k faces, 2048 queries a chunk spent 2.2 s of system time in a process's refinements
# against 0.6 s with 1024, and its first call took 1.5-1.7 s against 1.1-1.3 s)
QUERY_CHUNK = 1024


def refine_threads() -> int:
    """Query chunks fitted at once: :func:`~prs_jax.runtime.host_threads`
    (``$PRS_INFERENCE_THREADS``, else the usable cores), at most 4 (a chunk holds about 75 MB)."""
    return min(host_threads(), 4)


def _targets_at(v, vlab, side_idx, tree, qi, ref, lam, radius, **kw):
    """The fit of :func:`refine_snap_targets` in balls of ``radius`` λ around the query vertices
    ``qi``, :data:`QUERY_CHUNK` at a time. Returns ``(best f64[Q], x f64[Q, 3], rms f64[Q])``:
    the distance of the chosen target to ``ref`` (inf: none), the target, and the larger RMS
    residual of its two sides."""
    def one(s):
        return _targets_chunk(v, vlab, side_idx, tree, qi[s:s + QUERY_CHUNK], ref[s:s + QUERY_CHUNK],
                              lam, radius, **kw)

    starts = range(0, len(qi), QUERY_CHUNK)
    threads = min(refine_threads(), len(starts))
    if threads > 1:
        # numpy and the KD-tree release the GIL in their loops, so chunks on two threads run on
        # two cores; every chunk is computed alone, so the result does not depend on the count
        with concurrent.futures.ThreadPoolExecutor(threads) as pool:
            parts = list(pool.map(one, starts))
    else:
        parts = [one(s) for s in starts]
    if not parts:
        return np.zeros(0), np.zeros((0, 3)), np.zeros(0)
    return tuple(np.concatenate(x) for x in zip(*parts))


def _fit_groups(v, pair_q, pair_p, dist, gkey, lam, min_points, vn=None):
    """Per-group fits of the (query vertex, side point) pairs grouped by ``gkey``: the pairs are
    sorted by key once, so every per-group sum is a contiguous segment (np.add.reduceat) instead
    of a scattered bincount, and per-group values reach their points by np.repeat, not a gather.
    Returns a dict of per-group arrays (``gq`` query index, ``gmin`` nearest point distance,
    ``normal``, ``offset``, ``mean``, ``frames``, ``coef``, ``use_quad``, ``rms``, ``good``) and
    of the sorted pairs (``pair_q``, ``pair_p``, ``dist``, ``size``)."""
    order = np.argsort(gkey, kind="stable")
    gkey, pair_q, pair_p, dist = (rows_at(x, order) for x in (gkey, pair_q, pair_p, dist))
    starts = np.flatnonzero(np.r_[True, gkey[1:] != gkey[:-1]])
    G = len(starts)
    size = np.diff(np.r_[starts, len(gkey)])
    cnt = size.astype(np.float64)
    # point data as rows ([3, P], contiguous): segment sums along rows are one fast pass
    pts = np.ascontiguousarray(rows_at(v, pair_p).T)
    mean = (np.add.reduceat(pts, starts, axis=1) / cnt).T              # [G, 3]
    cen = pts - np.repeat(mean.T, size, axis=1)
    iu = np.triu_indices(3)
    cov = np.zeros((G, 3, 3))
    cov[:, iu[0], iu[1]] = (np.add.reduceat(cen[iu[0]] * cen[iu[1]], starts, axis=1) / cnt).T
    cov[:, iu[1], iu[0]] = cov[:, iu[0], iu[1]]
    _, evec = np.linalg.eigh(cov)
    normal = evec[:, :, 0]                                    # smallest-variance direction
    if vn is not None:
        # outward, as the side points' normals say (the angle between two sides is then the
        # dihedral's, not its supplement)
        nsum = np.add.reduceat(np.ascontiguousarray(rows_at(vn, pair_p).T), starts, axis=1).T
        normal = np.where((np.einsum("gk,gk->g", normal, nsum) < 0)[:, None], -normal, normal)
    good = cnt >= min_points
    coef, use_quad, rms = _fit_quadrics(cen, starts, size, evec, lam, good)   # frames: n, t2, t1
    return dict(gq=rows_at(pair_q, starts), gmin=np.minimum.reduceat(dist, starts), normal=normal,
                offset=np.einsum("gk,gk->g", normal, mean), mean=mean, frames=evec, coef=coef,
                use_quad=use_quad, rms=rms, good=good,
                pair_q=pair_q, pair_p=pair_p, dist=dist, size=size)


_GROUP_KEYS = ("gq", "gmin", "normal", "offset", "mean", "frames", "coef", "use_quad", "rms", "good")


def _two_normal_clusters(n, seg, n_seg, iters: int = 3):
    """Per segment (``seg`` sorted, ``n_seg`` segments), a split of the unit normals ``n f64[P, 3]``
    into two clusters by 2-means on the sphere, seeded with the normal farthest from the
    segment's mean and the normal farthest from that one. Returns ``second bool[P]`` (True: the
    second cluster) and ``spread f64[n_seg, 2]``: each cluster's mean angle (radians) from its
    mean normal (0 for an empty cluster)."""
    first = np.searchsorted(seg, np.arange(n_seg))

    def seg_mean(w):
        m = np.stack([np.bincount(seg, weights=n[:, k] * w, minlength=n_seg) for k in range(3)], 1)
        nm = np.linalg.norm(m, axis=1, keepdims=True)
        return m / np.where(nm > 0, nm, 1.0), nm[:, 0] > 0

    def farthest_from(c):
        dot = np.einsum("pk,pk->p", n, c[seg])
        return n[np.lexsort((dot, seg))[first]]

    ca = farthest_from(seg_mean(np.ones(len(n)))[0])
    cb = farthest_from(ca)
    for _ in range(iters):
        second = np.einsum("pk,pk->p", n, cb[seg]) > np.einsum("pk,pk->p", n, ca[seg])
        ma, oka = seg_mean((~second).astype(np.float64))
        mb, okb = seg_mean(second.astype(np.float64))
        ca = np.where(oka[:, None], ma, ca)
        cb = np.where(okb[:, None], mb, cb)
    # the centres are the means of the final assignment: the spread of each cluster about them
    ang = np.arccos(np.clip(np.einsum("pk,pk->p", n, np.where(second[:, None], cb[seg], ca[seg])), -1.0, 1.0))
    key = seg * 2 + second
    spread = (np.bincount(key, weights=ang, minlength=2 * n_seg)
              / np.maximum(np.bincount(key, minlength=2 * n_seg), 1)).reshape(n_seg, 2)
    return second, spread


def _split_groups(v, vn, fit, lam, min_points, split_rms, split_gain, split_spread_deg=None):
    """Sides split locally: a (query, side) group that no plane or quadric fits (RMS residual
    above ``split_rms`` λ: typically two sides joined through a hole in the predicted band) is
    split in two by its points' normals; the split is kept when both halves can be fitted, each
    fits better than ``split_gain`` times the whole and (with ``split_spread_deg``) each half's
    normals lie within that mean angle of their own mean: a crease splits into two tight
    clusters, a curved side (a cylinder wall wrapping round inside the ball) into two wide
    ones, whose planes would meet in a feature that is not there. Returns the per-group arrays
    with the split groups replaced by their halves."""
    cand = fit["good"] & (fit["rms"] > split_rms * lam)
    cand_idx = np.nonzero(cand)[0]
    n_cand = len(cand_idx)
    if n_cand == 0:
        return fit
    sel = np.repeat(cand, fit["size"])
    pair_p = rows_where(fit["pair_p"], sel)
    seg = np.repeat(np.arange(n_cand), fit["size"][cand_idx])
    second, spread = _two_normal_clusters(rows_at(vn, pair_p), seg, n_cand)
    key = seg * 2 + second
    sub = _fit_groups(v, rows_where(fit["pair_q"], sel), pair_p, rows_where(fit["dist"], sel), key, lam, min_points, vn)
    parent = np.unique(key) // 2      # the sub groups' parents (sub groups come sorted by key)
    both = np.bincount(parent, weights=sub["good"].astype(np.float64), minlength=n_cand) == 2
    worst = np.zeros(n_cand)
    np.maximum.at(worst, parent, sub["rms"])
    take = both & (worst < split_gain * fit["rms"][cand_idx])
    if split_spread_deg is not None:
        take &= spread.max(axis=1) <= np.deg2rad(split_spread_deg)
    if not take.any():
        return fit
    keep_old = np.ones(len(cand), bool)
    keep_old[cand_idx[take]] = False
    keep_sub = take[parent]
    return {k: np.concatenate([fit[k][keep_old], sub[k][keep_sub]]) for k in _GROUP_KEYS}


def _side_groups(v, vlab, side_idx, tree, qi, lam, radius, *, min_points, vn=None, split_rms=None,
                 split_gain=0.5, split_spread_deg=None):
    """The (query vertex, side) groups of the side points within ``radius`` λ of the query
    vertices ``qi``, fitted (:func:`_fit_groups`) and, with ``split_rms``, split inside the ball
    (:func:`_split_groups`); None when no side point is that close."""
    # every (query vertex, side point) pair within the ball, with its distance, as arrays
    pairs = cKDTree(v[qi]).sparse_distance_matrix(tree, radius * lam, output_type="ndarray")
    if len(pairs) == 0:
        return None
    pair_q = pairs["i"].astype(np.int64)
    pair_p = side_idx[pairs["j"]]
    lab = vlab[pair_p]
    # one (query vertex, side) group per distinct key
    fit = _fit_groups(v, pair_q, pair_p, pairs["v"], pair_q * (int(lab.max()) + 1) + lab, lam, min_points, vn)
    if split_rms is not None:
        fit = _split_groups(v, vn, fit, lam, min_points, split_rms, split_gain, split_spread_deg)
    return fit


def _targets_chunk(v, vlab, side_idx, tree, qi, ref, lam, radius, *, min_points, min_angle_deg,
                   max_move, n_sides, max_side_rms, vn=None, split_rms=None, split_gain=0.5,
                   split_spread_deg=None, surface=None, facets=None):
    """:func:`_targets_at` for one chunk of query vertices."""
    best = np.full(len(qi), np.inf)
    best_x = v[qi].copy()
    best_rms = np.full(len(qi), np.inf)
    best_n = np.zeros((len(qi), 2, 3))        # the winning pair's outward normals
    best_plane = np.zeros(len(qi), bool)      # ... and whether both are planes
    fit = _side_groups(v, vlab, side_idx, tree, qi, lam, radius, min_points=min_points, vn=vn, split_rms=split_rms,
                       split_gain=split_gain, split_spread_deg=split_spread_deg)
    if fit is None:
        return best, best_x, best_rms
    gq, gmin, normal, offset, mean, frames, coef, use_quad, rms, good = (fit[k] for k in _GROUP_KEYS)
    G = len(gq)
    if max_side_rms is not None:
        # a side that neither a plane nor a quadric fits (a fillet, a blend, two sides merged
        # through a hole in the band) gives a target that cannot be trusted
        good = good & (rms <= max_side_rms * lam)
    # nearest n_sides good groups per query vertex
    order = np.lexsort((gmin, ~good, gq))
    gq_s = gq[order]
    first = np.searchsorted(gq_s, np.arange(len(qi)))
    rank = np.arange(G) - first[gq_s]
    pos = np.nonzero((rank < n_sides) & good[order])[0]   # good groups sort first per vertex
    slot = np.full((len(qi), n_sides), -1, np.int64)
    slot[gq_s[pos], rank[pos]] = order[pos]
    sin_min = np.sin(np.deg2rad(min_angle_deg))
    for i in range(n_sides):
        for j in range(i + 1, n_sides):
            a, b = slot[:, i], slot[:, j]
            valid = (a >= 0) & (b >= 0)
            if not valid.any():
                continue
            aa, bb = np.maximum(a, 0), np.maximum(b, 0)
            n1, n2 = normal[aa], normal[bb]
            sin = np.linalg.norm(np.cross(n1, n2), axis=1)
            valid &= sin > sin_min
            N = np.stack([n1, n2], 1)                          # [Q, 2, 3]
            c = np.stack([offset[aa], offset[bb]], 1)          # [Q, 2]
            p = v[qi]
            resid = np.einsum("qkd,qd->qk", N, p) - c
            NNt = np.einsum("qkd,qld->qkl", N, N)
            NNt[~valid] = np.eye(2)
            lam2 = np.linalg.solve(NNt, resid[..., None])[..., 0]
            x = p - np.einsum("qkd,qk->qd", N, lam2)
            quad = valid & (use_quad[aa] | use_quad[bb])
            if quad.any():
                x[quad] = _project_to_intersection(
                    p[quad], x[quad], [(mean[aa][quad], frames[aa][quad], coef[aa][quad]),
                                       (mean[bb][quad], frames[bb][quad], coef[bb][quad])])
                valid &= np.all(np.isfinite(x), axis=1)
            d = np.linalg.norm(x - ref, axis=1)
            valid &= np.linalg.norm(x - p, axis=1) <= max_move * lam
            if surface is not None and valid.any():
                # a pair that meets far off the input surface is a virtual edge (max_surface_dist,
                # the allowance at a right angle; marching cubes cuts sharper edges deeper: the
                # allowance grows as 1/cos(θ/2), θ the angle between the sides' outward normals)
                idx = np.nonzero(valid)[0]
                cos_half = np.sqrt(np.clip(0.5 * (1.0 + np.einsum("qd,qd->q", n1[idx], n2[idx])), 0.04, 1.0))
                valid[idx] = surface[0](x[idx]) <= surface[1] * np.sqrt(0.5) / cos_half
            better = valid & (d < best)
            best[better] = d[better]
            best_x[better] = x[better]
            best_rms[better] = np.maximum(rms[aa], rms[bb])[better]
            best_n[better] = np.stack([n1[better], n2[better]], 1)
            best_plane[better] = ~quad[better]
    if facets is not None:
        # a pair of plane sides that wins where a facet lies between them gives no target
        # (another pair, farther from the reference, is no better a guess); each vertex's doubt
        # is its own, so only the winners are looked at
        idx = np.nonzero(np.isfinite(best) & best_plane)[0]
        if len(idx):
            doubt = _facet_doubts(v, *facets, best_x[idx], best_n[idx, 0], best_n[idx, 1], lam)
            best[idx[doubt]] = np.inf
    return best, best_x, best_rms


# the facet rule (:func:`_facet_doubts`), lengths in λ: evidence of a facet between two plane
# sides is at least FACET_MIN_POINTS input vertices deeper than FACET_DEPTH past both planes (on
# the same side of both), within FACET_SLAB of the target along the edge and spread over at least
# FACET_MIN_SPREAD along it: a third side at a corner of the part crosses the edge line, a facet
# runs with it (chosen on validation shapes, docs/decisions/facet-rule.md)
FACET_DEPTH = 0.1
FACET_MIN_POINTS = 3
FACET_SLAB = 1.0
FACET_MIN_SPREAD = 0.5


def _facet_doubts(v, vtree, radius, x, n1, n2, lam):
    """Which targets of two plane sides have a facet between the sides, narrower than the band.

    A chamfer or a coarse polygonal fillet narrower than the near-feature band has no side of
    its own: the band's faces cover it, and the two wide sides' planes meet at a virtual edge
    ``x`` off the surface, where no target belongs. The input's vertices within ``radius`` of
    ``x`` that lie past both planes (inside a convex edge, outside a concave one) show it: at a
    sharp edge marching cubes leaves almost none there (it interpolates the distance field along
    grid edges, and the sides' vertices lie on their planes).

    Args: ``x, n1, n2 f64[Q, 3]`` the targets and the sides' outward unit normals; ``vtree`` a
    KD-tree of the input's vertices ``v``; ``radius`` in world units.
    Returns ``bool[Q]``: True where the vertices are evidence of a facet."""
    Q = len(x)
    pairs = cKDTree(x).sparse_distance_matrix(vtree, radius, output_type="ndarray")
    if len(pairs) == 0:
        return np.zeros(Q, bool)
    qi = pairs["i"].astype(np.int64)
    t = np.cross(n1, n2)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    rel = (rows_at(v, pairs["j"].astype(np.int64)) - rows_at(x, qi)) / lam
    a = np.einsum("pd,pd->p", rel, rows_at(n1, qi))
    c = np.einsum("pd,pd->p", rel, rows_at(n2, qi))
    along = np.einsum("pd,pd->p", rel, rows_at(t, qi))
    deep = (a * c > 0) & (np.minimum(np.abs(a), np.abs(c)) > FACET_DEPTH) & (np.abs(along) <= FACET_SLAB)
    qd, ad = rows_where(qi, deep), rows_where(along, deep)
    lo = np.full(Q, np.inf)
    hi = np.full(Q, -np.inf)
    np.minimum.at(lo, qd, ad)
    np.maximum.at(hi, qd, ad)
    return (np.bincount(qd, minlength=Q) >= FACET_MIN_POINTS) & (hi - lo >= FACET_MIN_SPREAD)


def _fit_quadrics(rel, starts, size, frames, lam, good, *, gain: float = 0.5,
                  plane_tol: float = 0.02):
    """Per group, least-squares height field ``w = a u² + b uv + c v² + d u + e v + f`` in the
    group's PCA frame (u, v tangent, w normal). A group uses it only where the plane's RMS
    residual exceeds ``plane_tol`` λ and the quadric cuts it by at least ``gain`` (otherwise a
    quadric fitted to a flat side would only add noise). The points ``rel f64[3, P]`` (as rows,
    relative to their group's mean) come sorted by group: group g is the columns
    ``starts[g]:starts[g] + size[g]``.
    Returns ``(coef f64[G, 6], use bool[G], rms f64[G])``: planes are the quadric with
    ``coef = 0``; ``rms`` is the RMS residual (world units) of the model each group uses."""
    G = len(starts)
    fr = frames[:, :, ::-1]                                            # columns t1, t2, n
    # the plane's residual (w = rel · n) for every group; the quadric only for the groups that
    # can use it (enough points, a plane residual above plane_tol): on flat sides, about half
    # the points here, the quadric's sums are never needed
    w_all = sum(rel[d] * np.repeat(fr[:, d, 2], size) for d in range(3))
    ww = np.add.reduceat(w_all * w_all, starts)
    cnt = np.maximum(size, 1)
    rms_p = np.sqrt(ww / cnt)
    need = good & (cnt >= 10) & (rms_p > plane_tol * lam)
    coef = np.zeros((G, 6))
    use = np.zeros(G, bool)
    rms = rms_p.copy()
    gi = np.flatnonzero(need)
    if len(gi) == 0:
        return coef, use, rms
    # (u, v, w) = rel in the frame (t1, t2, n), as rows [P], for those groups' points
    sz = size[gi]
    pts = np.repeat(need, size)
    rel_n = np.compress(pts, rel, axis=1)
    u, v = (sum(rel_n[d] * np.repeat(fr[gi, d, k], sz) for d in range(3)) for k in range(2))
    w = rows_where(w_all, pts)
    scale = np.array([1 / lam ** 2, 1 / lam ** 2, 1 / lam ** 2, 1 / lam, 1 / lam, 1.0])
    bs = np.stack([u * u, u * v, v * v, u, v, np.ones_like(u)]) * scale[:, None]   # [6, P], well conditioned
    iu = np.triu_indices(6)
    # the normal equations' upper triangle and the right-hand side: one segment sum
    rows = np.empty((27, len(u)))
    for r, (i, j) in enumerate(zip(*iu)):
        np.multiply(bs[i], bs[j], out=rows[r])
    np.multiply(bs, w, out=rows[21:27])
    sums = np.add.reduceat(rows, np.r_[0, np.cumsum(sz)[:-1]], axis=1).T   # [G', 27]
    A = np.zeros((len(gi), 6, 6))
    A[:, iu[0], iu[1]] = sums[:, :21]
    A[:, iu[1], iu[0]] = sums[:, :21]
    rhs = sums[:, 21:27]
    normal_eq = A.copy()                                               # BᵀB, for the residual
    A += 1e-9 * np.eye(6)
    sol_s = np.linalg.solve(A, rhs[..., None])[..., 0]
    sol = sol_s * scale
    # the quadric's residual sum of squares from the same sums: |w - B x|² = w·w - 2 x·Bᵀw + xᵀ BᵀB x
    # (in the scaled basis), without another pass over the points
    sse = ww[gi] - 2 * np.einsum("gk,gk->g", sol_s, rhs) + np.einsum("gk,gkl,gl->g", sol_s, normal_eq, sol_s)
    rms_q = np.sqrt(np.maximum(sse, 0.0) / cnt[gi])
    better = rms_q < gain * rms_p[gi]
    take = gi[better]
    use[take] = True
    coef[take] = sol[better]
    rms[take] = rms_q[better]
    return coef, use, rms


def _surface_eval(x, mean, frames, coef):
    """Implicit value ``h(u, v) - w`` and its gradient for batched quadric height fields."""
    rel = x - mean
    n, t2, t1 = frames[:, :, 0], frames[:, :, 1], frames[:, :, 2]
    u = np.einsum("qd,qd->q", rel, t1)
    v = np.einsum("qd,qd->q", rel, t2)
    w = np.einsum("qd,qd->q", rel, n)
    a, b, c, d, e, f = coef.T
    h = a * u * u + b * u * v + c * v * v + d * u + e * v + f
    hu = 2 * a * u + b * v + d
    hv = b * u + 2 * c * v + e
    grad = hu[:, None] * t1 + hv[:, None] * t2 - n
    return h - w, grad


def _project_to_intersection(p, x, surfaces, iters: int = 8):
    """Closest point to ``p`` on the intersection curve of two height-field surfaces, starting
    from ``x`` (the plane solution): alternate Gauss-Newton projection onto both surfaces and a
    step along the curve tangent towards ``p``."""
    for _ in range(iters):
        g1, n1 = _surface_eval(x, *surfaces[0])
        g2, n2 = _surface_eval(x, *surfaces[1])
        J = np.stack([n1, n2], 1)
        JJt = np.einsum("qkd,qld->qkl", J, J) + 1e-12 * np.eye(2)
        lam2 = np.linalg.solve(JJt, np.stack([g1, g2], 1)[..., None])[..., 0]
        x = x - np.einsum("qkd,qk->qd", J, lam2)
        t = np.cross(n1, n2)
        tn = np.linalg.norm(t, axis=1, keepdims=True)
        t = t / np.where(tn > 0, tn, 1.0)
        x = x + np.einsum("qd,qd->q", p - x, t)[:, None] * t
    g1, n1 = _surface_eval(x, *surfaces[0])
    g2, n2 = _surface_eval(x, *surfaces[1])
    J = np.stack([n1, n2], 1)
    JJt = np.einsum("qkd,qld->qkl", J, J) + 1e-12 * np.eye(2)
    lam2 = np.linalg.solve(JJt, np.stack([g1, g2], 1)[..., None])[..., 0]
    return x - np.einsum("qkd,qk->qd", J, lam2)


def targets_to_fields(verts, targets, ok, voxel_size: float, *, epsilon: float = TRUNCATION):
    """Distance (λ) and unit direction fields that make the snap rule move vertices to
    ``targets`` where ``ok`` (distance ε and zero direction elsewhere)."""
    v = np.asarray(verts, np.float64)
    vec = np.asarray(targets, np.float64) - v
    n = np.linalg.norm(vec, axis=1)
    d = np.where(ok, np.minimum(n / voxel_size, epsilon), epsilon)
    r = np.where((ok & (n > 0))[:, None], vec / np.where(n > 0, n, 1.0)[:, None], 0.0)
    return d.astype(np.float32), r.astype(np.float32)
