"""The paper's Table 3: guided normal filtering (GNF) applied after MC33, NDC and PRS.

    .venv/bin/python experiments/gnf_after.py --bench OUT [OUT ...] --out experiments/results/gnf_after.md

Reads ``prs bench ... --methods MC33 NDC PRS --save-meshes`` runs: for every case it rebuilds the
ground truth from the row's spec (same rotation seed as the bench, so the features are exactly
the bench's), filters each saved mesh with :func:`prs_jax.baselines.guided_normal_filter`
(the benchmark's GNF settings) and scores it with the bench's measures. Writes one table per
resolution: each method with and without GNF (means over cases), with the command and commit.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np

from prs_jax.baselines import guided_normal_filter
from prs_jax.bench import _prepare_case, _safe_name, evaluate_pair
from prs_jax.mesh import load_mesh
from prs_jax.metrics import format_table
from prs_jax.results import write_csv, write_markdown

KEYS = ("F_inf", "F_2l", "FN_inf", "FN_2l", "chamfer")
FILES = {"MC33": "input_mc33.ply", "NDC": "NDC.ply", "PRS": "PRS.ply"}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bench", nargs="+", required=True)
    ap.add_argument("--out", default="experiments/results/gnf_after.md")
    ap.add_argument("--samples", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=0, help="the bench's --seed")
    ap.add_argument("--resolution", type=int, nargs="*", default=None,
                    help="only these resolutions (default: every case with saved meshes)")
    args = ap.parse_args(argv)
    cases = {}
    for b in map(Path, args.bench):
        for r in csv.DictReader(open(b / "results.csv")):
            folder = b / "meshes" / f"{_safe_name(r['shape'])}_r{r['resolution']}"
            keep = args.resolution is None or int(r["resolution"]) in args.resolution
            if r["status"] == "ok" and folder.exists() and keep:
                cases[(r["spec"], int(r["resolution"]))] = (r["shape"], folder)
    rows = []
    for (spec, res), (shape, folder) in sorted(cases.items()):
        case = _prepare_case(spec, res, args.seed)
        gt = (case["gt_verts"], case["gt_faces"], case["gt_feature_edges"], case["lam"])
        for method, file in FILES.items():
            if not (folder / file).exists():
                continue
            v, f = load_mesh(folder / file)
            for name, (mv, mf) in ((method, (v, f)),
                                   (f"{method} + GNF", guided_normal_filter(mc_verts=v, mc_faces=f))):
                m = evaluate_pair(mv, mf, *gt, n_samples=args.samples, seed=args.seed)
                rows.append(dict(shape=shape, resolution=res, method=name,
                                 **{k: float(m[k]) for k in KEYS}))
                print(f"{shape:>24} R={res} {name:<10} " + " ".join(f"{k}={rows[-1][k]:.1f}"
                                                                   for k in KEYS), flush=True)
    out = Path(args.out)
    write_csv(out.with_suffix(".csv"), rows)
    parts = []
    for res in sorted({r["resolution"] for r in rows}):
        sel = [r for r in rows if r["resolution"] == res]
        methods = list(dict.fromkeys(r["method"] for r in sel))
        means = [dict(method=m, **{k: float(np.mean([r[k] for r in sel if r["method"] == m]))
                                   for k in KEYS},
                      n=sum(r["method"] == m for r in sel)) for m in methods]
        for r in means:
            r["chamfer"] *= 100
        parts.append(f"## R = {res}\n\n" + format_table(
            means, [(k, "min" if k == "chamfer" else "max") for k in KEYS] + [("n", None)]))
    shapes = sorted({r["shape"] for r in rows})
    print(write_markdown(out, "GNF after MC33, NDC and PRS (the paper's Table 3)",
                         f"Cases: {len(shapes)} meshes ({', '.join(shapes)}) from "
                         f"{', '.join(args.bench)}; F in %, chamfer in hundredths of λ; means "
                         "over cases; GNF with the benchmark's settings.", "\n\n".join(parts),
                         argv=argv))


if __name__ == "__main__":
    main()
