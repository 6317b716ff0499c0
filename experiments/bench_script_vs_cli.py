"""Is a Python script as fast as `prs remesh`? The same mesh remeshed by the CLI and by a short
script calling the library (each a new process, with the persistent compilation cache warm).

    .venv/bin/python experiments/bench_script_vs_cli.py --faces 57000 --repeats 3 \
        --out experiments/results/bench_script_vs_cli.md

An MC33 mesh of a generated test shape with about ``--faces`` faces is written to a temporary
folder. One CLI call fills the cache; then, ``repeats`` times in turn, ``prs remesh IN -o OUT``
and ``python SCRIPT`` (load_mesh, the shipped priors, ``remesh``, save_mesh: what the README's
Python example does) run as subprocesses with the same environment. Medians of wall time, and
their ratio. ``remesh()`` switches the CLI's persistent cache on by itself
(``prs_jax.runtime.ensure_compilation_cache``), which is what makes the two match.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from prs_jax.results import write_markdown

SCRIPT = """
import sys
from prs_jax.mesh import load_mesh, save_mesh
from prs_jax.priors import load_priors_dir
from prs_jax.priors.providers import LearnedProvider
from prs_jax.remesh.pipeline import RemeshConfig, remesh

verts, faces = load_mesh(sys.argv[1])
out = remesh(verts, faces, LearnedProvider(*load_priors_dir("default")), RemeshConfig(), log=lambda *a: None)
save_mesh(sys.argv[2], out["verts"], out["faces"])
"""


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--faces", type=int, default=57_000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    from prs_jax.coarse.pipeline import coarse_with_faces
    from prs_jax.mesh.io import save_mesh
    from prs_jax.shapes import generate_shape, split_seed

    with tempfile.TemporaryDirectory(prefix="prs-script-cli-") as tmp:
        tmp = Path(tmp)
        c, res = coarse_with_faces(generate_shape(split_seed("test", 0)), args.faces)
        mesh = tmp / "in.obj"
        save_mesh(mesh, c.mc_verts, c.mc_faces)
        (tmp / "script.py").write_text(SCRIPT)
        cli = [sys.executable, "-m", "prs_jax", "remesh", str(mesh), "-o", str(tmp / "cli.obj"), "-q"]
        script = [sys.executable, str(tmp / "script.py"), str(mesh), str(tmp / "script.obj")]
        subprocess.run(cli, check=True, capture_output=True)           # fills the compilation cache
        times = {"prs remesh": [], "script (remesh())": []}
        for k in range(args.repeats):
            for name, cmd in (("prs remesh", cli), ("script (remesh())", script)):
                t0 = time.perf_counter()
                subprocess.run(cmd, check=True, capture_output=True)
                times[name].append(time.perf_counter() - t0)
                print(f"run {k + 1}: {name} {times[name][-1]:.2f} s", flush=True)
        same = (tmp / "cli.obj").read_bytes().split(b"\n", 1)[1] == (tmp / "script.obj").read_bytes().split(b"\n", 1)[1]
    cli_s, script_s = np.median(times["prs remesh"]), np.median(times["script (remesh())"])
    body = "\n".join([
        "| caller | median s | all s |", "| --- | ---: | --- |",
        *[f"| {n} | {np.median(t):.2f} | {', '.join(f'{x:.2f}' for x in t)} |" for n, t in times.items()],
        "", f"Script / CLI: {script_s / cli_s:.2f}x. Same mesh written (after the header line): {same}."])
    print(write_markdown(args.out, "A script against the command line",
                         f"{len(c.mc_faces)} faces (test:0 at {res} voxels), shipped priors, new processes with a "
                         f"warm persistent compilation cache, medians of {args.repeats} interleaved runs, this "
                         "machine's CPU.", body, argv=argv))


if __name__ == "__main__":
    main()
