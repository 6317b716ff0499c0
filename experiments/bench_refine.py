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

import hashlib

import numpy as np
from perf_common import interleaved, module_at, speed_cells, stage_arguments, stage_cases  # shared perf helpers

from prs_jax.results import write_markdown


def main(argv=None):
    args = stage_arguments(__doc__.splitlines()[0], "refinement").parse_args(argv)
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

        def run(module):
            return module.refine_snap_targets(v, f, near, lam, hint=hint, hint_tolerance=provider.refine_tolerance,
                                              **module.RefineConfig().kwargs())

        times, out = interleaved(versions, args.repeats, label, run)
        digests = {name: hashlib.sha256(np.ascontiguousarray(tg).tobytes() + ok.tobytes()).hexdigest()[:12]
                   for name, (tg, ok) in out.items()}
        for name, _ in versions:
            lines.append(f"| {label} | {len(f)} | {int(near.sum())} | {int(out[name][1].sum())} | {name} | "
                         f"{speed_cells(times, digests, name, versions[0][0])} |")
        print(lines[-1], flush=True)
    print(write_markdown(args.out, "Snap-target refinement alone",
                         "RefineConfig defaults, the shipped priors' band and hints, in process on this machine's "
                         "CPU (the refinement's threads: up to 4); speed-up = median over repeats of the baseline's "
                         "time / this checkout's in the same repeat; result = sha256 of the targets and of which "
                         "vertices have one.", "\n".join(lines), argv=argv))


if __name__ == "__main__":
    main()
