"""Seconds per shape of `prs data make`, against a baseline commit, in worker processes like the
real ones (a fresh process per version, so JAX compilations are paid as a data worker pays them).

    .venv/bin/python experiments/bench_data.py --shapes 8 --baseline 0ab7573 \
        --out experiments/results/bench_data.md

Versions: the baseline commit (``--labels all``, through ``git worktree``), this commit with
``--labels all`` and this commit with ``--labels fields``. Each makes the same shapes (train
split, dataset seed 0, v1 families, 48-192 voxels, at most 48 patches: fields_v1 of
experiments/train_priors.sh) one after the other in one process (a shape the pipeline refuses is skipped, by every
version alike); the table gives the median
seconds per shape and the ratio to the baseline, and checks that the three versions' shards are
equal (the fields-only ones except improvement and its mask).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]

WORKER = r"""
import json, sys, time
import numpy as np
from prs_jax.patches.dataset import DataConfig, make_shape_record
labels, out, start, n = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
kw = {} if labels == "all" else {"labels": labels}
cfg = DataConfig(patch_size=500, stages="raw", seed=0, resolution_range=(48, 192), max_seeds=48,
                 families="v1", **kw)
times = []
for i in range(start, start + n):
    t = time.perf_counter()
    try:                        # a shape the pipeline refuses is skipped, as `prs data make` does
        rec = make_shape_record("train", i, cfg)
    except ValueError:
        continue
    times.append(time.perf_counter() - t)
    np.savez(f"{out}/shape_{i}.npz", **rec["data"])
print(json.dumps(times))
"""


def run_version(root: Path, labels: str, out: Path, start: int, n: int, cwd: Path) -> list[float]:
    out.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, PYTHONPATH=str(root))
    proc = subprocess.run([sys.executable, "-c", WORKER, labels, str(out), str(start), str(n)],
                          env=env, cwd=cwd, capture_output=True, text=True)
    if proc.returncode:
        raise SystemExit(f"{root} {labels}: {proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def same_shards(a: Path, b: Path, skip=()) -> bool:
    if sorted(p.name for p in a.glob("*.npz")) != sorted(p.name for p in b.glob("*.npz")):
        return False
    for fa in sorted(a.glob("*.npz")):
        with np.load(fa) as za, np.load(b / fa.name) as zb:
            for k in za.files:
                if k not in skip and not np.array_equal(za[k], zb[k]):
                    return False
    return True


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", type=int, default=8)
    ap.add_argument("--start", type=int, default=5000, help="first shape index (not in a shipped folder)")
    ap.add_argument("--baseline", required=True)
    ap.add_argument("--out", default="experiments/results/bench_data.md")
    args = ap.parse_args(argv)
    from prs_jax.results import write_markdown

    work = Path(tempfile.mkdtemp(prefix="prs_bench_data_"))
    base = work / "baseline"
    subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", "-f", str(base), args.baseline],
                   check=True, capture_output=True)
    here = work / "head"
    subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", "-f", str(here), "HEAD"],
                   check=True, capture_output=True)
    short = {r: subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", r], check=True,
                               capture_output=True, text=True).stdout.strip() for r in (args.baseline, "HEAD")}
    versions = [("baseline, --labels all", base, "all", short[args.baseline]),
                ("this commit, --labels all", here, "all", short["HEAD"]),
                ("this commit, --labels fields", here, "fields", short["HEAD"])]
    rows = []
    try:
        for name, root, labels, commit in versions:
            t = time.perf_counter()
            times = run_version(root, labels, work / f"out_{len(rows)}", args.start, args.shapes, work)
            rows.append((name, commit, times, time.perf_counter() - t))
            print(f"{name}: median {np.median(times):.2f} s per shape, total {sum(times):.1f} s", flush=True)
        equal_all = same_shards(work / "out_0", work / "out_1")
        equal_fields = same_shards(work / "out_0", work / "out_2", skip=("improvement", "improvement_mask"))
    finally:
        for folder in (base, here):
            subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(folder)],
                           capture_output=True)
        shutil.rmtree(work, ignore_errors=True)
    b = rows[0][2]
    lines = ["| version | commit | median s / shape | total s (process) | speed-up (total) | shards |",
             "|" + " --- |" * 6]
    for i, (name, commit, times, wall) in enumerate(rows):
        same = "" if i == 0 else ("equal" if (equal_all if i == 1 else equal_fields) else "**differ**")
        if i == 2 and same == "equal":
            same = "equal but improvement and its mask"
        lines.append(f"| {name} | `{commit}` | {np.median(times):.2f} | {wall:.1f} | "
                     f"{'' if i == 0 else f'{rows[0][3] / wall:.2f}x'} | {same} |")
    per = " ".join(f"{x:.1f}" for x in b)
    write_markdown(args.out, "`prs data make`: seconds per shape",
                   f"Shapes train {args.start}..{args.start + args.shapes - 1} (dataset seed 0, v1 "
                   "families, 48-192 voxels, at most 48 patches of 500 vertices), one worker process "
                   f"per version, this machine (2 CPU cores). Baseline per shape: {per} s.",
                   "\n".join(lines), argv=argv, prog="experiments/bench_data.py")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
