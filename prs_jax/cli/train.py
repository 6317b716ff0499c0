"""`prs train` and `prs eval-priors`."""

from __future__ import annotations

import json
import os

from prs_jax.cli.common import _load_config
from prs_jax.cli.errors import CLIError


def _cmd_train(args) -> int:
    from prs_jax.train.trainer import Trainer

    cfg = _load_config(args.config, os.pathsep.join(args.data) if args.data else None)
    if args.steps:
        cfg = cfg.replace(num_steps=args.steps)
    if args.init:
        from prs_jax.priors import PriorsError, load_prior_file

        try:
            load_prior_file(args.init)  # one-line error for a missing or corrupt file, before any work
        except PriorsError as exc:
            raise CLIError(str(exc)) from None
        cfg = cfg.replace(init_from=str(args.init))
    if not cfg.data_dir:
        raise CLIError("no data folder: pass --data DIR")
    trainer = Trainer(cfg, args.workdir)
    if trainer.step:
        print(f"train: resuming {args.workdir} at step {trainer.step}", flush=True)
    res = trainer.train()
    print(f"train: stopped at step {res['step']} (early stop: {res['stopped_early']}), "
          f"best val loss {res['best_val']:.4f}")
    if args.export:
        from prs_jax.train.evaluate import export_weights

        card = export_weights(args.workdir, args.export)
        print(f"train: exported {card['n_params']} parameters to {args.export}")
    return 0


def _cmd_eval_priors(args) -> int:
    from prs_jax.train.data import ShardDataset
    from prs_jax.train.evaluate import evaluate, load_priors

    if args.by_family and args.by_resolution:
        raise CLIError("choose one of --by-family and --by-resolution")
    if args.tta < 1:
        raise CLIError(f"--tta must be at least 1 (1 = no augmentation), not {args.tta}")
    priors = []
    for p in args.priors:
        try:
            priors.append(load_priors(p))
        except (OSError, ValueError, KeyError) as exc:
            raise CLIError(f"cannot load priors {p}: {str(exc).splitlines()[0]}") from None
    data = os.pathsep.join(args.data)
    # a band head is scored at its card's operating threshold (0.5 without one)
    from prs_jax.priors.weights import card_band_threshold

    band_threshold = card_band_threshold(priors)
    try:
        ds = ShardDataset(data, split="all")
        if args.by_family or args.by_resolution:
            from prs_jax.train.evaluate import evaluate_by_family, shape_families, shape_resolutions

            try:
                groups = shape_families(data) if args.by_family else shape_resolutions(data)
            except ValueError as exc:
                raise CLIError(str(exc)) from None
            res = evaluate_by_family(priors, ds, groups, max_batches=args.max_batches,
                                     band_threshold=band_threshold, calibrate=not args.raw_distance,
                                     tta=args.tta)
        else:
            res = evaluate(priors, ds, max_batches=args.max_batches, band_threshold=band_threshold,
                           calibrate=not args.raw_distance, tta=args.tta)
    except FileNotFoundError as exc:
        raise CLIError(str(exc)) from None
    print(json.dumps(res, indent=2, default=float))
    return 0


def register(sub) -> None:
    t = sub.add_parser("train", help="train a prior from a config (resumes from checkpoints)")
    t.add_argument("--config", required=True,
                   help="config file or module, optionally :function (default get_config)")
    t.add_argument("--data", nargs="+",
                   help="shard folder(s) (overrides the config's data_dir; several are trained on together)")
    t.add_argument("--init", help="fine-tune: start from this exported prior (.msgpack with its .json card; "
                                  "task and model must match the config, which may add dihedral_stats)")
    t.add_argument("--workdir", required=True, help="run folder: checkpoints, metrics, config")
    t.add_argument("--steps", type=int, default=0, help="override the number of steps")
    t.add_argument("--export", help="write the trained weights (msgpack + model card) here")
    t.set_defaults(func=_cmd_train)
    e = sub.add_parser("eval-priors", help="field-estimation measures of priors on a dataset")
    e.add_argument("--data", required=True, nargs="+", help="shard folder(s)")
    e.add_argument("--priors", nargs="+", required=True, help="exported weights (.msgpack)")
    e.add_argument("--by-family", action="store_true",
                   help="also report every measure per shape family (from the folders' shapes.jsonl)")
    e.add_argument("--by-resolution", action="store_true",
                   help="also report every measure per resolution (R64, ...; bins such as R81-112 "
                        "when the folders hold many resolutions)")
    e.add_argument("--max-batches", type=int, default=0)
    e.add_argument("--raw-distance", action="store_true",
                   help="score the distance head's own d̂, not d̂ through the card's distance_calibration "
                        "(the distances the remeshing uses)")
    e.add_argument("--tta", type=int, default=1, metavar="N",
                   help="test-time augmentation: every patch also in N-1 random rotations (seed 0), "
                        "distances and band probabilities averaged, directions rotated back and averaged")
    e.set_defaults(func=_cmd_eval_priors)
