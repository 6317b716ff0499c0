"""``mesh_info``: the statistics printed by ``prs info``, and ``invariant_summary`` /
``check_remesh_input``: the checks ``prs remesh`` refuses an input with (host side, numpy only).

``prs info`` is the first thing a user runs on a mesh, so it must answer in about a second: this
module imports neither jax nor the padded-array core (importing jax alone takes ~1.4 s here, and
a jitted analysis compiles for every new mesh size). The counts follow the jitted invariant check
(:func:`prs_jax.mesh.invariants.check_invariants`, which checks the remeshing output) definition
for definition, in the same float32 arithmetic where a count depends on rounding (degenerate
faces); ``tests/mesh/test_info.py`` checks the two agree on open, non-manifold, inconsistently oriented,
degenerate and duplicate-face meshes.
"""

from __future__ import annotations

import resource

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from prs_jax.mesh.host import MeshError, input_profile, unique_edges, unique_rows, validate_arrays

# |cross|² at or below this counts as a zero-area face (geometry.TINY_SQ; repeated here so that
# this module stays free of jax; tests/mesh/test_info.py checks the two are equal)
TINY_SQ = 1e-35
# padded.ERROR_NONMANIFOLD_EDGE, the topology error bit of a non-manifold edge (test checks equality)
ERROR_NONMANIFOLD_EDGE = 1 << 3


def _components(n_verts: int, edges: np.ndarray) -> int:
    """Number of edge-connected vertex components (an isolated vertex is its own component)."""
    ones = np.ones(len(edges), np.int8)
    graph = coo_matrix((ones, (edges[:, 0], edges[:, 1])), shape=(n_verts, n_verts))
    return int(connected_components(graph, directed=False)[0])


def _angle(cross_a: np.ndarray, cross_b: np.ndarray) -> np.ndarray:
    """Angle (radians) between unit vectors, 0 where either is zero (degenerate faces)."""
    cosv = np.sum(cross_a * cross_b, -1)
    sinv = np.linalg.norm(np.cross(cross_a, cross_b), axis=-1)
    return np.arctan2(sinv, cosv)


def _element_flags(v: np.ndarray, f: np.ndarray):
    """Edges and the per-element violations, with check_invariants' definitions (module docstring):
    ``(edges, edge_of_half, counts, inconsistent[E], degenerate[F], duplicate[F])``."""
    edges, edge_of_half, counts = unique_edges(f)
    ne = len(edges)
    half_src = f.reshape(-1)
    half_dst = np.roll(f, -1, axis=1).reshape(-1)
    forward = np.bincount(edge_of_half, weights=(half_src < half_dst), minlength=ne)
    inconsistent = (counts == 2) & (forward != 1)                   # both faces run it one way

    p32 = v.astype(np.float32)[f]                                   # [F, 3, 3]
    cross32 = np.cross(p32[:, 1] - p32[:, 0], p32[:, 2] - p32[:, 0])
    zero_area = np.sum(cross32 * cross32, -1) <= TINY_SQ
    u = np.roll(p32, -1, axis=1) - p32
    w = np.roll(p32, -2, axis=1) - p32
    # np.cross by components (the same float32 products, a third of its time at 1M faces)
    c0, c1, c2 = (u[..., 1] * w[..., 2] - u[..., 2] * w[..., 1], u[..., 2] * w[..., 0] - u[..., 0] * w[..., 2],
                  u[..., 0] * w[..., 1] - u[..., 1] * w[..., 0])
    corner_sin = np.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
    corner_cos = np.sum(u * w, -1)
    zero_corner = np.any(np.arctan2(corner_sin, corner_cos) <= 0.0, axis=1)
    repeated = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])
    degenerate = repeated | zero_area | zero_corner

    _, dup_inverse, dup_counts = unique_rows(np.sort(f, axis=1))
    duplicate = dup_counts[dup_inverse] > 1
    return edges, edge_of_half, counts, inconsistent, degenerate, duplicate


def invariant_summary(verts: np.ndarray, faces: np.ndarray) -> dict:
    """The dict of ``check_invariants(allocate(verts, faces)).summary()``, computed with numpy:
    the same keys and counts (tests/mesh/test_info.py checks them on broken meshes), no compilation.
    ``error`` carries the non-manifold bit the padded topology sets (no capacity can overflow
    here). The remeshing pipeline checks its input with this, before jax is imported."""
    return _invariant_summary(verts, faces)[0]


def _invariant_summary(verts, faces) -> tuple[dict, np.ndarray]:
    """:func:`invariant_summary` and the mesh's unique edges (which the input profile measures)."""
    v, f = validate_arrays(verts, faces)
    edges, _, counts, inconsistent, degenerate, duplicate = _element_flags(v, f)
    used = np.zeros(len(v), bool)
    used[f.reshape(-1)] = True
    nv, ne = int(used.sum()), int(len(edges))
    out = dict(nonmanifold_edges=int(np.sum(counts > 2)), inconsistent_edges=int(inconsistent.sum()),
               boundary_edges=int(np.sum(counts == 1)), degenerate_faces=int(degenerate.sum()),
               duplicate_faces=int(duplicate.sum()))
    error = ERROR_NONMANIFOLD_EDGE if out["nonmanifold_edges"] else 0
    valid = not (out["nonmanifold_edges"] or out["inconsistent_edges"] or out["degenerate_faces"]
                 or out["duplicate_faces"] or error)
    return dict(valid=valid, **out, euler_characteristic=nv - ne + int(len(f)),
                n_verts=nv, n_edges=ne, n_faces=int(len(f)), error=error), edges


def check_remesh_input(verts: np.ndarray, faces: np.ndarray, *, require_mc_like: bool = True):
    """What the remeshing pipeline refuses, checked on the host: returns
    ``(invariant_summary, InputProfile)`` or raises :class:`~prs_jax.mesh.host.MeshError` (one
    line) on non-manifold, inconsistently oriented or duplicate-face input, and, with
    ``require_mc_like``, on input that does not look like marching-cubes output
    (:func:`~prs_jax.mesh.host.input_profile`). Numpy only, so that ``prs remesh`` refuses a bad
    mesh in about a second, before it imports jax or loads the priors."""
    rep, edges = _invariant_summary(verts, faces)
    if rep["nonmanifold_edges"]:
        raise MeshError(f"input has {rep['nonmanifold_edges']} non-manifold edges (shared by "
                        "more than two faces); repair it first (e.g. split those edges)")
    if rep["inconsistent_edges"]:
        raise MeshError(f"input orientation is inconsistent on {rep['inconsistent_edges']} "
                        "edges; reorient the faces consistently first")
    if rep["duplicate_faces"]:
        raise MeshError(f"input has {rep['duplicate_faces']} duplicate faces; remove them first")
    profile = input_profile(np.asarray(verts, np.float64), np.asarray(faces, np.int64), edges=edges)
    if require_mc_like:
        refuse_unless_mc_like(profile)
    return rep, profile


BYTES_PER_FACE = 2400
"""Peak memory of ``prs remesh`` per input face (measured: 4.9 GB peak RSS at 2.0M faces, about
2.4 kB per face; 3.0 GiB at 1M faces from the command line), on top of :data:`BASE_BYTES`."""
BASE_BYTES = 1 << 30
"""What a ``prs remesh`` process holds before the mesh (Python, jax, XLA, the priors)."""


def memory_limit_bytes() -> tuple[int | None, str]:
    """The memory a new run may use, and what limits it: the address-space limit
    (``ulimit -v``) or the memory available on the machine (``/proc/meminfo``); ``(None, "")``
    when neither can be read."""
    limits = []
    soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    if soft not in (resource.RLIM_INFINITY, -1):
        limits.append((int(soft), "the address-space limit (ulimit -v)"))
    try:
        with open("/proc/meminfo") as f:
            info = {line.split(":")[0]: line.split()[1] for line in f if ":" in line}
        limits.append((int(info["MemAvailable"]) * 1024, "the memory available on this machine"))
    except (OSError, KeyError, ValueError, IndexError):
        pass
    return min(limits) if limits else (None, "")


def refuse_unless_memory_fits(n_faces: int) -> None:
    """Refuse, before any work, a mesh whose estimated peak (:data:`BYTES_PER_FACE` per face plus
    :data:`BASE_BYTES`) exceeds what this process may use (one line: the estimate, the limit,
    what to do)."""
    need = BASE_BYTES + BYTES_PER_FACE * int(n_faces)
    limit, what = memory_limit_bytes()
    if limit is not None and need > limit:
        raise MeshError(f"{n_faces} faces need about {need / 2**30:.1f} GiB to remesh, more than "
                        f"{what} ({limit / 2**30:.1f} GiB); use a lower resolution (prs mc --resolution), a "
                        "machine with more memory, or a batch on a cluster (--ray)")


def refuse_unless_mc_like(profile) -> None:
    """The one refusal of input that does not look like marching-cubes output (one line)."""
    if not profile.looks_like_marching_cubes:
        raise MeshError(f"input does not look like a marching-cubes mesh: {profile.reason}; "
                        "PRS would damage it. Make its marching-cubes input with `prs mc MESH -o "
                        "IN.obj --resolution 96`, or pass --force (RemeshConfig(require_mc_like=False)) "
                        "to remesh it anyway")


def mesh_info(verts: np.ndarray, faces: np.ndarray, *, angle_deg: float = 30.0) -> dict:
    """Counts, bounding box, components, boundary / non-manifold edges, degenerate and duplicate
    faces, watertightness, orientation consistency, Euler characteristic, area, median edge
    length and sharp edges (interior edges whose dihedral angle exceeds ``angle_deg``).

    Definitions (those of ``check_invariants``): a boundary edge has one face, a non-manifold
    edge more than two; an edge of two faces is inconsistently oriented when both traverse it in
    the same direction; a face is degenerate when it repeats a vertex or its float32 area or a
    float32 corner angle is zero; duplicate faces share their vertex set (every copy counts);
    the Euler characteristic is V - E + F over the vertices that faces use.
    Raises :class:`~prs_jax.mesh.host.MeshError` on bad arrays (empty, NaN, bad indices).
    """
    v, f = validate_arrays(verts, faces)
    edges, edge_of_half, counts, inconsistent, degenerate, duplicate = _element_flags(v, f)
    ne = len(edges)

    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    double_area = np.linalg.norm(cross, axis=1)
    normals = np.where(double_area[:, None] > 0, cross / np.maximum(double_area, 1e-300)[:, None], 0.0)
    order = np.argsort(edge_of_half, kind="stable")
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    interior = counts == 2
    face_of_half = np.repeat(np.arange(len(f)), 3)
    f0 = face_of_half[order[starts[interior]]]
    f1 = face_of_half[order[starts[interior] + 1]]
    sharp = int(np.sum(_angle(normals[f0], normals[f1]) > np.deg2rad(angle_deg)))

    lengths = np.linalg.norm(v[edges[:, 1]] - v[edges[:, 0]], axis=1)
    used = np.zeros(len(v), bool)
    used[f.reshape(-1)] = True
    boundary = int(np.sum(counts == 1))
    nonmanifold = int(np.sum(counts > 2))
    n_inconsistent = int(inconsistent.sum())
    return dict(
        vertices=int(len(v)), faces=int(len(f)), edges=int(ne),
        bbox_min=v.min(0).tolist(), bbox_max=v.max(0).tolist(),
        components=_components(len(v), edges),
        boundary_edges=boundary, nonmanifold_edges=nonmanifold,
        degenerate_faces=int(degenerate.sum()), duplicate_faces=int(duplicate.sum()),
        watertight=bool(boundary == 0 and nonmanifold == 0),
        orientation_consistent=bool(n_inconsistent == 0),
        inconsistent_edges=n_inconsistent,
        euler_characteristic=int(used.sum()) - int(ne) + int(len(f)),
        area=float(0.5 * double_area.sum()),
        median_edge_length=float(np.median(lengths)) if ne else 0.0,
        sharp_angle_deg=float(angle_deg), sharp_edges=sharp,
    )


def format_info(info: dict, name: str = "") -> str:
    """Human-readable lines for ``prs info``."""
    bmin = ", ".join(f"{x:.4g}" for x in info["bbox_min"])
    bmax = ", ".join(f"{x:.4g}" for x in info["bbox_max"])
    yes = lambda b: "yes" if b else "no"  # noqa: E731
    lines = [
        f"mesh:                 {name}",
        f"vertices / faces:     {info['vertices']} / {info['faces']} ({info['edges']} edges)",
        f"bounding box:         [{bmin}] .. [{bmax}]",
        f"components:           {info['components']}",
        f"boundary edges:       {info['boundary_edges']}",
        f"non-manifold edges:   {info['nonmanifold_edges']}",
        f"degenerate faces:     {info['degenerate_faces']} (duplicate faces: {info['duplicate_faces']})",
        f"watertight:           {yes(info['watertight'])}",
        f"orientation:          {'consistent' if info['orientation_consistent'] else 'INCONSISTENT'}"
        f" ({info['inconsistent_edges']} edges disagree)",
        f"euler characteristic: {info['euler_characteristic']}",
        f"median edge length:   {info['median_edge_length']:.6g}",
        f"sharp edges (>{info['sharp_angle_deg']:g}°):  {info['sharp_edges']}",
    ]
    return "\n".join(lines)
