"""``mesh_info``: the statistics printed by ``prs info`` (host side; uses the jitted core)."""

from __future__ import annotations

import jax
import numpy as np

from prs_jax.mesh import geometry
from prs_jax.mesh.invariants import check_invariants
from prs_jax.mesh.padded import allocate
from prs_jax.mesh.topology import compute_topology, connected_components


@jax.jit
def _analyse(mesh):
    topo = compute_topology(mesh)
    report = check_invariants(mesh, topo)
    lengths = geometry.edge_lengths(mesh, topo)
    dihedral = geometry.dihedral_angles(mesh, topo)
    labels, n_comp = connected_components(mesh, topo)
    area = geometry.face_areas(mesh).sum()
    return topo, report, lengths, dihedral, n_comp, area


def mesh_info(verts: np.ndarray, faces: np.ndarray, *, angle_deg: float = 30.0) -> dict:
    """Counts, bounding box, components, boundary / non-manifold edges, degenerate faces,
    watertightness, orientation consistency, median edge length and sharp edges (dihedral angle
    above ``angle_deg``). Host side: validates, allocates, runs the jitted core once."""
    mesh = allocate(verts, faces)
    topo, report, lengths, dihedral, n_comp, area = _analyse(mesh)
    s = report.summary()
    ne = int(topo.n_edges)
    lengths = np.asarray(lengths[:ne])
    dihedral = np.asarray(dihedral[:ne])
    interior = np.asarray(topo.interior_edge_mask[:ne])
    sharp = interior & (dihedral > np.deg2rad(angle_deg))
    v = np.asarray(verts)
    return dict(
        vertices=int(len(v)), faces=int(len(faces)), edges=ne,
        bbox_min=v.min(0).tolist(), bbox_max=v.max(0).tolist(),
        components=int(n_comp), boundary_edges=s["boundary_edges"],
        nonmanifold_edges=s["nonmanifold_edges"], degenerate_faces=s["degenerate_faces"],
        duplicate_faces=s["duplicate_faces"],
        watertight=bool(s["boundary_edges"] == 0 and s["nonmanifold_edges"] == 0),
        orientation_consistent=bool(s["inconsistent_edges"] == 0),
        inconsistent_edges=s["inconsistent_edges"],
        euler_characteristic=s["euler_characteristic"],
        area=float(area), median_edge_length=float(np.median(lengths)) if ne else 0.0,
        sharp_angle_deg=float(angle_deg), sharp_edges=int(sharp.sum()),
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
