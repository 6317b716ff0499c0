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
"""

from __future__ import annotations

import argparse
import hashlib
import shutil
import tempfile
from pathlib import Path

from perf_common import input_floor, run_cli  # the perf scripts' shared helpers

REPO = Path(__file__).resolve().parents[1]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", type=int, default=6)
    ap.add_argument("--resolution", type=int, default=96)
    ap.add_argument("--faces", type=int, nargs=2, metavar=("LO", "HI"),
                    help="inputs from LO to HI faces (instead of one --resolution), timed against the floor")
    ap.add_argument("--jobs", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--out", default="experiments/results/bench_batch.md")
    args = ap.parse_args(argv)
    import trimesh

    from prs_jax.coarse import coarse_with_faces, make_coarse
    from prs_jax.results import write_markdown
    from prs_jax.shapes import generate_shape, split_seed

    work = Path(tempfile.mkdtemp(prefix="prs_bench_batch_"))
    try:
        inputs, faces, floor, floor_dense, resolutions = [], [], [], [], []
        for i in range(args.shapes):
            shape = generate_shape(split_seed("test", i))
            if args.faces:
                lo, hi = args.faces
                want = lo + i * (hi - lo) / max(args.shapes - 1, 1)
                c, res = coarse_with_faces(shape, int(want))
                # the floor: making this input from its mesh at the same λ
                narrow, dense = input_floor(c.gt_verts, c.gt_faces, c.voxel_size)
                floor.append(narrow)
                floor_dense.append(dense)
                resolutions.append(res)
            else:
                c = make_coarse(shape, seed=0, resolution=args.resolution, collapse_fraction=None)
            path = work / "in" / f"test{i}.obj"
            path.parent.mkdir(exist_ok=True)
            trimesh.Trimesh(c.mc_verts, c.mc_faces, process=False).export(path)
            inputs.append(str(path))
            faces.append(len(c.mc_faces))
        rows, digests = [], {}
        for jobs in args.jobs:
            cache = work / f"cache_{jobs}"
            out = work / f"out_{jobs}"
            times = []
            for call in ("cold", "warm"):
                wall, rss, code = run_cli(REPO, ["remesh", *inputs, "-o", str(out), "-q", "--jobs", str(jobs)],
                                          cache, work)
                if code:
                    raise SystemExit(f"prs remesh --jobs {jobs} failed")
                times.append((wall, rss))
                print(f"--jobs {jobs} {call}: {wall:.1f} s for {len(inputs)} meshes, peak RSS {rss:.2f} GiB",
                      flush=True)
            digests[jobs] = {p.name: hashlib.sha256(p.read_bytes()).hexdigest()
                             for p in sorted(out.glob("*.obj"))}
            rows.append((jobs, times))
        same = len({tuple(sorted(d.items())) for d in digests.values()}) == 1
        n = len(inputs)
        lines = ["| jobs | cold batch (s) | cold per mesh (s) | warm batch (s) | warm per mesh (s) | "
                 "peak RSS (GiB) |" + (" cold / warm per `prs mc` floor | cold / warm per dense floor |"
                                       if floor else ""),
                 "| ---: | ---: | ---: | ---: | ---: | ---: |" + (" ---: | ---: |" if floor else "")]
        for jobs, ((cw, cr), (ww, wr)) in rows:
            lines.append(f"| {jobs} | {cw:.1f} | {cw / n:.1f} | {ww:.1f} | {ww / n:.1f} | {max(cr, wr):.2f} |"
                         + (f" {cw / sum(floor):.1f}x / {ww / sum(floor):.1f}x | {cw / sum(floor_dense):.1f}x / "
                            f"{ww / sum(floor_dense):.1f}x |" if floor else ""))
        if floor:
            lines.append(f"\nThe floors, making the {n} inputs in process (one run each; resolutions "
                         f"{min(resolutions)}-{max(resolutions)}): `prs mc`'s narrow-band distance grid and MC33 "
                         f"(`mc_from_mesh`) {sum(floor):.1f} s in all, {sum(floor) / n:.2f} s per mesh; a dense "
                         f"libigl distance grid and scikit-image's marching cubes {sum(floor_dense):.1f} s in all, "
                         f"{sum(floor_dense) / n:.2f} s per mesh.")
        where = (f"at {min(resolutions)}-{max(resolutions)} voxels" if floor else f"at {args.resolution} voxels")
        desc = (f"{n} MC33 meshes of test:0-{n - 1} {where} ({min(faces)}-{max(faces)} faces, "
                f"mean {sum(faces) / n:.0f}); shipped priors, one pass; this machine (2 CPU cores); one run per "
                f"configuration; cold = empty JAX compilation cache. Outputs of every job count byte-identical: "
                f"{'yes' if same else 'NO'}. Peak RSS: the `prs` process's, as wait4 reports it.")
        print(write_markdown(args.out, "Batches of meshes from the command line", desc, "\n".join(lines),
                             argv=argv))
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
