"""Parallel edge flips: validity, independent sets, simultaneous application, flip sets.

Orientation convention (faces are CCW seen from outside). An interior edge ``e = (a, b)`` with
``a = lo < b = hi`` has ``f0 = edge_faces[e, 0]`` running ``a -> b``, i.e. ``f0 = (a, b, c)`` up
to rotation, and ``f1 = (b, a, d)``, with ``c, d = edge_opposite[e]``. The quad's boundary runs
``a -> d -> b -> c -> a``. The flip replaces the diagonal ``(a, b)`` by ``(c, d)`` and writes
the two new faces into the same two slots::

    f0 <- (c, d, b)        (keeps f0's side b -> c)
    f1 <- (d, c, a)        (keeps f1's side a -> d)

so every outer side keeps its direction and the new diagonal is traversed ``c -> d`` and
``d -> c``: orientation stays consistent. Face slots are stable under flips, which is what
lets a flip set mark faces as "modified" across iterations.

These are the primitives (all jittable): validity, independent sets, the resolution of
simultaneous flips, their application and the topology update (:func:`after_flips`), and one
reference iteration (:func:`flip_step`). The drivers, which run the iterations as one program
(:mod:`prs_jax.remesh.edit_loop`) and the flip sets' host loop, are in :mod:`prs_jax.remesh.flip`.
"""

from __future__ import annotations

import functools
from typing import Callable

import jax
import jax.numpy as jnp

from prs_jax.mesh.geometry import padded_verts
from prs_jax.mesh.padded import ERROR_EDGE_OVERFLOW, PaddedMesh
from prs_jax.mesh.topology import (
    MeshTopology,
    face_edges_topology_core,
    find_edges,
    finish_topology,
    lexsort_pairs,
    lower_bound_pairs,
    sorted_topology_core,
)
from prs_jax.remesh.invariants import (
    Reason,
    RemeshLimits,
    count_reasons,
    flip_geometry_reasons,
    mean_face_area,
)
from prs_jax.remesh.report import StageReport
from prs_jax.remesh.snap import boundary_vertices

ImprovementFn = Callable[[PaddedMesh, MeshTopology], jax.Array]


# ------------------------------------------------------------------------------ flip and check
def quad_vertices(topology: MeshTopology):
    """``(a, b, c, d)``, each ``i32[Ec]``: the flip quad of every edge (``Vc`` where missing)."""
    return (topology.edges[:, 0], topology.edges[:, 1],
            topology.edge_opposite[:, 0], topology.edge_opposite[:, 1])


def compact_size(capacity: int) -> int:
    """How many edges one pass of :func:`evaluate_where` holds (static, from the capacity): a
    sixteenth of it, at least 1024. The stages' proposals are usually far fewer (a few percent
    of the edges), so one pass takes them all."""
    return int(min(capacity, max(1024, capacity // 16)))


def evaluate_where(fn: Callable[[jax.Array], jax.Array], where: jax.Array, fill, dtype) -> jax.Array:
    """``fn`` on the edges ``where`` marks only: ``fn(ids i32[K]) -> [K]`` (``ids`` padded with
    ``len(where)``, whose values are dropped) runs on them gathered :func:`compact_size` at a
    time, in a ``lax`` loop of as many passes as they need; the other edges get ``fill``.
    Jittable. The cost follows the number of marked edges, not the capacity, and there is one
    compiled path whatever their number."""
    ec = where.shape[0]
    k = compact_size(ec)
    if k >= ec:
        ids = jnp.arange(ec, dtype=jnp.int32)
        return jnp.where(where, fn(ids), jnp.asarray(fill, dtype)).astype(dtype)
    rank = jnp.cumsum(where.astype(jnp.int32)) - 1
    n = jnp.sum(where.astype(jnp.int32))

    def body(j, out):
        ids = jnp.nonzero(where & (rank // k == j), size=k, fill_value=ec)[0].astype(jnp.int32)
        return out.at[ids].set(fn(ids).astype(dtype), mode="drop")

    return jax.lax.fori_loop(0, (n + k - 1) // k, body, jnp.full((ec,), fill, dtype))


def flip_edges(mesh: PaddedMesh, topology: MeshTopology, selected: jax.Array) -> PaddedMesh:
    """Flip every selected interior edge at once (jittable; see the module docstring).

    ``selected: bool[Ec]`` must be face-disjoint (no two selected edges share a face; use
    :func:`independent_edge_set`) and should pass :func:`flip_validity`; boundary,
    non-manifold, inconsistently oriented and padded edges are ignored. Vertices and the face
    count are unchanged; call :func:`~prs_jax.mesh.compute_topology` again afterwards.
    """
    fc = mesh.face_capacity
    sel = selected & topology.interior_edge_mask & ~topology.edge_same_direction
    a, b, c, d = quad_vertices(topology)
    f0 = jnp.where(sel, topology.edge_faces[:, 0], fc)
    f1 = jnp.where(sel, topology.edge_faces[:, 1], fc)
    faces = mesh.faces.at[f0].set(jnp.stack([c, d, b], -1), mode="drop")
    faces = faces.at[f1].set(jnp.stack([d, c, a], -1), mode="drop")
    return mesh.replace(faces=faces)


def _validity_at(mesh: PaddedMesh, topology: MeshTopology, e: jax.Array, limits: RemeshLimits):
    """``reason i32[K]`` of :func:`flip_validity` for the edges ``e i32[K]`` (``Ec``: a pad,
    reported ``INACTIVE``)."""
    ec = topology.edge_capacity
    ep = jnp.clip(e, 0, ec - 1)
    a, b = topology.edges[ep, 0], topology.edges[ep, 1]
    c, d = topology.edge_opposite[ep, 0], topology.edge_opposite[ep, 1]
    count = topology.edge_face_count[ep]
    nonmanifold = (count > 2) | topology.edge_same_direction[ep]
    boundary = count < 2
    collapsed = (c == d) | (c == a) | (c == b) | (d == a) | (d == b)
    exists = find_edges(topology.edges, topology.n_edges, c, d) >= 0
    fixed = jnp.concatenate([boundary_vertices(mesh, topology), jnp.zeros((1,), bool)])
    need = jnp.where(fixed, 2, limits.min_valence)
    val = jnp.concatenate([topology.valence, jnp.zeros((1,), jnp.int32)])
    low_valence = (val[a] - 1 < need[a]) | (val[b] - 1 < need[b])
    pv = padded_verts(mesh)
    geom = flip_geometry_reasons(pv[a], pv[b], pv[c], pv[d],
                                 min_area=limits.min_area_rel * mean_face_area(mesh),
                                 limits=limits)
    active = topology.edge_mask[ep] & (e < ec)
    return jnp.select(
        [~active, nonmanifold, boundary, collapsed, exists, low_valence],
        [Reason.INACTIVE, Reason.NONMANIFOLD, Reason.BOUNDARY, Reason.DEGENERATE,
         Reason.EDGE_EXISTS, Reason.VALENCE], geom).astype(jnp.int32)


@functools.partial(jax.jit, static_argnames=("limits",))
def flip_validity(mesh: PaddedMesh, topology: MeshTopology, *,
                  limits: RemeshLimits = RemeshLimits(), where: jax.Array | None = None):
    """Whether each edge may be flipped on its own: ``(ok bool[Ec], reason i32[Ec])`` (jitted).

    Checked in this order (the first failure is the reason): padded edge (``INACTIVE``);
    more than two faces or inconsistent orientation (``NONMANIFOLD``); one face (``BOUNDARY``);
    ``c == d`` or an opposite vertex on the edge (``DEGENERATE``); the new diagonal ``(c, d)``
    already an edge (``EDGE_EXISTS``, via :func:`~prs_jax.mesh.find_edges`); ``a`` or ``b``
    dropping below the minimum valence, 3 inside and 2 on the boundary (``VALENCE``); then the
    geometry of the new faces (:func:`~prs_jax.remesh.invariants.flip_geometry_reasons`:
    ``DEGENERATE``, ``NEEDLE``, ``NORMAL_FLIP``). Simultaneous flips are checked jointly by
    :func:`resolve_simultaneous_flips`.

    ``where bool[Ec]`` (optional) limits the checks to those edges (the stages' proposals,
    usually a few percent of the edges): the rest are reported ``(False, INACTIVE)``. The
    checked edges are gathered by :func:`evaluate_where`, so the cost follows their number.
    """
    ec = topology.edge_capacity
    if where is None:
        reason = _validity_at(mesh, topology, jnp.arange(ec, dtype=jnp.int32), limits)
        return reason == Reason.OK, reason
    reason = evaluate_where(lambda ids: _validity_at(mesh, topology, ids, limits),
                            where & topology.edge_mask, Reason.INACTIVE, jnp.int32)
    return reason == Reason.OK, reason


# --------------------------------------------------------------------------- independent sets
def conflict_lists(topology: MeshTopology, ids: jax.Array, ring: int = 1) -> jax.Array:
    """The conflicts of the edges ``ids i32[K]`` (``Ec`` pads get all pads): ``i32[K, 4]``, the
    4-neighbourhood (edges sharing a face, ``ring=1``), or ``i32[K, 20]``, the 4-neighbourhood
    and the neighbours' 4-neighbourhoods (``ring=2``); ``Ec`` pads. Jittable."""
    if ring not in (1, 2):
        raise ValueError(f"ring must be 1 or 2, got {ring}")
    ec = topology.edge_capacity
    nb_pad = jnp.concatenate([topology.edge_neighbors, jnp.full((1, 4), ec, jnp.int32)], 0)
    first = nb_pad[jnp.clip(ids, 0, ec)]
    if ring == 1:
        return first
    return jnp.concatenate([first, nb_pad[first].reshape(ids.shape[0], 16)], 1)


def second_ring_conflicts(topology: MeshTopology) -> jax.Array:
    """``i32[Ec, 20]``: the 4-neighbourhood and the neighbours' 4-neighbourhoods (``Ec`` pads).

    Two flips whose quads share no edge cannot change each other's face-neighbour terms, so
    with these conflicts the gains of simultaneous flips add up exactly (used by the
    postprocess). May contain the edge itself, which :func:`independent_edge_set` ignores.
    """
    return conflict_lists(topology, jnp.arange(topology.edge_capacity, dtype=jnp.int32), 2)


def _luby_rounds(s: jax.Array, alive0: jax.Array, nbr: jax.Array) -> jax.Array:
    """The parallel greedy of :func:`independent_edge_set` on ``n`` items: priorities ``s f[n]``,
    live items ``alive0 bool[n]``, conflict lists ``nbr i32[n, K]`` (indices ``>= n`` are pads;
    an item listed as its own conflict is ignored). Ties go to the lower index."""
    n = s.shape[0]
    idx = jnp.arange(n, dtype=jnp.int32)
    valid = (nbr < n) & (nbr != idx[:, None])
    nbc = jnp.clip(nbr, 0, n - 1)
    s_nb = s[nbc]
    nb_beats = valid & ((s_nb > s[:, None]) | ((s_nb == s[:, None]) & (nbr < idx[:, None])))

    def cond(state):
        return jnp.any(state[1])

    def body(state):
        selected, alive = state
        picked = alive & ~jnp.any(alive[nbc] & nb_beats, axis=1)
        blocked = jnp.any(picked[nbc] & valid, axis=1)
        return selected | picked, alive & ~picked & ~blocked

    selected, _ = jax.lax.while_loop(cond, body, (jnp.zeros((n,), bool), alive0))
    return selected


def independent_edge_set(score: jax.Array, candidates: jax.Array, topology: MeshTopology, *,
                         conflicts: jax.Array | None = None, ring: int = 1) -> jax.Array:
    """A maximal set of candidate edges, no two of which conflict, highest score first.

    Luby-style parallel greedy inside a ``lax.while_loop``: in each round every live candidate
    that beats all its live conflicting candidates (higher score; equal scores: lower index)
    is picked, and the picked edges and their conflicting candidates leave the pool. Ends when
    the pool is empty (at most one round per candidate; in practice a few). Jittable.

    Only candidates take part, so when they are few (at most :func:`compact_size` of the
    capacity, as in every postprocess iteration: tens to hundreds of a mesh's 10^5 edges) the
    rounds run on the candidates gathered into a compact array, with their conflict lists
    restricted to candidates; otherwise on all edges. Both give the same set (non-candidates
    are never live, so they neither block nor get picked); the compact one costs the
    candidates' count instead of ``Ec x K`` gathers per round (48 -> 10 ms for the 2-ring at
    100k faces, most of it the gather itself).

    Args:
      score: ``f32[Ec]`` priority (non-finite counts as ``-inf``).
      candidates: ``bool[Ec]``.
      topology: gives the conflicts by ``ring``: 1, edges sharing a face
        (``edge_neighbors``); 2, also their neighbours (:func:`second_ring_conflicts`).
      conflicts: optional explicit symmetric ``i32[Ec, K]`` conflict lists (``Ec`` pads);
        ``ring`` is then ignored and the rounds run on all edges.
    Returns:
      ``bool[Ec]``. Every unselected candidate conflicts with a selected edge whose score is at
      least its own.
    """
    ec = score.shape[0]
    s = jnp.where(jnp.isfinite(score), score, -jnp.inf)
    alive0 = candidates & topology.edge_mask
    all_ids = jnp.arange(ec, dtype=jnp.int32)
    if conflicts is not None:
        return _luby_rounds(s, alive0, conflicts)

    def full(_):
        return _luby_rounds(s, alive0, conflict_lists(topology, all_ids, ring))

    k = compact_size(ec)
    if k >= ec:
        return full(None)

    def compact(_):
        ids = jnp.nonzero(alive0, size=k, fill_value=ec)[0].astype(jnp.int32)   # ascending
        local = jnp.full((ec + 1,), k, jnp.int32).at[ids].set(jnp.arange(k, dtype=jnp.int32))
        local = local.at[ec].set(k)                  # pads and non-candidates: the pad index
        nbr = local[conflict_lists(topology, ids, ring)]
        picked = _luby_rounds(s[jnp.clip(ids, 0, ec - 1)], ids < ec, nbr)
        return jnp.zeros((ec,), bool).at[ids].set(picked, mode="drop")

    return jax.lax.cond(jnp.sum(alive0.astype(jnp.int32)) <= k, compact, full, None)


def resolve_simultaneous_flips(mesh: PaddedMesh, topology: MeshTopology, selected: jax.Array,
                               priority: jax.Array, *,
                               limits: RemeshLimits = RemeshLimits()) -> jax.Array:
    """Withdraw face-disjoint flips that are valid alone but not together (jittable).

    Two cases: two flips creating the same new diagonal (the new edge would get four faces:
    the higher-priority flip stays), and a vertex that is an endpoint of several flips falling
    below the minimum valence (the lowest-priority flip at each such vertex is withdrawn,
    repeated to a fixed point in a ``lax.while_loop``). Returns the kept ``bool[Ec]``.
    """
    vc, ec = mesh.vert_capacity, topology.edge_capacity
    a, b, c, d = quad_vertices(topology)
    idx = jnp.arange(ec, dtype=jnp.int32)
    # Priority order: higher ``priority`` first, ties by lower index (non-finite = -inf; + 0.0
    # makes -0.0 equal to 0.0). Computed per vertex with scatter-max / scatter-min pairs instead
    # of a global sort: XLA's CPU sort of a float key with an index operand was most of this
    # function's time, and only flips that share a vertex are ever compared.
    prio = jnp.where(jnp.isfinite(priority), priority, -jnp.inf) + 0.0
    big = jnp.int32(ec)

    def best_at(vertex, mask):
        """bool[Ec]: masked edges that come first, in priority order, among the masked edges
        with the same ``vertex`` (an i32[Ec] slot, ``vc`` for none)."""
        slot = jnp.where(mask, vertex, vc + 1)
        top = jnp.full((vc + 2,), -jnp.inf, prio.dtype).at[slot].max(prio, mode="drop")
        tie = mask & (prio == top[slot])
        first = jnp.full((vc + 2,), big, jnp.int32).at[jnp.where(tie, vertex, vc + 1)].min(idx, mode="drop")
        return tie & (idx == first[slot])

    # 1. duplicate new diagonals: of the flips creating the same edge (lo, hi), the first in
    # priority order stays. Rounds per lo vertex: its first remaining flip stays, and every
    # remaining flip with the same hi is dropped; no later round can meet an earlier key.
    key_lo = jnp.minimum(c, d)
    key_hi = jnp.maximum(c, d)

    def dup_cond(state):
        return jnp.any(state[0])

    def dup_body(state):
        remaining, dup = state
        win = best_at(key_lo, remaining)
        win_hi = jnp.full((vc + 2,), -1, jnp.int32).at[jnp.where(win, key_lo, vc + 1)].set(
            key_hi, mode="drop")
        same = remaining & ~win & (win_hi[jnp.where(remaining, key_lo, vc + 1)] == key_hi)
        return remaining & ~win & ~same, dup | same

    _, dup = jax.lax.while_loop(dup_cond, dup_body, (selected, jnp.zeros((ec,), bool)))
    selected = selected & ~dup
    # 2. joint valence
    fixed = boundary_vertices(mesh, topology)
    need = jnp.concatenate([jnp.where(fixed, 2, limits.min_valence), jnp.zeros((1,), jnp.int32)])
    valence = topology.valence

    def bad_vertices(sel):
        one = sel.astype(jnp.int32)
        new = (valence.at[a].add(-one, mode="drop").at[b].add(-one, mode="drop")
               .at[c].add(one, mode="drop").at[d].add(one, mode="drop"))
        new = jnp.concatenate([new, jnp.zeros((1,), jnp.int32)])
        return new < need                                           # [Vc + 1]; pad False

    def violating(sel):
        bad = bad_vertices(sel)
        return sel & (bad[a] | bad[b]), bad

    def cond(sel):
        return jnp.any(violating(sel)[0])

    def worst_at(sel):
        """bool[Ec]: per vertex, the selected flip with ``a`` or ``b`` there that comes last in
        priority order (lowest priority, ties: higher index); True at a and at b separately."""
        ends = jnp.stack([a, b], 1)                                  # [Ec, 2]
        slot = jnp.where(sel[:, None], ends, vc + 1)
        low = jnp.full((vc + 2,), jnp.inf, prio.dtype).at[slot].min(
            jnp.broadcast_to(prio[:, None], slot.shape), mode="drop")
        tie = sel[:, None] & (prio[:, None] == low[slot])
        last = jnp.full((vc + 2,), -1, jnp.int32).at[jnp.where(tie, ends, vc + 1)].max(
            jnp.broadcast_to(idx[:, None], slot.shape), mode="drop")
        return tie & (idx[:, None] == last[slot])                    # [Ec, 2]

    def body(sel):
        _, bad = violating(sel)
        worst = worst_at(sel)
        drop = sel & ((bad[a] & worst[:, 0]) | (bad[b] & worst[:, 1]))
        return sel & ~drop

    return jax.lax.while_loop(cond, body, selected)


def carry_edge_values(old: MeshTopology, new: MeshTopology, values: jax.Array, fill):
    """Per-edge ``values`` of ``old`` moved onto the edges of ``new`` by vertex pair (jittable);
    edges that did not exist before get ``fill``."""
    idx = find_edges(old.edges, old.n_edges, new.edges[:, 0], new.edges[:, 1])
    got = jnp.take(values, jnp.clip(idx, 0, values.shape[0] - 1), axis=0)
    keep = (idx >= 0) & new.edge_mask
    return jnp.where(keep.reshape(keep.shape + (1,) * (values.ndim - 1)), got,
                     jnp.asarray(fill, values.dtype))


def _flipped_topology(topology: MeshTopology, new_mesh: PaddedMesh, sel: jax.Array) -> MeshTopology:
    """The topology of ``new_mesh`` after the flips ``sel``: :func:`_merged_core` where it
    applies, the sort where it does not (what :func:`after_flips` computes, on its own: tests
    and ``experiments/bench_edit_step.py`` call it)."""
    merged, ok, _ = _merged_core(topology, new_mesh, sel)
    core = jax.lax.cond(ok, lambda _: merged, lambda _: sorted_topology_core(new_mesh), None)
    return finish_topology(new_mesh, core)


def _core_of(topology: MeshTopology) -> tuple:
    """The core arrays of ``topology`` (:func:`~prs_jax.mesh.topology.finish_topology`)."""
    return (topology.edges, topology.n_edges, topology.edge_faces, topology.edge_corner, topology.face_edges,
            topology.edge_face_count, topology.edge_same_direction)


def _merged_core(topology: MeshTopology, new_mesh: PaddedMesh, sel: jax.Array):
    """``(core, ok, new_id)``: the core arrays (:func:`~prs_jax.mesh.topology.finish_topology`) of the
    topology of ``new_mesh`` = :func:`flip_edges` of ``sel`` on the mesh of ``topology``,
    updated instead of recomputed, for a few flips (at most :func:`compact_size`) on a mesh whose
    edges all have at most two faces, run consistently (jittable; :func:`after_flips` checks
    those conditions and otherwise sorts).

    The flips replace each edge ``(a, b)`` by its diagonal ``(c, d)``, so the sorted edge list
    changes by a merge, not a sort: a kept edge moves down by the flipped edges before it and up
    by the new diagonals before it (an insertion count: a histogram of the diagonals' insertion
    points and a cumulative sum); each diagonal lands at its rank among the diagonals plus the
    kept edges before it (a binary search over the old edges). Faces keep their slots, so
    ``face_edges`` is the old one renumbered, with the two faces of each flip rewritten (their
    corners are known: ``f0 <- (c, d, b)``, ``f1 <- (d, c, a)``), and the rest follows from
    ``face_edges`` by scatters (:func:`~prs_jax.mesh.topology.face_edges_topology_core`). At 100k
    faces this is 3 sorts of 4e5 half-edges fewer per flip iteration. A diagonal that equals a
    kept edge or another diagonal (flips that :func:`flip_validity` and
    :func:`resolve_simultaneous_flips` refuse) gives ``ok`` False, and the caller sorts
    (:func:`~prs_jax.mesh.topology.sorted_topology_core`); the merge is then garbage. The
    caller picks a core with ``lax.cond`` and finishes it once, so the loop's program holds one
    copy of the sort and one of the finish. ``new_id i32[Ec]``: where each old edge went (a
    flipped edge: to its diagonal), which carries per-edge values without a search
    (:func:`_carry_by_id`)."""
    ec, vc = topology.edge_capacity, new_mesh.vert_capacity
    k = compact_size(ec)
    n = topology.n_edges
    ids = jnp.nonzero(sel, size=k, fill_value=ec)[0].astype(jnp.int32)     # ascending old ids
    real = ids < ec
    idc = jnp.clip(ids, 0, ec - 1)
    c, d = topology.edge_opposite[idc, 0], topology.edge_opposite[idc, 1]
    dlo = jnp.where(real, jnp.minimum(c, d), vc)
    dhi = jnp.where(real, jnp.maximum(c, d), vc)
    order = lexsort_pairs(dlo, dhi, vc)                                     # diagonals sorted
    rank = jnp.zeros((k,), jnp.int32).at[order].set(jnp.arange(k, dtype=jnp.int32))
    slo, shi = dlo[order], dhi[order]
    q = lower_bound_pairs(topology.edges, n, dlo, dhi)                      # old edges before each
    qc = jnp.clip(q, 0, ec - 1)
    removed = sel.astype(jnp.int32)
    removed_before = jnp.concatenate([jnp.zeros((1,), jnp.int32), jnp.cumsum(removed)])   # [Ec + 1]
    hits_kept = real & (q < n) & (topology.edges[qc, 0] == dlo) & (topology.edges[qc, 1] == dhi) & ~sel[qc]
    twins = jnp.any((slo[1:] < vc) & (slo[1:] == slo[:-1]) & (shi[1:] == shi[:-1]))

    def merge():
        e = jnp.arange(ec, dtype=jnp.int32)
        # diagonals before each old position: those inserted at or before it
        inserted = jnp.zeros((ec + 1,), jnp.int32).at[jnp.where(real, q, ec)].add(1)
        before = jnp.cumsum(inserted)[:ec]
        new_id = jnp.where(e < n, e - removed_before[:ec] + before, e)
        diag_id = rank + q - removed_before[q]              # q <= n <= Ec
        new_id = new_id.at[ids].set(diag_id, mode="drop")
        key = topology.edges.at[ids].set(jnp.stack([dlo, dhi], -1), mode="drop")
        edges = jnp.full((ec, 2), vc, jnp.int32).at[new_id].set(key)
        id_map = jnp.concatenate([new_id, jnp.full((1,), ec, jnp.int32)])
        face_edges = id_map[topology.face_edges]
        nb = id_map[topology.edge_neighbors[idc]]          # sides (b c), (c a), (a d), (d b)
        dg = id_map[ids]
        fc = new_mesh.face_capacity
        f0 = jnp.where(real, topology.edge_faces[idc, 0], fc)
        f1 = jnp.where(real, topology.edge_faces[idc, 1], fc)
        face_edges = face_edges.at[f0].set(jnp.stack([dg, nb[:, 3], nb[:, 0]], -1), mode="drop")
        face_edges = face_edges.at[f1].set(jnp.stack([dg, nb[:, 1], nb[:, 2]], -1), mode="drop")
        return face_edges_topology_core(new_mesh, edges, n, face_edges), new_id

    core, new_id = merge()
    return core, ~(jnp.any(hits_kept) | twins), new_id


def _carry_by_id(topology: MeshTopology, sel: jax.Array, new_id: jax.Array, values: jax.Array, fill):
    """:func:`carry_edge_values` after a merge (:func:`_merged_core` with ``ok``): every kept
    edge keeps its vertex pair and goes to ``new_id``, every diagonal is a pair that did not
    exist (fill), so the values move by one scatter instead of a binary search per edge (24 ->
    about 1 ms at 100k faces)."""
    ec = values.shape[0]
    kept = topology.edge_mask & ~sel
    out = jnp.full(values.shape, jnp.asarray(fill, values.dtype), values.dtype)
    return out.at[jnp.where(kept, new_id, ec)].set(values, mode="drop")


def after_flips(topology: MeshTopology, new_mesh: PaddedMesh, flipped: jax.Array,
                values: jax.Array, fill):
    """``(topology of new_mesh, values carried to it by vertex pair)`` after the flips ``flipped``
    made ``new_mesh`` from the mesh of ``topology`` (jittable). When nothing was flipped (the last iteration of
    every loop), the topology is ``topology`` itself and the values stay where they are, so the
    topology sort and the carry's binary searches are skipped (``lax.cond``): the same result
    as recomputing both. When a few edges were flipped (at most :func:`compact_size`, as in
    every postprocess iteration and the later iterations of a flip set) on a mesh without
    non-manifold or inconsistently oriented edges, the topology is updated by the merge of
    :func:`_merged_core` (the same arrays as :func:`compute_topology`, without its sort) and the
    values move by its id map (:func:`_carry_by_id`); otherwise the half-edges are sorted and
    the values found by vertex pair (:func:`carry_edge_values`)."""
    sel = flipped & topology.interior_edge_mask & ~topology.edge_same_direction  # what flip_edges flips
    bad_edges = jnp.any(topology.edge_mask & ((topology.edge_face_count > 2) | topology.edge_same_direction))
    overflow = (topology.error & ERROR_EDGE_OVERFLOW) != 0        # edges were dropped
    few = jnp.sum(sel.astype(jnp.int32)) <= compact_size(topology.edge_capacity)
    incremental = few & ~bad_edges & ~overflow

    def recompute(_):
        # one copy of the sort: the merge (only where it can apply) says whether it is needed
        merged, ok, new_id = jax.lax.cond(
            incremental, lambda _: _merged_core(topology, new_mesh, sel),
            lambda _: (_core_of(topology), jnp.bool_(False), jnp.zeros((topology.edge_capacity,), jnp.int32)), None)
        core = jax.lax.cond(ok, lambda _: merged, lambda _: sorted_topology_core(new_mesh), None)
        new_topology = finish_topology(new_mesh, core)
        carried = jax.lax.cond(ok, lambda _: _carry_by_id(topology, sel, new_id, values, fill),
                               lambda _: carry_edge_values(topology, new_topology, values, fill), None)
        return new_topology, carried

    def unchanged(_):
        keep = topology.edge_mask.reshape(topology.edge_mask.shape + (1,) * (values.ndim - 1))
        return topology, jnp.where(keep, values, jnp.asarray(fill, values.dtype))

    return jax.lax.cond(jnp.any(flipped), recompute, unchanged, None)


# ------------------------------------------------------------------------------------ flip sets
def _modified_faces(modified, topology, flipped):
    fc = modified.shape[0]
    f = jnp.where(flipped[:, None], topology.edge_faces, fc)
    return modified.at[f.reshape(-1)].set(True, mode="drop")


@functools.partial(jax.jit, static_argnames=("limits",))
def flip_step(mesh: PaddedMesh, topology: MeshTopology, score: jax.Array,
              modified_faces: jax.Array, threshold, *, limits: RemeshLimits = RemeshLimits()):
    """One iteration of a flip set (jitted).

    Candidates are valid edges with ``score > threshold`` neither of whose faces was modified
    earlier in the set (``modified_faces bool[Fc]``); an independent set of them, highest score
    first, is flipped at once. Returns ``(mesh, topology, score, modified_faces, stats)`` with
    the new topology, the scores carried over by vertex pair (new diagonals get ``-inf``) and
    the faces of the flipped quads marked modified. ``stats`` is a :class:`StageReport`:
    proposed = fresh real edges above the threshold; rejected = proposed and not flipped, by
    reason (``CONFLICT`` when withdrawn for a simultaneous flip); ``extra``: ``stale`` (above
    the threshold, but the quad was modified earlier in the set), ``deferred`` (valid, not
    picked this round: a conflicting edge scored higher).
    """
    f0, f1 = topology.edge_faces[:, 0], topology.edge_faces[:, 1]
    mod = jnp.concatenate([modified_faces, jnp.zeros((1,), bool)])
    stale = mod[f0] | mod[f1]
    s = jnp.where(jnp.isfinite(score), score, -jnp.inf)
    above = topology.edge_mask & (s > threshold)
    proposed = above & ~stale
    # only proposals are candidates, and only their reasons are counted
    ok, reason = flip_validity(mesh, topology, limits=limits, where=proposed)
    candidates = proposed & ok
    picked = independent_edge_set(s, candidates, topology)
    final = resolve_simultaneous_flips(mesh, topology, picked, s, limits=limits)
    new_mesh = flip_edges(mesh, topology, final)
    new_topology, new_score = after_flips(topology, new_mesh, final, s, -jnp.inf)
    why = jnp.where(ok, jnp.where(picked & ~final, Reason.CONFLICT, Reason.OK), reason)
    stats = StageReport(
        proposed=jnp.sum(proposed.astype(jnp.int32)),
        applied=jnp.sum(final.astype(jnp.int32)),
        rejected=count_reasons(why, proposed & ~final & (why != Reason.OK)),
        iterations=jnp.int32(1), seconds=jnp.float32(0),
        extra=dict(stale=jnp.sum((above & stale).astype(jnp.int32)),
                   deferred=jnp.sum((candidates & ~picked).astype(jnp.int32)), sets=jnp.int32(0)))
    return (new_mesh, new_topology, new_score,
            _modified_faces(modified_faces, topology, final), stats)


__all__ = ["ImprovementFn", "quad_vertices", "compact_size", "evaluate_where", "flip_edges", "flip_validity",
           "conflict_lists", "second_ring_conflicts", "independent_edge_set", "resolve_simultaneous_flips",
           "carry_edge_values", "after_flips", "flip_step"]
