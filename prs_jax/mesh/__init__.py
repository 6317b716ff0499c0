"""The mesh core: padded arrays, jitted topology and geometry, invariants, file I/O.

The names below are imported on first use (PEP 562), so ``from prs_jax.mesh import load_mesh``
or ``mesh_info`` loads only numpy and trimesh: ``prs info`` answers in about a second, without
importing jax (~1.4 s here). Everything else resolves to the same objects as before.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "geometry": ("corner_angles", "cotangent_weights", "dihedral_angles", "edge_lengths",
                 "face_areas", "face_normals", "safe_normalize", "sharp_edges", "vertex_normals"),
    "host": ("MeshError", "validate_arrays"),
    "info": ("format_info", "mesh_info"),
    "invariants": ("InvariantReport", "check_invariants"),
    "io": ("load_mesh", "merge_vertices", "save_mesh"),
    "padded": ("ERROR_EDGE_OVERFLOW", "ERROR_FACE_OVERFLOW", "ERROR_NONMANIFOLD_EDGE",
               "ERROR_VERT_OVERFLOW", "PaddedMesh", "allocate", "bucket_capacity", "decode_error",
               "default_edge_capacity", "pad_rows"),
    "topology": ("MeshTopology", "compute_topology", "connected_components", "edge_exists",
                 "find_edges"),
}
_HOME = {name: module for module, names in _EXPORTS.items() for name in names}
_SUBMODULES = frozenset(_EXPORTS)

__all__ = sorted(_HOME)


def __getattr__(name: str):
    if name in _HOME:
        value = getattr(importlib.import_module(f"{__name__}.{_HOME[name]}"), name)
    elif name in _SUBMODULES:
        value = importlib.import_module(f"{__name__}.{name}")
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__) | _SUBMODULES)
