"""`prs mc` and prs_jax.coarse.inputs: a user's mesh or grid becomes the MC33 input PRS expects,
with a sidecar that `prs remesh` reads for an exact λ."""

import json

import numpy as np
import pytest

from prs_jax.cli import main
from prs_jax.coarse.inputs import SIDECAR_FORMAT, mc_from_grid, mc_from_mesh, read_sidecar
from prs_jax.mesh.host import input_profile, surface_distance
from prs_jax.mesh.info import invariant_summary
from prs_jax.shapes import box_shape, signed_volume
from tests.support.meshes import write_obj


def _closed(v, f):
    s = invariant_summary(v, f)
    return s["boundary_edges"] == 0 and s["nonmanifold_edges"] == 0 and s["inconsistent_edges"] == 0


@pytest.fixture(scope="module")
def box():
    s = box_shape((1.0, 0.8, 0.6))
    return np.asarray(s.verts, float), np.asarray(s.faces, np.int64)


def test_mesh_to_mc_input_is_closed_on_the_surface_and_looks_like_marching_cubes(box):
    v, f = box
    m = mc_from_mesh(v, f, resolution=32)
    assert m.sign == "pseudonormal" and m.voxel_size == pytest.approx(1.0 / 32)
    assert _closed(m.verts, m.faces) and signed_volume(m.verts, m.faces) > 0
    assert surface_distance(m.verts, v, f).max() < 0.5 * m.voxel_size
    assert input_profile(m.verts, m.faces).looks_like_marching_cubes
    side = m.sidecar()
    assert side["format"] == SIDECAR_FORMAT and side["voxel_size"] == pytest.approx(m.voxel_size)


def test_inside_out_and_open_meshes_are_handled_and_said(box):
    v, f = box
    ref = mc_from_mesh(v, f, resolution=24)
    flipped = mc_from_mesh(v, f[:, ::-1], resolution=24)
    assert any("inside out" in n for n in flipped.notes)
    np.testing.assert_allclose(flipped.verts, ref.verts)
    # an open mesh (two triangles removed): the winding number still closes it
    opened = mc_from_mesh(v, f[2:], resolution=24)
    assert opened.sign == "winding" and any("winding" in n for n in opened.notes)
    assert _closed(opened.verts, opened.faces) and signed_volume(opened.verts, opened.faces) > 0
    assert abs(len(opened.faces) - len(ref.faces)) < 0.1 * len(ref.faces)


def test_grids_sdf_occupancy_and_a_positive_inside_sdf():
    lam = 0.05
    idx = np.stack(np.meshgrid(*[np.arange(40)] * 3, indexing="ij"), -1) * lam
    sdf = np.linalg.norm(idx - 1.0, axis=-1) - 0.6            # a sphere of radius 0.6 at (1, 1, 1)
    a = mc_from_grid(sdf, voxel_size=lam, origin=(0, 0, 0))
    assert a.sign == "sdf" and _closed(a.verts, a.faces)
    r = np.linalg.norm(a.verts - 1.0, axis=1)
    assert np.abs(r - 0.6).max() < 0.02
    occ = mc_from_grid(sdf < 0, voxel_size=lam)
    assert occ.sign == "occupancy" and _closed(occ.verts, occ.faces)
    assert np.abs(np.linalg.norm(occ.verts - 1.0, axis=1) - 0.6).max() < lam
    neg = mc_from_grid(-sdf, voxel_size=lam)
    assert any("negated" in n for n in neg.notes)
    np.testing.assert_allclose(neg.verts, a.verts, atol=1e-9)
    # a surface that touches the border is closed by the outside padding
    cut = mc_from_grid(sdf[:30], voxel_size=lam)
    assert _closed(cut.verts, cut.faces)
    with pytest.raises(ValueError, match="NaN"):
        mc_from_grid(np.full((4, 4, 4), np.nan), voxel_size=lam)


def _prs_mc_of(tmp_path, box):
    """``prs mc`` of the box at 24 voxels: ``(source path, MC33 path)``."""
    src = tmp_path / "part.obj"
    write_obj(src, *box)
    out = tmp_path / "part_mc.obj"
    assert main(["mc", str(src), "-o", str(out), "--resolution", "24"]) == 0
    return src, out


def test_prs_mc_writes_the_mesh_and_its_sidecar(tmp_path, capsys, box):
    src, out = _prs_mc_of(tmp_path, box)
    printed = capsys.readouterr().out
    assert "λ = " in printed and out.exists()
    side = read_sidecar(out)
    assert side is not None and side["voxel_size"] == pytest.approx(1.0 / 24)
    assert json.loads((tmp_path / "part_mc.json").read_text())["source"] == str(src)
    # a grid
    grid = tmp_path / "g.npz"
    lam = 0.1
    idx = np.stack(np.meshgrid(*[np.arange(20)] * 3, indexing="ij"), -1) * lam
    np.savez(grid, sdf=np.linalg.norm(idx - 1.0, axis=-1) - 0.5)
    assert main(["mc", str(grid), "-o", str(tmp_path / "g.obj"), "--voxel-size", "0.1",
                 "--origin", "1", "2", "3"]) == 0
    assert read_sidecar(tmp_path / "g.obj")["origin"] == [1.0, 2.0, 3.0]


def test_prs_mc_refuses_bad_requests_in_one_line_and_writes_nothing(tmp_path, capsys, box):
    v, f = box
    src = tmp_path / "part.obj"
    write_obj(src, v, f)
    grid = tmp_path / "g.npy"
    np.save(grid, np.zeros((2, 3)))
    cases = [
        ([str(src), "-o", str(tmp_path / "a.obj")], "one of --resolution"),
        ([str(src), "-o", str(tmp_path / "a.obj"), "--resolution", "24", "--voxel-size", "0.1"], "one of --resolution"),
        ([str(tmp_path / "missing.stl"), "-o", str(tmp_path / "a.obj"), "--resolution", "24"], "no such file"),
        ([str(grid), "-o", str(tmp_path / "a.obj"), "--voxel-size", "0.1"], "3-D grid"),
        ([str(grid), "-o", str(tmp_path / "a.obj"), "--resolution", "24"], "--voxel-size"),
        ([str(src), "-o", str(tmp_path / "a.xyz"), "--resolution", "24"], "unsupported output format"),
    ]
    for case, expected in cases:
        code = main(["mc", *case])
        err = capsys.readouterr().err.strip()
        assert code == 2, case
        assert len(err.splitlines()) == 1 and expected in err, (case, err)
    assert not (tmp_path / "a.obj").exists() and not (tmp_path / "a.json").exists()


def test_remesh_refusal_names_prs_mc(tmp_path, capsys, box):
    v, f = box
    src = tmp_path / "cad.obj"
    write_obj(src, v, f)                      # a CAD tessellation: long thin triangles
    code = main(["remesh", str(src), "-o", str(tmp_path / "out.obj")])
    err = capsys.readouterr().err
    assert code == 2 and "prs mc" in err and not (tmp_path / "out.obj").exists()


@pytest.mark.slow   # prs remesh end to end (imports jax, compiles the stages)
def test_remesh_takes_lambda_from_the_sidecar(tmp_path, capsys, box):
    _, mc = _prs_mc_of(tmp_path, box)
    rep = tmp_path / "rep.json"
    capsys.readouterr()
    assert main(["remesh", str(mc), "-o", str(tmp_path / "out.obj"), "--report", str(rep)]) == 0
    err = capsys.readouterr().err
    assert "from part_mc.json" in err
    assert json.loads(rep.read_text())["prepare"]["voxel_size"] == pytest.approx(1.0 / 24)


@pytest.mark.slow   # the README's Python example end to end (shipped priors, jax compile)
def test_the_readme_python_example_runs_as_written(tmp_path, monkeypatch):
    import re
    from pathlib import Path

    import trimesh

    text = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    block = next(b for b in re.findall(r"```python\n(.*?)```", text, re.S) if "mc_from_mesh" in b)
    s = box_shape((1.0, 0.7, 0.5))
    trimesh.Trimesh(s.verts, s.faces, process=False).export(tmp_path / "part.stl")
    monkeypatch.chdir(tmp_path)
    exec(compile(block.replace("resolution=96", "resolution=32"), "README.md", "exec"), {})
    from prs_jax.mesh import load_mesh

    v, f = load_mesh(tmp_path / "part_prs.obj")
    assert len(f) > 100 and invariant_summary(v, f)["boundary_edges"] == 0


@pytest.mark.slow   # the README's quickstart commands end to end, as a user types them
def test_the_readme_quickstart_commands_run_as_written(tmp_path):
    """The README is the script: the bash block of "Your own mesh, start to finish", run line by
    line on a generated part (its STL written where the README says part.stl), with the λ that
    `prs mc` prints put where the README says L."""
    import re
    import shlex
    import subprocess
    import sys
    from pathlib import Path

    import trimesh

    root = Path(__file__).resolve().parents[2]
    text = (root / "README.md").read_text()
    section = text.split("## Your own mesh, start to finish", 1)[1]
    block = re.search(r"```bash\n(.*?)```", section, re.S).group(1)
    commands = [shlex.split(line.split("#", 1)[0]) for line in block.splitlines() if line.strip()]
    assert [c[:2] for c in commands] == [["prs", "mc"], ["prs", "remesh"], ["prs", "eval"]]
    s = box_shape((1.0, 0.7, 0.5))
    trimesh.Trimesh(s.verts, s.faces, process=False).export(tmp_path / "part.stl")
    lam = None
    for argv in commands:
        argv = ["32" if a == "96" else (lam if a == "L" else a) for a in argv[1:]]
        res = subprocess.run([sys.executable, "-m", "prs_jax", *argv], cwd=tmp_path, capture_output=True,
                             text=True, timeout=600)
        assert res.returncode == 0, (argv, res.stderr[-2000:])
        if argv[0] == "mc":
            lam = re.search(r"λ = ([0-9.eE+-]+)", res.stdout).group(1)
    measures = json.loads(res.stdout)
    assert measures["FN_2l"] > 50 and measures["F_2l"] > 50 and "λ" in measures["units"]
