"""What a `prs remesh` process compiles: its named jitted stages, and nothing else.

An eager ``jnp`` op on the host (``jnp.asarray`` of a numpy array, a slice of a device array,
``jnp.zeros``, a reduction for a report) compiles a small XLA program the first time each shape
is seen, in every new process: each costs 0.05-0.15 s of lowering and compilation, and the
persistent cache does not keep programs that small. Before they were removed, a warm 100k-face
call compiled about 40 of them (1.7 s). This test runs a whole remesh in a fresh process and
fails if any program other than the stages below is compiled, or if an edit stage compiles
anywhere but on the background warm-up thread (:mod:`prs_jax.remesh.warmup`), or twice.
"""

import json
import os
import subprocess
import sys
import textwrap

import pytest

# Every jitted program of a remesh (priors included); a new stage belongs here by name.
STAGE_PROGRAMS = {
    "check_invariants", "compute_topology", "snap_vertices", "flip_iterations", "postprocess_loop",
    "frozen_edge_mask",
    "fn",          # the patch inputs' topology (patches.inputs)
    "<lambda>",    # the priors' network apply (priors.inference)
}

SCRIPT = textwrap.dedent("""
    import json, logging, re, sys, threading
    import jax
    jax.config.update("jax_log_compiles", True)
    names = []

    class Catch(logging.Handler):
        def emit(self, record):
            m = re.match(r"Compiling jit\\((.*?)\\) with", record.getMessage())
            if m:
                names.append([threading.current_thread().name, m.group(1)])

    for logger_name in ("jax._src.interpreters.pxla", "jax._src.dispatch"):
        lg = logging.getLogger(logger_name)
        lg.addHandler(Catch())
        lg.setLevel(logging.DEBUG)
        lg.propagate = False
    import trimesh
    from prs_jax.cli import main
    from prs_jax.coarse.pipeline import make_coarse
    from prs_jax.shapes import generate_shape, split_seed
    c = make_coarse(generate_shape(split_seed("test", 0)), seed=0, resolution=40, collapse_fraction=None)
    trimesh.Trimesh(c.mc_verts, c.mc_faces, process=False).export(sys.argv[1])
    names.clear()                       # only what the remesh compiles
    code = main(["remesh", sys.argv[1], "-o", sys.argv[2], "-q"])
    print(json.dumps({"code": code, "compiled": names}))
""")


def test_a_remesh_process_compiles_only_its_named_stages(tmp_path):
    env = dict(os.environ, PRS_JAX_CACHE_DIR="off")
    run = subprocess.run([sys.executable, "-c", SCRIPT, str(tmp_path / "in.obj"), str(tmp_path / "out.ply")],
                         capture_output=True, text=True, env=env, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    result = json.loads(run.stdout.strip().splitlines()[-1])
    assert result["code"] == 0
    assert (tmp_path / "out.ply").exists()
    compiled = result["compiled"]
    names = [name for _, name in compiled]
    assert {"snap_vertices", "flip_iterations", "postprocess_loop"} <= set(names), names
    stray = sorted(set(names) - STAGE_PROGRAMS)
    assert not stray, f"eager jnp ops compiled programs of their own: {stray}"
    # the edit stages compile once each, on the warm-up thread, while the priors run
    # (remesh.warmup): the main thread's calls then find them in jit's cache
    for stage in ("snap_vertices", "flip_iterations", "postprocess_loop"):
        where = [thread for thread, name in compiled if name == stage]
        assert where == ["prs-stage-warmup"], (stage, where)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(pytest.main([__file__, "-q"]))
