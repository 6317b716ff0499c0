"""Time of the priors' host side before the network: the patch covering (``dense_patches``) and
the padded patch inputs (``patch_inputs``), in process, optionally against a baseline commit.

    .venv/bin/python experiments/bench_patches.py --faces 100000 1000000 --baseline f322e88 \
        --out experiments/results/bench_patches.md

Each version runs from its own ``git worktree`` checkout, in a fresh process per repeat (the
versions interleaved, the order reversed every other repeat), on the same input mesh (written
once to a temporary file). The inputs are ``stage_cases``'s (``--faces``: the generated test shape
at the resolution that gives about that many faces; otherwise ``--gt`` at ``--resolution``); the
covering settings are the shipped priors'. The result column is the sha256 of every input array,
so a change that keeps the inputs says so.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from perf_common import checkouts, remove_checkouts, speed_cells, stage_arguments, stage_cases  # shared perf helpers

from prs_jax.results import write_markdown

# what one repeat runs in its checkout: the covering and the inputs, each timed once
_CHILD = r"""
import hashlib, json, sys, time
import numpy as np
from prs_jax.patches.inputs import patch_inputs
from prs_jax.priors import load_priors_dir
from prs_jax.priors.inference import InferenceConfig, dense_patches
d = np.load(sys.argv[1])
v, f, lam = d["v"], d["f"], float(d["lam"])
cfg = InferenceConfig.from_cards(load_priors_dir("default")[0])
t = time.perf_counter(); patches = dense_patches(v, f, lam, cfg); cover = time.perf_counter() - t
t = time.perf_counter()
inp = patch_inputs(v, patches, lam, patch_size=cfg.patch_size)
inputs = time.perf_counter() - t
h = hashlib.sha256()
for k in sorted(inp):
    h.update(k.encode()); h.update(np.ascontiguousarray(inp[k]).tobytes())
print(json.dumps(dict(cover=cover, inputs=inputs, patches=len(patches), digest=h.hexdigest()[:12])))
"""


def _run(folder: Path, mesh: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(folder))
    out = subprocess.run([sys.executable, "-c", _CHILD, str(mesh)], env=env, cwd=folder, check=True,
                         capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main(argv=None):
    args = stage_arguments(__doc__.splitlines()[0], "covering and inputs").parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="prs_bench_patches_"))
    versions = checkouts(work, args.baseline)
    names = [name for name, *_ in versions]
    lines = ["| input | faces | patches | stage | version | commit | median s | all s | speed-up | result |",
             "|" + " --- |" * 10]
    try:
        for label, v, f, lam in stage_cases(args.gt, args.resolution, args.faces, args.shape):
            mesh = work / "mesh.npz"
            np.savez(mesh, v=v, f=f, lam=lam)
            times = {stage: {name: [] for name in names} for stage in ("cover", "inputs")}
            last = {}
            for r in range(args.repeats):
                for name, folder, _ in (versions if r % 2 == 0 else versions[::-1]):
                    last[name] = _run(folder, mesh)
                    for stage in times:
                        times[stage][name].append(last[name][stage])
                    print(f"{label}, {name}: covering {last[name]['cover']:.2f} s, "
                          f"inputs {last[name]['inputs']:.2f} s", file=sys.stderr, flush=True)
            digests = {name: last[name]["digest"] for name in names}
            for stage, title in (("cover", "covering"), ("inputs", "patch inputs")):
                for name, _, commit in versions:
                    lines.append(f"| {label} | {len(f)} | {last[name]['patches']} | {title} | {name} | `{commit}` | "
                                 f"{speed_cells(times[stage], digests, name, names[0])} |")
                    print(lines[-1], flush=True)
    finally:
        remove_checkouts(versions)
    print(write_markdown(args.out, "Patch covering and patch inputs",
                         "The shipped priors' covering settings, in process on this machine's CPU, a fresh process "
                         "per repeat; speed-up = median over repeats of the baseline's time / this commit's in the "
                         "same repeat; result = sha256 of every patch-input array.", "\n".join(lines), argv=argv))


if __name__ == "__main__":
    main()
