"""The mesh core: padded arrays, jitted topology and geometry, invariants, file I/O."""

from prs_jax.mesh.geometry import (
                                 corner_angles,
                                 cotangent_weights,
                                 dihedral_angles,
                                 edge_lengths,
                                 face_areas,
                                 face_normals,
                                 safe_normalize,
                                 sharp_edges,
                                 vertex_normals,
)
from prs_jax.mesh.info import format_info, mesh_info
from prs_jax.mesh.invariants import InvariantReport, check_invariants
from prs_jax.mesh.io import load_mesh, merge_vertices, save_mesh
from prs_jax.mesh.padded import (
                                 ERROR_EDGE_OVERFLOW,
                                 ERROR_FACE_OVERFLOW,
                                 ERROR_NONMANIFOLD_EDGE,
                                 ERROR_VERT_OVERFLOW,
                                 MeshError,
                                 PaddedMesh,
                                 allocate,
                                 bucket_capacity,
                                 decode_error,
                                 default_edge_capacity,
                                 pad_rows,
                                 validate_arrays,
)
from prs_jax.mesh.topology import MeshTopology, compute_topology, connected_components, edge_exists, find_edges

__all__ = [name for name in dir() if not name.startswith("_")]
