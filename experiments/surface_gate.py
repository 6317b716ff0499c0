"""How far refined snap targets lie from the input surface, for good and for bad targets.

    .venv/bin/python experiments/surface_gate.py --split val --shapes 16 --resolution 64 [--gate 0.6 0.65 0.7]

Marching cubes cuts a sharp edge by a fraction of a voxel, so a true feature point lies near the
MC33 mesh. Two fitted sides that meet well outside it (a chamfer, or the end face of a thin wall,
that the band covers entirely, so its own side is missing) give a virtual edge. This measures,
with the ground-truth band (d <= 2λ) on shapes of a split, the distance from each refined target
to the MC33 surface, for targets within 0.05λ of the truth ("good"), more than 0.5λ off ("bad")
and in between, and what share of each a gate at each distance withdraws. It chose
``prs_jax.priors.refine.REFINE_MAX_SURFACE_DIST``. Writes experiments/results/surface_gate_val.md
unless ``--out`` says otherwise.
"""

from __future__ import annotations

import argparse

import numpy as np

from prs_jax.coarse import split_cases
from prs_jax.fields import ground_truth_snap
from prs_jax.mesh.host import surface_distance
from prs_jax.priors.refine import refine_snap_targets
from prs_jax.results import write_markdown
from prs_jax.shapes import ALL_FAMILIES


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--split", default="val", choices=["val", "test"])
    ap.add_argument("--shapes", type=int, default=16)
    ap.add_argument("--resolution", type=int, nargs="+", default=[64])
    ap.add_argument("--gate", type=float, nargs="+", default=[0.5, 0.6, 0.65, 0.7, 0.8])
    ap.add_argument("--out", default="experiments/results/surface_gate_val.md")
    args = ap.parse_args(argv)
    sections = []
    for res in args.resolution:
        err_all, dist_all, truth_all, names = [], [], [], []
        for shape, c in split_cases(args.split, args.shapes, resolution=res, families=ALL_FAMILIES):
            v, f, lam = c.mc_verts, np.asarray(c.mc_faces, np.int64), c.voxel_size
            _, near, truth, _ = ground_truth_snap(v, c.gt_verts, c.gt_feature_edges, lam)
            # the providers' refinement settings, without the gate
            tg, ok = refine_snap_targets(v, f, near, lam, side_normal_deg=3.0, small_radius=4.0, split_rms=0.1)
            sel = np.nonzero(near & ok)[0]
            err_all.append(np.linalg.norm(tg[sel] - truth[sel], axis=1) / lam)
            dist_all.append(surface_distance(tg[sel], v, f) / lam)
            truth_all.append(surface_distance(truth[sel], v, f) / lam)
            names.append(shape.name)
            print(f"R={res} {shape.name}: {len(sel)} targets", flush=True)
        err, dist, tdist = (np.concatenate(x) for x in (err_all, dist_all, truth_all))
        good, bad = err <= 0.05, err > 0.5
        mid = ~good & ~bad
        q = np.quantile(dist[good], [0.5, 0.9, 0.99, 0.999])
        lines = [f"**R = {res}** ({len(names)} shapes: {', '.join(names)}): {good.sum()} good targets "
                 f"(within 0.05λ), {mid.sum()} in between, {bad.sum()} bad (more than 0.5λ off). Good "
                 f"targets' distance to the MC33 surface, quantiles 50/90/99/99.9%: "
                 + " / ".join(f"{x:.3f}" for x in q) + "λ.", "",
                 "| gate (λ) | good withdrawn | in-between withdrawn | bad withdrawn | true feature points beyond it |",
                 "| ---: | ---: | ---: | ---: | ---: |"]
        for g in args.gate:
            cut = dist > g
            lines.append(f"| {g:.2f} | {cut[good].mean():.4f} | {cut[mid].mean():.4f} | {cut[bad].mean():.4f} | "
                         f"{np.mean(tdist > g):.4f} |")
        sections.append("\n".join(lines))
    text = write_markdown(args.out, "Refined targets' distance from the input surface",
                          f"{args.split}-split shapes, all families, MC33 input, ground-truth band (d <= 2λ), "
                          "the providers' refinement settings without the gate; shares of the targets "
                          "given to GT-near vertices.", "\n\n".join(sections), argv=argv)
    print(text)


if __name__ == "__main__":
    main()
