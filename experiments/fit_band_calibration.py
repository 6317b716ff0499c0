"""Fit the band head's recalibration map and store it in the fields prior's model card.

    .venv/bin/python experiments/fit_band_calibration.py --shapes 8 --resolutions 64 96 128 \
        --card prs_jax/weights/fields.msgpack.json

Per patch the band head is calibrated, but the probability fused over overlapping patches on a
full mesh is under-confident (experiments/results/calibration.md). This fits a monotone map from
the fused probability to the observed fraction of vertices within 2λ of a feature: pooled
adjacent violators over equal-width bins, on full uncollapsed MC33 meshes of train-split shapes
from dataset seed 9 (``split_seed("train", 9 * 10^6 + i)``; the shipped data used seeds 0-2, so
none of these shapes was trained on), all families. The map goes into the card as
``band_calibration`` (knots ``x``, ``y``, and where they came from). The remeshing decisions
never use it (they threshold the head's own probability at the card's ``band_threshold``); it
calibrates the per-vertex probability users get (``FeatureFields.band_probability``,
``prs remesh --save-fields``). ``experiments/calibration.py`` reports it on val shapes.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from prs_jax.coarse import split_cases
from prs_jax.fields import distance_direction_to_feature, feature_segments
from prs_jax.priors import load_priors_dir
from prs_jax.priors.inference import predict_fields
from prs_jax.results import git_commit
from prs_jax.shapes import ALL_FAMILIES
from prs_jax.train.evaluate import pav_blocks, reliability

FIRST = 9_000_000     # dataset seed 9 of the train split: never used for training data


def fit_map(prob, near, bins: int = 20):
    """Knots ``(x, y)`` of the monotone map: ``bins`` equal-width bins of ``prob`` (the empty ones
    dropped), their mean probability and observed near fraction, made non-decreasing (weighted
    by their counts), with flat ends at 0 and 1; x strictly increasing."""
    idx = np.minimum((np.asarray(prob) * bins).astype(int), bins - 1)
    count = np.bincount(idx, minlength=bins)
    full = count > 0
    x = (np.bincount(idx, prob, bins)[full] / count[full])
    y = np.repeat(*pav_blocks(np.bincount(idx, near.astype(np.float64), bins)[full] / count[full], count[full]))
    x, y = np.r_[0.0, x, 1.0], np.r_[y[0], y, y[-1]]
    keep = np.r_[True, np.diff(x) > 0]
    return x[keep], y[keep]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", type=int, default=8)
    ap.add_argument("--resolutions", type=int, nargs="+", default=[64, 96, 128])
    ap.add_argument("--priors", default="default")
    ap.add_argument("--card", required=True, help="the fields prior's model card (.json) to write the map into")
    ap.add_argument("--bins", type=int, default=20)
    args = ap.parse_args(argv)
    if not Path(args.card).is_file():
        raise SystemExit(f"fit_band_calibration: no model card {args.card}; give the fields prior's .json")
    fields, _ = load_priors_dir(args.priors, need_flip=False)
    probs, truth = [], []
    for res in args.resolutions:
        for shape, c in split_cases("train", args.shapes, resolution=res, first=FIRST, families=ALL_FAMILIES):
            d, _, _ = distance_direction_to_feature(c.mc_verts, feature_segments(c.gt_verts, c.gt_feature_edges),
                                                    c.voxel_size)
            pred = predict_fields(fields, c.mc_verts, c.mc_faces, c.voxel_size)
            if "band" not in pred:
                raise SystemExit("these priors have no band head: nothing to calibrate")
            probs.append(np.asarray(pred["band"], np.float64))
            truth.append(d <= 2.0)
            print(f"{shape.name} R={res}: {len(d)} vertices, {truth[-1].mean():.3f} near", flush=True)
    p, y = np.concatenate(probs), np.concatenate(truth)
    x, v = fit_map(p, y, args.bins)
    before = reliability(p, y, bins=10)[1]
    after = reliability(np.interp(p, x, v), y, bins=10)[1]
    card_path = Path(args.card)
    card = json.loads(card_path.read_text())
    card["band_calibration"] = dict(
        x=[round(float(a), 6) for a in x], y=[round(float(b), 6) for b in v],
        source=(f"fit_band_calibration.py: PAV over {args.bins} equal-width bins of the fused band probability "
                f"on {args.shapes} train-split shapes x {len(args.resolutions)} resolutions "
                f"({', '.join(map(str, args.resolutions))} voxels), dataset seed 9 (never trained on), all "
                f"families, {len(p)} vertices; ECE there {before:.3f} -> {after:.3f}"),
        commit=git_commit())
    card_path.write_text(json.dumps(card, indent=1) + "\n")
    print(f"band calibration: ECE {before:.3f} -> {after:.3f} on the fit data; knots written to {card_path}")


if __name__ == "__main__":
    main()
