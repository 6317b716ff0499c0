"""Host-side (numpy, not jittable) mesh helpers: :class:`MeshError` and the raw-array checks
(:func:`validate_arrays`; here, not in ``padded.py``, so that reading a mesh and ``prs info`` never
import jax), edge tables, and the check that an input is the kind of mesh
PRS is made for.

PRS repairs the aliasing of marching-cubes-like meshes: near-isotropic triangles of about one
voxel, many thin slivers where the surface passes near grid corners, no edge much longer than a
voxel diagonal. A CAD tessellation (long slivers spanning whole faces), a decimated mesh or an
isotropic / quad-dominant remesh has none of that, and remeshing it as if it were MC output
damages it (the collapse and λ estimate assume voxel-sized edges). :func:`input_profile` measures
the two statistics that separate these cases, independent of the mesh's orientation and scale.
A third, grid alignment, keeps MC output on an axis-aligned grid (no slivers on its flat faces)
from being taken for a remesh. ``experiments/input_kind.py`` measured the thresholds on
generated shapes (never on the real evaluation meshes): ``experiments/results/input_kind.md``.
"""

from __future__ import annotations

import contextlib
import contextvars
import dataclasses

import numpy as np


class MeshError(ValueError):
    """Bad mesh input. The message is one line: what is wrong and what to do."""


def validate_arrays(verts, faces) -> tuple[np.ndarray, np.ndarray]:
    """Check raw arrays and return ``(f64[V,3], i64[F,3])`` copies; raise :class:`MeshError`.

    Host side, not jittable. Checks: shapes, emptiness, finiteness, index range.
    """
    v = np.asarray(verts)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[-1] != 3:
        raise MeshError(f"vertices must have shape [V, 3], got {v.shape}")
    if f.ndim != 2 or (f.size and f.shape[-1] != 3):
        raise MeshError(f"faces must be triangles of shape [F, 3], got {f.shape}; "
                        "triangulate the mesh first")
    if len(v) == 0 or len(f) == 0:
        raise MeshError(f"empty mesh ({len(v)} vertices, {len(f)} faces); "
                        "check that the file holds a surface")
    if not np.issubdtype(v.dtype, np.number):
        raise MeshError("vertex coordinates are not numeric")
    v = v.astype(np.float64)
    if not np.all(np.isfinite(v)):
        bad = int((~np.isfinite(v)).any(axis=1).sum())
        raise MeshError(f"{bad} vertices have NaN or infinite coordinates; repair or remove them")
    if np.abs(v).max() > 1e15:
        raise MeshError("vertex coordinates exceed 1e15; rescale the mesh")
    if not np.issubdtype(f.dtype, np.integer):
        if not np.all(np.equal(np.mod(f, 1), 0)):
            raise MeshError("face indices are not integers")
    f = f.astype(np.int64)
    if f.min() < 0 or f.max() >= len(v):
        raise MeshError(f"face indices out of range [0, {len(v)}): min {f.min()}, max {f.max()}")
    return v, f


# Upper bound on (99th-percentile edge length) / (median edge length) of a marching-cubes mesh.
# MC vertices lie on the edges of one voxel per triangle, so no triangle edge exceeds a voxel's
# space diagonal (√3 λ) and the median is about λ: on MC33 meshes of generated shapes at 48-192
# voxels, with or without 0.1λ jitter, the ratio is 1.45-1.55 (experiments/results/input_kind.md);
# CAD tessellations are at 2.7-29. 2.2 leaves margin for noisy reconstructions.
MAX_LONG_EDGE_RATIO = 2.2
# Lower bound on the fraction of corner angles below 20° (the slivers where the surface passes
# near grid corners). MC33 meshes have 8.3-11.4 %; a shortest-edge decimation to 10 % of the
# faces has at most 0.2 %, triangulated quads and isotropic remeshes none.
MIN_SLIVER_ANGLE_FRACTION = 0.04
SLIVER_ANGLE_DEG = 20.0
# ... unless the mesh is MC output on an axis-aligned grid: a flat, axis-aligned face comes out
# of MC as regular right triangles (no slivers), but every MC vertex lies on a grid edge, so two
# of its three coordinates sit on lattice planes shared with many other vertices. Axis-aligned
# MC33 meshes have this for ~all vertices, rotated or non-grid meshes for ~none.
MIN_GRID_ALIGNED_FRACTION = 0.5


def rows_at(a: np.ndarray, index: np.ndarray) -> np.ndarray:
    """``a[index]`` along the first axis, by ``np.take``: the same rows, 3-8x faster than fancy
    indexing for arrays of rows (``f[F, 3]``, ``i[F, 3]``) and 1.1-1.3x for flat ones from 10k
    indices on (slower below 1k; numpy 2.4, ``experiments/results/bench_numpy_gathers.md``)."""
    return np.take(a, index, axis=0)


def rows_where(a: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``a[mask]`` along the first axis for a ``bool`` mask, by ``np.compress``: the same rows,
    2.6-6x faster than boolean indexing for arrays of rows and 1.2-6x for flat ones from 10k on
    (numpy 2.4, ``experiments/results/bench_numpy_gathers.md``). A mask shorter than ``a``
    counts as False past its end (boolean indexing raises)."""
    return np.compress(mask, a, axis=0)


def sorted_contains(keys: np.ndarray, query: np.ndarray) -> np.ndarray:
    """``bool[Q]``: whether each of ``query`` is in the sorted ``keys`` (``np.isin`` for sorted
    keys). The queries are searched in sorted order: ``np.searchsorted`` then walks the keys
    forwards instead of jumping at random: 2.5-2.8x faster from 10k queries on, the argsort
    included (``experiments/results/bench_numpy_gathers.md``)."""
    query = np.asarray(query)
    out = np.zeros(len(query), bool)
    if len(keys) == 0 or len(query) == 0:
        return out
    order = np.argsort(query)
    q = rows_at(query, order)
    at = np.minimum(np.searchsorted(keys, q), len(keys) - 1)
    out[order] = rows_at(keys, at) == q
    return out


def unique_edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unique undirected edges of a triangle mesh.

    Args:
      faces: int[F, 3].

    Returns:
      edges: i64[E, 2] sorted rows (min, max), lexicographically sorted.
      edge_of_halfedge: i64[3F] index into ``edges`` of half-edge ``3 f + j`` (the edge from
        corner j to corner j+1 of face f).
      counts: i64[E] number of half-edges (faces) on each edge (2 for an interior manifold edge).
    """
    faces = np.asarray(faces, dtype=np.int64)
    half = np.stack([faces, np.roll(faces, -1, axis=1)], axis=-1).reshape(-1, 2)  # [3F, 2]
    # one int64 key per undirected edge (edge_keys: the order of the keys is the lexicographic
    # order of the sorted pairs); np.unique on rows (axis=0) is several times slower
    keys, inverse, counts = unique_keys(edge_keys(half))
    edges = np.stack([keys >> 31, keys & ((1 << 31) - 1)], 1)
    return edges, inverse.reshape(-1), counts


def unique_rows(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``np.unique(rows, axis=0, return_inverse=True, return_counts=True)`` by a lexsort of the
    columns: the same unique rows in the same (lexicographic) order, so the same group ids, in
    less than half the time (numpy sorts the rows as one structured dtype; 0.82 -> 0.31 s for
    500k float rows here).

    Returns ``(unique [U, K], inverse i64[N], counts i64[U])``.
    """
    rows = np.asarray(rows)
    n = len(rows)
    if n == 0:
        return rows[:0], np.zeros(0, np.int64), np.zeros(0, np.int64)
    order = np.lexsort(rows.reshape(n, -1).T[::-1])
    srt = rows[order]
    new = np.empty(n, bool)
    new[0] = True
    new[1:] = np.any(srt[1:] != srt[:-1], axis=tuple(range(1, rows.ndim)))
    inverse = np.empty(n, np.int64)
    inverse[order] = np.cumsum(new) - 1
    counts = np.diff(np.flatnonzero(np.append(new, True)))
    return srt[new], inverse, counts


def edge_face_pairs(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unique edges and their two faces: ``edges i64[E, 2]`` (as :func:`unique_edges`) and
    ``f1, f2 i64[E]``, the faces of the edge's first and second half-edge in face order, -1 for
    edges that do not have exactly two faces (boundary or non-manifold)."""
    faces = np.asarray(faces, dtype=np.int64)
    edges, e_of_h, counts = unique_edges(faces)
    face_of_h = np.repeat(np.arange(faces.shape[0]), 3)
    order = np.argsort(e_of_h, kind="stable")
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    two = counts == 2
    f1 = np.full(len(edges), -1, np.int64)
    f2 = np.full(len(edges), -1, np.int64)
    f1[two] = face_of_h[order[starts[two]]]
    f2[two] = face_of_h[order[starts[two] + 1]]
    return edges, f1, f2


def edge_keys(edges: np.ndarray) -> np.ndarray:
    """``i64`` keys of undirected edges (order independent), for searchsorted lookups."""
    e = np.asarray(edges, np.int64)
    # the smaller end by np.minimum: np.sort along an axis of 2 is 3-8x slower for the same keys
    return np.minimum(e[:, 0], e[:, 1]) * (1 << 31) + np.maximum(e[:, 0], e[:, 1])


def unique_keys(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``np.unique(keys, return_inverse=True, return_counts=True)`` for a flat integer array, by
    one argsort and a run-length pass: the same three arrays, about twice as fast for millions of
    keys (numpy 2.4's ``np.unique`` does more work per key to support every option)."""
    keys = np.asarray(keys)
    order = np.argsort(keys)
    ordered = rows_at(keys, order)
    new = np.empty(len(keys), bool)
    new[:1] = True
    np.not_equal(ordered[1:], ordered[:-1], out=new[1:])
    inverse = np.empty(len(keys), np.int64)
    inverse[order] = np.cumsum(new) - 1
    starts = np.flatnonzero(new)
    return rows_at(ordered, starts), inverse, np.diff(starts, append=len(keys))


def edge_lookup(edges: np.ndarray, query: np.ndarray) -> np.ndarray:
    """``i64[Q]``: the row of ``edges`` (undirected, any order) holding each ``query`` edge, or -1
    where it has none."""
    keys = edge_keys(edges)
    if len(keys) == 0:
        return np.full(len(query), -1, np.int64)
    order = np.argsort(keys, kind="stable")
    qk = edge_keys(query)
    pos = order[np.clip(np.searchsorted(keys[order], qk), 0, len(keys) - 1)]
    return np.where(keys[pos] == qk, pos, -1)


def face_normals(verts: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit face normals f64[F, 3] (right-hand rule) and a bool[F] mask of non-degenerate faces.

    Degenerate faces (zero cross product) get a zero normal and ``False`` in the mask. The one
    host-side definition (the jitted one on a PaddedMesh is ``prs_jax.mesh.geometry``).
    """
    v = np.asarray(verts, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    length = np.linalg.norm(n, axis=1)
    ok = length > 0
    n[ok] /= length[ok, None]
    n[~ok] = 0.0
    return n, ok


def vertex_normals(verts: np.ndarray, faces: np.ndarray, face_mask: np.ndarray | None = None) -> np.ndarray:
    """Unit area-weighted vertex normals f64[V, 3] from the faces where ``face_mask`` (default:
    all); a vertex with no such face (or only degenerate ones) gets a zero normal. Host side (the
    jitted one on a PaddedMesh is ``prs_jax.mesh.geometry.vertex_normals``)."""
    v = np.asarray(verts, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])   # length = 2 area
    if face_mask is not None:
        fn = fn * np.asarray(face_mask, bool)[:, None]
    vn = np.stack([np.bincount(f.ravel(), weights=np.repeat(fn[:, k], 3), minlength=len(v))
                   for k in range(3)], 1)
    length = np.linalg.norm(vn, axis=1, keepdims=True)
    return np.divide(vn, length, out=np.zeros_like(vn), where=length > 0)


def surface_distance(points: np.ndarray, verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """``f64[P]``: distance from each point to the triangle mesh ``(verts, faces)`` (libigl's AABB
    tree), in world units."""
    return surface_distance_to(verts, faces)(points)


_SHARED_TREES: contextvars.ContextVar[list | None] = contextvars.ContextVar("shared_surface_trees", default=None)


@contextlib.contextmanager
def shared_surface_trees():
    """Within this block, :func:`surface_distance_to` builds one tree per distinct mesh: a call
    on a mesh equal (same arrays, compared element by element) to one already built for returns
    that query. The pipeline measures distances to its input mesh in the refinement, the
    collapse and each guard pass (four trees of the same mesh, 0.4 s each at 1M faces). The
    trees and copies of their meshes are released at the end of the block."""
    token = _SHARED_TREES.set([])
    try:
        yield
    finally:
        _SHARED_TREES.reset(token)


def surface_distance_to(verts: np.ndarray, faces: np.ndarray, *, shared: bool = True):
    """:func:`surface_distance` with the AABB tree built once: returns ``points -> f64[P]``, for
    many queries against one mesh. Within :func:`shared_surface_trees` the tree is kept for
    later calls on the same mesh unless ``shared`` is False (a mesh measured once)."""
    v = np.ascontiguousarray(verts, np.float64)
    f = np.ascontiguousarray(faces, np.int64)
    trees = _SHARED_TREES.get() if shared else None
    if trees is None:
        return _build_surface_query(v, f)
    for sv, sf, query in trees:
        if sv.shape == v.shape and sf.shape == f.shape and np.array_equal(sf, f) and np.array_equal(sv, v):
            return query
    v, f = v.copy(), f.copy()             # the kept tree answers for these, whatever the caller does
    trees.append((v, f, _build_surface_query(v, f)))
    return trees[-1][2]


def _build_surface_query(v: np.ndarray, f: np.ndarray):
    import igl  # lazy: 0.26 s to import, and `prs info` / `prs --help` never measure distances

    tree = igl.AABB()
    tree.init(v, f)

    def query(points: np.ndarray) -> np.ndarray:
        sq, _, _ = tree.squared_distance(v, f, np.ascontiguousarray(points, np.float64).reshape(-1, 3))
        return np.sqrt(np.maximum(sq, 0.0))

    return query


def csr_groups(keys: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``(order, starts)``: the rows of ``keys`` (ints in ``[0, n)``) grouped by key, in their
    order within a group: key ``k``'s rows are ``order[starts[k]:starts[k + 1]]``."""
    order = np.argsort(keys, kind="stable")
    starts = np.zeros(n + 1, np.int64)
    starts[1:] = np.cumsum(np.bincount(keys, minlength=n))
    return order, starts


def vertex_faces(faces, n_verts: int) -> tuple[np.ndarray, np.ndarray]:
    """``(corner_face, start)``: the faces around each of ``n_verts`` vertices as a CSR grouping
    of the corners (vertex ``k``'s faces are ``corner_face[start[k]:start[k + 1]]``, ascending)."""
    by_vertex, start = csr_groups(np.asarray(faces, np.int64).reshape(-1), n_verts)
    return by_vertex // 3, start


def face_adjacency(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pairs ``(a, b)`` of faces that share an edge (each shared edge once per pair of its faces)."""
    f = np.asarray(faces, np.int64)
    key = edge_keys(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]))
    owner = np.tile(np.arange(len(f)), 3)
    order = np.argsort(key, kind="stable")
    key, owner = key[order], owner[order]
    same = key[1:] == key[:-1]
    return owner[:-1][same], owner[1:][same]


def nonflat_vertices(verts: np.ndarray, faces: np.ndarray, max_deg: float) -> np.ndarray:
    """``bool[V]``: vertices of a face whose normal differs by more than ``max_deg`` from an
    edge-adjacent face's (everything else lies in locally planar regions)."""
    f = np.asarray(faces, np.int64)
    out = np.zeros(len(verts), bool)
    if len(f) == 0:
        return out
    n, _ = face_normals(verts, f)
    a, b = face_adjacency(f)
    bent = np.einsum("ij,ij->i", n[a], n[b]) < np.cos(np.deg2rad(max_deg))
    out[f[a[bent]].ravel()] = True
    out[f[b[bent]].ravel()] = True
    return out


def face_areas(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """f64[F] triangle areas."""
    v = np.asarray(verts, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    return 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)


def corner_angles_deg(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """f64[F, 3] interior angle (degrees) at each corner; 0 for degenerate corners."""
    p = np.asarray(verts, np.float64)[np.asarray(faces, np.int64)]           # [F, 3, 3]
    a = np.roll(p, -1, axis=1) - p                                            # to next corner
    b = np.roll(p, 1, axis=1) - p                                             # to previous
    na, nb = np.linalg.norm(a, axis=-1), np.linalg.norm(b, axis=-1)
    ok = (na > 0) & (nb > 0)
    cos = np.einsum("fci,fci->fc", a, b) / np.where(ok, na * nb, 1.0)
    return np.where(ok, np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))), 0.0)


@dataclasses.dataclass(frozen=True)
class InputProfile:
    """Edge-length and angle statistics of a mesh, and whether it looks like MC output."""

    long_edge_ratio: float        # 99th-percentile / median edge length
    sliver_angle_fraction: float  # fraction of corner angles below SLIVER_ANGLE_DEG
    grid_aligned_fraction: float  # vertices with 2 coordinates on shared axis-aligned planes
    looks_like_marching_cubes: bool
    reason: str                   # empty when it looks like MC output

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def input_profile(verts: np.ndarray, faces: np.ndarray, *, edges: np.ndarray | None = None) -> InputProfile:
    """Measure whether ``(verts, faces)`` looks like an isotropic marching-cubes mesh.

    Invariant to rotation, translation and uniform scale. Host-side numpy; O(F log F).
    ``edges``: ``unique_edges(faces)[0]`` when the caller has it.
    """
    v = np.asarray(verts, np.float64)
    f = np.asarray(faces, np.int64)
    edges = unique_edges(f)[0] if edges is None else edges
    length = np.linalg.norm(v[edges[:, 0]] - v[edges[:, 1]], axis=1)
    med = float(np.median(length))
    ratio = float(np.percentile(length, 99) / med) if med > 0 else float("inf")
    angles = corner_angles_deg(v, f)
    slivers = float(np.mean(angles < SLIVER_ANGLE_DEG))
    grid = grid_aligned_fraction(v, spacing_hint=med)
    reasons = []
    if ratio > MAX_LONG_EDGE_RATIO:
        reasons.append(f"its long edges are {ratio:.1f}x the median edge (marching cubes: "
                       f"<= {MAX_LONG_EDGE_RATIO}; a CAD tessellation or decimated mesh?)")
    if slivers < MIN_SLIVER_ANGLE_FRACTION and grid < MIN_GRID_ALIGNED_FRACTION:
        reasons.append(f"only {100 * slivers:.1f}% of its angles are below "
                       f"{SLIVER_ANGLE_DEG:.0f}° (marching cubes: >= "
                       f"{100 * MIN_SLIVER_ANGLE_FRACTION:.0f}%; an isotropic or quad remesh?)")
    return InputProfile(ratio, slivers, grid, not reasons, "; ".join(reasons))


def grid_aligned_fraction(verts: np.ndarray, *, spacing_hint: float | None = None, min_shared: int = 3) -> float:
    """Fraction of vertices with at least two coordinates on the planes of one regular lattice:
    what marching cubes on an axis-aligned grid produces (its vertices lie on grid edges).

    Per axis: the coordinate values that at least ``min_shared`` vertices share exactly (after
    rounding to 1e-9 of the extent) are candidate planes; the lattice spacing is their most
    common gap (within 0.3-3x ``spacing_hint``, the median edge length, when given) and its
    offset the most common residue. Planes on that lattice count; others (the flat faces of an
    axis-aligned part, which lie between grid planes) do not. A symmetric mesh such as an
    icosphere shares coordinates too, but they do not form one lattice, so few vertices count.
    """
    v = np.asarray(verts, np.float64)
    if len(v) == 0:
        return 0.0
    extent = float(np.max(v.max(0) - v.min(0))) or 1.0
    scale = 1e9 / extent
    on_lattice = np.zeros(v.shape, bool)
    for axis in range(3):
        key = np.round((v[:, axis] - v[:, axis].min()) * scale).astype(np.int64)
        values, inverse, counts = unique_keys(key)
        shared = counts >= min_shared
        planes = values[shared]
        if len(planes) < 3:
            continue
        # the spacing: the most common difference between nearby planes (not just neighbours:
        # the flat faces of an axis-aligned part add planes between the lattice planes)
        diffs = np.concatenate([planes[k:] - planes[:-k] for k in range(1, min(6, len(planes)))])
        if spacing_hint is not None:
            lo, hi = 0.3 * spacing_hint * scale, 3.0 * spacing_hint * scale
            diffs = diffs[(diffs >= lo) & (diffs <= hi)]
        if len(diffs) == 0:
            continue
        width = max(int(1e-3 * np.median(diffs)), 1)     # bins absorb the 1e-9 rounding
        bins, bin_counts = np.unique(diffs // width, return_counts=True)
        h = int(np.median(diffs[diffs // width == bins[np.argmax(bin_counts)]]))
        if h <= 0:
            continue
        tol = max(int(1e-3 * h), 1)
        residue = np.mod(planes, h)
        res_values, res_counts = np.unique(residue // tol, return_counts=True)
        offset = int(res_values[np.argmax(res_counts)]) * tol
        dist = np.abs(residue - offset)
        on = np.minimum(dist, h - dist) <= 2 * tol
        plane_ok = np.zeros(len(values), bool)
        plane_ok[np.flatnonzero(shared)[on]] = True
        on_lattice[:, axis] = plane_ok[inverse.reshape(-1)]
    return float(np.mean(on_lattice.sum(1) >= 2))
