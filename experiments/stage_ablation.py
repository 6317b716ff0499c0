"""The paper's Table 4 at our defaults: stages switched on one by one, learned priors beside the
oracle (ground-truth fields and flip scores).

    .venv/bin/python experiments/stage_ablation.py --shapes 2 --resolution 96

Rows per provider: snap only; snap + flips; snap + flips + postprocess (the default pipeline,
guard on, no collapse); the same without the guard; and the paper's pipeline (33% collapse, no
guard). Test-split shapes; writes experiments/results/stage_ablation.md with the command and
commit.
"""

from __future__ import annotations

import argparse

import numpy as np

from prs_jax.bench import _PAPER_PIPELINE
from prs_jax.coarse import split_cases
from prs_jax.metrics import format_table, surface_measures
from prs_jax.priors import load_priors_dir
from prs_jax.priors.providers import LearnedProvider, OracleProvider
from prs_jax.remesh.pipeline import RemeshConfig, remesh
from prs_jax.results import write_markdown

KEYS = ("FN_2l", "F_2l", "FN_inf", "F_inf")
STAGES = (("snap only", dict(flip=False, post=False)),
          ("snap + flips", dict(post=False)),
          ("snap + flips + post (default)", dict()),
          ("default without the guard", dict(guard=None)),
          ("paper pipeline (collapse, no guard)", _PAPER_PIPELINE))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", type=int, default=2)
    ap.add_argument("--resolution", type=int, default=96)
    ap.add_argument("--out", default="experiments/results/stage_ablation.md")
    args = ap.parse_args(argv)
    fields, flip = load_priors_dir("default")
    rows, names = [], []
    for shape, c in split_cases("test", args.shapes, resolution=args.resolution):
        gt = (c.gt_verts, c.gt_faces, c.gt_feature_edges)
        names.append(shape.name)
        m0 = surface_measures(c.mc_verts, c.mc_faces, *gt, c.voxel_size, n_samples=100_000, seed=0)
        rows.append(dict(method="MC33 input", **{k: float(m0[k]) for k in KEYS}))
        for pname, prov in (("learned", LearnedProvider(fields, flip)), ("oracle", OracleProvider(*gt))):
            for sname, overrides in STAGES:
                out = remesh(c.mc_verts, c.mc_faces, prov,
                             RemeshConfig(voxel_size=c.voxel_size, **overrides), log=lambda *a, **k: None)
                m = surface_measures(out["verts"], out["faces"], *gt, c.voxel_size,
                                     n_samples=100_000, seed=0)
                rows.append(dict(method=f"{pname}: {sname}", **{k: float(m[k]) for k in KEYS}))
                print(f"{shape.name:>18} {pname}: {sname:<36} " +
                      " ".join(f"{k}={m[k]:.1f}" for k in KEYS), flush=True)
    methods = list(dict.fromkeys(r["method"] for r in rows))
    means = [dict(method=m, **{k: float(np.mean([r[k] for r in rows if r["method"] == m]))
                               for k in KEYS}) for m in methods]
    print(write_markdown(args.out, "Stage ablation, learned priors beside the oracle (Table 4)",
                         f"{len(names)} test-split shapes ({', '.join(names)}), MC33 at "
                         f"{args.resolution} voxels; F in %, means over shapes.",
                         format_table(means, [(k, "max") for k in KEYS]), argv=argv))


if __name__ == "__main__":
    main()
