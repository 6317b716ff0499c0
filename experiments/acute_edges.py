"""Why the refinement misses acute edges: the pair of sides, the gates, or the side fits.

    .venv/bin/python experiments/acute_edges.py --gt val:3 val:6 --resolution 64 \
        --out experiments/results/acute_edges_val64.md

A diagnostic on validation shapes, with the ground-truth near band (``d <= 2λ``), as
``refine_by_dihedral.py``. For the near vertices whose nearest true feature is acute (its two
faces' normals at least ``--min-dihedral`` degrees apart), split into convex and concave
edges, the table gives the share of targets within 0.05λ of the truth (good) and more than
0.5λ off (bad) for:

* the providers' refinement (``RefineConfig()``);
* the same with every gate off (no surface gate, no small ball, no local split);
* a perfect hint (the true target, tolerance 10λ) choosing among up to 4 sides: if no pair of
  fitted sides meets at the true edge, even this gives no good target, and the side fits
  themselves are wrong;

and the median signed distance (λ) from the ground truth of the MC33 vertices 2-5λ from such
an edge (the sides the refinement fits: a marching-cubes offset there would shift every
target). Nothing is tuned here.
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.spatial import cKDTree

from prs_jax.fields import ground_truth_snap
from prs_jax.metrics.features import edge_convexity, feature_dihedral
from prs_jax.results import write_markdown

VARIANTS = {
    "refinement (providers' settings)": (dict(), dict()),
    "every gate off": (dict(max_surface_dist=None, small_radius=None, split_rms=None), dict()),
    "perfect hint, 4 sides": (dict(), dict(n_sides=4, hint_tolerance=10.0, hint="truth")),
}


def measure(case, min_dihedral: float) -> list[dict]:
    import igl

    from prs_jax.priors.refine import RefineConfig, refine_snap_targets

    v, f, lam = case["mc_verts"], case["mc_faces"], case["lam"]
    gv, gf, ge = case["gt_verts"], case["gt_faces"], case["gt_feature_edges"]
    d, near, truth, seg = ground_truth_snap(v, gv, ge, lam)
    ang, _ = feature_dihedral(gv, gf, ge)
    convex = edge_convexity(gv, gf, ge)
    pts = np.concatenate([seg[:, 0] * (1 - t) + seg[:, 1] * t for t in np.linspace(0.0, 1.0, 11)])
    tree = cKDTree(pts)
    si = tree.query(truth)[1] % len(seg)
    dist, di = tree.query(v)
    di = di % len(seg)
    sd = igl.signed_distance(np.asarray(v, np.float64), np.asarray(gv, np.float64), np.asarray(gf, np.int64))[0] / lam
    rows = []
    for kind, cv in (("convex", True), ("concave", False)):
        k = near & (ang[si] >= min_dihedral) & (convex[si] == cv)
        if k.sum() < 10:
            continue
        side = (dist / lam > 2.0) & (dist / lam < 5.0) & (ang[di] >= min_dihedral) & (convex[di] == cv)
        row = dict(mesh=case["name"], kind=kind, near=int(k.sum()),
                   offset=float(np.median(sd[side])) if side.any() else np.nan)
        for name, (changes, kw) in VARIANTS.items():
            kw = dict(kw)
            if kw.get("hint") == "truth":
                kw["hint"] = truth
            tg, ok = refine_snap_targets(v, f, near, lam, **RefineConfig(**changes).kwargs(), **kw)
            err = np.linalg.norm(tg - truth, axis=1) / lam
            row[name] = (float(np.mean(ok[k] & (err[k] <= 0.05))), float(np.mean(ok[k] & (err[k] > 0.5))))
        rows.append(row)
        print(row, flush=True)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gt", nargs="+", required=True, help="val:I (or test:I / files), as prs bench takes")
    ap.add_argument("--resolution", type=int, default=64)
    ap.add_argument("--min-dihedral", type=float, default=120.0)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    from prs_jax.bench import _prepare_case

    rows = []
    for spec in args.gt:
        rows += measure(_prepare_case(spec, args.resolution, 0), args.min_dihedral)
    head = "| mesh | edges | near vertices | " + " | ".join(f"{n}: good / bad" for n in VARIANTS) + \
        " | MC33 side offset (λ) |"
    lines = [head, "| --- | --- | ---: | " + " | ".join("---" for _ in VARIANTS) + " | ---: |"]
    for r in rows:
        cells = " | ".join(f"{r[n][0]:.2f} / {r[n][1]:.2f}" for n in VARIANTS)
        lines.append(f"| {r['mesh']} | {r['kind']} | {r['near']} | {cells} | {r['offset']:+.3f} |")
    text = write_markdown(args.out, "Acute edges: what the refinement gets wrong",
                          f"MC33 at {args.resolution} voxels, seed-0 rotation, ground-truth band d <= 2λ; near "
                          f"vertices whose nearest true feature has normals at least {args.min_dihedral:g}° apart; "
                          "good: target within 0.05λ of the truth, bad: more than 0.5λ off.",
                          "\n".join(lines), argv=argv)
    print(text)


if __name__ == "__main__":
    main()
