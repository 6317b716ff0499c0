"""Measures versus the number of flip sets (the paper's Figure 3), oracle and learned priors.

    .venv/bin/python experiments/flip_sets.py --shapes 4 --resolution 96 --max-sets 4

For each test-split shape: prepare + snap once, then apply flip sets one at a time (ŝ
re-estimated at the start of each set) and score after each. Writes
experiments/results/flip_sets.csv and .md with the command and commit.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from prs_jax.coarse import split_cases
from prs_jax.mesh import allocate
from prs_jax.metrics import format_table, surface_measures
from prs_jax.priors import PriorsError, load_priors_dir
from prs_jax.priors.providers import LearnedProvider, OracleProvider
from prs_jax.remesh.flip import flip_set
from prs_jax.remesh.pipeline import RemeshConfig, aligned_scores, remesh
from prs_jax.results import write_csv, write_markdown


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", type=int, default=4)
    ap.add_argument("--resolution", type=int, default=96)
    ap.add_argument("--max-sets", type=int, default=4)
    ap.add_argument("--samples", type=int, default=100_000)
    ap.add_argument("--out", default="experiments/results/flip_sets")
    args = ap.parse_args(argv)
    providers = {}
    try:
        fields, flip = load_priors_dir("default")
        providers["learned"] = LearnedProvider(fields, flip)
    except PriorsError as exc:
        print(f"learned priors unavailable: {exc}")
    rows = []
    quiet = lambda *a, **k: None  # noqa: E731
    for shape, c in split_cases("test", args.shapes, resolution=args.resolution):
        lam = c.voxel_size
        gt = (c.gt_verts, c.gt_faces, c.gt_feature_edges)
        for name, prov in [("oracle", OracleProvider(*gt))] + list(providers.items()):
            snapped = remesh(c.mc_verts, c.mc_faces, prov, RemeshConfig(
                voxel_size=lam, flip=False, post=False), log=quiet)
            mesh = allocate(snapped["verts"], snapped["faces"])

            def improvement_fn(m, topology, prov=prov):
                mv, mf = m.to_numpy()
                e, s = prov.improvement(mv, mf, lam)
                return jnp.asarray(aligned_scores(e, s, topology))

            for k in range(args.max_sets + 1):
                if k:
                    mesh, rep = flip_set(mesh, improvement_fn, threshold=prov.flip_threshold)
                v, f = mesh.to_numpy()
                m = surface_measures(v, f, *gt, lam, n_samples=args.samples, seed=0)
                rows.append(dict(shape=shape.name, provider=name, flip_sets=k,
                                 FN_2l=float(m["FN_2l"]), F_2l=float(m["F_2l"]),
                                 FN_inf=float(m["FN_inf"]), F_inf=float(m["F_inf"])))
                print(f"{shape.name:>16} {name:<8} sets={k} FN_2l={m['FN_2l']:.1f} "
                      f"F_2l={m['F_2l']:.1f}", flush=True)
    out = Path(args.out)
    write_csv(out.with_suffix(".csv"), rows)
    mean_rows = []
    for name in dict.fromkeys(r["provider"] for r in rows):
        for k in range(args.max_sets + 1):
            sel = [r for r in rows if r["provider"] == name and r["flip_sets"] == k]
            mean_rows.append(dict(method=f"{name}, {k} sets",
                                  **{key: float(np.mean([r[key] for r in sel]))
                                     for key in ("FN_2l", "F_2l", "FN_inf", "F_inf")}))
    text = write_markdown(
        out.with_suffix(".md"), "Measures versus flip sets (Figure 3)",
        f"{args.shapes} test-split shapes, MC33 at {args.resolution} voxels; the snap with the "
        "pipeline defaults (no collapse, guard on) before the flips, no postprocess; means over "
        "shapes (%).",
        format_table(mean_rows, ["FN_2l", "F_2l", "FN_inf", "F_inf"]), argv=argv)
    print(text)


if __name__ == "__main__":
    main()
