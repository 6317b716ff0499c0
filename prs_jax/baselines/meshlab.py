"""pymeshlab's isotropic explicit remeshing of MC33 with feature preservation (optional).

Host-side, not jittable. Needs the optional ``pymeshlab`` package; :func:`available` says
whether it imports. MeshLab's filter (Botsch and Kobbelt 2004 style split / collapse / flip /
tangential smoothing with reprojection) keeps edges with dihedral angle above ``feature_deg``
(30°, the paper's feature threshold) as creases. The target edge length is given in λ (the MC
mesh has edges of about 1 λ); everything else is MeshLab's default.
"""

from __future__ import annotations

import numpy as np

from prs_jax.baselines.extraction import orient_outward
from prs_jax.baselines.normal_filtering import _mc_input

__all__ = ["available", "isotropic_remesh"]


def available() -> bool:
    try:
        import pymeshlab  # noqa: F401 - optional extra [baselines]
    except Exception:  # ImportError, or a broken binary wheel
        return False
    return True


def isotropic_remesh(sdf_grid=None, origin=None, voxel_size=None, *, mc_verts=None,
                     mc_faces=None, target_length: float = 1.0, feature_deg: float = 30.0,
                     iterations: int = 10, **params):
    """Isotropic remeshing of the MC33 mesh; ``target_length`` in λ. Returns (verts, faces)."""
    import pymeshlab  # optional extra [baselines]


    v, f = _mc_input(sdf_grid, origin, voxel_size, mc_verts, mc_faces)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=np.asarray(v, np.float64),
                               face_matrix=np.asarray(f, np.int32)))
    ms.meshing_isotropic_explicit_remeshing(
        iterations=int(iterations), targetlen=pymeshlab.PureValue(target_length * voxel_size),
        featuredeg=float(feature_deg))
    m = ms.current_mesh()
    verts = np.asarray(m.vertex_matrix(), np.float64)
    faces = np.asarray(m.face_matrix(), np.int32)
    used = np.unique(faces)
    remap = np.full(len(verts), -1, np.int64)
    remap[used] = np.arange(len(used))
    verts, faces = verts[used], remap[faces].astype(np.int32)
    return verts, orient_outward(verts, faces)
