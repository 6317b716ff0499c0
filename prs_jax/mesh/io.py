"""Mesh file input/output (host side, not jittable).

``load_mesh`` reads anything trimesh reads (OBJ, PLY, STL including binary triangle soups, OFF,
GLB), concatenates scenes, merges duplicate vertices and validates the result, raising
:class:`MeshError` with a one-line message. ``save_mesh`` writes atomically (temporary file in the
target folder, then ``os.replace``), so an interrupted or failed write never leaves a partial or
overwritten output.

OBJ and PLY have a numpy path of their own, so that ``prs remesh`` of an OBJ into an OBJ or a
PLY never imports trimesh (0.35-0.6 s of a warm call's start-up, with networkx): an OBJ made
only of ``v x y z`` and ``f a b c`` lines (comments and blank lines allowed; what marching cubes
writers, ours included, produce) is parsed directly (0.1 s for 100k faces instead of 0.3 s); a
PLY is written as binary little-endian float32 vertices and ``uchar int`` triangle lists and an
OBJ as 8-decimal ``v`` and 1-based ``f`` lines, the layouts trimesh wrote (only the header
comment differs; an OBJ of 100k faces in 0.08 s instead of 0.23 s). Anything else (normals,
texture coordinates, groups, negative or slashed indices, other formats) goes through trimesh,
imported then. tests/mesh/test_io.py checks that both paths give the same arrays.
"""

from __future__ import annotations

import io
import os
import re
import tempfile
from pathlib import Path

import numpy as np

from prs_jax.mesh.host import MeshError, unique_rows, validate_arrays

SUPPORTED_SUFFIXES = (".obj", ".ply", ".stl", ".off", ".glb", ".gltf")


# an OBJ face line with a fourth vertex token ("f a b c d ..."); separators are whitespace other
# than a newline, so a match never runs into the next line
_OBJ_POLYGON = re.compile(r"^f [^\S\n]*\S+[^\S\n]+\S+[^\S\n]+\S+[^\S\n]+\S", re.MULTILINE)


def _polygon_faces_in_text(path: Path) -> int:
    """Count faces with more than 3 vertices in OBJ/OFF text files (trimesh would silently
    triangulate them)."""
    suffix = path.suffix.lower()
    try:
        with open(path, "r", errors="ignore") as fh:
            if suffix == ".obj":   # one C-level scan: a Python loop over lines took 1 s at 1M faces
                return len(_OBJ_POLYGON.findall(fh.read()))
            if suffix == ".off":
                header = fh.readline().strip()
                if header.upper().startswith("OFF") and len(header.split()) == 1:
                    header = fh.readline().strip()
                while header.startswith("#") or not header:
                    header = fh.readline().strip()
                    if header == "" and fh.tell() == os.fstat(fh.fileno()).st_size:
                        return 0
                nv, nf = (int(x) for x in header.split()[:2])
                for _ in range(nv):
                    fh.readline()
                bad = 0
                for _ in range(nf):
                    parts = fh.readline().split()
                    if parts and int(parts[0]) != 3:
                        bad += 1
                return bad
    except (UnicodeDecodeError, ValueError, OSError):
        return 0
    return 0


# A whole OBJ file that the numpy reader takes: every line is "v" with three plain numbers, "f"
# with three positive indices (no slashes), a comment or blank. One C-level scan finds the first
# line that is none of these (then trimesh reads the file).
_OBJ_OTHER_LINE = re.compile(
    rb"^(?!(?:v[ \t]+[^\s/]+[ \t]+[^\s/]+[ \t]+[^\s/]+|f[ \t]+[^\s/-]+[ \t]+[^\s/-]+[ \t]+[^\s/-]+"
    rb"|#[^\n]*|)[ \t\r]*$)[^\n]*", re.MULTILINE)


_OBJ_FIRST_FACE = re.compile(rb"^f", re.MULTILINE)


def _read_plain_obj(path: Path):
    """``(verts f64[V, 3], faces i64[F, 3])`` of an OBJ holding only vertex and triangle lines,
    or None when the file has anything else (or a number does not parse): trimesh reads it."""
    data = path.read_bytes()
    if _OBJ_OTHER_LINE.search(data):
        return None
    first_f = _OBJ_FIRST_FACE.search(data)
    last_v = data.rfind(b"\nv")
    if first_f is not None and (data.startswith(b"v") or last_v >= 0) and last_v < first_f.start():
        # the usual layout, every vertex line before every face line: each run is one call of
        # numpy's C reader (0.5 s for a 1M-face mesh, against 2 s for the line lists below)
        # (each block holds at least one line of its kind, so loadtxt never finds it empty)
        try:
            verts = np.loadtxt(io.BytesIO(data[:first_f.start()]), usecols=(1, 2, 3), ndmin=2)
            faces = np.loadtxt(io.BytesIO(data[first_f.start():]), usecols=(1, 2, 3), dtype=np.int64, ndmin=2)
        except ValueError:       # a token that is not a number: trimesh's message
            return None
        return verts.reshape(-1, 3), faces.reshape(-1, 3) - 1
    lines = data.split(b"\n")
    vlines = [line[1:] for line in lines if line.startswith(b"v")]
    flines = [line[1:] for line in lines if line.startswith(b"f")]
    try:
        verts = np.array(b" ".join(vlines).split(), dtype=np.float64)
        faces = np.array(b" ".join(flines).split(), dtype=np.int64)
    except ValueError:           # a token that is not a number: trimesh's message
        return None
    if not flines or verts.size != 3 * len(vlines) or faces.size != 3 * len(flines):
        return None              # (no faces: trimesh's message says what the file holds)
    return verts.reshape(-1, 3), faces.reshape(-1, 3) - 1


def _ply_bytes(verts: np.ndarray, faces: np.ndarray) -> bytes:
    """Binary little-endian PLY of a triangle mesh: float32 ``x y z``, ``uchar int`` lists."""
    v = np.ascontiguousarray(verts, dtype="<f4")
    packed = np.empty(len(faces), dtype=[("count", "<u1"), ("index", "<i4", (3,))])
    packed["count"] = 3
    packed["index"] = faces
    header = ("ply\nformat binary_little_endian 1.0\ncomment written by prs_jax\n"
              f"element vertex {len(v)}\nproperty float x\nproperty float y\nproperty float z\n"
              f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n")
    return header.encode("ascii") + v.tobytes() + packed.tobytes()


def _obj_bytes(verts: np.ndarray, faces: np.ndarray) -> bytes:
    """OBJ text of a triangle mesh: ``v`` lines with 8 decimals, 1-based ``f`` lines (trimesh's
    layout, one C-level format of the whole array instead of its per-row Python)."""
    v = np.asarray(verts, np.float64)
    f = np.asarray(faces, np.int64) + 1
    text = ("# written by prs_jax\n" + ("v %.8f %.8f %.8f\n" * len(v)) % tuple(v.ravel())
            + ("f %d %d %d\n" * len(f)) % tuple(f.ravel()) + "\n")
    return text.encode("ascii")


def merge_vertices(verts: np.ndarray, faces: np.ndarray, *, digits: int | None = None,
                   keep_manifold: bool = True):
    """Merge exactly coincident vertices (or coincident after rounding to ``digits`` decimals)
    and drop unreferenced ones. Returns ``(verts, faces)``; face order is preserved.

    ``keep_manifold``: a group of coincident vertices whose merge would make an edge shared by
    more than two faces stays split when each of its vertices is already used by several faces.
    Those are distinct vertices of an indexed mesh that happen to coincide (marching cubes puts
    two at one grid corner where the SDF is exactly 0), and welding them would pinch a
    manifold surface. The copies in a triangle soup (STL: one face each) are always merged, so
    a soup that is non-manifold stays non-manifold and is refused as such."""
    verts = np.asarray(verts)
    faces = np.asarray(faces, np.int64)
    key = verts if digits is None else np.round(verts, digits)
    _, group, _ = unique_rows(key)
    if keep_manifold and len(faces):
        use = np.bincount(faces.reshape(-1), minlength=len(verts))
        for _ in range(4):      # splitting a group can only remove non-manifold edges; 1-2 rounds
            size = np.bincount(group)
            merged = size[group] > 1
            if not merged.any():
                break
            # only the faces at a merged vertex: an edge with a merged end has all its faces
            # there, and the other edges' counts do not matter (no merged vertex to split)
            g = group[faces[merged[faces].any(1)]]
            e = np.sort(np.concatenate([g[:, [0, 1]], g[:, [1, 2]], g[:, [2, 0]]]), axis=1)
            ue, _, count = unique_rows(e)
            bad_groups = np.unique(ue[count > 2])
            if len(bad_groups) == 0:
                break
            at_bad = merged & np.isin(group, bad_groups)
            # only groups all of whose vertices are shared by several faces (indexed, not soup)
            soup = np.zeros(len(size), bool)
            soup[group[at_bad & (use < 2)]] = True
            split = at_bad & ~soup[group]
            if not split.any():
                break
            group = group.copy()
            group[split] = group.max() + 1 + np.arange(int(split.sum()))
    # Use the first original coordinate of each group, not the rounded key.
    n_groups = int(group.max()) + 1 if len(group) else 0
    first = np.full(n_groups, -1, np.int64)
    order = np.arange(len(verts))[::-1]
    first[group[order]] = order
    new_faces = group[faces]
    used = np.zeros(n_groups, bool)
    used[new_faces.reshape(-1)] = True
    remap = np.cumsum(used) - 1
    return verts[first[used]], remap[new_faces]


def load_mesh(path, *, merge: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Read a triangle mesh file into ``(verts f64[V,3], faces i64[F,3])``.

    Raises :class:`MeshError` (one line) when the file is missing, unreadable, not a mesh, empty,
    has NaN/inf coordinates or non-triangle faces.
    """

    path = Path(path)
    if not path.exists():
        raise MeshError(f"{path}: no such file")
    if path.is_dir():
        raise MeshError(f"{path}: is a directory, expected a mesh file")
    if path.stat().st_size == 0:
        raise MeshError(f"{path}: file is empty")
    if path.suffix.lower() not in SUPPORTED_SUFFIXES:
        raise MeshError(f"{path}: unsupported format '{path.suffix}'; "
                        f"use one of {', '.join(SUPPORTED_SUFFIXES)}")
    plain = _read_plain_obj(path) if path.suffix.lower() == ".obj" else None
    if plain is not None:
        verts, faces = plain
    else:
        verts, faces = _load_with_trimesh(path)
    if faces.size == 0 or verts.size == 0:
        raise MeshError(f"{path}: empty mesh (no faces); check that the file holds a surface")
    try:
        verts, faces = validate_arrays(verts, faces.reshape(-1, faces.shape[-1]))
    except MeshError as exc:
        raise MeshError(f"{path}: {exc}") from None
    if merge:
        verts, faces = merge_vertices(verts, faces)
    return verts, faces.astype(np.int64)


def _load_with_trimesh(path: Path):
    import trimesh  # lazy: the plain-OBJ path and `prs --help` do without it

    polys = _polygon_faces_in_text(path)
    if polys:
        raise MeshError(f"{path}: {polys} faces are not triangles; triangulate the mesh first")
    try:
        loaded = trimesh.load(str(path), process=False, force="mesh")
    except Exception as exc:  # trimesh raises many exception types on garbage input
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise MeshError(f"{path}: cannot be read as a mesh ({msg})") from None
    if not isinstance(loaded, trimesh.Trimesh):
        raise MeshError(f"{path}: holds no triangle surface (got {type(loaded).__name__})")
    return np.asarray(loaded.vertices, dtype=np.float64), np.asarray(loaded.faces)


def atomic_write_bytes(path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temp file in the same folder + ``os.replace``)."""
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.exists():
        raise MeshError(f"{path}: folder {folder} does not exist")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)   # mkstemp creates 0600; outputs get the usual mode
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def save_mesh(path, verts, faces, *, protect=()) -> None:
    """Write a mesh in the format given by ``path``'s suffix, atomically.

    Args:
      protect: paths that must never be overwritten (e.g. the input file); raises MeshError.
    """

    path = Path(path)
    for p in protect:
        if Path(p).exists() and path.exists() and os.path.samefile(p, path):
            raise MeshError(f"{path}: refusing to overwrite the input file; choose another output")
    suffix = path.suffix.lower()
    if suffix not in SUPPORTED_SUFFIXES:
        raise MeshError(f"{path}: unsupported output format '{path.suffix}'; "
                        f"use one of {', '.join(SUPPORTED_SUFFIXES)}")
    if suffix == ".ply":
        data = _ply_bytes(np.asarray(verts), np.asarray(faces))
    elif suffix == ".obj":
        data = _obj_bytes(verts, faces)
    else:
        import trimesh  # lazy: see the module docstring

        mesh = trimesh.Trimesh(vertices=np.asarray(verts), faces=np.asarray(faces), process=False)
        data = mesh.export(file_type=suffix.lstrip("."))
        if isinstance(data, str):
            data = data.encode()
    atomic_write_bytes(path, data)
