"""Which cheap signals tell a wrong refined target from a good one: the share of each that a
withdrawal rule at a threshold would drop.

    .venv/bin/python experiments/target_signals.py --gt val:facets:0-5 --resolution 64 \
        --out experiments/results/target_signals_facets64.md

With the ground-truth band and the providers' refinement without its facet rule
(``RefineConfig(facet_radius=None)``), every refined target is labelled good (within 0.05λ of
the true snap target) or bad (more than 0.5λ off). Then four signals are measured, each as a
rule that withdraws the target:

- the move: how far the target is from its vertex (λ);
- the 4λ ball: how far the target is from what the refinement in 4λ balls alone finds (λ;
  no target there counts as infinitely far);
- the neighbours' line: how far the target is from the line fitted (PCA) to the targets of the
  targeted vertices within 2.5λ (λ; fewer than 4 of them counts as infinitely far);
- the facet rule: whether the refinement with ``facet_radius`` (λ) withdraws the target or gives
  another one (input vertices past both side planes between them, ``docs/decisions/facet-rule.md``).

For each signal and threshold, the table gives the shares of the bad and of the good targets
the rule would withdraw. A good rule withdraws many bad targets and few good ones. This is a
diagnostic on validation shapes; the rule itself must be measured in the pipeline.
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.spatial import cKDTree

from prs_jax.bench import _prepare_case, parse_gt_specs
from prs_jax.fields import ground_truth_snap
from prs_jax.priors.refine import RefineConfig, refine_snap_targets
from prs_jax.results import write_markdown

THRESHOLDS = {"move": (1.0, 1.5, 2.0), "4λ ball": (0.02, 0.05, 0.2), "neighbours' line": (0.2, 0.5, 0.75),
              "facet rule": (0.0,)}
FACET_RADII = (1.5, 2.0, 3.0)


def signals(case) -> tuple[dict, np.ndarray]:
    v, f, lam = case["mc_verts"], case["mc_faces"], case["lam"]
    _, near, truth, _ = ground_truth_snap(v, case["gt_verts"], case["gt_feature_edges"], lam)
    kw = RefineConfig(facet_radius=None).kwargs()
    tg, ok = refine_snap_targets(v, f, near, lam, **kw)
    small, ok_small = refine_snap_targets(v, f, near, lam, **dict(kw, radius=4.0, small_radius=None))
    idx = np.nonzero(ok)[0]
    err = np.linalg.norm(tg[idx] - truth[idx], axis=1) / lam
    move = np.linalg.norm(tg[idx] - v[idx], axis=1) / lam
    ball = np.where(ok_small[idx], np.linalg.norm(tg[idx] - small[idx], axis=1) / lam, np.inf)
    out = {"move": move, "4λ ball": ball, "neighbours' line": _line_residual(v[idx], tg[idx], lam)}
    for radius in FACET_RADII:
        tf, okf = refine_snap_targets(v, f, near, lam, **dict(kw, facet_radius=radius))
        changed = ~okf[idx] | (np.linalg.norm(tf[idx] - tg[idx], axis=1) > 1e-9 * lam)
        out[f"facet rule {radius:g}λ"] = changed.astype(np.float64)
    return out, err


def _line_residual(points, targets, lam, *, radius: float = 2.5, k: int = 64) -> np.ndarray:
    """Per target, its distance (λ) from the line fitted (PCA) to the targets of the vertices
    within ``radius`` λ of its vertex (at most ``k``, itself included); inf with fewer than 4.
    Vectorised over padded neighbour lists."""
    dist, nb = cKDTree(points).query(points, k=min(k, len(points)), distance_upper_bound=radius * lam)
    dist, nb = np.atleast_2d(dist), np.atleast_2d(nb)
    w = np.isfinite(dist).astype(np.float64)                           # [T, K]
    pts = targets[np.minimum(nb, len(points) - 1)]                     # [T, K, 3]
    cnt = w.sum(1)
    mean = np.einsum("tk,tkd->td", w, pts) / cnt[:, None]
    cen = (pts - mean[:, None]) * w[..., None]
    axis = np.linalg.eigh(np.einsum("tki,tkj->tij", cen, cen))[1][:, :, -1]   # the main direction
    x = targets - mean
    off = np.linalg.norm(x - np.einsum("td,td->t", x, axis)[:, None] * axis, axis=1) / lam
    return np.where(cnt >= 4, off, np.inf)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gt", nargs="+", required=True, help="files or test:I / val:I / val:FAMILY:A-B")
    ap.add_argument("--resolution", type=int, default=64)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    parts, errs = [], []
    for spec in parse_gt_specs(args.gt):
        s, e = signals(_prepare_case(spec, args.resolution, 0))
        parts.append(s)
        errs.append(e)
        print(spec, len(e), flush=True)
    err = np.concatenate(errs)
    bad, good = err > 0.5, err <= 0.05
    lines = [f"{len(err)} refined targets: {bad.mean():.3f} bad (more than 0.5λ off), {good.mean():.3f} good "
             "(within 0.05λ).", "", "| signal | withdrawn above (λ) | share of the bad withdrawn | "
             "share of the good withdrawn |", "| --- | ---: | ---: | ---: |"]
    for name, thresholds in THRESHOLDS.items():
        for key in [k for k in parts[0] if k.startswith(name)]:
            x = np.concatenate([p[key] for p in parts])
            for t in thresholds:
                drop = x > t
                lines.append(f"| {key} | {t:g} | {drop[bad].mean():.2f} | {drop[good].mean():.2f} |")
    print(write_markdown(args.out, "Signals of a wrong refined target",
                         f"MC33 at {args.resolution} voxels, seed-0 rotation, ground-truth band, the providers' "
                         "refinement settings without the facet rule; shares of the bad and the good targets "
                         "each rule would withdraw.",
                         "\n".join(lines), argv=argv))


if __name__ == "__main__":
    main()
