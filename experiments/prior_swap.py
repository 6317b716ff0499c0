"""Which prior limits PRS: learned and ground-truth fields crossed with learned and ground-truth
flip scores, on the full pipeline (defaults: no collapse, guard on).

    .venv/bin/python experiments/prior_swap.py --shapes 3 --resolution 96 [--priors DIR]

Rows: learned fields + learned flips (PRS), learned fields + oracle flips, oracle fields +
learned flips, both oracle (PRS-oracle), and learned fields without flips. The gap between a row
and PRS is what a perfect version of the swapped prior would add. Test-split shapes; writes
experiments/results/prior_swap.md with the command and commit.
"""

from __future__ import annotations

import argparse

import numpy as np

from prs_jax.coarse import split_cases
from prs_jax.metrics import format_table, surface_measures
from prs_jax.priors import load_priors_dir
from prs_jax.priors.providers import LearnedProvider, OracleProvider
from prs_jax.remesh.pipeline import RemeshConfig, remesh
from prs_jax.results import write_markdown

KEYS = ("F_2l", "FN_2l", "F_inf", "FN_inf")


class MixedProvider:
    """Fields from one provider, flip scores (and their threshold) from another."""

    def __init__(self, field_provider, flip_provider):
        self.fp, self.ip = field_provider, flip_provider
        self.name = f"{field_provider.name} fields + {flip_provider.name} flips"
        self.flip_threshold = flip_provider.flip_threshold

    def for_config(self, config):
        return MixedProvider(self.fp.for_config(config), self.ip.for_config(config))

    def fields(self, verts, faces, lam):
        return self.fp.fields(verts, faces, lam)

    def improvement(self, verts, faces, lam):
        return self.ip.improvement(verts, faces, lam)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", type=int, default=3)
    ap.add_argument("--first", type=int, default=0)
    ap.add_argument("--resolution", type=int, default=96)
    ap.add_argument("--priors", default="default")
    ap.add_argument("--samples", type=int, default=100_000)
    ap.add_argument("--out", default="experiments/results/prior_swap.md")
    args = ap.parse_args(argv)
    fields, flip = load_priors_dir(args.priors)
    rows, names = [], []
    for shape, c in split_cases("test", args.shapes, resolution=args.resolution, first=args.first):
        lam = c.voxel_size
        gt = (c.gt_verts, c.gt_faces, c.gt_feature_edges)
        learned, oracle = LearnedProvider(fields, flip), OracleProvider(*gt)
        names.append(shape.name)
        runs = [("learned fields + learned flips (PRS)", learned, {}),
                ("learned fields + oracle flips", MixedProvider(learned, oracle), {}),
                ("oracle fields + learned flips", MixedProvider(oracle, learned), {}),
                ("oracle fields + oracle flips (PRS-oracle)", oracle, {}),
                ("learned fields, no flips", learned, dict(flip=False))]
        for name, provider, overrides in runs:
            out = remesh(c.mc_verts, c.mc_faces, provider,
                         RemeshConfig(voxel_size=lam, **overrides), log=lambda *a, **k: None)
            m = surface_measures(out["verts"], out["faces"], *gt, lam, n_samples=args.samples, seed=0)
            rows.append(dict(method=name, shape=shape.name, **{k: float(m[k]) for k in KEYS}))
            print(f"{shape.name:>18} {name:<42} " + " ".join(f"{k}={m[k]:.1f}" for k in KEYS),
                  flush=True)
    methods = list(dict.fromkeys(r["method"] for r in rows))
    means = [dict(method=m, **{k: float(np.mean([r[k] for r in rows if r["method"] == m]))
                               for k in KEYS}) for m in methods]
    print(write_markdown(args.out, "Which prior limits PRS (learned and oracle priors crossed)",
                         f"{len(names)} test-split shapes ({', '.join(names)}), MC33 at "
                         f"{args.resolution} voxels, pipeline defaults; priors: {args.priors}; "
                         "F in %, means over shapes.",
                         format_table(means, [(k, "max") for k in KEYS]), argv=argv))


if __name__ == "__main__":
    main()
