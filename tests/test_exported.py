"""runtime.exported_jit: stages traced once per signature and code version, across processes.

A second process must not trace the exported stages again, must give the same bytes as a
process without the export cache, and must survive a corrupt export file.
"""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from prs_jax import runtime
from prs_jax.remesh.invariants import RemeshLimits
from tests.support.jax_logs import remesh_logged, write_test_mesh

STAGES = ("snap_vertices", "edit_loop", "prior_apply")

def _remesh(tmp_path, cache, out_name):
    result = remesh_logged(tmp_path / "in.obj", tmp_path / out_name, cache)
    return (tmp_path / out_name).read_bytes(), result["traced"], [name for _, name in result["compiled"]]


def test_a_second_process_runs_the_exported_stages_without_tracing_them(tmp_path):
    write_test_mesh(tmp_path / "in.obj", shape_index=1, resolution=36)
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
    victim = next((cache / "exports").rglob("*edit_loop*.jaxexport"))
    victim.write_bytes(b"not an exported program")
    third, traced_third, _ = _remesh(tmp_path, cache, "third.ply")
    assert third == plain and "edit_loop" in traced_third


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


def test_the_code_version_names_jax_and_every_source_file(monkeypatch):
    version = runtime.code_version()
    assert len(version) == 16 and set(version) <= set("0123456789abcdef")
    assert runtime.code_version() == version          # computed once per process
    # another jax version, or an edited source file, gives another version (recomputed here)
    monkeypatch.setattr(runtime, "_VERSION", None)
    monkeypatch.setattr(jax, "__version__", jax.__version__ + ".other")
    assert runtime.code_version() != version
    monkeypatch.setattr(runtime, "_VERSION", None)
    monkeypatch.undo()
    monkeypatch.setattr(runtime, "_VERSION", None)
    assert runtime.code_version() == version
    real_read = Path.read_bytes
    monkeypatch.setattr(runtime, "_VERSION", None)
    monkeypatch.setattr(Path, "read_bytes", lambda self: real_read(self) + (b"#" if self.name == "snap.py" else b""))
    assert runtime.code_version() != version
    monkeypatch.undo()
    runtime._VERSION = version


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


def test_threads_that_call_one_signature_first_load_it_once(tmp_path, monkeypatch):
    """The priors call the network from several threads: the first calls of one signature wait
    for one load (each load would make, and compile, a jit of its own)."""
    import threading

    monkeypatch.setattr(runtime, "_EXPORT_DIR", tmp_path)

    @runtime.exported_jit
    def triple(x):
        return 3 * x

    loads = []
    real = triple._load_or_export
    gate = threading.Barrier(4)

    def counted(*args):
        loads.append(threading.get_ident())
        return real(*args)

    monkeypatch.setattr(triple, "_load_or_export", counted)
    x = jnp.arange(6.0)
    out = []

    def call():
        gate.wait()
        out.append(np.asarray(triple(x)))

    threads = [threading.Thread(target=call) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(loads) == 1 and len(out) == 4
    for y in out:
        np.testing.assert_array_equal(y, 3 * np.arange(6.0))


def test_cache_is_cold_until_a_program_of_this_code_version_is_exported(tmp_path, monkeypatch):
    """A batch runs its first file alone where the cache is cold (prs_jax.cli.batch): cold means
    the cache is on and holds no exported program of this code version."""
    monkeypatch.setattr(runtime, "_EXPORT_DIR", None)
    assert not runtime.cache_is_cold()                                  # off: nothing to share
    monkeypatch.setattr(runtime, "_EXPORT_DIR", tmp_path)
    assert runtime.cache_is_cold()                                      # on, empty
    (tmp_path / "0123456789abcdef").mkdir()
    (tmp_path / "0123456789abcdef" / "old.jaxexport").write_bytes(b"x")
    assert runtime.cache_is_cold()                                      # another version's only

    @runtime.exported_jit
    def double(x):
        return 2 * x

    np.testing.assert_array_equal(double(jnp.arange(3.0)), jnp.arange(3.0) * 2)
    assert not runtime.cache_is_cold()
