"""The input check: marching-cubes meshes pass, CAD tessellations and remeshes are refused."""

import numpy as np
import pytest

from prs_jax.coarse import make_coarse
from prs_jax.mesh import MeshError, load_mesh, save_mesh
from prs_jax.mesh.host import corner_angles_deg, input_profile, unique_edges
from prs_jax.remesh.pipeline import RemeshConfig, prepare
from prs_jax.shapes import box_shape, generate_shape, split_seed
from tests.support import meshes
from tests.support.shared_data import SHARED_DATA, require_shared_data


def quiet(*_a, **_k):
    pass


def test_corner_angles_and_edges_known_answers():
    v, f = meshes.quad()    # unit square split on the diagonal 0-2
    ang = corner_angles_deg(v, f)
    np.testing.assert_allclose(np.sort(ang, axis=1), [[45, 45, 90], [45, 45, 90]], atol=1e-9)
    edges, _, counts = unique_edges(f)
    assert len(edges) == 5 and sorted(counts.tolist()) == [1, 1, 1, 1, 2]


@pytest.mark.parametrize("resolution", [24, 48])
def test_marching_cubes_meshes_are_accepted(resolution):
    c = make_coarse(generate_shape(split_seed("test", 1)), seed=5, resolution=resolution,
                    collapse_fraction=None)
    p = input_profile(c.mc_verts, c.mc_faces)
    assert p.looks_like_marching_cubes, p
    assert p.reason == ""
    # rotation and scale do not change the verdict or the statistics
    rot, _ = np.linalg.qr(np.random.default_rng(0).normal(size=(3, 3)))
    q = input_profile(3.7 * c.mc_verts @ rot.T, c.mc_faces)
    assert q.looks_like_marching_cubes
    assert q.long_edge_ratio == pytest.approx(p.long_edge_ratio, rel=1e-6)
    assert q.sliver_angle_fraction == pytest.approx(p.sliver_angle_fraction, abs=1e-6)


def test_cad_tessellation_and_isotropic_meshes_are_refused():
    shape = generate_shape(split_seed("test", 1))
    cad = input_profile(shape.verts, shape.faces)
    assert not cad.looks_like_marching_cubes and "long edges" in cad.reason
    ico = input_profile(*meshes.icosphere(3))   # symmetric: shares coordinates, but off any lattice
    assert ico.grid_aligned_fraction < 0.05       # threshold: 0.5
    assert not ico.looks_like_marching_cubes and "angles are below" in ico.reason


def test_axis_aligned_marching_cubes_is_accepted_by_its_grid():
    """MC of an axis-aligned box: regular right triangles on the faces (no slivers), but every
    vertex on a grid edge; rotated after extraction it is off the grid and without slivers."""
    from prs_jax.coarse import random_rotation

    c = make_coarse(box_shape((1.0, 0.8, 0.6)), seed=0, resolution=20, rotate=False, collapse_fraction=None)
    p = input_profile(c.mc_verts, c.mc_faces)
    assert p.sliver_angle_fraction < 0.01 and p.grid_aligned_fraction == 1.0
    assert p.looks_like_marching_cubes
    q = input_profile(c.mc_verts @ random_rotation(1).T, c.mc_faces)
    assert q.grid_aligned_fraction == 0.0 and not q.looks_like_marching_cubes


def test_prepare_refuses_in_one_line_and_force_overrides():
    shape = box_shape((1.0, 0.8, 0.6))
    with pytest.raises(MeshError, match="does not look like a marching-cubes mesh") as err:
        prepare(shape.verts, shape.faces, RemeshConfig(voxel_size=0.05), log=quiet)
    assert "\n" not in str(err.value) and "--force" in str(err.value)
    logged = []
    v, f, lam, rep = prepare(shape.verts, shape.faces,
                             RemeshConfig(voxel_size=0.05, require_mc_like=False),
                             log=logged.append)
    assert not rep["input_profile"]["looks_like_marching_cubes"]
    assert any("WARNING" in m for m in logged)


def test_cli_refuses_a_cad_mesh_and_writes_nothing(tmp_path, capsys):
    from prs_jax.cli import main

    shape = box_shape((1.0, 0.8, 0.6))
    inp = tmp_path / "cad.stl"
    save_mesh(inp, shape.verts, shape.faces)
    out = tmp_path / "out.ply"
    code = main(["remesh", str(inp), "-o", str(out), "--priors", "oracle", "--gt", str(inp)])
    err = capsys.readouterr().err
    assert code == 2 and "--force" in err and "marching-cubes" in err
    assert len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_fandisk_is_refused():
    """The classic fandisk is a CAD tessellation: remeshing it as MC output used to damage it."""
    require_shared_data()
    v, f = load_mesh(SHARED_DATA / "classic" / "fandisk.obj")
    p = input_profile(v, f)
    assert not p.looks_like_marching_cubes, p
