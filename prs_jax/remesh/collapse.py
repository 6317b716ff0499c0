"""Feature-aware edge collapse, safe edit by edit (host numpy).

The paper collapses the shortest edges of the marching-cubes mesh until 33% of the faces are
left, before the priors run. That removes the limit of the snap (the vertices on both sides of
a feature strip cannot all land on the feature line without needles), but done uniformly it
merges across thin walls and moves curved regions off the surface, so a bound on the whole
mesh refused it almost everywhere. This collapse instead runs **after** the priors, on the
dense mesh they were computed on, and accepts each collapse on its own merits:

* **Where the merged vertex goes.** Both ends have a snap target (they are within the snap band
  of a feature) and the targets agree within ``target_agreement`` λ: the merged vertex goes to
  the mean target, i.e. onto the feature line; targets that disagree (two features, a corner,
  the two sides of a thin wall) never merge. One end has a target: the merged vertex stays at
  that end and keeps its target (the snap moves it later). Neither: a half-edge collapse onto
  whichever end leaves the smaller error, so every untargeted output vertex is an input vertex
  (a point of the true surface).
* **What each collapse must keep.** The link condition (the two ends share exactly their two
  opposite vertices) and valences of at least 3; every new face passes the snap's checks
  (:class:`~prs_jax.remesh.invariants.RemeshLimits`: not degenerate, no needle, normal rotated
  by at most ``max_normal_rotation_deg``) and has no smaller corner than ``min_angle_deg`` unless
  the old star already had one; no new edge longer than ``max_edge`` λ; and the **input
  vertices the two ends stand for** (each input vertex is owned by the vertex it was merged
  into) lie within ``tolerance`` λ of the new faces around the merged vertex, the bound the
  do-no-harm guard checks on the whole output. An untargeted merged vertex must also lie within
  ``tolerance`` λ of the input surface.
* **How the collapses run.** In rounds. Each round takes an independent set of the candidate
  edges (shorter than ``max_length`` λ, no end frozen or next to a frozen vertex, no boundary
  vertex) that pass their checks, shortest first: an edge is taken when it is the shortest
  passing edge with an end within two rings of its ends, so the stars (ends and their
  one-rings) of the collapses of one round are disjoint and each collapse's checks still hold
  after the others. The set is built in Luby steps, and only each step's winners (the local
  minima of the length order) are checked, link condition included, as vectorised numpy over
  those candidates; a winner that fails drops out. Rounds stop at the face target, when a round
  finds nothing, or after ``max_rounds``.

Host side, not jitted: the face count changes every round (padded arrays would either re-trace
per round or carry two thirds of dead rows through every later stage), and the topology is
rebuilt on the host in numpy anyway (:func:`~prs_jax.mesh.topology.host_topology`). Each round
is a few dozen whole-array numpy operations over the candidate edges, with no Python loop over
edges or vertices.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import functools

import numpy as np

from prs_jax.mesh.host import (
    csr_groups,
    rows_at,
    rows_where,
    sorted_contains,
    surface_distance_to,
    unique_edges,
    vertex_faces,
)
from prs_jax.remesh.invariants import RemeshLimits
from prs_jax.runtime import host_threads

__all__ = ["CollapseConfig", "CollapseResult", "collapse_edges", "replay_collapse", "point_triangle_distance"]


@dataclasses.dataclass(frozen=True)
class CollapseConfig:
    """Settings of :func:`collapse_edges` (lengths in λ).

    Attributes:
      face_fraction: stop once this fraction of the input faces is left (the paper's 0.33).
      max_length: only edges shorter than this are candidates.
      max_edge: no collapse may create an edge longer than this.
      tolerance: the input vertices a collapse removes must stay within this of the new faces.
      target_tolerance: the same bound for a merge of two targeted ends onto their mean target
        (the removed vertices of an MC bevel are off the true surface near a sharp edge).
      target_agreement: two targeted ends merge only when their targets are this close.
      min_angle_deg: no new face gets a smaller corner angle than this, unless the old star
        already had one that small (then none smaller than the old star's).
      max_rounds: at most this many rounds of independent collapses.
      min_round_share: stop when a round collapses fewer edges than this share of the vertices
        (the last rounds find a handful each and cost as much as the first).
      min_step_share: end a round's independent-set steps once a step finds fewer winners than
        this share of its first step's; the rest wait for the next round (the tail steps find a
        few edges each at the fixed cost of a step; docs/decisions/feature-aware-collapse.md).
      seed: breaks ties between edges of equal length (the result depends on it only there).
    """

    face_fraction: float = 0.33
    max_length: float = 2.0
    max_edge: float = 2.5
    tolerance: float = 0.05
    target_tolerance: float = 0.25
    target_agreement: float = 0.5
    min_angle_deg: float = 15.0
    max_rounds: int = 30
    min_round_share: float = 0.005
    min_step_share: float = 0.01
    seed: int = 0

    def __post_init__(self):
        if not (np.isfinite(self.face_fraction) and 0 < self.face_fraction <= 1):
            raise ValueError(f"collapse face fraction must be in (0, 1] (the fraction of faces kept; "
                             f"the paper uses 0.33), got {self.face_fraction}")
        for name in ("max_length", "max_edge", "tolerance", "target_tolerance", "target_agreement"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"collapse {name} must be a positive number of λ, got {value}")
        if self.max_rounds < 0:
            raise ValueError(f"collapse max_rounds must be >= 0, got {self.max_rounds}")


@dataclasses.dataclass
class CollapseResult:
    """What :func:`collapse_edges` returns.

    Attributes:
      verts, faces: the collapsed mesh (``f64[V', 3]``, ``i64[F', 3]``), compact.
      owner: ``i64[V]`` for every input vertex, the collapsed vertex that stands for it.
      source: ``i64[V']`` for every collapsed vertex, the input vertex it kept the index of
        (an unmoved vertex is exactly that input vertex).
      target: ``f64[V', 3]`` snap targets carried to the collapsed vertices; ``has_target``
        ``bool[V']`` which have one.
      report: proposed / applied counts, rejections by reason, rounds, faces before and after.
      history: per round, the collapses made (what :func:`replay_collapse` replays).
    """

    verts: np.ndarray
    faces: np.ndarray
    owner: np.ndarray
    source: np.ndarray
    target: np.ndarray
    has_target: np.ndarray
    report: dict
    history: list = dataclasses.field(default_factory=list, repr=False)


# ------------------------------------------------------------------------------ geometry helpers
def point_triangle_distance(p, a, b, c) -> np.ndarray:
    """``f64[...]``: distance from points ``p`` to triangles ``(a, b, c)`` (all ``[..., 3]``).
    The projection onto the plane when it falls inside the triangle, else the nearest of the
    three edges; a degenerate triangle is measured by its edges."""
    shape = np.broadcast_shapes(p.shape, a.shape, b.shape, c.shape)[:-1]
    # by components, each one contiguous row ([3, N]): the arithmetic reads rows, not strides
    p, a, b, c = (np.moveaxis(np.broadcast_to(x, shape + (3,)), -1, 0).reshape(3, -1).copy() for x in (p, a, b, c))
    return _point_triangle_distance_rows(p, a, b, c).reshape(shape)


def _point_triangle_distance_rows(p, a, b, c) -> np.ndarray:
    """:func:`point_triangle_distance` of ``[3, N]`` arrays (one row per component)."""
    ab, bc, ca = b - a, c - b, a - c
    n = _cross_rows(ca, ab)
    nn = _dot_rows(n, n)
    ok = nn > 1e-30
    t = _dot_rows(p - a, n) / np.where(ok, nn, 1.0)
    q = p - t * n
    inside = ok & (_dot_rows(_cross_rows(ab, q - a), n) >= 0) & (_dot_rows(_cross_rows(bc, q - b), n) >= 0) \
        & (_dot_rows(_cross_rows(ca, q - c), n) >= 0)

    def segment(s0, d):
        # the squared distance to the segment (one square root for the nearest of the three)
        dd = _dot_rows(d, d)
        s = np.clip(_dot_rows(p - s0, d) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
        r = p - (s0 + s * d)
        return _dot_rows(r, r)

    edges = np.sqrt(np.minimum(np.minimum(segment(a, ab), segment(b, bc)), segment(c, ca)))
    return np.where(inside, np.abs(t) * np.sqrt(nn), edges)


def _dot_rows(a, b):
    # dot and cross products of ``[3, N]`` arrays, one contiguous row per component (np.cross and
    # np.einsum move axes and cost several times more on these small arrays)
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross_rows(a, b):
    return np.stack([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _triangle_quality(p0, p1, p2):
    """Area, sine of the smallest corner angle and unit normal of triangles given as ``[3, N]``
    corner arrays (one row per component; the normal is ``[3, N]`` too). The smallest corner is
    the one opposite the shortest edge, at most 60°, so its sine orders the triangles as its
    angle does: ``2 A / (b c)``, with ``b, c`` the two longer edges (no arctangent per corner)."""
    e01, e12, e20 = p1 - p0, p2 - p1, p0 - p2
    c = _cross_rows(e01, -e20)
    n = np.sqrt(_dot_rows(c, c))
    normal = c / np.where(n > 0, n, 1.0)
    l0, l1, l2 = _dot_rows(e01, e01), _dot_rows(e12, e12), _dot_rows(e20, e20)
    longest = np.maximum(np.maximum(l0, l1), l2)
    product = longest * (l0 + l1 + l2 - longest - np.minimum(np.minimum(l0, l1), l2))
    root = np.sqrt(product)
    return 0.5 * n, np.where(product > 0, n / np.where(product > 0, root, 1.0), 0.0), normal


def _gather(order, starts, rows: np.ndarray):
    """For each of ``rows``, its group's members: ``(row_of_pair i64[P], member i64[P])``."""
    first = rows_at(starts, rows)
    counts = rows_at(starts, rows + 1) - first
    row_of = np.repeat(np.arange(len(rows)), counts)
    # each member's position: its group's first slot plus its rank (one repeat, no gather)
    at = np.arange(len(row_of)) + np.repeat(first - (np.cumsum(counts) - counts), counts)
    return row_of, rows_at(order, at)


# ------------------------------------------------------------------------------------- the round
# candidates checked per call of :func:`_check` (the answer does not depend on it, tested): one
# call per Luby step made its temporaries fresh pages at 1M faces (system time 3.6 -> 1.5 s of
# the call; docs/decisions/cpu-performance.md)
CHECK_CHUNK = 8192

REASONS = ("link", "valence", "targets", "quality", "normal", "long_edge", "error", "surface")


def _check(verts, faces, cand, pos, bound, samples_csr, input_points, lam, config: CollapseConfig,
           limits: RemeshLimits, vf_csr, face_quality, mean_area, reasons, count=None):
    """Check the collapses of the candidate edges ``cand i64[C, 2]`` with the merged vertex at
    ``pos f64[C, 3]`` (everything but the link condition and the targets). ``verts`` and
    ``input_points`` come as ``[3, V]`` rows (one per component).
    Returns ``(ok bool[C], error f64[C])``: the largest distance, in λ, from the input vertices
    the two ends own to the new faces around the merged vertex. ``face_quality``: the
    :func:`_triangle_quality` of every face of ``faces`` (computed once a round: each face is in
    the stars of a dozen candidates). ``count bool[C]``: the rows whose refusals are added to
    ``reasons`` (default: all)."""
    c = len(cand)
    u, v = cand[:, 0], cand[:, 1]
    vf_order, vf_starts = vf_csr
    ok = np.ones(c, bool)
    counted = np.ones(c, bool) if count is None else count
    # the star: every face of u or v; those holding both vanish, the others get the merged vertex
    row_u, fu = _gather(vf_order, vf_starts, u)
    row_v, fv = _gather(vf_order, vf_starts, v)
    row = np.concatenate([row_u, row_v])
    face = np.concatenate([fu, fv])
    fvs = rows_at(faces, face)
    at_u = fvs == rows_at(u, row)[:, None]
    at_v = fvs == rows_at(v, row)[:, None]
    survive = ~((at_u[:, 0] | at_u[:, 1] | at_u[:, 2]) & (at_v[:, 0] | at_v[:, 1] | at_v[:, 2]))
    row, fvs, face = rows_where(row, survive), rows_where(fvs, survive), rows_where(face, survive)
    moved = (rows_where(at_u, survive) | rows_where(at_v, survive)).T          # [corner, S]
    # the star's corners as [component, corner, S] rows
    old = np.take(verts, fvs.T, axis=1)
    pos_row = np.take(pos.T, row, axis=1)                                        # [3, S]
    new = np.where(moved[None], pos_row[:, None, :], old)
    a0, s0 = rows_at(face_quality[0], face), rows_at(face_quality[1], face)
    n0 = np.take(face_quality[2], face, axis=1)
    a1, s1, n1 = _triangle_quality(new[:, 0], new[:, 1], new[:, 2])
    min_area = limits.min_area_rel * mean_area
    bad_area = (a1 <= min_area) & ~((a0 <= min_area) & (a1 >= a0))
    # no corner smaller than the floor, nor than the old star's smallest (by their sines)
    old_worst = np.ones(c)
    np.minimum.at(old_worst, row, s0)
    floor = np.minimum(np.sin(np.deg2rad(max(config.min_angle_deg, limits.min_angle_deg))), old_worst)
    bad_angle = s1 < rows_at(floor, row) - 1e-9
    quality = np.zeros(c, bool)
    np.logical_or.at(quality, row, bad_area | bad_angle)
    reasons["quality"] += int((ok & quality & counted).sum())
    ok &= ~quality
    rotated = (_dot_rows(n1, n0) < np.cos(np.deg2rad(limits.max_normal_rotation_deg))) & (a0 > min_area)
    flip = np.zeros(c, bool)
    np.logical_or.at(flip, row, rotated)
    reasons["normal"] += int((ok & flip & counted).sum())
    ok &= ~flip
    # new edges: from the merged vertex to the other corners of its faces (squared lengths)
    longest = np.zeros(c)
    rel = old - pos_row[:, None, :]
    span = np.where(moved, 0.0, rel[0] * rel[0] + rel[1] * rel[1] + rel[2] * rel[2])
    np.maximum.at(longest, row, np.maximum(np.maximum(span[0], span[1]), span[2]))
    long_edge = longest > (config.max_edge * lam) ** 2
    reasons["long_edge"] += int((ok & long_edge & counted).sum())
    ok &= ~long_edge
    # the input vertices the ends own, against the new faces: measured only for the candidates
    # that passed so far (the dearest check; most refusals are quality or length)
    error = np.full(c, np.inf)
    live = np.flatnonzero(ok)
    if len(live):
        s_order, s_starts = samples_csr
        srow_u, su = _gather(s_order, s_starts, rows_at(u, live))
        srow_v, sv = _gather(s_order, s_starts, rows_at(v, live))
        srow = rows_at(live, np.concatenate([srow_u, srow_v]))
        sample = np.concatenate([su, sv])
        # pairs (sample, face of the same candidate)
        keep_face = rows_at(ok, row)
        f_order, f_starts = csr_groups(rows_where(row, keep_face), c)
        pair_s, pair_f = _gather(f_order, f_starts, srow)
        tri = np.take(new, rows_at(np.flatnonzero(keep_face), pair_f), axis=2)
        d = _point_triangle_distance_rows(np.take(input_points, rows_at(sample, pair_s), axis=1),
                                          tri[:, 0], tri[:, 1], tri[:, 2])
        s_ord, s_st = csr_groups(pair_s, len(sample))
        nearest = _segment_min(d, s_ord, s_st)
        err_live = np.zeros(c)
        np.maximum.at(err_live, srow, nearest / lam)
        error[live] = err_live[live]
    far = error > bound
    reasons["error"] += int((ok & far & counted).sum())
    ok &= ~far
    return ok, error


# the link condition's rings are compared as padded rows of this width (wider rows in a group of
# their own) and this many candidates at a time (each chunk's temporaries stay small)
LINK_WIDTH = 12
LINK_CHUNK = 65536


def _rings(edges, n: int):
    """Every vertex's neighbours over ``edges``: ``(order, starts, other, ring_of, degree)``, the
    :func:`~prs_jax.mesh.host.csr_groups` grouping of both halves of every edge by their first end,
    each half's other end, those other ends in grouped order (``ring_of[starts[k]:starts[k+1]]``:
    vertex k's neighbours) and each vertex's degree."""
    halves = np.concatenate([edges, edges[:, ::-1]])
    order, starts = csr_groups(halves[:, 0], n)
    other = halves[:, 1].copy()
    return order, starts, other, rows_at(other, order), starts[1:] - starts[:-1]


def _padded_rings(ring_of, starts, degree, verts, width: int, pad: int) -> np.ndarray:
    """``i64[len(verts), width]``: each vertex's neighbours (``ring_of`` grouped by ``starts``) in
    their grouped order, then ``pad``."""
    slots = np.arange(width)
    at = np.minimum(rows_at(starts, verts)[:, None] + slots, len(ring_of) - 1)
    return np.where(slots < rows_at(degree, verts)[:, None], np.take(ring_of, at), pad)


def _common_neighbours(u, w, ring_of, starts, degree):
    """For each edge ``(u, w)``: how many neighbours its ends share (``i64[C]``) and the first two
    in ``u``'s ring order (``i64[C, 2]``, meaningful where there are exactly two). The two rings
    are compared as padded rows, one column of ``w``'s against all of ``u``'s at a time: a few
    dozen comparisons per edge, several times cheaper than searching each (neighbour, ``w``) pair
    among the sorted edge keys (``docs/decisions/cpu-performance.md``)."""
    c = len(u)
    common = np.zeros(c, np.int64)
    opp = np.zeros((c, 2), np.int64)
    widest = np.maximum(rows_at(degree, u), rows_at(degree, w))
    wide = widest > LINK_WIDTH
    for group in (np.flatnonzero(~wide), np.flatnonzero(wide)):
        if not len(group):
            continue
        width = int(widest[group].max())
        for s in range(0, len(group), LINK_CHUNK):
            rows = group[s:s + LINK_CHUNK]
            ru = _padded_rings(ring_of, starts, degree, rows_at(u, rows), width, -1)
            rw = _padded_rings(ring_of, starts, degree, rows_at(w, rows), width, -2)
            hit = ru == rw[:, :1]
            for j in range(1, width):
                hit |= ru == rw[:, j:j + 1]
            count = hit.sum(1)
            common[rows] = count
            two = count == 2
            opp[rows[two]] = rows_where(ru, two)[rows_where(hit, two)].reshape(-1, 2)
    return common, opp


def _dilate(mask, faces, hops: int = 1):
    """``mask`` grown by ``hops`` rings over the edges of ``faces``: every vertex of a face that
    holds a marked vertex (the faces' edges need not be found: the replay has no edge list)."""
    out = mask.copy()
    for _ in range(hops):
        out[rows_where(faces, out[faces].any(1)).ravel()] = True
    return out


def _segment_min(values, order, starts):
    """Per group of a :func:`~prs_jax.mesh.host.csr_groups` grouping, the smallest of
    ``values[order]`` (inf if empty): one sorted segment reduction, several times faster than
    ``np.minimum.at``."""
    out = np.full(len(starts) - 1, np.inf)
    filled = starts[1:] > starts[:-1]
    if len(order):
        out[filled] = np.minimum.reduceat(rows_at(values, order), rows_where(starts[:-1], filled))
    return out


def _length_order(length, tiebreak) -> np.ndarray:
    """The indices that sort ``length``, equal lengths in the order of ``tiebreak``:
    ``np.lexsort((tiebreak, length))``. One unstable argsort, then a sort of the tied rows only
    (exact ties are rare: a sixth of the time of the lexsort, a third of a stable sort by length
    of a shuffle)."""
    order = np.argsort(length)
    ranked = rows_at(length, order)
    tie = ranked[1:] == ranked[:-1]
    if tie.any():
        group = np.cumsum(np.r_[True, ~tie])             # runs of equal lengths share a number
        at = np.flatnonzero(np.r_[tie, False] | np.r_[False, tie])
        rows = order[at]
        order[at] = rows[np.lexsort((rows_at(tiebreak, rows), group[at]))]
    return order


@functools.cache
def _check_pool():
    """Threads for the chunks of a step's checks (None: one core). numpy releases the GIL in the
    large gathers and arithmetic of a chunk, so two chunks run on two cores; every chunk is
    checked alone, so the collapses do not depend on the thread count."""
    n = host_threads()
    return concurrent.futures.ThreadPoolExecutor(n) if n > 1 else None


def collapse_edges(verts, faces, *, voxel_size: float, target=None, has_target=None,
                   frozen=None, input_verts=None, input_faces=None,
                   config: CollapseConfig = CollapseConfig(), limits: RemeshLimits = RemeshLimits(),
                   log=None) -> CollapseResult:
    """Collapse the short edges of a closed manifold mesh, each collapse checked on its own (the
    module docstring has the rules).

    Args:
      verts, faces: the mesh (``f[V, 3]``, ``int[F, 3]``); boundary vertices never move.
      voxel_size: λ in world units.
      target, has_target: ``f[V, 3]`` snap targets and ``bool[V]`` which vertices have one (from
        the priors on this mesh); None: no vertex has one.
      frozen: ``bool[V]`` vertices that keep their position and every face around them.
      input_verts, input_faces: the surface whose vertices the tolerance is measured for (one
        row per vertex of ``verts``) and that an untargeted merged vertex must stay near;
        default ``(verts, faces)``.
    """
    lam = float(voxel_size)
    v = np.array(verts, np.float64)
    f = np.array(faces, np.int64)
    n0, f0 = len(v), len(f)
    tgt = np.zeros_like(v) if target is None else np.array(target, np.float64)
    has = np.zeros(n0, bool) if has_target is None else np.array(has_target, bool)
    has &= np.all(np.isfinite(tgt), axis=1)
    iv = v.copy() if input_verts is None else np.asarray(input_verts, np.float64)
    ifc = f if input_faces is None else np.asarray(input_faces, np.int64)
    if len(iv) != n0:
        raise ValueError("input_verts must have one row per vertex of the mesh being collapsed")
    iv_rows = np.ascontiguousarray(iv.T)        # the checks read coordinates as rows
    owner = np.arange(n0)
    blocked = np.zeros(n0, bool) if frozen is None else np.array(frozen, bool)
    rng = np.random.default_rng(config.seed)
    reasons = {k: 0 for k in REASONS}
    to_input = None
    rounds = checked = applied = 0
    history = []                          # per round: keep, gone, and the kept vertices' new state
    goal = config.face_fraction * f0
    # keys of edges that failed and whose checks' inputs have not changed since: a check reads the
    # ends' one-rings (positions, faces, owners, targets), so a failure stands until a collapse
    # reaches the ring; a valence failure also reads the opposite vertices' degrees, two rings out
    failed = np.zeros(0, np.int64)
    failed_valence = np.zeros(0, np.int64)
    dirty = dirty2 = np.ones(n0, bool)    # within one / two rings of a vertex a collapse moved
    mesh_edges = unique_edges(f)          # of the current faces; each round's end computes the next
    for _ in range(config.max_rounds):
        if len(f) <= goal:
            break
        edges, _, counts = mesh_edges
        # vertices of boundary / non-manifold edges, frozen vertices and their neighbours stay
        fixed = np.zeros(n0, bool)
        fixed[edges[counts != 2].ravel()] = True
        near_stay = _dilate(fixed | blocked, f)
        length = np.linalg.norm(rows_at(v, edges[:, 0]) - rows_at(v, edges[:, 1]), axis=1)
        cand_mask = (counts == 2) & (length < config.max_length * lam) & ~near_stay[edges].any(1)
        keys_all = edges[:, 0] * n0 + edges[:, 1]
        stale = sorted_contains(np.sort(failed), keys_all) & ~dirty[edges[:, 0]] & ~dirty[edges[:, 1]]
        stale_valence = sorted_contains(np.sort(failed_valence), keys_all) & ~dirty2[edges[:, 0]] \
            & ~dirty2[edges[:, 1]]
        failed = keys_all[stale & cand_mask]
        failed_valence = keys_all[stale_valence & cand_mask]
        cand_mask &= ~(stale | stale_valence)
        cand = rows_where(edges, cand_mask)
        cand_keys = rows_where(keys_all, cand_mask)
        if len(cand) == 0:
            break
        checked += len(cand)
        rounds += 1
        c = len(cand)
        u, w = cand[:, 0], cand[:, 1]

        def star_data():
            """What the checks read of this round's faces: vertex -> faces, and every face's quality."""
            v_rows = np.ascontiguousarray(v.T)
            quality = _triangle_quality(*(np.take(v_rows, f[:, k], axis=1) for k in range(3)))
            return vertex_faces(f, n0), v_rows, quality

        # the faces' data on a second thread while this one builds the rings (both release the GIL)
        pool = _check_pool()
        stars = pool.submit(star_data) if pool is not None else None
        n_order, n_starts, other, ring_of, degree = _rings(edges, n0)
        hu, hw = rows_at(has, u), rows_at(has, w)
        both = hu & hw
        # two targeted ends merge when their targets lie on one feature: the targets are no
        # farther apart than the ends are (plus the agreement slack); a corner or two features
        # pull the targets apart
        cand_length = rows_where(length, cand_mask)
        disagree = np.zeros(c, bool)
        bi = np.flatnonzero(both)
        disagree[bi] = np.linalg.norm(rows_at(tgt, u[bi]) - rows_at(tgt, w[bi]), axis=1) - cand_length[bi] \
            > config.target_agreement * lam
        reasons["targets"] += int(disagree.sum())
        ok = ~disagree
        # the link condition (exactly two common neighbours) and the valences (>= 3) are checked
        # on each step's winners only (most candidates never win a step); ``opp`` holds the two
        # common neighbours of the rows checked
        opp = np.zeros((c, 2), np.int64)

        def position(idx, kept):
            """Where the collapse of candidates ``idx`` keeping vertices ``kept`` (one of each
            candidate's ends) puts the merged vertex: the mean target when both ends have one,
            else the kept end."""
            pair = both[idx][:, None]
            return np.where(pair, 0.5 * (rows_at(tgt, u[idx]) + rows_at(tgt, w[idx])), rows_at(v, kept))

        def linked(idx):
            """The link condition and valences of candidates ``idx`` (fills ``opp``): ``(ok, by
            valence)``, which pass both and which fail the valences only."""
            common, opp_idx = _common_neighbours(u[idx], w[idx], ring_of, n_starts, degree)
            opp[idx] = opp_idx
            link = common == 2
            reasons["link"] += int((~link).sum())
            valence = (rows_at(degree, u[idx]) + rows_at(degree, w[idx]) - 4 >= max(limits.min_valence, 3)) \
                & (rows_at(degree, opp_idx[:, 0]) > 3) & (rows_at(degree, opp_idx[:, 1]) > 3)
            reasons["valence"] += int((link & ~valence).sum())
            return link & valence, link & ~valence
        s_csr = csr_groups(owner, n0)
        vf_csr, v_rows, face_quality = stars.result() if stars is not None else star_data()
        mean_area = float(np.mean(face_quality[0]))
        err = [np.full(c, np.inf), np.full(c, np.inf)]
        # a merge onto the feature leaves the MC bevel's vertices (off the true surface near a
        # sharp edge by up to a few tenths of λ): its own, looser bound
        bound = np.where(both, config.target_tolerance, config.tolerance)

        def evaluate(idx):
            """Check candidates ``idx``: keep u where allowed; keep w where u cannot be kept or
            failed (both are tried only for untargeted ends); fills ``err`` (inf: fails)."""
            a = idx[(both | hu | ~hw)[idx]]
            b = idx[((hw | ~hu) & ~both)[idx]]
            # both orientations in one call (a step's fixed cost is most of a small call's); w is
            # kept only where keeping u fails, and only u's refusals are counted
            na = len(a)
            if na + len(b):
                ab = np.concatenate([a, b])
                cand_ab, pos_ab = rows_at(cand, ab), np.concatenate([position(a, u[a]), position(b, w[b])])
                bound_ab, count_ab = rows_at(bound, ab), np.arange(len(ab)) < na
                # in chunks: each chunk's temporaries (about 30 star faces per row) stay in memory
                # the allocator reuses, where one call's would be fresh pages every step
                def chunk(s):
                    refused = dict.fromkeys(reasons, 0)      # each chunk counts its own refusals
                    out = _check(v_rows, f, cand_ab[s:s + CHECK_CHUNK], pos_ab[s:s + CHECK_CHUNK],
                                 bound_ab[s:s + CHECK_CHUNK], s_csr, iv_rows, lam, config, limits, vf_csr,
                                 face_quality, mean_area, refused, count=count_ab[s:s + CHECK_CHUNK])
                    return out, refused

                starts = range(0, len(ab), CHECK_CHUNK)
                done = list(pool.map(chunk, starts)) if pool is not None and len(starts) > 1 else \
                    [chunk(s) for s in starts]
                for _, refused in done:
                    for k, n in refused.items():
                        reasons[k] += n
                g, e = (np.concatenate(x) for x in zip(*(out for out, _ in done)))
                err[0][a[g[:na]]] = e[:na][g[:na]]
                gb = g[na:] & ~np.isfinite(err[0][b])
                err[1][b[gb]] = e[na:][gb]
            good = np.isfinite(err[0][idx]) | np.isfinite(err[1][idx])
            side_i = np.where(err[1][idx] < err[0][idx], 1, 0)
            plain = good & ~(hu | hw)[idx]
            if plain.any():
                # an untargeted merged vertex stays on the input surface (a half-edge collapse
                # keeps a vertex, which earlier rounds may have moved onto a target); one still
                # at its input vertex's position is on it, so only the others are measured
                nonlocal to_input
                kept = np.where(side_i[plain] == 1, w[idx[plain]], u[idx[plain]])
                p = v[kept]
                away = np.flatnonzero(np.any(p != iv[kept], axis=1))
                if len(away):
                    to_input = to_input or surface_distance_to(iv, ifc)
                    off = away[to_input(p[away]) > config.tolerance * lam]
                    reasons["surface"] += len(off)
                    good[np.flatnonzero(plain)[off]] = False
            return good, side_i

        # shortest first, ties in random order
        order = _length_order(cand_length, rng.random(c))
        prio = np.full(c, np.inf)
        prio[order] = np.arange(c, dtype=np.float64)
        prio[~ok] = np.inf
        # Luby's rounds over the candidate graph, checking only each step's local minima: a
        # winner that passes is taken and blocks its ends' neighbours; one that fails drops out
        take = np.zeros(c, bool)
        side = np.zeros(c, np.int64)
        # each step costs what its live candidates cost (not the whole mesh): Luby's steps under
        # length-ordered priorities run for dozens of steps a round, most with few candidates
        live_idx = np.flatnonzero(np.isfinite(prio))
        best = np.full(n0, np.inf)
        first_step = 0
        while len(live_idx):
            lu, lw, lp = rows_at(u, live_idx), rows_at(w, live_idx), rows_at(prio, live_idx)
            ends = np.concatenate([lu, lw])
            np.minimum.at(best, lu, lp)
            np.minimum.at(best, lw, lp)
            # the smallest priority within one ring of either end: a local minimum wins. While
            # the live ends' rings are a good part of the mesh, one sorted reduction over every
            # vertex's ring is cheaper than gathering the rings of the live ends
            if degree[ends].sum() > len(ring_of) // 4:
                ring = np.minimum(best, _segment_min(best, ring_of, n_starts))
                reach = np.minimum(ring[lu], ring[lw])
            else:
                row, nb = _gather(n_order, n_starts, ends)
                grown = best[ends]
                np.minimum.at(grown, row, rows_at(best, rows_at(other, nb)))
                reach = np.minimum(grown[:len(lu)], grown[len(lu):])
            best[ends] = np.inf                                  # reset what this step touched
            win = live_idx[lp <= reach]
            first_step = first_step or len(win)
            if not len(win) or len(win) < config.min_step_share * first_step:
                break
            link, by_valence = linked(win)
            good = np.zeros(len(win), bool)
            side_w = np.zeros(len(win), np.int64)
            good[link], side_w[link] = evaluate(win[link])
            # what fails here fails again until a collapse reaches its inputs (``dirty``)
            failed = np.concatenate([failed, cand_keys[win[~good & ~by_valence]]])
            failed_valence = np.concatenate([failed_valence, cand_keys[win[by_valence]]])
            won = win[good]
            take[won] = True
            side[won] = side_w[good]
            near = np.zeros(n0, bool)
            won_ends = np.concatenate([u[won], w[won]])
            near[won_ends] = True
            near[rows_at(other, _gather(n_order, n_starts, won_ends)[1])] = True
            live_idx = live_idx[(lp > reach) & ~near[lu] & ~near[lw]]
        # two collapses may share an opposite vertex (each takes one from its valence)
        taken = np.flatnonzero(take)
        opp_t = opp[taken]
        loss = np.bincount(opp_t.ravel(), minlength=n0)
        taken = taken[(degree[opp_t] - loss[opp_t] >= 3).all(1)]
        if not len(taken):
            break
        take = np.zeros(c, bool)
        take[taken] = True
        keep = np.where(side[take] == 1, w[take], u[take])
        gone = np.where(side[take] == 1, u[take], w[take])
        chosen = position(taken, keep)
        both_t = both[take]
        # targets: a merged vertex on the mean target is on the feature; one target is carried
        tgt[keep] = np.where(both_t[:, None], chosen, np.where(has[keep][:, None], tgt[keep], tgt[gone]))
        v[keep] = chosen
        has[keep] = has[keep] | has[gone]
        history.append((keep, gone, v[keep].copy(), tgt[keep].copy(), has[keep].copy()))
        f, owner = _merge(f, owner, keep, gone, n0)
        applied += int(take.sum())
        if take.sum() < config.min_round_share * np.count_nonzero(np.bincount(f.ravel(), minlength=n0)):
            break
        moved = np.zeros(n0, bool)
        moved[keep] = True
        mesh_edges = unique_edges(f)
        dirty = _dilate(moved, f)
        dirty2 = _dilate(dirty, f)
    report = dict(checked=int(checked), applied=int(applied), rounds=int(rounds),
                  input_faces=int(f0), faces=int(len(f)), face_fraction=float(len(f) / max(f0, 1)),
                  rejected={k: int(x) for k, x in reasons.items() if x})
    if log is not None:
        log(f"collapse: {applied} edges collapsed in {rounds} rounds, {f0} -> {len(f)} faces "
            f"({100 * len(f) / max(f0, 1):.0f}%)")
    return _result(v, f, owner, tgt, has, report, history)


def _merge(f, owner, keep, gone, n: int):
    """Faces and owners after merging each ``gone`` vertex into its ``keep`` vertex."""
    relabel = np.arange(n)
    relabel[gone] = keep
    f = rows_at(relabel, f)
    f = rows_where(f, (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0]))
    return f, rows_at(relabel, owner)


def _result(v, f, owner, tgt, has, report, history) -> CollapseResult:
    used = np.zeros(len(v), bool)
    used[f.ravel()] = True
    new_index = np.cumsum(used) - 1
    return CollapseResult(verts=rows_where(v, used), faces=rows_at(new_index, f), owner=rows_at(new_index, owner),
                          source=np.flatnonzero(used), target=rows_where(tgt, used), has_target=rows_where(has, used),
                          report=report, history=history)


def replay_collapse(verts, faces, first: CollapseResult, *, target=None, has_target=None, frozen=None,
                    log=None) -> CollapseResult:
    """:func:`collapse_edges` again with ``frozen`` vertices, from the record of a first run on
    the same mesh (``first.history``) instead of from scratch: every recorded collapse whose
    star (its ends and their neighbours) holds no vertex that differs from the first run is
    made as recorded; one whose star does is skipped, and its star then differs. By induction
    a made collapse sees exactly the star it was checked on, so every check still holds. The
    frozen vertices start as differing. What is skipped stays uncollapsed: the mesh stays dense
    around the frozen region. A tenth of the first run's time (no checks are redone)."""
    v = np.array(verts, np.float64)
    f = np.array(faces, np.int64)
    n0, f0 = len(v), len(f)
    tgt = np.zeros_like(v) if target is None else np.array(target, np.float64)
    has = np.zeros(n0, bool) if has_target is None else np.array(has_target, bool)
    owner = np.arange(n0)
    differs = np.zeros(n0, bool) if frozen is None else np.array(frozen, bool)
    history, applied, skipped = [], 0, 0
    for keep, gone, pos, tk, hk in first.history:
        # the ring from the faces: sorting the edges each round was most of a replay's time
        near = _dilate(differs, f)
        skip = near[keep] | near[gone]
        if skip.any():
            ends = np.zeros(n0, bool)
            ends[keep[skip]] = ends[gone[skip]] = True
            differs |= _dilate(ends, f)
        ok = ~skip
        keep, gone = keep[ok], gone[ok]
        v[keep], tgt[keep], has[keep] = pos[ok], tk[ok], hk[ok]
        history.append((keep, gone, pos[ok], tk[ok], hk[ok]))
        f, owner = _merge(f, owner, keep, gone, n0)
        applied += int(ok.sum())
        skipped += int(skip.sum())
    report = dict(first.report, applied=int(applied), replayed_from=int(first.report.get("applied", 0)),
                  skipped=int(skipped), faces=int(len(f)), face_fraction=float(len(f) / max(f0, 1)))
    if log is not None:
        log(f"collapse: {applied} of the first run's {report['replayed_from']} collapses kept, "
            f"{f0} -> {len(f)} faces")
    return _result(v, f, owner, tgt, has, report, history)
