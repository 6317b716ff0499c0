"""The oracle ceiling: the paper's pipeline fed ground-truth fields, stage by stage.

    .venv/bin/python experiments/oracle_ceiling.py --shapes 6 --resolution 96

Rows (means over test-split shapes; near-feature F-scores at 2λ, thresholds 10° and λ/16):
MC33 input, the collapsed input, snap only, collapse + snap, snap + flips (no collapse), the
paper's full pipeline, the full pipeline with random snap-target noise (what learned priors of
that accuracy would reach), and the geometric refinement fed only the GT near-feature mask.
Writes experiments/results/oracle_ceiling.md (+ .csv) with the command and commit.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from prs_jax.coarse import collapse_short_edges, split_cases
from prs_jax.metrics import format_table, surface_measures
from prs_jax.params import PAPER
from prs_jax.priors.providers import OracleProvider
from prs_jax.priors.refine import refine_snap_targets, targets_to_fields
from prs_jax.remesh.pipeline import FeatureFields, RemeshConfig, remesh
from prs_jax.results import write_csv, write_markdown

KEYS = ("FN_2l", "F_2l", "FN_inf", "F_inf", "chamfer")


class NoisyOracle(OracleProvider):
    """GT fields whose snap targets carry isotropic Gaussian noise of RMS ``noise`` λ."""

    def __init__(self, *a, noise: float, seed: int, **k):
        super().__init__(*a, **k)
        self.noise, self.seed = noise, seed

    def fields(self, verts, faces, lam):
        out = super().fields(verts, faces, lam)
        rng = np.random.default_rng(self.seed)
        near = out.distance <= PAPER.snap_band
        tgt = verts + (out.distance * lam)[:, None] * out.direction
        tgt = tgt + rng.normal(size=tgt.shape) * (self.noise / np.sqrt(3)) * lam
        ok = near
        d, r = targets_to_fields(verts, tgt, ok, lam)
        return FeatureFields(distance=d, direction=r)


class RefinedOracle(OracleProvider):
    """Only the GT near-feature mask is used; targets come from the geometric refinement."""

    def fields(self, verts, faces, lam):
        out = super().fields(verts, faces, lam)
        near = out.distance <= PAPER.snap_band
        tg, ok = refine_snap_targets(verts, faces, near, lam)
        d, r = targets_to_fields(verts, tg, ok, lam)
        return FeatureFields(distance=d, direction=r)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", type=int, default=6)
    ap.add_argument("--resolution", type=int, default=96)
    ap.add_argument("--samples", type=int, default=100_000)
    ap.add_argument("--out", default="experiments/results/oracle_ceiling")
    args = ap.parse_args(argv)
    rows = []
    quiet = lambda *a, **k: None  # noqa: E731
    for shape, c in split_cases("test", args.shapes, resolution=args.resolution):
        lam = c.voxel_size
        gt = (c.gt_verts, c.gt_faces, c.gt_feature_edges)
        oracle = OracleProvider(*gt)

        def score(name, v, f, seconds=0.0):
            m = surface_measures(v, f, *gt, lam, n_samples=args.samples, seed=0)
            row = dict(method=name, shape=shape.name, seconds=round(seconds, 1),
                       **{k: float(m[k]) for k in KEYS})
            rows.append(row)
            print(f"{shape.name:>16} {name:<34} " + " ".join(f"{k}={row[k]:.1f}" for k in KEYS),
                  flush=True)

        score("MC33", c.mc_verts, c.mc_faces)
        cv, cf = collapse_short_edges(c.mc_verts, c.mc_faces, face_fraction=0.33)
        score("MC33 + collapse 33%", cv, cf)
        runs = [
            ("snap only", oracle, RemeshConfig(voxel_size=lam, collapse_fraction=None,
                                               flip=False, post=False)),
            ("collapse + snap", oracle, RemeshConfig(voxel_size=lam, flip=False, post=False)),
            ("snap + flips (no collapse)", oracle, RemeshConfig(voxel_size=lam,
                                                                collapse_fraction=None, post=False)),
            ("PRS-oracle (paper pipeline)", oracle, RemeshConfig(voxel_size=lam)),
            ("PRS-oracle, target noise 0.05λ", NoisyOracle(*gt, noise=0.05, seed=c.seed),
             RemeshConfig(voxel_size=lam)),
            ("PRS-oracle, target noise 0.1λ", NoisyOracle(*gt, noise=0.1, seed=c.seed),
             RemeshConfig(voxel_size=lam)),
            ("PRS, GT near-mask + refinement", RefinedOracle(*gt), RemeshConfig(voxel_size=lam)),
        ]
        for name, prov, cfg in runs:
            t0 = time.perf_counter()
            out = remesh(c.mc_verts, c.mc_faces, prov, cfg, log=quiet)
            score(name, out["verts"], out["faces"], time.perf_counter() - t0)
    out = Path(args.out)
    write_csv(out.with_suffix(".csv"), rows)
    methods = list(dict.fromkeys(r["method"] for r in rows))
    mean_rows = [dict(method=m, **{k: float(np.mean([r[k] for r in rows if r["method"] == m]))
                                   for k in KEYS}) for m in methods]
    table = format_table(mean_rows, [(k, "min" if k == "chamfer" else "max") for k in KEYS])
    text = write_markdown(
        out.with_suffix(".md"), "Oracle ceiling (ground-truth fields)",
        f"Shapes: {args.shapes} test-split shapes, MC33 at {args.resolution} voxels along the "
        "longest side; F-scores in %, chamfer in λ; means over shapes.", table, argv=argv)
    print(text)


if __name__ == "__main__":
    main()
