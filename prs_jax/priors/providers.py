"""Field providers: where the remeshing stages get their fields from.

* :class:`OracleProvider` - ground-truth fields from a GT mesh with sharp-feature edges (the
  upper bound of every benchmark);
* :class:`BandOracleProvider` - the GT near-feature band and flips, targets from the geometric
  refinement (what the refinement reaches when the band is right);
* :class:`LearnedProvider` - the shipped (or user-trained) DGCNN / MeshCNN priors, fused over
  dense overlapping patches, optionally with the geometric refinement of snap targets.

Both implement :class:`prs_jax.remesh.pipeline.FieldProvider`. Units: fields in λ.
"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np

from prs_jax.fields import distance_direction_to_feature, surface_improvement
from prs_jax.mesh.host import edge_lookup
from prs_jax.params import PAPER
from prs_jax.priors.bending import bending_improvement
from prs_jax.priors.inference import InferenceConfig, predict_fields, predict_improvement
from prs_jax.priors.refine import REFINE_MAX_SURFACE_DIST, refine_snap_targets, targets_to_fields
from prs_jax.priors.weights import apply_map, card_band_threshold, card_map
from prs_jax.remesh.pipeline import FeatureFields, FieldProvider, RemeshConfig

__all__ = ["OracleProvider", "BandOracleProvider", "LearnedProvider", "OracleFlipsProvider"]


class OracleProvider(FieldProvider):
    """Ground-truth fields: eq. 1 against the GT feature segments, s(e) against the GT mesh."""

    name = "oracle"
    flip_threshold = PAPER.flip_stop

    def __init__(self, gt_verts, gt_faces, gt_feature_edges, *, samples_k: int = 3):
        self.gt_verts = np.asarray(gt_verts, np.float64)
        self.gt_faces = np.asarray(gt_faces, np.int64)
        self.segments = self.gt_verts[np.asarray(gt_feature_edges, np.int64).reshape(-1, 2)]
        self.samples_k = samples_k

    def fields(self, verts, faces, lam) -> dict:
        d, r, _ = distance_direction_to_feature(verts, self.segments, lam)
        return FeatureFields(distance=d, direction=r)

    def corners(self, verts, faces, lam):
        """GT feature-graph vertices of degree other than 2: where 3+ feature curves meet, or
        where a curve ends (its dihedral angle falls below the feature threshold)."""
        if not len(self.segments):
            return np.zeros((0, 3))
        ends = self.segments.reshape(-1, 3)
        pts, inverse = np.unique(ends, axis=0, return_inverse=True)
        degree = np.bincount(inverse.reshape(-1), minlength=len(pts))
        return pts[degree != 2]

    def improvement(self, verts, faces, lam):
        s = surface_improvement(verts, faces, self.gt_verts, self.gt_faces, k=self.samples_k)
        return s["edges"], np.where(s["mask"], s["improvement"], -np.inf)


class BandOracleProvider(OracleProvider):
    """The ground-truth near-feature band (d <= snap band) and GT flip scores, but snap targets
    from the geometric refinement alone, as the learned provider computes them: it separates
    what the refinement can do from what the learned band costs (bench method
    ``PRS-oracle-band``)."""

    name = "oracle-band"

    def __init__(self, *args, side_normal_deg: float | None = 3.0, max_side_rms: float | None = None,
                 small_radius: float | None = 4.0, split_rms: float | None = 0.1,
                 max_surface_dist: float | None = REFINE_MAX_SURFACE_DIST, **kw):
        super().__init__(*args, **kw)
        self.side_normal_deg = side_normal_deg
        self.max_surface_dist = max_surface_dist
        self.split_rms = split_rms
        self.max_side_rms = max_side_rms
        self.small_radius = small_radius
        self.snap_band = PAPER.snap_band

    def for_config(self, config: RemeshConfig) -> "BandOracleProvider":
        other = copy.copy(self)
        other.snap_band = float(config.snap_threshold)
        return other

    def fields(self, verts, faces, lam) -> FeatureFields:
        exact = super().fields(verts, faces, lam)
        near = exact.distance <= self.snap_band
        tg, ok = refine_snap_targets(verts, faces, near, lam, side_normal_deg=self.side_normal_deg,
                                     max_side_rms=self.max_side_rms, small_radius=self.small_radius,
                                     split_rms=self.split_rms, max_surface_dist=self.max_surface_dist)
        d, r = targets_to_fields(verts, tg, ok, lam)   # no target: ε, so it never snaps (no GT leaks in)
        return FeatureFields(distance=d, direction=r, refined=ok)


class LearnedProvider(FieldProvider):
    """Learned priors fused over dense patches; flip scores are ``P(s > α_s) - 0.5``."""

    name = "learned"
    flip_threshold = 0.0

    def __init__(self, field_priors, flip_prior, *, inference=None, refine: bool = True,
                 refine_tolerance: float = 1.5, refine_side_normal_deg: float | None = 3.0,
                 refine_max_side_rms: float | None = None, learned_fallback: bool = False,
                 refine_small_radius: float | None = 4.0, refine_split_rms: float | None = 0.1,
                 band_threshold: float | None = None,
                 refine_max_surface_dist: float | None = REFINE_MAX_SURFACE_DIST,
                 flip_scores: str = "bending", bending_threshold: float = 0.0,
                 tta: int = 1, progress=None, show_progress: bool = False):
        self.field_priors = list(field_priors)
        self.flip_prior = flip_prior
        # the patch settings the weights were trained with (their model cards), unless given
        self.inference = inference or InferenceConfig.from_cards(
            self.field_priors + ([flip_prior] if flip_prior is not None else []))
        if int(tta) < 1:
            raise ValueError(f"tta must be at least 1 (1 = no test-time augmentation), not {tta}")
        if int(tta) != 1:
            # the fields priors also see every patch in tta - 1 random rotations (InferenceConfig.tta)
            self.inference = dataclasses.replace(self.inference, tta=int(tta))
        self.refine = refine
        # a refined target farther than this (λ) from the learned hint v + d̂ r̂ is rejected. 1.5
        # since the card's distance map (v4.2): on val:0-3 1.5, 2 and 3 gave +0.2 / +0.3 F^2λ /
        # F_N^2λ over 1 at 64 voxels and level at 96, 0.75 -0.4 / -0.5
        # (experiments/results/hint_tolerance_val.md)
        self.refine_tolerance = refine_tolerance
        # band faces whose normals agree within this angle join a side (refine_snap_targets'
        # side_normal_deg; None: the original rule). On 6 val shapes at 96 voxels with the
        # learned band, 3° raised the refined fraction of near vertices from 0.68 to 0.83 and
        # the share within 0.05λ from 0.66 to 0.83 (experiments/results/refine_targets_*.md).
        self.refine_side_normal_deg = refine_side_normal_deg
        self.refine_max_side_rms = refine_max_side_rms   # refine_snap_targets' max_side_rms (λ)
        # refine_snap_targets' small_radius (λ): a second fit in 4λ balls where the 8λ ball's
        # sides fit badly. Chosen on val shapes with the GT band (coverage 0.978 -> 0.997, q90
        # error 0.146 -> 0.069λ; experiments/results/refine_targets_small_ball_val.md); end to
        # end on val:0-3 at 64/96 level or better (+0.5 on a gear). None: the 8λ ball alone.
        self.refine_small_radius = refine_small_radius
        # refine_snap_targets' split_rms (λ): inside each ball, a side that fits worse than this
        # and whose normals form two tight clusters is split in two (two sides joined through a
        # hole in the band). On test:0 at 128 voxels (a flange) it raised the refined vertices
        # from 9,724 to 11,840 of 11,871 near ones; 0.05-0.2 gave the same; on val shapes the
        # share within 0.05λ rose slightly at 64 and 96 voxels (refine_targets_split_val.md). None:
        # sides are the global components alone.
        self.refine_split_rms = refine_split_rms
        # refine_snap_targets' max_surface_dist (λ): a refined target farther than this from the
        # input mesh is withdrawn (REFINE_MAX_SURFACE_DIST says why 0.65λ)
        self.refine_max_surface_dist = refine_max_surface_dist
        # which flip scores: "bending" (the default since 8c84654: the drop in total absolute
        # bending, priors/bending.py, less bending_threshold λ·rad), "learned" (the flip prior's
        # P(s > α_s) - 1/2, the paper's) or "both" (an edge flips when either says so). On val:0-7
        # bending at threshold 0 raised F_N^2λ from 87.5 to 88.7 at 64 voxels and from 89.2 to
        # 90.5 at 96, every shape up, and skips the flip prior's inference (GT flip scores: 88.8
        # at 64); thresholds 0.01-0.2 and "both" scored lower (experiments/results/bending_flips_val.md)
        if flip_scores not in ("learned", "bending", "both"):
            raise ValueError(f"flip_scores must be 'learned', 'bending' or 'both', got {flip_scores!r}")
        self.flip_scores = flip_scores
        self.bending_threshold = float(bending_threshold)
        # near vertices the refinement gives no target snap to the learned v + d̂ r̂ (True), or
        # stay where they are (False, the default since v4: on val:0-3 it gave +2.1/+2.5
        # F^2λ/F_N^2λ at 64 voxels and +0.4/+0.4 at 96, no case worse, and on the real meshes
        # at 64 voxels +0.9/+0.7 with no mesh worse; experiments/results/refined_only_val.md)
        self.learned_fallback = learned_fallback
        self.progress = progress
        self.show_progress = show_progress   # progress bars over the patches (stderr)
        # The refinement fits targets for the vertices that will snap; for_config() sets it to
        # RemeshConfig.snap_threshold (it was a hard-coded 2.0 that ignored the setting).
        self.snap_band = PAPER.snap_band
        # A prior with a band head decides which vertices are near a feature by its fused
        # probability P(d <= 2λ) >= band_threshold (the card's value, chosen on validation data;
        # 0.5 without one); a prior without one by d̂ <= snap_band, as before.
        self.band_threshold = (band_threshold if band_threshold is not None
                               else card_band_threshold(self.field_priors))
        # the card's monotone map to a calibrated P(d <= 2λ) (None: the head's own), reported
        # as FeatureFields.band_probability; decisions stay on the head's probability
        self.band_calibration = card_map(self.field_priors, "band_calibration")

    def _never_snaps(self, d):
        """``d`` pushed just past the snap band: the snap rule then leaves those vertices alone."""
        return np.maximum(d, np.float32(self.snap_band) + 1e-3).astype(np.float32)

    def for_config(self, config: RemeshConfig) -> "LearnedProvider":
        """A copy for one run: the patch covering (Poisson-disk seeds) is drawn with
        ``config.seed`` and the refinement fits the vertices within ``config.snap_threshold``."""
        other = copy.copy(self)
        other.inference = dataclasses.replace(self.inference, seed=int(config.seed))
        other.snap_band = float(config.snap_threshold)
        return other

    def fields(self, verts, faces, lam) -> FeatureFields:
        out = predict_fields(self.field_priors, verts, faces, lam, self.inference,
                             progress=self.progress, show_progress=self.show_progress)
        d, r = out.pop("distance"), out.pop("direction")
        network_distance = np.asarray(d, np.float32).copy()   # what the network said, before any gate
        spread = out.pop("distance_spread")
        band = out.pop("band", None)
        band_probability = None
        if band is not None:
            band_probability = np.clip(apply_map(band, self.band_calibration), 0.0, 1.0).astype(np.float32)
            near = band >= self.band_threshold
            # the band head gates the snap: a vertex it calls far never snaps on d̂ alone
            d = np.where(near, d, self._never_snaps(d))
            out["band_fraction"] = float(near.mean()) if len(near) else 0.0
        else:
            near = d <= self.snap_band
        out["near"] = near        # the near-feature decision the refinement fits (bool[V])
        if not self.refine:
            return FeatureFields(distance=d, direction=r, distance_spread=spread,
                                 band_probability=band_probability, stats=out)
        hint = verts + (d * lam)[:, None] * r
        tg, ok = refine_snap_targets(verts, faces, near, lam, hint=hint,
                                     hint_tolerance=self.refine_tolerance,
                                     side_normal_deg=self.refine_side_normal_deg,
                                     max_side_rms=self.refine_max_side_rms,
                                     small_radius=self.refine_small_radius,
                                     split_rms=self.refine_split_rms,
                                     max_surface_dist=self.refine_max_surface_dist)
        d2, r2 = targets_to_fields(verts, tg, ok, lam)
        if not self.learned_fallback:
            d = self._never_snaps(d)    # unrefined vertices stay put
        return FeatureFields(distance=np.where(ok, d2, d).astype(np.float32),
                             direction=np.where(ok[:, None], r2, r).astype(np.float32),
                             distance_spread=spread, refined=ok, learned_distance=network_distance,
                             learned_direction=r, band_probability=band_probability, stats=out)

    def improvement(self, verts, faces, lam, *, topology=None):
        if self.flip_scores != "learned":
            b_edges, bend = bending_improvement(verts, faces, lam, topology=topology)
            bend = bend - self.bending_threshold
            if self.flip_scores == "bending":
                return b_edges, bend
        if self.flip_prior is None:
            raise ValueError("no flip prior loaded; run with --no-flip or give flip weights")
        out = predict_improvement(self.flip_prior, verts, faces, lam, self.inference,
                                  show_progress=self.show_progress)
        # flip where the prior says P(s > α_s) > 1/2: the score is positive exactly there
        score = np.where(out["count"] > 0, out["probability"] - 0.5, -np.inf)
        if self.flip_scores == "both":
            pos = edge_lookup(b_edges, out["edges"])
            score = np.maximum(score, np.where(pos >= 0, bend[np.maximum(pos, 0)], -np.inf))
        return out["edges"], score


class OracleFlipsProvider(LearnedProvider):
    """The learned fields (band, refined targets) with ground-truth flip scores: separates what
    the flip prior costs from what the band costs (bench method ``PRS oracle-flips``; a
    diagnostic, it needs the GT mesh)."""

    name = "learned-oracle-flips"
    flip_threshold = OracleProvider.flip_threshold

    def __init__(self, field_priors, flip_prior, gt_verts, gt_faces, gt_feature_edges, **kw):
        super().__init__(field_priors, flip_prior, **kw)
        self.oracle = OracleProvider(gt_verts, gt_faces, gt_feature_edges)

    def improvement(self, verts, faces, lam):
        return self.oracle.improvement(verts, faces, lam)
