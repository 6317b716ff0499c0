"""Helpers shared by the performance scripts of experiments/ (``bench_cli.py``, ``bench_batch.py``,
``bench_info.py``, ``bench_edit_step.py``, ``cli_overhead.py``, ``input_floor.py``,
``warm_call_costs.py``): the input meshes, the floor (making an input) and the subprocess timer.
A script run as ``python experiments/NAME.py`` finds this module beside it.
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
    path, case, res = make_input_case(folder, faces, shape_index)
    return path, len(case.mc_faces), res


def make_input_case(folder: Path, faces: int, shape_index: int):
    """:func:`make_input`, returning ``(path, case, resolution)``: the case (``coarse_with_faces``'s)
    holds the ground truth the input was made from, for :func:`input_floor`."""
    import trimesh

    from prs_jax.coarse import coarse_with_faces
    from prs_jax.shapes import generate_shape, split_seed

    c, res = coarse_with_faces(generate_shape(split_seed("test", shape_index)), faces)
    path = folder / f"mc_{len(c.mc_faces)}.obj"
    trimesh.Trimesh(c.mc_verts, c.mc_faces, process=False).export(path)
    return path, c, res


def input_floor(gt_verts, gt_faces, voxel_size: float) -> tuple[float, float]:
    """Seconds to make an MC33 input from its ground-truth mesh at λ = ``voxel_size``, in process,
    two ways: ``(prs mc's, dense)``. ``prs mc``'s is the narrow-band distance grid and MC33
    (``mc_from_mesh``); dense is a libigl distance at every grid point and scikit-image's
    marching cubes, the way that needs no code of this project."""
    from skimage.measure import marching_cubes

    from prs_jax.coarse.inputs import mc_from_mesh
    from prs_jax.coarse.sdf import signed_distance_grid

    t = time.perf_counter()
    mc_from_mesh(gt_verts, gt_faces, voxel_size=voxel_size)
    narrow = time.perf_counter() - t
    t = time.perf_counter()
    grid, _ = signed_distance_grid(gt_verts, gt_faces, voxel_size, dense=True)
    marching_cubes(grid, 0.0)
    return narrow, time.perf_counter() - t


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


def checkouts(work: Path, baseline: str | None) -> list[tuple[str, Path, str]]:
    """``(name, folder, short commit)`` of the versions a benchmark compares: the baseline commit
    (when given) and HEAD, each checked out with ``git worktree`` under ``work``, so edits made
    while it runs cannot leak in. :func:`remove_checkouts` takes them away again."""
    out = []
    for name, rev in (("baseline", baseline), ("this commit", "HEAD")):
        if rev is None:
            continue
        folder = work / name.replace(" ", "_")
        subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", "-f", str(folder), rev],
                       check=True, capture_output=True)
        short = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", rev],
                               check=True, capture_output=True, text=True).stdout.strip()
        out.append((name, folder, short))
    return out


def remove_checkouts(versions) -> None:
    """Remove the worktrees of :func:`checkouts`."""
    for _, folder, *_ in versions:
        subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(folder)], capture_output=True)


def module_at(commit: str, relpath: str):
    """The module ``relpath`` (e.g. ``prs_jax/remesh/collapse.py``) as it is at ``commit``,
    loaded from that commit's source; it imports the rest of prs_jax from this checkout."""
    import importlib.util
    import tempfile

    source = subprocess.run(["git", "-C", str(REPO), "show", f"{commit}:{relpath}"],
                            check=True, capture_output=True, text=True).stdout
    name = Path(relpath).stem + "_baseline"
    path = Path(tempfile.mkdtemp(prefix="prs_baseline_")) / f"{name}.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module          # dataclasses look their module up while it loads
    spec.loader.exec_module(module)
    return module


def stage_cases(gt: str, resolution: int, faces, shape: int):
    """The inputs of the single-stage benchmarks: ``(label, verts, faces, λ)`` for generated test
    shape ``shape`` at about each of ``faces`` faces, or for the bench spec ``gt`` at
    ``resolution`` voxels when ``faces`` is empty."""
    from prs_jax.bench import _prepare_case
    from prs_jax.coarse import coarse_with_faces
    from prs_jax.shapes import generate_shape, split_seed

    if faces:
        for target in faces:
            c, res = coarse_with_faces(generate_shape(split_seed("test", shape)), target)
            yield f"test:{shape} at {res} voxels", c.mc_verts, c.mc_faces, c.voxel_size
    else:
        case = _prepare_case(gt, resolution, 0)
        yield f"{gt} at {resolution} voxels", case["mc_verts"], case["mc_faces"], case["lam"]


def stage_arguments(description: str, stage: str):
    """The command line of the single-stage benchmarks (``bench_collapse.py``, ``bench_refine.py``):
    inputs (:func:`stage_cases`), ``--baseline``, ``--repeats`` and ``--out``."""
    import argparse

    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--gt", default="val:0")
    ap.add_argument("--resolution", type=int, default=96)
    ap.add_argument("--faces", type=int, nargs="+", help="generated test-shape inputs of about these face counts")
    ap.add_argument("--shape", type=int, default=0)
    ap.add_argument("--baseline", help=f"commit whose {stage} runs beside this checkout's")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", required=True)
    return ap


def interleaved(versions, repeats: int, label: str, call) -> tuple[dict, dict]:
    """``call(module)`` for each ``(name, module)`` of ``versions``, ``repeats`` times, the versions
    interleaved so that drift hits them alike. Returns ``(seconds, last result)`` by name."""
    times = {name: [] for name, _ in versions}
    last = {}
    for _ in range(repeats):
        for name, module in versions:
            t0 = time.perf_counter()
            last[name] = call(module)
            times[name].append(time.perf_counter() - t0)
            print(f"{label}, {name}: {times[name][-1]:.2f} s", file=sys.stderr, flush=True)
    return times, last


def speed_cells(times: dict, digests: dict, name: str, base: str) -> str:
    """The table cells ``median s | all s | speed-up | result`` of version ``name`` against ``base``
    (the speed-up: the median over repeats of the base's time / this one's in the same repeat)."""
    import numpy as np

    ts = np.array(times[name])
    ratio = "" if name == base else f"{np.median(np.array(times[base]) / ts):.2f}x"
    same = "" if name == base else ("same as baseline" if digests[name] == digests[base] else "differs")
    return f"{np.median(ts):.2f} | {', '.join(f'{t:.2f}' for t in ts)} | {ratio} | `{digests[name]}` {same}"
