"""Jitted, sort-based mesh topology on a :class:`PaddedMesh`.

Everything here is shape-stable and jittable. Unique edges are found by sorting the ``3 Fc``
half-edges by their (min, max) vertex pair (``jnp.lexsort``, so there is no ``Vc**2`` key that
could overflow int32). Edges beyond ``Ec`` set ``ERROR_EDGE_OVERFLOW`` and are dropped; edges with
more than two incident faces set ``ERROR_NONMANIFOLD_EDGE`` (the extra faces are not recorded).

Conventions:
  * ``edges[e] = (lo, hi)`` with ``lo < hi``; real edges first, sorted lexicographically, padded
    rows ``(Vc, Vc)``.
  * ``edge_faces[e] = (f0, f1)``: ``f0`` is the face in which the edge runs ``lo -> hi`` when such a
    face exists (consistently oriented meshes: the "left" face), ``f1`` the other; ``Fc`` marks a
    missing face (boundary edge: ``f1 == Fc``).
  * ``edge_corner[e, s]``: the corner ``i`` of face ``edge_faces[e, s]`` at which the edge starts, i.e.
    the edge is ``(faces[f, i], faces[f, (i+1) % 3])``; ``edge_opposite[e, s] = faces[f, (i+2) % 3]``.
  * ``face_edges[f, i]``: the edge between corners ``i`` and ``i+1``.
  * ``edge_neighbors[e] = (a, b, c, d)``: MeshCNN's 4-neighbourhood, the two other edges of ``f0``
    then of ``f1``, each pair in counter-clockwise order starting after the edge; ``Ec`` marks a
    missing neighbour.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from prs_jax.mesh.padded import ERROR_EDGE_OVERFLOW, ERROR_NONMANIFOLD_EDGE, PaddedMesh
from prs_jax.runtime import exported_jit, register_pytree_class


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class MeshTopology:
    """Connectivity of a :class:`PaddedMesh` (pytree). See the module docstring for conventions.

    Attributes:
      edges: ``i32[Ec, 2]``.  n_edges: ``i32[]``.
      edge_faces: ``i32[Ec, 2]``.  edge_corner: ``i32[Ec, 2]``.  edge_opposite: ``i32[Ec, 2]``.
      face_edges: ``i32[Fc, 3]``.  edge_neighbors: ``i32[Ec, 4]``.
      edge_face_count: ``i32[Ec]`` number of incident faces (may exceed 2 on bad input).
      edge_same_direction: ``bool[Ec]`` two incident faces traverse the edge the same way
        (inconsistent orientation).
      valence: ``i32[Vc]`` number of edges at each vertex.
      error: ``i32[]`` bitfield (mesh error ORed with topology errors).
    """

    edges: jax.Array
    n_edges: jax.Array
    edge_faces: jax.Array
    edge_corner: jax.Array
    edge_opposite: jax.Array
    face_edges: jax.Array
    edge_neighbors: jax.Array
    edge_face_count: jax.Array
    edge_same_direction: jax.Array
    valence: jax.Array
    error: jax.Array

    @property
    def edge_capacity(self) -> int:
        return self.edges.shape[0]

    @property
    def edge_mask(self) -> jax.Array:
        """``bool[Ec]``: True for real edges."""
        return jnp.arange(self.edge_capacity) < self.n_edges

    @property
    def boundary_edge_mask(self) -> jax.Array:
        """``bool[Ec]``: real edges with exactly one incident face."""
        return self.edge_mask & (self.edge_face_count == 1)

    @property
    def interior_edge_mask(self) -> jax.Array:
        """``bool[Ec]``: real edges with exactly two incident faces."""
        return self.edge_mask & (self.edge_face_count == 2)


register_pytree_class(MeshTopology, "MeshTopology")   # exported programs rebuild it (runtime.exported_jit)


def _half_edges(mesh: PaddedMesh):
    faces = mesh.faces
    fc = faces.shape[0]
    src = faces.reshape(-1)                                  # [3Fc] corner i of face f
    dst = jnp.roll(faces, -1, axis=1).reshape(-1)            # corner i+1
    face_id = jnp.repeat(jnp.arange(fc, dtype=jnp.int32), 3)
    corner = jnp.tile(jnp.arange(3, dtype=jnp.int32), fc)
    # Collapsed corners (a face repeating a vertex) make no edge; the invariant checker flags them.
    valid = jnp.repeat(mesh.face_mask, 3) & (src != dst)
    return src, dst, face_id, corner, valid


# Below this many elements the comparator sort is fast enough and the radix passes' fixed
# costs dominate (measured on a 2-core CPU: break-even near 30k half-edges).
RADIX_MIN_SIZE = 1 << 16


def stable_argsort_small(keys: jax.Array, max_key: int) -> jax.Array:
    """``jnp.argsort(keys, stable=True)`` for 1-D non-negative int keys ``<= max_key``, as one
    single-operand int32 sort of ``key << bits(n) | index``. XLA's CPU sort with an index
    operand goes through a comparator and is about 7x slower (MeshCNN pooling and the topology
    sort spent most of their time there). Falls back to ``jnp.argsort`` when the packed key
    does not fit 31 bits."""
    n = keys.shape[0]
    bits_n = max(int(n - 1).bit_length(), 1)
    if (int(max_key) + 1) << bits_n > 2**31:
        return jnp.argsort(keys, stable=True)
    packed = jnp.sort((keys.astype(jnp.int32) << bits_n) | jnp.arange(n, dtype=jnp.int32))
    return packed & ((1 << bits_n) - 1)


def lexsort_pairs(lo: jax.Array, hi: jax.Array, max_value: int) -> jax.Array:
    """``jnp.lexsort((hi, lo))`` (stable: ties keep index order) of non-negative int pairs
    ``<= max_value``, by a least-significant-digit radix sort made of single-operand int32
    sorts (:func:`stable_argsort_small` of one digit of the (lo, hi) key per pass). Falls back
    to ``jnp.lexsort`` when the positions leave too few bits for a digit."""
    n = lo.shape[0]
    bits_v = max(int(max_value).bit_length(), 1)
    bits_n = max(int(n - 1).bit_length(), 1)
    width = 31 - bits_n
    passes = -(-2 * bits_v // max(width, 1))
    if n < RADIX_MIN_SIZE or width < 4 or passes > 8:
        return jnp.lexsort((hi, lo))
    lo = lo.astype(jnp.int32)
    hi = hi.astype(jnp.int32)
    order = jnp.arange(n, dtype=jnp.int32)

    def digit(a, b, start, w):
        # bits [start, start + w) of the 2*bits_v-bit key (a << bits_v) | b
        out = jnp.zeros_like(a)
        if start < bits_v:                                # low part of the digit, from b
            nb = min(w, bits_v - start)
            out = (b >> start) & ((1 << nb) - 1)
        if start + w > bits_v:                            # high part, from a
            a_from = max(start - bits_v, 0)
            na = start + w - max(start, bits_v)
            out = out | (((a >> a_from) & ((1 << na) - 1)) << (max(start, bits_v) - start))
        return out

    for p in range(passes):
        start = p * width
        w = min(width, 2 * bits_v - start)
        # one stable pass: order by this digit, ties keep the order of the previous passes
        order = order[stable_argsort_small(digit(lo[order], hi[order], start, w), (1 << w) - 1)]
    return order


def finish_topology(mesh: PaddedMesh, core: tuple) -> MeshTopology:
    """The :class:`MeshTopology` from its core arrays ``core = (edges, n_edges_total,
    edge_faces, edge_corner, face_edges, count, same_direction)`` (:func:`sorted_topology_core`
    or :func:`face_edges_topology_core`): the arrays that follow from them (opposite vertices,
    MeshCNN neighbours, valence, error bits). ``n_edges_total`` may exceed the capacity
    (overflow). A caller that picks one of two cores with ``lax.cond`` calls this once after it,
    so its program holds one copy of these gathers and scatters."""
    edges, n_edges_total, edge_faces, edge_corner, face_edges, count, same_direction = core
    vc, fc, ec = mesh.vert_capacity, mesh.face_capacity, edges.shape[0]
    faces_fill = jnp.concatenate([mesh.faces, jnp.full((1, 3), vc, jnp.int32)], 0)
    face_edges_fill = jnp.concatenate([face_edges, jnp.full((1, 3), ec, jnp.int32)], 0)
    has_face = edge_faces < fc
    edge_opposite = jnp.where(has_face, faces_fill[edge_faces, (edge_corner + 2) % 3], vc)
    n1 = jnp.where(has_face, face_edges_fill[edge_faces, (edge_corner + 1) % 3], ec)   # [Ec, 2]
    n2 = jnp.where(has_face, face_edges_fill[edge_faces, (edge_corner + 2) % 3], ec)
    edge_neighbors = jnp.stack([n1[:, 0], n2[:, 0], n1[:, 1], n2[:, 1]], -1)

    emask = jnp.arange(ec) < n_edges_total
    valence = (jnp.zeros((vc,), jnp.int32)
               .at[edges[:, 0]].add(emask.astype(jnp.int32), mode="drop")
               .at[edges[:, 1]].add(emask.astype(jnp.int32), mode="drop"))

    error = mesh.error
    error = error | jnp.where(n_edges_total > ec, ERROR_EDGE_OVERFLOW, 0)
    error = error | jnp.where(jnp.any(emask & (count > 2)), ERROR_NONMANIFOLD_EDGE, 0)
    return MeshTopology(edges=edges, n_edges=jnp.minimum(n_edges_total, ec).astype(jnp.int32),
                        edge_faces=edge_faces, edge_corner=edge_corner,
                        edge_opposite=edge_opposite, face_edges=face_edges,
                        edge_neighbors=edge_neighbors, edge_face_count=count,
                        edge_same_direction=same_direction, valence=valence,
                        error=error.astype(jnp.int32))


def compute_topology(mesh: PaddedMesh) -> MeshTopology:
    """Unique edges, edge->faces, face->edges, MeshCNN neighbourhoods and valence (jittable).

    Cost: one sort of ``3 Fc`` half-edges plus scatters; no Python loops.
    """
    return finish_topology(mesh, sorted_topology_core(mesh))


def sorted_topology_core(mesh: PaddedMesh) -> tuple:
    """The core arrays of :func:`compute_topology` (what :func:`finish_topology` completes):
    ``(edges, n_edges_total, edge_faces, edge_corner, face_edges, count, same_direction)``, from
    the sort of the half-edges. Jittable."""
    vc, fc, ec = mesh.vert_capacity, mesh.face_capacity, mesh.edge_capacity
    if ec <= 0:
        raise ValueError("PaddedMesh.edge_capacity must be positive; build meshes with allocate()")
    src, dst, face_id, corner, valid = _half_edges(mesh)
    lo = jnp.where(valid, jnp.minimum(src, dst), vc)
    hi = jnp.where(valid, jnp.maximum(src, dst), vc)
    # Sort by (lo, hi); ties keep face order (lexsort is stable), which makes ranks deterministic.
    order = lexsort_pairs(lo, hi, vc)
    slo, shi, svalid = lo[order], hi[order], valid[order]
    new_group = jnp.concatenate([jnp.ones((1,), bool),
                                 (slo[1:] != slo[:-1]) | (shi[1:] != shi[:-1])])
    is_start = new_group & svalid
    sedge = jnp.cumsum(is_start.astype(jnp.int32)) - 1       # edge id of each sorted half-edge
    n_edges_total = jnp.sum(is_start.astype(jnp.int32))
    n = 3 * fc
    pos = jnp.arange(n, dtype=jnp.int32)
    group_start = jax.lax.cummax(jnp.where(new_group, pos, 0), axis=0)
    rank = pos - group_start                                  # position inside its edge group
    sedge = jnp.where(svalid & (sedge < ec), sedge, ec)      # ec == dropped (overflow/padding)

    edges = jnp.full((ec, 2), vc, jnp.int32)
    edges = edges.at[sedge].set(jnp.stack([slo, shi], -1), mode="drop")

    count = jnp.zeros((ec,), jnp.int32).at[sedge].add(1, mode="drop")

    sface, scorner, ssrc = face_id[order], corner[order], src[order]
    forward = ssrc == slo                                     # half-edge runs lo -> hi
    slot_ok = svalid & (rank < 2)
    slot_index = jnp.where(slot_ok, sedge, ec)
    raw_faces = jnp.full((ec, 2), fc, jnp.int32).at[slot_index, rank].set(sface, mode="drop")
    raw_corner = jnp.zeros((ec, 2), jnp.int32).at[slot_index, rank].set(scorner, mode="drop")
    raw_fwd = jnp.zeros((ec, 2), bool).at[slot_index, rank].set(forward, mode="drop")
    # Put the lo->hi face in slot 0 when the slot-0 face runs hi->lo.
    swap = (~raw_fwd[:, 0]) & (raw_faces[:, 1] < fc) & raw_fwd[:, 1]
    edge_faces = jnp.where(swap[:, None], raw_faces[:, ::-1], raw_faces)
    edge_corner = jnp.where(swap[:, None], raw_corner[:, ::-1], raw_corner)
    fwd = jnp.where(swap[:, None], raw_fwd[:, ::-1], raw_fwd)
    same_direction = (count >= 2) & (fwd[:, 0] == fwd[:, 1])

    # face_edges: scatter each half-edge's edge id back to its (face, corner).
    face_edges = jnp.full((fc, 3), ec, jnp.int32)
    face_edges = face_edges.at[sface, scorner].set(jnp.where(svalid, sedge, ec), mode="drop")
    return edges, n_edges_total, edge_faces, edge_corner, face_edges, count, same_direction


compute_topology_jit = exported_jit(compute_topology)
"""The jitted :func:`compute_topology` that host code shares: one wrapper, so one trace and one
compilation per mesh capacity for the whole process (a ``jax.jit(...)`` per call site, or per
call, traces again)."""


def topology_arrays(faces, n_faces, vert_capacity: int, edge_capacity: int, error=0) -> tuple:
    """:func:`compute_topology` in numpy: the :class:`MeshTopology` fields, in order, as host
    arrays, of padded ``faces i32[Fc, 3]`` (the first ``n_faces`` real, the sentinel
    ``vert_capacity`` in the rest) with the mesh's ``error`` bits. :func:`host_topology` puts
    them on the device. One mesh of :func:`topology_arrays_batch`."""
    out = topology_arrays_batch(np.asarray(faces, np.int32)[None], np.asarray([n_faces]), vert_capacity,
                                edge_capacity, np.asarray([error]))
    return tuple(x[0] for x in out)


def topology_arrays_batch(faces, n_faces, vert_capacity: int, edge_capacity: int, error=0) -> tuple:
    """:func:`topology_arrays` of a batch of padded meshes at one capacity (``faces i32[P, Fc, 3]``,
    ``n_faces int[P]``, ``error int[P]`` or one for all): each field stacked over the meshes,
    each mesh's rows exactly what it gives alone. The patch inputs
    (:mod:`prs_jax.patches.inputs`) compute every patch's topology in one call: per patch, the
    hundred numpy calls cost more than the work in them. Every step is row-wise along the
    meshes (a stable sort per row, scatters at flat indices ``mesh * capacity + slot``)."""
    faces = np.asarray(faces, np.int32)
    p, fc = faces.shape[0], faces.shape[1]
    ec, vc = int(edge_capacity), int(vert_capacity)
    if ec <= 0:
        raise ValueError("PaddedMesh.edge_capacity must be positive; build meshes with allocate()")
    i32 = np.int32
    n_faces = np.asarray(n_faces, np.int64).reshape(-1)
    mesh_error = np.broadcast_to(np.asarray(error, np.int64), (p,))
    src = faces.reshape(p, -1)
    dst = np.roll(faces, -1, axis=2).reshape(p, -1)
    face_id = np.repeat(np.arange(fc, dtype=i32), 3)
    corner = np.tile(np.arange(3, dtype=i32), fc)
    valid = np.repeat(np.arange(fc)[None] < n_faces[:, None], 3, axis=1) & (src != dst)
    lo = np.where(valid, np.minimum(src, dst), vc).astype(i32)
    hi = np.where(valid, np.maximum(src, dst), vc).astype(i32)
    # stable, as lexsort_pairs: one int64 key per half-edge, the order of lexsort((hi, lo)) in
    # 0.6 of its time (0.8 s of 1.4 s at 1M faces)
    order = np.argsort(lo.astype(np.int64) * (vc + 1) + hi, axis=1, kind="stable")
    if p > 1:                                              # as flat indices (np.take flattens)
        order += (np.arange(p) * (3 * fc))[:, None]
    slo, shi, svalid = np.take(lo, order), np.take(hi, order), np.take(valid, order)
    new_group = np.concatenate([np.ones((p, 1), bool), (slo[:, 1:] != slo[:, :-1]) | (shi[:, 1:] != shi[:, :-1])], 1)
    is_start = new_group & svalid
    sedge = np.cumsum(is_start, axis=1, dtype=i32) - 1
    n_edges_total = is_start.sum(1)
    pos = np.arange(3 * fc, dtype=i32)
    rank = pos - np.maximum.accumulate(np.where(new_group, pos, 0), axis=1)
    keep = svalid & (sedge < ec)                           # the rest is dropped (overflow, padding)
    mesh_of = np.broadcast_to(np.arange(p)[:, None], keep.shape)
    flat_edge = (mesh_of * ec + sedge)[keep]               # (mesh, edge) slots of the kept half-edges

    edges = np.full((p * ec, 2), vc, i32)
    edges[flat_edge] = np.stack([slo[keep], shi[keep]], -1)
    count = np.bincount(flat_edge, minlength=p * ec).astype(i32).reshape(p, ec)

    local = order % (3 * fc) if p > 1 else order           # each half-edge's place in its mesh
    sface, scorner = np.take(face_id, local), np.take(corner, local)
    forward = np.take(src, order) == slo
    slot = keep & (rank < 2)
    at = ((mesh_of * ec + sedge) * 2 + rank)[slot]        # (mesh, edge, rank) slots
    raw_faces = np.full(p * ec * 2, fc, i32)
    raw_faces[at] = sface[slot]
    raw_corner = np.zeros(p * ec * 2, i32)
    raw_corner[at] = scorner[slot]
    raw_fwd = np.zeros(p * ec * 2, bool)
    raw_fwd[at] = forward[slot]
    raw_faces, raw_corner, raw_fwd = (x.reshape(p, ec, 2) for x in (raw_faces, raw_corner, raw_fwd))
    swap = (~raw_fwd[..., 0]) & (raw_faces[..., 1] < fc) & raw_fwd[..., 1]
    edge_faces = np.where(swap[..., None], raw_faces[..., ::-1], raw_faces)
    edge_corner = np.where(swap[..., None], raw_corner[..., ::-1], raw_corner)
    fwd = np.where(swap[..., None], raw_fwd[..., ::-1], raw_fwd)
    same_direction = (count >= 2) & (fwd[..., 0] == fwd[..., 1])
    edges = edges.reshape(p, ec, 2)

    face_edges = np.full(p * fc * 3, ec, i32)
    face_edges[((mesh_of * fc + sface) * 3 + scorner).ravel()] = np.where(keep, sedge, ec).ravel()
    face_edges = face_edges.reshape(p, fc, 3)

    # finish_topology
    faces_fill = np.concatenate([faces, np.full((p, 1, 3), vc, i32)], 1)
    face_edges_fill = np.concatenate([face_edges, np.full((p, 1, 3), ec, i32)], 1)
    has_face = edge_faces < fc
    # (face, corner) lookups as flat takes: [face, corner] advanced indexing costs several times more
    base = (np.arange(p) * (fc + 1) * 3)[:, None, None]
    next_corner = base + edge_faces * 3 + (edge_corner + 1) % 3
    prev_corner = base + edge_faces * 3 + (edge_corner + 2) % 3
    edge_opposite = np.where(has_face, np.take(faces_fill, prev_corner), vc).astype(i32)
    n1 = np.where(has_face, np.take(face_edges_fill, next_corner), ec)
    n2 = np.where(has_face, np.take(face_edges_fill, prev_corner), ec)
    edge_neighbors = np.stack([n1[..., 0], n2[..., 0], n1[..., 1], n2[..., 1]], -1).astype(i32)
    emask = np.arange(ec)[None] < n_edges_total[:, None]
    ends = np.where(emask[..., None] & (edges < vc), edges.astype(np.int64) + (np.arange(p) * vc)[:, None, None], -1)
    ends = ends[ends >= 0]
    valence = np.bincount(ends, minlength=p * vc).astype(i32).reshape(p, vc)
    err = mesh_error | np.where(n_edges_total > ec, ERROR_EDGE_OVERFLOW, 0) \
        | np.where(np.any(emask & (count > 2), axis=1), ERROR_NONMANIFOLD_EDGE, 0)
    return (edges, np.minimum(n_edges_total, ec).astype(i32), edge_faces.astype(i32), edge_corner.astype(i32),
            edge_opposite, face_edges, edge_neighbors, count, same_direction, valence, err.astype(i32))


def host_topology(mesh: PaddedMesh) -> MeshTopology:
    """:func:`compute_topology` of a concrete ``mesh``, computed with numpy on the host: array for
    array the same result (tests/mesh/test_topology.py compares them, overflow and non-manifold
    input included), placed on the device with ``jax.device_put``.

    Host code (the pipeline's stages, the warm-up) calls this instead of
    :data:`compute_topology_jit`: the half-edge sort and its scatters are ~0.1 s of numpy at 100k
    faces, while the jitted program cost 1.5 s of XLA compilation on a first call and its trace,
    lowering and cache load on every later process (experiments/results/bench_remesh_cli_1d92a5e.md).
    Not jittable (it reads the arrays); inside a jitted function use :func:`compute_topology`."""
    arrays = topology_arrays(mesh.faces, mesh.n_faces, mesh.vert_capacity, mesh.edge_capacity, mesh.error)
    # one device_put of the tuple (jnp.asarray would compile a small program per array)
    return MeshTopology(*jax.device_put(arrays))


def lower_bound_pairs(edges: jax.Array, n_edges: jax.Array, lo: jax.Array, hi: jax.Array) -> jax.Array:
    """``i32[...]``: how many of the first ``n_edges`` rows of the lexicographically sorted
    ``edges i32[Ec, 2]`` are less than ``(lo, hi)`` (``lo <= hi``), i.e. where the pair sits or
    would be inserted. A branch-free binary search (``ceil(log2 Ec) + 1`` steps), vectorised
    over any shape of ``lo, hi``; jittable."""
    ec = edges.shape[0]
    steps = max(1, int(ec).bit_length() + 1)
    left = jnp.zeros(lo.shape, jnp.int32)
    right = jnp.broadcast_to(n_edges.astype(jnp.int32), lo.shape)   # search [left, right)

    def body(_, state):
        left, right = state
        mid = (left + right) // 2
        midc = jnp.clip(mid, 0, ec - 1)
        elo, ehi = edges[midc, 0], edges[midc, 1]
        less = (elo < lo) | ((elo == lo) & (ehi < hi))
        active = left < right
        left = jnp.where(active & less, mid + 1, left)
        right = jnp.where(active & ~less, mid, right)
        return left, right

    left, _ = jax.lax.fori_loop(0, steps, body, (left, right))
    return left


def find_edges(edges: jax.Array, n_edges: jax.Array, u: jax.Array, v: jax.Array) -> jax.Array:
    """Index of edge ``(u, v)`` (either order) in the sorted ``edges``, or ``-1`` if absent.

    Jittable and vectorised over any shape of ``u, v``: a branch-free binary search over the
    lexicographically sorted real edges (:func:`lower_bound_pairs`), so it can be used inside
    flip checks ("does the new diagonal already exist?").

    Args:
      edges: ``i32[Ec, 2]`` sorted as produced by :func:`compute_topology`.
      n_edges: ``i32[]`` number of real edges.
      u, v: ``i32[...]`` query endpoints.
    Returns:
      ``i32[...]`` edge index or -1.
    """
    ec = edges.shape[0]
    lo = jnp.minimum(u, v)
    hi = jnp.maximum(u, v)
    left = lower_bound_pairs(edges, n_edges, lo, hi)
    idx = jnp.clip(left, 0, ec - 1)
    found = (left < n_edges) & (edges[idx, 0] == lo) & (edges[idx, 1] == hi)
    return jnp.where(found, idx, -1).astype(jnp.int32)


def face_edges_topology_core(mesh: PaddedMesh, edges: jax.Array, n_edges: jax.Array,
                             face_edges: jax.Array) -> tuple:
    """The core arrays (:func:`finish_topology`) of ``mesh`` given its sorted ``edges``
    (``n_edges`` real) and ``face_edges``, without the half-edge sort (jittable): what
    :func:`sorted_topology_core` returns
    when no edge has more than two faces or two faces running it the same way (each interior
    edge then has its ``lo -> hi`` face in slot 0, a boundary edge its one face). Callers check
    that condition (:func:`prs_jax.remesh.flip.after_flips` keeps to it)."""
    fc, ec = mesh.face_capacity, edges.shape[0]
    src, dst, face_id, corner, valid = _half_edges(mesh)
    eid = jnp.where(valid, face_edges.reshape(-1), ec)        # face_edges holds Ec where none
    count = jnp.zeros((ec,), jnp.int32).at[eid].add(1, mode="drop")
    count_pad = jnp.concatenate([count, jnp.zeros((1,), jnp.int32)])
    forward = src < dst                                       # the half-edge runs lo -> hi
    slot = jnp.where(forward | (count_pad[eid] == 1), 0, 1)
    edge_faces = jnp.full((ec, 2), fc, jnp.int32).at[eid, slot].set(face_id, mode="drop")
    edge_corner = jnp.zeros((ec, 2), jnp.int32).at[eid, slot].set(corner, mode="drop")
    fwd = jnp.zeros((ec, 2), bool).at[eid, slot].set(forward, mode="drop")
    same_direction = (count >= 2) & (fwd[:, 0] == fwd[:, 1])
    return edges, n_edges, edge_faces, edge_corner, face_edges, count, same_direction


def edge_exists(topology: MeshTopology, u: jax.Array, v: jax.Array) -> jax.Array:
    """``bool[...]``: whether the undirected edge ``(u, v)`` is in the mesh (jittable)."""
    return find_edges(topology.edges, topology.n_edges, u, v) >= 0


def connected_components(mesh: PaddedMesh, topology: MeshTopology, *, max_iters: int = 0):
    """Vertex labels of edge-connected components by min-label propagation (jittable).

    Returns ``(labels i32[Vc], n_components i32[])``: each real vertex gets the smallest vertex
    index of its component; padded vertices get ``Vc``. Iterates to a fixed point inside a
    ``lax.while_loop`` (at most the graph diameter, bounded by ``max_iters`` when positive), with
    pointer jumping so that long chains converge in ``O(log)`` rounds in practice.
    """
    vc = mesh.vert_capacity
    vmask = mesh.vert_mask
    labels0 = jnp.where(vmask, jnp.arange(vc, dtype=jnp.int32), vc)
    e = topology.edges
    emask = topology.edge_mask
    a = jnp.where(emask, e[:, 0], vc)
    b = jnp.where(emask, e[:, 1], vc)
    limit = max_iters if max_iters > 0 else vc + 1

    def step(labels):
        pad = jnp.concatenate([labels, jnp.array([vc], jnp.int32)])
        la, lb = pad[a], pad[b]
        m = jnp.minimum(la, lb)
        new = labels.at[a].min(m, mode="drop").at[b].min(m, mode="drop")
        # pointer jumping: label <- label of label
        pad2 = jnp.concatenate([new, jnp.array([vc], jnp.int32)])
        new = jnp.minimum(new, pad2[jnp.clip(new, 0, vc)])
        return new

    def cond(state):
        labels, prev, it = state
        return jnp.any(labels != prev) & (it < limit)

    def body(state):
        labels, _, it = state
        return step(labels), labels, it + 1

    first = step(labels0)
    labels, _, _ = jax.lax.while_loop(cond, body, (first, labels0, jnp.int32(1)))
    roots = vmask & (labels == jnp.arange(vc))
    return labels, jnp.sum(roots.astype(jnp.int32))
