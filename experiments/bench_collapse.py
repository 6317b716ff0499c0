"""Time of the feature-aware collapse alone, on a validation shape's MC33 mesh with the shipped
priors' snap targets (median of --repeats calls, in process).

    .venv/bin/python experiments/bench_collapse.py --gt val:0 --resolution 96 \
        --out experiments/results/bench_collapse.md
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from prs_jax.results import write_markdown


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gt", default="val:0")
    ap.add_argument("--resolution", type=int, default=96)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    from prs_jax.bench import _prepare_case
    from prs_jax.priors import load_priors_dir
    from prs_jax.priors.providers import LearnedProvider
    from prs_jax.remesh.collapse import collapse_edges
    from prs_jax.remesh.pipeline import RemeshConfig, _snap_targets

    case = _prepare_case(args.gt, args.resolution, 0)
    fields, flip = load_priors_dir("default")
    v, f, lam = case["mc_verts"], case["mc_faces"], case["lam"]
    ff = LearnedProvider(fields, flip).fields(v, f, lam)
    target, near = _snap_targets(v, ff, lam, RemeshConfig())
    times, rep = [], None
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        rep = collapse_edges(v, f, voxel_size=lam, target=target, has_target=near).report
        times.append(time.perf_counter() - t0)
        print(f"{times[-1]:.2f} s", flush=True)
    body = ("| input faces | output faces | collapses | rounds | median s | all s |\n"
            "| ---: | ---: | ---: | ---: | ---: | --- |\n"
            f"| {rep['input_faces']} | {rep['faces']} | {rep['applied']} | {rep['rounds']} | {np.median(times):.2f} | "
            + ", ".join(f"{t:.2f}" for t in times) + " |")
    print(write_markdown(args.out, f"Feature-aware collapse alone, {args.gt} at {args.resolution} voxels",
                         "CollapseConfig defaults, shipped priors' snap targets, in process on this machine's CPU.",
                         body, argv=argv))


if __name__ == "__main__":
    main()
