"""Export the trained priors into prs_jax/weights with complete model cards.

    .venv/bin/python experiments/finish_priors.py --fields-run runs/fields --flip-run runs/flip \
        --fields-val data/fields_val --flip-data data/flip_train

Each card gets: the data it was trained on (shapes, patches, settings from the shard folder),
the config, steps, wall time on this machine, and the validation measures of the appendix
(distance Recall/FPR at λ and 2λ, RMSE, q95; direction Recall(10°), RMSE, q95; snap-target
error; flip IoU).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from prs_jax.results import git_commit
from prs_jax.train.data import ShardDataset
from prs_jax.train.evaluate import evaluate, export_weights, field_measures, load_priors, predict_split


def data_summary(folder) -> dict:
    folder = Path(folder)
    rows = [json.loads(x) for x in open(folder / "shapes.jsonl")]
    cfg = json.loads((folder / "config.json").read_text())
    return dict(folder=str(folder), shapes=len(rows), patches=sum(r["patches"] for r in rows),
                settings=cfg, generator="prs_jax.shapes.generate_shape (procedural CAD, train split)")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fields-run", default="runs/fields")
    ap.add_argument("--flip-run", default="runs/flip")
    ap.add_argument("--fields-data", default="data/fields_train")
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
    # fields prior: measured on the separate validation split (val seeds, never trained on)
    card = export_weights(args.fields_run, str(out / "fields.msgpack"), extra_card=dict(
        data=data_summary(args.fields_data), validation_data=data_summary(args.fields_val),
        commit=commit))
    prior = load_priors(str(out / "fields.msgpack"))
    val = ShardDataset(args.fields_val, split="all")
    pairs = list(predict_split([prior], val))
    card["validation"] = dict(at_lambda=field_measures(pairs, threshold=1.0),
                              at_2lambda=field_measures(pairs, threshold=2.0),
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
