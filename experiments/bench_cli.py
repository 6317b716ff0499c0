"""`prs remesh` from the command line, as a user meets it: wall time, start-up and compilation
included, against a baseline commit measured in the same run.

    .venv/bin/python experiments/bench_cli.py --faces 50000 100000 200000 --repeats 3 \
        --baseline f3f5580 --out experiments/results/bench_remesh_cli.md

For every face count, an MC33 mesh of one generated test shape (resolution chosen to give about
that many faces) is written to a temporary folder. Each code version (the baseline commit,
and the checked-out HEAD, both through ``git worktree``) then runs, ``repeats`` times, in turn:

* **cold**: ``prs remesh IN -o OUT`` with an empty JAX compilation cache (a first call);
* **warm**: the same command again with the cache the cold call filled (every later call).

Both versions run in this virtualenv (the baseline through ``PYTHONPATH``), so only the code
differs. Peak RSS is the child's ``ru_maxrss``. The outputs of the two versions are compared
byte for byte, so the table also says whether the speed-up changed the result. Medians of the
repeats are reported, and each speed-up is the median of the runs' own ratios (the order of the
versions is reversed every other run). ``--floor`` also times making each input in every run
(``perf_common.input_floor``) and gives each call as a multiple of that floor.
"""

from __future__ import annotations

import argparse
import hashlib
import shlex
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

# the perf scripts' shared helpers, beside this file
from perf_common import checkouts, input_floor, make_input_case, remove_checkouts, run_cli


def digest(path: Path) -> str:
    """sha256 of the written mesh's arrays (float64 vertices, int64 faces, as read back without
    merging), not of the file: a writer's header comment (trimesh's, then prs_jax's own since
    0fd571c) does not make two equal meshes differ."""
    from prs_jax.mesh.io import load_mesh

    v, f = load_mesh(path, merge=False)
    return hashlib.sha256(np.ascontiguousarray(v, np.float64).tobytes()
                          + np.ascontiguousarray(f, np.int64).tobytes()).hexdigest()[:12]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--faces", type=int, nargs="+", default=[100_000])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--baseline", help="commit to compare against (default: none)")
    ap.add_argument("--shape", type=int, default=0)
    ap.add_argument("--priors", help="also run this commit with `--priors DIR` (candidate weights), "
                                     "against this commit with the shipped ones when there is no --baseline")
    ap.add_argument("--variant", action="append", default=[], metavar="ARGS",
                    help="also run this commit with these extra `prs remesh` arguments (quoted; "
                         "repeatable), e.g. --variant '--no-warmup'")
    ap.add_argument("--floor", action="store_true",
                    help="also time making each input (perf_common.input_floor) in every run, and "
                         "report the calls as multiples of it")
    ap.add_argument("--out", default="experiments/results/bench_remesh_cli.md")
    args = ap.parse_args(argv)
    from prs_jax.results import git_commit, write_markdown

    work = Path(tempfile.mkdtemp(prefix="prs_bench_cli_"))
    commit = git_commit()
    if commit.endswith("+dirty"):
        print("bench_cli: uncommitted changes are not measured (both versions are checked-out "
              "commits, so edits made while this runs cannot leak in)", file=sys.stderr)
    worktrees = checkouts(work, args.baseline)
    versions = [(name, folder, short, []) for name, folder, short in worktrees]
    if args.priors:
        versions.append(("this commit, --priors", versions[-1][1], versions[-1][2],
                         ["--priors", str(Path(args.priors).resolve())]))
    for extra in args.variant:
        versions.append((f"this commit, {extra}", versions[-1][1], versions[-1][2], shlex.split(extra)))
    rows, floors = [], {}
    try:
        help_times = {}
        for name, root, _ in worktrees:
            help_times[name] = float(np.median([run_cli(root, ["--help"], work / "c_help", work)[0]
                                                for _ in range(args.repeats)]))
        for target in args.faces:
            path, case, res = make_input_case(work, target, args.shape)
            n_faces = len(case.mc_faces)
            res_by_version = {}
            for rep in range(args.repeats):
                if args.floor:      # in this process, between the runs: the same drift as theirs
                    floors.setdefault(n_faces, []).append(input_floor(case.gt_verts, case.gt_faces, case.voxel_size))
                # interleaved, the order reversed every other run: drift hits both alike
                for name, root, _, extra in (versions if rep % 2 == 0 else versions[::-1]):
                    cache = work / f"cache_{name.replace(' ', '_')}_{n_faces}_{rep}"
                    shutil.rmtree(cache, ignore_errors=True)
                    out = work / f"out_{name.replace(' ', '_')}_{n_faces}.obj"
                    cmd = ["remesh", str(path), "-o", str(out), "-q", *extra]
                    cold = run_cli(root, cmd, cache, work)
                    warm = run_cli(root, cmd, cache, work)
                    if cold[2] or warm[2]:
                        raise SystemExit(f"{name}: prs remesh failed on {path}")
                    r = res_by_version.setdefault(name, dict(cold=[], warm=[], rss=[]))
                    r["cold"].append(cold[0])
                    r["warm"].append(warm[0])
                    r["rss"].append(max(cold[1], warm[1]))
                    r["digest"] = digest(out)
                    print(f"{n_faces} faces, {name}, run {rep + 1}: cold {cold[0]:.1f} s, warm "
                          f"{warm[0]:.1f} s, peak RSS {max(cold[1], warm[1]):.2f} GiB", flush=True)
            for name, _, commit, _ in versions:
                r = res_by_version[name]
                rows.append(dict(faces=n_faces, res=res, version=name, commit=commit,
                                 cold=float(np.median(r["cold"])), warm=float(np.median(r["warm"])),
                                 rss=float(np.max(r["rss"])), digest=r["digest"],
                                 runs=(np.array(r["cold"]), np.array(r["warm"]))))
    finally:
        remove_checkouts(worktrees)
        shutil.rmtree(work, ignore_errors=True)
    lines = ["| MC33 faces | res | version | commit | cold call (s) | warm call (s) | peak RSS (GiB) "
             "| speed-up cold / warm | output sha256 (arrays) |", "|" + " --- |" * 9]
    # the speed-up is the median of the runs' own ratios: each run measures both versions back to
    # back, so a machine that speeds up or slows down between runs (this one drifts by up to
    # 1.7x over an hour) moves both sides of a ratio, while it moves one median more than the other
    base_name = "baseline" if args.baseline else "this commit"
    base_rows = {r["faces"]: r for r in rows if r["version"] == base_name}
    for r in rows:
        b = base_rows.get(r["faces"])
        ratio = "" if b is None or b is r else (f"{np.median(b['runs'][0] / r['runs'][0]):.2f}x / "
                                                f"{np.median(b['runs'][1] / r['runs'][1]):.2f}x")
        same = "" if b is None or b is r else (
            f" (same as {base_name})" if b["digest"] == r["digest"] else " (differs)")
        lines.append(f"| {r['faces']} | {r['res']} | {r['version']} | `{r['commit']}` | {r['cold']:.1f} | "
                     f"{r['warm']:.1f} | {r['rss']:.2f} | {ratio} | `{r['digest']}`{same} |")
    if floors:
        lines += ["", "The floor, making the input from the ground-truth mesh in each run (in process): "
                  "`prs mc`'s narrow-band grid and MC33, and a dense libigl grid with scikit-image's "
                  "marching cubes; a call's multiple is the median over runs of its time / the run's "
                  "floor.", "",
                  "| MC33 faces | version | `prs mc` floor (s) | dense floor (s) | cold / dense floor "
                  "| warm / dense floor | warm / `prs mc` floor |", "|" + " --- |" * 7]
        for r in rows:
            fl = np.array(floors[r["faces"]])
            lines.append(f"| {r['faces']} | {r['version']} | {np.median(fl[:, 0]):.2f} | {np.median(fl[:, 1]):.2f} | "
                         f"{np.median(r['runs'][0] / fl[:, 1]):.2f}x | {np.median(r['runs'][1] / fl[:, 1]):.2f}x | "
                         f"{np.median(r['runs'][1] / fl[:, 0]):.2f}x |")
    ours = [r for r in rows if r["version"] == "this commit"]
    for a, b in zip(ours, ours[1:]):
        lines.append(f"\nGrowth (this commit, warm): {b['warm'] / a['warm']:.2f}x time for "
                     f"{b['faces'] / a['faces']:.2f}x faces ({a['faces']} -> {b['faces']}).")
    lines.append("\n`prs --help`: " + ", ".join(f"{k} {v:.2f} s" for k, v in help_times.items()) + ".")
    write_markdown(args.out, "`prs remesh` from the command line",
                   f"Shape test:{args.shape}; shipped priors"
                   + (f" (and `--priors {args.priors}` on this commit)" if args.priors else "")
                   + "; this machine (2 CPU cores); medians of "
                   f"{args.repeats} runs per version, interleaved (the order reversed every other "
                   "run); speed-up = median over runs of the baseline's time / this version's in "
                   "the same run; cold = empty JAX compilation cache, warm = the second call.",
                   "\n".join(lines), argv=argv,
                   prog="experiments/bench_cli.py")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
