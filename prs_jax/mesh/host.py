"""Host-side (numpy, not jittable) mesh helpers, and the check that an input is the kind of mesh
PRS is made for.

PRS repairs the aliasing of marching-cubes-like meshes: near-isotropic triangles of about one
voxel, many thin slivers where the surface passes near grid corners, no edge much longer than a
voxel diagonal. A CAD tessellation (long slivers spanning whole faces), a decimated mesh or an
isotropic / quad-dominant remesh has none of that, and remeshing it as if it were MC output
damages it (the collapse and λ estimate assume voxel-sized edges). :func:`input_profile` measures
the two statistics that separate these cases, independent of the mesh's orientation and scale;
``experiments/input_kind.py`` measured the thresholds on generated shapes (never on the real
evaluation meshes) and wrote ``experiments/results/input_kind.md``.
"""

from __future__ import annotations

import dataclasses

import numpy as np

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
    und = np.sort(half, axis=1)
    edges, inverse, counts = np.unique(und, axis=0, return_inverse=True, return_counts=True)
    return edges, inverse.reshape(-1), counts


def edge_keys(edges: np.ndarray) -> np.ndarray:
    """``i64`` keys of undirected edges (order independent), for searchsorted lookups."""
    e = np.sort(np.asarray(edges, np.int64), axis=1)
    return e[:, 0] * (1 << 31) + e[:, 1]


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
    looks_like_marching_cubes: bool
    reason: str                   # empty when it looks like MC output

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def input_profile(verts: np.ndarray, faces: np.ndarray) -> InputProfile:
    """Measure whether ``(verts, faces)`` looks like an isotropic marching-cubes mesh.

    Invariant to rotation, translation and uniform scale. Host-side numpy; O(F log F).
    """
    v = np.asarray(verts, np.float64)
    f = np.asarray(faces, np.int64)
    edges = unique_edges(f)[0]
    length = np.linalg.norm(v[edges[:, 0]] - v[edges[:, 1]], axis=1)
    med = float(np.median(length))
    ratio = float(np.percentile(length, 99) / med) if med > 0 else float("inf")
    angles = corner_angles_deg(v, f)
    slivers = float(np.mean(angles < SLIVER_ANGLE_DEG))
    reasons = []
    if ratio > MAX_LONG_EDGE_RATIO:
        reasons.append(f"its long edges are {ratio:.1f}x the median edge (marching cubes: "
                       f"<= {MAX_LONG_EDGE_RATIO}; a CAD tessellation or decimated mesh?)")
    if slivers < MIN_SLIVER_ANGLE_FRACTION:
        reasons.append(f"only {100 * slivers:.1f}% of its angles are below "
                       f"{SLIVER_ANGLE_DEG:.0f}° (marching cubes: >= "
                       f"{100 * MIN_SLIVER_ANGLE_FRACTION:.0f}%; an isotropic or quad remesh?)")
    return InputProfile(ratio, slivers, not reasons, "; ".join(reasons))
