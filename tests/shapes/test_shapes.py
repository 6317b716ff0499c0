"""Procedural CAD shapes, feature chaining and mesh loaders (prs_jax.shapes)."""

import time

import numpy as np
import pytest
import trimesh

from prs_jax.shapes import (
    ALL_FAMILIES,
    EXTRA_FAMILIES,
    FAMILIES,
    PROBE_FAMILIES,
    box_shape,
    chain_feature_edges,
    closed_manifold_problems,
    dihedral_feature_edges,
    face_normals,
    generate_shape,
    load_abc,
    load_mesh_with_dihedral_features,
    procedural,
    signed_volume,
    split_seed,
    unique_edges,
)
from prs_jax.shapes.loaders import _parse_abc_yml_minimal

# --------------------------------------------------------------------------- generator


@pytest.mark.parametrize("seed", [0, 7, 123])
def test_generate_is_bitwise_deterministic(seed):
    a, b = generate_shape(seed), generate_shape(seed)
    assert a.name == b.name and a.seed == b.seed == seed
    assert a.verts.tobytes() == b.verts.tobytes()
    assert a.faces.tobytes() == b.faces.tobytes()
    assert a.feature_edges.tobytes() == b.feature_edges.tobytes()


@pytest.mark.parametrize("family", ALL_FAMILIES + PROBE_FAMILIES)
def test_every_family_is_a_valid_featured_solid(family):
    for seed in (0, 1, 2):
        s = generate_shape(seed, family)
        assert s.name == f"{family}_{seed}"
        assert s.verts.dtype == np.float64 and s.faces.dtype == np.int32
        assert s.feature_edges.dtype == np.int32 and s.feature_edges.shape[1] == 2
        assert closed_manifold_problems(s.verts, s.faces) == []
        assert signed_volume(s.verts, s.faces) > 0
        assert len(s.feature_edges) > 0
        ext = s.verts.max(0) - s.verts.min(0)
        np.testing.assert_allclose(ext.max(), 1.0, rtol=1e-12)
        np.testing.assert_allclose(s.verts.max(0) + s.verts.min(0), 0.0, atol=1e-12)
        # features are mesh edges and agree with the dihedral rule
        np.testing.assert_array_equal(s.feature_edges, dihedral_feature_edges(s.verts, s.faces))
        assert s.feature_segments.shape == (len(s.feature_edges), 2, 3)


def test_generation_is_fast_and_varied():
    names, signatures, times = set(), set(), []
    for seed in range(40):
        t0 = time.perf_counter()
        s = generate_shape(seed)
        times.append(time.perf_counter() - t0)
        names.add(s.name.split("_")[0])
        signatures.add((s.n_faces, len(s.feature_edges), round(signed_volume(s.verts, s.faces), 9)))
    assert len(signatures) == 40  # all distinct
    assert len(names) >= 9  # the seed spreads over the families
    assert np.median(times) < 0.5


def test_extra_families_leave_existing_seeds_alone():
    """The added families are drawn only on request: the test split keeps its shapes (every
    table names them), and families=ALL_FAMILIES reaches the new ones."""
    names = [generate_shape(split_seed("test", i)).name for i in range(4)]
    assert names == ["flange_20000000", "block_20000001", "gear_20000002", "plate_20000003"]
    drawn = {generate_shape(seed, families=ALL_FAMILIES).name.split("_")[0] for seed in range(60)}
    assert drawn & set(EXTRA_FAMILIES) and drawn & set(FAMILIES)
    # the validation probes are drawn by name only: no mix of families reaches them
    assert not drawn & set(PROBE_FAMILIES)
    assert generate_shape(5, "swept").name == "swept_5"
    with pytest.raises(ValueError, match="unknown families"):
        generate_shape(0, families=("teapot",))
    from prs_jax.patches.dataset import DataConfig

    assert DataConfig(families="extra").family_names() == EXTRA_FAMILIES
    assert DataConfig(families="all").to_json()["families"] == "all"  # a folder records its families
    with pytest.raises(ValueError, match="families must be one of"):
        DataConfig(families="v2")
    # family names joined by commas: a folder of only what a prior gets wrong
    assert DataConfig(families="shell, knurl").family_names() == ("shell", "knurl")
    assert {generate_shape(s, families=DataConfig(families="shell").family_names()).name.split("_")[0]
            for s in range(3)} == {"shell"}
    for bad in ("shell,teapot", "shell,shell", ""):
        with pytest.raises(ValueError, match="family names joined by commas"):
            DataConfig(families=bad)


def test_data_make_refuses_unknown_family_names_before_writing(tmp_path, capsys):
    from prs_jax.cli import main

    code = main(["data", "make", "--split", "train", "--shapes", "1", "--out", str(tmp_path / "d"),
                 "--families", "shell,teapot"])
    assert code == 2
    err = [ln for ln in capsys.readouterr().err.strip().splitlines() if ln.startswith("prs: error")]
    assert len(err) == 1 and "families" in err[0] and "teapot" in err[0]
    assert not (tmp_path / "d").exists()


def test_rounds_are_not_features_but_their_cut_rims_are():
    s = generate_shape(0, "rounded")
    # most of the part is round (sphere-swept facets), yet only the cut rims are sharp: the
    # round's facets meet at under 10 degrees
    assert 10 < len(s.feature_edges) < 0.1 * (3 * len(s.faces) // 2)
    assert len(dihedral_feature_edges(s.verts, s.faces, 10.0)) < 1.2 * len(s.feature_edges)


def test_unknown_family_and_negative_seed():
    with pytest.raises(ValueError, match="unknown family"):
        generate_shape(0, "teapot")
    with pytest.raises(ValueError, match="non-negative"):
        generate_shape(-1)


def test_splits_are_disjoint():
    idx = range(0, 2000)
    sets = {sp: {split_seed(sp, i) for i in idx} for sp in ("train", "val", "test")}
    assert not sets["train"] & sets["val"] and not sets["train"] & sets["test"]
    assert not sets["val"] & sets["test"]
    assert split_seed("train", 5) == 5 and split_seed("val", 5) == 10_000_005
    with pytest.raises(ValueError):
        split_seed("dev", 0)
    with pytest.raises(ValueError):
        split_seed("train", 10_000_000)


# --------------------------------------------------------------------------- features


def test_box_has_twelve_straight_feature_curves():
    size = (1.0, 0.6, 0.3)
    b = box_shape(size)
    assert b.n_verts == 8 and b.n_faces == 12
    assert len(b.feature_edges) == 12  # the 6 face diagonals are flat, not sharp
    curves = b.feature_curves()
    assert len(curves) == 12 and all(len(c) == 2 for c in curves)
    valence = np.bincount(b.feature_edges.ravel(), minlength=8)
    assert np.all(valence == 3)
    length = np.linalg.norm(b.feature_segments[:, 1] - b.feature_segments[:, 0], axis=1).sum()
    np.testing.assert_allclose(length, 4 * sum(size))


def test_chaining_open_closed_and_branching():
    # a closed square loop 0-1-2-3 and a path 4-5-6-7 with a branch 5-8
    loop = [(0, 1), (1, 2), (2, 3), (3, 0)]
    path = [(4, 5), (5, 6), (6, 7), (5, 8)]
    curves = chain_feature_edges(np.array(loop + path), 9)
    as_lists = sorted(tuple(int(i) for i in c) for c in curves)
    assert (0, 1, 2, 3, 0) in as_lists or (0, 3, 2, 1, 0) in as_lists
    assert (4, 5) in as_lists and (5, 6, 7) in as_lists and (5, 8) in as_lists
    assert sum(len(c) - 1 for c in curves) == 8  # every edge once
    assert chain_feature_edges(np.zeros((0, 2), int)) == []


def test_cylinder_walls_are_not_sharp():
    h, r = 0.8, 0.3
    s, why = procedural.shape_from_manifold(procedural._cyl(h, r), "cyl", -1, normalise=False)
    assert s is not None, why
    z = s.verts[s.feature_edges.ravel(), 2]
    np.testing.assert_allclose(np.abs(z), h / 2, atol=1e-12)  # only the two rims
    curves = s.feature_curves()
    assert len(curves) == 2 and all(c[0] == c[-1] for c in curves)  # two closed loops
    # the dihedral between neighbouring wall facets is well under the threshold
    n, _ = face_normals(s.verts, s.faces)
    _, e_of_h, _ = unique_edges(s.faces)
    order = np.argsort(e_of_h, kind="stable")
    f1, f2 = order[0::2] // 3, order[1::2] // 3  # the two faces of each edge
    dihedral = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", n[f1], n[f2]), -1, 1)))
    assert np.sort(dihedral)[-len(s.feature_edges) - 1] <= 6.0 + 1e-9
    assert 360.0 / procedural._segments(r) <= 6.0 + 1e-9


def test_dihedral_rule_on_a_fold():
    # two triangles sharing edge (0, 1), folded by 90 degrees
    v = np.array([[0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, 0, 1]], float)
    f = np.array([[0, 1, 2], [1, 0, 3]])
    np.testing.assert_array_equal(dihedral_feature_edges(v, f, 30.0), [[0, 1]])
    assert len(dihedral_feature_edges(v, f, 95.0)) == 0


# --------------------------------------------------------------------------- loaders


CUBE_OBJ = """# unit cube, vertex 8 duplicates vertex 0
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
v 0 0 1
v 1 0 1
v 1 1 1
v 0 1 1
v 0 0 0
f 1 3 2
f 1 4 3
f 5 6 7
f 5 7 8
f 9 2 6
f 9 6 5
f 2 3 7
f 2 7 6
f 3 4 8
f 3 8 7
f 4 1 5
f 4 5 8
"""

CUBE_YML = """curves:
- sharp: true
  type: Line
  vert_indices:
  - 8
  - 1
  - 2
  vert_parameters:
  - 0.0
  - 1.0
  - 2.0
- sharp: false
  type: Line
  vert_indices: [4, 5]
- sharp: true
  type: Line
  vert_indices: [6, 7]
surfaces:
- type: Plane
  vert_indices:
  - 0
"""


def test_load_abc_tiny_cube(tmp_path):
    (tmp_path / "cube.obj").write_text(CUBE_OBJ)
    (tmp_path / "cube.yml").write_text(CUBE_YML)
    s = load_abc(tmp_path / "cube.obj", tmp_path / "cube.yml")
    assert s.name == "cube" and s.seed == -1
    assert s.n_verts == 8 and s.n_faces == 12  # the duplicate vertex 8 was merged into 0
    assert closed_manifold_problems(s.verts, s.faces) == []
    assert signed_volume(s.verts, s.faces) == pytest.approx(1.0)
    # sharp curves: 8-1-2 (= 0-1-2 after merging) and 6-7; the non-sharp 4-5 is ignored
    np.testing.assert_array_equal(s.feature_edges, [[0, 1], [1, 2], [6, 7]])


def test_minimal_yml_parser_matches_pyyaml():
    yaml = pytest.importorskip("yaml")
    ref = yaml.safe_load(CUBE_YML)["curves"]
    got = _parse_abc_yml_minimal(CUBE_YML)["curves"]
    assert [(c["sharp"], c["vert_indices"]) for c in got] == [
        (c["sharp"], c["vert_indices"]) for c in ref
    ]


def test_load_abc_errors(tmp_path):
    (tmp_path / "a.obj").write_text(CUBE_OBJ.replace("v 1 1 1", "v nan 1 1"))
    (tmp_path / "a.yml").write_text(CUBE_YML)
    with pytest.raises(ValueError, match="NaN"):
        load_abc(tmp_path / "a.obj", tmp_path / "a.yml")
    (tmp_path / "b.obj").write_text(CUBE_OBJ)
    (tmp_path / "b.yml").write_text("surfaces: []\n")
    with pytest.raises(ValueError, match="curves"):
        load_abc(tmp_path / "b.obj", tmp_path / "b.yml")
    (tmp_path / "c.yml").write_text("curves:\n- sharp: true\n  vert_indices: [0, 99]\n")
    with pytest.raises(ValueError, match="belong together"):
        load_abc(tmp_path / "b.obj", tmp_path / "c.yml")
    with pytest.raises(ValueError, match="cannot read"):
        load_abc(tmp_path / "missing.obj", tmp_path / "a.yml")


def test_load_stl_soup_merges_and_finds_features(tmp_path):
    box = trimesh.creation.box((1.0, 2.0, 0.5))
    soup = trimesh.Trimesh(box.vertices[box.faces].reshape(-1, 3),
                           np.arange(3 * len(box.faces)).reshape(-1, 3), process=False)
    path = tmp_path / "box.stl"
    soup.export(path)  # binary STL: every triangle has its own 3 vertices
    s = load_mesh_with_dihedral_features(path)
    assert s.n_verts == 8 and s.n_faces == 12
    assert closed_manifold_problems(s.verts, s.faces) == []
    assert len(s.feature_edges) == 12 and len(s.feature_curves()) == 12


@pytest.mark.parametrize(
    "name, content, message",
    [
        ("empty.obj", "", "empty"),
        ("nan.obj", "v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "NaN"),
        ("novert.obj", "# nothing\n", "no triangles"),
        ("junk.ply", "\x00\x01garbage" * 20, "cannot read"),
    ],
)
def test_load_mesh_errors_are_one_line_value_errors(tmp_path, name, content, message):
    path = tmp_path / name
    path.write_text(content)
    with pytest.raises(ValueError, match=message) as info:
        load_mesh_with_dihedral_features(path)
    assert "\n" not in str(info.value)


def test_load_mesh_missing_file(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        load_mesh_with_dihedral_features(tmp_path / "nope.stl")


@pytest.mark.parametrize("split,index", [("val", 7), ("val", 9), ("train", 9_500_005)])
def test_shell_walls_reads_the_wall_of_the_attempt_that_made_the_shape(split, index):
    """These three shells were made on a later attempt of the generator (before f061b17
    shell_walls.py read the first attempt's wall: 1.5-2.3x off). The wall it reads must match the
    solid: for a thin shell the volume is about half the area times the wall."""
    from experiments.shell_walls import wall_fraction

    shape = generate_shape(split_seed(split, index), family="shell")
    mesh = trimesh.Trimesh(shape.verts, shape.faces, process=False)
    assert wall_fraction(shape) == pytest.approx(mesh.volume / (mesh.area / 2), rel=0.1)
