"""Time of reading and writing a mesh file (``prs_jax.mesh.io``: ``load_mesh``, ``save_mesh``), in
process, optionally against a baseline commit's ``io.py``.

    .venv/bin/python experiments/bench_io.py --faces 100000 1000000 --baseline 8bf4fb8 \
        --out experiments/results/bench_io.md

The inputs are ``stage_cases``'s MC33 meshes, written once as OBJ (this checkout's writer) and as
binary PLY. Each version loads each file once untimed (the first PLY load imports trimesh), then
loads it (welding included, as ``prs remesh`` reads its input) and writes it back, ``--repeats``
times, the versions interleaved. The result column is the
sha256 of the loaded arrays and of the bytes written, so a version that reads or writes
differently says so.
"""

from __future__ import annotations

import hashlib
import tempfile
import time
from pathlib import Path

import numpy as np
from perf_common import module_at, speed_cells, stage_arguments, stage_cases  # shared perf helpers

from prs_jax.results import write_markdown


def main(argv=None):
    args = stage_arguments(__doc__.splitlines()[0], "mesh/io.py").parse_args(argv)
    from prs_jax.mesh import io as current

    versions = [("this checkout", current)]
    if args.baseline:
        versions.insert(0, (f"baseline `{args.baseline}`", module_at(args.baseline, "prs_jax/mesh/io.py")))
    lines = ["| input | faces | format | version | save median s | load median s | load, all s | load speed-up "
             "| result |", "|" + " --- |" * 9]
    work = Path(tempfile.mkdtemp(prefix="prs_bench_io_"))
    for label, v, f, _ in stage_cases(args.gt, args.resolution, args.faces, args.shape):
        for fmt in ("obj", "ply"):
            path = work / f"in_{len(f)}.{fmt}"
            current.save_mesh(path, v, f)
            loads = {name: [] for name, _ in versions}
            saves = {name: [] for name, _ in versions}
            digest = {}
            for _, module in versions:          # warm-up: the first PLY load imports trimesh
                module.load_mesh(path)
            for _ in range(args.repeats):
                for name, module in versions:
                    t0 = time.perf_counter()
                    lv, lf = module.load_mesh(path)
                    t1 = time.perf_counter()
                    out = work / f"out_{fmt}"
                    module.save_mesh(out.with_suffix(f".{fmt}"), lv, lf)
                    t2 = time.perf_counter()
                    loads[name].append(t1 - t0)
                    saves[name].append(t2 - t1)
                    h = hashlib.sha256(np.ascontiguousarray(lv).tobytes() + np.ascontiguousarray(lf).tobytes())
                    h.update(out.with_suffix(f".{fmt}").read_bytes())
                    digest[name] = h.hexdigest()[:12]
            for name, _ in versions:
                lines.append(f"| {label} | {len(f)} | {fmt} | {name} | {np.median(saves[name]):.2f} | "
                             + speed_cells(loads, digest, name, versions[0][0]) + " |")
                print(lines[-1], flush=True)
    text = write_markdown(args.out, "Reading and writing mesh files",
                          f"In process on this machine's CPU, medians of {args.repeats} interleaved repeats; load = "
                          "`load_mesh` with welding, save = `save_mesh`; load speed-up = median over repeats of the "
                          "baseline's time / this checkout's; result = sha256 of the loaded arrays and the bytes "
                          "written.", "\n".join(lines), argv=argv)
    print(text)


if __name__ == "__main__":
    main()
