"""Time of the flip prior (MeshCNN) per patch: the shipped architecture against variants
without the pooling level, on real patch inputs (a validation shape's MC33 mesh).

    .venv/bin/python experiments/bench_flip_model.py [--patches 32] [--runs 3]

Medians of ``--runs`` runs of ``run_model`` (the inference path `prs remesh` uses: batches of 8
on one thread per core) after a compile run. Variants get random weights: only their cost is
measured here. Writes experiments/results/bench_flip_model.md.
"""
from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from prs_jax.coarse import split_cases
from prs_jax.nn.models import MeshCNN
from prs_jax.patches.inputs import patch_inputs
from prs_jax.priors import load_priors_dir
from prs_jax.priors.inference import InferenceConfig, dense_patches, run_model
from prs_jax.results import write_markdown

VARIANTS = {
    "shipped: widths 32-64-64, pool to 900": dict(widths=(32, 64, 64), pool_to=(900,)),
    "widths 32-64-64, no pool": dict(widths=(32, 64, 64), pool_to=None),
    "widths 32-64, no pool": dict(widths=(32, 64), pool_to=None),
    "widths 32-32-32, no pool": dict(widths=(32, 32, 32), pool_to=None),
}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--patches", type=int, default=32)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--resolution", type=int, default=96)
    ap.add_argument("--out", default="experiments/results/bench_flip_model.md")
    args = ap.parse_args(argv)
    _, flip = load_priors_dir("default")
    model0, params0, config0 = flip
    cfg = InferenceConfig.from_cards([flip])
    (shape, c), = list(split_cases("val", 1, resolution=args.resolution))
    patches = dense_patches(c.mc_verts, c.mc_faces, c.voxel_size, cfg)[: args.patches]
    inp = patch_inputs(c.mc_verts, patches, c.voxel_size, patch_size=cfg.patch_size)
    n_edges = int(np.median(inp["n_edges"]))
    rows = []
    for name, kw in VARIANTS.items():
        model = MeshCNN(**kw, max_degree=model0.max_degree)
        if kw["pool_to"] == tuple(model0.pool_to or ()) and tuple(kw["widths"]) == tuple(model0.widths):
            params = params0
        else:
            b = {k: jnp.asarray(inp[k][:1]) for k in ("verts", "edge_quads", "edge_neighbors")}
            mask = jnp.asarray(np.arange(inp["edge_quads"].shape[1])[None] < inp["n_edges"][:1, None])
            params = model.init(jax.random.PRNGKey(0), b["verts"], edge_quads=b["edge_quads"],
                                edge_neighbors=b["edge_neighbors"], edge_mask=mask)["params"]
        prior = (model, params, dataclasses.replace(config0))
        run_model(prior, inp, cfg.batch_size)          # compile
        ts = []
        for _ in range(args.runs):
            t0 = time.perf_counter()
            run_model(prior, inp, cfg.batch_size)
            ts.append(time.perf_counter() - t0)
        ms = 1000 * float(np.median(ts)) / len(patches)
        n_params = sum(int(np.prod(x.shape)) for x in jax.tree_util.tree_leaves(params))
        rows.append((name, n_params, ms))
        print(f"{name:<40} {n_params:>7} params  {ms:6.1f} ms/patch", flush=True)
    base = rows[0][2]
    lines = ["| model | parameters | ms per patch | vs shipped |", "| --- | ---: | ---: | ---: |"]
    lines += [f"| {n} | {p} | {ms:.1f} | {ms / base:.2f}x |" for n, p, ms in rows]
    text = write_markdown(args.out, "Flip prior cost per patch",
                          f"{len(patches)} patches of {shape.name} (MC33 at {args.resolution} voxels, "
                          f"median {n_edges} edges per patch), batch {cfg.batch_size}; medians of "
                          f"{args.runs} runs after a compile run; this machine (2 CPU cores).",
                          "\n".join(lines), argv=argv)
    print(text)


if __name__ == "__main__":
    main()
