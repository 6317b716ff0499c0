"""The do-no-harm guard: measure a remesh against its own input, and freeze where it harms.

A marching-cubes mesh samples the true surface: its vertices lie on grid edges where the signed
distance crosses zero, so they are (up to interpolation error) points *of* the surface. A good
remesh keeps passing through them, a sharp crease included (the vertices next to a chamfer lie
on the two sides that meet there). A wrong snap or flip pulls the surface away from them. So,
with nothing but the input mesh:

* **sample deviation**: distance from every input vertex to the output surface, in λ;
* **vertex deviation**: distance from every output vertex to the input surface, in λ (a snapped
  vertex legitimately leaves the chamfer by up to its depth, so this bound is looser).

An input vertex farther than ``tolerance`` λ, or an output vertex farther than
``vertex_tolerance`` λ, marks harm. Every prepared-mesh vertex within ``radius`` λ of a harm
(measured both where the vertex was and where it went) is *frozen*, and the edits are redone
with the frozen vertices left exactly as they were: they do not snap, and no flip may change a
face that touches one (:func:`frozen_edge_mask`). Frozen regions stay as the prepared mesh had
them; the remaining regions keep their edits. The loop runs ``rounds`` times at most (the
pipeline, :func:`prs_jax.remesh.pipeline.remesh`, drives it); the report says how many vertices
were frozen and how many harms are left.

Host side (numpy, libigl's AABB tree, scipy's k-d tree). Only the vertices that moved are
queried, and the input's tree is built once (:class:`HarmMeter`): about 0.1 s per round on a
100k-face mesh (0.3 s when every vertex was queried against two new trees).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from scipy.spatial import cKDTree

from prs_jax.mesh.host import rows_at, rows_where, surface_distance_to
from prs_jax.mesh.padded import pad_rows
from prs_jax.mesh.topology import MeshTopology


@dataclasses.dataclass(frozen=True)
class GuardConfig:
    """Bounds of the do-no-harm guard (in λ). The defaults were chosen on generated validation
    shapes (``experiments/guard_tolerance.py`` for the tolerances, ``experiments/guard_radius.py``
    for the radius), never on the real meshes.

    Attributes:
      tolerance: an input vertex farther than this from the output marks harm.
      vertex_tolerance: an output vertex farther than this from the input marks harm.
      radius: vertices within this distance of a harm are frozen. 1λ since ed43080 (it was
        2.5λ, from the time the snap targets were the network's): on val:0-7 at 64 voxels
        F_N^2λ 88.7 -> 89.7, on 10 shapes of the newer families 82.8 -> 84.2 (none lower), at 96
        voxels 90.5 -> 91.8, with about an eighth of the vertices frozen and no harm left
        (experiments/results/guard_radius_val64.md, guard_radius_val96.md). Radii of 0.5-0.75λ
        score the same as 1λ and need more re-runs.
      rounds: at most this many re-runs of the edits.
    """

    tolerance: float = 0.25
    vertex_tolerance: float = 0.75
    radius: float = 1.0
    rounds: int = 3

    def __post_init__(self):
        for name in ("tolerance", "vertex_tolerance", "radius"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"guard {name} must be a positive number of λ, got {value}")
        if self.rounds < 0:
            raise ValueError(f"guard rounds must be >= 0, got {self.rounds}")


@dataclasses.dataclass
class Harm:
    """Where an output deviates from its input (distances in λ).

    Attributes:
      sample_deviation: ``f64[S]`` per input vertex.  vertex_deviation: ``f64[V]`` per output vertex.
      bad_samples: ``bool[S]``.  bad_vertices: ``bool[V]``.
    """

    sample_deviation: np.ndarray
    vertex_deviation: np.ndarray
    bad_samples: np.ndarray
    bad_vertices: np.ndarray

    @property
    def count(self) -> int:
        return int(self.bad_samples.sum() + self.bad_vertices.sum())

    def summary(self) -> dict:
        return dict(bad_samples=int(self.bad_samples.sum()), bad_vertices=int(self.bad_vertices.sum()),
                    max_sample_deviation=float(self.sample_deviation.max(initial=0.0)),
                    max_vertex_deviation=float(self.vertex_deviation.max(initial=0.0)))


STAY = 1e-3
"""λ: a point whose same-index vertex of the other mesh lies within this distance of it is not
queried (:class:`HarmMeter`)."""


def _used(n: int, faces) -> np.ndarray:
    """``bool[n]``: the vertices some face uses."""
    used = np.zeros(n, bool)
    used[np.asarray(faces, np.int64).ravel()] = True
    return used


def _deviation(points, other_verts, other_used, distance_to, lam: float, pair=None) -> np.ndarray:
    """``f64[P]`` distance (in λ) from ``points`` to the mesh ``(other_verts, other_faces)``.
    A point whose same-index vertex of the other mesh (or vertex ``pair[i]``, ``i64[P]``, -1 for
    none, when the two meshes are indexed differently) is used by a face (``other_used``) and
    lies within
    :data:`STAY` λ of it is not queried: that vertex is a point of the other surface, so the
    gap to it bounds the distance from above and is taken instead (exact to 1e-3λ, far below
    any tolerance; it is the f32 rounding of an unmoved vertex). Most vertices of a remesh
    did not move, so the AABB tree answers a few thousand queries instead of every vertex.
    ``distance_to()`` returns the tree's query function (built only when something is left)."""
    p = np.asarray(points, np.float64)
    q = np.asarray(other_verts, np.float64)
    if pair is None:
        pair = np.arange(len(p))
    pair = np.where(np.asarray(pair, np.int64) < len(q), pair, -1)
    has = pair >= 0
    gap = np.full(len(p), np.inf)
    to = rows_where(pair, has)
    gap[has] = np.where(rows_at(other_used, to), np.linalg.norm(rows_where(p, has) - rows_at(q, to), axis=1), np.inf)
    out = gap / lam
    ask = ~(out <= STAY)
    if ask.any():
        out[ask] = distance_to()(rows_where(p, ask)) / lam
    return out


class HarmMeter:
    """:func:`measure_harm` against one input mesh, its AABB tree built once: the guard measures
    every round's output against the same input. ``meter(out_verts, out_faces, lam, config)``."""

    def __init__(self, input_verts, input_faces):
        self.verts = np.asarray(input_verts, np.float64)
        self.faces = np.asarray(input_faces, np.int64)
        self._used = _used(len(self.verts), self.faces)
        self._tree = None

    def _to_input(self):
        if self._tree is None:
            self._tree = surface_distance_to(self.verts, self.faces)
        return self._tree

    def __call__(self, out_verts, out_faces, lam: float, config: GuardConfig = GuardConfig(), *,
                 source=None, owner=None) -> Harm:
        """``source i64[V]``: the input vertex each output vertex was, ``owner i64[S]``: the output
        vertex each input vertex became (the collapse's, when it changed the vertex set; None:
        the same index). Only where they point is a query skipped; the distances are the same."""
        ov = np.asarray(out_verts, np.float64)
        of = np.asarray(out_faces, np.int64)
        ds = _deviation(self.verts, ov, _used(len(ov), of), lambda: surface_distance_to(ov, of, shared=False), lam,
                        pair=owner)
        dv = _deviation(ov, self.verts, self._used, self._to_input, lam,
                        pair=None if source is None else pad_rows(np.asarray(source, np.int64), len(ov), -1))
        return Harm(ds, dv, ds > config.tolerance, dv > config.vertex_tolerance)


def measure_harm(input_verts, input_faces, out_verts, out_faces, lam: float,
                 config: GuardConfig = GuardConfig()) -> Harm:
    """Both deviations of an output against its input mesh, and which exceed the bounds
    (one-off; :class:`HarmMeter` keeps the input's tree for several outputs)."""
    return HarmMeter(input_verts, input_faces)(out_verts, out_faces, lam, config)


def harm_region(harm: Harm, input_verts, prepared_verts, out_verts, lam: float,
                config: GuardConfig = GuardConfig(), *, owner=None) -> np.ndarray:
    """``bool[V]``: prepared-mesh vertices within ``radius`` λ of a harm, by where they were
    (``prepared_verts``) or where the edits put them (``out_verts``).

    ``owner``: ``i64[V]``, the output vertex each prepared vertex became, when the edits
    changed the vertex set (the collapse merges vertices); None: the same indexing."""
    n = len(prepared_verts)
    frozen = np.zeros(n, bool)
    out_verts = np.asarray(out_verts)
    owner = np.arange(n) if owner is None else np.asarray(owner, np.int64)
    bad_prepared = harm.bad_vertices[owner]          # prepared vertices that became a bad vertex
    went = rows_at(out_verts, owner)
    points = np.concatenate([np.asarray(input_verts)[harm.bad_samples],
                             np.asarray(prepared_verts)[bad_prepared],
                             out_verts[harm.bad_vertices]], 0)
    if len(points) == 0:
        return frozen
    r = config.radius * lam
    for positions in (prepared_verts, went):
        hits = cKDTree(np.asarray(positions)).query_ball_point(points, r)
        ids = np.fromiter((i for h in hits for i in h), np.int64)
        frozen[ids] = True
    frozen[bad_prepared] = True
    return frozen


@jax.jit
def frozen_edge_mask(topology: MeshTopology, frozen_padded) -> jnp.ndarray:
    """``bool[Ec]``: edges whose flip quad ``(a, b, c, d)`` touches a frozen vertex. A flip
    rewrites exactly the quad's two faces, so forbidding these flips leaves every face around
    a frozen vertex unchanged."""
    pv = jnp.concatenate([jnp.asarray(frozen_padded, bool), jnp.zeros((1,), bool)])
    quad = jnp.stack([topology.edges[:, 0], topology.edges[:, 1],
                      topology.edge_opposite[:, 0], topology.edge_opposite[:, 1]], -1)
    return jnp.any(pv[quad], axis=1)


__all__ = ["GuardConfig", "Harm", "HarmMeter", "STAY", "measure_harm", "harm_region", "frozen_edge_mask"]


def freeze_until_harmless(run, verts, faces, v, lam: float, config: GuardConfig | None, *, log=print,
                          suffix: str = "", source=None, owner=None, meter: HarmMeter | None = None):
    """The guard's loop. ``run(frozen, first) -> (mesh, snapped, report)`` edits the prepared
    mesh ``v`` with the vertices ``frozen`` (``bool[V]``, None: none) left as prepared. After each
    run the output is measured against the input ``(verts, faces)``; the harmed region
    (:func:`harm_region`, with the earlier rounds' frozen vertices) is frozen for the next run,
    up to ``config.rounds`` times, until no harm is left or the region stops growing. Without a
    config, one run and no measurement. Returns ``(mesh, snapped, report, frozen, log_entries,
    harm)`` (``harm``: the last measurement, None without a config). ``source``, ``owner``: the
    correspondence of the edited mesh's vertices and the input's (:meth:`HarmMeter.__call__`),
    when the collapse made them differ. ``meter``: a :class:`HarmMeter` of ``(verts, faces)`` the
    caller already measures with (default: a new one)."""
    frozen, entries, harm = None, [], None
    rounds = config.rounds if config is not None else 0
    for round_ in range(rounds + 1):
        mesh, snapped, report = run(frozen, round_ == 0)
        if config is None:
            break
        out_v, out_f = mesh.to_numpy()
        meter = HarmMeter(verts, faces) if meter is None else meter     # the input's tree, built once
        harm = meter(out_v, out_f, lam, config, source=source, owner=owner)
        entries.append(dict(round=round_, frozen=int(0 if frozen is None else frozen.sum()), **harm.summary()))
        if harm.count == 0 or round_ == rounds:
            break
        region = harm_region(harm, verts, v, out_v, lam, config)
        grown = region if frozen is None else (region | frozen)
        if frozen is not None and np.array_equal(grown, frozen):
            break
        frozen = grown
        log(f"guard{suffix}: {harm.summary()['bad_samples']} input vertices farther than "
            f"{config.tolerance:g}λ from the output, {harm.summary()['bad_vertices']} output "
            f"vertices farther than {config.vertex_tolerance:g}λ from the input; redoing the "
            f"edits with {int(frozen.sum())} vertices frozen")
    return mesh, snapped, report, frozen, entries, harm

