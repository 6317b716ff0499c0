"""Seconds per remeshing stage and peak memory versus mesh size (target: linear growth).

    .venv/bin/python experiments/bench_remesh.py --faces 50000 100000 200000 500000 1000000 \
        --repeats 3 --out experiments/results/bench_remesh.md

MC33 meshes of one generated shape at resolutions chosen to give about the requested face
counts, remeshed in process with the shipped priors. Every size runs in a fresh Python process
of its own, so its peak RSS (``ru_maxrss``) is its own and nothing compiled for one size helps
another: the first call (cold: compilation, no persistent cache) is reported, then the medians
of ``repeats`` warm calls per stage. The growth ratio compares warm totals of consecutive sizes.
Writes the table with the command and commit.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time

import numpy as np

STAGES = ("prepare", "snap", "flip", "post")


def one_size(target: int, repeats: int, shape_index: int) -> dict:
    """Cold call, then ``repeats`` warm calls of one size, in this process."""
    from prs_jax.coarse import coarse_with_faces
    from prs_jax.priors import load_priors_dir
    from prs_jax.priors.providers import LearnedProvider
    from prs_jax.remesh.pipeline import RemeshConfig, remesh
    from prs_jax.shapes import generate_shape, split_seed

    fields, flip = load_priors_dir("default")
    shape = generate_shape(split_seed("test", shape_index))
    c, res = coarse_with_faces(shape, target)
    rss_input = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20
    times = {s: [] for s in STAGES + ("priors", "total")}
    cold = None
    for rep in range(repeats + 1):
        prov = LearnedProvider(fields, flip)
        calls = []
        orig_fields, orig_imp = prov.fields, prov.improvement

        def timed(fn):
            def inner(*a, **k):
                t = time.perf_counter()
                out = fn(*a, **k)
                calls.append(time.perf_counter() - t)
                return out
            return inner

        prov.fields, prov.improvement = timed(orig_fields), timed(orig_imp)
        t0 = time.perf_counter()
        out = remesh(c.mc_verts, c.mc_faces, prov, RemeshConfig(voxel_size=c.voxel_size),
                     log=lambda *a, **k: None)
        total = time.perf_counter() - t0
        if rep == 0:
            cold = total
            continue
        for s in STAGES:
            times[s].append(out["report"].get(s, {}).get("seconds", 0.0))
        times["priors"].append(sum(calls))
        times["total"].append(total)
    med = {k: float(np.median(v)) for k, v in times.items()}
    return dict(faces=len(c.mc_faces), resolution=res, shape=shape.name, cold=cold, **med,
                rss_gib=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20,
                rss_input_gib=rss_input)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--faces", type=int, nargs="+", default=[50_000, 100_000, 200_000])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--shape", type=int, default=0)
    ap.add_argument("--out", default="experiments/results/bench_remesh.md")
    ap.add_argument("--one", type=int, help=argparse.SUPPRESS)   # child: one size, JSON out
    args = ap.parse_args(argv)
    if args.one is not None:
        print(json.dumps(one_size(args.one, args.repeats, args.shape)), flush=True)
        return
    from prs_jax.results import write_markdown

    rows = []
    for target in args.faces:
        proc = subprocess.run([sys.executable, __file__, "--one", str(target), "--repeats",
                               str(args.repeats), "--shape", str(args.shape)],
                              capture_output=True, text=True)
        if proc.returncode != 0:
            sys.exit(f"bench_remesh: the {target}-face run failed:\n{proc.stderr[-2000:]}")
        r = json.loads(proc.stdout.strip().splitlines()[-1])
        rows.append(r)
        print(f"{r['faces']:>8} faces (res {r['resolution']}): cold {r['cold']:.1f}s, warm priors "
              f"{r['priors']:.1f}s total {r['total']:.1f}s, peak RSS {r['rss_gib']:.2f} GiB", flush=True)
    # the stages' own seconds are not tabled: with the do-no-harm guard the report holds the
    # re-run's (cached flip scores), not the whole cost; profile_remesh.py splits the time
    lines = ["| MC33 faces | res | cold call (s) | priors, warm (s) | warm total (s) | warm ratio vs "
             "previous size | peak RSS (GiB) |", "|" + " --- |" * 7]
    for i, r in enumerate(rows):
        ratio = "" if i == 0 else (f"{r['total'] / rows[i - 1]['total']:.2f}x for "
                                   f"{r['faces'] / rows[i - 1]['faces']:.2f}x faces")
        lines.append(f"| {r['faces']} | {r['resolution']} | {r['cold']:.1f} | {r['priors']:.1f} | "
                     f"{r['total']:.1f} | {ratio} | {r['rss_gib']:.2f} |")
    text = write_markdown(
        args.out, "Remeshing speed and memory versus mesh size",
        f"Shape {rows[0]['shape'] if rows else '?'}; shipped priors; in process, one fresh Python "
        f"process per size (cold = its first call, compilation included, no persistent cache); "
        f"warm columns are medians of {args.repeats} later calls, in seconds, on this machine "
        "(2 CPU cores, nothing else running); priors = the fields and flip priors' calls "
        "(patches, networks, fusion, refinement). Peak RSS is the process's ru_maxrss (input "
        "generation included).", "\n".join(lines), argv=argv)
    print(text)


if __name__ == "__main__":
    main()
