"""``prs info`` is numpy only; its counts are the jitted invariant check's, definition for
definition, on meshes that break each invariant."""

import subprocess
import sys

import numpy as np
import pytest

from prs_jax.mesh import info as info_mod
from tests.support import meshes


def _reference(v, f, angle_deg):
    """The same statistics from the jitted core (what the remeshing pipeline checks)."""
    from prs_jax.mesh import geometry
    from prs_jax.mesh.invariants import check_invariants
    from prs_jax.mesh.padded import allocate
    from prs_jax.mesh.topology import compute_topology, connected_components

    mesh = allocate(v, f)
    topo = compute_topology(mesh)
    s = check_invariants(mesh, topo).summary()
    ne = int(topo.n_edges)
    lengths = np.asarray(geometry.edge_lengths(mesh, topo))[:ne]
    sharp = np.asarray(geometry.sharp_edges(mesh, topo, angle_deg=angle_deg))[:ne]
    _, n_comp = connected_components(mesh, topo)
    return dict(edges=ne, components=int(n_comp), boundary_edges=s["boundary_edges"],
                nonmanifold_edges=s["nonmanifold_edges"], degenerate_faces=s["degenerate_faces"],
                duplicate_faces=s["duplicate_faces"], inconsistent_edges=s["inconsistent_edges"],
                euler_characteristic=s["euler_characteristic"], sharp_edges=int(sharp.sum()),
                area=float(np.asarray(geometry.face_areas(mesh)).sum()),
                median_edge_length=float(np.median(lengths)))


def _awkward_meshes():
    cube_v, cube_f = meshes.cube()
    sphere_v, sphere_f = meshes.icosphere(2)
    grid_v, grid_f = meshes.grid(5, 4)
    tet_v, tet_f = meshes.tetrahedron()
    flipped = cube_f.copy()
    flipped[[0, 3, 7]] = flipped[[0, 3, 7]][:, ::-1]                # 3 faces reversed
    # a fin: a third face on one cube edge (non-manifold), plus an isolated degenerate sliver
    a, b = cube_f[0][:2]
    fin_v = np.concatenate([cube_v, [[5.0, 5.0, 5.0]], [[9, 0, 0], [9.5, 0, 0], [10, 0, 0]]])
    fin_f = np.concatenate([cube_f, [[a, b, 8]], [[9, 10, 11]]])
    dup_f = np.concatenate([sphere_f, sphere_f[[4, 9]][:, [1, 2, 0]]])   # two faces twice
    two_v = np.concatenate([grid_v, tet_v + 10])
    two_f = np.concatenate([grid_f, tet_f + len(grid_v)])
    return {"cube": (cube_v, cube_f), "sphere": (sphere_v, sphere_f), "open+tet": (two_v, two_f),
            "inconsistent": (cube_v, flipped), "fin+sliver": (fin_v, fin_f),
            "duplicates": (sphere_v, dup_f)}


@pytest.mark.parametrize("name", list(_awkward_meshes()))
def test_numpy_info_equals_the_jitted_invariant_check(name):
    v, f = _awkward_meshes()[name]
    got = info_mod.mesh_info(v, f, angle_deg=20.0)
    ref = _reference(v, f, 20.0)
    for key in ("edges", "components", "boundary_edges", "nonmanifold_edges", "degenerate_faces",
                "duplicate_faces", "inconsistent_edges", "euler_characteristic", "sharp_edges"):
        assert got[key] == ref[key], (name, key, got[key], ref[key])
    assert got["area"] == pytest.approx(ref["area"], rel=1e-5)
    assert got["median_edge_length"] == pytest.approx(ref["median_edge_length"], rel=1e-5)
    assert got["watertight"] == (ref["boundary_edges"] == 0 and ref["nonmanifold_edges"] == 0)


def test_the_awkward_meshes_break_what_they_are_meant_to():
    """Each case trips its invariant, so the equality above compares non-zero counts."""
    m = {k: info_mod.mesh_info(*vf) for k, vf in _awkward_meshes().items()}
    assert m["inconsistent"]["inconsistent_edges"] > 0 and not m["inconsistent"]["orientation_consistent"]
    assert m["fin+sliver"]["nonmanifold_edges"] == 1 and m["fin+sliver"]["degenerate_faces"] == 1
    assert m["duplicates"]["duplicate_faces"] == 4 and m["open+tet"]["components"] == 2
    assert m["open+tet"]["boundary_edges"] > 0 and m["cube"]["sharp_edges"] == 12


@pytest.mark.parametrize("name", list(_awkward_meshes()))
def test_host_invariant_summary_is_the_jitted_summary(name):
    """What the remeshing pipeline now checks its input (and the collapse) with, dict for dict."""
    from prs_jax.mesh.invariants import check_invariants
    from prs_jax.mesh.padded import allocate

    v, f = _awkward_meshes()[name]
    assert info_mod.invariant_summary(v, f) == check_invariants(allocate(v, f)).summary()


def test_the_zero_area_threshold_and_error_bit_are_the_jax_modules():
    from prs_jax.mesh import geometry, padded

    assert info_mod.TINY_SQ == geometry.TINY_SQ
    assert info_mod.ERROR_NONMANIFOLD_EDGE == padded.ERROR_NONMANIFOLD_EDGE


def test_remesh_refuses_a_bad_input_before_importing_jax(tmp_path):
    """A CAD-like tessellation (long thin triangles) and a non-manifold fin: one line, exit 2,
    no output, and jax never imported (the refusal takes about a second, not four)."""
    import trimesh

    from tests.support.meshes import cube

    v, f = cube()
    a, b = f[0][:2]
    cad = trimesh.creation.cylinder(radius=1.0, height=3.0, sections=64)   # fans of long slivers
    cases = {"cad.obj": (np.asarray(cad.vertices), np.asarray(cad.faces)),
             "fin.obj": (np.concatenate([v, [[5.0, 5.0, 5.0]]]), np.concatenate([f, [[a, b, 8]]]))}
    expect = {"cad.obj": "does not look like a marching-cubes mesh", "fin.obj": "non-manifold"}
    code = ("import sys; from prs_jax.cli import main; rc = main(['remesh', sys.argv[1], '-o', "
            "sys.argv[2]]); print('JAX_LOADED' if 'jax' in sys.modules else 'NO_JAX'); sys.exit(rc)")
    for name, (cv, cf) in cases.items():
        p = tmp_path / name
        p.write_text("".join(f"v {x} {y} {z}\n" for x, y, z in cv)
                     + "".join(f"f {i + 1} {j + 1} {k + 1}\n" for i, j, k in cf))
        out_path = tmp_path / f"out_{name}"
        out = subprocess.run([sys.executable, "-c", code, str(p), str(out_path)], capture_output=True,
                             text=True, timeout=120)
        assert out.returncode == 2, (name, out.stderr)
        assert expect[name] in out.stderr and len(out.stderr.strip().splitlines()) == 1, out.stderr
        assert out.stdout.strip().endswith("NO_JAX") and not out_path.exists()


def test_prs_info_does_not_import_jax(tmp_path):
    """The whole command in a fresh interpreter: the answer, and no jax in sys.modules."""
    v, f = meshes.cube()
    p = tmp_path / "cube.obj"
    p.write_text("".join(f"v {x} {y} {z}\n" for x, y, z in v)
                 + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in f))
    code = ("import sys; from prs_jax.cli import main; rc = main(['info', sys.argv[1]]); "
            "print('JAX_LOADED' if 'jax' in sys.modules else 'NO_JAX'); sys.exit(rc)")
    out = subprocess.run([sys.executable, "-c", code, str(p)], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert "8 / 12" in out.stdout and out.stdout.strip().endswith("NO_JAX")


@pytest.mark.parametrize("module", ["prs_jax", "prs_jax.cli"])
def test_python_dash_m_runs_the_whole_command(module):
    """`python -m prs_jax` and `python -m prs_jax.cli` know every subcommand, not only `info`."""
    out = subprocess.run([sys.executable, "-m", module, "--help"], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    assert "remesh" in out.stdout and "bench" in out.stdout


def test_a_reader_that_leaves_early_is_not_an_internal_error(tmp_path):
    """`prs info MESH | head -1`: no 'internal error' line, exit 141 as for SIGPIPE."""
    v, f = meshes.icosphere(3)
    p = tmp_path / "s.obj"
    p.write_text("".join(f"v {x} {y} {z}\n" for x, y, z in v)
                 + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in f))
    code = ("import sys; from prs_jax.cli import main; sys.stdout.reconfigure(write_through=True); "
            "sys.exit(main(['info', sys.argv[1], '--json']))")
    proc = subprocess.Popen([sys.executable, "-c", code, str(p)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    proc.stdout.close()                      # the reader is gone before the first line
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 141, err
    assert "internal error" not in err and "Traceback" not in err


def test_every_lazy_name_of_the_mesh_package_resolves_to_its_module_object():
    import importlib

    import prs_jax.mesh as mesh_pkg

    for module, names in mesh_pkg._EXPORTS.items():
        mod = importlib.import_module(f"prs_jax.mesh.{module}")
        for name in names:
            assert getattr(mesh_pkg, name) is getattr(mod, name), name
    assert set(mesh_pkg.__all__) <= set(dir(mesh_pkg))
    with pytest.raises(AttributeError, match="no attribute 'not_a_name'"):
        mesh_pkg.not_a_name  # noqa: B018
