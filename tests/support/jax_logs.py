"""Run `prs remesh` in a fresh process and report what JAX traced and compiled there (which
thread compiled which program), from JAX's own compile log. Used by test_compiles and
test_exported: only a new process shows the per-process costs they guard against."""

import json
import os
import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent("""
    import json, logging, re, sys, threading
    import jax
    jax.config.update("jax_log_compiles", True)
    compiled, traced = [], []

    class Catch(logging.Handler):
        def emit(self, record):
            msg = record.getMessage()
            m = re.match(r"Compiling jit\\((.*?)\\) with", msg)
            if m:
                compiled.append([threading.current_thread().name, m.group(1)])
            m = re.match(r"Finished tracing (\\S+) for", msg)
            if m:
                traced.append(m.group(1))

    for name in ("jax._src.interpreters.pxla", "jax._src.dispatch", "jax._src.pjit"):
        lg = logging.getLogger(name)
        lg.addHandler(Catch())
        lg.setLevel(logging.DEBUG)
        lg.propagate = False
    from prs_jax.cli import main
    code = main(["remesh", sys.argv[1], "-o", sys.argv[2], "-q"])
    print(json.dumps({"code": code, "compiled": compiled, "traced": traced}))
""")


def write_test_mesh(path, *, shape_index: int, resolution: int) -> None:
    """An MC33 mesh of a generated test shape, written to ``path``."""
    import trimesh

    from prs_jax.coarse.pipeline import make_coarse
    from prs_jax.shapes import generate_shape, split_seed

    c = make_coarse(generate_shape(split_seed("test", shape_index)), seed=0, resolution=resolution,
                    collapse_fraction=None)
    trimesh.Trimesh(c.mc_verts, c.mc_faces, process=False).export(path)


def remesh_logged(in_path, out_path, cache) -> dict:
    """``prs remesh IN -o OUT -q`` in a new process with ``PRS_JAX_CACHE_DIR=cache``. Returns
    ``{"compiled": [[thread, program], ...], "traced": [function, ...]}``; asserts it succeeded."""
    env = dict(os.environ, PRS_JAX_CACHE_DIR=str(cache))
    run = subprocess.run([sys.executable, "-c", SCRIPT, str(in_path), str(out_path)],
                         capture_output=True, text=True, env=env, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    result = json.loads(run.stdout.strip().splitlines()[-1])
    assert result["code"] == 0
    return result
