"""Calibration of the near-feature band: is "P(d <= 2λ)" from the fields prior a probability?

    .venv/bin/python experiments/calibration.py --shapes 6 --resolutions 64 96 128

On full validation meshes (val split, uncollapsed MC33, the input `prs remesh` gives the prior),
each vertex gets the fused distance d̂ and the spread s of its patch estimates. Two confidence
models for "the vertex is within 2λ of a feature":

- ``gauss``: P = Φ((2 − d̂) / σ), σ = sqrt(s² + σ0²), σ0 fitted on the calibration half;
- ``isotonic``: P = a monotone (pooled-adjacent-violators) map of d̂, fitted on the calibration
  half;
- ``band head`` (priors trained with a band head): the head's fused probability itself, with
  nothing fitted;
- ``band head, card map``: that probability through the monotone map in the prior's card
  (``experiments/fit_band_calibration.py``, fitted on train-split shapes, not on these).

Shapes are split in two halves by index (fit on one, report on the other, so no vertex is scored
by a map fitted on it). Reports, on the evaluation half: AUROC of d̂, the expected calibration
error (ECE, 10 equal-width bins) and the reliability table of each model, and draws the
reliability diagram (experiments/results/calibration.png). Writes
experiments/results/calibration.md with the command and commit.
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.special import ndtr

from prs_jax.coarse import split_cases
from prs_jax.fields import distance_direction_to_feature, feature_segments
from prs_jax.priors import load_priors_dir
from prs_jax.priors.inference import predict_fields
from prs_jax.priors.weights import apply_map, card_band_threshold, card_map
from prs_jax.results import write_markdown
from prs_jax.train.evaluate import auroc, pav_blocks, reliability

BAND = 2.0
BINS = np.linspace(0.0, 1.0, 11)


def normal_cdf(x):
    return ndtr(x)


def gauss_prob(d, s, sigma0):
    return normal_cdf((BAND - d) / np.sqrt(s ** 2 + sigma0 ** 2))


def isotonic_fit(x, y):
    """Decreasing step map from x (d̂) to P(y): pooled adjacent violators on x sorted
    ascending, fitted so that P does not increase with d̂. Returns (knots, values)."""
    order = np.argsort(x)
    vals, sizes = pav_blocks(-y[order].astype(np.float64))   # non-increasing = PAV on -y
    return x[order][np.cumsum(sizes) - 1], -vals


def isotonic_prob(x, knots, values):
    idx = np.clip(np.searchsorted(knots, x, side="left"), 0, len(knots) - 1)
    return values[idx]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", type=int, default=6)
    ap.add_argument("--resolutions", type=int, nargs="+", default=[64, 96, 128])
    ap.add_argument("--priors", default="default")
    ap.add_argument("--out", default="experiments/results/calibration.md")
    ap.add_argument("--band-threshold", type=float, default=None,
                    help="also report recall/FPR of the band head at this threshold (default: the card's)")
    args = ap.parse_args(argv)
    fields, _ = load_priors_dir(args.priors, need_flip=False)
    halves = {0: [], 1: []}
    names = []
    for res in args.resolutions:
        for i, (shape, c) in enumerate(split_cases("val", args.shapes, resolution=res)):
            lam = c.voxel_size
            d, _, _ = distance_direction_to_feature(
                c.mc_verts, feature_segments(c.gt_verts, c.gt_feature_edges), lam)
            pred = predict_fields(fields, c.mc_verts, c.mc_faces, lam)
            head = pred.get("band")
            halves[i % 2].append((np.asarray(pred["distance"], np.float64),
                                  np.asarray(pred["distance_spread"], np.float64), d <= BAND,
                                  np.full(len(d), np.nan) if head is None else np.asarray(head, np.float64)))
            names.append(f"{shape.name}@{res}")
            print(f"{shape.name} R={res}: {len(d)} vertices, {np.mean(d <= BAND):.3f} near", flush=True)
    cat = {h: tuple(np.concatenate([x[k] for x in rows]) for k in range(4)) for h, rows in halves.items()}
    (dc, sc, yc, _), (de, se, ye, he) = cat[0], cat[1]
    # σ0 by grid search on the calibration half's log loss
    grid = np.exp(np.linspace(np.log(0.05), np.log(3.0), 40))

    def logloss(p, y):
        p = np.clip(p, 1e-6, 1 - 1e-6)
        return float(-np.mean(y * np.log(p) + (1 - y) * np.log(1 - p)))

    sigma0 = float(grid[np.argmin([logloss(gauss_prob(dc, sc, g), yc) for g in grid])])
    knots, values = isotonic_fit(dc, yc)
    models = {"gauss": gauss_prob(de, se, sigma0), "isotonic": isotonic_prob(de, knots, values),
              "hard d̂ <= 2": (de <= BAND).astype(np.float64)}
    shown = ["gauss", "isotonic"]
    if np.isfinite(he).all():
        # the band head's own fused probability: nothing fitted here
        models["band head"] = he
        shown.append("band head")
        cal = card_map(fields, "band_calibration")
        if cal is not None:
            # the card's map (experiments/fit_band_calibration.py, fitted on train-split shapes)
            models["band head, card map"] = np.clip(apply_map(he, cal), 0.0, 1.0)
            shown.append("band head, card map")
    lines = [f"AUROC of -d̂ for d <= 2λ: {auroc(-de, ye):.3f}; fitted σ0 = {sigma0:.3f}λ; "
             f"evaluation half: {len(de)} vertices, {ye.mean():.3f} near.", "",
             "| model | ECE | log loss | band recall at P >= 0.5 | FPR at P >= 0.5 |",
             "| --- | ---: | ---: | ---: | ---: |"]
    tables = {}
    for name, p in models.items():
        rows, ece = reliability(p, ye, bins=len(BINS) - 1)
        tables[name] = rows
        hit = p >= 0.5
        lines.append(f"| {name} | {ece:.3f} | {logloss(p, ye):.3f} | {hit[ye].mean():.3f} | "
                     f"{hit[~ye].mean():.4f} |")
    if "band head" in models:
        t = args.band_threshold if args.band_threshold is not None else card_band_threshold(fields)
        hit = he >= t
        lines += ["", f"Band head at its operating threshold {t:.3f}: recall {hit[ye].mean():.3f}, "
                      f"FPR {hit[~ye].mean():.4f} (full meshes, evaluation half)."]
    for name in shown:
        lines += ["", f"Reliability, {name}:", "", "| P bin | vertices | mean P | observed near |",
                  "| --- | ---: | ---: | ---: |"]
        lines += [f"| {lo:.1f}–{hi:.1f} | {n} | {c:.3f} | {f:.3f} |" for lo, hi, c, f, n in tables[name]]
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(4.5, 4.5))
        ax.plot([0, 1], [0, 1], "k:", lw=1, label="calibrated")
        for name in shown:
            r = tables[name]
            ax.plot([x[2] for x in r], [x[3] for x in r], "o-", label=name)
        ax.set_xlabel("predicted P(d ≤ 2λ)")
        ax.set_ylabel("observed fraction near")
        ax.set_title("near-feature band: reliability (val shapes)")
        ax.legend()
        fig.tight_layout()
        png = args.out.replace(".md", ".png")
        fig.savefig(png, dpi=110)
        lines += ["", f"![reliability diagram]({png.split('/')[-1]})"]
    except ImportError:
        pass
    print(write_markdown(args.out, "Calibration of the near-feature band",
                         f"{len(names)} val-split meshes ({', '.join(names)}); priors: "
                         f"{args.priors}; fit on even-indexed shapes, reported on odd ones.",
                         "\n".join(lines), argv=argv))


if __name__ == "__main__":
    main()
