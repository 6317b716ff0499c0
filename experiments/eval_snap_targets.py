"""Snap-target accuracy of the shipped priors on full validation meshes, with and without the
geometric refinement, plus the near-feature classification at 2λ.

    .venv/bin/python experiments/eval_snap_targets.py --shapes 8 --resolution 96

For vertices truly within 2λ of a feature (GT ``d <= 2``): the error ``|target - q(v)|`` in λ
of the learned target ``v + d̂ r̂`` (fused over patches), of the refined target where the
refinement accepts one (falling back to the learned one elsewhere), and the fraction refined.
Near-feature classification: recall and false-positive rate of ``d̂ <= 2`` against ``d <= 2``.
Writes experiments/results/snap_targets.md with the command and commit.
"""

from __future__ import annotations

import argparse

import numpy as np

from prs_jax.coarse import split_cases
from prs_jax.fields import distance_direction_to_feature, feature_segments
from prs_jax.priors import load_priors_dir
from prs_jax.priors.inference import InferenceConfig, predict_fields
from prs_jax.priors.refine import refine_snap_targets
from prs_jax.results import write_markdown


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", type=int, default=8)
    ap.add_argument("--resolution", type=int, default=96)
    ap.add_argument("--split", default="val")
    ap.add_argument("--fusion", default="schmelling", choices=["schmelling", "mean"])
    ap.add_argument("--refine", default="tol1", choices=["tol1", "tol2", "nohint"],
                    help="refinement variant reported in the main columns")
    ap.add_argument("--out", default="experiments/results/snap_targets.md")
    args = ap.parse_args(argv)
    fields, _ = load_priors_dir("default", need_flip=False)
    rows = []
    # collapsed (the default fraction): the PRS input
    for shape, c in split_cases(args.split, args.shapes, resolution=args.resolution,
                                collapse_fraction=0.33):
        lam = c.voxel_size
        v, f = c.verts, c.faces
        d, r, q = distance_direction_to_feature(v, feature_segments(c.gt_verts, c.gt_feature_edges),
                                                lam)
        rows_fusion = {}
        for fusion in ("schmelling", "mean"):
            pred = predict_fields(fields, v, f, lam, InferenceConfig(fusion=fusion))
            rows_fusion[fusion] = pred
        pred = rows_fusion[args.fusion]
        near_true = d <= 2.0
        near_pred = pred["distance"] <= 2.0
        learned_t = v + (pred["distance"] * lam)[:, None] * pred["direction"]
        variants = {}
        for label, kw in (("tol1", dict(hint=learned_t, hint_tolerance=1.0)),
                          ("tol2", dict(hint=learned_t, hint_tolerance=2.0)),
                          ("nohint", dict())):
            tg, ok_v = refine_snap_targets(v, f, near_pred, lam, **kw)
            t = np.where(ok_v[:, None], tg, learned_t)
            variants[label] = (np.linalg.norm(t - q, axis=1)[near_true] / lam, ok_v)
        e_l = np.linalg.norm(learned_t - q, axis=1)[near_true] / lam
        e_r, ok = variants[args.refine]
        other = rows_fusion["mean" if args.fusion == "schmelling" else "schmelling"]
        e_o = np.linalg.norm(v + (other["distance"] * lam)[:, None] * other["direction"] - q,
                             axis=1)[near_true] / lam
        row = dict(shape=shape.name, near=int(near_true.sum()),
                   recall_2l=float(np.mean(near_pred[near_true])),
                   fpr_2l=float(np.mean(near_pred[~near_true])),
                   learned_median=float(np.median(e_l)), learned_q90=float(np.quantile(e_l, 0.9)),
                   other_fusion_median=float(np.median(e_o)),
                   refined_median=float(np.median(e_r)), refined_q90=float(np.quantile(e_r, 0.9)),
                   refined_fraction=float(np.mean(ok[near_true])),
                   **{f"{k}_median": float(np.median(e)) for k, (e, _) in variants.items()},
                   **{f"{k}_q90": float(np.quantile(e, 0.9)) for k, (e, _) in variants.items()})
        rows.append(row)
        print(" ".join(f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}"
                       for k, v in row.items()), flush=True)
    keys = [k for k in rows[0] if k not in ("shape",)]
    other = "mean" if args.fusion == "schmelling" else "schmelling"
    head = ("| shape | near verts | recall(2λ) | FPR(2λ) | learned median | learned q90 | "
            f"learned median ({other} fusion) | refined median | refined q90 | refined fraction | "
            + " | ".join(k for k in keys[9:]) + " |")
    lines = [head, "|" + " --- |" * (len(keys) + 1)]
    for r in rows + [dict(shape="**mean**", **{k: float(np.mean([x[k] for x in rows]))
                                                 for k in keys})]:
        lines.append("| " + " | ".join([r["shape"]] + [
            f"{r[k]:.0f}" if k == "near" else f"{r[k]:.3f}" for k in keys]) + " |")
    text = write_markdown(
        args.out, "Snap-target accuracy of the shipped priors",
        f"{args.shapes} {args.split}-split shapes, MC33 at {args.resolution} voxels + 33% collapse "
        f"(the PRS input); errors in λ over vertices with GT d <= 2λ; fusion: {args.fusion}.",
        "\n".join(lines), argv=argv)
    print(text)


if __name__ == "__main__":
    main()
