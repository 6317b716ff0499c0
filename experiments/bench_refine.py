"""Time of the snap-target refinement alone, on an MC33 mesh with the shipped priors' band and
hints (median of --repeats calls, in process), optionally against a baseline commit's refinement.

    .venv/bin/python experiments/bench_refine.py --faces 100000 1000000 --baseline c64f789 \
        --out experiments/results/bench_refine_speed.md

``--gt`` takes a bench spec at ``--resolution`` voxels; ``--faces`` takes the generated test
shape ``--shape`` at the resolution that gives about that many faces (``bench_cli.py``'s inputs).
The refinement runs as the learned provider runs it (``RefineConfig()``, the learned band and
hints). With ``--baseline``, that commit's ``prs_jax/priors/refine.py`` (read from git) runs on
the same inputs in the same process, the two interleaved call by call, and the table says
whether their targets are the same (sha256 of the targets and which vertices have one).
"""

from __future__ import annotations

import argparse
import hashlib
import sys
import time

import numpy as np
from perf_common import module_at, stage_cases  # the perf scripts' shared helpers, beside this file

from prs_jax.results import write_markdown


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gt", default="val:0")
    ap.add_argument("--resolution", type=int, default=96)
    ap.add_argument("--faces", type=int, nargs="+", help="generated test-shape inputs of about these face counts")
    ap.add_argument("--shape", type=int, default=0)
    ap.add_argument("--baseline", help="commit whose refinement runs beside this checkout's")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    from prs_jax.priors import load_priors_dir
    from prs_jax.priors import refine as current
    from prs_jax.priors.providers import LearnedProvider
    from prs_jax.remesh.config import RemeshConfig

    provider = LearnedProvider(*load_priors_dir("default")).for_config(RemeshConfig())
    versions = [("this checkout", current)]
    if args.baseline:
        versions.insert(0, (f"baseline `{args.baseline}`", module_at(args.baseline, "prs_jax/priors/refine.py")))
    lines = ["| input | faces | near vertices | targets | version | median s | all s | speed-up | result |",
             "|" + " --- |" * 9]
    for label, v, f, lam in stage_cases(args.gt, args.resolution, args.faces, args.shape):
        ff = provider.fields(v, f, lam)
        near = np.asarray(ff.stats["near"], bool)
        hint = v + (np.asarray(ff.learned_distance, np.float64) * lam)[:, None] * ff.learned_direction
        times = {name: [] for name, _ in versions}
        out = {}
        for _ in range(args.repeats):
            for name, module in versions:          # interleaved: drift hits both alike
                kw = module.RefineConfig().kwargs()
                t0 = time.perf_counter()
                out[name] = module.refine_snap_targets(v, f, near, lam, hint=hint,
                                                       hint_tolerance=provider.refine_tolerance, **kw)
                times[name].append(time.perf_counter() - t0)
                print(f"{label}, {name}: {times[name][-1]:.2f} s", file=sys.stderr, flush=True)
        base = versions[0][0]
        digest = {name: hashlib.sha256(np.ascontiguousarray(tg).tobytes() + ok.tobytes()).hexdigest()[:12]
                  for name, (tg, ok) in out.items()}
        for name, _ in versions:
            ts = np.array(times[name])
            ratio = "" if name == base else f"{np.median(np.array(times[base]) / ts):.2f}x"
            same = "" if name == base else ("same as baseline" if digest[name] == digest[base] else "differs")
            lines.append(f"| {label} | {len(f)} | {int(near.sum())} | {int(out[name][1].sum())} | {name} | "
                         f"{np.median(ts):.2f} | {', '.join(f'{t:.2f}' for t in ts)} | {ratio} | "
                         f"`{digest[name]}` {same} |")
        print(lines[-1], flush=True)
    print(write_markdown(args.out, "Snap-target refinement alone",
                         "RefineConfig defaults, the shipped priors' band and hints, in process on this machine's "
                         "CPU (the refinement's threads: up to 4); speed-up = median over repeats of the baseline's "
                         "time / this checkout's in the same repeat; result = sha256 of the targets and of which "
                         "vertices have one.", "\n".join(lines), argv=argv))


if __name__ == "__main__":
    main()
