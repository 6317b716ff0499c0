"""The near-feature band on the real meshes: recall and FPR of the priors' band against the GT
band (d <= 2λ), and how many near vertices the refinement then gives a target.

    .venv/bin/python experiments/band_real.py --priors default /work/runs/v4_priors \
        --names v2 v4 --resolution 64 96 128 --out experiments/results/band_real.md

Each case is built exactly as `prs bench` builds it (same seed, rotation, λ and MC33 input), so
the numbers line up with the real-mesh table. A prior with a band head is read at its card's
threshold (P >= band_threshold), one without at d̂ <= 2λ. Diagnostic only: nothing is fitted or
chosen on these meshes (they are evaluation data).
"""
from __future__ import annotations

import argparse
import glob
import os

import numpy as np

from prs_jax.bench import _prepare_case
from prs_jax.fields import distance_direction_to_feature, feature_segments
from prs_jax.priors import load_priors_dir
from prs_jax.priors.providers import LearnedProvider
from prs_jax.results import write_markdown

BAND = 2.0


def default_meshes():
    root = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data")
    return (sorted(glob.glob(os.path.join(root, "abc", "*.stl")))
            + sorted(glob.glob(os.path.join(root, "classic", "*.obj"))))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gt", nargs="+", default=None, help="meshes (default: every mesh in ../shared/data)")
    ap.add_argument("--priors", nargs="+", default=["default"])
    ap.add_argument("--names", nargs="+", default=None)
    ap.add_argument("--resolution", type=int, nargs="+", default=[64, 96, 128])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="experiments/results/band_real.md")
    args = ap.parse_args(argv)
    meshes = args.gt or default_meshes()
    if not meshes:
        raise SystemExit("no meshes: give --gt, or put ../shared/data beside the repository")
    names = args.names or args.priors
    providers = []
    for p in args.priors:
        fields, _ = load_priors_dir(p, need_flip=False)
        providers.append(LearnedProvider(fields, None))
    head = ["mesh", "R", "near share"] + [f"{n} recall / FPR / refined" for n in names]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    sums = {n: [] for n in names}
    for res in args.resolution:
        for spec in meshes:
            case = _prepare_case(spec, res, args.seed)
            v, f, lam = case["mc_verts"], case["mc_faces"], case["lam"]
            segs = feature_segments(case["gt_verts"], case["gt_feature_edges"])
            d, _, _ = distance_direction_to_feature(v, segs, lam)
            near = d <= BAND
            cells = [case["name"], str(res), f"{near.mean():.3f}"]
            for n, prov in zip(names, providers):
                out = prov.fields(v, f, lam)
                pred = out.stats["near"]
                rec, fpr = float(pred[near].mean()), float(pred[~near].mean())
                ref = float(out.refined[near].mean())
                sums[n].append((res, rec, fpr, ref))
                cells.append(f"{rec:.3f} / {fpr:.4f} / {ref:.3f}")
            lines.append("| " + " | ".join(cells) + " |")
            print(" ".join(cells), flush=True)
    for res in args.resolution:
        cells = ["**mean**", str(res), ""]
        for n in names:
            r = np.array([x[1:] for x in sums[n] if x[0] == res])
            cells.append(f"{r[:, 0].mean():.3f} / {r[:, 1].mean():.4f} / {r[:, 2].mean():.3f}")
        lines.append("| " + " | ".join(cells) + " |")
    print(write_markdown(args.out, "The near-feature band on the real meshes",
                         f"{len(meshes)} meshes as `prs bench` builds them (seed {args.seed}); recall / FPR of "
                         "the priors' near-band against GT d <= 2λ on the MC33 vertices, and the share of GT-near "
                         "vertices the refinement gives a target. Priors: " + ", ".join(
                             f"{n} = {p}" for n, p in zip(names, args.priors)),
                         "\n".join(lines), argv=argv))


if __name__ == "__main__":
    main()
