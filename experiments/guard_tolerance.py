"""Choose the do-no-harm guard's bounds on generated *validation* shapes (never the real meshes).

For each validation shape and resolution, the MC33 input is remeshed with the guard off by the
oracle (ground-truth fields: edits that are right) and by the learned priors, and two
deviations are measured against the input mesh alone (prs_jax.remesh.guard): input vertices to
the output surface, output vertices to the input surface. The noise floor is the MC33
vertices' own distance to the ground truth. A bound is good when the oracle's outputs almost
never exceed it (right edits are not frozen) and the learned outputs' wrong edits do.

    python experiments/guard_tolerance.py --shapes 4 --resolution 64 96 \
        --out experiments/results/guard_tolerance.md
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from prs_jax.coarse import split_cases
from prs_jax.mesh.host import surface_distance
from prs_jax.priors import load_priors_dir
from prs_jax.priors.providers import LearnedProvider, OracleProvider
from prs_jax.remesh.pipeline import RemeshConfig, remesh
from prs_jax.results import write_markdown

BOUNDS = (0.1, 0.15, 0.2, 0.25, 0.35, 0.5, 0.75, 1.0)
PCTS = (50, 90, 99, 99.9)


def _row(kind, values):
    q = np.percentile(values, PCTS)
    over = [100.0 * float(np.mean(values > b)) for b in BOUNDS]
    return [kind] + [f"{x:.3f}" for x in q] + [f"{values.max():.3f}"] + [f"{x:.2f}" for x in over]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", type=int, default=4)
    ap.add_argument("--resolution", type=int, nargs="+", default=[64, 96])
    ap.add_argument("--out", default="experiments/results/guard_tolerance.md")
    args = ap.parse_args(argv)
    fields, flip = load_priors_dir("default")
    learned = LearnedProvider(fields, flip)
    pooled: dict = {}
    for res in args.resolution:
        for shape, c in split_cases("val", args.shapes, resolution=res):
            lam = c.voxel_size
            mv, mf = c.mc_verts, c.mc_faces
            floor = surface_distance(mv, c.gt_verts, c.gt_faces) / lam
            pooled.setdefault(("MC33 vertices → GT (noise floor)", res), []).append(floor)
            for name, prov in (("oracle", OracleProvider(c.gt_verts, c.gt_faces, c.gt_feature_edges)),
                               ("learned", learned)):
                t0 = time.perf_counter()
                out = remesh(mv, mf, prov, RemeshConfig(voxel_size=lam, guard=None), log=lambda *a: None)
                ds = surface_distance(mv, out["verts"], out["faces"]) / lam
                dv = surface_distance(out["verts"], mv, mf) / lam
                pooled.setdefault((f"{name}: input vertices → output", res), []).append(ds)
                pooled.setdefault((f"{name}: output vertices → input", res), []).append(dv)
                print(f"{shape.name} R={res} {name}: {time.perf_counter() - t0:.1f} s, "
                      f"p99 sample {np.percentile(ds, 99):.3f}λ, p99 vertex {np.percentile(dv, 99):.3f}λ",
                      file=sys.stderr)
    head = (["distance (λ)"] + [f"p{p:g}" for p in PCTS] + ["max"] + [f"% > {b:g}" for b in BOUNDS])
    lines = []
    for res in args.resolution:
        lines += [f"## R = {res}", "", "| " + " | ".join(head) + " |",
                  "|" + "---|" * len(head)]
        for (kind, r), vals in pooled.items():
            if r == res:
                lines.append("| " + " | ".join(_row(kind, np.concatenate(vals))) + " |")
        lines.append("")
    text = write_markdown(Path(args.out), "Guard bounds on generated validation shapes",
                          f"Shapes: the first {args.shapes} of the validation split, rotated, MC33 "
                          "input; guard off; distances in λ, pooled over the shapes.",
                          "\n".join(lines), argv=argv)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
