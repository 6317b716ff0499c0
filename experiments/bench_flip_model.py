"""Time of the flip prior (MeshCNN) per patch: v2's pooled network against pool-free variants
(v3, shipped, is widths 32-64-64 without pooling), on real patch inputs (a validation shape's
MC33 mesh).

    .venv/bin/python experiments/bench_flip_model.py [--patches 32] [--runs 3]

Medians of ``--runs`` runs of ``run_model`` (the inference path `prs remesh` uses: batches of 8
on one thread per core) after a compile run. Only the cost is measured, so every variant gets
random weights. Writes experiments/results/bench_flip_model.md.
"""
from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np
from bench_nn import _median_time  # sibling script: the same compile-then-median timing

from prs_jax.coarse import split_cases
from prs_jax.nn.models import MeshCNN
from prs_jax.patches.inputs import patch_inputs
from prs_jax.priors import load_priors_dir
from prs_jax.priors.inference import InferenceConfig, dense_patches, run_model
from prs_jax.results import write_markdown

VARIANTS = {
    "v2: widths 32-64-64, pool to 900": dict(widths=(32, 64, 64), pool_to=(900,)),
    "v3 (shipped): widths 32-64-64, no pool": dict(widths=(32, 64, 64), pool_to=None),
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
    model0, _, config0 = flip
    cfg = InferenceConfig.from_cards([flip])
    (shape, c), = list(split_cases("val", 1, resolution=args.resolution))
    patches = dense_patches(c.mc_verts, c.mc_faces, c.voxel_size, cfg)[: args.patches]
    inp = patch_inputs(c.mc_verts, patches, c.voxel_size, patch_size=cfg.patch_size)
    n_edges = int(np.median(inp["n_edges"]))
    rows = []
    b = {k: jnp.asarray(inp[k][:1]) for k in ("verts", "edge_quads", "edge_neighbors")}
    mask = jnp.asarray(np.arange(inp["edge_quads"].shape[1])[None] < inp["n_edges"][:1, None])
    for name, kw in VARIANTS.items():
        model = MeshCNN(**kw, max_degree=model0.max_degree)
        params = model.init(jax.random.PRNGKey(0), b["verts"], edge_quads=b["edge_quads"],
                            edge_neighbors=b["edge_neighbors"], edge_mask=mask)["params"]
        prior = (model, params, config0)
        ms = 1000 * _median_time(lambda: run_model(prior, inp, cfg.batch_size), args.runs) / len(patches)
        n_params = sum(int(np.prod(x.shape)) for x in jax.tree_util.tree_leaves(params))
        rows.append((name, n_params, ms))
        print(f"{name:<40} {n_params:>7} params  {ms:6.1f} ms/patch", flush=True)
    base = rows[0][2]
    lines = ["| model | parameters | ms per patch | vs v2 |", "| --- | ---: | ---: | ---: |"]
    lines += [f"| {n} | {p} | {ms:.1f} | {ms / base:.2f}x |" for n, p, ms in rows]
    text = write_markdown(args.out, "Flip prior cost per patch",
                          f"{len(patches)} patches of {shape.name} (MC33 at {args.resolution} voxels, "
                          f"median {n_edges} edges per patch), batch {cfg.batch_size}; medians of "
                          f"{args.runs} runs after a compile run; this machine (2 CPU cores).",
                          "\n".join(lines), argv=argv)
    print(text)


if __name__ == "__main__":
    main()
