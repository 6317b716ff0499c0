"""Many meshes from the command line: `prs remesh IN... -o OUTDIR` with one and two jobs.

    .venv/bin/python experiments/bench_batch.py --shapes 6 --resolution 96 --out experiments/results/bench_batch.md
    .venv/bin/python experiments/bench_batch.py --shapes 20 --faces 30000 150000 \
        --out experiments/results/bench_batch_floor.md

With ``--faces LO HI`` the inputs span that many faces instead of one resolution (shape i gets
about ``LO + i (HI - LO) / (N - 1)`` faces), and the table compares the batch with the floor:
making the same inputs at each input's λ, in process (so without any start-up), summed over the
inputs, the two ways ``perf_common.input_floor`` times: ``prs mc``'s (a narrow-band distance
grid and MC33) and a dense libigl grid with scikit-image's marching cubes.

Inputs are MC33 meshes of the first N test-split shapes at the given resolution (what the
real-mesh table's 96-voxel column feeds PRS; about 50-90k faces each). Each configuration runs
from a fresh process with an empty JAX compilation cache (cold) and then again (warm), as a
user's first and later batches would. A batch compiles once per worker process, so a batch's
time per mesh approaches the in-process remesh time; that is the number to compare with a
per-shape peer time. Also checks that one and two jobs write byte-identical outputs.

``--baseline COMMIT`` runs that commit's batches beside this one's (both checked out with
``git worktree``), ``--repeats`` times, interleaved with the order reversed every other run, and
gives each version's median and the median of the runs' paired speed-ups; with ``--faces`` the
floor is timed again in every run, so each multiple of it is measured in the same hour as the
batch it divides. The outputs of the two versions are compared byte for byte.

    .venv/bin/python experiments/bench_batch.py --shapes 10 --faces 30000 150000 --jobs 1 \
        --baseline c64f789 --repeats 2 --out experiments/results/bench_batch_baseline.md
"""

from __future__ import annotations

import argparse
import hashlib
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
from perf_common import REPO, checkouts, input_floor, remove_checkouts, run_cli  # the perf scripts' shared helpers


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", type=int, default=6)
    ap.add_argument("--resolution", type=int, default=96)
    ap.add_argument("--faces", type=int, nargs=2, metavar=("LO", "HI"),
                    help="inputs from LO to HI faces (instead of one --resolution), timed against the floor")
    ap.add_argument("--jobs", nargs="+", default=["1", "2"],
                    help="job counts to compare: whole numbers or auto (what prs remesh chooses)")
    ap.add_argument("--baseline", help="commit whose batches run beside this checkout's, interleaved")
    ap.add_argument("--repeats", type=int, default=1, help="runs per configuration (medians are reported)")
    ap.add_argument("--out", default="experiments/results/bench_batch.md")
    args = ap.parse_args(argv)
    bad = [j for j in args.jobs if j != "auto" and not (j.isdigit() and int(j) >= 1)]
    if bad:
        ap.error(f"--jobs takes whole numbers >= 1 or auto, not {' '.join(bad)}")
    import trimesh

    from prs_jax.coarse import coarse_with_faces, make_coarse
    from prs_jax.results import git_commit, write_markdown
    from prs_jax.shapes import generate_shape, split_seed

    work = Path(tempfile.mkdtemp(prefix="prs_bench_batch_"))
    versions = checkouts(work, args.baseline) if args.baseline else [("this commit", REPO, git_commit())]
    try:
        inputs, faces, cases, resolutions = [], [], [], []
        for i in range(args.shapes):
            shape = generate_shape(split_seed("test", i))
            if args.faces:
                lo, hi = args.faces
                want = lo + i * (hi - lo) / max(args.shapes - 1, 1)
                c, res = coarse_with_faces(shape, int(want))
                cases.append(c)
                resolutions.append(res)
            else:
                c = make_coarse(shape, seed=0, resolution=args.resolution, collapse_fraction=None)
            path = work / "in" / f"test{i}.obj"
            path.parent.mkdir(exist_ok=True)
            trimesh.Trimesh(c.mc_verts, c.mc_faces, process=False).export(path)
            inputs.append(str(path))
            faces.append(len(c.mc_faces))
        n = len(inputs)
        times = {}          # (jobs, version) -> {"cold": [...], "warm": [...], "rss": [...]}
        floors = []         # per run: (prs mc's, dense) summed over the inputs
        floor_cores = []    # per run: the floor's CPU seconds per wall second (the cores it kept busy)
        digests = {}
        for rep in range(args.repeats):
            if cases:       # the floor, making the inputs from their meshes at their λ, in this run
                cpu, wall = time.process_time(), time.perf_counter()
                runs = [input_floor(c.gt_verts, c.gt_faces, c.voxel_size) for c in cases]
                floor_cores.append((time.process_time() - cpu) / (time.perf_counter() - wall))
                floors.append((sum(r[0] for r in runs), sum(r[1] for r in runs)))
            for jobs in args.jobs:
                for name, root, _ in (versions if rep % 2 == 0 else versions[::-1]):
                    tag = f"{name.replace(' ', '_')}_{jobs}"
                    cache, out = work / f"cache_{tag}_{rep}", work / f"out_{tag}"
                    t = times.setdefault((jobs, name), dict(cold=[], warm=[], rss=[]))
                    for call in ("cold", "warm"):
                        wall, rss, code = run_cli(root, ["remesh", *inputs, "-o", str(out), "-q", "--jobs", str(jobs)],
                                                  cache, work)
                        if code:
                            raise SystemExit(f"{name}: prs remesh --jobs {jobs} failed")
                        t[call].append(wall)
                        t["rss"].append(rss)
                        print(f"run {rep + 1}, {name}, --jobs {jobs} {call}: {wall:.1f} s for {n} meshes, "
                              f"peak RSS {rss:.2f} GiB", flush=True)
                    digests[(jobs, name)] = tuple(hashlib.sha256(p.read_bytes()).hexdigest()
                                                  for p in sorted(out.glob("*.obj")))
        same = len(set(digests.values())) == 1
        floor = np.array(floors) if floors else None
        lines = ["| jobs | version | commit | cold batch (s) | cold per mesh (s) | warm batch (s) | warm per mesh (s) "
                 "| peak RSS (GiB) | speed-up cold / warm |" + (" cold / warm per `prs mc` floor | cold / warm "
                                                                  "per dense floor |" if cases else ""),
                 "| ---: | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |" + (" ---: | ---: |" if cases else "")]
        for jobs in args.jobs:
            for name, _, short in versions:
                t = {k: np.array(v) for k, v in times[(jobs, name)].items()}
                cw, ww = float(np.median(t["cold"])), float(np.median(t["warm"]))
                speed = ""
                if args.baseline and name != "baseline":
                    b = {k: np.array(v) for k, v in times[(jobs, "baseline")].items()}
                    speed = (f"{np.median(b['cold'] / t['cold']):.2f}x / {np.median(b['warm'] / t['warm']):.2f}x")
                mult = ""
                if cases:
                    narrow, dense = floor[:, 0], floor[:, 1]
                    mult = (f" {np.median(t['cold'] / narrow):.1f}x / {np.median(t['warm'] / narrow):.1f}x "
                            f"| {np.median(t['cold'] / dense):.2f}x / {np.median(t['warm'] / dense):.2f}x |")
                lines.append(f"| {jobs} | {name} | `{short}` | {cw:.1f} | {cw / n:.2f} | {ww:.1f} | "
                             f"{ww / n:.2f} | {t['rss'].max():.2f} | {speed} |" + mult)
        if cases:
            med = np.median(floor, axis=0)
            lines.append(f"\nThe floors, making the {n} inputs in process (in every run, medians of {len(floor)}; "
                         f"resolutions {min(resolutions)}-{max(resolutions)}): `prs mc`'s narrow-band distance grid "
                         f"and MC33 (`mc_from_mesh`) {med[0]:.1f} s in all, {med[0] / n:.2f} s per mesh; a dense "
                         f"libigl distance grid and scikit-image's marching cubes {med[1]:.1f} s in all, "
                         f"{med[1] / n:.2f} s per mesh; the floors kept {np.median(floor_cores):.2f} cores busy "
                         "(CPU seconds per wall second). A multiple is the median over runs of the batch's time / "
                         "that run's floor.")
        where = (f"at {min(resolutions)}-{max(resolutions)} voxels" if cases else f"at {args.resolution} voxels")
        desc = (f"{n} MC33 meshes of test:0-{n - 1} {where} ({min(faces)}-{max(faces)} faces, "
                f"mean {sum(faces) / n:.0f}); shipped priors, one pass; this machine (2 CPU cores); medians of "
                f"{args.repeats} run(s) per configuration, interleaved (the order reversed every other run); "
                "speed-up = median over runs of the baseline's time / this version's; cold = empty JAX "
                f"compilation cache. Outputs byte-identical across job counts and versions: {'yes' if same else 'NO'}. "
                "Peak RSS: the `prs` process's, as wait4 reports it.")
        print(write_markdown(args.out, "Batches of meshes from the command line", desc, "\n".join(lines),
                             argv=argv))
    finally:
        if args.baseline:
            remove_checkouts(versions)
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
