"""Loaders for real feature-equipped meshes (host-side numpy, not jittable).

* :func:`load_abc` reads an ABC-dataset pair: a triangle ``.obj`` and its feature ``.yml``
  (``curves: [{sharp: bool, vert_indices: [...]}, ...]``; ``vert_indices`` are 0-based indices
  into the obj's ``v`` lines). Feature edges are consecutive pairs of ``vert_indices`` of the
  sharp curves.
* :func:`load_mesh_with_dihedral_features` reads any mesh file trimesh reads and marks edges
  whose dihedral angle exceeds ``angle_deg`` as sharp.

Both merge vertices with identical coordinates (ABC patches and STL triangle soups repeat them)
and raise ``ValueError`` with a one-line message on unreadable, empty or non-finite input.
Neither enforces watertightness: real meshes may have boundaries; use
:func:`prs_jax.shapes.closed_manifold_problems` to check.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from prs_jax.shapes.cad_shape import (
    CADShape,
    dihedral_feature_edges,
    merge_duplicate_vertices,
    unique_edges,
)

__all__ = ["load_abc", "load_mesh_with_dihedral_features", "dihedral_feature_edges", "read_obj"]


def read_obj(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Minimal OBJ reader that keeps the file's vertex order (indices in feature files refer to it).

    Reads ``v x y z`` and ``f a b c ...`` lines (``a``, ``a/t``, ``a/t/n``, ``a//n`` and negative
    indices); polygons are fan-triangulated; everything else is ignored.

    Returns:
      verts f64[V, 3], faces i64[F, 3] (0-based).
    """
    path = Path(path)
    verts: list[list[float]] = []
    faces: list[list[int]] = []
    try:
        text = path.read_text(errors="replace")
    except OSError as err:
        raise ValueError(f"cannot read OBJ file {path}: {err.strerror}; check the path") from None
    for lineno, line in enumerate(text.splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        try:
            if parts[0] == "v":
                verts.append([float(x) for x in parts[1:4]])
                if len(verts[-1]) != 3:
                    raise ValueError
            elif parts[0] == "f":
                idx = []
                for tok in parts[1:]:
                    i = int(tok.split("/")[0])
                    idx.append(i - 1 if i > 0 else len(verts) + i)
                for k in range(1, len(idx) - 1):
                    faces.append([idx[0], idx[k], idx[k + 1]])
        except ValueError:
            raise ValueError(
                f"OBJ file {path} line {lineno} is malformed: {line.strip()[:60]!r}; re-export it"
            ) from None
    v = np.asarray(verts, np.float64).reshape(-1, 3)
    f = np.asarray(faces, np.int64).reshape(-1, 3)
    return v, f


def _check_arrays(verts: np.ndarray, faces: np.ndarray, path) -> None:
    if len(faces) == 0 or len(verts) == 0:
        raise ValueError(
            f"mesh file {path} has no triangles ({len(verts)} vertices, {len(faces)} faces); "
            "pass a non-empty surface mesh"
        )
    bad = int(np.sum(~np.isfinite(verts).all(axis=1)))
    if bad:
        raise ValueError(
            f"mesh file {path} has NaN/inf coordinates in {bad} of {len(verts)} vertices; "
            "repair or re-export the mesh"
        )
    if faces.min() < 0 or faces.max() >= len(verts):
        raise ValueError(
            f"mesh file {path} has face indices outside [0, {len(verts)}); re-export the mesh"
        )


def _load_yaml(path: Path):
    try:
        import yaml  # lazy: only ABC feature files need it (PyYAML comes with flax)
    except ImportError:  # pragma: no cover - PyYAML is installed in the project environment
        return _parse_abc_yml_minimal(path.read_text())
    loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
    with open(path) as fh:
        return yaml.load(fh, Loader=loader)


def _parse_abc_yml_minimal(text: str) -> dict:
    """Fallback parser for the subset of the ABC feature yml that we use (no PyYAML).

    Understands a top-level ``curves:`` block list whose items carry ``sharp: true|false`` and
    ``vert_indices:`` given as a block list (``- 3`` lines) or a flow list (``[3, 4]``).
    """
    curves: list[dict] = []
    in_curves = False
    current: dict | None = None
    list_key: str | None = None
    item_indent = -1
    for raw in text.splitlines():
        if not raw.strip() or raw.lstrip().startswith("#"):
            continue
        indent = len(raw) - len(raw.lstrip())
        line = raw.strip()
        if indent == 0 and not line.startswith("-"):
            in_curves = line.split(":", 1)[0] == "curves"
            current, list_key = None, None
            continue
        if not in_curves:
            continue
        if line.startswith("- ") and (item_indent < 0 or indent == item_indent) and (
            list_key is None or indent <= item_indent
        ):
            item_indent = indent
            current = {}
            curves.append(current)
            list_key = None
            line = line[2:].strip()
        if current is None:
            continue
        if list_key is not None and line.startswith("-"):
            try:
                current[list_key].append(int(line[1:].strip()))
            except ValueError:
                list_key = None
            continue
        key, _, value = line.partition(":")
        key, value = key.strip(), value.strip()
        list_key = None
        if key == "sharp":
            current["sharp"] = value.lower() == "true"
        elif key == "vert_indices":
            if value.startswith("["):
                items = value.strip("[]").split(",")
                current["vert_indices"] = [int(x) for x in items if x.strip()]
            else:
                current["vert_indices"] = []
                list_key = "vert_indices"
    return {"curves": curves}


def load_abc(obj_path: str | os.PathLike, yml_path: str | os.PathLike) -> CADShape:
    """An ABC shape: mesh from ``obj_path``, sharp edges from the feature ``yml_path``.

    Feature edges are the consecutive pairs of ``vert_indices`` of every curve with
    ``sharp: true``, re-indexed after merging duplicate vertices, de-duplicated, and restricted to
    pairs that are edges of the mesh (pairs that are not are dropped).

    Returns:
      CADShape with ``name`` = the obj file stem and ``seed`` = -1.

    Raises:
      ValueError: unreadable / empty / non-finite mesh, or a yml without a ``curves`` list, or
        feature indices outside the mesh.
    """
    obj_path, yml_path = Path(obj_path), Path(yml_path)
    verts, faces = read_obj(obj_path)
    _check_arrays(verts, faces, obj_path)
    try:
        data = _load_yaml(yml_path)
    except OSError as err:
        raise ValueError(f"cannot read feature file {yml_path}: {err.strerror}") from None
    except Exception as err:  # yaml.YAMLError and friends
        raise ValueError(f"feature file {yml_path} is not valid YAML ({type(err).__name__}); "
                         "pass the ABC *_features.yml file") from None
    if not isinstance(data, dict) or not isinstance(data.get("curves", None), list):
        raise ValueError(
            f"feature file {yml_path} has no 'curves' list; pass the ABC *_features.yml file"
        )
    pairs = []
    for curve in data["curves"]:
        if not curve.get("sharp", False):
            continue
        vi = np.asarray(curve.get("vert_indices", []), np.int64)
        if len(vi) >= 2:
            pairs.append(np.stack([vi[:-1], vi[1:]], axis=1))
    pairs_arr = np.concatenate(pairs) if pairs else np.zeros((0, 2), np.int64)
    if len(pairs_arr) and (pairs_arr.min() < 0 or pairs_arr.max() >= len(verts)):
        raise ValueError(
            f"feature file {yml_path} refers to vertex {int(pairs_arr.max())} but {obj_path} has "
            f"{len(verts)} vertices; check that the obj and yml belong together"
        )
    verts, faces, old_to_new = merge_duplicate_vertices(verts, faces)
    fe = np.sort(old_to_new[pairs_arr], axis=1)
    fe = fe[fe[:, 0] != fe[:, 1]]
    fe = np.unique(fe, axis=0) if len(fe) else fe.reshape(0, 2)
    if len(fe):
        edges, _, _ = unique_edges(faces)
        key_e = edges[:, 0] * len(verts) + edges[:, 1]
        key_f = fe[:, 0] * len(verts) + fe[:, 1]
        fe = fe[np.isin(key_f, key_e)]
    return CADShape(verts=verts, faces=faces.astype(np.int32), feature_edges=fe.astype(np.int32),
                    name=obj_path.stem, seed=-1)


def load_mesh_with_dihedral_features(
    path: str | os.PathLike, angle_deg: float = 30.0
) -> CADShape:
    """Any mesh file trimesh reads (STL, OBJ, PLY, OFF, GLB, ...), sharp edges by dihedral angle.

    Duplicate vertices (bitwise-equal coordinates, e.g. binary STL soups) are merged; faces that
    collapse are dropped. Features: :func:`dihedral_feature_edges` with ``angle_deg``.

    Returns:
      CADShape with ``name`` = file stem and ``seed`` = -1.

    Raises:
      ValueError: missing / unreadable file, no triangles, or NaN/inf coordinates.
    """

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"mesh file {path} does not exist; check the path")
    if path.stat().st_size == 0:
        raise ValueError(f"mesh file {path} is empty (0 bytes); pass a non-empty mesh file")
    import trimesh  # lazy: `prs remesh` imports this package and never loads a GT mesh

    try:
        mesh = trimesh.load(str(path), force="mesh", process=False)
    except Exception as err:
        raise ValueError(
            f"cannot read mesh file {path} ({type(err).__name__}: {str(err)[:80]}); use a format "
            "trimesh reads (STL, OBJ, PLY, OFF, GLB)"
        ) from None
    verts = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))), np.float64).reshape(-1, 3)
    faces = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), np.int64).reshape(-1, 3)
    _check_arrays(verts, faces, path)
    verts, faces, _ = merge_duplicate_vertices(verts, faces)
    if len(faces) == 0:
        raise ValueError(f"mesh file {path} has only degenerate triangles; pass a surface mesh")
    fe = dihedral_feature_edges(verts, faces, angle_deg)
    return CADShape(verts=verts, faces=faces.astype(np.int32), feature_edges=fe, name=path.stem,
                    seed=-1)
