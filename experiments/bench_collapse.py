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

import argparse
import hashlib
import json
import sys
import time

import numpy as np
from perf_common import module_at, stage_cases  # the perf scripts' shared helpers, beside this file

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
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gt", default="val:0")
    ap.add_argument("--resolution", type=int, default=96)
    ap.add_argument("--faces", type=int, nargs="+", help="generated test-shape inputs of about these face counts")
    ap.add_argument("--shape", type=int, default=0)
    ap.add_argument("--baseline", help="commit whose collapse runs beside this checkout's")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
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
        times = {name: [] for name, _ in versions}
        for _ in range(args.repeats):
            for name, module in versions:          # interleaved: drift hits both alike
                t0 = time.perf_counter()
                module.collapse_edges(v, f, **kw)
                times[name].append(time.perf_counter() - t0)
                print(f"{label}, {name}: {times[name][-1]:.2f} s", file=sys.stderr, flush=True)
        digests = {name: _digest(module, v, f, kw) for name, module in versions}
        base = versions[0][0]
        for name, _ in versions:
            ts = np.array(times[name])
            rep = digests[name][1]
            ratio = "" if name == base else f"{np.median(np.array(times[base]) / ts):.2f}x"
            same = "" if name == base else ("same as baseline" if digests[name][0] == digests[base][0] else "differs")
            lines.append(f"| {label} | {rep['input_faces']} / {rep['faces']} | {rep['applied']} | {rep['rounds']} | "
                         f"{name} | {np.median(ts):.2f} | {', '.join(f'{t:.2f}' for t in ts)} | {ratio} | "
                         f"`{digests[name][0]}` {same} |")
        print(lines[-1], flush=True)
    print(write_markdown(args.out, "Feature-aware collapse alone",
                         "CollapseConfig defaults, shipped priors' snap targets, in process on this machine's "
                         "CPU; speed-up = median over repeats of the baseline's time / this checkout's in the "
                         "same repeat; result = sha256 of the collapse and of a replay with every 97th vertex "
                         "frozen.", "\n".join(lines), argv=argv))


if __name__ == "__main__":
    main()
