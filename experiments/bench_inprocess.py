"""Warm and cold in-process `remesh` of one mesh file with the shipped priors, without start-up:

    PYTHONPATH=<tree> .venv/bin/python experiments/bench_inprocess.py MESH [--calls 4]

One process: the mesh is remeshed ``calls`` times; the first call is cold (compilation, no
persistent cache unless ``$PRS_JAX_CACHE_DIR`` is enabled by the caller), the others warm.
Prints the cold time and the median of the warm ones. For a version comparison run it for both
trees in turn (``PYTHONPATH`` at a ``git worktree`` of the baseline), a few times each, as in
the command-line table measured at ``a27a2b0`` (in git history; superseded by
``experiments/results/bench_remesh_cli_1d92a5e.md``, which has no in-process rows).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from prs_jax.mesh import load_mesh
from prs_jax.priors import load_priors_dir
from prs_jax.priors.providers import LearnedProvider
from prs_jax.remesh.pipeline import RemeshConfig, remesh


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mesh")
    ap.add_argument("--calls", type=int, default=4)
    args = ap.parse_args(argv)
    v, f = load_mesh(args.mesh)
    fields, flip = load_priors_dir("default")
    provider = LearnedProvider(fields, flip)
    times = []
    for _ in range(max(args.calls, 2)):
        t = time.perf_counter()
        remesh(v, f, provider, RemeshConfig(), log=lambda *a, **k: None)
        times.append(time.perf_counter() - t)
    print(f"{args.mesh}: {len(f)} faces, cold {times[0]:.2f} s, warm median {np.median(times[1:]):.2f} s "
          f"({' '.join(f'{x:.2f}' for x in times[1:])})")


if __name__ == "__main__":
    main()
