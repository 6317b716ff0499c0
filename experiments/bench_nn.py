"""Forward and Adam train-step time per patch of the DGCNN field estimator, naive vs factored
EdgeConv, fixed xyz graph (precomputed) vs dynamic graph, on 500- and 2000-vertex patches.
Medians of a few runs after one compile run. Writes experiments/results/bench_nn.md.

    .venv/bin/python experiments/bench_nn.py [--batch 2] [--runs 3] [--k 16]
"""
import argparse
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from prs_jax.nn import ops
from prs_jax.nn.models import DGCNN
from prs_jax.results import git_commit


def _median_time(fn, runs):
    jax.block_until_ready(fn())  # compile
    ts = []
    for _ in range(runs):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch", type=int, default=2)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--k", type=int, default=16)
    ap.add_argument("--depth", type=int, default=4)
    ap.add_argument("--width", type=int, default=64)
    args = ap.parse_args()
    rows = []
    rng = np.random.default_rng(0)
    for n in (500, 2000):
        pts = rng.normal(size=(args.batch, n, 3)).astype(np.float32) * 8
        verts, mask = jnp.asarray(pts), jnp.ones((args.batch, n), bool)
        target = jnp.asarray(rng.uniform(0, 4, size=(args.batch, n)), jnp.float32)
        nbrs = ops.knn(verts, mask=mask, k=args.k)
        for factored, dynamic in ((True, False), (False, False), (True, True), (False, True)):
            model = DGCNN(depth=args.depth, width=args.width, k=args.k, factored=factored, dynamic=dynamic)
            params = model.init(jax.random.PRNGKey(0), verts, mask=mask, neighbors=nbrs)["params"]
            tx = optax.adam(1e-3)
            opt = tx.init(params)
            fwd = jax.jit(lambda p: model.apply({"params": p}, verts, mask=mask, neighbors=nbrs)["distance"])

            def loss(p):
                d = model.apply({"params": p}, verts, mask=mask, neighbors=nbrs)["distance"]
                return jnp.mean((jnp.log(d + 1e-2) - jnp.log(target + 1e-2)) ** 2)

            @jax.jit
            def step(p, o):
                g = jax.grad(loss)(p)
                u, o = tx.update(g, o, p)
                return optax.apply_updates(p, u), o

            t_f = _median_time(lambda: fwd(params), args.runs)
            t_s = _median_time(lambda: step(params, opt), args.runs)
            rows.append((n, "factored" if factored else "naive", "dynamic" if dynamic else "fixed xyz",
                         1e3 * t_f / args.batch, 1e3 * t_s / args.batch))
            print(f"N={n} {rows[-1][1]:8s} {rows[-1][2]:9s} fwd {rows[-1][3]:8.1f} ms/patch  "
                  f"step {rows[-1][4]:8.1f} ms/patch", flush=True)
        t_knn = _median_time(lambda: ops.knn(verts, mask=mask, k=args.k), args.runs)
        print(f"N={n} ops.knn {1e3 * t_knn / args.batch:.1f} ms/patch")
        rows.append((n, "ops.knn (lax.top_k)", "-", 1e3 * t_knn / args.batch, float("nan")))
    commit = git_commit()
    out = os.path.join(os.path.dirname(__file__), "results", "bench_nn.md")
    os.makedirs(os.path.dirname(out), exist_ok=True)
    with open(out, "w") as f:
        f.write("# DGCNN timing per patch (CPU)\n\n")
        f.write(f"Command: `{' '.join([os.path.basename(sys.executable)] + sys.argv)}`  \n")
        f.write(f"Commit: {commit}; jax {jax.__version__}; devices {jax.devices()}; cores {os.cpu_count()}  \n")
        f.write(f"Model: depth {args.depth}, width {args.width}, k {args.k}, batch {args.batch}; "
                f"median of {args.runs} runs after compile; train step = forward + grad + Adam.\n\n")
        f.write("| vertices | EdgeConv | graph | forward ms/patch | train step ms/patch |\n|---|---|---|---|---|\n")
        for r in rows:
            f.write(f"| {r[0]} | {r[1]} | {r[2]} | {r[3]:.1f} | {'' if np.isnan(r[4]) else f'{r[4]:.1f}'} |\n")
    print("wrote", out)


if __name__ == "__main__":
    main()
