"""Seconds per remeshing stage versus mesh size (target: linear growth, no per-patch recompiles).

    .venv/bin/python experiments/bench_remesh.py --faces 50000 200000 800000 --repeats 2

MC33 meshes of one generated shape at resolutions chosen to give about the requested face
counts, remeshed with the shipped priors. Each size runs ``repeats`` times after one warm-up
(compilation) run; medians are reported, with the growth ratio against the previous size.
Writes experiments/results/bench_remesh.md with the command and commit.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from prs_jax.coarse import coarse_with_faces
from prs_jax.priors import load_priors_dir
from prs_jax.priors.providers import LearnedProvider
from prs_jax.remesh.pipeline import RemeshConfig, remesh
from prs_jax.results import write_markdown
from prs_jax.shapes import generate_shape, split_seed

STAGES = ("prepare", "snap", "flip", "post")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--faces", type=int, nargs="+", default=[50_000, 200_000, 800_000])
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--shape", type=int, default=0)
    ap.add_argument("--out", default="experiments/results/bench_remesh.md")
    args = ap.parse_args(argv)
    fields, flip = load_priors_dir("default")
    shape = generate_shape(split_seed("test", args.shape))
    rows = []
    quiet = lambda *a, **k: None  # noqa: E731
    for target in args.faces:
        c, res = coarse_with_faces(shape, target)
        times = {s: [] for s in STAGES + ("priors", "total")}
        # one warm-up run (compilation of the patch-bucket model and stages) at the first size
        # only; later sizes compile just the mesh-capacity buckets of the jitted stages, which
        # is part of what a user pays and is reported.
        warmup = 1 if target == args.faces[0] else 0
        for rep in range(args.repeats + warmup):
            prov = LearnedProvider(fields, flip)
            calls = []
            orig_fields, orig_imp = prov.fields, prov.improvement

            def timed_fields(*a, **k):
                t = time.perf_counter()
                out = orig_fields(*a, **k)
                calls.append(time.perf_counter() - t)
                return out

            def timed_imp(*a, **k):
                t = time.perf_counter()
                out = orig_imp(*a, **k)
                calls.append(time.perf_counter() - t)
                return out

            prov.fields, prov.improvement = timed_fields, timed_imp
            t0 = time.perf_counter()
            out = remesh(c.mc_verts, c.mc_faces, prov, RemeshConfig(voxel_size=c.voxel_size),
                         log=quiet)
            total = time.perf_counter() - t0
            if rep < warmup:
                continue    # warm-up: compilation
            for s in STAGES:
                times[s].append(out["report"].get(s, {}).get("seconds", 0.0))
            times["priors"].append(sum(calls))
            times["total"].append(total)
        med = {k: float(np.median(v)) for k, v in times.items()}
        rows.append(dict(faces=len(c.mc_faces), resolution=res, **med))
        print(f"{len(c.mc_faces):>8} faces (res {res}): " +
              " ".join(f"{k} {v:.1f}s" for k, v in med.items()), flush=True)
    lines = ["| MC33 faces | res | prepare | snap (incl. priors) | flip (incl. priors) | post | "
             "priors | total | total ratio vs previous |", "|" + " --- |" * 9]
    for i, r in enumerate(rows):
        ratio = "" if i == 0 else (f"{r['total'] / rows[i - 1]['total']:.2f}x for "
                                   f"{r['faces'] / rows[i - 1]['faces']:.2f}x faces")
        lines.append(f"| {r['faces']} | {r['resolution']} | {r['prepare']:.1f} | {r['snap']:.1f} "
                     f"| {r['flip']:.1f} | {r['post']:.1f} | {r['priors']:.1f} | "
                     f"{r['total']:.1f} | {ratio} |")
    text = write_markdown(
        args.out, "Remeshing speed versus mesh size",
        f"Shape {shape.name}; shipped priors; medians of {args.repeats} runs (one warm-up run "
        "before the first size), seconds on this machine (2 CPU cores, shared with other "
        "benchmark jobs while this ran, so absolute times are pessimistic).", "\n".join(lines), argv=argv)
    print(text)


if __name__ == "__main__":
    main()
