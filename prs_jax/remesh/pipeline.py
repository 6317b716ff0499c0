"""The PRS remeshing pipeline, :func:`remesh`: prepare -> priors -> feature-aware collapse -> the
edit (snap, flip sets, re-snap, postprocess) under the do-no-harm guard.

* :func:`~prs_jax.remesh.prepare.prepare` validates the input and estimates λ;
* the priors come from a :class:`~prs_jax.remesh.fields.FieldProvider` (the oracle and learned
  ones are in :mod:`prs_jax.priors.providers`, a layer above this one);
* :func:`~prs_jax.remesh.collapse.collapse_edges` collapses the dense mesh with the snap targets
  carried to the merged vertices;
* :data:`EDIT_STAGES` is the edit, run by :func:`_edit` through one wrapper;
* :func:`~prs_jax.remesh.guard.freeze_until_harmless` redoes the edit with harmed regions frozen.

Every stage can be switched off in :class:`~prs_jax.remesh.config.RemeshConfig` (the ablation
of the paper's Table 4). Units: fields are in λ (the voxel size); meshes in world units.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import time
from typing import Callable

import jax
import numpy as np
from scipy.spatial import cKDTree

from prs_jax.mesh import allocate, pad_rows
from prs_jax.mesh.host import edge_lookup, shared_surface_trees
from prs_jax.mesh.info import invariant_summary
from prs_jax.mesh.invariants import output_violations
from prs_jax.mesh.topology import host_topology
from prs_jax.params import PAPER, TRUNCATION
from prs_jax.remesh.collapse import CollapseResult, collapse_edges, replay_collapse
from prs_jax.remesh.config import RemeshConfig
from prs_jax.remesh.fields import FeatureFields, FieldProvider
from prs_jax.remesh.flip import flip_sets
from prs_jax.remesh.guard import HarmMeter, freeze_until_harmless, frozen_edge_mask, harm_region
from prs_jax.remesh.postprocess import postprocess
from prs_jax.remesh.prepare import estimate_voxel_size, prepare
from prs_jax.remesh.report import StageReport
from prs_jax.remesh.snap import snap_vertices
from prs_jax.remesh.warmup import StageWarmup
from prs_jax.runtime import ensure_compilation_cache

# the pipeline's public names, with the settings, fields and first stage it is built from
# (prs_jax.remesh.config, .fields, .prepare), so that one import gives a script all of them
__all__ = ["remesh", "RemeshConfig", "FeatureFields", "FieldProvider", "prepare", "estimate_voxel_size",
           "aligned_scores", "EDIT_STAGES", "EditStage"]

def aligned_scores(edges, scores, topology) -> np.ndarray:
    """Scores keyed by vertex pair, aligned to ``topology.edges`` (-inf where unknown)."""
    ne = int(topology.n_edges)
    te = np.asarray(topology.edges)[:ne].astype(np.int64)
    out = np.full(topology.edge_capacity, -np.inf, np.float32)
    if len(edges) == 0:           # a provider that scores no edge: nothing is flipped
        return out
    if len(edges) == ne and np.array_equal(edges, te):    # scored on this topology's edges
        out[:ne] = np.asarray(scores)
        return out
    pos = edge_lookup(edges, te)
    out[:ne] = np.where(pos >= 0, np.asarray(scores)[np.maximum(pos, 0)], -np.inf)
    return out


_topology = host_topology   # numpy: no compiled program for the sort (mesh.topology.host_topology)


def _snap_corners(mesh, corners, lam, config: RemeshConfig, frozen_pad, *, tries: int = 4, topology=None):
    """Move a vertex within ``config.corner_radius`` λ of each corner onto it, through
    :func:`snap_vertices` (so its invariants decide): the nearest first; where the invariants
    refuse, the next nearest, up to ``tries`` candidates. Returns ``(mesh, report, moved bool[Vc])``
    (the report is the first round's, with ``applied`` counting corners that got a vertex).
    ``topology``: the mesh's, when the caller has it (a snap keeps it)."""
    corners = np.asarray(corners, np.float64)
    vc = mesh.vert_capacity
    sure = None if frozen_pad is None else jax.device_put((~np.asarray(frozen_pad)).astype(np.float32))
    moved = np.zeros(vc, bool)
    done = np.zeros(len(corners), bool)
    pv, _ = mesh.to_numpy()
    k = min(tries, len(pv))
    dist, idx = cKDTree(pv).query(corners, k=k)
    dist, idx = dist.reshape(len(corners), k), idx.reshape(len(corners), k)
    first = None
    for t in range(k):
        pv, _ = mesh.to_numpy()
        want = ~done & (dist[:, t] <= config.corner_radius * lam) & ~moved[idx[:, t]]
        if not want.any():
            if first is None:
                continue
            break
        ids, cs = idx[want, t], corners[want]
        gap = np.linalg.norm(cs - pv[ids], axis=1)
        order = np.argsort(-gap)                  # a vertex claimed twice keeps its nearest corner
        d = np.full(vc, TRUNCATION, np.float32)
        r = np.zeros((vc, 3), np.float32)
        d[ids[order]] = gap[order] / lam
        r[ids[order]] = (cs[order] - pv[ids[order]]) / np.maximum(gap[order], 1e-30)[:, None]
        topology = _topology(mesh) if topology is None else topology
        mesh, rep = snap_vertices(mesh, topology, *jax.device_put((d, r)),
                                  voxel_size=float(lam), threshold=config.corner_radius,
                                  limits=config.limits, confidence=sure)
        now = np.asarray(rep.extra["moved"])
        moved |= now
        done[np.nonzero(want)[0]] |= now[ids]
        first = rep if first is None else first
    if first is None:
        first = StageReport.zeros()
    return mesh, dataclasses.replace(first, applied=np.int32(done.sum())), moved


@dataclasses.dataclass
class _EditState:
    """What the edit stages of one :func:`_edit` run hand on: the mesh and its topology, the
    vertices on a feature, the snap targets and masks for the re-snaps, the report so far."""

    mesh: object
    topology: object
    snapped: np.ndarray
    frozen_np: np.ndarray | None
    frozen_pad: object
    sure: object = None
    targets: tuple | None = None
    resnap_rounds: list = dataclasses.field(default_factory=list)
    report: dict = dataclasses.field(default_factory=dict)
    started: float = 0.0          # time.perf_counter() when the running stage began


@dataclasses.dataclass(frozen=True)
class _EditContext:
    """The fixed inputs of one :func:`_edit` run."""

    v: np.ndarray
    lam: float
    fields: FeatureFields | None
    improvement_fn: Callable | None
    config: "RemeshConfig"
    corners: np.ndarray | None


@dataclasses.dataclass(frozen=True)
class EditStage:
    """One step of the edit: ``run(state, ctx)`` changes ``state`` and returns the reports it
    made (``{name: StageReport}``, timed by the wrapper from the stage's start, warm-up wait
    included; or dicts the stage timed itself) or None; ``applies(ctx)`` says
    whether the step runs at all; ``ready`` names the warm-up program it waits for;
    ``callback`` the stage name notebooks see after it, when it reported something (None: no
    callback)."""

    name: str
    applies: Callable
    run: Callable
    ready: str | None = None
    callback: str | None = None


def _stage_snap(state: _EditState, ctx: _EditContext):
    """The paper's snap (vertices within the band move to ``v + d r`` where the invariants
    allow), then the corner snap when corners are given."""
    mesh, vc = state.mesh, state.mesh.vert_capacity
    state.topology = _topology(mesh) if state.topology is None else state.topology
    dist = np.asarray(ctx.fields.distance, np.float32)
    d, r = jax.device_put((pad_rows(dist, vc, TRUNCATION), pad_rows(ctx.fields.direction, vc, 0.0)))
    # frozen vertices are skipped through the snap's own confidence mask; without frozen
    # vertices the mask is all ones (the same snap), so the guard's re-runs reuse the first
    # run's compiled program instead of tracing and compiling a second one
    state.sure = jax.device_put(np.ones((vc,), np.float32) if state.frozen_np is None
                                else (~state.frozen_np).astype(np.float32))
    state.mesh, srep = snap_vertices(mesh, state.topology, d, r, voxel_size=float(ctx.lam),
                                     threshold=ctx.config.snap_threshold, limits=ctx.config.limits,
                                     confidence=state.sure)
    n = len(ctx.v)
    on_feature = dist <= PAPER.on_feature
    if state.frozen_np is not None:
        on_feature &= ~state.frozen_np[:n]
    state.snapped = np.asarray(srep.extra["moved"])[:n] | on_feature
    state.targets = _snap_targets(ctx.v, ctx.fields, ctx.lam, ctx.config) if ctx.config.resnap else None
    out = {"snap": srep.timed_since(state.started).to_dict()}
    if ctx.corners is not None and len(ctx.corners):
        # a vertex near each corner of the feature graph onto it (config.snap_corners)
        t0 = time.perf_counter()
        state.mesh, crep, moved = _snap_corners(state.mesh, ctx.corners, ctx.lam, ctx.config, state.frozen_pad,
                                                topology=state.topology)
        state.snapped |= moved[:n]
        out["corners"] = crep.timed_since(t0).to_dict()
    return out


def _stage_flip(state: _EditState, ctx: _EditContext):
    """The flip sets: each set scores every edge (the priors, or the bending gain) and flips
    the independent improving ones, under the invariants; frozen edges score -inf."""
    frozen_pad, improvement_fn = state.frozen_pad, ctx.improvement_fn

    def scores(m, topology):
        s = improvement_fn(m, topology)
        if frozen_pad is not None:
            s = np.where(np.asarray(frozen_edge_mask(topology, frozen_pad)), -np.inf,
                         np.asarray(s)).astype(np.float32)
        return s

    c = ctx.config
    state.mesh, state.topology, frep = flip_sets(state.mesh, scores, n_sets=c.flip_sets, threshold=c.flip_threshold,
                                                 max_iters=c.flip_max_iters, limits=c.limits,
                                                 topology=state.topology, return_topology=True)
    return {"flip": frep}


def _post(state: _EditState, ctx: _EditContext):
    """One postprocess call on the state's mesh. Edges between two snapped vertices (on the
    feature) are never flipped; re-evaluated every iteration, so edges created on the feature
    are kept too. The flips around frozen vertices are forbidden by a mask aligned to this
    call's topology (the loop carries it by vertex pair; a mask of an earlier topology would
    protect the wrong edges after the flips in between)."""
    m, t, c = state.mesh, state.topology, ctx.config
    protected = None if state.frozen_pad is None else frozen_edge_mask(t, state.frozen_pad)
    on_feature = None
    if c.protect_features and state.snapped.any():
        on_feature = jax.device_put(pad_rows(state.snapped, m.vert_capacity, False))
    state.mesh, state.topology, rep = postprocess(m, dot_threshold=c.post_dot, protected_edges=protected,
                                                  protected_vertices=on_feature, max_iters=c.post_max_iters,
                                                  limits=c.limits, topology=t, return_topology=True)
    return rep


def _stage_post(state: _EditState, ctx: _EditContext):
    """The paper's postprocess: flips that improve the worst normal agreement."""
    state.topology = _topology(state.mesh) if state.topology is None else state.topology
    return {"post": _post(state, ctx)}


def _stage_resnap(state: _EditState, ctx: _EditContext, *, then_post: bool = False):
    """The vertices the snap's invariants refused, again against the faces the flips left
    (same targets, no priors); after the postprocess (``then_post``) a postprocess around
    what moved follows, with its edges on the feature now protected. A round is recorded for
    the ``resnap`` report; nothing is reported on its own."""
    t0 = time.perf_counter()
    state.mesh, rrep, moved = _resnap(state.mesh, state.topology, state.targets, ctx.lam, ctx.config, state.sure)
    state.snapped |= moved
    entry = rrep.to_dict()
    if then_post:
        post_applied = 0
        if moved.any():
            post_applied = int(_post(state, ctx).to_dict().get("applied", 0))
        entry["post_applied"] = post_applied
    state.resnap_rounds.append(dict(entry, seconds=time.perf_counter() - t0))
    return None


def _stage_resnap_summary(state: _EditState, ctx: _EditContext):
    """The re-snap rounds as one report (none when no re-snap ran: no flips, no postprocess)."""
    rounds = state.resnap_rounds
    if not rounds:
        return None
    return {"resnap": dict(proposed=int(rounds[0].get("proposed", 0)),
                           applied=int(sum(r.get("applied", 0) for r in rounds)),
                           seconds=float(sum(r["seconds"] for r in rounds)), rounds=rounds)}


def _resnaps(ctx: _EditContext) -> bool:
    return ctx.fields is not None and bool(ctx.config.resnap)


# The edit, in order. _edit runs each stage that applies through one wrapper (warm-up wait,
# timing, report, log line, notebook callback); a new stage is one entry here.
EDIT_STAGES = (
    EditStage("snap", lambda ctx: ctx.fields is not None, _stage_snap, ready="snap", callback="snap"),
    EditStage("flip", lambda ctx: ctx.improvement_fn is not None, _stage_flip, ready="flip", callback="flip"),
    EditStage("resnap-after-flip", lambda ctx: _resnaps(ctx) and ctx.improvement_fn is not None, _stage_resnap),
    EditStage("post", lambda ctx: bool(ctx.config.post), _stage_post, ready="post", callback="post"),
    EditStage("resnap-after-post", lambda ctx: _resnaps(ctx) and bool(ctx.config.post),
              functools.partial(_stage_resnap, then_post=True)),
    EditStage("resnap", _resnaps, _stage_resnap_summary, callback="resnap"),
)


def _stage_line(name: str, rep: dict, suffix: str, ctx: _EditContext) -> str:
    """The log line of a stage's report."""
    head = f"{name}{suffix}: "
    if name == "snap":
        return head + f"{rep.get('applied', 0)} of {rep.get('proposed', 0)} vertices moved ({rep['seconds']:.1f} s)"
    if name == "corners":
        return head + (f"{rep.get('applied', 0)} of {len(ctx.corners)} corners got a vertex "
                       f"({rep.get('proposed', 0)} within {ctx.config.corner_radius:g}λ)")
    if name == "flip":
        return head + (f"{rep['applied']} edges flipped in {ctx.config.flip_sets} sets ({rep['seconds']:.1f} s)")
    if name == "post":
        return f"postprocess{suffix}: {rep['applied']} edges flipped ({rep['seconds']:.1f} s)"
    if name == "resnap":
        return head + (f"{rep['applied']} of {rep['proposed']} vertices that had not reached their target "
                       f"moved after the flips ({rep['seconds']:.1f} s)")
    return head + ", ".join(f"{k} {v}" for k, v in rep.items() if isinstance(v, (int, float)))


def _edit(v, f, lam, fields: FeatureFields | None, improvement_fn, config: RemeshConfig,
          frozen: np.ndarray | None, *, log, stage_callback, corners=None, suffix="", ready=None,
          topology=None, capacity=None, stages=None):
    """Snap, flip sets and postprocess on the prepared mesh ``(v, f)``: the :data:`EDIT_STAGES`
    that apply, in order. Vertices marked ``frozen`` keep their position and every face around
    them (the guard's re-runs). ``corners f[K, 3]`` (optional) are snapped to after the snap.
    ``suffix`` names the stages of a later pass (``snap2``...). ``ready(stage)`` (a
    :class:`~prs_jax.remesh.warmup.StageWarmup`'s) is called before each stage that compiles.
    ``topology``: that of ``allocate(v, f)`` when the caller has it (the guard's re-runs start
    from the same mesh). The topology is carried from stage to stage: a snap moves vertices
    only, and the flip loops return the topology they end with (the same arrays as
    :func:`compute_topology`), so no stage sorts the edges again (about 70 ms per stage at 100k
    faces). ``capacity``: ``(vert_capacity, face_capacity)`` to pad to (:func:`_allocate`).
    ``stages``: the list to run instead of :data:`EDIT_STAGES` (read when called).
    Returns ``(mesh, snapped bool[V], report)``."""
    ready = ready or (lambda stage: None)
    mesh = _allocate(v, f, capacity)
    vc = mesh.vert_capacity
    # host arrays go to the device with jax.device_put: jnp.asarray, eager jnp ops and slices of
    # device arrays each compile a small program in every new process (seconds per CLI call)
    frozen_np = None if frozen is None or not frozen.any() else pad_rows(frozen, vc, False)
    state = _EditState(mesh=mesh, topology=topology, snapped=np.zeros(len(v), bool), frozen_np=frozen_np,
                       frozen_pad=None if frozen_np is None else jax.device_put(frozen_np))
    ctx = _EditContext(v=v, lam=lam, fields=fields, improvement_fn=improvement_fn, config=config,
                       corners=corners)
    for stage in EDIT_STAGES if stages is None else stages:
        if not stage.applies(ctx):
            continue
        state.started = time.perf_counter()
        if stage.ready is not None:
            ready(stage.ready)
        reports = stage.run(state, ctx)
        for name, rep in (reports or {}).items():
            rep = rep.timed_since(state.started).to_dict() if isinstance(rep, StageReport) else rep
            state.report[name] = rep
            log(_stage_line(name, rep, suffix, ctx))
        if stage_callback and stage.callback and reports:
            stage_callback(stage.callback + suffix, *state.mesh.to_numpy())
    return state.mesh, state.snapped, state.report


def _snap_targets(v, fields: FeatureFields, lam, config: RemeshConfig):
    """The target ``v + d r`` the snap gives each vertex of the pass's starting mesh ``v``
    (``f64[V, 3]``), and which vertices have one (``bool[V]``: within the snap threshold)."""
    dist = np.asarray(fields.distance, np.float64)
    direction = np.asarray(fields.direction, np.float64)
    near = np.isfinite(dist) & (dist <= config.snap_threshold) & np.all(np.isfinite(direction), axis=1)
    return np.asarray(v, np.float64) + (np.where(near, dist, 0.0) * lam)[:, None] * direction, near


def _resnap(mesh, topology, targets, lam, config: RemeshConfig, sure):
    """After the flips, snap again the vertices of ``mesh`` (whose topology is ``topology``)
    that have not reached their target
    (``targets = (f64[V, 3], bool[V])`` from :func:`_snap_targets`): the snap's invariants
    refused them against the faces they had then, and the flips have changed those faces. Same
    targets, same invariants, no new priors; the same compiled snap (the confidence mask ``sure``
    skips the frozen vertices). Returns ``(mesh, StageReport, moved bool[V])``."""
    target, near = targets
    n = len(target)
    gap = target - np.asarray(mesh.verts)[:n].astype(np.float64)
    left = np.linalg.norm(gap, axis=1) / lam
    todo = near & (left > 1e-4)
    d2 = np.where(todo, left, TRUNCATION).astype(np.float32)
    r2 = np.where(todo[:, None], gap / np.maximum(left * lam, 1e-30)[:, None], 0.0).astype(np.float32)
    vc = mesh.vert_capacity
    new_mesh, rep = snap_vertices(mesh, topology,
                                  *jax.device_put((pad_rows(d2, vc, TRUNCATION), pad_rows(r2, vc, 0.0))),
                                  voxel_size=float(lam),
                                  threshold=config.snap_threshold, limits=config.limits, confidence=sure)
    return new_mesh, rep, np.asarray(rep.extra["moved"])[:n]


class _CachedImprovement:
    """The flip scores of one pass: ``provider.improvement`` per flip set, cached, so the guard's
    re-runs of the pass reuse the first run's estimates (keyed by vertex pair: outside the frozen
    regions the mesh is the same) instead of running the priors again. ``first`` receives the
    very first estimate (for --save-fields). :meth:`restart` starts a re-run (the cache is
    kept); :meth:`forget` drops the cache, for re-runs whose vertex numbering changed (the
    collapse renumbers the vertices every round)."""

    def __init__(self, provider, lam, first: list):
        self.provider, self.lam, self.first = provider, lam, first
        self.cache: list = []      # ŝ per flip set of the first run: (edges, scores)
        self.calls = 0
        try:
            self.takes_topology = "topology" in inspect.signature(provider.improvement).parameters
        except (TypeError, ValueError):
            self.takes_topology = False

    def restart(self):
        self.calls = 0

    def forget(self):
        self.calls = 0
        self.cache.clear()

    def __call__(self, m, topology):
        i = self.calls
        self.calls += 1
        if i < len(self.cache):           # a guard re-run: the first run's estimate of this set
            edges, scores = self.cache[i]
        else:
            mv, mf = m.to_numpy()
            edges, scores = (self.provider.improvement(mv, mf, self.lam, topology=topology)
                             if self.takes_topology else self.provider.improvement(mv, mf, self.lam))
            self.cache.append((edges, scores))
            if not self.first:
                self.first.append((mv, mf, edges, scores))
        return jax.device_put(aligned_scores(edges, scores, topology))


def _collapsed_size_guess(face_fraction: float, faces: int) -> int:
    """The faces the warm-up compiles the edit stages for before the collapse has run: the
    target plus 15% (the collapse's replay around harm keeps a few more), plus up to a fifth of
    the input on meshes under 50k faces, where features and thin parts hold a larger share of
    the faces (at 12k faces the collapse stops near 46%); padding a small mesh costs little."""
    share = face_fraction * 1.15 + 0.2 * max(0.0, 1.0 - faces / 50_000)
    return int(round(min(1.0, share) * faces))


def _allocate(v, f, capacity=None):
    """``allocate(v, f)``, padded to ``capacity = (vert_capacity, face_capacity)`` when the mesh
    fits in it: the collapsed mesh is padded to the capacities the warm-up compiled the stages
    for (its size is a guess made before the collapse ran), so they are not compiled again."""
    if capacity is not None and len(v) <= capacity[0] and len(f) <= capacity[1]:
        return allocate(v, f, vert_capacity=capacity[0], face_capacity=capacity[1])
    return allocate(v, f)


def _guarded_edit(verts, faces, v, f, lam, fields, improvement_fn, config: RemeshConfig, *, corners,
                  suffix, log, stage_callback, ready=None, capacity=None, source=None, owner=None, meter=None):
    """One pass of :func:`_edit` on ``(v, f)`` under the do-no-harm guard (measured against the
    input ``(verts, faces)``; the loop is :func:`~prs_jax.remesh.guard.freeze_until_harmless`);
    ``capacity`` as in :func:`_allocate`; ``source``, ``owner``: the collapse's correspondence of
    ``v`` and ``verts`` (:meth:`~prs_jax.remesh.guard.HarmMeter.__call__`); ``meter``: a
    :class:`~prs_jax.remesh.guard.HarmMeter` of ``(verts, faces)`` to measure with. Returns ``(mesh,
    snapped, report, frozen, guard_log, harm)``."""
    topology = []         # of allocate(v, f), made once: every round starts from it

    def run(frozen, first: bool):
        if improvement_fn is not None:
            improvement_fn.restart()
        if not topology and (fields is not None or improvement_fn is not None or config.post):
            if ready is not None:
                ready("topology")
            topology.append(_topology(_allocate(v, f, capacity)))
        return _edit(v, f, lam, fields, improvement_fn, config, frozen, log=log,
                     stage_callback=stage_callback if first else None, corners=corners, suffix=suffix,
                     ready=ready, topology=topology[0] if topology else None, capacity=capacity)

    return freeze_until_harmless(run, verts, faces, v, lam, config.guard, log=log, suffix=suffix, source=source,
                                 owner=owner, meter=meter)


def _carried_fields(collapsed: CollapseResult, lam: float) -> FeatureFields:
    """Fields on the collapsed vertices from the targets they carry: distance and direction to
    the target (0 where a merged vertex already stands on it), the truncation where none."""
    gap = collapsed.target - collapsed.verts
    length = np.linalg.norm(gap, axis=1)
    has = collapsed.has_target
    distance = np.where(has, length / lam, TRUNCATION).astype(np.float32)
    direction = np.where((has & (length > 0))[:, None], gap / np.maximum(length, 1e-30)[:, None], 0.0)
    return FeatureFields(distance=distance, direction=direction.astype(np.float32))


def remesh(verts, faces, provider: FieldProvider, config: RemeshConfig = RemeshConfig(), *,
           log: Callable = print, stage_callback: Callable | None = None, checked=None) -> dict:
    """Run the whole pipeline. Returns a dict with ``verts``, ``faces``, ``fields`` (the fused
    fields used for the snap, on the prepared mesh), ``prepared`` ``(verts, faces)``,
    ``report`` (per stage: proposed / rejected by reason / applied, seconds; ``guard``: what
    the do-no-harm guard froze), ``voxel_size`` and ``frozen`` (``bool[V]`` or None).

    With ``config.guard`` set, the output is measured against the input mesh
    (:mod:`prs_jax.remesh.guard`) and the edits are redone with the harmed regions frozen, up
    to ``guard.rounds`` times. The flip scores of the first run are reused by the re-runs
    (keyed by vertex pair: outside the frozen regions the mesh is the same), so a re-run costs
    the jitted stages only, not the priors.

    With ``config.passes = k > 1`` the snap, flip sets and postprocess run k times, each on the
    previous pass's output with fields and flip scores recomputed there; stages of pass k are
    reported as ``snap{k}``, ``flip{k}``, ``post{k}`` (``fields`` stays pass 1's).
    ``config.snap_corners`` adds the corner snap of :meth:`FieldProvider.corners` after each snap.

    ``stage_callback(name, verts, faces)`` is called after each stage (for notebooks).
    ``checked``: :func:`~prs_jax.mesh.info.check_remesh_input`'s result on ``(verts, faces)``
    when the caller ran it already (see :func:`prepare`).
    """
    # one AABB tree of the input for the refinement, the collapse and every guard pass
    with shared_surface_trees():
        return _remesh(verts, faces, provider, config, log=log, stage_callback=stage_callback, checked=checked)


def _remesh(verts, faces, provider: FieldProvider, config: RemeshConfig, *, log: Callable,
            stage_callback: Callable | None, checked) -> dict:
    t_all = time.perf_counter()
    ensure_compilation_cache()      # a script is as fast as the CLI (the same cache and switch)
    provider = provider.for_config(config)
    if int(config.passes) < 1:
        raise ValueError(f"passes must be at least 1, not {config.passes}")
    t0 = time.perf_counter()
    v, f, lam, prep_report = prepare(verts, faces, config, log=log, checked=checked)
    prep_report["seconds"] = time.perf_counter() - t0
    if stage_callback:
        stage_callback("prepare", v, f)
    if config.flip_threshold is None:
        config = dataclasses.replace(config, flip_threshold=provider.flip_threshold)
    # the edit stages compile in the background while the priors run (remesh.warmup)
    # the feature-aware collapse needs the priors (the snap) and a closed mesh, and does not
    # collapse again a mesh the paper's uniform collapse already collapsed
    feature_collapse = (config.collapse is not None and config.snap and prep_report["closed"]
                        and not prep_report["collapsed"])
    collapse_to = _collapsed_size_guess(config.collapse.face_fraction, len(f)) if feature_collapse else None
    warmup = StageWarmup(v, f, lam, config, enabled=config.warmup, face_count=collapse_to, log=log)
    first: list = []      # the first ŝ estimate, kept for --save-fields
    pv, pf = v, f         # the mesh a pass starts from (pass 1: the prepared mesh)
    snapped_all = np.zeros(len(v), bool)
    pass_reports = []
    collapsed_mesh = None
    for pass_ in range(int(config.passes)):
        suffix = "" if pass_ == 0 else str(pass_ + 1)
        fields_p = None
        if config.snap:
            t0 = time.perf_counter()
            fields_p = FeatureFields.coerce(provider.fields(pv, pf, lam), len(pv))
            fields_p.stats.setdefault("seconds", time.perf_counter() - t0)
            log(f"fields{suffix}: {provider.name} priors on {len(pv)} vertices "
                f"({fields_p.stats['seconds']:.1f} s)")
        if pass_ == 0:
            fields = fields_p
        corners = provider.corners(pv, pf, lam) if (config.snap and config.snap_corners) else None
        improvement_fn = None
        if config.flip and config.flip_sets > 0:
            improvement_fn = _CachedImprovement(provider, lam, first)
        edit = dict(corners=corners, suffix=suffix, log=log, stage_callback=stage_callback, ready=warmup.ready)
        collapsed = None
        if pass_ == 0 and feature_collapse and fields_p is not None:
            # the feature-aware collapse, once, on the mesh the priors saw; the guard then works
            # on the collapsed mesh. A frozen vertex keeps its collapsed place, so the guard cannot
            # remove harm that the collapse itself made: that harm is measured on the collapsed
            # mesh before any edit, and the collapse is replayed once with the prepared vertices
            # around it left alone (remesh.collapse.replay_collapse). Where the guarded edit still
            # leaves harm, the collapse is replayed once more around that, and edited again
            collapse_frozen = None
            replayed = False
            meter = HarmMeter(verts, faces) if config.guard is not None else None   # one for every measurement
            target, near = _snap_targets(pv, fields_p, lam, config)     # carried to the merged vertices
            for attempt in range(2):
                t0 = time.perf_counter()
                if attempt == 0:
                    collapsed = collapse_edges(pv, pf, voxel_size=lam, target=target, has_target=near,
                                               config=config.collapse, limits=config.limits, log=log)
                    if config.guard is not None:
                        # harm the collapse itself made (a merge onto a wrong target) stays where
                        # the guard freezes it: the collapse is replayed around it before any edit
                        pre = meter(collapsed.verts, collapsed.faces, lam, config.guard, source=collapsed.source,
                                    owner=collapsed.owner)
                        if pre.count:
                            collapse_frozen = harm_region(pre, verts, pv, collapsed.verts, lam, config.guard,
                                                          owner=collapsed.owner)
                            log(f"collapse: {pre.count} deviations; collapsing again with "
                                f"{int(collapse_frozen.sum())} vertices around them kept")
                            collapsed = replay_collapse(pv, pf, collapsed, target=target, has_target=near,
                                                        frozen=collapse_frozen, log=log)
                            replayed = True
                else:
                    collapsed = replay_collapse(pv, pf, collapsed, target=target, has_target=near,
                                                frozen=collapse_frozen, log=log)
                collapsed.report["seconds"] = time.perf_counter() - t0
                if stage_callback and attempt == 0:
                    stage_callback("collapse", collapsed.verts, collapsed.faces)
                mesh, snapped, report, frozen, guard_log, harm = _guarded_edit(
                    verts, faces, collapsed.verts, collapsed.faces, lam, _carried_fields(collapsed, lam),
                    improvement_fn, config, capacity=warmup.capacity, source=collapsed.source,
                    owner=collapsed.owner, meter=meter, **edit)
                report = {"collapse": dict(collapsed.report, attempts=attempt + 1 + int(replayed)), **report}
                if harm is None or harm.count == 0 or attempt == 1 or config.guard is None:
                    break
                out_v = mesh.to_numpy()[0]
                region = harm_region(harm, verts, pv, out_v[:len(collapsed.verts)], lam, config.guard,
                                     owner=collapsed.owner)
                collapse_frozen = region
                log(f"collapse: {harm.count} deviations left; collapsing again with {int(region.sum())} "
                    "vertices around them kept")
                if improvement_fn is not None:
                    improvement_fn.forget()
        else:
            mesh, snapped, report, frozen, guard_log, _ = _guarded_edit(
                verts, faces, pv, pf, lam, fields_p, improvement_fn, config, **edit)
        pass_reports.append((report, guard_log))
        if collapsed is not None:
            collapsed_mesh = collapsed
            snapped_all = np.asarray(snapped, bool).copy()     # now on the collapsed vertices
        else:
            snapped_all |= snapped
        if fields_p is not None and "seconds" in fields_p.stats and "snap" in report:
            report["snap"]["fields_seconds"] = float(fields_p.stats["seconds"])
        pv, pf = mesh.to_numpy()
    # stages of pass k > 1 are reported as snap2, flip2, ... beside pass 1's snap, flip, ...
    report = {"prepare": prep_report, **pass_reports[0][0]}
    for k, (rep_k, _) in enumerate(pass_reports[1:], start=2):
        report.update({f"{name}{k}": value for name, value in rep_k.items()})
    snapped = snapped_all
    if config.guard is not None:
        # rounds and frozen: the last pass's (its frozen vertices kept the previous pass's output)
        guard_log = pass_reports[-1][1]
        history = [dict(e, **{"pass": k}) for k, (_, g) in enumerate(pass_reports, start=1) for e in g]
        last = guard_log[-1]
        # the vertices the guard chose from: the collapsed mesh's when the collapse ran
        n_edited = len(v) if collapsed_mesh is None else len(collapsed_mesh.verts)
        report["guard"] = dict(rounds=len(guard_log) - 1, frozen=last["frozen"],
                               frozen_fraction=last["frozen"] / max(n_edited, 1),
                               remaining_bad_samples=last["bad_samples"],
                               remaining_bad_vertices=last["bad_vertices"],
                               history=history if len(pass_reports) > 1 else guard_log)
        if len(guard_log) > 1:
            log(f"guard: {last['frozen']} of {n_edited} vertices left unedited; "
                f"{last['bad_samples'] + last['bad_vertices']} deviations remain")
    out_v, out_f = mesh.to_numpy()
    # the output is checked like the input, on the host (mesh.info.invariant_summary: the jitted
    # check's counts, tests/mesh/test_info.py): its program cost 1.7 s of a first call's compilation
    final = invariant_summary(out_v, out_f)
    report["invariants"] = final
    report["seconds"] = time.perf_counter() - t_all
    broken = output_violations(final, report["prepare"]["invariants"], same_vertices=collapsed_mesh is None)
    if broken:
        raise RuntimeError(f"internal error: output violates invariants ({', '.join(broken)})")
    if stage_callback and frozen is not None:
        stage_callback("guard", out_v, out_f)
    return dict(verts=out_v, faces=out_f, fields=fields, prepared=(v, f), voxel_size=lam,
                report=report, snapped=snapped, improvement=first[0] if first else None,
                frozen=frozen,
                collapsed=None if collapsed_mesh is None else (collapsed_mesh.verts, collapsed_mesh.faces),
                owner=None if collapsed_mesh is None else collapsed_mesh.owner)
