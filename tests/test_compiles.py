"""What a `prs remesh` process compiles: its named jitted stages, and nothing else.

An eager ``jnp`` op on the host (``jnp.asarray`` of a numpy array, a slice of a device array,
``jnp.zeros``, a reduction for a report) compiles a small XLA program the first time each shape
is seen, in every new process: each costs 0.05-0.15 s of lowering and compilation, and the
persistent cache does not keep programs that small. Before they were removed, a warm 100k-face
call compiled about 40 of them (1.7 s). This test runs a whole remesh in a fresh process and
fails if any program other than the stages below is compiled, or if an edit stage compiles
anywhere but on the background warm-up thread (:mod:`prs_jax.remesh.warmup`), or twice.
"""

import sys

import pytest

from tests.support.jax_logs import remesh_logged, write_test_mesh

# Every jitted program of a remesh (priors included); a new stage belongs here by name.
STAGE_PROGRAMS = {
    # (no compute_topology or check_invariants: the host's numpy builds and checks the meshes)
    "snap_vertices", "edit_loop",
    "frozen_edge_mask",
    "prior_apply",     # the priors' network apply (priors.inference)
}


def test_a_remesh_process_compiles_only_its_named_stages(tmp_path):
    write_test_mesh(tmp_path / "in.obj", shape_index=0, resolution=40)
    result = remesh_logged(tmp_path / "in.obj", tmp_path / "out.ply", "off")
    assert (tmp_path / "out.ply").exists()
    compiled = result["compiled"]
    names = [name for _, name in compiled]
    assert {"snap_vertices", "edit_loop"} <= set(names), names
    stray = sorted(set(names) - STAGE_PROGRAMS)
    assert not stray, f"eager jnp ops compiled programs of their own: {stray}"
    # the edit stages compile once each, on the warm-up thread, while the priors run
    # (remesh.warmup): the main thread's calls then find them in jit's cache. The flip sets and
    # the postprocess share one program (remesh.edit_loop), compiled once for both.
    for stage in ("snap_vertices", "edit_loop"):
        where = [thread for thread, name in compiled if name == stage]
        assert where == ["prs-stage-warmup"], (stage, where)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(pytest.main([__file__, "-q"]))
