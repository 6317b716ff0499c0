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
import importlib.util
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from prs_jax.results import write_markdown

REPO = Path(__file__).resolve().parents[1]


def _baseline_module(commit: str):
    """The collapse module of ``commit``, loaded from its source (it imports the rest of prs_jax
    from this checkout)."""
    source = subprocess.run(["git", "-C", str(REPO), "show", f"{commit}:prs_jax/remesh/collapse.py"],
                            check=True, capture_output=True, text=True).stdout
    path = Path(tempfile.mkdtemp(prefix="prs_collapse_")) / "collapse_baseline.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location("collapse_baseline", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module          # dataclasses look their module up while it loads
    spec.loader.exec_module(module)
    return module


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


def _cases(args):
    from prs_jax.bench import _prepare_case
    from prs_jax.coarse import coarse_with_faces
    from prs_jax.shapes import generate_shape, split_seed

    if args.faces:
        for target in args.faces:
            c, res = coarse_with_faces(generate_shape(split_seed("test", args.shape)), target)
            yield f"test:{args.shape} at {res} voxels", c.mc_verts, c.mc_faces, c.voxel_size
    else:
        case = _prepare_case(args.gt, args.resolution, 0)
        yield f"{args.gt} at {args.resolution} voxels", case["mc_verts"], case["mc_faces"], case["lam"]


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
        versions.insert(0, (f"baseline `{args.baseline}`", _baseline_module(args.baseline)))
    lines = ["| input | faces in / out | collapses | rounds | version | median s | all s | speed-up | result |",
             "|" + " --- |" * 9]
    for label, v, f, lam in _cases(args):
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
