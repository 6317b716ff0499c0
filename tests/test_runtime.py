"""The persistent compilation cache: where it goes and how it is turned off."""

import os
import subprocess
import sys

SCRIPT = """
import jax, jax.numpy as jnp
from prs_jax.runtime import enable_compilation_cache
print(enable_compilation_cache())
print(jax.config.jax_compilation_cache_dir)
jax.jit(lambda x: jnp.sin(x) @ jnp.cos(x).T)(jnp.ones((64, 64))).block_until_ready()
"""


def run(env):
    res = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True,
                         env={**os.environ, "JAX_PLATFORMS": "cpu", **env}, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    return res.stdout.split("\n")


def test_cache_folder_from_the_environment_and_off_switch(tmp_path):
    folder = tmp_path / "cache"
    out = run({"PRS_JAX_CACHE_DIR": str(folder)})
    assert out[0] == str(folder) and out[1] == str(folder)
    assert folder.is_dir()
    out = run({"PRS_JAX_CACHE_DIR": "off"})
    assert out[0] == "None"


def test_default_folder_is_under_the_user_cache(tmp_path):
    env = {"XDG_CACHE_HOME": str(tmp_path)}
    env_no_override = {k: v for k, v in os.environ.items() if k != "PRS_JAX_CACHE_DIR"}
    res = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True,
                         env={**env_no_override, "JAX_PLATFORMS": "cpu", **env}, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.split("\n")[0] == str(tmp_path / "prs_jax" / "jax")


LIBRARY = """
import jax
import numpy as np
from prs_jax.remesh.pipeline import FieldProvider, RemeshConfig, remesh
from tests.support import meshes

class Nothing(FieldProvider):
    def fields(self, v, f, lam):
        return dict(distance=np.full(len(v), 4.0, np.float32), direction=np.zeros((len(v), 3), np.float32))

print(jax.config.jax_compilation_cache_dir)
v, f = meshes.icosphere(2)
remesh(v, f, Nothing(), RemeshConfig(voxel_size=0.2, flip=False, post=False, guard=None, require_mc_like=False,
                                     warmup=False), log=lambda *a: None)
print(jax.config.jax_compilation_cache_dir)
"""


def test_the_library_switches_the_cache_on_like_the_cli(tmp_path):
    """A script's remesh() uses the CLI's persistent cache (same folder, same off switch)."""
    folder = tmp_path / "lib-cache"
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "PRS_JAX_CACHE_DIR": str(folder)}
    res = subprocess.run([sys.executable, "-c", LIBRARY], capture_output=True, text=True, env=env, timeout=300,
                         cwd=os.path.dirname(os.path.dirname(__file__)))
    assert res.returncode == 0, res.stderr[-2000:]
    before, after = res.stdout.split("\n")[:2]
    assert before in ("None", "") and after == str(folder) and folder.is_dir()
    env["PRS_JAX_CACHE_DIR"] = "off"
    res = subprocess.run([sys.executable, "-c", LIBRARY], capture_output=True, text=True, env=env, timeout=300,
                         cwd=os.path.dirname(os.path.dirname(__file__)))
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.split("\n")[1] in ("None", "")


HEAL = """
import jax, jax.numpy as jnp
from prs_jax.runtime import enable_compilation_cache
enable_compilation_cache()
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
jax.jit(lambda x: jnp.sin(x) @ jnp.cos(x).T + 1.0)(jnp.ones((64, 64))).block_until_ready()
"""


def test_a_damaged_cache_entry_costs_one_recompile_and_one_line(tmp_path):
    """JAX keeps a damaged entry (every later run would warn and recompile); ours is removed on
    the first failed read, recompiled, stored again, and reported in one line."""
    folder = tmp_path / "cache"
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "PRS_JAX_CACHE_DIR": str(folder)}

    def once():
        res = subprocess.run([sys.executable, "-c", HEAL], capture_output=True, text=True, env=env, timeout=120)
        assert res.returncode == 0, res.stderr[-2000:]
        return res.stderr

    once()
    entries = sorted(folder.glob("jit__lambda-*-cache"))
    assert entries
    good = entries[0].read_bytes()
    entries[0].write_bytes(b"\\x00" * 100)
    err = once()
    assert "damaged compilation-cache entry" in err and "UserWarning" not in err
    assert entries[0].exists() and entries[0].read_bytes()[:8] != b"\\x00" * 8
    assert len(entries[0].read_bytes()) > 0.5 * len(good)
    assert "damaged" not in once()
