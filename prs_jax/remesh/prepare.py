"""The first stage of a remesh: validate the input, check its invariants, estimate λ and, when
asked, run the paper's uniform collapse (host numpy; no jax, so a bad input is refused fast).
"""

from __future__ import annotations

import numpy as np

from prs_jax.coarse import collapse_short_edges
from prs_jax.mesh import MeshError
from prs_jax.mesh.host import surface_distance, unique_edges
from prs_jax.mesh.info import check_remesh_input, invariant_summary, refuse_unless_mc_like
from prs_jax.params import PAPER
from prs_jax.remesh.config import RemeshConfig
from prs_jax.remesh.guard import GuardConfig
from prs_jax.shapes import signed_volume

__all__ = ["estimate_voxel_size", "prepare", "MC_EDGE_PER_VOXEL", "COLLAPSED_EDGE_PER_VOXEL"]

# Median edge length / λ measured on our MC33 meshes (1.00-1.05) and after the 33% collapse
# (1.52-1.70), 16 generated shapes at 64 and 128 voxels; see docs/architecture.md.
MC_EDGE_PER_VOXEL = 1.03
COLLAPSED_EDGE_PER_VOXEL = 1.59


def estimate_voxel_size(verts, faces, *, collapsed: bool = False) -> float:
    """λ from the median edge length, assuming a marching-cubes mesh (or one collapsed by our
    pipeline when ``collapsed``)."""
    e = unique_edges(np.asarray(faces, np.int64))[0]
    med = float(np.median(np.linalg.norm(verts[e[:, 0]] - verts[e[:, 1]], axis=1)))
    return med / (COLLAPSED_EDGE_PER_VOXEL if collapsed else MC_EDGE_PER_VOXEL)


def prepare(verts, faces, config: RemeshConfig, *, log=print, checked=None):
    """Validate, check invariants, estimate λ, collapse short edges. Returns
    ``(verts, faces, lam, report)``; raises :class:`MeshError` (one line) on input the
    pipeline cannot handle. The checks are host numpy (:func:`~prs_jax.mesh.info.check_remesh_input`,
    the jitted invariant check's definitions without its compilation); ``checked`` is that
    function's result on these arrays when the caller already has it (the CLI checks before it
    imports jax, so that a bad input is refused in about a second)."""
    rep, profile = checked if checked is not None else check_remesh_input(
        verts, faces, require_mc_like=config.require_mc_like)
    if config.require_mc_like:      # a caller's ``checked`` may have been made without the refusal
        refuse_unless_mc_like(profile)
    v = np.asarray(verts, np.float64)
    f = np.asarray(faces, np.int64)
    if not profile.looks_like_marching_cubes:
        log(f"prepare: WARNING, input does not look like a marching-cubes mesh "
            f"({profile.reason}); remeshing anyway (forced)")
    closed = rep["boundary_edges"] == 0
    reoriented = False
    if closed and signed_volume(v, f) < 0:
        # an inside-out closed input: every normal measure and the snap's side tests assume
        # outward faces, so it is turned the right way out (and said)
        f = f[:, ::-1].copy()
        reoriented = True
        log("prepare: the input is inside out (negative enclosed volume); its faces are reversed, "
            "so the output faces outwards")
    if config.voxel_size is not None:
        if not (config.voxel_size > 0 and np.isfinite(config.voxel_size)):
            raise MeshError(f"voxel size must be a positive number, got {config.voxel_size}")
        lam, lam_source = float(config.voxel_size), "given"
    else:
        lam, lam_source = estimate_voxel_size(v, f), "estimated from the median edge length"
    extent = float(np.max(v.max(0) - v.min(0)))
    if extent / lam > PAPER.max_voxels_per_extent:
        raise MeshError(f"voxel size {lam:.4g} is absurdly small for a mesh of extent "
                        f"{extent:.4g} ({extent / lam:.0f} voxels); pass --voxel-size")
    nb = rep["boundary_edges"]
    shape_note = "closed" if closed else f"open ({nb} boundary edges kept fixed)"
    log(f"prepare: {len(v)} vertices, {len(f)} faces, λ = {lam:.6g} ({lam_source}), {shape_note}")
    collapsed, prepared = False, rep      # prepared: the invariants the output is checked against
    collapse_harm = None
    cf = config.collapse_fraction
    if cf is not None and not (np.isfinite(cf) and 0 < cf <= 1):
        raise MeshError(f"collapse fraction must be in (0, 1] (the fraction of faces kept; the paper "
                        f"uses 0.33), got {cf}")
    if cf is not None and cf < 1:
        if closed:
            v2, f2 = collapse_short_edges(v, f, face_fraction=config.collapse_fraction)
            check = invariant_summary(v2, f2)
            tol = (config.guard or GuardConfig()).tolerance
            collapse_harm = float(np.mean(surface_distance(v, v2, f2) > tol * lam))
            if not (check["valid"] and check["euler_characteristic"] == rep["euler_characteristic"]):
                log("prepare: collapse broke an invariant; continuing without it")
            elif collapse_harm > config.collapse_max_harm:
                log(f"prepare: the collapse would leave {100 * collapse_harm:.1f}% of the input vertices "
                    f"farther than {tol:g}λ from the mesh (bound {100 * config.collapse_max_harm:g}%); "
                    "skipping it")
            else:
                v, f, collapsed = np.asarray(v2, np.float64), np.asarray(f2, np.int64), True
                prepared = check
        else:
            log("prepare: open mesh, skipping the short-edge collapse")
    degenerate = prepared["degenerate_faces"]
    if degenerate:
        log(f"prepare: {degenerate} degenerate (zero-area) faces in the input are kept as they "
            "are (no edit makes a face worse)")
    report = dict(voxel_size=lam, voxel_size_source=lam_source, input_faces=int(len(faces)),
                  faces=int(len(f)), collapsed=collapsed, collapse_harm=collapse_harm, closed=closed,
                  reoriented=reoriented,
                  degenerate_faces=int(degenerate),
                  euler_characteristic=rep["euler_characteristic"],
                  input_profile=profile.to_dict(), invariants=prepared)
    return v, f, lam, report
