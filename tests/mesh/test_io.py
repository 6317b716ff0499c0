"""Mesh files (prs_jax.mesh.io): loading and welding, atomic saves, the numpy OBJ and PLY paths
against trimesh."""

import numpy as np
import pytest

from prs_jax import mesh as M
from tests.support import meshes


def test_load_merges_binary_stl_soup(tmp_path):
    import trimesh

    v, f = meshes.cube()
    soup = trimesh.Trimesh(v[f].reshape(-1, 3), np.arange(36).reshape(12, 3), process=False)
    p = tmp_path / "soup.stl"
    soup.export(p)
    lv, lf = M.load_mesh(p)
    assert len(lv) == 8 and len(lf) == 12


def _edge_face_counts(faces):
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    return np.unique(e, axis=0, return_counts=True)[1]


def test_load_keeps_coincident_vertices_of_an_indexed_mesh_apart_when_welding_pinches(tmp_path):
    """Two closed cubes touching along an edge, as marching cubes makes where the SDF is exactly
    0 at grid corners: indexed (PLY) they stay two manifold sheets; as a soup (STL) the copies
    are welded, and the shared edge then has four faces (refused downstream as non-manifold)."""
    import trimesh

    v, f = meshes.cube()
    v = np.asarray(v, np.float64)
    v = (v - v.min(0)) / np.ptp(v, 0)                        # unit cube at the origin
    two_v = np.concatenate([v, v + [1.0, 1.0, 0.0]])         # they share the edge x = y = 1
    two_f = np.concatenate([f, np.asarray(f) + len(v)])
    indexed = tmp_path / "two.ply"
    trimesh.Trimesh(two_v, two_f, process=False).export(indexed)
    lv, lf = M.load_mesh(indexed)
    assert len(lv) == 16 and len(lf) == 24
    assert _edge_face_counts(lf).max() == 2
    soup = tmp_path / "two.stl"
    trimesh.Trimesh(two_v[two_f].reshape(-1, 3), np.arange(72).reshape(24, 3), process=False).export(soup)
    sv, sf = M.load_mesh(soup)
    assert len(sv) == 14 and _edge_face_counts(sf).max() == 4
    # an indexed mesh's coincident vertices that weld cleanly (a seam) are still merged
    seam_v = np.concatenate([v, v[:1]])
    seam_f = np.asarray(f).copy()
    seam_f[seam_f == 0] = np.where(np.arange((seam_f == 0).sum()) % 2 == 0, 0, len(v))
    wv, wf = M.merge_vertices(seam_v, seam_f)
    assert len(wv) == 8 and _edge_face_counts(wf).max() == 2


def test_save_is_atomic_and_protects_input(tmp_path):
    v, f = meshes.cube()
    p = tmp_path / "cube.ply"
    M.save_mesh(p, v, f)
    before = p.read_bytes()
    with pytest.raises(M.MeshError):
        M.save_mesh(p, v, f, protect=[p])
    assert p.read_bytes() == before
    with pytest.raises(M.MeshError):
        M.save_mesh(tmp_path / "missing_dir" / "x.ply", v, f)
    assert [x.name for x in tmp_path.iterdir()] == ["cube.ply"]
    lv, lf = M.load_mesh(p)
    assert len(lv) == 8 and len(lf) == 12


def test_obj_polygon_scan_counts_face_lines_with_a_fourth_vertex(tmp_path):
    from prs_jax.mesh.io import _polygon_faces_in_text

    p = tmp_path / "m.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 \nf 1/1 2/2 3/3 4/4\r\n"
                 "f 1 2 3\nf  1 2 3\t4\nf 1 2\n3 4\n")
    assert _polygon_faces_in_text(p) == 2


def _trimesh_load(path):
    from prs_jax.mesh import io

    v, f = io._load_with_trimesh(path)
    return io.merge_vertices(*io.validate_arrays(v, f))


@pytest.mark.parametrize("name, text, plain", [
    ("crlf.obj", "# made by hand\r\nv 0 0 0\r\nv 1 0 0\r\nv 0 1 0\r\nv 0 0 1\r\n\r\n"
                 "f 1 3 2\r\nf 1 2 4\r\nf 2 3 4\r\nf 1 4 3\r\n", True),
    ("spaces.obj", "v 0 0 0\nv 1  0 0\nv 0 1 0  \nv 0 0 1.0e0\nf 1 3 2\nf 1 2 4\nf 2 3 4 \nf 1 4 3\n", True),
    ("normals.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nvn 0 0 1\n"
                    "f 1 3 2\nf 1 2 4\nf 2 3 4\nf 1 4 3\n", False),
    ("negative.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf -4 -2 -3\nf 1 2 4\nf 2 3 4\nf 1 4 3\n", False),
    ("slashes.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1//1 3//1 2//1\nf 1 2 4\nf 2 3 4\nf 1 4 3\n", False),
    ("group.obj", "o part\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 2 3 4\nf 1 4 3\n", False),
    # vertex lines after face lines: read line by line instead of as two blocks
    ("interleaved.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 3 2\nv 0 0 1\nf 1 2 4\nf 2 3 4\nf 1 4 3\n", True),
    ("comments.obj", "v 0 0 0\n# a note\nv 1 0 0\nv 0 1 0\nv 0 0 1\n\n# faces\nf 1 3 2\nf 1 2 4\n\n"
                     "f 2 3 4\nf 1 4 3", True),
])
def test_the_plain_obj_reader_takes_only_plain_files_and_agrees_with_trimesh(tmp_path, name, text, plain):
    from prs_jax.mesh import io

    path = tmp_path / name
    path.write_bytes(text.encode())
    assert (io._read_plain_obj(path) is not None) == plain
    v, f = io.load_mesh(path)
    tv, tf = _trimesh_load(path)
    np.testing.assert_array_equal(v, tv)
    np.testing.assert_array_equal(f, tf)


def test_the_plain_obj_reader_takes_tabs_which_trimesh_refuses(tmp_path):
    from prs_jax.mesh import io

    path = tmp_path / "tabs.obj"
    path.write_text("v\t0 0 0\nv 1\t0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 2 3 4\nf\t1 4 3\n")
    v, f = io.load_mesh(path)
    want_v, want_f = io.merge_vertices(np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]),
                                       np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]]))
    np.testing.assert_array_equal(v, want_v)
    np.testing.assert_array_equal(f, want_f)


def test_the_plain_obj_reader_agrees_with_trimesh_on_a_marching_cubes_mesh(tmp_path):
    from prs_jax.coarse import make_coarse
    from prs_jax.mesh import io
    from prs_jax.shapes import generate_shape

    c = make_coarse(generate_shape(3), seed=3, resolution=40)
    io.save_mesh(tmp_path / "mc.obj", c.mc_verts, c.mc_faces)           # the numpy OBJ writer
    assert io._read_plain_obj(tmp_path / "mc.obj") is not None
    import trimesh

    theirs = trimesh.Trimesh(vertices=c.mc_verts, faces=c.mc_faces, process=False).export(file_type="obj")
    ours = (tmp_path / "mc.obj").read_text()
    assert ours.startswith("#") and ours.split("\n", 1)[1] == theirs.split("\n", 1)[1]   # same after the comment
    v, f = io.load_mesh(tmp_path / "mc.obj")
    tv, tf = _trimesh_load(tmp_path / "mc.obj")
    np.testing.assert_array_equal(v, tv)
    np.testing.assert_array_equal(f, tf)
    # the numpy PLY writer: trimesh's layout byte for byte after the header's comment line,
    # and trimesh reads back the same arrays
    io.save_mesh(tmp_path / "mc.ply", v, f)
    ours = (tmp_path / "mc.ply").read_bytes()
    theirs = trimesh.Trimesh(vertices=v, faces=f, process=False).export(file_type="ply")
    assert ours.split(b"end_header\n", 1)[1] == theirs.split(b"end_header\n", 1)[1]
    drop_comment = lambda h: [line for line in h.split(b"\n") if not line.startswith(b"comment")]  # noqa: E731
    assert drop_comment(ours.split(b"end_header\n")[0]) == drop_comment(theirs.split(b"end_header\n")[0])
    back = trimesh.load(str(tmp_path / "mc.ply"), process=False, force="mesh")
    np.testing.assert_array_equal(np.asarray(back.vertices), v.astype(np.float32).astype(np.float64))
    np.testing.assert_array_equal(np.asarray(back.faces), f)


def test_remeshing_an_obj_into_a_ply_or_an_obj_never_imports_trimesh(tmp_path):
    import subprocess
    import sys

    from prs_jax.coarse import make_coarse
    from prs_jax.mesh import io
    from prs_jax.shapes import generate_shape

    c = make_coarse(generate_shape(1), seed=1, resolution=32)
    io.save_mesh(tmp_path / "in.obj", c.mc_verts, c.mc_faces)
    code = ("import sys; from prs_jax.cli import main; rc = main(['remesh', sys.argv[1], '-o', sys.argv[2], '-q']); "
            "print('TRIMESH' if 'trimesh' in sys.modules else 'NO-TRIMESH'); sys.exit(rc)")
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path / "in.obj"), str(tmp_path / "out.ply")],
                         capture_output=True, text=True, env={**__import__("os").environ, "PRS_JAX_CACHE_DIR": "off"})
    assert out.returncode == 0, out.stderr[-2000:]
    assert "NO-TRIMESH" in out.stdout, out.stdout
    assert (tmp_path / "out.ply").stat().st_size > 0
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path / "in.obj"), str(tmp_path / "out.obj")],
                         capture_output=True, text=True, env={**__import__("os").environ, "PRS_JAX_CACHE_DIR": "off"})
    assert out.returncode == 0 and "NO-TRIMESH" in out.stdout, (out.stdout, out.stderr[-2000:])
