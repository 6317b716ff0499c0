"""Field-estimation measures on a validation split, weight export and loading of trained priors.

Measures (λ units; masks exclude padding):
* distance: Recall(λ) = P(d̂ < λ | d < λ), FPR(λ) = P(d̂ < λ | d >= λ), RMSE over real vertices,
  RMSE-q95 = 95% quantile over patches of the per-patch RMSE.
* direction (near-feature vertices, d < 4): Recall(10°) = P(angle(r̂, r) < 10°), FPR(10°) =
  1 - Recall(10°) (the appendix's definition), RMSE = sqrt(mean |r̂ - r|^2), q95 = 95% quantile
  of the angle error in degrees.
* flip: IoU of {sigmoid(logit) > 0.5} with {s > α_s} over valid flips.
* snap-target error: median |d̂ r̂ - d r| (= |(v + d̂ r̂) - (v + d r)|) over vertices with d < 2.
* band head (priors trained with ``band_weight > 0``): recall and FPR of {p >= t} against
  {d <= 2} at the operating threshold t, the largest t whose recall reaches 0.95 (with its FPR),
  AUROC, and calibration: the expected calibration error over 10 equal-width probability bins
  and the reliability table (per bin: mean p, observed near fraction, vertex count).
"""
from __future__ import annotations

import hashlib
import json
import os

import jax
import numpy as np
from flax import serialization
from scipy.special import expit

from prs_jax.nn.registry import apply_model, device_batch, knn_k
from prs_jax.params import TRUNCATION
from prs_jax.priors.inference import average_rotated, rotate_patches, tta_rotations
from prs_jax.priors.weights import (
    apply_map,
    card_map,
    load_priors,  # noqa: F401 - re-exported for old callers
)
from prs_jax.train.config import TrainConfig
from prs_jax.train.data import ShardDataset, iterate_once
from prs_jax.train.trainer import Trainer


def predict_split(priors, dataset: ShardDataset, batch_size: int = 8, max_batches: int = 0,
                  calibrate: bool = True, tta: int = 1, tta_seed: int = 0):
    """Run each (model, params, config) over a split; yields (host batch, merged predictions).

    With ``calibrate`` the distances go through the card's ``distance_calibration`` (as
    :func:`prs_jax.priors.inference.predict_fields` does), so the measures are those of the
    distances the remeshing uses; ``calibrate=False`` gives the head's own. ``tta`` > 1 runs every
    patch also in ``tta - 1`` random rotations (:func:`tta_rotations`; positions and normals
    rotated about the seed vertex, which the k-NN graph, the mesh connectivity and the dihedral
    statistics do not see) and averages them (:func:`average_rotated`)."""
    cal = card_map(priors, "distance_calibration") if calibrate else None
    fns = [(jax.jit(lambda p, b, m=m, c=c: apply_model(m, p, c, b)), p, c) for m, p, c in priors]
    k = max((knn_k(c) or 0) for _, _, c in priors) or None
    rotations = tta_rotations(int(tta), tta_seed)
    for i, batch in enumerate(iterate_once(dataset, batch_size, knn_k=k)):
        if max_batches and i >= max_batches:
            break
        passes = []
        for j, rot in enumerate(rotations):
            rb = batch if j == 0 else rotate_patches(batch, rot)     # rotations[0] is the identity
            preds = {}
            for fn, p, c in fns:
                b = device_batch(c, rb)
                if "neighbors" in b and knn_k(c) is not None:
                    b["neighbors"] = b["neighbors"][..., : knn_k(c)]
                preds.update(jax.device_get(fn(p, b)))
            passes.append(preds)
        preds = passes[0] if len(passes) == 1 else average_rotated(passes, rotations)
        if cal is not None and "distance" in preds:
            preds["distance"] = apply_map(preds["distance"], cal).astype(np.float32)   # as predict_fields
        yield batch, preds


def field_measures(pairs, *, threshold: float = 1.0, angle_deg: float = 10.0, flip_threshold: float = 0.1,
                   band: float = 2.0, band_threshold: float = 0.5, band_recall_target: float = 0.95) -> dict:
    """Measures (module docstring) from an iterable of (host batch, predictions dict)."""
    acc = {k: [] for k in ("d", "dh", "near_dir", "ang", "sq", "snap", "far_active", "patch_rmse", "fl", "fp",
                           "bp", "bl")}
    for batch, pred in pairs:
        valid = batch["valid"][:, None] & batch["vertex_mask"]
        d = batch["distance"]
        if "distance" in pred:
            dh = pred["distance"]
            acc["d"].append(d[valid])
            acc["dh"].append(dh[valid])
            se = np.where(valid, (dh - d) ** 2, 0.0).sum(1) / np.maximum(valid.sum(1), 1)
            acc["patch_rmse"].append(np.sqrt(se[batch["valid"] & (valid.sum(1) > 0)]))
            acc["far_active"].append((dh < TRUNCATION)[valid & (d >= TRUNCATION)])
        if "direction" in pred:
            near = valid & (d < TRUNCATION)
            r, rh = batch["direction"], pred["direction"]
            cos = np.clip(np.sum(r * rh, -1), -1, 1)
            acc["ang"].append(np.degrees(np.arccos(cos))[near])
            acc["sq"].append(np.sum((r - rh) ** 2, -1)[near])
        if "distance" in pred and "direction" in pred:
            close = valid & (d < 2.0)
            err = np.linalg.norm(pred["distance"][..., None] * pred["direction"]
                                 - d[..., None] * batch["direction"], axis=-1)
            acc["snap"].append(err[close])
        if "band_logit" in pred:
            acc["bp"].append(expit(pred["band_logit"][valid].astype(np.float64)))
            acc["bl"].append(d[valid] <= band)
        if "flip_logits" in pred:
            m = batch["valid"][:, None] & batch["edge_mask"] & batch["improvement_mask"]
            acc["fl"].append((batch["improvement"] > flip_threshold)[m])
            acc["fp"].append((pred["flip_logits"] > 0)[m])
    cat = {k: np.concatenate(v) if v else np.zeros(0) for k, v in acc.items()}
    out = {}
    if len(cat["d"]):
        pos, hit = cat["d"] < threshold, cat["dh"] < threshold
        out.update(distance_recall=_frac(hit[pos]), distance_fpr=_frac(hit[~pos]),
                   distance_rmse=float(np.sqrt(np.mean((cat["d"] - cat["dh"]) ** 2))),
                   # the near-feature band the snap acts on (d <= 2λ): what the remeshing needs
                   band_recall=_frac((cat["dh"] <= band)[cat["d"] <= band]),
                   band_fpr=_frac((cat["dh"] <= band)[cat["d"] > band]),
                   distance_rmse_q95=float(np.quantile(cat["patch_rmse"], 0.95)) if len(cat["patch_rmse"]) else np.nan)
    if len(cat["ang"]):
        out.update(direction_recall=_frac(cat["ang"] < angle_deg),
                   # the appendix defines FPR(T) = 1 - Recall(T) for directions
                   direction_fpr=1.0 - _frac(cat["ang"] < angle_deg),
                   direction_rmse=float(np.sqrt(np.mean(cat["sq"]))) if len(cat["sq"]) else float("nan"),
                   direction_angle_q95=float(np.quantile(cat["ang"], 0.95)) if len(cat["ang"]) else float("nan"))
    if len(cat["snap"]):
        out["snap_target_error_median"] = float(np.median(cat["snap"]))
    if len(cat["bp"]):
        out.update(band_measures(cat["bp"], cat["bl"].astype(bool), threshold=band_threshold,
                                 recall_target=band_recall_target))
    if len(cat["fl"]):
        inter, union = np.sum(cat["fl"] & cat["fp"]), np.sum(cat["fl"] | cat["fp"])
        out["flip_iou"] = float(inter / union) if union else 1.0
    return out


def auroc(score, label) -> float:
    """P(score of a positive > score of a negative), ties counted half (rank statistic)."""
    score, label = np.asarray(score, np.float64), np.asarray(label, bool)
    order = np.argsort(score, kind="stable")
    ranks = np.empty(len(score))
    ranks[order] = np.arange(1, len(score) + 1)
    _, inv, counts = np.unique(score, return_inverse=True, return_counts=True)
    ranks = (np.bincount(inv, ranks) / counts)[inv]          # average rank over ties
    n1, n0 = label.sum(), (~label).sum()
    return float((ranks[label].sum() - n1 * (n1 + 1) / 2) / max(n1 * n0, 1))


def pav_blocks(y, w=None):
    """Weighted pooled adjacent violators: the least-squares non-decreasing fit of ``y`` (in
    order, weights ``w``, default 1) as ``(block values, block sizes)``; ``np.repeat`` of the two
    gives the fit per point."""
    vals, wts, sizes = [], [], []
    for v, k in zip(np.asarray(y, np.float64), np.ones(len(y)) if w is None else np.asarray(w, np.float64)):
        vals.append(float(v))
        wts.append(float(k))
        sizes.append(1)
        while len(vals) > 1 and vals[-2] > vals[-1]:
            k2 = wts[-2] + wts[-1]
            vals[-2] = (vals[-2] * wts[-2] + vals[-1] * wts[-1]) / k2
            wts[-2] = k2
            sizes[-2] += sizes[-1]
            vals.pop(), wts.pop(), sizes.pop()
    return np.asarray(vals), np.asarray(sizes, np.int64)


def reliability(prob, label, *, bins: int = 10):
    """Reliability table ``[[lo, hi, mean p, observed fraction, count], ...]`` over equal-width
    probability bins (empty bins left out) and the expected calibration error."""
    prob, label = np.asarray(prob, np.float64), np.asarray(label, bool)
    edges = np.linspace(0.0, 1.0, bins + 1)
    which = np.clip(np.digitize(prob, edges[1:-1]), 0, bins - 1)
    table, ece = [], 0.0
    for b in range(bins):
        sel = which == b
        if sel.any():
            mp, obs = float(prob[sel].mean()), float(label[sel].mean())
            ece += sel.mean() * abs(mp - obs)
            table.append([float(edges[b]), float(edges[b + 1]), mp, obs, int(sel.sum())])
    return table, float(ece)


def band_measures(prob, label, *, threshold: float = 0.5, recall_target: float = 0.95, bins: int = 10) -> dict:
    """Band-head measures (module docstring) of probabilities ``prob f[N]`` against ``label bool[N]``."""
    prob, label = np.asarray(prob, np.float64), np.asarray(label, bool)
    out = dict(band_head_recall=_frac((prob >= threshold)[label]), band_head_fpr=_frac((prob >= threshold)[~label]),
               band_head_threshold=float(threshold))
    if label.any() and (~label).any():
        out["band_head_auroc"] = auroc(prob, label)
        t = threshold_at_recall(prob, label, recall_target)
        out.update(band_head_threshold_at_target=t, band_head_fpr_at_target=_frac((prob >= t)[~label]),
                   band_head_recall_at_target=_frac((prob >= t)[label]))
    table, ece = reliability(prob, label, bins=bins)
    out.update(band_head_ece=float(ece), band_head_reliability=table)
    return out


def threshold_at_recall(prob, label, target: float = 0.95) -> float:
    """The largest threshold t whose recall ``P(prob >= t | label)`` reaches ``target``
    (``label`` must hold a positive)."""
    desc = np.sort(np.asarray(prob, np.float64)[np.asarray(label, bool)])[::-1]
    return float(desc[max(int(np.ceil(target * len(desc))) - 1, 0)])


def false_positive_shares(prob, distance, threshold: float, *, band: float = 2.0) -> tuple[float, float, float]:
    """Where the false positives of ``{prob >= threshold}`` against ``{distance <= band}`` lie:
    the shares of them at ``band < d <= band + 1``, ``band + 1 < d < ε`` (the truncation) and
    ``d >= ε`` (each 0 when there is no false positive)."""
    d = np.asarray(distance)
    fp = (np.asarray(prob) >= threshold) & (d > band)
    n = max(int(fp.sum()), 1)
    return (float((fp & (d <= band + 1)).sum() / n), float((fp & (d > band + 1) & (d < TRUNCATION)).sum() / n),
            float((fp & (d >= TRUNCATION)).sum() / n))


def _frac(x) -> float:
    return float(np.mean(x)) if len(x) else float("nan")


def _shape_rows(data_dirs, what: str):
    """The rows of the ``shapes.jsonl`` of shard folders (a folder, a list, or several joined by
    ``os.pathsep``); ``what`` names the measure that needs them, for the error."""
    folders = data_dirs.split(os.pathsep) if isinstance(data_dirs, str) else list(data_dirs)
    for d in folders:
        path = os.path.join(d, "shapes.jsonl")
        if not os.path.exists(path):
            raise FileNotFoundError(f"{path} is missing: {what} measures need the shapes.jsonl "
                                    "that `prs data make` writes")
        with open(path) as f:
            for line in f:
                if line.strip():
                    yield json.loads(line)


def shape_families(data_dirs) -> dict:
    """``shape_id -> family`` from the ``shapes.jsonl`` of shard folders; the family is the
    shape name before its ``_seed``."""
    return {int(r["seed"]): str(r["shape"]).rsplit("_", 1)[0] for r in _shape_rows(data_dirs, "per-family")}


# resolution groups when a folder holds many resolutions (data made with --resolution LO HI)
RESOLUTION_BINS = ((0, 80), (81, 112), (113, 160), (161, 10**6))


def shape_resolutions(data_dirs, *, max_exact: int = 6) -> dict:
    """``shape_id -> resolution group`` from the ``shapes.jsonl`` of shard folders: ``"R64"`` per
    exact resolution when the folders hold at most ``max_exact`` distinct ones (data made at
    fixed resolutions), else the :data:`RESOLUTION_BINS` they fall in (``"R81-112"``)."""
    rows = [r for r in _shape_rows(data_dirs, "per-resolution") if "resolution" in r]
    values = {int(r["resolution"]) for r in rows}

    def label(res: int) -> str:
        if len(values) <= max_exact:
            return f"R{res}"
        lo, hi = next(b for b in RESOLUTION_BINS if b[0] <= res <= b[1])
        if lo == 0:
            return f"R<={hi}"
        return f"R{lo}-{hi}" if hi < 10**6 else f"R>{lo - 1}"

    out: dict = {}
    for r in rows:
        seed, lab = int(r["seed"]), label(int(r["resolution"]))
        if out.setdefault(seed, lab) != lab:
            # patches name their shape by seed only, so they could not be told apart
            raise ValueError(f"shape {seed} is in these folders at two resolutions ({out[seed]}, {lab}); "
                             "score one folder per resolution (experiments/priors_by_resolution.py)")
    return out


def evaluate_by_family(priors, dataset: ShardDataset, families: dict, *, batch_size: int = 8,
                       max_batches: int = 0, calibrate: bool = True, tta: int = 1, **kw) -> dict:
    """:func:`evaluate` over the whole split (``"all"``) and per shape family (``families``:
    shape_id -> name, from :func:`shape_families`; unknown ids count as ``"?"``)."""
    pairs = list(predict_split(priors, dataset, batch_size, max_batches, calibrate=calibrate, tta=tta))
    fam = [np.array([families.get(int(s), "?") for s in b["shape_id"]]) for b, _ in pairs]
    out = {"all": field_measures(pairs, **kw)}
    for name in sorted(set(np.concatenate(fam)) if fam else ()):
        sub = [(dict(b, valid=b["valid"] & (f == name)), p) for (b, p), f in zip(pairs, fam) if (f == name).any()]
        out[name] = dict(field_measures(sub, **kw), patches=int(sum(int(b["valid"].sum()) for b, _ in sub)))
    return out


def evaluate(priors, dataset: ShardDataset, *, batch_size: int = 8, max_batches: int = 0, calibrate: bool = True,
             tta: int = 1, **kw) -> dict:
    """Field measures of one or more priors [(model, params, config)] on a split (predictions of
    separately trained distance and direction models are merged for the snap-target error;
    ``calibrate``: see :func:`predict_split`)."""
    return field_measures(predict_split(priors, dataset, batch_size, max_batches, calibrate=calibrate, tta=tta),
                          **kw)


# ----------------------------------------------------------------------------- export / load
def export_weights(workdir: str, out_path: str, *, use_best: bool = True, extra_card: dict | None = None) -> dict:
    """Write the params of a training run (msgpack via flax.serialization) and a JSON model card.

    Uses ``workdir/best_params.msgpack`` (best validation) when present and ``use_best``, else
    the latest checkpoint's params. Writes ``out_path`` and ``out_path + '.json'``; returns the card.
    """

    with open(os.path.join(workdir, "config.json")) as f:
        config = TrainConfig.from_dict(json.load(f))
    best = os.path.join(workdir, "best_params.msgpack")
    trainer = Trainer(config, workdir, print_fn=lambda *a, **k: None)
    if use_best and os.path.exists(best):
        with open(best, "rb") as f:
            blob = f.read()
        source = "best_validation"
    else:
        blob = serialization.to_bytes(jax.device_get(trainer.state["params"]))
        source = f"checkpoint_step_{trainer.step}"
    tmp = out_path + ".tmp"
    with open(tmp, "wb") as f:
        f.write(blob)
    os.replace(tmp, out_path)
    params = serialization.msgpack_restore(blob)
    card = {
        "format": "prs_jax.priors/1", "task": config.task, "config": config.to_dict(), "params_source": source,
        "steps": trainer.step, "train_seconds": trainer.train_seconds, "best_val_loss": trainer.best_val,
        "n_params": int(sum(np.size(x) for x in jax.tree_util.tree_leaves(params))),
        "units": "inputs and distances in units of the voxel size λ; distances truncated at 4λ",
        "jax_version": jax.__version__, "sha256": hashlib.sha256(blob).hexdigest(), **(extra_card or {}),
    }
    with open(out_path + ".json", "w") as f:
        json.dump(card, f, indent=1)
    return card
