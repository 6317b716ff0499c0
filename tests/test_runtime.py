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
