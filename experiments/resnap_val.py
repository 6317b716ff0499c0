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
from pathlib import Path

import numpy as np
from second_pass import MEASURES, measure_variants  # the same cases, runs and scores (beside this file)

from prs_jax.metrics import format_table
from prs_jax.results import write_markdown

REPO = Path(__file__).resolve().parents[1]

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
    rows, names = measure_variants(args.split, args.shapes, args.resolution, args.priors,
                                   [("learned", label, ov) for label, ov in VARIANTS], repeats=2,
                                   mc_row=False, log=lambda msg: print(msg, flush=True))
    tables = []
    base = VARIANTS[0][0]
    for res in args.resolution:
        sel = [r for r in rows if r["res"] == res]
        t0 = {r["shape"]: r["seconds"] for r in sel if r["method"] == base}
        means = []
        for vname, _ in VARIANTS:
            mine = [r for r in sel if r["method"] == vname]
            means.append(dict(method=vname, **{k: float(np.mean([r[k] for r in mine])) for k in MEASURES},
                              resnapped=float(np.mean([r["resnapped"] for r in mine])),
                              seconds=float(np.median([r["seconds"] for r in mine])),
                              time_ratio=float(np.median([r["seconds"] / t0[r["shape"]] for r in mine]))))
        tables.append(f"### R = {res}\n\n" + format_table(
            means, [(k, "max") for k in MEASURES] + [("resnapped", None), ("seconds", None), ("time_ratio", None)],
            digits=2))
    print(write_markdown(args.out, "Re-snap after the flips, against one snap and two passes",
                         f"{args.shapes} {args.split}-split shapes per resolution ({', '.join(names)}), MC33 "
                         f"input, priors {args.priors}; F in %, means over shapes; `resnapped`: vertices the "
                         "re-snap moved (mean); `seconds`: median warm time per mesh (second run; this "
                         "machine, 2 CPU cores, nothing else running); `time_ratio`: median per-shape ratio "
                         f"to `{base}`.", "\n\n".join(tables), argv=argv))


if __name__ == "__main__":
    main()
