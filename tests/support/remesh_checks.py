"""The remesh tests' shared output check: a remesh output keeps the invariants of its prepared input."""

from prs_jax.mesh import allocate, check_invariants
from prs_jax.mesh.invariants import output_violations


def assert_valid_output(out, v_in, f_in):
    s = check_invariants(allocate(out["verts"], out["faces"])).summary()
    s_in = check_invariants(allocate(*out["prepared"])).summary()
    assert output_violations(s, s_in, same_vertices=out.get("collapsed") is None) == []
