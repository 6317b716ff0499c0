"""The paper's parameters, in one place (the root of the import graph: it imports nothing).

Every length is relative to λ, the sampling distance (voxel size) of the input. Stages, losses,
data generation and evaluation read these instead of repeating literals, so that training and
inference cannot drift apart. Change a value by passing another :class:`PaperParams` (or the
stage's own config field, which defaults to the value here).
"""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class PaperParams:
    """λ-relative constants of PRS (paper Sec. 3 and the appendix)."""

    epsilon: float = 4.0              # ε: distance fields are truncated at ε λ
    snap_band: float = 2.0            # vertices with d̂ <= snap_band λ snap
    near_feature_band: float = 2.0    # δ: near-feature measures within δ λ of the features
    distance_threshold: float = 1.0 / 16.0   # λ/16: the distance F-score threshold
    normals_threshold_deg: float = 10.0      # the normals F-score threshold
    flip_label_threshold: float = 0.1  # α_s: an edge "improves" when s(e) > α_s
    flip_stop: float = 0.01           # stop flipping below this summed improvement
    flip_sets: int = 2                # re-estimate ŝ this many times
    post_dot: float = 0.95            # postprocess faces whose best neighbour dot is below this
    collapse_fraction: float = 0.33   # faces kept by the short-edge collapse
    on_feature: float = 1e-3          # d̂ below this (λ) means the vertex already is on a feature
    max_voxels_per_extent: float = 5000.0  # λ this small against the mesh extent is a mistake


PAPER = PaperParams()
TRUNCATION = PAPER.epsilon   # ε in λ: the one definition every module uses
