"""Vectorised mesh invariant checker: the one every remeshing stage and test calls.

``check_invariants`` is jittable and returns per-element flags plus counts; ``summary`` turns them
into a host-side dict. Invariants (all must hold for a valid closed output):

* manifold edges: no edge has more than two incident faces;
* consistent orientation: the two faces of an interior edge traverse it in opposite directions;
* no degenerate faces: no repeated vertex index, area above ``min_area`` and every corner angle
  above ``min_angle_deg`` (both default to 0, i.e. only exactly-flat faces fail);
* no duplicate faces (same vertex set, in any order);
* boundary edges are reported (not a violation by themselves: open meshes are allowed, their
  boundary must just stay untouched by edits).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from prs_jax.mesh import geometry
from prs_jax.mesh.padded import PaddedMesh
from prs_jax.mesh.topology import MeshTopology, compute_topology
from prs_jax.runtime import exported_jit, register_pytree_class


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class InvariantReport:
    """Per-element invariant flags (True = violation) and the Euler characteristic.

    Attributes:
      nonmanifold_edge: ``bool[Ec]``.  inconsistent_edge: ``bool[Ec]``.  boundary_edge: ``bool[Ec]``.
      degenerate_face: ``bool[Fc]``.  duplicate_face: ``bool[Fc]``.
      euler_characteristic: ``i32[]`` V - E + F over real elements (vertices referenced by faces).
      n_verts, n_edges, n_faces: ``i32[]``.  error: ``i32[]`` topology error bits.
    """

    nonmanifold_edge: jax.Array
    inconsistent_edge: jax.Array
    boundary_edge: jax.Array
    degenerate_face: jax.Array
    duplicate_face: jax.Array
    euler_characteristic: jax.Array
    n_verts: jax.Array
    n_edges: jax.Array
    n_faces: jax.Array
    error: jax.Array

    @property
    def valid(self) -> jax.Array:
        """``bool[]``: no violation of any invariant (boundary edges allowed)."""
        return ~(jnp.any(self.nonmanifold_edge) | jnp.any(self.inconsistent_edge)
                 | jnp.any(self.degenerate_face) | jnp.any(self.duplicate_face)
                 | (self.error != 0))

    def summary(self) -> dict:
        """Host-side counts (not jittable). Counted with numpy: eager jnp reductions would
        compile a small program each in every new process."""
        h = jax.tree.map(np.asarray, self)
        counts = {name: int(np.sum(getattr(h, attr))) for name, attr in (
            ("nonmanifold_edges", "nonmanifold_edge"), ("inconsistent_edges", "inconsistent_edge"),
            ("boundary_edges", "boundary_edge"), ("degenerate_faces", "degenerate_face"),
            ("duplicate_faces", "duplicate_face"))}
        valid = not (counts["nonmanifold_edges"] or counts["inconsistent_edges"]
                     or counts["degenerate_faces"] or counts["duplicate_faces"] or int(h.error))
        return dict(
            valid=valid, **counts,
            euler_characteristic=int(h.euler_characteristic),
            n_verts=int(h.n_verts), n_edges=int(h.n_edges), n_faces=int(h.n_faces),
            error=int(h.error),
        )


register_pytree_class(InvariantReport, "InvariantReport")   # exported programs rebuild it (runtime.exported_jit)


def duplicate_faces(mesh: PaddedMesh) -> jax.Array:
    """``bool[Fc]``: real faces whose vertex set equals another real face's (jittable)."""
    vc = mesh.vert_capacity
    s = jnp.sort(mesh.faces, axis=1)
    s = jnp.where(mesh.face_mask[:, None], s, vc)
    order = jnp.lexsort((s[:, 2], s[:, 1], s[:, 0]))
    ss = s[order]
    same_prev = jnp.concatenate([jnp.zeros((1,), bool), jnp.all(ss[1:] == ss[:-1], axis=1)])
    same_next = jnp.concatenate([same_prev[1:], jnp.zeros((1,), bool)])
    dup_sorted = (same_prev | same_next) & (ss[:, 0] < vc)
    return jnp.zeros_like(dup_sorted).at[order].set(dup_sorted)


def degenerate_faces(mesh: PaddedMesh, *, min_area: float = 0.0,
                     min_angle_deg: float = 0.0) -> jax.Array:
    """``bool[Fc]``: repeated vertex index, ``area <= min_area`` or a corner angle
    ``<= min_angle_deg`` (jittable; padded faces are False)."""
    f = mesh.faces
    repeated = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])
    area = geometry.face_areas(mesh)
    ang = geometry.corner_angles(mesh)
    bad = repeated | (area <= min_area) | (jnp.min(ang, axis=1) <= jnp.deg2rad(min_angle_deg))
    return bad & mesh.face_mask


@exported_jit
def check_invariants(mesh: PaddedMesh, topology: MeshTopology | None = None, *,
                     min_area: float = 0.0, min_angle_deg: float = 0.0) -> InvariantReport:
    """Check every invariant at once (jitted: called eagerly, its ~100 operations each compiled
    on first use and cost seconds per new mesh size). See the module docstring."""
    topo = compute_topology(mesh) if topology is None else topology
    emask = topo.edge_mask
    used = jnp.zeros((mesh.vert_capacity,), bool).at[mesh.faces.reshape(-1)].set(
        jnp.repeat(mesh.face_mask, 3), mode="drop")
    nv = jnp.sum(used.astype(jnp.int32))
    euler = nv - topo.n_edges + mesh.n_faces
    return InvariantReport(
        nonmanifold_edge=emask & (topo.edge_face_count > 2),
        # two-face edges only: an edge of three or more faces is non-manifold (counted above), and
        # two of its faces always agree in direction, so it says nothing more about orientation
        inconsistent_edge=topo.interior_edge_mask & topo.edge_same_direction,
        boundary_edge=topo.boundary_edge_mask,
        degenerate_face=degenerate_faces(mesh, min_area=min_area, min_angle_deg=min_angle_deg),
        duplicate_face=duplicate_faces(mesh),
        euler_characteristic=euler.astype(jnp.int32),
        n_verts=nv.astype(jnp.int32), n_edges=topo.n_edges, n_faces=mesh.n_faces,
        error=topo.error,
    )


def output_violations(out: dict, reference: dict, *, same_vertices: bool = True) -> list[str]:
    """What an edited mesh broke, from two :meth:`InvariantReport.summary` dicts (host side).

    The one output-validity rule of the remeshing pipeline, its benchmark and its tests: no
    non-manifold, inconsistently oriented or duplicate faces, no error bit, no more degenerate
    faces than ``reference`` (the mesh the edits started from), and the same vertex count,
    Euler characteristic and number of boundary edges (``same_vertices=False``: the vertex count
    may change, as the collapse changes it). Returns ``[]`` when the output is valid.
    """
    problems = []
    for key in ("nonmanifold_edges", "inconsistent_edges", "duplicate_faces", "error"):
        if out[key]:
            problems.append(f"{key}={out[key]}")
    if out["degenerate_faces"] > reference["degenerate_faces"]:
        problems.append(f"degenerate_faces {reference['degenerate_faces']} -> {out['degenerate_faces']}")
    for key in ("n_verts", "euler_characteristic", "boundary_edges"):
        if out[key] != reference[key] and (same_vertices or key != "n_verts"):
            problems.append(f"{key} {reference[key]} -> {out[key]}")
    return problems
