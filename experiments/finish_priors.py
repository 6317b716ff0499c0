"""Export the trained priors into prs_jax/weights with complete model cards.

    .venv/bin/python experiments/finish_priors.py --fields-run runs/fields --flip-run runs/flip \
        --fields-val data/fields_val --flip-data data/flip_train

Each card gets: the data it was trained on (shapes, patches, settings from the shard folder),
the config, steps, wall time on this machine, and the validation measures of the appendix
(distance Recall/FPR at λ and 2λ, RMSE, q95; direction Recall(10°), RMSE, q95; snap-target
error; flip IoU; with a band head, its recall/FPR at the operating threshold, AUROC and
calibration).
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from prs_jax.results import git_commit
from prs_jax.train.data import ShardDataset
from prs_jax.train.evaluate import evaluate, export_weights, field_measures, load_priors, predict_split


def data_summary(folder) -> dict:
    """Shapes, patches and settings of a shard folder, or of several joined by ``os.pathsep``
    (then ``parts`` lists each; ``settings`` are the first folder's, which inference reads:
    patch size, radius and ε must agree between them)."""
    folders = [Path(f) for f in str(folder).split(os.pathsep) if f]
    parts = []
    for f in folders:
        rows = [json.loads(x) for x in open(f / "shapes.jsonl")]
        cfg = json.loads((f / "config.json").read_text())
        parts.append(dict(folder=str(f), shapes=len(rows), patches=sum(r["patches"] for r in rows),
                          settings=cfg, generator="prs_jax.shapes.generate_shape (procedural CAD)"))
    if len(parts) == 1:
        return parts[0]
    for key in ("patch_size", "patch_radius", "epsilon"):
        if len({p["settings"].get(key) for p in parts}) > 1:
            raise ValueError(f"the data folders disagree on {key}; inference could not match them all")
    return dict(folder=os.pathsep.join(p["folder"] for p in parts), shapes=sum(p["shapes"] for p in parts),
                patches=sum(p["patches"] for p in parts), settings=parts[0]["settings"], parts=parts)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fields-run", default="runs/fields")
    ap.add_argument("--flip-run", default="runs/flip")
    ap.add_argument("--fields-data", default="data/fields_train",
                    help="the fields run's shard folder(s); several joined by ':' (os.pathsep)")
    ap.add_argument("--fields-val", default="data/fields_val")
    ap.add_argument("--flip-data", default="data/flip_train")
    ap.add_argument("--out", default="prs_jax/weights")
    ap.add_argument("--skip-flip", action="store_true",
                    help="export the fields prior only (the flip prior was not retrained)")
    ap.add_argument("--skip-fields", action="store_true",
                    help="export the flip prior only (the fields prior was not retrained)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    commit = git_commit()
    if not args.skip_fields:
        export_fields(args, out, commit)
    if not args.skip_flip:
        export_flip(args, out, commit)


def export_fields(args, out: Path, commit: str) -> None:
    # a fine-tune: the card says what it started from (that prior's data and budget), read before
    # the export, which may overwrite that very card
    run_cfg = json.loads((Path(args.fields_run) / "config.json").read_text())
    init = run_cfg.get("init_from")
    base = None
    if init and Path(str(init) + ".json").is_file():
        base = json.loads(Path(str(init) + ".json").read_text())
        base = dict({k: base.get(k) for k in ("steps", "train_seconds", "best_val_loss", "data", "commit",
                                              "band_threshold")}, path=str(init))
    # fields prior: measured on the separate validation split (val seeds, never trained on)
    card = export_weights(args.fields_run, str(out / "fields.msgpack"), extra_card=dict(
        data=data_summary(args.fields_data), validation_data=data_summary(args.fields_val),
        commit=commit))
    if base is not None:
        card["fine_tuned_from"] = base
    prior = load_priors(str(out / "fields.msgpack"))
    band = {}
    if prior[2].band_weight > 0:
        # the band head's operating threshold: the largest one whose recall reaches 0.95 on the
        # training folders' own held-out shapes (never the validation folder it is scored on)
        cfg = prior[2]
        held = ShardDataset(args.fields_data, split="val", val_fraction=cfg.val_fraction, seed=cfg.seed)
        tuned = field_measures(predict_split([prior], held))
        card["band_threshold"] = band["band_threshold"] = float(tuned["band_head_threshold_at_target"])
        card["band_threshold_source"] = (f"recall 0.95 on {len(held)} held-out patches of the training folders "
                                         f"(FPR there {tuned['band_head_fpr_at_target']:.3f})")
    val = ShardDataset(args.fields_val, split="all")
    pairs = list(predict_split([prior], val))
    card["validation"] = dict(at_lambda=field_measures(pairs, threshold=1.0, **band),
                              at_2lambda=field_measures(pairs, threshold=2.0, **band),
                              patches=len(val))
    (out / "fields.msgpack.json").write_text(json.dumps(card, indent=1, default=float))
    print(json.dumps(card["validation"], indent=1, default=float))


def export_flip(args, out: Path, commit: str) -> None:
    # flip prior: held-out shapes of its own folder (GT-snapped meshes, stage 1)
    card = export_weights(args.flip_run, str(out / "flip.msgpack"), extra_card=dict(
        data=data_summary(args.flip_data), commit=commit))
    cfg = json.loads((Path(args.flip_run) / "config.json").read_text())
    prior = load_priors(str(out / "flip.msgpack"))
    held = ShardDataset(args.flip_data, split="val", val_fraction=cfg["val_fraction"],
                        seed=cfg["seed"])
    card["validation"] = dict(evaluate([prior], held), patches=len(held),
                              note="held-out shapes of the flip data folder (split by shape id)")
    (out / "flip.msgpack.json").write_text(json.dumps(card, indent=1, default=float))
    print(json.dumps(card["validation"], indent=1, default=float))


if __name__ == "__main__":
    main()
