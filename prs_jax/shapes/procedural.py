"""Seeded procedural CAD-like solids built with manifold3d CSG (host-side numpy, not jittable).

Each *family* is a template of a mechanical part (block with pockets, drilled plate, bracket,
stepped shaft, flange, ...) whose dimensions and optional operations (through and blind holes,
slots, pockets, plane-cut chamfers, bosses, steps, counter-sinks, rotated sub-parts) are drawn
from a ``numpy.random.Generator``. The CSG result is converted to a double-precision mesh,
centred at the origin and scaled so that the longest bounding-box side is 1.

Sharp features are the mesh edges whose dihedral angle (the angle between adjacent face
normals) exceeds ``angle_deg`` = 30 degrees, the ABC convention. Curved walls are tessellated
with at least :data:`MIN_CIRCULAR_SEGMENTS` segments per full turn (dihedral between
neighbouring facets <= 360 / 60 = 6 degrees), so they are never marked sharp; the segment count
also grows with the radius to keep facets short.

Determinism: :func:`generate_shape` depends only on ``(seed, family)``; the draws of attempt
``a`` come from ``numpy.random.default_rng([seed, family_index, a])``. An attempt is rejected,
and the next attempt drawn, when its result is empty, not a single closed consistently oriented
2-manifold, has a face of area below :data:`MIN_FACE_AREA` (after normalisation), or has no
sharp edge, or has a feature curve shorter than :data:`MIN_CURVE_LENGTH` (a CSG sliver, e.g.
a rotated part's corner barely poking through a face).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import manifold3d as m3d
import numpy as np

from prs_jax.shapes.cad_shape import (
    CADShape,
    chain_feature_edges,
    closed_manifold_problems,
    dihedral_feature_edges,
    face_areas,
    signed_volume,
)

__all__ = [
    "ALL_FAMILIES",
    "EXTRA_FAMILIES",
    "PROBE_FAMILIES",
    "FAMILIES",
    "generate_shape",
    "split_seed",
    "shape_from_manifold",
    "box_shape",
    "MIN_CIRCULAR_SEGMENTS",
    "MIN_FACE_AREA",
]

Manifold = m3d.Manifold
CrossSection = m3d.CrossSection

MIN_CIRCULAR_SEGMENTS = 60  # <= 6 degrees between neighbouring facets of a full circle
MAX_CIRCULAR_SEGMENTS = 192
CIRCULAR_EDGE_LENGTH = 0.015  # target facet width in design units (parts are ~1 unit across)
MIN_FACE_AREA = 1e-10  # after normalisation to a unit longest side
MIN_CURVE_LENGTH = 3e-3  # shorter feature curves are CSG slivers, far below any voxel size
MAX_ATTEMPTS = 32

SPLIT_OFFSETS = {"train": 0, "val": 10_000_000, "test": 20_000_000}
SPLIT_SIZE = 10_000_000


def split_seed(split: str, index: int) -> int:
    """Seed of the ``index``-th shape of a split; train / val / test seeds are disjoint.

    train = index, val = 10_000_000 + index, test = 20_000_000 + index, 0 <= index < 10^7.
    """
    if split not in SPLIT_OFFSETS:
        raise ValueError(f"unknown split {split!r}; use one of {sorted(SPLIT_OFFSETS)}")
    if not 0 <= int(index) < SPLIT_SIZE:
        raise ValueError(f"split index {index} out of range [0, {SPLIT_SIZE})")
    return SPLIT_OFFSETS[split] + int(index)


# --------------------------------------------------------------------------------------------
# primitives (all in design units, z up)


def _segments(radius: float) -> int:
    n = math.ceil(2.0 * math.pi * abs(radius) / CIRCULAR_EDGE_LENGTH)
    return int(min(max(n, MIN_CIRCULAR_SEGMENTS), MAX_CIRCULAR_SEGMENTS))


def _box(sx: float, sy: float, sz: float, at=(0.0, 0.0, 0.0)) -> Manifold:
    """Axis-aligned box of size (sx, sy, sz) centred at ``at``."""
    return Manifold.cube((sx, sy, sz), True).translate(tuple(float(a) for a in at))


def _cyl(
    h: float, r: float, r_top: float | None = None, at=(0.0, 0.0, 0.0), segments: int | None = None
) -> Manifold:
    """Cylinder / frustum along z, centred at ``at`` (height h, radii r bottom, r_top top).

    Coaxial surfaces of revolution that intersect each other must share ``segments`` (same count
    and phase), otherwise their facets cross in zig-zags of spurious short sharp edges.
    """
    r_top = r if r_top is None else r_top
    n = _segments(max(r, r_top)) if segments is None else int(segments)
    return Manifold.cylinder(h, r, r_top, n, True).translate(tuple(float(a) for a in at))


def _z_to(axis: str) -> tuple[float, float, float]:
    """Euler rotation (degrees) that takes the z axis to ``axis``."""
    return {"x": (0.0, 90.0, 0.0), "y": (90.0, 0.0, 0.0), "z": (0.0, 0.0, 0.0)}[axis]


def _cyl_axis(h: float, r: float, axis: str, at, r_top: float | None = None) -> Manifold:
    return _cyl(h, r, r_top).rotate(_z_to(axis)).translate(tuple(float(a) for a in at))


def _polygon_prism(pts: np.ndarray, h: float, z0: float = 0.0, scale_top=(1.0, 1.0)) -> Manifold:
    """Extrude a CCW polygon f64[N, 2] from z0 to z0 + h (optionally tapered)."""
    cs = CrossSection([np.asarray(pts, np.float64)])
    return Manifold.extrude(cs, h, 0, 0.0, tuple(scale_top)).translate((0.0, 0.0, z0))


def _slot(length: float, width: float, depth: float, at, angle_deg: float) -> Manifold:
    """Rounded slot (stadium) of given length (centre to centre), width, depth, along z."""
    r = width / 2
    n = _segments(r)
    stadium = Manifold.hull(
        Manifold.cylinder(depth, r, r, n, True).translate((-length / 2, 0, 0))
        + Manifold.cylinder(depth, r, r, n, True).translate((length / 2, 0, 0))
    )
    return stadium.rotate((0, 0, angle_deg)).translate(tuple(float(a) for a in at))


def _chamfer_box_edge(
    solid: Manifold, half: np.ndarray, axis: int, signs: tuple[int, int], width: float, tilt: float
) -> Manifold:
    """Cut the box edge parallel to ``axis`` at corner ``signs`` with a plane.

    ``half`` are the box half-sizes (box centred at the origin); ``width`` the leg of the
    removed triangle on the first face, ``tilt`` in (0.6, 1.6) the ratio of the legs.
    """
    a, b = [i for i in range(3) if i != axis]
    # plane through p_a = corner - width * e_a and p_b = corner - width * tilt * e_b
    wa, wb = width, width * tilt
    n = np.zeros(3)
    n[a] = signs[0] / wa
    n[b] = signs[1] / wb
    corner = np.zeros(3)
    corner[a] = signs[0] * half[a]
    corner[b] = signs[1] * half[b]
    p = corner.copy()
    p[a] -= signs[0] * wa
    offset = float(n @ p)
    norm = float(np.linalg.norm(n))
    return solid.trim_by_plane(tuple(-n / norm), -offset / norm)


def _random_polygon(rng: np.random.Generator, n: int, r: float, irregularity: float) -> np.ndarray:
    """Star-shaped CCW polygon f64[n, 2] around the origin with mean radius r."""
    angles = np.sort(rng.uniform(0, 2 * np.pi, n))
    # enforce a minimum angular gap so that edges are not tiny
    angles = np.linspace(0, 2 * np.pi, n, endpoint=False) * 0.6 + angles * 0.4
    angles = np.sort(angles % (2 * np.pi))
    radii = r * (1.0 + irregularity * rng.uniform(-1, 1, n))
    return np.stack([radii * np.cos(angles), radii * np.sin(angles)], axis=1)


def _regular_polygon(n: int, r: float, phase: float = 0.0) -> np.ndarray:
    t = phase + np.arange(n) * 2 * np.pi / n
    return np.stack([r * np.cos(t), r * np.sin(t)], axis=1)


# --------------------------------------------------------------------------------------------
# families: each takes a Generator and returns a Manifold in design units


def _add_holes_top(rng, solid, sx, sy, z_top, depth_total, count, r_range, through_prob=0.6):
    """Drill ``count`` vertical holes from the plane z = z_top into a part of xy-size (sx, sy)."""
    for _ in range(count):
        r = rng.uniform(*r_range)
        x = rng.uniform(-sx / 2 + 1.6 * r, sx / 2 - 1.6 * r) if sx > 3.2 * r else 0.0
        y = rng.uniform(-sy / 2 + 1.6 * r, sy / 2 - 1.6 * r) if sy > 3.2 * r else 0.0
        if rng.uniform() < through_prob:
            h = depth_total * 3
            solid = solid - _cyl(h, r, at=(x, y, z_top))
        else:
            d = rng.uniform(0.25, 0.7) * depth_total
            solid = solid - _cyl(2 * d, r, at=(x, y, z_top))
        if rng.uniform() < 0.3:  # counter-sink (cone) at the top
            cs = rng.uniform(0.3, 0.8) * r
            solid = solid - _cyl(2 * cs, r - cs, r + cs, at=(x, y, z_top), segments=_segments(r))
    return solid


def _family_block(rng: np.random.Generator) -> Manifold:
    sx, sy, sz = rng.uniform(0.5, 1.2), rng.uniform(0.4, 1.0), rng.uniform(0.2, 0.8)
    half = np.array([sx, sy, sz]) / 2
    s = _box(sx, sy, sz)
    # chamfers on some vertical/horizontal box edges (before other cuts, on the bare box)
    for _ in range(rng.integers(0, 4)):
        axis = int(rng.integers(0, 3))
        signs = (int(rng.choice([-1, 1])), int(rng.choice([-1, 1])))
        w = rng.uniform(0.06, 0.25) * float(np.min(half * 2))
        s = _chamfer_box_edge(s, half, axis, signs, w, rng.uniform(0.6, 1.6))
    # a step: remove a corner block along x
    if rng.uniform() < 0.5:
        dx, dz = rng.uniform(0.2, 0.5) * sx, rng.uniform(0.2, 0.5) * sz
        s = s - _box(dx * 2, sy * 2, dz * 2, at=(half[0], 0, half[2]))
    # pockets from the top
    for _ in range(rng.integers(0, 3)):
        px, py = rng.uniform(0.15, 0.4) * sx, rng.uniform(0.15, 0.4) * sy
        depth = rng.uniform(0.2, 0.6) * sz
        cx = rng.uniform(-half[0] + px / 2 + 0.03, half[0] - px / 2 - 0.03)
        cy = rng.uniform(-half[1] + py / 2 + 0.03, half[1] - py / 2 - 0.03)
        angle = rng.uniform(-40, 40) if rng.uniform() < 0.4 else 0.0
        pocket = _box(px, py, 2 * depth).rotate((0, 0, angle)).translate((cx, cy, half[2]))
        s = s - pocket
    s = _add_holes_top(rng, s, sx, sy, half[2], sz, int(rng.integers(0, 4)), (0.03, 0.1))
    # a side hole along x or y
    if rng.uniform() < 0.5:
        axis = str(rng.choice(["x", "y"]))
        r = rng.uniform(0.03, 0.3) * sz
        at = (0.0, rng.uniform(-0.3, 0.3) * sy, rng.uniform(-0.2, 0.2) * sz)
        if axis == "y":
            at = (rng.uniform(-0.3, 0.3) * sx, 0.0, at[2])
        s = s - _cyl_axis(4.0, r, axis, at)
    return s


def _family_plate(rng: np.random.Generator) -> Manifold:
    sx, sy, t = rng.uniform(0.6, 1.2), rng.uniform(0.4, 1.0), rng.uniform(0.05, 0.2)
    if rng.uniform() < 0.4:
        pts = _random_polygon(rng, int(rng.integers(4, 9)), 0.5 * min(sx, sy), 0.3)
        pts = pts * np.array([sx / min(sx, sy), sy / min(sx, sy)])
        s = _polygon_prism(pts, t, -t / 2)
        sx, sy = np.ptp(pts, axis=0) * 0.6
    else:
        s = _box(sx, sy, t)
        # cut corners at 45 degrees (vertical chamfers)
        half = np.array([sx, sy, t]) / 2
        for sgn in [(1, 1), (1, -1), (-1, 1), (-1, -1)]:
            if rng.uniform() < 0.5:
                s = _chamfer_box_edge(s, half, 2, sgn, rng.uniform(0.05, 0.2) * sy, 1.0)
    pattern = rng.choice(["grid", "circle", "random"])
    r = rng.uniform(0.02, 0.07)
    if pattern == "grid":
        nx, ny = int(rng.integers(1, 4)), int(rng.integers(1, 3))
        xs = np.linspace(-0.3 * sx, 0.3 * sx, nx) if nx > 1 else [0.0]
        ys = np.linspace(-0.3 * sy, 0.3 * sy, ny) if ny > 1 else [0.0]
        cs = rng.uniform() < 0.4
        for x in xs:
            for y in ys:
                s = s - _cyl(3 * t, r, at=(x, y, 0))
                if cs:
                    c = rng.uniform(0.3, 0.7) * min(r, t)
                    s = s - _cyl(2 * c, r - c, r + c, at=(x, y, t / 2), segments=_segments(r))
    elif pattern == "circle":
        k = int(rng.integers(3, 9))
        rad = rng.uniform(0.2, 0.35) * min(sx, sy)
        for ang in np.arange(k) * 2 * np.pi / k + rng.uniform(0, np.pi):
            s = s - _cyl(3 * t, min(r, 0.8 * rad * np.sin(np.pi / k)),
                         at=(rad * np.cos(ang), rad * np.sin(ang), 0))
        s = s - _cyl(3 * t, rng.uniform(0.2, 0.6) * rad, at=(0, 0, 0))
    else:
        s = _add_holes_top(rng, s, sx, sy, t / 2, t, int(rng.integers(1, 5)), (0.02, 0.08), 0.8)
    for _ in range(rng.integers(0, 3)):
        w = rng.uniform(0.03, 0.08)
        s = s - _slot(rng.uniform(0.1, 0.3), w, 3 * t,
                      (rng.uniform(-0.3, 0.3) * sx, rng.uniform(-0.3, 0.3) * sy, 0),
                      rng.uniform(0, 180))
    return s


def _family_bracket(rng: np.random.Generator) -> Manifold:
    a, b = rng.uniform(0.4, 1.0), rng.uniform(0.3, 0.9)  # leg lengths (x, z)
    t1, t2 = rng.uniform(0.05, 0.15), rng.uniform(0.05, 0.15)
    w = rng.uniform(0.3, 0.9)  # extrusion width along y
    prof = np.array([[0, 0], [a, 0], [a, t1], [t2, t1], [t2, b], [0, b]], np.float64)
    s = _polygon_prism(prof, w, -w / 2).rotate((90, 0, 0))  # profile in xz plane
    if rng.uniform() < 0.6:  # triangular rib
        rl = rng.uniform(0.3, 0.8)
        rib = np.array([[t2 * 0.5, t1 * 0.5], [t2 + rl * (a - t2), t1], [t2, t1 + rl * (b - t1)]])
        rt = rng.uniform(0.03, 0.1)
        s = s + _polygon_prism(rib, rt, -rt / 2).rotate((90, 0, 0))
    for _ in range(rng.integers(1, 4)):  # holes through the horizontal leg
        r = rng.uniform(0.02, 0.06)
        x = rng.uniform(t2 + 2 * r, a - 1.5 * r) if a - t2 > 3.5 * r else (a + t2) / 2
        y = rng.uniform(-w / 2 + 1.5 * r, w / 2 - 1.5 * r)
        s = s - _cyl(1.0, r, at=(x, y, 0))
    for _ in range(rng.integers(0, 3)):  # holes through the vertical leg
        r = rng.uniform(0.02, 0.06)
        z = rng.uniform(t1 + 2 * r, b - 1.5 * r) if b - t1 > 3.5 * r else (b + t1) / 2
        y = rng.uniform(-w / 2 + 1.5 * r, w / 2 - 1.5 * r)
        s = s - _cyl_axis(1.0, r, "x", (0, y, z))
    if rng.uniform() < 0.5:  # chamfer the outer top edge of the vertical leg
        c = rng.uniform(0.3, 0.8) * t2
        n = np.array([-1.0, 0.0, -1.0]) / np.sqrt(2)
        s = s.trim_by_plane(tuple(n), float(n @ np.array([0, 0, b - c])))
    return s.translate((-a / 2, 0, -b / 2))


def _family_shaft(rng: np.random.Generator) -> Manifold:
    n_steps = int(rng.integers(2, 6))
    radii = rng.uniform(0.06, 0.25, n_steps)
    lengths = rng.uniform(0.1, 0.4, n_steps)
    pts = [[0.0, 0.0]]
    z = 0.0
    for i in range(n_steps):
        r = float(radii[i])
        c = rng.uniform(0.1, 0.35) * min(r, lengths[i]) if rng.uniform() < 0.5 else 0.0
        if c > 0 and i > 0 and radii[i - 1] < r - c:  # chamfer at the start of the step
            pts += [[r - c, z], [r, z + c]]
        else:
            pts += [[r, z]]
        z += float(lengths[i])
        pts += [[r, z]]
    pts += [[0.0, z]]
    prof = np.asarray(pts)
    # drop consecutive duplicates (zero-length profile edges)
    keep = np.concatenate([[True], np.any(np.abs(np.diff(prof, axis=0)) > 1e-9, axis=1)])
    prof = prof[keep]
    s = Manifold.revolve(CrossSection([prof]), _segments(float(radii.max())))
    total = z
    if rng.uniform() < 0.6:  # keyway on one step
        i = int(np.argmax(radii))
        z0 = float(np.sum(lengths[:i]))
        r = float(radii[i])
        kw = rng.uniform(0.2, 0.5) * r
        kd = rng.uniform(0.1, 0.3) * r
        kl = rng.uniform(0.4, 0.9) * lengths[i]
        s = s - _box(2 * kd, kw, kl, at=(r, 0, z0 + lengths[i] / 2))
    if rng.uniform() < 0.5:  # cross hole
        i = int(rng.integers(0, n_steps))
        z0 = float(np.sum(lengths[:i]) + lengths[i] / 2)
        rh = rng.uniform(0.1, 0.4) * min(radii[i], lengths[i])
        s = s - _cyl_axis(2.0, rh, "y", (0, 0, z0))
    if rng.uniform() < 0.4:  # flat on the first step
        d = rng.uniform(0.6, 0.9) * radii[0]
        s = s.trim_by_plane((-1.0, 0.0, 0.0), -d)
    if rng.uniform() < 0.5:  # axial bore
        rb = rng.uniform(0.2, 0.6) * float(radii.min())
        s = s - _cyl(rng.uniform(0.3, 2.0) * total, rb, at=(0, 0, total))
    return s.translate((0, 0, -total / 2))


def _family_flange(rng: np.random.Generator) -> Manifold:
    R = rng.uniform(0.3, 0.5)
    t = rng.uniform(0.05, 0.15)
    if rng.uniform() < 0.3:
        s = _polygon_prism(_regular_polygon(int(rng.integers(4, 9)), R / math.cos(0.3)), t, 0)
    else:
        s = _cyl(t, R, at=(0, 0, t / 2))
    if rng.uniform() < 0.5:  # chamfer the outer top rim with a cone cut (before the hub exists)
        c = rng.uniform(0.2, 0.6) * t
        cone = _cyl(4 * c, R + 2 * c, R - 2 * c, at=(0, 0, t), segments=_segments(R))
        s = s - (_cyl(2 * c, R + 1.0, at=(0, 0, t)) - cone)
    rh = rng.uniform(0.3, 0.6) * R
    hh = rng.uniform(0.1, 0.4)
    taper = rng.uniform(0.8, 1.0)
    s = s + _cyl(hh + 0.01, rh, rh * taper, at=(0, 0, t + hh / 2 - 0.005))
    rb = rng.uniform(0.3, 0.8) * rh
    s = s - _cyl(4 * (t + hh), rb, at=(0, 0, 0))
    if rng.uniform() < 0.4:  # counterbore
        cb = rng.uniform(1.1, 1.3) * rb
        s = s - _cyl(2 * rng.uniform(0.2, 0.5) * hh, min(cb, 0.9 * rh * taper), at=(0, 0, t + hh))
    k = int(rng.integers(3, 9))
    rbc = 0.5 * (rh + R) + rng.uniform(-0.05, 0.05) * (R - rh)
    r_hole = min(rng.uniform(0.2, 0.4) * (R - rh), 0.8 * rbc * math.sin(math.pi / k))
    for ang in np.arange(k) * 2 * np.pi / k:
        s = s - _cyl(4 * t, r_hole, at=(rbc * math.cos(ang), rbc * math.sin(ang), 0))
    return s.translate((0, 0, -(t + hh) / 2))


def _family_prism(rng: np.random.Generator) -> Manifold:
    n = int(rng.integers(3, 11))
    r = rng.uniform(0.3, 0.5)
    if rng.uniform() < 0.4:
        pts = _regular_polygon(n, r, rng.uniform(0, np.pi))
    else:
        pts = _random_polygon(rng, n, r, rng.uniform(0.1, 0.4))
    h = rng.uniform(0.2, 1.0)
    taper = rng.uniform(0.5, 1.0) if rng.uniform() < 0.3 else 1.0
    s = _polygon_prism(pts, h, -h / 2, (taper, taper))
    if rng.uniform() < 0.6:
        s = s - _cyl(2 * h, rng.uniform(0.05, 0.4) * r, at=(0, 0, 0))
    if rng.uniform() < 0.5:  # pocket from the top, polygonal
        inner = _regular_polygon(int(rng.integers(3, 7)), rng.uniform(0.3, 0.6) * r * taper,
                                 rng.uniform(0, np.pi))
        d = rng.uniform(0.2, 0.6) * h
        s = s - _polygon_prism(inner, d + 0.1, h / 2 - d)
    if rng.uniform() < 0.5:  # tilted top cut
        nrm = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), -1.0])
        nrm /= np.linalg.norm(nrm)
        s = s.trim_by_plane(tuple(nrm), float(nrm @ np.array([0, 0, 0.3 * h])))
    return s


def _family_assembly(rng: np.random.Generator) -> Manifold:
    """A base with 2-4 rotated sub-parts (boxes, cylinders, prisms) unioned on."""
    sx, sy, sz = rng.uniform(0.5, 1.0), rng.uniform(0.4, 0.9), rng.uniform(0.1, 0.3)
    s = _box(sx, sy, sz)
    for _ in range(rng.integers(2, 5)):
        kind = rng.choice(["box", "cyl", "prism"])
        size = rng.uniform(0.12, 0.4)
        if kind == "box":
            part = _box(size, rng.uniform(0.4, 1.0) * size, rng.uniform(0.5, 1.5) * size)
        elif kind == "cyl":
            part = _cyl(rng.uniform(0.5, 1.5) * size, size / 2)
        else:
            part = _polygon_prism(_regular_polygon(int(rng.integers(3, 7)), size / 2), size,
                                  -size / 2)
        rot = tuple(float(v) for v in rng.uniform(-60, 60, 3))
        at = (rng.uniform(-0.35, 0.35) * sx, rng.uniform(-0.35, 0.35) * sy,
              sz / 2 + rng.uniform(0.0, 0.3) * size)
        s = s + part.rotate(rot).translate(at)
    if rng.uniform() < 0.6:
        s = _add_holes_top(rng, s, sx, sy, 0.0, 2 * sz, int(rng.integers(1, 3)), (0.02, 0.05), 1.0)
    return s


def _family_housing(rng: np.random.Generator) -> Manifold:
    sx, sy, sz = rng.uniform(0.5, 1.0), rng.uniform(0.4, 0.9), rng.uniform(0.3, 0.7)
    wall = rng.uniform(0.04, 0.1)
    s = _box(sx, sy, sz)
    open_top = rng.uniform() < 0.7
    inner_h = sz - wall if open_top else sz - 2 * wall
    inner_z = wall / 2 + 0.02 if open_top else 0.0
    s = s - _box(sx - 2 * wall, sy - 2 * wall, inner_h + (0.04 if open_top else 0.0),
                 at=(0, 0, inner_z))
    # openings in side walls
    for _ in range(rng.integers(0, 3)):
        face = rng.choice(["x", "y"])
        if rng.uniform() < 0.5:
            r = rng.uniform(0.04, 0.25) * min(sz, sy)
            at = (0, rng.uniform(-0.2, 0.2) * sy, rng.uniform(-0.1, 0.1) * sz) if face == "x" else (
                rng.uniform(-0.2, 0.2) * sx, 0, rng.uniform(-0.1, 0.1) * sz)
            s = s - _cyl_axis(2.0, r, str(face), at)
        else:
            ww, hh = rng.uniform(0.1, 0.3), rng.uniform(0.05, 0.2) * sz
            if face == "x":
                s = s - _box(2.0, ww * sy, hh, at=(0, 0, rng.uniform(-0.1, 0.1) * sz))
            else:
                s = s - _box(ww * sx, 2.0, hh, at=(0, 0, rng.uniform(-0.1, 0.1) * sz))
    # inner corner bosses with holes
    if rng.uniform() < 0.6:
        rb = rng.uniform(0.03, 0.06)
        for sgx in (-1, 1):
            for sgy in (-1, 1):
                c = (sgx * (sx / 2 - wall - rb * 0.8), sgy * (sy / 2 - wall - rb * 0.8))
                hb = sz - wall - 0.01 - (0 if open_top else wall)
                s = s + _cyl(hb, rb, at=(c[0], c[1], -sz / 2 + wall + hb / 2 - 0.005))
                s = s - _cyl(2 * hb, 0.5 * rb, at=(c[0], c[1], sz / 2))
    # bottom holes
    s = _add_holes_top(rng, s, sx - 2 * wall, sy - 2 * wall, -sz / 2, 2 * wall,
                       int(rng.integers(0, 3)), (0.02, 0.05), 1.0)
    return s


def _family_profile(rng: np.random.Generator) -> Manifold:
    """Extruded structural profiles (U, T, I, Z, C) with end cuts and holes."""
    kind = rng.choice(["U", "T", "I", "Z", "C"])
    W, H = rng.uniform(0.2, 0.5), rng.uniform(0.2, 0.5)
    t = rng.uniform(0.03, 0.08)
    if kind == "U":
        prof = [[0, 0], [W, 0], [W, H], [W - t, H], [W - t, t], [t, t], [t, H], [0, H]]
    elif kind == "T":
        prof = [[0, H - t], [(W - t) / 2, H - t], [(W - t) / 2, 0], [(W + t) / 2, 0],
                [(W + t) / 2, H - t], [W, H - t], [W, H], [0, H]]
    elif kind == "I":
        a, b = (W - t) / 2, (W + t) / 2
        prof = [[0, 0], [W, 0], [W, t], [b, t], [b, H - t], [W, H - t], [W, H], [0, H],
                [0, H - t], [a, H - t], [a, t], [0, t]]
    elif kind == "Z":
        prof = [[0, 0], [W / 2 + t / 2, 0], [W / 2 + t / 2, H - t], [W, H - t], [W, H],
                [W / 2 - t / 2, H], [W / 2 - t / 2, t], [0, t]]
    else:  # C with lips
        lip = rng.uniform(0.2, 0.4) * H
        prof = [[0, 0], [W, 0], [W, lip], [W - t, lip], [W - t, t], [t, t], [t, H - t],
                [W - t, H - t], [W - t, H - lip], [W, H - lip], [W, H], [0, H]]
    prof = np.asarray(prof, np.float64) - np.array([W / 2, H / 2])
    L = rng.uniform(0.6, 1.2)
    s = _polygon_prism(prof, L, -L / 2).rotate((0, 90, 0))  # extrusion along x
    for sgn in (-1, 1):  # mitred / angled end cuts
        if rng.uniform() < 0.6:
            ang = np.deg2rad(rng.uniform(-35, 35))
            ang2 = np.deg2rad(rng.uniform(-20, 20))
            nrm = np.array([-sgn * math.cos(ang), math.sin(ang), math.sin(ang2)])
            nrm /= np.linalg.norm(nrm)
            s = s.trim_by_plane(tuple(nrm), float(nrm @ np.array([sgn * 0.4 * L, 0, 0])))
    for _ in range(rng.integers(0, 4)):
        r = rng.uniform(0.3, 0.45) * min(W, H) * 0.5
        x = rng.uniform(-0.3, 0.3) * L
        if rng.uniform() < 0.5:
            s = s - _cyl(2.0, r, at=(x, 0, 0))
        else:
            s = s - _cyl_axis(2.0, r, "y", (x, 0, 0))
    return s


def _family_gear(rng: np.random.Generator) -> Manifold:
    n_teeth = int(rng.integers(6, 25))
    R = rng.uniform(0.3, 0.5)
    depth = rng.uniform(0.08, 0.2) * R
    duty = rng.uniform(0.3, 0.6)
    # trapezoidal teeth: alternate tip/root pairs
    pts = []
    step = 2 * np.pi / n_teeth
    for i in range(n_teeth):
        a0 = i * step
        pts += [[R - depth, a0], [R, a0 + 0.15 * step], [R, a0 + (0.15 + duty * 0.7) * step],
                [R - depth, a0 + (0.3 + duty * 0.7) * step]]
    pts = np.asarray(pts)
    poly = np.stack([pts[:, 0] * np.cos(pts[:, 1]), pts[:, 0] * np.sin(pts[:, 1])], axis=1)
    h = rng.uniform(0.08, 0.4)
    s = _polygon_prism(poly, h, -h / 2)
    rb = rng.uniform(0.1, 0.35) * R
    if rng.uniform() < 0.5:  # hub
        rh = rng.uniform(1.3, 2.0) * rb
        hh = rng.uniform(0.05, 0.2)
        s = s + _cyl(hh + 0.01, rh, at=(0, 0, h / 2 + hh / 2 - 0.005))
        h_total = h + 2 * hh
    else:
        h_total = h
    s = s - _cyl(2 * h_total, rb)
    if rng.uniform() < 0.6:  # keyway in the bore
        kw = rng.uniform(0.3, 0.6) * rb
        kd = rng.uniform(0.2, 0.4) * rb  # key depth beyond the bore
        s = s - _box(rb + kd, kw, 2 * h_total, at=((rb + kd) / 2, 0, 0))
    if rng.uniform() < 0.4:  # lightening holes
        m = int(rng.integers(3, 7))
        rr = 0.5 * (rb * 1.9 + R - depth)
        rl = min(0.3 * (R - depth - rb * 1.9), 0.7 * rr * math.sin(math.pi / m))
        if rl > 0.015:
            for ang in np.arange(m) * 2 * np.pi / m:
                s = s - _cyl(2 * h, rl, at=(rr * math.cos(ang), rr * math.sin(ang), 0))
    return s


def _family_stairs(rng: np.random.Generator) -> Manifold:
    n = int(rng.integers(2, 6))
    run = rng.uniform(0.1, 0.3, n)
    rise = rng.uniform(0.05, 0.2, n)
    w = rng.uniform(0.3, 0.8)
    # profile: bottom edge then staircase back to the start, CCW in the xz plane
    zs = np.concatenate([[rise.sum()], rise.sum() - np.cumsum(rise)])
    xs = np.concatenate([[0.0], np.cumsum(run)])
    prof = [[0.0, 0.0], [xs[-1], 0.0]]
    for i in range(n, 0, -1):
        prof += [[xs[i], zs[i - 1]], [xs[i - 1], zs[i - 1]]]
    prof = np.asarray(prof)
    keep = np.concatenate([[True], np.any(np.abs(np.diff(prof, axis=0)) > 1e-9, axis=1)])
    prof = prof[keep]
    if abs(prof[-1, 0] - prof[0, 0]) < 1e-12 and abs(prof[-1, 1] - prof[0, 1]) < 1e-12:
        prof = prof[:-1]
    s = _polygon_prism(prof, w, -w / 2).rotate((90, 0, 0))
    s = s.translate((-xs[-1] / 2, 0, -zs[0] / 2))
    for _ in range(rng.integers(0, 3)):
        i = int(rng.integers(0, n))
        xc = 0.5 * (xs[i] + xs[i + 1]) - xs[-1] / 2
        r = rng.uniform(0.1, 0.35) * min(run[i], w)
        s = s - _cyl(4.0, r, at=(xc, rng.uniform(-0.25, 0.25) * w, 0))
    if rng.uniform() < 0.4:  # side chamfer plane
        nrm = np.array([0.0, 1.0, rng.uniform(0.5, 1.5)])
        nrm /= np.linalg.norm(nrm)
        top = np.array([0.0, w / 2, zs[0] / 2])
        s = s.trim_by_plane(tuple(-nrm), float(-nrm @ top) + rng.uniform(0.03, 0.1))
    return s


def _family_frustum(rng: np.random.Generator) -> Manifold:
    """Stacked cylinders and frustums (one revolved profile), optional flats, drilled holes."""
    n = int(rng.integers(1, 5))
    pts = [[0.0, 0.0]]
    z = 0.0
    r_prev = None
    for _ in range(n):
        h = rng.uniform(0.1, 0.4)
        r0 = rng.uniform(0.1, 0.45)
        if r_prev is not None and abs(r0 - r_prev) < 0.04:
            r0 = r_prev  # continue the wall: no sub-resolution step
        r1 = r0 if rng.uniform() < 0.4 else rng.uniform(0.1, 0.45)
        if abs(r1 - r0) < 0.04:
            r1 = r0
        if r_prev is None or r0 != r_prev:
            pts.append([r0, z])
        z += h
        pts.append([r1, z])
        r_prev = r1
    pts.append([0.0, z])
    r_max = max(p[0] for p in pts)
    s = Manifold.revolve(CrossSection([np.asarray(pts)]), _segments(r_max))
    if rng.uniform() < 0.4:  # flats like a nut: k planes at distance d from the axis
        k = int(rng.choice([3, 4, 6, 8]))
        d = rng.uniform(0.75, 0.95) * r_max
        phase = rng.uniform(0, 2 * np.pi)
        for i in range(k):
            ang = phase + i * 2 * np.pi / k
            s = s.trim_by_plane((-math.cos(ang), -math.sin(ang), 0.0), -d)
    r_min = min(p[0] for p in pts[1:-1])
    if rng.uniform() < 0.6:
        s = s - _cyl(4 * z, rng.uniform(0.15, 0.5) * r_min, at=(0, 0, z / 2))
    if rng.uniform() < 0.5:
        s = s - _cyl_axis(2.0, rng.uniform(0.02, 0.05), "x", (0, 0, rng.uniform(0.2, 0.8) * z))
    return s.translate((0, 0, -z / 2))


def _family_wedge(rng: np.random.Generator) -> Manifold:
    """A box faceted by several random plane cuts (polyhedral 'cut stone' shapes)."""
    sx, sy, sz = rng.uniform(0.5, 1.0), rng.uniform(0.4, 1.0), rng.uniform(0.3, 1.0)
    s = _box(sx, sy, sz)
    for _ in range(rng.integers(2, 7)):
        nrm = rng.normal(size=3)
        nrm /= np.linalg.norm(nrm)
        # support of the box in direction nrm, cut 5-30% of the way in
        support = 0.5 * float(np.abs(nrm) @ np.array([sx, sy, sz]))
        off = support * rng.uniform(0.55, 0.9)
        s = s.trim_by_plane(tuple(-nrm), -off)
    if rng.uniform() < 0.5:
        axis = str(rng.choice(["x", "y", "z"]))
        s = s - _cyl_axis(4.0, rng.uniform(0.04, 0.12), axis, (0, 0, 0))
    return s


# --- families added for what fails on real parts (priors that travel to real parts). They are drawn
# only when asked for (``families=ALL_FAMILIES`` or by name), so the seeds of the original
# families, and with them every test-split shape, stay what they were.


def _family_shell(rng: np.random.Generator) -> Manifold:
    """A thin-walled open box or cup (walls 0.012-0.05 of the part: 1-5 voxels at 96), with
    holes through the walls: features on both sides of a wall within 2λ."""
    wall = rng.uniform(0.012, 0.05)
    if rng.uniform() < 0.5:
        sx, sy, sz = rng.uniform(0.5, 1.0), rng.uniform(0.4, 1.0), rng.uniform(0.25, 0.7)
        outer = _box(sx, sy, sz)
        inner = _box(sx - 2 * wall, sy - 2 * wall, sz, at=(0, 0, wall))
        s = outer - inner
        span = (sx, sy)
    else:
        r, h = rng.uniform(0.25, 0.5), rng.uniform(0.3, 0.9)
        n = _segments(r)
        s = _cyl(h, r, segments=n) - _cyl(h, r - wall, segments=n, at=(0, 0, wall))
        span = (2 * r * 0.7, 2 * r * 0.7)
        sz = h
    for _ in range(rng.integers(0, 4)):  # holes through a side wall
        rh = rng.uniform(0.02, 0.08)
        axis = str(rng.choice(["x", "y"]))
        along = rng.uniform(-0.3, 0.3) * span[1 if axis == "x" else 0]
        z = rng.uniform(-0.2, 0.2) * sz
        at = (0.0, along, z) if axis == "x" else (along, 0.0, z)
        s = s - _cyl_axis(2.0, rh, axis, at)
    if rng.uniform() < 0.5:  # a rib across the inside
        s = s + _box(span[0] * 0.9, wall, sz * rng.uniform(0.3, 0.8), at=(0, 0, -sz * 0.1))
    return s


def _family_rounded(rng: np.random.Generator) -> Manifold:
    """Filleted block (a box swept by a sphere: every edge a round of radius 0.03-0.1) cut by
    planes and a pocket: smooth blends right next to sharp rims. The rounds are not features
    (facets meet at under 6°); the cut rims are."""
    r = rng.uniform(0.03, 0.1)
    sx, sy, sz = rng.uniform(0.5, 1.0), rng.uniform(0.4, 0.9), rng.uniform(0.25, 0.7)
    core = _box(max(sx - 2 * r, 0.05), max(sy - 2 * r, 0.05), max(sz - 2 * r, 0.05))
    s = core.minkowski_sum(Manifold.sphere(r, _segments(r)))
    for _ in range(rng.integers(1, 4)):
        nrm = rng.normal(size=3)
        nrm /= np.linalg.norm(nrm)
        support = 0.5 * float(np.abs(nrm) @ np.array([sx, sy, sz]))
        s = s.trim_by_plane(tuple(-nrm), -support * rng.uniform(0.6, 0.92))
    if rng.uniform() < 0.7:  # a sharp pocket in the top
        px, py = rng.uniform(0.2, 0.5) * sx, rng.uniform(0.2, 0.5) * sy
        s = s - _box(px, py, sz, at=(rng.uniform(-0.15, 0.15) * sx, 0.0, sz * rng.uniform(0.3, 0.6)))
    return s


def _family_knurl(rng: np.random.Generator) -> Manifold:
    """A shaft with many narrow grooves (axial knurls or circumferential rings, 0.008-0.03 wide:
    slots narrower than 4λ) and small holes: dense features."""
    r, h = rng.uniform(0.15, 0.35), rng.uniform(0.5, 1.0)
    n_seg = 4 * int(rng.integers(40, 60))
    s = _cyl(h, r, segments=n_seg).rotate((0, 90, 0))
    width = rng.uniform(0.008, 0.03)
    depth = rng.uniform(0.01, 0.04)
    if rng.uniform() < 0.5:  # axial grooves around the circumference
        k = int(rng.integers(16, 48))
        for i in range(k):
            ang = 360.0 * i / k
            groove = _box(h * 0.7, width, 2 * depth, at=(0, 0, r)).rotate((ang, 0, 0))
            s = s - groove
    else:  # rings
        k = int(rng.integers(4, 14))
        for x in np.linspace(-0.3 * h, 0.3 * h, k):
            ring = _cyl(width, r + 0.05, segments=n_seg) - _cyl(width * 1.01, r - depth, segments=n_seg)
            s = s - ring.rotate((0, 90, 0)).translate((float(x), 0.0, 0.0))
    for _ in range(rng.integers(0, 4)):  # small cross holes
        rh = rng.uniform(0.01, 0.025)
        s = s - _cyl_axis(2.0, rh, "y", (rng.uniform(-0.4, 0.4) * h, 0.0, 0.0))
    return s


def _family_faceted(rng: np.random.Generator) -> Manifold:
    """Prisms of 7-11 sides under a shallow pyramid cap: obtuse features whose dihedral angles
    (33-51° between sides, 30-45° at the cap) sit just above the 30° threshold."""
    n = int(rng.integers(7, 12))
    rad, h = rng.uniform(0.3, 0.5), rng.uniform(0.3, 0.8)
    s = _polygon_prism(_regular_polygon(n, rad, rng.uniform(0, np.pi)), h, -h / 2)
    cap = math.radians(rng.uniform(31.0, 45.0))
    # a pyramid cap: cut the top by n planes tilted by `cap` from horizontal
    for i in range(n):
        t = 2 * np.pi * (i + 0.5) / n
        nrm = np.array([math.sin(cap) * math.cos(t), math.sin(cap) * math.sin(t), math.cos(cap)])
        off = h / 2 - rng.uniform(0.02, 0.1) * h + rad * 0.6 * math.sin(cap)
        s = s.trim_by_plane(tuple(-nrm), -off)
    if rng.uniform() < 0.5:
        s = s - _cyl(2 * h, rng.uniform(0.05, 0.15))
    return s


def _family_blade(rng: np.random.Generator) -> Manifold:
    """Acute wedges: a block cut by two planes meeting at 15-45° (a blade edge), sometimes
    with a notch."""
    sx, sy, sz = rng.uniform(0.6, 1.0), rng.uniform(0.3, 0.8), rng.uniform(0.2, 0.5)
    s = _box(sx, sy, sz)
    half_angle = math.radians(rng.uniform(7.5, 22.5))
    for sgn in (1.0, -1.0):
        nrm = np.array([math.sin(half_angle), 0.0, sgn * math.cos(half_angle)])
        off = rng.uniform(0.35, 0.45) * sx * math.sin(half_angle)
        s = s.trim_by_plane(tuple(-nrm), -off)
    if rng.uniform() < 0.5:
        s = s - _box(0.1 * sx, 0.2 * sy, sz, at=(-0.3 * sx, rng.uniform(-0.3, 0.3) * sy, 0))
    return s


def _family_swept(rng: np.random.Generator) -> Manifold:
    """A curved arm: a convex profile of 7-10 sides (shallow 30-50° creases, and square ones
    where the inner side, or both sides, are flat) swept round an arc of 70-200°, with square end
    faces and sometimes a boss or a bore at one end. Its features are arcs between curved sides
    (cones and annuli of revolution): the creases real swept parts have and the straight prisms
    of ``faceted`` do not."""
    n = int(rng.integers(7, 11))
    w, h = rng.uniform(0.08, 0.16), rng.uniform(0.08, 0.2)
    t = np.sort(rng.uniform(0.0, 2 * np.pi, n)) * 0.3 + np.linspace(0.0, 2 * np.pi, n, endpoint=False) * 0.7
    prof = np.stack([w * np.cos(t), h * np.sin(t)], 1)
    if rng.uniform() < 0.5:   # flat sides: square creases beside shallow ones
        if rng.uniform() < 0.5:
            prof[:, 0] = np.clip(prof[:, 0], -0.8 * w, 0.8 * w)     # the inner and the outer side
        else:
            prof[:, 0] = np.maximum(prof[:, 0], -0.7 * w)            # the inner side
    ring = rng.uniform(0.25, 0.45)
    prof = prof + np.array([ring, 0.0])
    s = Manifold.revolve(CrossSection([prof]).hull(), 160, rng.uniform(70.0, 200.0))
    if rng.uniform() < 0.6:   # a boss or a bore through the first end
        r = rng.uniform(0.4, 0.8) * min(w, h)
        if rng.uniform() < 0.5:
            s = s + _cyl_axis(rng.uniform(0.2, 0.4), r, "y", (ring, -0.1, 0.0))
        else:
            s = s - _cyl_axis(1.0, r * 0.6, "z", (ring, 0.0, 0.0))
    return s


def _family_facets(rng: np.random.Generator) -> Manifold:
    """A block whose edges are rounded by coarse polygonal fillets: 1-3 flat facets each, 0.004-
    0.03 wide (a quarter of a voxel to two voxels at 64), as a CAD exporter's coarse tessellation
    leaves them. Its features are creases closer to each other than the near-feature band is wide,
    the ones that cost the refinement most on real parts."""
    half = np.array([rng.uniform(0.5, 1.0), rng.uniform(0.4, 0.9), rng.uniform(0.25, 0.7)]) / 2
    s = _box(*(2 * half))
    edges = [(axis, (sa, sb)) for axis in range(3) for sa in (-1, 1) for sb in (-1, 1)]
    for e in rng.permutation(len(edges))[: int(rng.integers(4, 9))]:
        axis, (sa, sb) = edges[e]
        a, b = [i for i in range(3) if i != axis]
        k = int(rng.integers(1, 4))                      # facets of the fillet
        width = rng.uniform(0.004, 0.03)                 # of one facet
        r = width / (2 * math.tan(math.pi / (4 * k)))    # the circle the facets are tangent to
        ea, eb = np.eye(3)[a] * sa, np.eye(3)[b] * sb
        centre = half[a] * ea + half[b] * eb - r * (ea + eb)
        for j in range(k):
            phi = (j + 0.5) * (math.pi / 2) / k
            m = math.cos(phi) * ea + math.sin(phi) * eb
            s = s.trim_by_plane(tuple(-m), -float(m @ centre + r))
    return s


def _family_slots(rng: np.random.Generator) -> Manifold:
    """A block with narrow slots cut into its faces, 0.003-0.02 wide (a fifth of a voxel to just
    over one at 64), in rows of one to four with ribs as thin between them: the sub-voxel slots
    and walls inside real housings, which marching cubes fills in or leaves out. Their creases
    lie closer to each other than the near-feature band is wide, and some cannot be seen in the
    input at all."""
    half = np.array([rng.uniform(0.5, 1.0), rng.uniform(0.4, 0.9), rng.uniform(0.3, 0.7)]) / 2
    s = _box(*(2 * half))
    for _ in range(int(rng.integers(2, 5))):
        axis = int(rng.integers(0, 3))                             # the normal of the cut face
        across = (axis + 1 + int(rng.integers(0, 2))) % 3          # the slots' narrow direction
        along = 3 - axis - across
        width, rib = rng.uniform(0.003, 0.02), rng.uniform(0.003, 0.02)
        depth = rng.uniform(0.1, 0.5) * 2 * half[axis]
        size = np.zeros(3)
        size[axis], size[across], size[along] = 2 * depth, width, rng.uniform(0.4, 0.8) * 2 * half[along]
        at = np.zeros(3)
        at[axis] = rng.choice([-1.0, 1.0]) * half[axis]
        at[along] = rng.uniform(-0.1, 0.1) * 2 * half[along]
        first = rng.uniform(-0.3, 0.3) * 2 * half[across]
        for k in range(int(rng.integers(1, 5))):
            at[across] = first + k * (width + rib)
            s = s - _box(*size, at=at)
    return s


_FAMILY_FUNCTIONS: dict[str, Callable[[np.random.Generator], Manifold]] = {
    "block": _family_block,
    "plate": _family_plate,
    "bracket": _family_bracket,
    "shaft": _family_shaft,
    "flange": _family_flange,
    "prism": _family_prism,
    "assembly": _family_assembly,
    "housing": _family_housing,
    "profile": _family_profile,
    "gear": _family_gear,
    "stairs": _family_stairs,
    "frustum": _family_frustum,
    "wedge": _family_wedge,
}
# drawn only when asked for (generate_shape(family=...) or families=ALL_FAMILIES): seeds keep
# their original family, so existing datasets and test shapes are unchanged
_EXTRA_FAMILY_FUNCTIONS: dict[str, Callable[[np.random.Generator], Manifold]] = {
    "shell": _family_shell,
    "rounded": _family_rounded,
    "knurl": _family_knurl,
    "faceted": _family_faceted,
    "blade": _family_blade,
}

# validation probes: feature classes of real parts, drawn only by name (generate_shape(family=...)),
# for measuring the refinement on them; no training mix draws them, so a refinement tuned on
# them is not also fitted by the priors
_PROBE_FAMILY_FUNCTIONS: dict[str, Callable[[np.random.Generator], Manifold]] = {
    "swept": _family_swept,
    "facets": _family_facets,
    "slots": _family_slots,
}

FAMILIES: tuple[str, ...] = tuple(_FAMILY_FUNCTIONS)
EXTRA_FAMILIES: tuple[str, ...] = tuple(_EXTRA_FAMILY_FUNCTIONS)
ALL_FAMILIES: tuple[str, ...] = FAMILIES + EXTRA_FAMILIES
PROBE_FAMILIES: tuple[str, ...] = tuple(_PROBE_FAMILY_FUNCTIONS)


# --------------------------------------------------------------------------------------------


def shape_from_manifold(
    solid: Manifold, name: str, seed: int, *, angle_deg: float = 30.0, normalise: bool = True
) -> tuple[CADShape | None, str]:
    """Convert a manifold3d solid to a :class:`CADShape`, or explain why it is unusable.

    The mesh is read in double precision (``to_mesh64``), optionally centred (bounding-box centre
    at the origin) and scaled to a longest side of 1; sharp edges come from
    :func:`dihedral_feature_edges` with ``angle_deg``.

    Returns:
      (shape, "") on success, (None, reason) when the solid is empty, not one closed oriented
      manifold, has faces with area < MIN_FACE_AREA, non-positive volume, no sharp edge, or
      (when normalised) a feature curve shorter than MIN_CURVE_LENGTH.
    """
    if solid.is_empty() or solid.num_tri() == 0:
        return None, "empty solid"
    # Compare with the enum member: its str() form changed between manifold3d 3 and 4.
    if solid.status() != m3d.Error.NoError:
        return None, f"manifold status {solid.status()}"
    if len(solid.decompose()) != 1:
        return None, "more than one connected component"
    mesh = solid.to_mesh64()
    verts = np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3].copy()
    faces = np.asarray(mesh.tri_verts, dtype=np.int64)
    if normalise:
        lo, hi = verts.min(0), verts.max(0)
        verts = (verts - 0.5 * (lo + hi)) / float(np.max(hi - lo))
    problems = closed_manifold_problems(verts, faces)
    if problems:
        return None, "; ".join(problems)
    if face_areas(verts, faces).min() < MIN_FACE_AREA:
        return None, "degenerate tiny face"
    if signed_volume(verts, faces) <= 0:
        return None, "non-positive volume"
    fe = dihedral_feature_edges(verts, faces, angle_deg)
    if fe.shape[0] == 0:
        return None, "no sharp edge"
    if normalise:
        curves = chain_feature_edges(fe, len(verts))
        shortest = min(float(np.linalg.norm(np.diff(verts[c], axis=0), axis=1).sum())
                       for c in curves)
        if shortest < MIN_CURVE_LENGTH:
            return None, f"feature curve of length {shortest:.1e} (sliver)"
    return CADShape(verts=verts, faces=faces.astype(np.int32), feature_edges=fe, name=name,
                    seed=int(seed)), ""


def generate_shape(seed: int, family: str | None = None, *, angle_deg: float = 30.0,
                   families: tuple[str, ...] = FAMILIES) -> CADShape:
    """A deterministic procedural CAD-like solid (host-side numpy + manifold3d, not jittable).

    Args:
      seed: non-negative integer; the result is bitwise identical for equal (seed, family).
      family: one of :data:`ALL_FAMILIES` or :data:`PROBE_FAMILIES` (validation probes, drawn
        only by name); ``None`` picks one of ``families`` uniformly from the seed.
      families: the families a seed draws from: :data:`FAMILIES` (the default, the original
        13, so every existing seed keeps its shape) or :data:`ALL_FAMILIES` (with the
        :data:`EXTRA_FAMILIES`: thin shells, filleted blocks, knurls, near-threshold facets,
        blades).
      angle_deg: dihedral threshold for sharp edges.

    Returns:
      a :class:`CADShape` named ``f"{family}_{seed}"``: watertight, outward-oriented manifold,
      bounding box centred at the origin with longest side 1.

    Raises:
      ValueError: unknown family or negative seed.
      RuntimeError: no valid shape after MAX_ATTEMPTS attempts (a generator bug).
    """
    seed = int(seed)
    if seed < 0:
        raise ValueError(f"seed must be non-negative, got {seed}")
    functions = {**_FAMILY_FUNCTIONS, **_EXTRA_FAMILY_FUNCTIONS, **_PROBE_FAMILY_FUNCTIONS}
    if family is None:
        families = tuple(families)
        unknown = [f for f in families if f not in functions]
        if unknown or not families:
            raise ValueError(f"unknown families {unknown}; choose from {ALL_FAMILIES}")
        family = families[int(np.random.default_rng([seed, 7919]).integers(len(families)))]
    if family not in functions:
        raise ValueError(f"unknown family {family!r}; choose one of {ALL_FAMILIES + PROBE_FAMILIES}")
    fam_index = (ALL_FAMILIES + PROBE_FAMILIES).index(family)
    reasons = []
    for attempt in range(MAX_ATTEMPTS):
        rng = np.random.default_rng([seed, fam_index, attempt])
        try:
            solid = functions[family](rng)
        except (ValueError, RuntimeError) as err:  # manifold3d rejects a bad construction
            reasons.append(f"construction failed: {err}")
            continue
        shape, why = shape_from_manifold(solid, f"{family}_{seed}", seed, angle_deg=angle_deg)
        if shape is not None:
            return shape
        reasons.append(why)
    raise RuntimeError(
        f"generate_shape({seed}, {family!r}) found no valid shape in {MAX_ATTEMPTS} attempts: "
        f"{reasons[:3]}"
    )


def box_shape(size=(1.0, 1.0, 1.0), name: str = "box") -> CADShape:
    """An axis-aligned box centred at the origin (not normalised): 12 triangles, 12 sharp edges."""
    shape, why = shape_from_manifold(_box(*size), name, -1, normalise=False)
    assert shape is not None, why
    return shape
