"""The PRS remeshing pipeline: prepare -> priors -> snap -> flip sets -> postprocess.

Each stage is a function ``(mesh, fields, config) -> (mesh, report)`` built on the jitted stages
in :mod:`prs_jax.remesh` and can be switched off (the ablation of the paper's Table 4). Priors
come from a :class:`FieldProvider`; the oracle and learned ones are in
:mod:`prs_jax.priors.providers` (a layer above this one).

Units: fields are in λ (the voxel size); meshes in world units.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from prs_jax.coarse import collapse_short_edges
from prs_jax.mesh import MeshError, allocate, check_invariants, compute_topology, pad_rows
from prs_jax.mesh.host import edge_keys, input_profile, unique_edges
from prs_jax.mesh.invariants import output_violations
from prs_jax.params import PAPER, TRUNCATION
from prs_jax.remesh.flip import flip_sets
from prs_jax.remesh.invariants import RemeshLimits
from prs_jax.remesh.postprocess import postprocess
from prs_jax.remesh.snap import snap_vertices

# Median edge length / λ measured on our MC33 meshes (1.00-1.05) and after the 33% collapse
# (1.52-1.70), 16 generated shapes at 64 and 128 voxels; see docs/architecture.md.
MC_EDGE_PER_VOXEL = 1.03
COLLAPSED_EDGE_PER_VOXEL = 1.59


@dataclasses.dataclass(frozen=True)
class RemeshConfig:
    """Settings of :func:`remesh` (paper defaults unless noted)."""

    voxel_size: float | None = None      # λ; estimated from the mesh when None
    collapse_fraction: float | None = PAPER.collapse_fraction   # faces kept by the short-edge collapse; None: off
    snap: bool = True
    flip: bool = True
    post: bool = True
    snap_threshold: float = PAPER.snap_band   # λ
    flip_sets: int = PAPER.flip_sets
    flip_max_iters: int = 10
    flip_threshold: float | None = None  # None: the provider's default
    post_dot: float = PAPER.post_dot
    post_max_iters: int = 20
    protect_features: bool = True        # postprocess never flips edges on the snapped feature
    limits: RemeshLimits = RemeshLimits()
    seed: int = 0                        # seeds the provider (learned: the patch covering)
    # Refuse inputs that do not look like marching-cubes output (mesh.host.input_profile);
    # False (the CLI's --force) remeshes them anyway.
    require_mc_like: bool = True


def estimate_voxel_size(verts, faces, *, collapsed: bool = False) -> float:
    """λ from the median edge length, assuming a marching-cubes mesh (or one collapsed by our
    pipeline when ``collapsed``)."""
    e = unique_edges(np.asarray(faces, np.int64))[0]
    med = float(np.median(np.linalg.norm(verts[e[:, 0]] - verts[e[:, 1]], axis=1)))
    return med / (COLLAPSED_EDGE_PER_VOXEL if collapsed else MC_EDGE_PER_VOXEL)


@dataclasses.dataclass(frozen=True)
class FeatureFields:
    """The fields a provider gives the snap, on the prepared mesh's vertices (host numpy).

    Attributes:
      distance: ``f32[V]`` distance to the nearest feature, in λ (truncated at ε).
      direction: ``f32[V, 3]`` unit direction towards it (0 where unknown).
      distance_spread: ``f32[V]`` or None: the fusion spread (a confidence) of learned fields.
      refined: ``bool[V]`` or None: vertices whose target the geometric refinement replaced.
      learned_distance, learned_direction: the network's fields before the refinement, or None.
      stats: anything else the provider reports (patch counts, seconds).
    """

    distance: np.ndarray
    direction: np.ndarray
    distance_spread: np.ndarray | None = None
    refined: np.ndarray | None = None
    learned_distance: np.ndarray | None = None
    learned_direction: np.ndarray | None = None
    stats: dict = dataclasses.field(default_factory=dict)

    @classmethod
    def coerce(cls, value, n_verts: int) -> "FeatureFields":
        """Accept :class:`FeatureFields` or a dict with at least ``distance`` and ``direction``
        (what user-written providers may return), and check the shapes (one-line errors)."""
        if isinstance(value, dict):
            if "distance" not in value or "direction" not in value:
                raise ValueError("a field provider must return distance and direction")
            names = {f.name for f in dataclasses.fields(cls)} - {"stats"}
            value = cls(**{k: v for k, v in value.items() if k in names},
                        stats={k: v for k, v in value.items() if k not in names})
        d, r = np.asarray(value.distance), np.asarray(value.direction)
        if d.shape != (n_verts,) or r.shape != (n_verts, 3):
            raise ValueError(f"fields must be distance f32[{n_verts}] and direction f32[{n_verts}, 3], "
                             f"got {d.shape} and {r.shape}")
        return value

    def arrays(self) -> dict:
        """The per-vertex arrays that are present, by name (for saving)."""
        return {f.name: np.asarray(getattr(self, f.name)) for f in dataclasses.fields(self)
                if f.name != "stats" and getattr(self, f.name) is not None}


class FieldProvider:
    """Interface: ``fields(verts, faces, lam) -> FeatureFields`` and
    ``improvement(verts, faces, lam) -> (edges i64[E, 2], scores f32[E])``."""

    flip_threshold: float = PAPER.flip_stop
    name = "provider"

    def fields(self, verts, faces, lam) -> FeatureFields:  # pragma: no cover - interface
        raise NotImplementedError

    def improvement(self, verts, faces, lam) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError  # pragma: no cover

    def for_config(self, config: "RemeshConfig") -> "FieldProvider":
        """This provider adapted to one run's settings (its seed, the snap band); providers
        without such settings return themselves."""
        return self


def aligned_scores(edges, scores, topology) -> np.ndarray:
    """Scores keyed by vertex pair, aligned to ``topology.edges`` (-inf where unknown)."""
    ne = int(topology.n_edges)
    te = np.asarray(topology.edges[:ne], np.int64)
    keys = edge_keys(edges)
    order = np.argsort(keys)
    keys, scores = keys[order], np.asarray(scores)[order]
    tk = edge_keys(te)
    pos = np.clip(np.searchsorted(keys, tk), 0, len(keys) - 1)
    ok = keys[pos] == tk
    out = np.full(topology.edge_capacity, -np.inf, np.float32)
    out[:ne] = np.where(ok, scores[pos], -np.inf)
    return out


def prepare(verts, faces, config: RemeshConfig, *, log=print):
    """Validate, check invariants, estimate λ, collapse short edges. Returns
    ``(verts, faces, lam, report)``; raises :class:`MeshError` (one line) on input the
    pipeline cannot handle."""
    mesh = allocate(verts, faces)
    rep = check_invariants(mesh).summary()
    if rep["nonmanifold_edges"]:
        raise MeshError(f"input has {rep['nonmanifold_edges']} non-manifold edges (shared by "
                        "more than two faces); repair it first (e.g. split those edges)")
    if rep["inconsistent_edges"]:
        raise MeshError(f"input orientation is inconsistent on {rep['inconsistent_edges']} "
                        "edges; reorient the faces consistently first")
    if rep["duplicate_faces"]:
        raise MeshError(f"input has {rep['duplicate_faces']} duplicate faces; remove them first")
    v = np.asarray(verts, np.float64)
    f = np.asarray(faces, np.int64)
    profile = input_profile(v, f)
    if config.require_mc_like and not profile.looks_like_marching_cubes:
        raise MeshError(f"input does not look like a marching-cubes mesh: {profile.reason}; "
                        "PRS would damage it. Pass --force (RemeshConfig(require_mc_like=False)) "
                        "to remesh it anyway")
    if not profile.looks_like_marching_cubes:
        log(f"prepare: WARNING, input does not look like a marching-cubes mesh "
            f"({profile.reason}); remeshing anyway (forced)")
    closed = rep["boundary_edges"] == 0
    if config.voxel_size is not None:
        if not (config.voxel_size > 0 and np.isfinite(config.voxel_size)):
            raise MeshError(f"voxel size must be a positive number, got {config.voxel_size}")
        lam, lam_source = float(config.voxel_size), "given"
    else:
        lam, lam_source = estimate_voxel_size(v, f), "estimated from the median edge length"
    extent = float(np.max(v.max(0) - v.min(0)))
    if extent / lam > PAPER.max_voxels_per_extent:
        raise MeshError(f"voxel size {lam:.4g} is absurdly small for a mesh of extent "
                        f"{extent:.4g} ({extent / lam:.0f} voxels); pass --voxel-size")
    nb = rep["boundary_edges"]
    shape_note = "closed" if closed else f"open ({nb} boundary edges kept fixed)"
    log(f"prepare: {len(v)} vertices, {len(f)} faces, λ = {lam:.6g} ({lam_source}), {shape_note}")
    collapsed, prepared = False, rep      # prepared: the invariants the output is checked against
    if config.collapse_fraction is not None and config.collapse_fraction < 1:
        if closed:
            v2, f2 = collapse_short_edges(v, f, face_fraction=config.collapse_fraction)
            check = check_invariants(allocate(v2, f2)).summary()
            if check["valid"] and check["euler_characteristic"] == rep["euler_characteristic"]:
                v, f, collapsed = np.asarray(v2, np.float64), np.asarray(f2, np.int64), True
                prepared = check
            else:
                log("prepare: collapse broke an invariant; continuing without it")
        else:
            log("prepare: open mesh, skipping the short-edge collapse")
    degenerate = prepared["degenerate_faces"]
    if degenerate:
        log(f"prepare: {degenerate} degenerate (zero-area) faces in the input are kept as they "
            "are (the collapse removes them)")
    report = dict(voxel_size=lam, voxel_size_source=lam_source, input_faces=int(len(faces)),
                  faces=int(len(f)), collapsed=collapsed, closed=closed,
                  degenerate_faces=int(degenerate),
                  euler_characteristic=rep["euler_characteristic"],
                  input_profile=profile.to_dict(), invariants=prepared)
    return v, f, lam, report


def remesh(verts, faces, provider: FieldProvider, config: RemeshConfig = RemeshConfig(), *,
           log: Callable = print, stage_callback: Callable | None = None) -> dict:
    """Run the whole pipeline. Returns a dict with ``verts``, ``faces``, ``fields`` (the fused
    fields used for the snap, on the prepared mesh), ``prepared`` ``(verts, faces)``,
    ``report`` (per stage: proposed / rejected by reason / applied, seconds) and ``voxel_size``.

    ``stage_callback(name, verts, faces)`` is called after each stage (for notebooks).
    """
    t_all = time.perf_counter()
    provider = provider.for_config(config)
    report: dict = {}
    t0 = time.perf_counter()
    v, f, lam, report["prepare"] = prepare(verts, faces, config, log=log)
    report["prepare"]["seconds"] = time.perf_counter() - t0
    if stage_callback:
        stage_callback("prepare", v, f)
    mesh = allocate(v, f)
    fields = None
    snapped = np.zeros(len(v), bool)
    if config.snap:
        t0 = time.perf_counter()
        fields = FeatureFields.coerce(provider.fields(v, f, lam), len(v))
        topo = jax.jit(compute_topology)(mesh)
        vc = mesh.vert_capacity
        d = jnp.asarray(pad_rows(fields.distance, vc, TRUNCATION))
        r = jnp.asarray(pad_rows(fields.direction, vc, 0.0))
        new_mesh, srep = snap_vertices(mesh, topo, d, r, voxel_size=float(lam),
                                       threshold=config.snap_threshold, limits=config.limits)
        snapped = np.asarray(srep.extra["moved"][: len(v)]) | (np.asarray(fields.distance) <= PAPER.on_feature)
        mesh = new_mesh
        report["snap"] = srep.with_seconds(time.perf_counter() - t0).to_dict()
        log(f"snap: {report['snap'].get('applied', 0)} of {report['snap'].get('proposed', 0)} "
            f"vertices moved ({report['snap']['seconds']:.1f} s)")
        if stage_callback:
            stage_callback("snap", *mesh.to_numpy())
    first: list = []      # the first ŝ estimate, kept for --save-fields
    if config.flip and config.flip_sets > 0:
        t0 = time.perf_counter()
        threshold = provider.flip_threshold if config.flip_threshold is None \
            else config.flip_threshold

        def improvement_fn(m, topology):
            mv, mf = m.to_numpy()
            edges, scores = provider.improvement(mv, mf, lam)
            if not first:
                first.append((mv, mf, edges, scores))
            return jnp.asarray(aligned_scores(edges, scores, topology))

        mesh, frep = flip_sets(mesh, improvement_fn, n_sets=config.flip_sets,
                               threshold=threshold, max_iters=config.flip_max_iters,
                               limits=config.limits)
        report["flip"] = frep.with_seconds(time.perf_counter() - t0).to_dict()
        log(f"flip: {report['flip']['applied']} edges flipped in {config.flip_sets} sets "
            f"({report['flip']['seconds']:.1f} s)")
        if stage_callback:
            stage_callback("flip", *mesh.to_numpy())
    if config.post:
        t0 = time.perf_counter()
        # edges between two snapped vertices (on the feature) are never flipped; re-evaluated
        # every iteration, so edges created on the feature are kept too
        on_feature = None
        if config.protect_features and snapped.any():
            on_feature = jnp.asarray(pad_rows(snapped, mesh.vert_capacity, False))
        mesh, prep = postprocess(mesh, dot_threshold=config.post_dot, protected_vertices=on_feature,
                                 max_iters=config.post_max_iters, limits=config.limits)
        report["post"] = prep.with_seconds(time.perf_counter() - t0).to_dict()
        log(f"postprocess: {report['post']['applied']} edges flipped ({report['post']['seconds']:.1f} s)")
        if stage_callback:
            stage_callback("post", *mesh.to_numpy())
    out_v, out_f = mesh.to_numpy()
    final = check_invariants(allocate(out_v, out_f)).summary()
    report["invariants"] = final
    report["seconds"] = time.perf_counter() - t_all
    broken = output_violations(final, report["prepare"]["invariants"])
    if broken:
        raise RuntimeError(f"internal error: output violates invariants ({', '.join(broken)})")
    return dict(verts=out_v, faces=out_f, fields=fields, prepared=(v, f), voxel_size=lam,
                report=report, snapped=snapped, improvement=first[0] if first else None)
