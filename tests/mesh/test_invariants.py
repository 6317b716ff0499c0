"""The invariant checks (prs_jax.mesh.invariants): each violation is detected and reported."""

import numpy as np

from prs_jax import mesh as M
from tests.support import meshes


def test_invariants_detect_each_violation():
    v, f = meshes.cube()
    base = M.check_invariants(M.allocate(v, f)).summary()
    assert base["valid"]

    flipped = f.copy()
    flipped[0] = flipped[0, ::-1]
    s = M.check_invariants(M.allocate(v, flipped)).summary()
    assert not s["valid"] and s["inconsistent_edges"] == 3

    dup = np.concatenate([f, f[:1, [1, 2, 0]]])
    s = M.check_invariants(M.allocate(v, dup)).summary()
    assert not s["valid"] and s["duplicate_faces"] == 2 and s["nonmanifold_edges"] == 3

    degenerate = np.concatenate([f, [[0, 0, 1]]])
    s = M.check_invariants(M.allocate(v, degenerate)).summary()
    assert not s["valid"] and s["degenerate_faces"] == 1

    vv = np.concatenate([v, [[0.5, 0.5, -1.0]]])
    fin = np.concatenate([f, [[0, 2, 8]]])             # third face on edge (0, 2)
    s = M.check_invariants(M.allocate(vv, fin)).summary()
    assert not s["valid"] and s["nonmanifold_edges"] >= 1

    open_f = f[1:]
    s = M.check_invariants(M.allocate(v, open_f)).summary()
    assert s["valid"] and s["boundary_edges"] == 3 and s["euler_characteristic"] == 1

    # minimum angle bound flags needles
    needle = np.array([[0, 0, 0], [1, 0, 0], [0.5, 1e-3, 0]], float)
    s = M.check_invariants(M.allocate(needle, [[0, 1, 2]]), min_angle_deg=1.0).summary()
    assert s["degenerate_faces"] == 1
    s = M.check_invariants(M.allocate(needle, [[0, 1, 2]]), min_angle_deg=0.0).summary()
    assert s["degenerate_faces"] == 0


def test_output_violations_flags_each_broken_invariant():
    from prs_jax.mesh.invariants import output_violations

    ref = M.check_invariants(M.allocate(*meshes.cube())).summary()
    assert output_violations(ref, ref) == []
    for key, value in (("nonmanifold_edges", 1), ("inconsistent_edges", 2), ("duplicate_faces", 1),
                       ("error", 4), ("degenerate_faces", ref["degenerate_faces"] + 1),
                       ("n_verts", ref["n_verts"] - 1), ("euler_characteristic", 0),
                       ("boundary_edges", 3)):
        broken = output_violations(dict(ref, **{key: value}), ref)
        assert len(broken) == 1 and key in broken[0], (key, broken)
