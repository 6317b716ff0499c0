"""prs_jax.baselines: the methods PRS is compared against (host-side numpy, not jittable).

Every baseline has the signature ``(sdf_grid, origin, voxel_size, *, mc_verts=None,
mc_faces=None, **params) -> (verts f64[V, 3], faces i32[F, 3])``: ``sdf_grid`` is negative
inside with ``sdf_grid[i, j, k]`` at ``origin + voxel_size * (i, j, k)`` (the convention of
:func:`prs_jax.coarse.signed_distance_grid`); methods that post-process MC33 use
``mc_verts, mc_faces`` when given (so a benchmark extracts MC33 once) and extract it otherwise.
Outputs are oriented outward; they are *not* repaired, so a method's own defects (holes,
non-manifold edges) stay visible to the benchmark's invariant checks.

* :data:`BASELINES` — name -> callable, with the paper's names where the method is the same:
  ``MC33``, ``MC33 + collapse`` (PRS's input), ``MC`` (classic Lorensen), ``DC`` (dual
  contouring, QEF from SDF gradients), ``BNF`` and ``GNF`` (MC33 + bilateral / guided normal
  filtering), ``EMC`` (extended marching cubes, Kobbelt et al. 2001), ``NDC`` (Neural Dual
  Contouring, SDF input, from the published weights, when
  :func:`prs_jax.baselines.ndc.find_ndc_weights` finds them; ``NDC-mesh`` is NDC on the SDF
  of the MC33 mesh, i.e. given only what PRS is given), and ``pymeshlab-remesh`` when
  pymeshlab imports.
* :data:`NOT_RUN` — name -> why a method of the paper is not run here.
"""

from __future__ import annotations

from prs_jax.baselines import meshlab, ndc
from prs_jax.baselines.dual_contouring import dual_contouring
from prs_jax.baselines.emc import extended_marching_cubes
from prs_jax.baselines.extraction import mc33, mc33_collapse, mc_lorensen
from prs_jax.baselines.normal_filtering import bilateral_normal_filter, guided_normal_filter

__all__ = ["BASELINES", "NOT_RUN", "bilateral_normal_filter", "dual_contouring", "extended_marching_cubes",
           "guided_normal_filter", "mc33", "mc33_collapse", "mc_lorensen"]

BASELINES: dict = {
    "MC33": mc33,
    "MC33 + collapse": mc33_collapse,
    "MC": mc_lorensen,
    "DC": dual_contouring,
    "EMC": extended_marching_cubes,
    "BNF": bilateral_normal_filter,
    "GNF": guided_normal_filter,
}

NOT_RUN: dict = {
    "NMC": "weights unavailable offline (Neural Marching Cubes, Chen and Zhang 2021)",
    "GCN-Denoiser": "weights unavailable offline (GCN-Denoiser, Shen et al. 2022)",
}

try:
    ndc.find_ndc_weights()
    BASELINES["NDC"] = ndc.neural_dual_contouring
    BASELINES["NDC-mesh"] = ndc.ndc_from_mesh
except ndc.NDCWeightsError as exc:
    NOT_RUN["NDC"] = NOT_RUN["NDC-mesh"] = str(exc)

if meshlab.available():
    BASELINES["pymeshlab-remesh"] = meshlab.isotropic_remesh
else:
    NOT_RUN["pymeshlab-remesh"] = "not installed (pip install pymeshlab)"
