"""Where the band head's false positives lie: per folder and per shape family, the FPR at recall
0.95 (the band target's measure) split by the true distance of the false positives, and the FPR
when a margin just outside the band is not counted.

    .venv/bin/python experiments/band_errors.py --data DATA/val_v1_64 DATA/val_extra_64 ... \
        [--priors prs_jax/weights/fields.msgpack] [--margin 1.0] [--out experiments/results/band_errors.md]

For every folder the threshold is the one whose recall on that folder is 0.95 (threshold-free, as
``band FPR at recall 0.95`` in ``priors_by_resolution.md``); per family the same folder threshold
is used, so the rows add up to the folder's. Columns: the FPR; the share of the false positives
with 2λ < d ≤ 3λ, 3λ < d < 4λ (the truncation ε) and d ≥ ε; the FPR with the vertices at
2λ < d ≤ 2λ + margin left out (neither positive nor negative: the ring where a band boundary off by
under one voxel is no error the remeshing can see, because the refinement fits its sides by planes
and a vertex one λ further out lies on the same plane); and the recall on the band's inner half
(d ≤ λ), which the snap needs most.
"""
from __future__ import annotations

import argparse
import os

import numpy as np
from scipy.special import expit

from prs_jax.priors.weights import load_priors
from prs_jax.results import write_markdown
from prs_jax.train.data import ShardDataset
from prs_jax.train.evaluate import false_positive_shares, predict_split, shape_families, threshold_at_recall

BAND = 2.0


def collect(priors, folder: str):
    """(probability, true distance, family) of every real vertex of every patch in ``folder``."""
    fams = shape_families(folder)
    p, d, f = [], [], []
    for batch, pred in predict_split(priors, ShardDataset(folder, split="all")):
        valid = batch["valid"][:, None] & batch["vertex_mask"]
        fam = np.array([fams.get(int(s), "?") for s in batch["shape_id"]])
        p.append(expit(pred["band_logit"].astype(np.float64))[valid])
        d.append(batch["distance"][valid])
        f.append(np.broadcast_to(fam[:, None], valid.shape)[valid])
    return np.concatenate(p), np.concatenate(d), np.concatenate(f)


def row(p, d, t: float, margin: float) -> list[float]:
    pos, neg = d <= BAND, d > BAND
    hit = p >= t
    outer = neg & (d > BAND + margin)
    return [float(hit[pos].mean()) if pos.any() else np.nan,
            float(hit[neg].sum() / max(neg.sum(), 1)),
            *false_positive_shares(p, d, t, band=BAND),
            float(hit[outer].sum() / max(outer.sum(), 1)),
            float(hit[d <= 1.0].mean()) if (d <= 1.0).any() else np.nan,
            int(pos.sum()), int(neg.sum())]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", nargs="+", required=True, help="shard folders (one row group each)")
    ap.add_argument("--priors", default="prs_jax/weights/fields.msgpack")
    ap.add_argument("--margin", type=float, default=1.0, help="λ outside the band not counted in 'FPR beyond margin'")
    ap.add_argument("--out", default="experiments/results/band_errors.md")
    args = ap.parse_args(argv)
    priors = [load_priors(args.priors)]
    m = f"{args.margin:g}"
    head = ["folder", "family", "recall", "FPR", "FP at 2-3λ", "FP at 3-4λ", "FP at ≥4λ",
            f"FPR beyond {2 + args.margin:g}λ", "recall d ≤ λ", "band vertices", "other vertices"]
    lines = ["| " + " | ".join(head) + " |", "| --- | --- | " + " | ".join("---:" for _ in head[2:]) + " |"]
    for folder in args.data:
        p, d, f = collect(priors, folder)
        t = threshold_at_recall(p, d <= BAND)
        name = os.path.basename(folder.rstrip("/"))
        groups = [("all", np.ones(len(p), bool))] + [(fam, f == fam) for fam in sorted(set(f))]
        for fam, sel in groups:
            cells = row(p[sel], d[sel], t, args.margin)
            txt = [f"{c:.3f}" for c in cells[:7]] + [str(c) for c in cells[7:]]
            lines.append(f"| {name} | {fam if fam != 'all' else f'**all** (t = {t:.3f})'} | " + " | ".join(txt) + " |")
            print(lines[-1], flush=True)
    print(write_markdown(args.out, "Band head: where the false positives lie",
                         f"Priors `{args.priors}`. Per folder, the threshold t whose recall on that folder is "
                         f"0.95; families use their folder's t. 'FP at ...' are shares of the false "
                         f"positives by true distance; 'FPR beyond {2 + args.margin:g}λ' leaves the vertices "
                         f"at 2λ < d ≤ {2 + args.margin:g}λ out (margin {m}λ).", "\n".join(lines), argv=argv))


if __name__ == "__main__":
    main()
