"""Run a mesh-core function jitted or op by op, and compute every topology and geometry quantity of
one mesh at once: shared by the tests of prs_jax.mesh."""

import jax
import pytest

from prs_jax import mesh as M

JIT_MODES = [pytest.param(True, id="jit"), pytest.param(False, id="nojit")]


def run(fn, *args, jit=True, **kw):
    if jit:
        return jax.jit(fn, static_argnames=tuple(kw))(*args, **kw)
    with jax.disable_jit():
        return fn(*args, **kw)


def analyse(mesh, jit=True):
    def f(m):
        t = M.compute_topology(m)
        return dict(topo=t, normals=M.face_normals(m), areas=M.face_areas(m),
                    vnormals=M.vertex_normals(m), angles=M.corner_angles(m),
                    dihedral=M.dihedral_angles(m, t), cot=M.cotangent_weights(m, t),
                    lengths=M.edge_lengths(m, t), report=M.check_invariants(m, t))
    return run(f, mesh, jit=jit)
