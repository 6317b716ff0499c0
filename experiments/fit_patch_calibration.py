"""Fit the fields prior's per-patch calibration on held-out patches and store it in its model card.

    .venv/bin/prs data make --split train --seed 9 --shapes 24 --families all --resolution 48 192 \
        --workers 2 --out /work/data/cal_s9
    .venv/bin/python experiments/fit_patch_calibration.py --data /work/data/cal_s9 \
        --card prs_jax/weights/fields.msgpack.json

The calibration patches are train-split shapes of dataset seed 9 (the shipped priors were trained
on seeds 0-2, and the validation split is a different split), so they are neither trained nor
scored on. Two things are fitted there:

* ``distance_calibration``: the distance head over-estimates d near features (on validation
  patches the median d̂ is 1.07λ where 0.75λ <= d < λ, 0.43λ where d < 0.25λ), so thresholding
  d̂ at λ misses a quarter of the vertices within λ. The map inverts the head's median response
  (median d̂ per bin of the true d, made monotone by pooled adjacent violators): through it the
  estimates are median-unbiased given the truth. Inference and ``prs eval-priors`` apply it per
  patch before fusion. The other monotone map, E[d | d̂] (least squares), was measured and
  rejected: on these patches it lowered Recall(λ) from 0.757 to 0.721 (it regresses towards the
  far majority), where the inverse median raises it to 0.874 and lowers the RMSE within 2λ.
* ``band_threshold``: the largest band-head probability whose recall of {d <= 2λ} reaches 0.95
  on these patches. It was chosen on patches of the training folders, whose recall is higher
  than held-out shapes', so on validation it gave 0.942.

With ``--val FOLDER...`` the card's ``validation`` measures are re-measured with the new map and
threshold (as ``experiments/finish_priors.py`` measures them). ``--dry-run`` prints the fit and its
measures and writes nothing.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from scipy.special import expit

from prs_jax.mesh.io import atomic_write_bytes
from prs_jax.params import TRUNCATION
from prs_jax.priors.weights import Prior, load_priors
from prs_jax.results import git_commit
from prs_jax.train.data import ShardDataset
from prs_jax.train.evaluate import band_measures, field_measures, pav_blocks, predict_split


def fit_distance_map(dhat, d, *, width: float = 0.05, top: float = TRUNCATION + 1.0):
    """Knots ``(x, y)`` of the inverse of the head's median response: bins of the true ``d`` of
    ``width`` λ from 0 to ``top`` (values beyond go to the last bin); per bin the median d̂, made
    non-decreasing in d by :func:`pav_blocks` (weighted by the counts), is x and the bin's mean d
    is y (bins pooled to one x share their weighted mean d), with a knot at (0, 0). Through it
    d̂ is median-unbiased: given the true d, half the mapped estimates lie on either side."""
    dhat, d = np.asarray(dhat, np.float64), np.asarray(d, np.float64)
    edges = np.arange(0.0, top + width / 2, width)
    nb = len(edges) - 1
    idx = np.clip(np.searchsorted(edges, d, side="right") - 1, 0, nb - 1)
    count = np.bincount(idx, minlength=nb)
    full = count > 0
    order = np.lexsort((dhat, idx))                  # by bin, then by d̂ within the bin
    start = np.r_[0, np.cumsum(count)[:-1]][full]
    n = count[full]
    lo, hi = dhat[order[start + (n - 1) // 2]], dhat[order[start + n // 2]]
    median = 0.5 * (lo + hi)
    mean_d = np.bincount(idx, d, nb)[full] / n
    h = np.repeat(*pav_blocks(median, n))
    x, inv = np.unique(h, return_inverse=True)
    y = np.bincount(inv, mean_d * n) / np.bincount(inv, n)
    x, y = np.r_[0.0, x], np.r_[0.0, y]
    keep = np.r_[True, np.diff(x) > 0]
    return x[keep], np.maximum.accumulate(y[keep])


def distance_measures(dhat, d) -> dict:
    near = d < 1.0
    return dict(recall=float(np.mean(dhat[near] < 1.0)), fpr=float(np.mean(dhat[~near] < 1.0)),
                rmse=float(np.sqrt(np.mean((dhat - d) ** 2))),
                rmse_near=float(np.sqrt(np.mean((dhat[d < 2.0] - d[d < 2.0]) ** 2))))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, nargs="+", help="held-out patch shard folder(s)")
    ap.add_argument("--card", required=True, help="the fields prior's model card (.json) to write into")
    ap.add_argument("--recall", type=float, default=0.95, help="band recall the threshold must reach")
    ap.add_argument("--val", nargs="+", help="validation shard folder(s): re-measure the card's validation")
    ap.add_argument("--dry-run", action="store_true")
    args = ap.parse_args(argv)
    card_path = Path(args.card)
    if not card_path.is_file():
        raise SystemExit(f"fit_patch_calibration: no model card {args.card}; give the fields prior's .json")
    prior = load_priors(str(card_path)[: -len(".json")])
    data = ":".join(args.data)
    try:
        held, val = ShardDataset(data, split="all"), args.val and ShardDataset(":".join(args.val), split="all")
    except FileNotFoundError as exc:
        raise SystemExit(f"fit_patch_calibration: {exc}") from None
    d, dh, bp, bl = [], [], [], []
    for batch, pred in predict_split([prior], held, calibrate=False):
        valid = batch["valid"][:, None] & batch["vertex_mask"]
        d.append(batch["distance"][valid])
        dh.append(pred["distance"][valid])
        if "band_logit" in pred:
            bp.append(expit(pred["band_logit"][valid].astype(np.float64)))
            bl.append(batch["distance"][valid] <= 2.0)
    d, dh = np.concatenate(d).astype(np.float64), np.concatenate(dh).astype(np.float64)
    x, y = fit_distance_map(dh, d)
    before, after = distance_measures(dh, d), distance_measures(np.interp(dh, x, y), d)
    print(f"{len(d)} vertices from {data}")
    print("distance on the fit data, head -> mapped: " + ", ".join(
        f"{k} {before[k]:.3f} -> {after[k]:.3f}" for k in before))
    card = json.loads(card_path.read_text())
    commit = git_commit()
    card["distance_calibration"] = dict(
        x=[round(float(a), 5) for a in x], y=[round(float(b), 5) for b in y],
        source=(f"fit_patch_calibration.py: inverse of the median d̂ per 0.05λ bin of d (PAV) on {len(d)} vertices "
                f"of held-out patches ({data}); there Recall(λ) {before['recall']:.3f} -> {after['recall']:.3f}, "
                f"FPR(λ) {before['fpr']:.3f} -> {after['fpr']:.3f}, RMSE {before['rmse']:.3f} -> {after['rmse']:.3f}"),
        commit=commit)
    if bp:
        bp, bl = np.concatenate(bp), np.concatenate(bl)
        m = band_measures(bp, bl, recall_target=args.recall)
        t = m["band_head_threshold_at_target"]
        print(f"band: threshold {card.get('band_threshold')} -> {t:.4f} (recall {m['band_head_recall_at_target']:.3f}, "
              f"FPR {m['band_head_fpr_at_target']:.3f} on the fit data)")
        card["band_threshold_previous"] = dict(value=card.get("band_threshold"),
                                               source=card.get("band_threshold_source"))
        card["band_threshold"] = round(float(t), 6)
        card["band_threshold_source"] = (
            f"fit_patch_calibration.py: the largest threshold with recall {args.recall} of d <= 2λ on {len(bp)} "
            f"vertices of held-out patches ({data}); FPR there {m['band_head_fpr_at_target']:.3f}")
    if args.val:
        new = Prior(*prior, card=card)
        band = dict(band_threshold=card["band_threshold"]) if "band_threshold" in card else {}
        pairs = list(predict_split([new], val))
        card["validation"] = dict(at_lambda=field_measures(pairs, threshold=1.0, **band),
                                  at_2lambda=field_measures(pairs, threshold=2.0, **band),
                                  patches=sum(int(b["valid"].sum()) for b, _ in pairs),
                                  distance="through distance_calibration", commit=commit)
        v = card["validation"]["at_lambda"]
        print("validation: " + ", ".join(f"{k} {v[k]:.3f}" for k in (
            "distance_recall", "distance_fpr", "distance_rmse", "snap_target_error_median",
            "band_head_recall", "band_head_fpr") if k in v))
    if args.dry_run:
        print("dry run: nothing written")
        return
    atomic_write_bytes(card_path, (json.dumps(card, indent=1, default=float) + "\n").encode())
    print(f"written to {card_path}")


if __name__ == "__main__":
    main()
