"""The floor a remesh is compared with: the time to make its input, at a given face count.

    .venv/bin/python experiments/input_floor.py --faces 100000 1000000 --out experiments/results/input_floor.md

For the generated test shape ``--shape`` at the resolution that gives about the requested MC33
faces (as ``bench_cli.py`` makes its inputs), in process, two ways of making the input from the
ground-truth mesh:

- what ``prs mc`` runs: the narrow-band signed distance grid and MC33 (``mc_from_mesh``);
- a dense signed distance grid (libigl at every grid point) and scikit-image's marching cubes,
  the way that needs no code of this project.

Medians of ``--repeats`` runs.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--faces", type=int, nargs="+", default=[100_000, 1_000_000])
    ap.add_argument("--shape", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default="experiments/results/input_floor.md")
    args = ap.parse_args(argv)
    from skimage.measure import marching_cubes

    from prs_jax.coarse import coarse_with_faces
    from prs_jax.coarse.inputs import mc_from_mesh
    from prs_jax.coarse.sdf import signed_distance_grid
    from prs_jax.results import write_markdown
    from prs_jax.shapes import generate_shape, split_seed

    lines = ["| MC33 faces | resolution | `prs mc` floor (s) | dense floor (s) |", "| ---: | ---: | ---: | ---: |"]
    for target in args.faces:
        c, res = coarse_with_faces(generate_shape(split_seed("test", args.shape)), target)
        narrow, dense = [], []
        for _ in range(args.repeats):
            t = time.perf_counter()
            mc_from_mesh(c.gt_verts, c.gt_faces, voxel_size=c.voxel_size)
            narrow.append(time.perf_counter() - t)
            t = time.perf_counter()
            grid, _ = signed_distance_grid(c.gt_verts, c.gt_faces, c.voxel_size, dense=True)
            marching_cubes(grid, 0.0)
            dense.append(time.perf_counter() - t)
            del grid
        lines.append(f"| {len(c.mc_faces)} | {res} | {np.median(narrow):.2f} | {np.median(dense):.2f} |")
        print(lines[-1], flush=True)
    print(write_markdown(args.out, "Making the input: the floor a remesh is compared with",
                         f"Test shape {args.shape}, in process on this machine (2 CPU cores), medians of "
                         f"{args.repeats} runs; the same inputs as bench_cli.py's.", "\n".join(lines), argv=argv))


if __name__ == "__main__":
    main()
