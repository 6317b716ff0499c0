"""prs_jax.shapes: feature-equipped shapes (host-side numpy, not jittable).

* :func:`generate_shape` — seeded procedural CAD-like solids (manifold3d CSG) in
  :data:`FAMILIES`, with sharp edges by the 30-degree dihedral rule; :func:`split_seed` gives
  disjoint train / val / test seeds.
* :func:`load_abc` — an ABC obj + feature yml pair; :func:`load_mesh_with_dihedral_features` —
  any mesh file trimesh reads, features by the dihedral rule.
* :class:`CADShape` — verts f64[V,3], faces i32[F,3] (outward CCW), feature_edges i32[K,2].
"""

from prs_jax.shapes.cad_shape import (
    CADShape,
    chain_feature_edges,
    closed_manifold_problems,
    dihedral_feature_edges,
    face_areas,
    face_normals,
    merge_duplicate_vertices,
    signed_volume,
    unique_edges,
)
from prs_jax.shapes.loaders import load_abc, load_mesh_with_dihedral_features
from prs_jax.shapes.procedural import (
    ALL_FAMILIES,
    EXTRA_FAMILIES,
    FAMILIES,
    PROBE_FAMILIES,
    box_shape,
    generate_shape,
    split_seed,
)

__all__ = [
    "CADShape",
    "ALL_FAMILIES",
    "EXTRA_FAMILIES",
    "PROBE_FAMILIES",
    "FAMILIES",
    "box_shape",
    "chain_feature_edges",
    "closed_manifold_problems",
    "dihedral_feature_edges",
    "face_areas",
    "face_normals",
    "generate_shape",
    "load_abc",
    "load_mesh_with_dihedral_features",
    "merge_duplicate_vertices",
    "signed_volume",
    "split_seed",
    "unique_edges",
]
