"""The re-snap after the flips (``RemeshConfig.resnap``) against the paper's single snap and
against a second full pass, on validation shapes, with warm timings.

    .venv/bin/python experiments/resnap_val.py --split val --shapes 4 --resolution 64 96

Each case runs every variant twice and keeps the second run's time, so compilation (paid by
whichever variant meets a new mesh size first) is not counted; the measures are the same on
both runs. Validation-split shapes, so the default is not chosen on the test split or the real
meshes. Writes experiments/results/resnap_val.md with the command and commit.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from prs_jax.coarse import split_cases
from prs_jax.metrics import format_table, surface_measures
from prs_jax.priors import load_priors_dir
from prs_jax.priors.providers import LearnedProvider
from prs_jax.remesh.pipeline import RemeshConfig, remesh
from prs_jax.results import write_markdown

KEYS = ("FN_2l", "F_2l", "FN_inf", "F_inf")
VARIANTS = (("one snap (the paper, --no-resnap)", dict(resnap=False)),
            ("re-snap after the flips (default)", dict()),
            ("2 passes, no re-snap (--passes 2 before)", dict(passes=2, resnap=False)),
            ("2 passes with re-snap (--passes 2)", dict(passes=2)))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--split", default="val", choices=["val", "test"])
    ap.add_argument("--shapes", type=int, default=4)
    ap.add_argument("--resolution", type=int, nargs="+", default=[64, 96])
    ap.add_argument("--priors", default="default")
    ap.add_argument("--out", default="experiments/results/resnap_val.md")
    args = ap.parse_args(argv)
    fields, flip = load_priors_dir(args.priors)
    rows, names = [], []
    for res in args.resolution:
        for shape, c in split_cases(args.split, args.shapes, resolution=res):
            gt = (c.gt_verts, c.gt_faces, c.gt_feature_edges)
            names.append(f"{shape.name}@{res}")
            for vname, overrides in VARIANTS:
                cfg = RemeshConfig(voxel_size=c.voxel_size, **overrides)
                secs = []
                for _ in range(2):
                    t0 = time.perf_counter()
                    out = remesh(c.mc_verts, c.mc_faces, LearnedProvider(fields, flip), cfg,
                                 log=lambda *a, **k: None)
                    secs.append(time.perf_counter() - t0)
                m = surface_measures(out["verts"], out["faces"], *gt, c.voxel_size, n_samples=100_000, seed=0)
                moved = out["report"].get("resnap", {}).get("applied", 0)
                rows.append(dict(res=res, shape=shape.name, method=vname, seconds=secs[1], resnapped=moved,
                                 **{k: float(m[k]) for k in KEYS}))
                print(f"{shape.name:>18}@{res} {vname:<42} " + " ".join(f"{k}={m[k]:.2f}" for k in KEYS)
                      + f" re-snapped={moved} t={secs[1]:.2f}s", flush=True)
    tables = []
    base = VARIANTS[0][0]
    for res in args.resolution:
        sel = [r for r in rows if r["res"] == res]
        t0 = {r["shape"]: r["seconds"] for r in sel if r["method"] == base}
        means = []
        for vname, _ in VARIANTS:
            mine = [r for r in sel if r["method"] == vname]
            means.append(dict(method=vname, **{k: float(np.mean([r[k] for r in mine])) for k in KEYS},
                              resnapped=float(np.mean([r["resnapped"] for r in mine])),
                              seconds=float(np.median([r["seconds"] for r in mine])),
                              time_ratio=float(np.median([r["seconds"] / t0[r["shape"]] for r in mine]))))
        tables.append(f"### R = {res}\n\n" + format_table(
            means, [(k, "max") for k in KEYS] + [("resnapped", None), ("seconds", None), ("time_ratio", None)],
            digits=2))
    print(write_markdown(args.out, "Re-snap after the flips, against one snap and two passes",
                         f"{args.shapes} {args.split}-split shapes per resolution ({', '.join(names)}), MC33 "
                         f"input, priors {args.priors}; F in %, means over shapes; `resnapped`: vertices the "
                         "re-snap moved (mean); `seconds`: median warm time per mesh (second run; this "
                         "machine, 2 CPU cores, nothing else running); `time_ratio`: median per-shape ratio "
                         f"to `{base}`.", "\n\n".join(tables), argv=argv))


if __name__ == "__main__":
    main()
