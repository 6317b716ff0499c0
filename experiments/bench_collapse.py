"""Time of the feature-aware collapse alone, on an MC33 mesh with the shipped priors' snap targets
(median of --repeats calls, in process), optionally against a baseline commit's collapse.

    .venv/bin/python experiments/bench_collapse.py --gt val:0 --resolution 96 \
        --out experiments/results/bench_collapse.md
    .venv/bin/python experiments/bench_collapse.py --faces 100000 1000000 --baseline 7aab7fb \
        --out experiments/results/bench_collapse_speed.md

``--gt`` takes a bench spec at ``--resolution`` voxels; ``--faces`` takes the generated test
shape ``--shape`` at the resolution that gives about that many faces (``bench_cli.py``'s inputs).
With ``--baseline``, that commit's ``prs_jax/remesh/collapse.py`` (read from git) runs on the
same inputs in the same process, the two interleaved call by call, and the table says whether
the two results (vertices, faces, owners, targets, report, and a replay with frozen vertices)
are the same.
"""

from __future__ import annotations

import hashlib
import json

import numpy as np
from perf_common import interleaved, module_at, speed_cells, stage_arguments, stage_cases  # shared perf helpers

from prs_jax.results import write_markdown


def _digest(module, v, f, kw) -> tuple[str, dict]:
    """sha256 of a collapse and of its replay with every 97th vertex frozen, and the report."""
    first = module.collapse_edges(v, f, **kw)
    frozen = np.zeros(len(v), bool)
    frozen[::97] = True
    again = module.replay_collapse(v, f, first, target=kw["target"], has_target=kw["has_target"], frozen=frozen)
    h = hashlib.sha256()
    for res in (first, again):
        for a in (res.verts, res.faces, res.owner, res.source, res.target, res.has_target):
            h.update(np.ascontiguousarray(a).tobytes())
        h.update(json.dumps(res.report, sort_keys=True).encode())
    return h.hexdigest()[:12], first.report


def main(argv=None):
    args = stage_arguments(__doc__.splitlines()[0], "collapse").parse_args(argv)
    from prs_jax.priors import load_priors_dir
    from prs_jax.priors.providers import LearnedProvider
    from prs_jax.remesh import collapse as current
    from prs_jax.remesh.pipeline import RemeshConfig, _snap_targets

    fields, flip = load_priors_dir("default")
    versions = [("this checkout", current)]
    if args.baseline:
        versions.insert(0, (f"baseline `{args.baseline}`", module_at(args.baseline, "prs_jax/remesh/collapse.py")))
    lines = ["| input | faces in / out | collapses | rounds | version | median s | all s | speed-up | result |",
             "|" + " --- |" * 9]
    for label, v, f, lam in stage_cases(args.gt, args.resolution, args.faces, args.shape):
        ff = LearnedProvider(fields, flip).fields(v, f, lam)
        target, near = _snap_targets(v, ff, lam, RemeshConfig(voxel_size=lam))
        kw = dict(voxel_size=lam, target=target, has_target=near)
        times, _ = interleaved(versions, args.repeats, label, lambda module: module.collapse_edges(v, f, **kw))
        results = {name: _digest(module, v, f, kw) for name, module in versions}
        digests = {name: d for name, (d, _) in results.items()}
        for name, _ in versions:
            rep = results[name][1]
            lines.append(f"| {label} | {rep['input_faces']} / {rep['faces']} | {rep['applied']} | {rep['rounds']} | "
                         f"{name} | {speed_cells(times, digests, name, versions[0][0])} |")
        print(lines[-1], flush=True)
    print(write_markdown(args.out, "Feature-aware collapse alone",
                         "CollapseConfig defaults, shipped priors' snap targets, in process on this machine's "
                         "CPU; speed-up = median over repeats of the baseline's time / this checkout's in the "
                         "same repeat; result = sha256 of the collapse and of a replay with every 97th vertex "
                         "frozen.", "\n".join(lines), argv=argv))


if __name__ == "__main__":
    main()
