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
from prs_jax.priors.refine import RefineConfig, refine_snap_targets, targets_to_fields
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

    def __init__(self, *args, refine: RefineConfig = RefineConfig(), **kw):
        super().__init__(*args, **kw)
        self.refine = refine
        self.snap_band = PAPER.snap_band

    def for_config(self, config: RemeshConfig) -> "BandOracleProvider":
        other = copy.copy(self)
        other.snap_band = float(config.snap_threshold)
        return other

    def fields(self, verts, faces, lam) -> FeatureFields:
        exact = super().fields(verts, faces, lam)
        near = exact.distance <= self.snap_band
        tg, ok = refine_snap_targets(verts, faces, near, lam, **self.refine.kwargs())
        d, r = targets_to_fields(verts, tg, ok, lam)   # no target: ε, so it never snaps (no GT leaks in)
        return FeatureFields(distance=d, direction=r, refined=ok)


class LearnedProvider(FieldProvider):
    """Learned priors fused over dense patches; flip scores are ``P(s > α_s) - 0.5``."""

    name = "learned"
    flip_threshold = 0.0

    def __init__(self, field_priors, flip_prior, *, inference=None, refine: RefineConfig | bool | None = True,
                 refine_tolerance: float = 1.5, learned_fallback: bool = False,
                 band_threshold: float | None = None,
                 flip_scores: str = "bending", bending_threshold: float = 0.0,
                 tta: int = 1, progress=None, show_progress: bool = False):
        """``refine``: the geometric refinement of snap targets (:class:`RefineConfig`; True: its
        defaults; None or False: the learned ``v + d̂ r̂`` as it is). ``refine_tolerance``: a
        refined target farther than this (λ) from the learned hint ``v + d̂ r̂`` is rejected
        (``docs/decisions/refined-snap-targets.md``)."""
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
        self.refine = RefineConfig() if refine is True else (refine or None)
        self.refine_tolerance = refine_tolerance
        # which flip scores: "bending" (the drop in total absolute bending, priors/bending.py,
        # less bending_threshold λ·rad), "learned" (the flip prior's P(s > α_s) - 1/2, the
        # paper's) or "both" (an edge flips when either says so); docs/decisions/bending-flips.md
        if flip_scores not in ("learned", "bending", "both"):
            raise ValueError(f"flip_scores must be 'learned', 'bending' or 'both', got {flip_scores!r}")
        self.flip_scores = flip_scores
        self.bending_threshold = float(bending_threshold)
        # near vertices the refinement gives no target snap to the learned v + d̂ r̂ (True), or
        # stay where they are (False; docs/decisions/refined-only-snaps.md)
        self.learned_fallback = learned_fallback
        self.progress = progress
        self.show_progress = show_progress   # progress bars over the patches (stderr)
        # the refinement fits targets for the vertices that will snap; for_config() sets it to
        # RemeshConfig.snap_threshold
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
        tg, ok = refine_snap_targets(verts, faces, near, lam, hint=hint, hint_tolerance=self.refine_tolerance,
                                     **self.refine.kwargs())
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
