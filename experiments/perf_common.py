"""Helpers shared by the performance scripts of experiments/ (``bench_cli.py``, ``bench_batch.py``,
``bench_info.py``, ``bench_edit_step.py``, ``cli_overhead.py``): the input meshes and the
subprocess timer. A script run as ``python experiments/NAME.py`` finds this module beside it.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def make_input(folder: Path, faces: int, shape_index: int) -> tuple[Path, int, int]:
    """An MC33 mesh of generated test shape ``shape_index`` with about ``faces`` faces, written to
    ``folder``: ``(path, faces, resolution)``."""
    import trimesh

    from prs_jax.coarse import coarse_with_faces
    from prs_jax.shapes import generate_shape, split_seed

    c, res = coarse_with_faces(generate_shape(split_seed("test", shape_index)), faces)
    path = folder / f"mc_{len(c.mc_faces)}.obj"
    trimesh.Trimesh(c.mc_verts, c.mc_faces, process=False).export(path)
    return path, len(c.mc_faces), res


def run_cli(root: Path, args: list[str], cache: Path, cwd: Path) -> tuple[float, float, int]:
    """(wall seconds, peak RSS GiB, exit code) of ``prs ARGS`` with prs_jax imported from root."""
    env = dict(os.environ, PYTHONPATH=str(root), PRS_JAX_CACHE_DIR=str(cache))
    cmd = [sys.executable, "-c", "import sys; from prs_jax.cli import main; sys.argv[0] = 'prs'; "
           "sys.exit(main())", *args]
    t = time.perf_counter()
    proc = subprocess.Popen(cmd, env=env, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t
    err = proc.stderr.read().decode(errors="replace")
    proc.stderr.close()
    code = os.waitstatus_to_exitcode(status)
    if code != 0:
        print(err[-2000:], file=sys.stderr)
    return wall, usage.ru_maxrss / 2**20, code
