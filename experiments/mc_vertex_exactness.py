"""How far the MC33 input's vertices lie from the true surface, by their distance to the nearest
true feature: the vertices are samples of the surface wherever the sampled distance field is
linear along their grid edge.

    .venv/bin/python experiments/mc_vertex_exactness.py --gt val:3 val:6 val:shell:0 val:knurl:0 \
        --resolution 64 --out experiments/results/mc_vertex_exactness_val64.md

Inputs are built as ``prs bench`` builds them (seed-0 rotation, MC33 of the exact distance
field). For each class of distance to the nearest true feature (λ), the table gives the vertices
and the shares within 0.01λ and 0.03λ of the ground-truth surface and more than 0.05λ off it;
``--by-dihedral`` splits the rows by the nearest feature's kind (convex or concave, its faces'
normals under 100° apart or more: near an acute edge a grid sample can be nearer the other
side). A diagnostic: it says which vertices inside the near-feature band a refinement could
trust as exact samples. Nothing is tuned here.
"""

from __future__ import annotations

import argparse

import numpy as np

from prs_jax.bench import _prepare_case, parse_gt_specs
from prs_jax.fields import feature_segments
from prs_jax.mesh.host import surface_distance_to
from prs_jax.metrics.features import edge_convexity, feature_dihedral, point_segment_distance_auto
from prs_jax.results import write_markdown

CLASSES = [(0.0, 0.5), (0.5, 1.0), (1.0, 2.0), (2.0, 4.0), (4.0, np.inf)]


# --by-dihedral: the nearest feature's kind (the angle between its faces' normals, convexity)
KINDS = [(0, 100, True, "convex, under 100°"), (0, 100, False, "concave, under 100°"),
         (100, 180, True, "convex, 100° or more"), (100, 180, False, "concave, 100° or more")]


def measure(case, by_dihedral: bool = False) -> list[dict]:
    v, lam = case["mc_verts"], case["lam"]
    seg = feature_segments(case["gt_verts"], case["gt_feature_edges"])
    # the distance to the nearest feature segment (λ) and that segment (one per feature edge)
    dist, _, si = point_segment_distance_auto(v, seg)
    d = dist / lam
    off = surface_distance_to(case["gt_verts"], case["gt_faces"])(v) / lam
    kinds = [(None, np.ones(len(v), bool))]
    if by_dihedral:
        ang, _ = feature_dihedral(case["gt_verts"], case["gt_faces"], case["gt_feature_edges"])
        convex = edge_convexity(case["gt_verts"], case["gt_faces"], case["gt_feature_edges"])
        kinds = [(name, (ang[si] >= lo) & (ang[si] < hi) & (convex[si] == cvx)) for lo, hi, cvx, name in KINDS]
    rows = []
    for name, sel in kinds:
        for lo, hi in CLASSES:
            k = sel & (d >= lo) & (d < hi)
            if k.sum() >= 20:
                rows.append(dict(mesh=case["name"], kind=name,
                                 cls=f"{lo:g}-{hi:g}λ" if np.isfinite(hi) else f"≥ {lo:g}λ",
                                 n=int(k.sum()), exact=float(np.mean(off[k] < 0.01)),
                                 close=float(np.mean(off[k] < 0.03)), far=float(np.mean(off[k] > 0.05)),
                                 median=float(np.median(off[k]))))
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gt", nargs="+", required=True, help="files or test:I / val:I / val:FAMILY:I, as prs bench takes")
    ap.add_argument("--resolution", type=int, default=64)
    ap.add_argument("--by-dihedral", action="store_true",
                    help="split each mesh's rows by the nearest feature's kind (convex or concave, "
                         "its normals under 100° apart or more)")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    rows = []
    for spec in parse_gt_specs(args.gt):
        rows += measure(_prepare_case(spec, args.resolution, 0), args.by_dihedral)
        print(rows[-1]["mesh"], flush=True)
    kind = " nearest feature |" if args.by_dihedral else ""
    lines = [f"| mesh |{kind} distance to the nearest feature | vertices | within 0.01λ of the surface "
             "| within 0.03λ | more than 0.05λ off | median distance (λ) |",
             "| --- |" + (" --- |" if kind else "") + " --- | ---: | ---: | ---: | ---: | ---: |"]
    lines += [f"| {r['mesh']} |" + (f" {r['kind']} |" if kind else "")
              + f" {r['cls']} | {r['n']} | {r['exact']:.2f} | {r['close']:.2f} | {r['far']:.2f} | {r['median']:.3f} |"
              for r in rows]
    print(write_markdown(args.out, "MC33 vertices on the true surface, by distance to a feature",
                         f"MC33 at {args.resolution} voxels of the exact distance field, seed-0 rotation; distances "
                         "to the ground-truth surface in λ; classes of fewer than 20 vertices are left out.",
                         "\n".join(lines), argv=argv))


if __name__ == "__main__":
    main()
