"""Pure, jittable neural-network ops on padded point clouds and padded meshes.

Conventions (shared by every function here):

* Arrays are batched: a leading ``B`` axis of patches. Capacities (``N`` points, ``V`` vertices,
  ``E`` edges) are static; changing them recompiles.
* One padding sentinel: an index equal to the capacity of the indexed axis (``V`` for vertex
  indices, ``E`` for edge indices). Gathers go through a zero pad row appended at index ``capacity``,
  so a padded slot can never leak a real value into a result.
* Coordinates are patch-local, in units of the sampling distance λ (voxel size).
* Every function is pure and can be wrapped in ``jax.jit`` (index arguments are keyword-only;
  integer sizes such as ``k`` or ``target_edges`` are static).
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from prs_jax.mesh import geometry
from prs_jax.mesh.topology import stable_argsort_small

# Squared-norm floor of the networks' safe norms (inputs are in λ units).
NN_EPS = 1e-12

_BIG = np.float32(1e30)   # numpy: a jnp scalar at import compiles a program


# ------------------------------------------------------------------------------------------ helpers
def gather_rows(x: jax.Array, idx: jax.Array) -> jax.Array:
    """Batched gather with the sentinel convention.

    x: f[B, N, ...]; idx: i32[B, ...] with entries in [0, N] (N = sentinel) -> f[B, idx..., ...].
    Entries equal to N read a zero row.
    """
    pad = jnp.zeros((x.shape[0], 1) + x.shape[2:], x.dtype)
    xp = jnp.concatenate([x, pad], axis=1)
    idx = jnp.clip(idx, 0, x.shape[1])
    return jax.vmap(lambda a, i: a[i])(xp, idx)


def safe_norm(x: jax.Array, axis: int = -1, keepdims: bool = False) -> jax.Array:
    """:func:`prs_jax.mesh.geometry.safe_norm` with the networks' floor ``NN_EPS``."""
    return geometry.safe_norm(x, axis=axis, keepdims=keepdims, eps=NN_EPS)


def safe_normalize(x: jax.Array, axis: int = -1) -> jax.Array:
    """:func:`prs_jax.mesh.geometry.safe_normalize` with the networks' floor ``NN_EPS``."""
    return geometry.safe_normalize(x, axis=axis, eps=NN_EPS)


def masked_max(x: jax.Array, *, mask: jax.Array, axis: int = 1) -> jax.Array:
    """Max over ``axis`` of x f[B, N, C] where mask bool[B, N]; 0 when the set is empty."""
    m = jnp.expand_dims(mask, -1)
    out = jnp.max(jnp.where(m, x, -_BIG), axis=axis)
    return jnp.where(jnp.any(m, axis=axis), out, 0.0)


def masked_mean(x: jax.Array, *, mask: jax.Array) -> jax.Array:
    """Mean of x over entries where mask (same shape, or broadcastable); 0 for an empty mask."""
    mask = jnp.broadcast_to(mask, x.shape).astype(x.dtype)
    return jnp.sum(x * mask) / jnp.maximum(jnp.sum(mask), 1.0)


# ---------------------------------------------------------------------------------------------- knn
@functools.partial(jax.jit, static_argnames=("k",))
def knn(points: jax.Array, *, mask: jax.Array, k: int) -> jax.Array:
    """k nearest neighbours within each patch (the query itself included, at distance 0).

    points: f[B, N, C] (xyz or any feature space); mask: bool[B, N] real points.
    Returns i32[B, N, k] indices into N, nearest first. Padded points are never selected. Rows of
    padded queries, and slots beyond the number of real points when a patch has fewer than k,
    hold the query's own index (a valid row), so a max over neighbours is unaffected.
    Cost O(B N^2 C) (dense distances + ``lax.top_k``); for fixed xyz graphs prefer a KD-tree in the
    data pipeline (``prs_jax.train.data`` computes one with ``knn_k``).
    """
    b, n, _ = points.shape
    sq = jnp.sum(points * points, axis=-1)  # [B, N]
    d2 = sq[:, :, None] + sq[:, None, :] - 2.0 * jnp.einsum("bic,bjc->bij", points, points)
    d2 = jnp.maximum(d2, 0.0)
    d2 = jnp.where(mask[:, None, :], d2, jnp.inf)  # padded points never neighbours
    neg, idx = jax.lax.top_k(-d2, k)  # [B, N, k]
    self_idx = jnp.broadcast_to(jnp.arange(n, dtype=jnp.int32)[None, :, None], idx.shape)
    idx = jnp.where(jnp.isfinite(neg), idx.astype(jnp.int32), self_idx)
    return jnp.where(mask[:, :, None], idx, self_idx)


# ---------------------------------------------------------------------------------------- edge conv
def edge_conv(
    x: jax.Array,
    *,
    neighbors: jax.Array,
    weight_self: jax.Array,
    weight_diff: jax.Array,
    bias: jax.Array,
    factored: bool = True,
    negative_slope: float = 0.2,
) -> jax.Array:
    """EdgeConv (DGCNN): y_i = max_j h(x_i, x_j - x_i), h = leaky_relu(W_s x_i + W_d (x_j - x_i) + b).

    x: f[B, N, C]; neighbors: i32[B, N, k] (from ``knn``); weight_self, weight_diff: f[C, O];
    bias: f[O]. Returns f[B, N, O].

    ``factored=False`` (naive): gather x_j, build the [B, N, k, 2C] edge features, apply h, max.
    ``factored=True``: W_s x_i + W_d (x_j - x_i) = (W_s - W_d) x_i + W_d x_j, so both products are
    computed per point before the gather, and since leaky_relu is monotone the max over j moves
    inside: y_i = leaky_relu((W_s - W_d) x_i + b + max_j (W_d x)_j). Identical up to rounding, with
    no [B, N, k, C] matmul. Neighbour indices must be valid rows (``knn`` guarantees this).
    """
    if factored:
        center = x @ (weight_self - weight_diff) + bias  # [B, N, O]
        proj = x @ weight_diff  # [B, N, O]
        gathered = jax.vmap(lambda p, i: p[i])(proj, neighbors)  # [B, N, k, O]
        return jax.nn.leaky_relu(center + jnp.max(gathered, axis=2), negative_slope)
    xj = jax.vmap(lambda p, i: p[i])(x, neighbors)  # [B, N, k, C]
    xi = jnp.broadcast_to(x[:, :, None, :], xj.shape)
    h = jnp.concatenate([xi, xj - xi], axis=-1) @ jnp.concatenate([weight_self, weight_diff], 0)
    return jnp.max(jax.nn.leaky_relu(h + bias, negative_slope), axis=2)


# ------------------------------------------------------------------------------ MeshCNN features/conv
def _angle(a, b):
    """Unsigned angle between vectors via atan2(|a x b|, a.b): accurate near 0 and π (unlike
    arccos in float32); 0 for a zero vector."""
    return jnp.arctan2(safe_norm(jnp.cross(a, b)), jnp.sum(a * b, -1))


# Height/base ratios above this are needles; the cap keeps the zero-length edges of
# uncollapsed MC33 meshes (coincident vertices) from turning into features of 1e9 (which made
# flip training diverge). Well-shaped triangles have ratios of about 0.3-2.
MAX_HEIGHT_RATIO = 10.0


def mesh_edge_features(verts: jax.Array, *, edge_quads: jax.Array, edge_mask: jax.Array) -> jax.Array:
    """The 5 MeshCNN input features of every edge.

    verts: f[B, V, 3]; edge_quads: i32[B, E, 4] = (u, v, w_left, w_right), sentinel V for a missing
    opposite vertex (boundary edge); edge_mask: bool[B, E].
    Returns f[B, E, 5] = [dihedral angle, the two opposite angles (sorted), the two height/base
    ratios (sorted), capped at MAX_HEIGHT_RATIO]. The dihedral is unsigned, π for a flat pair of
    faces (as in MeshCNN); a missing face contributes angle 0 and ratio 0, and a boundary edge
    has dihedral π. Invariant to swapping u <-> v, w_left <-> w_right and to rigid motions.
    Padded edges are all zeros.
    """
    p = gather_rows(verts, edge_quads)  # [B, E, 4, 3]
    u, v, wl, wr = p[..., 0, :], p[..., 1, :], p[..., 2, :], p[..., 3, :]
    has_l = edge_quads[..., 2] < verts.shape[1]
    has_r = edge_quads[..., 3] < verts.shape[1]
    e = v - u
    elen = safe_norm(e)
    n1 = jnp.cross(e, wl - u)
    n2 = jnp.cross(wr - u, e)
    dihedral = jnp.pi - _angle(n1, n2)
    dihedral = jnp.where(has_l & has_r, dihedral, jnp.pi)

    def opposite(w, has):
        ang = _angle(u - w, v - w)
        height = safe_norm(jnp.cross(e, w - u)) / jnp.maximum(elen, 1e-12)
        ratio = jnp.minimum(height / jnp.maximum(elen, 1e-12), MAX_HEIGHT_RATIO)
        return jnp.where(has, ang, 0.0), jnp.where(has, ratio, 0.0)

    al, rl = opposite(wl, has_l)
    ar, rr = opposite(wr, has_r)
    feats = jnp.stack(
        [dihedral, jnp.minimum(al, ar), jnp.maximum(al, ar), jnp.minimum(rl, rr), jnp.maximum(rl, rr)],
        axis=-1,
    )
    return jnp.where(edge_mask[..., None], feats, 0.0)


def vertex_dihedral_stats(verts: jax.Array, *, normals: jax.Array, edge_quads: jax.Array,
                          edge_mask: jax.Array) -> jax.Array:
    """Per-vertex statistics of the turning angles of its mesh edges (the low-resolution inputs of
    docs/decisions/dihedral-statistics-inputs.md): f[B, V, 3] = [max, mean, signed mean] over the
    vertex's interior edges of the angle between the two face normals (radians, 0 where flat). The
    sign is + where the edge is convex: its two opposite vertices lie below the edge against the
    outward vertex normals ``normals`` (so no face orientation is needed). A vertex without interior
    edges gets zeros.

    verts, normals: f[B, V, 3]; edge_quads: i32[B, E, 4] as for :func:`mesh_edge_features`;
    edge_mask: bool[B, E]. Invariant to rigid motions and to the order inside each quad.
    """
    b, n_verts = verts.shape[0], verts.shape[1]
    p = gather_rows(verts, edge_quads)  # [B, E, 4, 3]
    u, v, wl, wr = p[..., 0, :], p[..., 1, :], p[..., 2, :], p[..., 3, :]
    interior = edge_mask & (edge_quads[..., 2] < n_verts) & (edge_quads[..., 3] < n_verts)
    e = v - u
    turn = _angle(jnp.cross(e, wl - u), jnp.cross(wr - u, e))  # 0 for a flat pair
    nrm = gather_rows(normals, edge_quads[..., :2]).sum(-2)   # [B, E, 3]
    convex = jnp.sum(nrm * (0.5 * (wl + wr) - 0.5 * (u + v)), -1) < 0
    signed = jnp.where(convex, turn, -turn)
    turn = jnp.where(interior, turn, 0.0)
    signed = jnp.where(interior, signed, 0.0)
    # both ends of every edge; segment V (per batch row) collects the padded and boundary edges
    ends = jnp.where(interior[..., None], edge_quads[..., :2], n_verts)  # [B, E, 2]
    seg = (ends + jnp.arange(b)[:, None, None] * (n_verts + 1)).reshape(-1)
    n_seg = b * (n_verts + 1)
    t2 = jnp.repeat(turn.reshape(-1), 2)
    s2 = jnp.repeat(signed.reshape(-1), 2)
    count = jax.ops.segment_sum(jnp.ones_like(t2), seg, n_seg)
    tmax = jnp.maximum(jax.ops.segment_max(t2, seg, n_seg), 0.0)
    tsum = jax.ops.segment_sum(t2, seg, n_seg)
    ssum = jax.ops.segment_sum(s2, seg, n_seg)
    denom = jnp.maximum(count, 1.0)
    out = jnp.stack([tmax, tsum / denom, ssum / denom], -1).reshape(b, n_verts + 1, 3)
    return out[:, :n_verts]


# A wall or gap wider than this (in λ) reads as "none": the distance field is truncated at 4λ too.
MAX_WALL_THICKNESS = 4.0


def vertex_wall_thickness(verts: jax.Array, *, normals: jax.Array, mask: jax.Array,
                          max_thickness: float = MAX_WALL_THICKNESS, cone_cos: float = 0.5,
                          facing_cos: float = -0.5) -> jax.Array:
    """Per-vertex distance to the opposite surface inside the patch (the thin-wall input of
    docs/decisions/thin-wall-input.md): f[B, N, 2] = [wall, gap] in the units of ``verts`` (λ for
    network inputs), each clipped to ``max_thickness``. ``wall`` is the distance to the nearest
    vertex that faces the other way (n_i.n_j < ``facing_cos``) and lies behind the vertex, within a
    cone of half-angle arccos(``cone_cos``) around -n_i: the thickness of the material under a thin
    shell; ``gap`` is the same in front of it (+n_i): the width of a narrow slot. A wedge's two
    faces give a thickness that grows away from the edge, a shell's a constant one.

    verts, normals: f[B, N, 3] (outward unit normals); mask: bool[B, N]. Padded rows are 0 and never
    counted. Dense O(B N^2) like :func:`knn` (einsums only, no [B, N, N, 3] array). Invariant to
    rigid motions; flipping every normal swaps the two channels.
    """
    sq = jnp.sum(verts * verts, -1)                                    # [B, N]
    pp = jnp.einsum("bic,bjc->bij", verts, verts)
    d2 = jnp.maximum(sq[:, :, None] + sq[:, None, :] - 2.0 * pp, 0.0)  # |p_j - p_i|^2
    along = (jnp.einsum("bic,bjc->bij", normals, verts)
             - jnp.sum(normals * verts, -1)[:, :, None])               # (p_j - p_i).n_i
    facing = jnp.einsum("bic,bjc->bij", normals, normals) < facing_cos
    in_cone = along * along >= (cone_cos * cone_cos) * d2
    ok = facing & in_cone & mask[:, None, :] & (d2 > 0)
    cap = max_thickness * max_thickness

    def nearest(side):
        return jnp.sqrt(jnp.min(jnp.where(ok & side, jnp.minimum(d2, cap), cap), axis=-1))

    out = jnp.stack([nearest(along < 0), nearest(along > 0)], -1)
    return jnp.where(mask[..., None], out, 0.0)


def mesh_conv(x: jax.Array, *, edge_neighbors: jax.Array, weight: jax.Array, bias: jax.Array) -> jax.Array:
    """Symmetric MeshCNN convolution.

    x: f[B, E, C]; edge_neighbors: i32[B, E, 4] = (a, b, c, d), sentinel E when missing;
    weight: f[5, C, O]; bias: f[O]. Returns f[B, E, O] =
    sum_t f_t @ weight[t] + bias with f = [e, a + c, b + d, |a - c|, |b - d|] (missing neighbours
    read zeros). Invariant to the face order (a, b) <-> (c, d).
    """
    nb = gather_rows(x, edge_neighbors)  # [B, E, 4, C]
    a, b, c, d = nb[..., 0, :], nb[..., 1, :], nb[..., 2, :], nb[..., 3, :]
    f = jnp.stack([x, a + c, b + d, jnp.abs(a - c), jnp.abs(b - d)], axis=2)  # [B, E, 5, C]
    return jnp.einsum("betc,tco->beo", f, weight) + bias


# --------------------------------------------------------------------------------- cotangent Laplacian
def cotangent_laplacian(
    values: jax.Array, *, edges: jax.Array, weights: jax.Array, edge_mask: jax.Array, vertex_mask: jax.Array
) -> jax.Array:
    """Normalised cotangent Laplacian, eq. 6: (Δf)(v) = (1/Z) Σ_{u∈N(v)} L_vu f(u) - f(v).

    values: f[B, V] (or f[B, V, C]); edges: i32[B, E, 2]; weights: f[B, E] cotangent weights
    L_uv = (cot α + cot β)/2; edge_mask: bool[B, E]; vertex_mask: bool[B, V].
    Z = Σ L_vu. Returns the same shape as values; 0 on padded vertices and where |Z| < 1e-8.
    """
    squeeze = values.ndim == 2
    f = values[..., None] if squeeze else values
    w = jnp.where(edge_mask, weights, 0.0)
    nv = f.shape[1]
    src = jnp.where(edge_mask, edges[..., 0], nv)
    dst = jnp.where(edge_mask, edges[..., 1], nv)

    def one(fb, sb, db, wb):
        fp = jnp.concatenate([fb, jnp.zeros((1, fb.shape[1]), fb.dtype)], 0)
        acc = jnp.zeros_like(fp).at[sb].add(wb[:, None] * fp[db]).at[db].add(wb[:, None] * fp[sb])
        z = jnp.zeros(nv + 1, fb.dtype).at[sb].add(wb).at[db].add(wb)
        return acc[:nv], z[:nv]

    acc, z = jax.vmap(one)(f, src, dst, w)
    ok = (jnp.abs(z) > 1e-8) & vertex_mask
    lap = jnp.where(ok[..., None], acc / jnp.where(ok, z, 1.0)[..., None] - f, 0.0)
    return lap[..., 0] if squeeze else lap


# ------------------------------------------------------------------------------------ pool / unpool
class PoolInfo(NamedTuple):
    """What ``mesh_pool`` records for the pooled level and for ``mesh_unpool``.

    edge_neighbors: i32[B, T, 4] MeshCNN neighbourhood of the pooled edges (sentinel T);
    edge_mask: bool[B, T] pooled edges that exist; edge_to_pooled: i32[B, E] the pooled slot each
    input edge was merged into (sentinel T for padded input edges, or edges dropped on overflow);
    n_collapsed: i32[B] edges collapsed; overflow: bool[B] the patch still had more than T edges
    when pooling stopped (the surplus edges, highest slots first, were dropped); edge_ends:
    i32[B, T, 2] endpoints of the pooled edges after the vertex merges (vertex sentinel), enough
    to pool the pooled level again.
    """

    edge_neighbors: jax.Array
    edge_mask: jax.Array
    edge_to_pooled: jax.Array
    n_collapsed: jax.Array
    overflow: jax.Array
    edge_ends: jax.Array


def inverse_permutation(order: jax.Array) -> jax.Array:
    """``argsort(order)`` of a permutation, by one scatter instead of a sort."""
    n = order.shape[0]
    return jnp.zeros(n, jnp.int32).at[order].set(jnp.arange(n, dtype=jnp.int32))


def _vertex_rings(ends, alive, n_verts, max_degree):
    """Host-free ring build: ring i32[V, D] (sentinel V), degree i32[V] from alive edges."""
    e = ends.shape[0]
    src = jnp.concatenate([ends[:, 0], ends[:, 1]])
    dst = jnp.concatenate([ends[:, 1], ends[:, 0]])
    valid = jnp.concatenate([alive, alive])
    src = jnp.where(valid, src, n_verts)
    order = stable_argsort_small(src, n_verts)
    s, d = src[order], dst[order]
    pos = jnp.arange(2 * e) - jnp.searchsorted(s, s, side="left")
    ring = jnp.full((n_verts + 1, max_degree), n_verts, jnp.int32)
    ring = ring.at[s, jnp.where(pos < max_degree, pos, max_degree)].set(d, mode="drop")
    degree = jnp.zeros(n_verts + 1, jnp.int32).at[s].add(1)
    return ring[:n_verts], degree[:n_verts]


def _pool_one(x, quads, nbrs, emask, *, target_edges, capacity, max_rounds, max_degree, n_verts):
    e_cap = x.shape[0]
    big = jnp.int32(2**30)
    ends = quads[:, :2]
    norm = jnp.sum(x * x, axis=-1)
    # rank of each edge by feature norm (ties by index): a permutation of 0..E-1
    rank_all = inverse_permutation(jnp.argsort(norm, stable=True).astype(jnp.int32))
    nbrs = jnp.where(emask[:, None], nbrs, e_cap)
    eidx = jnp.arange(e_cap, dtype=jnp.int32)

    def body(state):
        ends, nbrs, alive, cluster, rnd, _, n_coll = state
        ring, degree = _vertex_rings(ends, alive, n_verts, max_degree)
        ring_p = jnp.concatenate([ring, jnp.full((1, max_degree), n_verts, jnp.int32)])
        deg_p = jnp.concatenate([degree, jnp.array([big])])
        interior = alive & jnp.all(nbrs < e_cap, axis=1)
        interior_p = jnp.concatenate([interior, jnp.array([False])])
        bnd_v = jnp.zeros(n_verts + 1, bool).at[jnp.where(alive & ~interior, ends[:, 0], n_verts)].set(True)
        bnd_v = bnd_v.at[jnp.where(alive & ~interior, ends[:, 1], n_verts)].set(True).at[n_verts].set(False)
        u, v = ends[:, 0], ends[:, 1]
        ru, rv = ring_p[u], ring_p[v]  # [E, D]
        common = jnp.sum((ru[:, :, None] == rv[:, None, :]) & (ru[:, :, None] < n_verts), axis=(1, 2))
        du, dv = deg_p[u], deg_p[v]
        cand = (
            interior
            & jnp.all(interior_p[nbrs], axis=1)  # wing edges interior too
            & ~bnd_v[u] & ~bnd_v[v]  # never touch the patch boundary
            & (common == 2)  # link condition: u, v share exactly their two opposite vertices
            & (du <= max_degree) & (dv <= max_degree) & (du + dv - 4 <= max_degree)
        )
        rank = jnp.where(cand, rank_all, big)
        # Luby round: an edge wins if it has the smallest rank on every vertex of its star
        # star(e) = {u, v} ∪ ring(u) ∪ ring(v); disjoint stars make the collapses independent.
        star = jnp.concatenate([ends, ru, rv], axis=1)  # [E, 2 + 2D]
        claim = jnp.full(n_verts + 1, big, jnp.int32).at[star].min(rank[:, None] * jnp.ones_like(star))
        sel = cand & jnp.all((claim[star] == rank[:, None]) | (star >= n_verts), axis=1)
        n_alive = jnp.sum(alive)
        needed = jnp.maximum((n_alive - target_edges + 2) // 3, 0)
        # keep the `needed` selected edges of smallest rank: a selected edge's position among
        # the selected is the count of selected ranks below its own (ranks are a permutation,
        # so a scatter by rank and a cumulative sum replace a double argsort)
        by_rank = jnp.zeros(e_cap, jnp.int32).at[rank_all].set(sel.astype(jnp.int32))
        order_sel = jnp.cumsum(by_rank)[rank_all] - 1
        sel = sel & (order_sel < needed)

        # which wing edge of each face holds u (kept) and which holds v (merged away)
        a, b, c, d = nbrs[:, 0], nbrs[:, 1], nbrs[:, 2], nbrs[:, 3]
        ends_p = jnp.concatenate([ends, jnp.full((1, 2), n_verts, jnp.int32)])

        def has_u(k):
            return jnp.any(ends_p[k] == u[:, None], axis=1)

        a_u = jnp.where(has_u(a), a, b)
        a_v = jnp.where(has_u(a), b, a)
        c_u = jnp.where(has_u(c), c, d)
        c_v = jnp.where(has_u(c), d, c)
        drop = e_cap + 1
        redirect = jnp.arange(e_cap + 1, dtype=jnp.int32)
        redirect = redirect.at[jnp.where(sel, a_v, drop)].set(a_u, mode="drop")
        redirect = redirect.at[jnp.where(sel, c_v, drop)].set(c_u, mode="drop")
        redirect = redirect.at[jnp.where(sel, eidx, drop)].set(a_u, mode="drop")
        dead = jnp.zeros(e_cap + 1, bool)
        for k in (a_v, c_v, eidx):
            dead = dead.at[jnp.where(sel, k, drop)].set(True, mode="drop")

        nbrs_p = jnp.concatenate([nbrs, jnp.full((1, 4), e_cap, jnp.int32)])

        def other_pair(k):  # the pair of k's neighbours from the face not containing the collapsed e
            nk = nbrs_p[k]  # [E, 4]
            first_has_e = (nk[:, 0] == eidx) | (nk[:, 1] == eidx)
            return jnp.where(first_has_e[:, None], nk[:, 2:], nk[:, :2])

        new_a = jnp.concatenate([other_pair(a_u), other_pair(a_v)], axis=1)
        new_c = jnp.concatenate([other_pair(c_u), other_pair(c_v)], axis=1)
        nbrs = nbrs.at[jnp.where(sel, a_u, drop)].set(new_a, mode="drop")
        nbrs = nbrs.at[jnp.where(sel, c_u, drop)].set(new_c, mode="drop")
        nbrs = redirect[nbrs]
        alive = alive & ~dead[:e_cap]
        nbrs = jnp.where(alive[:, None], nbrs, e_cap)
        cluster = redirect[cluster]
        vmap_ = jnp.arange(n_verts + 1, dtype=jnp.int32).at[jnp.where(sel, v, n_verts + 1)].set(u, mode="drop")
        ends = vmap_[ends]
        n_sel = jnp.sum(sel)
        return ends, nbrs, alive, cluster, rnd + 1, n_sel, n_coll + n_sel

    def cond(state):
        _, _, alive, _, rnd, last, _ = state
        return (rnd < max_rounds) & (jnp.sum(alive) > target_edges) & (last > 0)

    cluster0 = jnp.where(emask, eidx, e_cap)
    init = (ends, nbrs, emask, cluster0, jnp.int32(0), jnp.int32(1), jnp.int32(0))
    ends, nbrs, alive, cluster, _, _, n_coll = jax.lax.while_loop(cond, body, init)

    # compact alive slots into [0, capacity); surplus beyond capacity is dropped (overflow)
    new_slot = jnp.where(alive, jnp.cumsum(alive) - 1, capacity)
    new_slot = jnp.where(new_slot < capacity, new_slot, capacity).astype(jnp.int32)
    new_slot_p = jnp.concatenate([new_slot, jnp.array([capacity], jnp.int32)])
    edge_to_pooled = new_slot_p[cluster]
    pooled_nbrs = jnp.full((capacity + 1, 4), capacity, jnp.int32).at[new_slot].set(new_slot_p[nbrs])[:capacity]
    pooled_mask = jnp.arange(capacity) < jnp.minimum(jnp.sum(alive), capacity)
    # features: mean over the input edges merged into each pooled edge
    sums = jnp.zeros((capacity + 1, x.shape[1]), x.dtype).at[edge_to_pooled].add(x)[:capacity]
    counts = jnp.zeros(capacity + 1, x.dtype).at[edge_to_pooled].add(1.0)[:capacity]
    pooled = sums / jnp.maximum(counts, 1.0)[:, None]
    overflow = jnp.sum(alive) > capacity
    pooled_ends = jnp.full((capacity + 1, 2), n_verts, jnp.int32).at[new_slot].set(ends)[:capacity]
    return pooled, PoolInfo(pooled_nbrs, pooled_mask, edge_to_pooled, n_coll, overflow, pooled_ends)


@functools.partial(jax.jit, static_argnames=("n_verts", "target_edges", "capacity", "max_rounds", "max_degree"))
def mesh_pool(
    x: jax.Array,
    *,
    edge_quads: jax.Array,
    edge_neighbors: jax.Array,
    edge_mask: jax.Array,
    n_verts: int,
    target_edges: int,
    capacity: int | None = None,
    max_rounds: int = 32,
    max_degree: int = 16,
) -> tuple[jax.Array, PoolInfo]:
    """Vectorised MeshCNN-style pooling by parallel edge collapse.

    x: f[B, E, C] edge features; edge_quads: i32[B, E, 4] (only the endpoints (u, v) are used,
    vertex sentinel ``n_verts``; an i32[B, E, 2] array of endpoints is accepted too);
    edge_neighbors: i32[B, E, 4] (sentinel E); edge_mask: bool[B, E].
    Returns (pooled f[B, T, C], PoolInfo) with T = ``capacity`` (default ``target_edges``).

    What it does, exactly: rounds (``lax.while_loop``, at most ``max_rounds``) each collapse, in
    parallel, an independent set of edges chosen smallest-feature-norm first (ranks of |x_e|^2 at
    the input, ties by index), until at most ``target_edges`` edges remain or no edge qualifies.
    An edge e = (u, v) qualifies when it and its four wing edges are interior, neither endpoint is
    on the patch boundary, u and v have exactly 2 common neighbours (link condition) and the
    merged vertex degree stays <= ``max_degree``. Within a round the selected edges have disjoint
    stars ({u, v} ∪ ring(u) ∪ ring(v)), so no two share a face or interact through the link
    condition; the selection is a Luby round (local rank minima). Collapsing e merges v into u,
    deletes e and its two faces, and merges each face's two wing edges into one (the wing at u
    keeps its slot, its neighbours become its outer pair plus the outer pair of the merged wing).
    The map from input edges to pooled edges is recorded (e itself maps to the pooled edge of its
    first face's wing); a pooled feature is the mean of the input features of all edges merged
    into it (MeshCNN averages over edge groups; here e counts towards one group, not both).
    Surviving edges are compacted, in input order, into T slots.
    """
    b, e, _ = x.shape
    cap = target_edges if capacity is None else capacity
    fn = functools.partial(
        _pool_one, target_edges=target_edges, capacity=cap, max_rounds=max_rounds,
        max_degree=max_degree, n_verts=n_verts,
    )
    return jax.vmap(fn)(x, edge_quads[..., :2].astype(jnp.int32), edge_neighbors.astype(jnp.int32), edge_mask)


def mesh_unpool(x: jax.Array, *, edge_to_pooled: jax.Array) -> jax.Array:
    """Inverse of ``mesh_pool`` for features: every input edge reads its pooled edge's features.

    x: f[B, T, C] pooled features; edge_to_pooled: i32[B, E] (sentinel T -> zeros). Returns f[B, E, C].
    """
    return gather_rows(x, edge_to_pooled)
