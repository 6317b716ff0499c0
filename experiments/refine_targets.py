"""Accuracy of the geometric snap-target refinement given the ground-truth near-feature mask.

    .venv/bin/python experiments/refine_targets.py --shapes 8 --resolution 96 [--variant NAME ...]

Isolates the refinement from the priors: the GT mask ``d <= 2λ`` says which vertices are near a
feature, ``refine_snap_targets`` computes where the feature is, and the error is measured against
the exact closest point on the GT feature segments (eq. 1), in λ, over the GT-near vertices.
Reports per variant: coverage (fraction of near vertices given a target), the median and 90th
percentile error of the targets given, the fraction within 0.05λ (the precision the oracle
study says the pipeline needs), and the targets given to vertices off the true band. Inputs:
shapes of a split (`--split`), uncollapsed MC33 (what `prs remesh` feeds the priors by
default). Writes experiments/results/refine_targets_MASK.md unless `--out` says otherwise.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from prs_jax.coarse import split_cases
from prs_jax.fields import ground_truth_snap
from prs_jax.priors.refine import refine_snap_targets
from prs_jax.results import write_markdown

VARIANTS = {
    "default (radius 8λ, 20°)": dict(),
    "radius 6λ": dict(radius=6.0),
    "radius 10λ": dict(radius=10.0),
    "min angle 30°": dict(min_angle_deg=30.0),
    "band sides, normals within 3°": dict(side_normal_deg=3.0),
    "band sides, normals within 8°": dict(side_normal_deg=8.0),
    "band sides, normals within 15°": dict(side_normal_deg=15.0),
    "3° sides, side RMS <= 0.05λ": dict(side_normal_deg=3.0, max_side_rms=0.05),
    "3° sides, side RMS <= 0.1λ": dict(side_normal_deg=3.0, max_side_rms=0.1),
    "3° sides, side RMS <= 0.2λ": dict(side_normal_deg=3.0, max_side_rms=0.2),
    # multi-scale: a second fit in a smaller ball where the large ball's sides fit badly
    "3° sides, small ball 4λ": dict(side_normal_deg=3.0, small_radius=4.0),
    "3° sides, small ball 4λ, switch 0.02λ": dict(side_normal_deg=3.0, small_radius=4.0, rms_switch=0.02),
    "3° sides, small ball 3λ": dict(side_normal_deg=3.0, small_radius=3.0),
    "3° sides, small ball 5λ": dict(side_normal_deg=3.0, small_radius=5.0),
    # the ball sizes in dense regions (real-mesh misses sit where features are within 2λ)
    "3° sides, radius 6λ, small ball 4λ": dict(side_normal_deg=3.0, radius=6.0, small_radius=4.0),
    "3° sides, radius 6λ, small ball 3λ": dict(side_normal_deg=3.0, radius=6.0, small_radius=3.0),
    "3° sides, small ball 4λ, 2 sides": dict(side_normal_deg=3.0, small_radius=4.0, n_sides=2),
    "3° sides, small ball 4λ, min angle 30°": dict(side_normal_deg=3.0, small_radius=4.0, min_angle_deg=30.0),
    # sides split locally by normals where a side fits badly (a hole in the predicted
    # band joins two sides into one global component), without the spread check (these rows
    # of refine_targets_split_val.md were run before it existed)
    "3° sides, small ball 4λ, split 0.05λ": dict(side_normal_deg=3.0, small_radius=4.0, split_rms=0.05,
                                                 split_spread_deg=None),
    "3° sides, small ball 4λ, split 0.1λ": dict(side_normal_deg=3.0, small_radius=4.0, split_rms=0.1,
                                                split_spread_deg=None),
    "3° sides, small ball 4λ, split 0.2λ": dict(side_normal_deg=3.0, small_radius=4.0, split_rms=0.2,
                                                split_spread_deg=None),
    # ... only where both halves' normals are tight (a crease, not a wrapped cylinder wall)
    "3° sides, small ball 4λ, split 0.1λ, spread 5°": dict(side_normal_deg=3.0, small_radius=4.0, split_rms=0.1,
                                                           split_spread_deg=5.0),
    "3° sides, small ball 4λ, split 0.1λ, spread 10°": dict(side_normal_deg=3.0, small_radius=4.0, split_rms=0.1,
                                                            split_spread_deg=10.0),
    "3° sides, small ball 4λ, split 0.1λ, spread 15°": dict(side_normal_deg=3.0, small_radius=4.0, split_rms=0.1,
                                                            split_spread_deg=15.0),
    # the providers' settings (split 0.1λ, spread 10°) with pairs that meet farther than this
    # from the input surface rejected (a virtual edge over a chamfer or a thin wall's end)
    **{f"providers' settings, surface gate {g}λ": dict(side_normal_deg=3.0, small_radius=4.0, split_rms=0.1,
                                                        max_surface_dist=g) for g in (0.65, 0.8, 1.0)},
}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", type=int, default=8)
    ap.add_argument("--split", default="test", choices=["val", "test"],
                    help="shapes (develop refinement variants on val; report on test)")
    ap.add_argument("--resolution", type=int, default=96)
    ap.add_argument("--variant", nargs="*", default=list(VARIANTS))
    ap.add_argument("--mask", choices=["gt", "learned"], default="gt",
                    help="near-feature mask: ground truth, or the shipped fields prior's (its band "
                         "decision, with v + d̂ r̂ as hints and the provider's hint tolerance, as "
                         "`prs remesh` does; unrefined vertices do not move)")
    ap.add_argument("--families", choices=["v1", "all"], default="v1",
                    help="shape families of the split: the original ones, or with the five newer ones")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    args.out = args.out or f"experiments/results/refine_targets_{args.mask}.md"
    fields = None
    if args.mask == "learned":
        from prs_jax.priors import load_priors_dir

        fields, _ = load_priors_dir("default", need_flip=False)
    per = {name: [] for name in args.variant}
    from prs_jax.shapes import ALL_FAMILIES

    fams = ALL_FAMILIES if args.families == "all" else None
    for shape, c in split_cases(args.split, args.shapes, resolution=args.resolution, families=fams):
        lam = c.voxel_size
        _, near_true, truth, _ = ground_truth_snap(c.mc_verts, c.gt_verts, c.gt_feature_edges, lam)
        kw, near = {}, near_true
        if fields is not None:
            from prs_jax.priors.providers import LearnedProvider
            from prs_jax.remesh.pipeline import RemeshConfig

            provider = LearnedProvider(fields, None, refine=False).for_config(RemeshConfig(voxel_size=lam))
            pred = provider.fields(c.mc_verts, c.mc_faces, lam)
            near = pred.stats["near"]
            hint = c.mc_verts + (np.asarray(pred.distance) * lam)[:, None] * np.asarray(pred.direction)
            kw = dict(hint=hint, hint_tolerance=provider.refine_tolerance)
        for name in args.variant:
            t0 = time.perf_counter()
            tg, ok = refine_snap_targets(c.mc_verts, c.mc_faces, near, lam, **kw, **VARIANTS[name])
            sec = time.perf_counter() - t0
            err = np.linalg.norm(tg - truth, axis=1)[near_true & ok] / lam
            row = dict(shape=shape.name, near=int(near_true.sum()),
                       coverage=float(ok[near_true].mean()),
                       median=float(np.median(err)) if len(err) else np.nan,
                       q90=float(np.quantile(err, 0.9)) if len(err) else np.nan,
                       within_005=float(np.mean(err <= 0.05)) if len(err) else np.nan,
                       # moves that would go wrong: targets more than 0.5λ off, over all near vertices
                       bad=float(np.sum(err > 0.5) / max(near_true.sum(), 1)),
                       # targets given to vertices that are not within 2λ of a feature
                       false=float(np.sum(ok & ~near_true) / max(near_true.sum(), 1)), seconds=sec)
            per[name].append(row)
            print(f"{shape.name:>22} {name:<30} cov {row['coverage']:.3f} med {row['median']:.3f}"
                  f" q90 {row['q90']:.3f} <=0.05λ {row['within_005']:.3f} ({sec:.1f} s)", flush=True)
    lines = ["| variant | coverage | median (λ) | q90 (λ) | within 0.05λ | off > 0.5λ (of near) "
             "| targets off the band (of near) | s/mesh |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for name, rows in per.items():
        keys = ("coverage", "median", "q90", "within_005", "bad", "false", "seconds")
        m = {k: np.mean([r[k] for r in rows]) for k in keys}
        lines.append(f"| {name} | {m['coverage']:.3f} | {m['median']:.3f} | {m['q90']:.3f} | "
                     f"{m['within_005']:.3f} | {m['bad']:.3f} | {m['false']:.3f} | {m['seconds']:.1f} |")
    shapes = ", ".join(r["shape"] for r in next(iter(per.values())))
    text = write_markdown(args.out, f"Snap-target refinement with the {args.mask} near mask",
                          f"{args.shapes} {args.split}-split shapes, families {args.families} ({shapes}), "
                          f"MC33 at {args.resolution} voxels, no collapse, {args.mask} near mask; errors over "
                          "GT-near vertices given a target (the refinement's; vertices it gives none do not "
                          "move); means over shapes.", "\n".join(lines), argv=argv)
    print(text)


if __name__ == "__main__":
    main()
