"""Training shards: shape -> coarse mesh -> fields -> patches -> ``shard_*.npz`` (host side).

Shard format (one file per source shape, ``shard_{split}_{index:06d}.npz``, written atomically;
P patches padded to the fixed capacities ``(Nv, Nf, Ne)`` of :func:`prs_jax.patches.capacities_for`;
the index sentinel is the capacity):

======================  ==================  =====================================================
key                     dtype / shape       meaning
======================  ==================  =====================================================
verts                   f32[P, Nv, 3]       patch vertices in λ, centred on the seed vertex
normals                 f32[P, Nv, 3]       unit area-weighted vertex normals (0 on padding)
n_verts/n_faces/n_edges i32[P]              real counts
faces                   i32[P, Nf, 3]       local indices (sentinel Nv)
edges                   i32[P, Ne, 2]       local (lo, hi) (sentinel Nv)
edge_quads              i32[P, Ne, 4]       (lo, hi, opposite in f0, opposite in f1), sentinel Nv
edge_neighbors          i32[P, Ne, 4]       MeshCNN 4-neighbourhood (sentinel Ne)
cot_weights             f32[P, Ne]          0.5 (cot α + cot β)
distance                f32[P, Nv]          d^ε in λ, truncated at ε = 4, against the features
                                            restricted to the patch (interior GT features)
direction               f32[P, Nv, 3]       r^ε (unit where d < ε, else 0)
improvement             f32[P, Ne]          s(e) = nc(e) - nc(e') (positive = flip improves)
improvement_mask        bool[P, Ne]         valid flips (interior in the patch and in the mesh);
                                            all False (and improvement 0) in a folder made
                                            with labels="fields"
voxel_size              f32[P]              λ of the source coarse mesh (world units)
shape_id                i32[P]              source shape seed
stage                   i32[P]              0 raw coarse mesh, 1 after GT snap (augmentation)
vert_ids                i32[P, Nv]          map to the source coarse mesh's vertices (-1 pad)
seed_vertex             i32[P]              the patch seed in the source mesh
======================  ==================  =====================================================
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing as mp
import os
import sys
import time
import traceback
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from prs_jax.coarse import make_coarse
from prs_jax.fields.feature_fields import distance_direction_to_feature
from prs_jax.fields.improvement import GTQuery, barycentric_pattern, edge_flip_quads, surface_improvement
from prs_jax.mesh import allocate, compute_topology, mesh_info, pad_rows
from prs_jax.params import PAPER, TRUNCATION
from prs_jax.patches import extract_patches, poisson_disk_seeds
from prs_jax.patches.inputs import edge_keys, patch_inputs
from prs_jax.remesh.snap import snap_vertices
from prs_jax.shapes import ALL_FAMILIES, EXTRA_FAMILIES, FAMILIES, generate_shape, split_seed

SPLITS = ("train", "val", "test")


LABELS = ("all", "fields")


@dataclasses.dataclass(frozen=True)
class DataConfig:
    """Settings of the data pipeline (paper defaults where CPU cost allows; see docs)."""

    patch_size: int = 500            # n_v; 500 or 2000
    resolution_range: tuple[int, int] = (80, 128)   # voxels along the longest side, per shape
    # Faces kept after the paper's short-edge collapse; None (the default) trains on the MC mesh
    # itself, which is what `prs remesh` feeds the priors since the collapse became opt-in.
    collapse_fraction: float | None = None
    seed_spacing: float = 16.0       # in λ
    patch_radius: float = 32.0       # in λ
    max_seeds: int = 1000
    epsilon: float = TRUNCATION      # truncation, in λ
    samples_k: int = 3               # k*k samples per triangle for nc / s
    # Which meshes patches are cut from: "raw" coarse meshes (stage 0, for the distance and
    # direction priors), "snapped" after the GT snap (stage 1, the refinement-based augmentation
    # the flip prior trains on), or "both".
    stages: str = "raw"
    # Dataset seed: shape i of a split is generated from split_seed(split, seed·10⁶ + i), so
    # datasets made with different seeds hold disjoint shapes (0 <= seed <= 9).
    seed: int = 0
    # Shape families a seed draws from: "v1" the original 13 (what the shipped priors saw),
    # "all" adds thin shells, filleted blocks, knurls, near-threshold facets and blades
    # (prs_jax.shapes.EXTRA_FAMILIES); "extra" draws only those five (a folder to add to a v1
    # dataset, e.g. for fine-tuning the shipped priors on what they have not seen); or
    # family names joined by commas ("shell,knurl": a folder of what a prior gets wrong).
    families: str = "v1"
    # Which labels to compute: "all", or "fields" (distance and direction only) for data that
    # only a fields prior trains on. The surface improvement (closest-point queries for nine
    # samples of every flipped triangle) is most of a shape's time (a median shape at 48-192
    # voxels: 6.66 s with it, 1.83 s without; experiments/results/bench_data.md), and the
    # fields labels do not depend on it: a "fields" folder's shards equal an "all" folder's
    # except improvement 0 and improvement_mask False. The flip trainer refuses such a folder.
    labels: str = "all"

    def __post_init__(self):
        if self.labels not in LABELS:
            raise ValueError(f"labels must be one of {LABELS}, not {self.labels!r}")
        self.family_names()   # an unknown family fails here, before a folder is made

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        d["resolution_range"] = list(self.resolution_range)
        if d["families"] == "v1":  # folders made before the option existed stay resumable
            del d["families"]
        if d["labels"] == "all":   # likewise
            del d["labels"]
        return d

    def family_names(self) -> tuple[str, ...]:
        choices = {"v1": FAMILIES, "all": ALL_FAMILIES, "extra": EXTRA_FAMILIES}
        if self.families in choices:
            return choices[self.families]
        names = tuple(n.strip() for n in str(self.families).split(","))
        unknown = [n for n in names if n not in ALL_FAMILIES]
        if unknown or len(set(names)) != len(names):
            raise ValueError(f"families must be one of {sorted(choices)} or family names joined by commas "
                             f"(each once; names: {', '.join(ALL_FAMILIES)}), not {self.families!r}")
        return names


def gt_feature_faces(gt_verts, gt_faces, gt_feature_edges) -> np.ndarray:
    """``i64[K, 2]`` the two GT faces adjacent to each feature edge (-1 when missing)."""
    f = np.asarray(gt_faces, np.int64)
    he = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    fid = np.tile(np.arange(len(f)), 3)
    keys = edge_keys(he)
    order = np.argsort(keys, kind="stable")
    keys, fid = keys[order], fid[order]
    fk = edge_keys(gt_feature_edges)
    pos = np.searchsorted(keys, fk)
    out = np.full((len(fk), 2), -1, np.int64)
    for j in range(2):
        p = pos + j
        ok = (p < len(keys)) & (keys[np.minimum(p, len(keys) - 1)] == fk)
        out[ok, j] = fid[p[ok]]
    return out


def build_patches(verts, faces, gt_verts, gt_faces, gt_feature_edges, voxel_size: float, *,
                  config: DataConfig, seed: int, shape_id: int, stage: int = 0) -> dict:
    """All patches of one coarse mesh with their fields, padded (see the module docstring)."""


    v = np.asarray(verts, np.float64)
    f = np.asarray(faces, np.int64)
    lam = float(voxel_size)

    # π_c→g per coarse face: GT faces closest to k*k samples of the face.
    gtq = GTQuery(gt_verts, gt_faces)
    bary = barycentric_pattern(2)
    pts = np.einsum("sc,tcd->tsd", bary, v[f]).reshape(-1, 3)
    c2g = gtq.closest(pts)[1].reshape(len(f), len(bary))
    feat_faces = gt_feature_faces(gt_verts, gt_faces, gt_feature_edges)
    gt_segments = np.asarray(gt_verts, np.float64)[np.asarray(gt_feature_edges, np.int64)]

    seeds = poisson_disk_seeds(v, config.seed_spacing * lam, seed=seed, max_seeds=config.max_seeds)
    patches = extract_patches(v, f, seeds, radius=config.patch_radius * lam,
                              max_verts=config.patch_size)
    inp = patch_inputs(v, patches, lam, patch_size=config.patch_size)
    if len(inp["kept"]) == 0:
        return {}
    # Surface improvement (each interior edge's isolated flip), evaluated only on the edges the
    # kept patches hold (identical values; most of a large mesh is in no patch).
    with_improvement = config.labels == "all"
    if with_improvement:
        quads = edge_flip_quads(v, f)
        full_keys = edge_keys(quads["edges"])
        held = np.unique(edge_keys(inp["edge_global"][inp["edge_interior"]]))
        pos = np.clip(np.searchsorted(full_keys, held), 0, len(full_keys) - 1)
        subset = np.zeros(len(full_keys), bool)
        subset[pos[full_keys[pos] == held]] = True
        si = surface_improvement(v, f, gt_verts, gt_faces, k=config.samples_k, quads=quads,
                                 edge_subset=subset)
    nv_cap = inp["verts"].shape[1]
    P, ne_cap = inp["edges"].shape[:2]
    dist = np.full((P, nv_cap), config.epsilon, np.float32)
    dirs = np.zeros((P, nv_cap, 3), np.float32)
    imp = np.zeros((P, ne_cap), np.float32)
    msk = np.zeros((P, ne_cap), bool)
    for row, pi in enumerate(inp["kept"]):
        p = patches[pi]
        n = len(p.vert_ids)
        # features restricted to the patch: GT feature edges whose two faces both map into it
        in_gt = np.zeros(len(gt_faces), bool)
        in_gt[c2g[p.face_ids].reshape(-1)] = True
        keep = (feat_faces >= 0).all(1) & in_gt[np.maximum(feat_faces, 0)].all(1)
        d, r, _ = distance_direction_to_feature(v[p.vert_ids], gt_segments[keep], lam,
                                                epsilon=config.epsilon)
        dist[row, :n] = d
        dirs[row, :n] = r
        if not with_improvement:
            continue
        ne = int(inp["n_edges"][row])
        gkeys = edge_keys(inp["edge_global"][row, :ne])
        pos = np.clip(np.searchsorted(full_keys, gkeys), 0, len(full_keys) - 1)
        ok = (full_keys[pos] == gkeys) & inp["edge_interior"][row, :ne]
        imp[row, :ne][ok] = si["improvement"][pos[ok]]
        msk[row, :ne] = ok & si["mask"][pos]
    out = {k: inp[k] for k in ("verts", "normals", "n_verts", "n_faces", "n_edges", "faces",
                               "edges", "edge_quads", "edge_neighbors", "cot_weights",
                               "vert_ids", "seed_vertex")}
    out.update(distance=dist, direction=dirs, improvement=imp, improvement_mask=msk,
               voxel_size=np.full(P, lam, np.float32), shape_id=np.full(P, shape_id, np.int32),
               stage=np.full(P, stage, np.int32))
    return out


def gt_snap(verts, faces, gt_verts, gt_feature_edges, voxel_size, *, threshold: float = 2.0):
    """GT-guided snap for augmentation: vertices within ``threshold`` λ of a GT feature move onto
    it, through the remeshing snap stage (invariants enforced). Returns new verts."""


    segs = np.asarray(gt_verts, np.float64)[np.asarray(gt_feature_edges, np.int64)]
    d, r, _ = distance_direction_to_feature(verts, segs, voxel_size)
    mesh = allocate(verts, faces)
    vc = mesh.vert_capacity
    new, _ = snap_vertices(mesh, compute_topology(mesh), jnp.asarray(pad_rows(d, vc, TRUNCATION)),
                           jnp.asarray(pad_rows(r, vc, 0.0)),
                           voxel_size=float(voxel_size), threshold=threshold)
    return np.asarray(new.verts[: len(verts)], np.float64)


def make_shape_record(split: str, index: int, config: DataConfig) -> dict:
    """Generate shape ``index`` of ``split`` and all its patches (both stages)."""

    t0 = time.perf_counter()
    if not 0 <= config.seed <= 9:
        raise ValueError(f"dataset seed must be in 0..9, not {config.seed}")
    seed = split_seed(split, config.seed * 1_000_000 + index)
    shape = generate_shape(seed, families=config.family_names())
    rng = np.random.default_rng([seed, 7])
    lo, hi = config.resolution_range
    res = int(rng.integers(lo, hi + 1))
    coarse = make_coarse(shape, seed=seed, resolution=res,
                         collapse_fraction=config.collapse_fraction)

    # numpy (mesh_info: check_invariants' definitions): the jitted check compiled once per
    # new mesh size in every worker process, ~1.7 s a shape here
    check = mesh_info(coarse.verts, coarse.faces)
    # Zero-area faces are what uncollapsed MC33 meshes have and what `prs remesh` keeps as they
    # are, so the priors must see them; everything else the pipeline would refuse is refused.
    broken = {k: check[k] for k in ("nonmanifold_edges", "inconsistent_edges", "boundary_edges",
                                    "duplicate_faces") if check[k]}
    if broken:
        raise ValueError(f"shape {shape.name}: coarse mesh violates invariants {broken}")
    t1 = time.perf_counter()
    if config.stages not in ("raw", "snapped", "both"):
        raise ValueError(f"stages must be raw, snapped or both, not {config.stages!r}")
    parts = []
    if config.stages in ("raw", "both"):
        parts.append(build_patches(coarse.verts, coarse.faces, coarse.gt_verts, coarse.gt_faces,
                                   coarse.gt_feature_edges, coarse.voxel_size, config=config,
                                   seed=seed, shape_id=seed, stage=0))
    t2 = time.perf_counter()
    if config.stages in ("snapped", "both"):
        snapped = gt_snap(coarse.verts, coarse.faces, coarse.gt_verts, coarse.gt_feature_edges,
                          coarse.voxel_size)
        parts.append(build_patches(snapped, coarse.faces, coarse.gt_verts, coarse.gt_faces,
                                   coarse.gt_feature_edges, coarse.voxel_size, config=config,
                                   seed=seed + 1, shape_id=seed, stage=1))
    t3 = time.perf_counter()
    parts = [p for p in parts if p]
    if not parts:
        raise ValueError(f"shape {shape.name}: no valid patch")
    data = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    for k, val in data.items():
        if np.issubdtype(val.dtype, np.floating) and not np.isfinite(val).all():
            raise ValueError(f"shape {shape.name}: non-finite values in {k!r}")
    meta = dict(shape=shape.name, seed=seed, resolution=res, voxel_size=coarse.voxel_size,
                coarse_faces=int(len(coarse.faces)), mc_faces=int(len(coarse.mc_faces)),
                patches=int(len(data["verts"])),
                seconds=dict(coarse=t1 - t0, patches=t2 - t1, augment=t3 - t2))
    return dict(data=data, meta=meta)


def _shard_path(out: Path, split: str, index: int) -> Path:
    return out / f"shard_{split}_{index:06d}.npz"


def _write_npz_atomic(path: Path, data: dict) -> None:
    tmp = path.with_name(f".{path.name}.tmp.npz")
    np.savez_compressed(tmp, **data)
    os.replace(tmp, path)


def _work(args):
    split, index, config, out = args
    path = _shard_path(Path(out), split, index)
    try:
        rec = make_shape_record(split, index, config)
        _write_npz_atomic(path, rec["data"])
        return index, rec["meta"], None
    except Exception as exc:  # one bad shape is logged and skipped, never kills the run
        return index, None, f"{type(exc).__name__}: {exc}".splitlines()[0] + "\n" + \
            traceback.format_exc(limit=3)


def make_dataset(out_dir, *, split: str, n_shapes: int, config: DataConfig, start: int = 0,
                 workers: int = 1, progress=sys.stderr) -> dict:
    """Write shards for shapes ``start .. start+n_shapes-1`` of ``split`` (resumable: existing
    shards are skipped; failures are logged in ``errors.jsonl`` and skipped)."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, not {split!r}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cfg_path = out / "config.json"
    cfg = config.to_json()
    if cfg_path.exists():
        old = json.loads(cfg_path.read_text())
        if old != cfg:
            raise ValueError(f"{out} was made with a different data config ({cfg_path}); "
                             "use another --out or the same settings")
    else:
        cfg_path.write_text(json.dumps(cfg, indent=2))
    todo = [i for i in range(start, start + n_shapes) if not _shard_path(out, split, i).exists()]
    done = n_shapes - len(todo)
    if progress:
        print(f"data: {split}: {done}/{n_shapes} shapes already done, {len(todo)} to make "
              f"(workers={workers})", file=progress, flush=True)
    meta_log = open(out / "shapes.jsonl", "a")
    err_log = open(out / "errors.jsonl", "a")
    t0 = time.perf_counter()
    n_ok = n_fail = n_patches = 0
    jobs = [(split, i, config, str(out)) for i in todo]
    if workers > 1:

        pool = mp.get_context("spawn").Pool(workers)
        results = pool.imap_unordered(_work, jobs)
    else:
        pool = None
        results = map(_work, jobs)
    try:
        for k, (index, meta, err) in enumerate(results, 1):
            if err is None:
                n_ok += 1
                n_patches += meta["patches"]
                meta_log.write(json.dumps(dict(split=split, index=index, **meta)) + "\n")
                meta_log.flush()
            else:
                n_fail += 1
                err_log.write(json.dumps(dict(split=split, index=index, error=err)) + "\n")
                err_log.flush()
            if progress:
                el = time.perf_counter() - t0
                eta = el / k * (len(todo) - k)
                print(f"data: {split} [{k}/{len(todo)}] shape {index}: "
                      f"{'ok, %d patches' % meta['patches'] if err is None else 'FAILED: ' + err.splitlines()[0]}"
                      f" | {el:.0f}s elapsed, ETA {eta:.0f}s", file=progress, flush=True)
    finally:
        if pool is not None:
            pool.close()
        meta_log.close()
        err_log.close()
    return dict(made=n_ok, failed=n_fail, skipped=done, patches=n_patches,
                seconds=time.perf_counter() - t0)


def summarize_dataset(data_dir) -> dict:
    """Counts and field statistics of a shard directory (for ``prs data show``)."""
    paths = sorted(Path(data_dir).glob("shard_*.npz"))
    if not paths:
        raise FileNotFoundError(f"{data_dir}: no shard_*.npz files; run `prs data make` first")
    n_p = 0
    shapes = set()
    dist_hist = np.zeros(8)
    near = total = 0
    s_pos = s_valid = 0
    stages = {}
    verts = []
    for p in paths:
        with np.load(p) as z:
            nvs = z["n_verts"]
            n_p += len(nvs)
            shapes.update(np.asarray(z["shape_id"]).tolist())
            for st in np.asarray(z["stage"]).tolist():
                stages[st] = stages.get(st, 0) + 1
            mask = np.arange(z["distance"].shape[1])[None] < nvs[:, None]
            d = z["distance"][mask]
            dist_hist += np.histogram(d, bins=8, range=(0, 4.0001))[0]
            near += int((d < 2).sum())
            total += int(mask.sum())
            m = z["improvement_mask"]
            s_valid += int(m.sum())
            s_pos += int((z["improvement"][m] > PAPER.flip_label_threshold).sum())
            verts.append(nvs)
    nv = np.concatenate(verts)
    return dict(shards=len(paths), patches=n_p, shapes=len(shapes), stages=stages,
                verts_per_patch=dict(min=int(nv.min()), median=float(np.median(nv)),
                                     max=int(nv.max())),
                near_feature_fraction=near / max(total, 1),
                distance_histogram=dict(edges=np.linspace(0, 4, 9).round(2).tolist(),
                                        counts=dist_hist.astype(int).tolist()),
                flip_positive_fraction=s_pos / max(s_valid, 1), valid_flips=s_valid)


def save_patch_figure(data_dir, path, *, index: int = 0) -> None:
    """Picture of one patch coloured by distance, direction and surface improvement (headless)."""
    # lazy: matplotlib costs ~0.5 s to import and only figures need it
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

    shard = sorted(Path(data_dir).glob("shard_*.npz"))[0]
    with np.load(shard) as z:
        i = min(index, len(z["n_verts"]) - 1)
        # prefer a patch that actually contains a feature
        big = z["n_verts"] >= 0.8 * z["n_verts"].max()
        near = [(j, float((z["distance"][j, : z["n_verts"][j]] < 1).mean()))
                for j in range(len(z["n_verts"])) if big[j]]
        if index == 0 and near:
            i = max(near, key=lambda t: t[1])[0]
        n, m, ne = int(z["n_verts"][i]), int(z["n_faces"][i]), int(z["n_edges"][i])
        v, f = z["verts"][i, :n], z["faces"][i, :m]
        d, r = z["distance"][i, :n], z["direction"][i, :n]
        e, s, sm = z["edges"][i, :ne], z["improvement"][i, :ne], z["improvement_mask"][i, :ne]
    fig = plt.figure(figsize=(15, 5.5))
    tri = v[f]
    for k, title in enumerate(["distance to feature (λ)", "direction to feature",
                               "surface improvement s(e)"]):
        ax = fig.add_subplot(1, 3, k + 1, projection="3d")
        if k == 0:
            col = plt.cm.viridis(np.clip(d[f].mean(1) / 4, 0, 1))
        elif k == 1:
            col = np.clip(0.5 + 0.5 * r[f].mean(1), 0, 1)
            col = np.concatenate([col, np.ones((len(col), 1))], 1)
        else:
            col = np.full((len(f), 4), 0.85)
        ax.add_collection3d(Poly3DCollection(tri, facecolors=col, edgecolor=(0, 0, 0, 0.15),
                                             linewidths=0.2))
        if k == 2:
            good = sm & (s > PAPER.flip_label_threshold)
            if good.any():
                ax.add_collection3d(Line3DCollection(v[e[good]], colors="red", linewidths=1.5))
            bad = sm & (s < -PAPER.flip_label_threshold)
            if bad.any():
                ax.add_collection3d(Line3DCollection(v[e[bad]], colors="blue", linewidths=0.5))
        c, half = 0.5 * (v.min(0) + v.max(0)), 0.5 * (v.max(0) - v.min(0)).max()
        ax.set_xlim(c[0] - half, c[0] + half), ax.set_ylim(c[1] - half, c[1] + half)
        ax.set_zlim(c[2] - half, c[2] + half)
        ax.set_title(title + ("\n(red: s > 0.1, blue: s < -0.1)" if k == 2 else ""), fontsize=10)
        ax.set_axis_off()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
