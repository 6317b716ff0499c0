"""Why the refinement gives a near vertex no target: how many sides it can fit around it.

    .venv/bin/python experiments/missed_sides.py --gt val:rounded:0-3 --resolution 64 \
        --out experiments/results/missed_sides_rounded64.md

A diagnostic on validation shapes. With the ground-truth band (as ``refine_by_dihedral.py``
runs it) and the providers' refinement settings (``--variant`` as there), every near vertex
that gets no target is counted by the sides the refinement could fit around it: the (vertex,
side) groups of at least ``min_points`` points in the 8λ ball and in the 4λ ball, after the
ball-local split. A vertex with fewer than two such sides in both balls cannot get a target from
any pair rule: its feature's second side is missing from the input's sides (covered by the band,
or narrower than the points a fit needs), so a better split or a better fit of the sides that
are there cannot give it one.
"""

from __future__ import annotations

import argparse

import numpy as np
from refine_by_dihedral import CLASSES, parse_variant  # the same classes and variant syntax
from scipy.spatial import cKDTree

from prs_jax.fields import ground_truth_snap
from prs_jax.metrics.features import feature_dihedral
from prs_jax.priors import refine as R
from prs_jax.results import write_markdown


def fit_able_sides(verts, faces, near, lam, refine: R.RefineConfig) -> tuple[np.ndarray, dict]:
    """The refinement's targets (``ok bool[V]``) and, per ball radius (λ), ``i64[V]``: how many
    sides around each queried vertex can be fitted (groups of at least ``min_points`` points,
    after the split), as the refinement's own chunks find them (-1: not queried at that radius)."""
    counts: dict = {}
    inner = R._targets_chunk

    def counting(v, vlab, side_idx, tree, qi, ref, lam_, radius, **kw):
        fit = R._side_groups(v, vlab, side_idx, tree, qi, lam_, radius, min_points=kw["min_points"], vn=kw["vn"],
                             split_rms=kw["split_rms"], split_gain=kw["split_gain"],
                             split_spread_deg=kw["split_spread_deg"])
        out = counts.setdefault(radius, np.full(len(v), -1, np.int64))
        out[qi] = 0 if fit is None else np.bincount(fit["gq"][fit["good"]], minlength=len(qi))
        return inner(v, vlab, side_idx, tree, qi, ref, lam_, radius, **kw)

    R._targets_chunk = counting
    try:
        _, ok = R.refine_snap_targets(verts, faces, near, lam, **refine.kwargs())
    finally:
        R._targets_chunk = inner
    return ok, counts


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gt", nargs="+", required=True, help="bench specs (val:FAMILY:I, val:I, files)")
    ap.add_argument("--resolution", type=int, default=64)
    ap.add_argument("--variant", default="default", help="refinement settings, as refine_by_dihedral.py takes")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    from prs_jax.bench import _prepare_case, parse_gt_specs

    _, refine = parse_variant(args.variant)
    pooled = {}
    for spec in parse_gt_specs(args.gt):
        c = _prepare_case(spec, args.resolution, 0)
        v, f, lam = c["mc_verts"], c["mc_faces"], c["lam"]
        _, near, truth, seg = ground_truth_snap(v, c["gt_verts"], c["gt_feature_edges"], lam)
        ang, _ = feature_dihedral(c["gt_verts"], c["gt_faces"], c["gt_feature_edges"])
        ts = np.linspace(0.0, 1.0, 11)
        pts = np.concatenate([seg[:, 0] * (1 - t) + seg[:, 1] * t for t in ts])
        vang = ang[cKDTree(pts).query(truth)[1] % len(seg)]
        ok, counts = fit_able_sides(v, f, near, lam, refine)
        large = counts.get(8.0, np.full(len(v), -1))
        small = counts.get(4.0, np.full(len(v), -1))
        one_side = (large < 2) & (small < 2)
        for lo, hi in [(0, 180)] + CLASSES:
            k = near & (vang >= lo) & (vang < hi)
            p = pooled.setdefault(f"{lo}-{hi}°" if hi < 180 or lo else "all", [0, 0, 0])
            p[0] += int(k.sum())
            p[1] += int((k & ~ok).sum())
            p[2] += int((k & ~ok & one_side).sum())
        print(c["name"], flush=True)
    lines = ["| dihedral | near vertices | missed | missed with under two fit-able sides in both balls |",
             "| --- | ---: | ---: | ---: |"]
    for cls, (n, miss, one) in pooled.items():
        lines.append(f"| {cls} | {n} | {miss} ({miss / max(n, 1):.3f}) | "
                     f"{one} ({one / max(miss, 1):.3f} of the missed) |")
    text = write_markdown(args.out, "Missed targets by the sides the refinement can fit",
                          f"MC33 at {args.resolution} voxels, no collapse, ground-truth band d <= 2λ, refinement "
                          f"`{args.variant}`; pooled over {', '.join(args.gt)}. A side is fit-able when its "
                          "(vertex, side) group has at least min_points points in the ball.",
                          "\n".join(lines), argv=argv)
    print(text)


if __name__ == "__main__":
    main()
