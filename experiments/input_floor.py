"""The floor a remesh is compared with: the time to make its input, at a given face count.

    .venv/bin/python experiments/input_floor.py --faces 100000 1000000 --out experiments/results/input_floor.md

For the generated test shape ``--shape`` at the resolution that gives about the requested MC33
faces (as ``bench_cli.py`` makes its inputs), in process, the two ways of making the input from
the ground-truth mesh that ``perf_common.input_floor`` times: ``prs mc``'s (a narrow-band
distance grid and MC33) and a dense libigl grid with scikit-image's marching cubes.

Medians of ``--repeats`` runs.
"""

from __future__ import annotations

import argparse

import numpy as np
from perf_common import input_floor  # the perf scripts' shared helpers


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--faces", type=int, nargs="+", default=[100_000, 1_000_000])
    ap.add_argument("--shape", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default="experiments/results/input_floor.md")
    args = ap.parse_args(argv)
    from prs_jax.coarse import coarse_with_faces
    from prs_jax.results import write_markdown
    from prs_jax.shapes import generate_shape, split_seed

    lines = ["| MC33 faces | resolution | `prs mc` floor (s) | dense floor (s) |", "| ---: | ---: | ---: | ---: |"]
    for target in args.faces:
        c, res = coarse_with_faces(generate_shape(split_seed("test", args.shape)), target)
        narrow, dense = np.median([input_floor(c.gt_verts, c.gt_faces, c.voxel_size)
                                   for _ in range(args.repeats)], axis=0)
        lines.append(f"| {len(c.mc_faces)} | {res} | {narrow:.2f} | {dense:.2f} |")
        print(lines[-1], flush=True)
    print(write_markdown(args.out, "Making the input: the floor a remesh is compared with",
                         f"Test shape {args.shape}, in process on this machine (2 CPU cores), medians of "
                         f"{args.repeats} runs; the same inputs as bench_cli.py's.", "\n".join(lines), argv=argv))


if __name__ == "__main__":
    main()
