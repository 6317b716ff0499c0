"""The settings of one remesh (:class:`RemeshConfig`), paper defaults unless noted.

Every stage takes its parameters from here (λ-relative, the paper's from
:data:`prs_jax.params.PAPER`); the invariant bounds are :class:`~prs_jax.remesh.invariants.RemeshLimits`,
the guard's :class:`~prs_jax.remesh.guard.GuardConfig`, the collapse's
:class:`~prs_jax.remesh.collapse.CollapseConfig`.
"""

from __future__ import annotations

import dataclasses

from prs_jax.params import PAPER
from prs_jax.remesh.collapse import CollapseConfig
from prs_jax.remesh.guard import GuardConfig
from prs_jax.remesh.invariants import RemeshLimits

__all__ = ["RemeshConfig"]


@dataclasses.dataclass(frozen=True)
class RemeshConfig:
    """Settings of :func:`remesh` (paper defaults unless noted)."""

    voxel_size: float | None = None      # λ; estimated from the mesh when None
    # Faces kept by the paper's uniform short-edge collapse before the priors
    # (PAPER.collapse_fraction = 0.33); None: off, the default
    # (docs/decisions/no-default-collapse.md). When on, it is bounded: skipped when more than
    # collapse_max_harm of the input vertices end farther than the guard tolerance from it.
    collapse_fraction: float | None = None
    collapse_max_harm: float = 0.01
    # The feature-aware collapse (remesh.collapse), on by default: after the priors, on the
    # dense mesh they saw, each collapse checked on its own; the snap, flips and guard then
    # work on the collapsed mesh (remaining harm: collapsed again once, around it). None: off
    # (the output keeps the input's vertices). docs/decisions/feature-aware-collapse.md
    collapse: CollapseConfig | None = CollapseConfig()
    snap: bool = True
    flip: bool = True
    post: bool = True
    snap_threshold: float = PAPER.snap_band   # λ
    flip_sets: int = PAPER.flip_sets
    flip_max_iters: int = 10
    flip_threshold: float | None = None  # None: the provider's default
    post_dot: float = PAPER.post_dot
    post_max_iters: int = 20
    protect_features: bool = True        # postprocess never flips edges on the snapped feature
    limits: RemeshLimits = RemeshLimits()
    seed: int = 0                        # seeds the provider (learned: the patch covering)
    # Refuse inputs that do not look like marching-cubes output (mesh.host.input_profile);
    # False (the CLI's --force) remeshes them anyway.
    require_mc_like: bool = True
    # The do-no-harm guard (remesh.guard): regions where the output leaves the input mesh are
    # redone with their vertices frozen. None: off (the paper's pipeline).
    guard: GuardConfig | None = GuardConfig()
    # Beyond the paper: passes > 1 repeats snap, flip sets and postprocess on the previous pass's
    # output, with the provider's fields and flip scores recomputed on it (a vertex that an
    # invariant kept from its target can often move once flips have fixed the faces around it).
    # Each pass costs the priors again. The guard measures every pass against the input mesh.
    passes: int = 1
    # Beyond the paper: after each snap, the nearest vertex within corner_radius λ of each
    # feature corner the provider reports (FieldProvider.corners) moves onto it, under the
    # snap's invariants. Providers that report none (the learned one, today) leave it a no-op.
    snap_corners: bool = False
    # Beyond the paper: after the flip sets and again after the postprocess, the vertices that
    # the snap's invariants kept from their targets try again (same targets, same invariants, no
    # priors), since the flips have changed the faces that refused them. Inside each pass, so the
    # guard measures it. On by default: +0.4 F_N^2λ on val:0-3 for about 10% more time
    # (experiments/results/resnap_val.md); False (--no-resnap) is the paper's single snap.
    resnap: bool = True
    corner_radius: float = 1.5
    # Execution only, never the result: compile the edit stages on a background thread while the
    # priors run (remesh.warmup); False compiles each stage when it is first called.
    warmup: bool = True
