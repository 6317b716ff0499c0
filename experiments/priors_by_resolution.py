"""Validation measures of the shipped fields prior at fixed resolutions (the band target asks
for them "at 64, 96 and 128 voxels"; the validation folders the model card reports sample
48-192 voxels per shape and pool them).

    prs data make --split val --shapes 16 --families v1 --resolution R --out DATA/val_v1_R
    prs data make --split val --shapes 12 --families extra --resolution R --out DATA/val_extra_R
    .venv/bin/python experiments/priors_by_resolution.py --data 64=DATA/val_v1_64,DATA/val_extra_64 \
        96=... 128=... [--priors prs_jax/weights/fields.msgpack]

Each ``NAME=FOLDER[,FOLDER]`` is one column group; rows per folder (original / newer families)
and pooled. Band measures at the card's operating threshold; distances through the card's map
(what the remeshing uses). Writes experiments/results/priors_by_resolution.md with the command
and commit.
"""

from __future__ import annotations

import argparse
import os

from prs_jax.priors.weights import card_band_threshold, load_priors
from prs_jax.results import write_markdown
from prs_jax.train.data import ShardDataset
from prs_jax.train.evaluate import evaluate

COLUMNS = (("band recall", "band_head_recall"), ("band FPR", "band_head_fpr"),
           ("band FPR at recall 0.95", "band_head_fpr_at_target"),
           ("band AUROC", "band_head_auroc"), ("band ECE", "band_head_ece"),
           ("Recall(λ)", "distance_recall"), ("FPR(λ)", "distance_fpr"),
           ("snap-target error, median (λ)", "snap_target_error_median"),
           ("direction Recall(10°)", "direction_recall"))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", nargs="+", required=True, help="NAME=FOLDER[,FOLDER...]")
    ap.add_argument("--priors", default="prs_jax/weights/fields.msgpack")
    ap.add_argument("--out", default="experiments/results/priors_by_resolution.md")
    args = ap.parse_args(argv)
    priors = [load_priors(args.priors)]
    threshold = card_band_threshold(priors)
    lines = ["| resolution | folder | shapes | " + " | ".join(c for c, _ in COLUMNS) + " |",
             "| --- | --- | ---: | " + " | ".join("---:" for _ in COLUMNS) + " |"]
    for spec in args.data:
        name, _, folders = spec.partition("=")
        folders = [f for f in folders.split(",") if f]
        if not name or not folders:
            raise SystemExit(f"--data {spec!r}: expected NAME=FOLDER[,FOLDER]")
        for label, group in [(os.path.basename(f), [f]) for f in folders] + (
                [("pooled", folders)] if len(folders) > 1 else []):
            ds = ShardDataset(os.pathsep.join(group), split="all")
            res = evaluate(priors, ds, band_threshold=threshold)
            shapes = sum(sum(1 for line in open(os.path.join(f, "shapes.jsonl")) if line.strip()) for f in group)
            cells = " | ".join(f"{res.get(k, float('nan')):.3f}" for _, k in COLUMNS)
            lines.append(f"| {name} | {label} | {shapes} | {cells} |")
            print(lines[-1], flush=True)
    print(write_markdown(args.out, "Fields prior at fixed resolutions (validation split)",
                         f"Priors `{args.priors}`; band at the card threshold {threshold:g}; distances "
                         "through the card's map. Targets (the band target): band recall >= 0.95 at FPR <= "
                         "0.03; Recall(λ) >= 0.85 at FPR(λ) <= 0.10.", "\n".join(lines), argv=argv))


if __name__ == "__main__":
    main()
