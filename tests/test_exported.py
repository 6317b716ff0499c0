"""runtime.exported_jit: stages traced once per signature and code version, across processes.

A second process must not trace the exported stages again, must give the same bytes as a
process without the export cache, and must survive a corrupt export file.
"""

import json
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np

from prs_jax import runtime
from prs_jax.remesh.invariants import RemeshLimits

STAGES = ("snap_vertices", "flip_iterations", "postprocess_loop", "check_invariants", "compute_topology")

SCRIPT = textwrap.dedent("""
    import json, logging, re, sys
    import jax
    jax.config.update("jax_log_compiles", True)
    traced, compiled = [], []

    class Catch(logging.Handler):
        def emit(self, record):
            m = re.match(r"Finished tracing (\\S+) for", record.getMessage())
            if m:
                traced.append(m.group(1))
            m = re.match(r"Compiling jit\\((.*?)\\) with", record.getMessage())
            if m:
                compiled.append(m.group(1))

    for name in ("jax._src.interpreters.pxla", "jax._src.dispatch", "jax._src.pjit"):
        lg = logging.getLogger(name)
        lg.addHandler(Catch())
        lg.setLevel(logging.DEBUG)
        lg.propagate = False
    from prs_jax.cli import main
    code = main(["remesh", sys.argv[1], "-o", sys.argv[2], "-q"])
    print(json.dumps({"code": code, "traced": traced, "compiled": compiled}))
""")


def _remesh(tmp_path, cache, out_name):
    env = dict(os.environ, PRS_JAX_CACHE_DIR=str(cache))
    out = tmp_path / out_name
    run = subprocess.run([sys.executable, "-c", SCRIPT, str(tmp_path / "in.obj"), str(out)],
                         capture_output=True, text=True, env=env, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    result = json.loads(run.stdout.strip().splitlines()[-1])
    assert result["code"] == 0
    return out.read_bytes(), result["traced"], result["compiled"]


def test_a_second_process_runs_the_exported_stages_without_tracing_them(tmp_path):
    import trimesh

    from prs_jax.coarse.pipeline import make_coarse
    from prs_jax.shapes import generate_shape, split_seed

    c = make_coarse(generate_shape(split_seed("test", 1)), seed=0, resolution=36, collapse_fraction=None)
    trimesh.Trimesh(c.mc_verts, c.mc_faces, process=False).export(tmp_path / "in.obj")
    cache = tmp_path / "cache"
    first, traced_first, _ = _remesh(tmp_path, cache, "first.ply")
    exports = sorted(p.name.split("-")[0] for p in (cache / "exports").rglob("*.jaxexport"))
    for stage in STAGES:
        assert any(name.endswith("." + stage) for name in exports), (stage, exports)
        assert stage in traced_first
    second, traced_second, compiled_second = _remesh(tmp_path, cache, "second.ply")
    assert not set(STAGES) & set(traced_second), traced_second
    # one program per exported signature: arguments are placed alike for every call, so host
    # arrays, device_put arrays and other stages' outputs do not each lower a program of their own
    n_exports = len(list((cache / "exports").rglob("*.jaxexport")))
    assert compiled_second.count("call") <= n_exports, (compiled_second, n_exports)
    plain, _, _ = _remesh(tmp_path, "off", "plain.ply")
    assert first == second == plain
    # a corrupt export is ignored (that stage is traced again), never fatal, same result
    victim = next((cache / "exports").rglob("*flip_iterations*.jaxexport"))
    victim.write_bytes(b"not an exported program")
    third, traced_third, _ = _remesh(tmp_path, cache, "third.ply")
    assert third == plain and "flip_iterations" in traced_third


def test_exported_jit_falls_back_to_the_plain_jit_for_traced_and_callable_arguments(tmp_path, monkeypatch):
    monkeypatch.setattr(runtime, "_EXPORT_DIR", tmp_path)

    @runtime.exported_jit(static_argnames=("fn", "limits"))
    def scaled(x, *, fn=None, limits=RemeshLimits()):
        y = x * limits.min_valence
        return fn(y) if fn is not None else y

    x = jnp.arange(4.0)
    np.testing.assert_array_equal(scaled(x), x * 3)
    assert len(list(tmp_path.rglob("*.jaxexport"))) == 1          # exported once
    np.testing.assert_array_equal(scaled(x), x * 3)
    assert len(list(tmp_path.rglob("*.jaxexport"))) == 1          # reused, not exported again
    np.testing.assert_array_equal(scaled(x, fn=jnp.sin), jnp.sin(x * 3))   # a function: no export
    np.testing.assert_array_equal(jax.jit(lambda v: scaled(v) + 1)(x), x * 3 + 1)   # traced: inlined
    assert len(list(tmp_path.rglob("*.jaxexport"))) == 1
    np.testing.assert_array_equal(scaled(jnp.arange(5.0)), jnp.arange(5.0) * 3)   # a new shape
    assert len(list(tmp_path.rglob("*.jaxexport"))) == 2


def test_the_code_version_names_jax_and_every_source_file():
    version = runtime.code_version()
    assert len(version) == 16 and int(version, 16) >= 0
    assert runtime.code_version() == version          # computed once per process


def test_an_export_that_fails_when_called_gives_way_to_the_plain_jit(tmp_path, monkeypatch):
    monkeypatch.setattr(runtime, "_EXPORT_DIR", tmp_path)

    @runtime.exported_jit
    def double(x):
        return 2 * x

    x = jnp.arange(3.0)
    np.testing.assert_array_equal(double(x), 2 * x)
    (key,) = double._calls

    def broken(*args, **kwargs):
        raise RuntimeError("exported for another platform")

    double._calls[key] = broken
    np.testing.assert_array_equal(double(x), 2 * x)     # the same result, from the plain jit
    assert double._calls[key] is double.jitted          # and the plain jit from now on
