"""Run trained priors over all patches of a full mesh and fuse the overlapping predictions.

Flow (paper Section 4, "Patch Extraction", "Patch-Based Feature Estimation and Fusion"):
dense overlapping patches (Poisson-disk seeds at ``spacing`` λ, topped up until every vertex is
covered) -> padded batches in one fixed bucket per patch size (one compilation) -> jitted model
-> per-vertex / per-edge fusion.

Fusion of correlated estimates (Schmelling 1995, "Averaging correlated data"). The best linear
unbiased mean of estimates ``x`` with covariance ``C`` is ``w = C⁻¹1 / (1ᵀC⁻¹1)``. Our model:

* variance: a prediction degrades towards its patch border (less context on one side), so
  ``σ_i = 1 + (ρ_i / R)²`` with ``ρ_i`` the vertex's distance from the patch seed and ``R`` the
  patch radius (both λ);
* correlation: overlapping patches see largely the same input, so every pair of estimates of a
  vertex shares one correlation coefficient ``c`` (default 0.5).

With ``C = S((1-c)I + c11ᵀ)S`` (``S = diag σ``), Sherman-Morrison gives, per vertex with ``n``
estimates, ``w_i ∝ u_i (u_i - k Σ_j u_j)`` with ``u = 1/σ`` and ``k = c / (1 - c + n c)``:
computed with segment sums, no per-vertex loop. Negative weights (which Schmelling's estimator
allows for strongly differing variances) are clipped to 0 for robustness. ``fusion="mean"`` is
the plain-mean ablation. The weighted spread of the estimates is returned as a confidence.

Patches whose 10% quantile of ``d̂`` exceeds a threshold see no feature and are excluded from the
distance/direction fusion; vertices covered only by such patches get ``d = ε``. The paper's
threshold is ``λ/2``; ours defaults to ``2λ`` (see ``InferenceConfig.exclude_threshold``).
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import functools
import json
import time

import jax
import numpy as np
from scipy.special import expit

from prs_jax.mesh.host import edge_keys, nonflat_vertices, unique_edges, vertex_faces
from prs_jax.nn.config import TrainConfig
from prs_jax.nn.registry import add_masks, apply_model, build_model, device_batch, knn_k
from prs_jax.params import TRUNCATION
from prs_jax.patches import edge_graph, extract_patches, first_search_radius, poisson_disk_seeds
from prs_jax.patches.inputs import patch_inputs
from prs_jax.priors.weights import apply_map, card_map
from prs_jax.progress import track
from prs_jax.runtime import exported_jit, host_threads


@dataclasses.dataclass(frozen=True)
class InferenceConfig:
    patch_size: int = 500
    spacing: float = 12.0        # λ between patch seeds (denser than training: overlap = TTA)
    radius: float = 32.0         # λ
    batch_size: int = 8
    fusion: str = "schmelling"   # or "mean"
    correlation: float = 0.5
    exclude_quantile: float = 0.1
    # The paper drops a patch when the 10% quantile of its d̂ exceeds λ/2. On our 500-vertex
    # patches that rule would drop 88% of the patches even with GT distances (only 12% of
    # validation patches have q10(d) <= 0.5λ, 76% have q10(d) <= 2λ, and featureless patches have
    # q10 = 4λ), so the default threshold is 2λ; 0.5 restores the paper's rule.
    exclude_threshold: float = 2.0   # λ
    epsilon: float = TRUNCATION
    seed: int = 0
    # The flip prior skips patches in which no two adjacent faces differ by more than this
    # angle (degrees): on a planar patch no flip can change a normal, so there is nothing to
    # predict. Such patches are a growing share at high resolution (18-57% of the patches of
    # test:0/1 at 320 voxels). None runs the flip prior on every patch.
    flip_skip_flat_deg: float | None = 1.0
    # The fields prior skips the patches in which no two adjacent faces differ by more than this
    # angle: a patch with no feature is excluded from the fusion (exclude_threshold), and on every
    # such patch measured (validation shapes, 1M faces, the real meshes at 128 voxels) the
    # network's q10 is 3.95λ or more, far above the 2λ threshold, so the fields are the same
    # without running it there (docs/decisions/flat-patch-skip.md). A 30° feature would need six
    # faces across its bevel to hide under 5°. None runs the fields prior on every patch.
    fields_skip_flat_deg: float | None = 5.0
    # Test-time augmentation of the fields priors: every patch also in tta - 1 random rotations
    # about its seed vertex (tta_rotations, seeded by tta_seed), averaged (average_rotated).
    # 1 = off (the default: it multiplies the networks' time by tta).
    tta: int = 1
    tta_seed: int = 0

    @classmethod
    def from_cards(cls, priors, **overrides) -> "InferenceConfig":
        """The settings the priors were trained with: ``patch_size``, ``radius`` and ``epsilon`` (λ) from
        their model cards (``card["data"]["settings"]``), so training and inference cannot
        drift apart. Priors without a card keep the defaults.

        Raises:
          ValueError: two priors were trained on different patch sizes or radii.
        """
        seen = {}
        for prior in priors:
            settings = (getattr(prior, "card", None) or {}).get("data", {}).get("settings", {})
            for ours, theirs in (("patch_size", "patch_size"), ("radius", "patch_radius"), ("epsilon", "epsilon")):
                if theirs in settings:
                    value = type(getattr(cls, ours))(settings[theirs])
                    if seen.setdefault(ours, value) != value:
                        raise ValueError(f"the priors disagree on {ours}: {seen[ours]} and {value}; "
                                         "use priors trained on the same patches")
        return cls(**{**seen, **overrides})


def dense_patches(verts, faces, voxel_size: float, cfg: InferenceConfig):
    """Overlapping patches covering every vertex (Poisson-disk seeds, then uncovered vertices
    become seeds until coverage is complete)."""
    v = np.asarray(verts, np.float64)
    lam = float(voxel_size)
    seeds = poisson_disk_seeds(v, cfg.spacing * lam, seed=cfg.seed, max_seeds=1 << 30)
    # what every covering round's extraction needs of the mesh, computed once
    shared = dict(graph=edge_graph(v, faces), faces_of=vertex_faces(faces, len(v)),
                  search_radius=first_search_radius(v, faces, cfg.patch_size))
    patches = extract_patches(v, faces, seeds, radius=cfg.radius * lam, max_verts=cfg.patch_size, **shared)
    covered = np.zeros(len(v), bool)
    for p in patches:
        covered[p.vert_ids] = True
    rounds = 0
    while not covered.all() and rounds < 50:
        missing = np.nonzero(~covered)[0]
        extra = missing[poisson_disk_seeds(v[missing], cfg.spacing * lam, seed=cfg.seed + rounds,
                                           max_seeds=1 << 30)]
        more = extract_patches(v, faces, extra, radius=cfg.radius * lam, max_verts=cfg.patch_size, **shared)
        for p in more:
            covered[p.vert_ids] = True
        newly = covered[extra]
        covered[extra] = True           # isolated vertices without faces count as handled
        patches += more
        rounds += 1
        if not newly.any():
            break
    return patches


@functools.lru_cache(maxsize=None)
def _model_of(spec: str):
    """The network and config a :func:`_config_spec` names (built once per process)."""
    config = TrainConfig.from_dict(json.loads(spec))
    return build_model(config), config


def _config_spec(config: TrainConfig) -> str:
    """A prior's config as a static argument of :func:`prior_apply`: sorted JSON, the same
    text in every process, so the exported program of one architecture is found again and two
    architectures never share one."""
    return json.dumps(config.to_dict(), sort_keys=True)


@exported_jit(static_argnames=("spec",))
def prior_apply(params, batch, *, spec: str):   # named: the compile logs and tests/test_compiles.py say so
    """One batch through the network of the prior whose config ``spec`` is (its weights
    ``params``): an exported program, so a warm process loads it instead of tracing the network."""
    model, config = _model_of(spec)
    return apply_model(model, params, config, batch)


_APPLY_CACHE: dict = {}


def _apply_fn(model, config):
    """``(params, batch) -> outputs`` of ``(model, config)``: the exported :func:`prior_apply`
    where ``model`` is the network its config builds (every loaded prior), else a plain jit of
    this model."""
    spec = _config_spec(config)
    if model == _model_of(spec)[0]:
        return functools.partial(prior_apply, spec=spec)
    key = (id(model), spec)
    if key not in _APPLY_CACHE:
        def prior_apply_unexported(params, batch):
            return apply_model(model, params, config, batch)

        _APPLY_CACHE[key] = jax.jit(prior_apply_unexported)
    return _APPLY_CACHE[key]


def _batches(inp: dict, batch_size: int):
    P = len(inp["kept"])
    keys = ("verts", "normals", "n_verts", "n_faces", "n_edges", "faces", "edges", "edge_quads",
            "edge_neighbors", "cot_weights")
    for s in range(0, P, batch_size):
        idx = np.arange(s, min(s + batch_size, P))
        pad = np.concatenate([idx, np.repeat(idx[-1:], batch_size - len(idx))])
        yield idx, {k: inp[k][pad] for k in keys}


def tta_rotations(n: int, seed: int = 0) -> np.ndarray:
    """``f64[n, 3, 3]``: the identity, then ``n - 1`` uniformly random rotations (seeded)."""
    from scipy.spatial.transform import Rotation  # lazy: only test-time augmentation needs it

    if n < 1:
        raise ValueError(f"test-time augmentation needs at least 1 rotation, not {n}")
    rest = Rotation.random(n - 1, random_state=seed).as_matrix() if n > 1 else np.zeros((0, 3, 3))
    return np.concatenate([np.eye(3)[None], rest.reshape(-1, 3, 3)], 0)


def rotate_patches(inputs: dict, rotation: np.ndarray) -> dict:
    """``inputs`` (padded patch arrays, positions centred on each seed vertex) with positions and
    normals rotated by ``rotation f[3, 3]``; everything else (connectivity, padding) shared."""
    rot = np.asarray(rotation, np.float64)
    return dict(inputs, verts=(np.asarray(inputs["verts"], np.float64) @ rot.T).astype(np.float32),
                normals=(np.asarray(inputs["normals"], np.float64) @ rot.T).astype(np.float32))


def average_rotated(preds_list: list, rotations: np.ndarray) -> dict:
    """Merge the predictions of one batch seen in several rotations (``preds_list[j]`` from the
    inputs rotated by ``rotations[j]``): distances and band probabilities averaged (the band is
    returned as the logit of the mean probability), directions rotated back to the input frame,
    averaged and normalised. Other outputs are those of the first (unrotated) pass."""
    out = dict(preds_list[0])
    if "distance" in out:
        out["distance"] = np.mean([p["distance"] for p in preds_list], 0).astype(np.float32)
    if "band_logit" in out:
        prob = np.mean([expit(np.asarray(p["band_logit"], np.float64)) for p in preds_list], 0)
        prob = np.clip(prob, 1e-7, 1 - 1e-7)
        out["band_logit"] = np.log(prob / (1 - prob)).astype(np.float32)
    if "direction" in out:
        # a rotated patch's direction r' = R r: back in the input frame r = R^T r' (rows: r' R)
        back = [np.asarray(p["direction"], np.float64) @ rotations[j] for j, p in enumerate(preds_list)]
        mean = np.mean(back, 0)
        norm = np.linalg.norm(mean, axis=-1, keepdims=True)
        out["direction"] = np.where(norm > 1e-9, mean / np.where(norm > 0, norm, 1.0), 0.0).astype(np.float32)
    return out


def run_model(prior, inp: dict, batch_size: int, *, show_progress: bool = False,
              threads: int | None = None) -> dict:
    """Raw per-patch outputs of one prior ``(model, params, config)`` on padded inputs
    (``show_progress``: a :class:`~prs_jax.progress.Progress` over the patches on stderr).

    Batches run on ``threads`` threads (default :func:`prs_jax.runtime.host_threads`: on the CPU
    backend one compiled call runs its loops on one core, and JAX runs calls made from different
    threads at the same time, so two threads on two cores are about 1.8x faster); every patch is
    computed independently, so the outputs do not depend on the thread count."""
    model, params, config = prior
    fn = _apply_fn(model, config)
    n_batches = -(-len(inp["kept"]) // batch_size)

    knn = knn_k(config)

    def one(item):
        # the masks and the k-NN graph (a KD-tree per patch) are built here, on the pool's
        # threads, rather than in the generator that feeds them (the main thread, one core)
        idx, batch = item
        batch = add_masks(batch, knn_k=knn)
        dev = device_batch(config, {
            **batch, "distance": np.zeros(batch["verts"].shape[:2], np.float32),
            "direction": np.zeros(batch["verts"].shape, np.float32),
            "improvement": np.zeros(batch["edges"].shape[:2], np.float32),
            "improvement_mask": np.zeros(batch["edges"].shape[:2], bool)})
        return {k: np.asarray(val)[: len(idx)] for k, val in fn(params, dev).items()}

    threads = host_threads() if threads is None else max(1, int(threads))
    outs: dict = {}
    with concurrent.futures.ThreadPoolExecutor(min(threads, max(n_batches, 1))) as pool:
        results = track(pool.map(one, _batches(inp, batch_size)), n_batches,
                        f"priors ({config.task}, {len(inp['kept'])} patches)", unit=" batches",
                        enabled=show_progress)
        for res in results:
            for k, val in res.items():
                outs.setdefault(k, []).append(val)
    return {k: np.concatenate(v) for k, v in outs.items()}


def fuse_vertex_values(values, vert_ids, weights_sigma, n_verts: int, *, fusion: str,
                       correlation: float):
    """Fuse per-patch vertex estimates (see module docstring).

    Args:
      values: ``f[M, C]`` estimates; vert_ids: ``i[M]`` target vertex; weights_sigma: ``f[M]``
        per-estimate σ (relative). Returns ``(fused f[V, C], spread f[V], count i[V])``.
    """
    values = np.asarray(values, np.float64)
    count = np.bincount(vert_ids, minlength=n_verts)
    if fusion == "mean":
        w = np.ones(len(vert_ids))
    elif fusion == "schmelling":
        u = 1.0 / np.asarray(weights_sigma, np.float64)
        su = np.bincount(vert_ids, u, n_verts)
        n = count.astype(np.float64)
        k = correlation / (1 - correlation + n * correlation)
        w = np.maximum(u * (u - k[vert_ids] * su[vert_ids]), 0.0)
        # all-negative corner cases: fall back to inverse-variance weights
        wsum = np.bincount(vert_ids, w, n_verts)
        bad = (wsum[vert_ids] <= 0)
        w = np.where(bad, u * u, w)
    else:
        raise ValueError(f"fusion must be 'schmelling' or 'mean', not {fusion!r}")
    wsum = np.bincount(vert_ids, w, n_verts)
    den = np.where(wsum > 0, wsum, 1.0)
    fused = np.stack([np.bincount(vert_ids, w * values[:, c], n_verts) for c in
                      range(values.shape[1])], 1) / den[:, None]
    dev = np.sum((values - fused[vert_ids]) ** 2, axis=1)
    spread = np.sqrt(np.bincount(vert_ids, w * dev, n_verts) / den)
    return fused, spread, count


def flat_patches(verts, faces, patches, max_deg: float | None) -> np.ndarray:
    """``bool[P]``: the patches in which no two adjacent faces' normals differ by more than
    ``max_deg`` (none when ``max_deg`` is None). Both priors know their answer there without
    the network (``docs/decisions/flat-patch-skip.md``)."""
    if max_deg is None or not len(patches):
        return np.zeros(len(patches), bool)
    bent = nonflat_vertices(verts, np.asarray(faces, np.int64), max_deg)
    return np.array([not bent[p.vert_ids].any() for p in patches])


def _nonflat_patches(verts, faces, patches, max_deg: float | None) -> list:
    """The patches that :func:`flat_patches` does not call flat."""
    flat = flat_patches(verts, faces, patches, max_deg)
    return [p for p, skip in zip(patches, flat) if not skip]


def predict_fields(priors, verts, faces, voxel_size: float, cfg: InferenceConfig = InferenceConfig(),
                   *, patches=None, progress=None, show_progress: bool = False) -> dict:
    """Fused distance (λ) and direction fields of a full mesh from the field priors.

    ``priors`` is a list of ``(model, params, config)`` whose tasks cover distance and direction
    (one joint model, or a distance and a direction model). Returns a dict with ``distance
    f32[V]``, ``direction f32[V, 3]`` (unit or 0), ``distance_spread f32[V]``,
    ``direction_spread``, ``count i[V]`` (non-excluded estimates), ``patches``, ``excluded``,
    ``seconds``, and, when a prior has a band head, ``band f32[V]`` (fused P(d <= 2λ)) and
    ``band_spread``.
    """
    t0 = time.perf_counter()
    v = np.asarray(verts, np.float64)
    lam = float(voxel_size)
    patches = dense_patches(v, faces, lam, cfg) if patches is None else patches
    nonflat = _nonflat_patches(v, faces, patches, cfg.fields_skip_flat_deg)
    skipped = len(patches) - len(nonflat) if nonflat else 0
    patches = nonflat or patches        # a mesh of flat patches only runs them all, as before
    inp = patch_inputs(v, patches, lam, patch_size=cfg.patch_size)
    if len(inp["kept"]) == 0:
        raise ValueError("no patch could be built from this mesh")
    out: dict = {}
    for prior in priors:
        out.update(run_model(prior, inp, cfg.batch_size, show_progress=show_progress))
    if cfg.tta > 1:
        rotations = tta_rotations(int(cfg.tta), cfg.tta_seed)
        passes = [out]
        for rot in rotations[1:]:
            extra: dict = {}
            for prior in priors:
                # a bar per rotation: --tta N is N times the networks' time, shown as it goes
                extra.update(run_model(prior, rotate_patches(inp, rot), cfg.batch_size,
                                       show_progress=show_progress))
            passes.append(extra)
        out = average_rotated(passes, rotations)
    if "distance" not in out or "direction" not in out:
        raise ValueError("the priors must predict both distance and direction")
    nvs = inp["n_verts"]
    nv_cap = inp["verts"].shape[1]
    real = np.arange(nv_cap)[None] < nvs[:, None]
    q = np.nanquantile(np.where(real, out["distance"], np.nan), cfg.exclude_quantile, axis=1)
    use = q <= cfg.exclude_threshold
    rows = real & use[:, None]
    # the card's distance map (the inverse of the head's median response, fitted on held-out
    # patches), applied per patch before fusion; the exclusion rule above stays on the head's
    # own values, the scale its threshold was chosen on
    out["distance"] = apply_map(out["distance"], card_map(priors, "distance_calibration")).astype(np.float32)
    vid = inp["vert_ids"][rows]
    rho = np.linalg.norm(inp["verts"], axis=2)[rows]
    sigma = 1.0 + (rho / cfg.radius) ** 2
    n = len(v)
    d, d_spread, count = fuse_vertex_values(out["distance"][rows][:, None], vid, sigma, n,
                                            fusion=cfg.fusion, correlation=cfg.correlation)
    r, r_spread, _ = fuse_vertex_values(out["direction"][rows], vid, sigma, n,
                                        fusion=cfg.fusion, correlation=cfg.correlation)
    d = np.where(count > 0, d[:, 0], cfg.epsilon)
    rn = np.linalg.norm(r, axis=1, keepdims=True)
    r = np.where((rn > 1e-6) & (count[:, None] > 0), r / np.where(rn > 0, rn, 1), 0.0)
    extra = {}
    if "band_logit" in out:
        # the band head's P(d <= band radius), fused like the distances; vertices that only
        # excluded (featureless) patches cover get 0
        prob = expit(out["band_logit"][rows].astype(np.float64))
        b, b_spread, _ = fuse_vertex_values(prob[:, None], vid, sigma, n, fusion=cfg.fusion,
                                            correlation=cfg.correlation)
        extra = dict(band=np.where(count > 0, np.clip(b[:, 0], 0.0, 1.0), 0.0).astype(np.float32),
                     band_spread=b_spread.astype(np.float32))
    if progress:
        progress(f"priors: {len(inp['kept']) + skipped} patches, {int((~use).sum()) + skipped} excluded "
                 f"(no feature; {skipped} of them planar, not run)")
    return dict(distance=d.astype(np.float32), direction=r.astype(np.float32),
                distance_spread=d_spread.astype(np.float32),
                direction_spread=r_spread.astype(np.float32), count=count,
                patches=int(len(inp["kept"])) + skipped, excluded=int((~use).sum()) + skipped, skipped=skipped,
                seconds=time.perf_counter() - t0, **extra)


def predict_improvement(prior, verts, faces, voxel_size: float,
                        cfg: InferenceConfig = InferenceConfig(), *, patches=None,
                        show_progress: bool = False) -> dict:
    """Fused flip probabilities ``P(s > α_s)`` on the edges of a full mesh (plain mean over the
    patches in which an edge is interior, as in the paper). Returns ``edges i64[E, 2]`` (sorted
    unique edges of the mesh), ``probability f32[E]`` (0 where no patch saw the edge),
    ``count i[E]`` and ``skipped`` (planar patches not run, ``cfg.flip_skip_flat_deg``)."""
    v = np.asarray(verts, np.float64)
    f = np.asarray(faces, np.int64)
    lam = float(voxel_size)
    patches = dense_patches(v, f, lam, cfg) if patches is None else patches
    kept = _nonflat_patches(v, f, patches, cfg.flip_skip_flat_deg)
    skipped, patches = len(patches) - len(kept), kept
    edges = unique_edges(f)[0]
    if not patches:             # a planar mesh: nothing can improve
        return dict(edges=edges, probability=np.zeros(len(edges), np.float32),
                    count=np.zeros(len(edges), np.int64), skipped=skipped)
    inp = patch_inputs(v, patches, lam, patch_size=cfg.patch_size)
    out = run_model(prior, inp, cfg.batch_size, show_progress=show_progress)
    # sigmoid without overflow: exp of a large negative logit under/overflows harmlessly here
    prob = 0.5 * (1.0 + np.tanh(0.5 * out["flip_logits"].astype(np.float64)))
    keys = edge_keys(edges)
    sel = inp["edge_interior"]
    pk = edge_keys(inp["edge_global"][sel])
    pos = np.searchsorted(keys, pk)
    good = (pos < len(keys)) & (keys[np.minimum(pos, len(keys) - 1)] == pk)
    count = np.bincount(pos[good], minlength=len(edges))
    total = np.bincount(pos[good], prob[sel][good], len(edges))
    p = np.where(count > 0, total / np.maximum(count, 1), 0.0)
    return dict(edges=edges, probability=p.astype(np.float32), count=count, skipped=skipped)
