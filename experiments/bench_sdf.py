"""Narrow-band vs dense SDF grid timing (igl pseudonormal sign), plus MC33 and collapse.

    .venv/bin/python experiments/bench_sdf.py            # writes experiments/results/bench_sdf.md
    .venv/bin/python experiments/bench_sdf.py --resolutions 64 --repeats 1   # quick look

Resolution = voxels along the longest bounding-box side (the grid adds 2 * 3 padding points
plus 2). The shape is a procedural block (bounding box 1 x 0.61 x 0.68), so a "256" grid holds
~0.45 of 256^3 points.
"""

import argparse
import os
import platform
import statistics
import sys
import time

import numpy as np

from prs_jax.coarse import collapse_short_edges, marching_cubes_33, signed_distance_grid
from prs_jax.results import git_commit
from prs_jax.shapes import generate_shape


def timed(fn, repeats):
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--resolutions", type=int, nargs="+", default=[128, 256])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=4)
    ap.add_argument("--family", default="block")
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results",
                                                  "bench_sdf.md"))
    args = ap.parse_args()
    shape = generate_shape(args.seed, args.family)
    ext = shape.verts.max(0) - shape.verts.min(0)
    rows = []
    for res in args.resolutions:
        lam = float(ext.max()) / res
        t_narrow, (g_n, origin) = timed(
            lambda: signed_distance_grid(shape.verts, shape.faces, lam), args.repeats)
        t_dense, (g_d, _) = timed(
            lambda: signed_distance_grid(shape.verts, shape.faces, lam, dense=True), args.repeats)
        band = 2.0 * lam
        inside = np.abs(g_d) < band
        max_err = float(np.abs(g_n[inside] - g_d[inside]).max())
        t_mc, (v, f) = timed(lambda: marching_cubes_33(g_n, origin, lam), args.repeats)
        t_col, (cv, cf) = timed(lambda: collapse_short_edges(v, f, 0.33), args.repeats)
        rows.append((res, g_n.shape, g_n.size, t_dense, t_narrow, t_dense / t_narrow, max_err,
                     t_mc, len(f), t_col, len(cf)))
        print(rows[-1], flush=True)

    commit = git_commit(short=False)
    lines = [
        "# SDF grid: narrow band vs dense",
        "",
        f"Command: `{' '.join([os.path.basename(sys.executable)] + sys.argv)}`  ",
        f"Commit: `{commit}` (working tree may have uncommitted changes)  ",
        f"Machine: {platform.machine()}, {os.cpu_count()} CPUs (shared; load average at the end "
        f"{os.getloadavg()[0]:.1f}), python {platform.python_version()}  ",
        f"Shape: `{shape.name}` ({shape.n_faces} faces, bbox {np.round(ext, 2).tolist()}); "
        f"median of {args.repeats} runs; band = 2λ; sign = igl pseudonormal.",
        "",
        "| res | grid | points | dense s | narrow s | speed-up | max abs diff in band | "
        "MC33 s | MC faces | collapse 33% s | faces |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        lines.append(
            f"| {r[0]} | {'x'.join(map(str, r[1]))} | {r[2]:,} | {r[3]:.2f} | {r[4]:.2f} | "
            f"{r[5]:.1f}x | {r[6]:.1e} | {r[7]:.2f} | {r[8]:,} | {r[9]:.2f} | {r[10]:,} |")
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
