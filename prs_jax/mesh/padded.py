"""`PaddedMesh`: a triangle mesh held as fixed-capacity arrays.

Conventions (documented once, used everywhere):

* Capacities are the array shapes: ``verts f32[Vc, 3]``, ``faces i32[Fc, 3]``. They are static
  under ``jit``: changing them recompiles, so :func:`allocate` rounds them up to a few buckets.
* The padding sentinel for an index into an array of capacity ``C`` is ``C`` itself (jax-md
  style): padded face rows are ``[Vc, Vc, Vc]``, padded edge rows ``[Vc, Vc]``, a missing
  neighbour edge is ``Ec``. Gathers through a sentinel use ``mode="fill"`` (or a zero pad row),
  so padded slots can never leak into real results. Padded vertex coordinates are zero.
* Masks are derived from the counts ``n_verts`` / ``n_faces`` (real elements come first); they are
  never stored a second time.
* ``error`` is a small integer bitfield (see the ``ERROR_*`` constants). Jitted code never raises:
  it ORs a bit in (``error | where(pred, bit, 0)``) and the host checks ``did_overflow`` and
  reallocates with bigger capacities.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from prs_jax.mesh.host import MeshError, validate_arrays  # noqa: F401 - re-exported (numpy-only home)
from prs_jax.runtime import register_pytree_class

# Error bits shared by the mesh core and the remeshing stages.
ERROR_VERT_OVERFLOW = 1 << 0
ERROR_FACE_OVERFLOW = 1 << 1
ERROR_EDGE_OVERFLOW = 1 << 2
ERROR_NONMANIFOLD_EDGE = 1 << 3

ERROR_NAMES = {
    ERROR_VERT_OVERFLOW: "vertex capacity overflow",
    ERROR_FACE_OVERFLOW: "face capacity overflow",
    ERROR_EDGE_OVERFLOW: "edge capacity overflow",
    ERROR_NONMANIFOLD_EDGE: "edge shared by more than two faces",
}
OVERFLOW_BITS = ERROR_VERT_OVERFLOW | ERROR_FACE_OVERFLOW | ERROR_EDGE_OVERFLOW


def decode_error(code: int) -> list[str]:
    """Names of the bits set in an error bitfield (host side)."""
    return [name for bit, name in ERROR_NAMES.items() if int(code) & bit]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class PaddedMesh:
    """A triangle mesh in fixed-capacity arrays (a pytree; jit-friendly).

    Attributes:
      verts: ``f32[Vc, 3]`` vertex positions; rows ``>= n_verts`` are zero.
      faces: ``i32[Fc, 3]`` vertex indices, counter-clockwise seen from outside; rows
        ``>= n_faces`` are the sentinel ``Vc``.
      n_verts: ``i32[]`` number of real vertices.
      n_faces: ``i32[]`` number of real faces.
      error: ``i32[]`` error bitfield (``ERROR_*``).
      edge_capacity: static ``Ec``, the capacity used for unique-edge arrays by the topology.
    """

    verts: jax.Array
    faces: jax.Array
    n_verts: jax.Array
    n_faces: jax.Array
    error: jax.Array
    edge_capacity: int = dataclasses.field(metadata=dict(static=True), default=0)

    @property
    def vert_capacity(self) -> int:
        return self.verts.shape[-2]

    @property
    def face_capacity(self) -> int:
        return self.faces.shape[-2]

    @property
    def vert_mask(self) -> jax.Array:
        """``bool[Vc]``: True for real vertices."""
        return jnp.arange(self.vert_capacity) < self.n_verts

    @property
    def face_mask(self) -> jax.Array:
        """``bool[Fc]``: True for real faces."""
        return jnp.arange(self.face_capacity) < self.n_faces

    @property
    def did_overflow(self) -> jax.Array:
        return (self.error & OVERFLOW_BITS) != 0

    def with_error(self, pred: jax.Array, bit: int) -> "PaddedMesh":
        """Return a copy with ``bit`` ORed into ``error`` where ``pred`` holds (jittable)."""
        code = self.error | jnp.where(pred, jnp.int32(bit), jnp.int32(0))
        return dataclasses.replace(self, error=code)

    def replace(self, **kwargs) -> "PaddedMesh":
        return dataclasses.replace(self, **kwargs)

    # ---------------------------------------------------------------- host-side conversions
    def to_numpy(self) -> tuple[np.ndarray, np.ndarray]:
        """Unpadded ``(verts f64[V,3], faces i64[F,3])`` (host side, not jittable)."""
        nv, nf = int(self.n_verts), int(self.n_faces)
        # slice on the host: an eager slice of a device array compiles a program per shape
        return (np.asarray(self.verts)[:nv].astype(np.float64),
                np.asarray(self.faces)[:nf].astype(np.int64))

    def to_trimesh(self):
        """A ``trimesh.Trimesh`` of the real elements (host side, no processing)."""
        import trimesh  # lazy: the remeshing path never needs it (mesh.io)

        v, f = self.to_numpy()
        return trimesh.Trimesh(vertices=v, faces=f, process=False)


# -------------------------------------------------------------------------- allocation (host)
register_pytree_class(PaddedMesh, "PaddedMesh")   # exported programs rebuild it (runtime.exported_jit)


_BUCKET_STEPS = (1.0, 1.5)
MIN_CAPACITY = 16
MAX_CAPACITY = 1 << 26


def bucket_capacity(n: int, *, minimum: int = MIN_CAPACITY) -> int:
    """Smallest bucket ``>= n``: a power of two times 1 or 1.5 (host side).

    Two buckets per octave: padding waste is at most 50% (about 20% on average) while a whole
    dataset of varied sizes compiles only a handful of times.
    """
    n = max(int(n), minimum)
    if n > MAX_CAPACITY:
        raise MeshError(f"mesh too large: {n} elements exceeds the limit {MAX_CAPACITY}; "
                        "split the mesh into parts first")
    base = 1 << max(int(np.floor(np.log2(n))) - 0, 0)
    for step in _BUCKET_STEPS + (2.0,):
        cap = int(np.ceil(base * step))
        if cap >= n:
            return cap
    raise AssertionError("unreachable")


def default_edge_capacity(face_capacity: int) -> int:
    """Edge capacity for ``face_capacity`` faces: ``E = (3F + B) / 2`` for a manifold mesh with
    ``B`` boundary edges; 1.5F covers closed meshes and the slack covers boundaries of patches."""
    return int(np.ceil(1.5 * face_capacity)) + max(64, face_capacity // 4)


def pad_rows(values, capacity: int, fill) -> np.ndarray:
    """Pad per-element values ``[n, ...]`` to ``[capacity, ...]`` with ``fill`` (host side), e.g.
    per-vertex fields for a :class:`PaddedMesh` of vertex capacity ``capacity``."""
    values = np.asarray(values)
    out = np.full((capacity,) + values.shape[1:], fill, values.dtype)
    out[: len(values)] = values
    return out


def allocate(verts, faces, *, vert_capacity: int | None = None,
             face_capacity: int | None = None, edge_capacity: int | None = None) -> PaddedMesh:
    """Validate and pad a mesh into a :class:`PaddedMesh` (host side; NOT jittable).

    Args:
      verts: ``[V, 3]`` coordinates (any float dtype; stored as f32).
      faces: ``[F, 3]`` vertex indices.
      vert_capacity, face_capacity, edge_capacity: explicit capacities; default to
        :func:`bucket_capacity` of the counts (and :func:`default_edge_capacity`). An explicit
        capacity smaller than the mesh does not raise: the arrays are truncated and the overflow
        bit is set, exactly as a jitted step would report it.

    Raises:
      MeshError: on empty meshes, NaN/inf coordinates, non-triangle faces or bad indices.
    """
    v, f = validate_arrays(verts, faces)
    fc = bucket_capacity(len(f)) if face_capacity is None else int(face_capacity)
    # The vertex capacity follows the face bucket (V ~ F/2 on closed meshes, more on open
    # patches), so that one bucket key, the face bucket, decides the compiled shapes.
    vc = (max(bucket_capacity(len(v)), (3 * fc) // 4) if vert_capacity is None
          else int(vert_capacity))
    ec = default_edge_capacity(fc) if edge_capacity is None else int(edge_capacity)
    error = 0
    if len(v) > vc:
        error |= ERROR_VERT_OVERFLOW
    if len(f) > fc:
        error |= ERROR_FACE_OVERFLOW
    nv, nf = min(len(v), vc), min(len(f), fc)
    pv = np.zeros((vc, 3), np.float32)
    pv[:nv] = v[:nv]
    pf = np.full((fc, 3), vc, np.int32)
    keep = f[:nf]
    # Faces that point at truncated vertices become sentinel rows (never out of bounds).
    keep = np.where(keep < vc, keep, vc)
    pf[:nf] = keep
    # jax.device_put, not jnp.asarray: the latter compiles a small program per shape and dtype
    pv, pf, nv, nf, error = jax.device_put((pv, pf, np.int32(nv), np.int32(nf), np.int32(error)))
    return PaddedMesh(verts=pv, faces=pf, n_verts=nv, n_faces=nf, error=error, edge_capacity=ec)

