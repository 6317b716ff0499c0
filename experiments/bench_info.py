"""`prs info` and `prs --help` from the command line, against a baseline commit in the same run.

    .venv/bin/python experiments/bench_info.py --faces 100000 1000000 --repeats 5 \
        --baseline e3652eb --out experiments/results/bench_info.md

For every face count an MC33 mesh of one generated test shape is written to a temporary folder
(``bench_cli.make_input``). Each version (the baseline commit and HEAD, both checked out through
``git worktree`` and run in this virtualenv) runs ``prs info IN`` twice per repeat, interleaved
with the other version: first with an empty JAX cache (a new user's first call), then with the
cache the first call filled. The printed statistics of the two versions are compared line for
line. Medians of the repeats.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from perf_common import make_input  # the perf scripts' shared helpers

REPO = Path(__file__).resolve().parents[1]


def run(root: Path, args: list[str], cache: Path) -> tuple[float, str]:
    """(wall seconds, stdout) of ``prs ARGS`` with prs_jax imported from root. The child runs in
    the cache's parent folder: ``python -c`` puts its working directory first on sys.path, so a
    child started in the repository would import the checkout, not ``root``."""
    env = dict(os.environ, PYTHONPATH=str(root), PRS_JAX_CACHE_DIR=str(cache))
    cmd = [sys.executable, "-c", "import sys; from prs_jax.cli import main; sys.argv[0] = 'prs'; "
           "sys.exit(main())", *args]
    t = time.perf_counter()
    out = subprocess.run(cmd, env=env, cwd=cache.parent, capture_output=True, text=True, check=True)
    return time.perf_counter() - t, out.stdout


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--faces", type=int, nargs="+", default=[100_000])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--baseline", required=True, help="commit to compare against")
    ap.add_argument("--shape", type=int, default=0)
    ap.add_argument("--out", default="experiments/results/bench_info.md")
    args = ap.parse_args(argv)
    from prs_jax.results import write_markdown

    work = Path(tempfile.mkdtemp(prefix="prs_bench_info_"))
    versions = []
    for name, rev in (("baseline", args.baseline), ("this commit", "HEAD")):
        folder = work / name.replace(" ", "_")
        subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", "-f", str(folder), rev],
                       check=True, capture_output=True)
        short = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", rev], check=True,
                               capture_output=True, text=True).stdout.strip()
        versions.append((name, folder, short))
    lines = ["| command | MC33 faces | version | commit | first call (s) | second call (s) "
             "| speed-up first / second | same statistics |", "|" + " --- |" * 8]
    try:
        jobs = [("--help", None, ["--help"])]
        for target in args.faces:
            path, n_faces, _ = make_input(work, target, args.shape)
            jobs.append(("info", n_faces, ["info", str(path), "--json"]))
        for label, n_faces, cli_args in jobs:
            times = {name: ([], []) for name, _, _ in versions}
            texts = {}
            for name, root, _ in versions:              # each version imports its own tree
                probe = subprocess.run([sys.executable, "-c", "import prs_jax; print(prs_jax.__file__)"],
                                       env=dict(os.environ, PYTHONPATH=str(root)), cwd=work,
                                       capture_output=True, text=True, check=True).stdout
                assert probe.startswith(str(root)), (name, probe)
            for rep in range(args.repeats):
                for name, root, _ in versions:          # interleaved: drift hits both alike
                    cache = work / f"cache_{name.replace(' ', '_')}_{n_faces}_{rep}"
                    first, text = run(root, cli_args, cache)
                    second, _ = run(root, cli_args, cache)
                    shutil.rmtree(cache, ignore_errors=True)
                    times[name][0].append(first)
                    times[name][1].append(second)
                    texts[name] = text
                    print(f"{label} {n_faces or ''} {name} run {rep + 1}: {first:.2f} / {second:.2f} s",
                          flush=True)
            med = {k: (float(np.median(a)), float(np.median(b))) for k, (a, b) in times.items()}
            base = med["baseline"]
            for name, _, short in versions:
                m = med[name]
                ratio = "" if name == "baseline" else f"{base[0] / m[0]:.2f}x / {base[1] / m[1]:.2f}x"
                same = "" if name == "baseline" or label == "--help" else _compare(
                    _stats(texts["baseline"]), _stats(texts[name]))
                lines.append(f"| `prs {label}` | {n_faces or ''} | {name} | `{short}` | {m[0]:.2f} | "
                             f"{m[1]:.2f} | {ratio} | {same} |")
    finally:
        for _, folder, _ in versions:
            subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(folder)],
                           capture_output=True)
        shutil.rmtree(work, ignore_errors=True)
    write_markdown(args.out, "`prs info` and `prs --help` from the command line",
                   f"Shape test:{args.shape}; this machine (2 CPU cores); medians of {args.repeats} "
                   "runs per version, interleaved; first call = empty JAX cache, second = the cache "
                   "the first filled. Same statistics: every count equal, every float equal to 5 "
                   "significant digits (float64 here against float32 in the jitted version; a "
                   "sharp-edge count can differ by the edges whose dihedral angle is within rounding "
                   "of the threshold).", "\n".join(lines),
                   argv=argv, prog="experiments/bench_info.py")
    print("\n".join(lines))


def _compare(base: dict, new: dict) -> str:
    """"yes", or the entries that differ (baseline -> this commit)."""
    diff = [f"{k} {base.get(k)} -> {new.get(k)}" for k in sorted(set(base) | set(new))
            if base.get(k) != new.get(k)]
    return "yes" if not diff else "no: " + "; ".join(diff)


def _stats(text: str) -> dict:
    """The statistics, floats rounded to 5 significant digits: the numpy ``info`` measures area
    and edge lengths in float64, the jitted one in float32 (they differ in the 6th digit)."""
    import json

    return {k: (float(f"{v:.5g}") if isinstance(v, float) else v) for k, v in json.loads(text).items()
            if not isinstance(v, list)} | {k: [float(f"{x:.5g}") for x in v]
                                           for k, v in json.loads(text).items() if isinstance(v, list)}


if __name__ == "__main__":
    main()
