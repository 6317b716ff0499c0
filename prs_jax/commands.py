"""Subcommands of ``prs`` beyond ``info`` (registered into :mod:`prs_jax.cli`)."""

from __future__ import annotations

import json
import sys

from prs_jax import cli


def _cmd_data_make(args) -> int:
    from prs_jax.patches.dataset import DataConfig, make_dataset

    if args.patch_size not in (500, 2000):
        raise cli.CLIError(f"--patch-size must be 500 or 2000, not {args.patch_size}")
    if args.shapes <= 0:
        raise cli.CLIError("--shapes must be positive")
    cfg = DataConfig(patch_size=args.patch_size, stages=args.stages,
                     resolution_range=(args.resolution[0], args.resolution[-1]))
    res = make_dataset(args.out, split=args.split, n_shapes=args.shapes, config=cfg,
                       start=args.start, workers=args.workers)
    print(f"data: made {res['made']} shapes ({res['patches']} patches), skipped {res['skipped']}"
          f" already done, {res['failed']} failed, {res['seconds']:.0f} s")
    return 0 if res["made"] + res["skipped"] > 0 else 1


def _cmd_data_show(args) -> int:
    from prs_jax.patches.dataset import save_patch_figure, summarize_dataset

    s = summarize_dataset(args.data)
    print(json.dumps(s, indent=2))
    if args.figure:
        save_patch_figure(args.data, args.figure, index=args.index)
        print(f"wrote {args.figure}")
    return 0


def _load_config(spec: str, data_dir: str | None):
    """``path/to/config.py`` or ``module.path``, optionally ``:function`` (default get_config)."""
    import importlib
    import importlib.util
    from pathlib import Path

    target, _, fn = spec.partition(":")
    fn = fn or "get_config"
    if target.endswith(".py"):
        path = Path(target)
        if not path.exists():
            raise cli.CLIError(f"config file {path} does not exist")
        mod_spec = importlib.util.spec_from_file_location(path.stem, path)
        module = importlib.util.module_from_spec(mod_spec)
        mod_spec.loader.exec_module(module)
    else:
        try:
            module = importlib.import_module(target)
        except ModuleNotFoundError as exc:
            raise cli.CLIError(f"cannot import config module {target!r}: {exc}") from None
    if not hasattr(module, fn):
        raise cli.CLIError(f"config {target} has no function {fn}()")
    return getattr(module, fn)(data_dir=data_dir or "")


def _cmd_train(args) -> int:
    from prs_jax.train.trainer import Trainer

    cfg = _load_config(args.config, args.data)
    if args.steps:
        cfg = cfg.replace(num_steps=args.steps)
    if not cfg.data_dir:
        raise cli.CLIError("no data folder: pass --data DIR")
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

    priors = []
    for p in args.priors:
        try:
            priors.append(load_priors(p))
        except (OSError, ValueError, KeyError) as exc:
            raise cli.CLIError(f"cannot load priors {p}: {str(exc).splitlines()[0]}") from None
    ds = ShardDataset(args.data, split="all")
    res = evaluate(priors, ds, max_batches=args.max_batches)
    print(json.dumps(res, indent=2, default=float))
    return 0


def register(sub) -> None:
    t = sub.add_parser("train", help="train a prior from a config (resumes from checkpoints)")
    t.add_argument("--config", required=True,
                   help="config file or module, optionally :function (default get_config)")
    t.add_argument("--data", help="shard folder (overrides the config's data_dir)")
    t.add_argument("--workdir", required=True, help="run folder: checkpoints, metrics, config")
    t.add_argument("--steps", type=int, default=0, help="override the number of steps")
    t.add_argument("--export", help="write the trained weights (msgpack + model card) here")
    t.set_defaults(func=_cmd_train)
    e = sub.add_parser("eval-priors", help="field-estimation measures of priors on a dataset")
    e.add_argument("--data", required=True, help="shard folder")
    e.add_argument("--priors", nargs="+", required=True, help="exported weights (.msgpack)")
    e.add_argument("--max-batches", type=int, default=0)
    e.set_defaults(func=_cmd_eval_priors)

    p = sub.add_parser("data", help="make or inspect training datasets")
    dsub = p.add_subparsers(dest="data_command", metavar="ACTION")
    dsub.required = True
    m = dsub.add_parser("make", help="generate shapes, coarse meshes, fields and patch shards")
    m.add_argument("--split", choices=["train", "val", "test"], required=True)
    m.add_argument("--shapes", type=int, required=True, help="number of shapes")
    m.add_argument("--out", required=True, help="output folder (resumable)")
    m.add_argument("--start", type=int, default=0, help="index of the first shape (default 0)")
    m.add_argument("--seed", type=int, default=None,
                   help="ignored: shapes are seeded by split and index (split_seed)")
    m.add_argument("--patch-size", type=int, default=500, help="n_v: 500 or 2000")
    m.add_argument("--stages", choices=["raw", "snapped", "both"], default="raw",
                   help="raw coarse meshes, GT-snapped meshes (flip training) or both")
    m.add_argument("--resolution", type=int, nargs="+", default=[80, 128],
                   help="voxels along the longest side: one value or a range LO HI (default 80 128)")
    m.add_argument("--workers", type=int, default=1)
    m.set_defaults(func=_cmd_data_make)
    s = dsub.add_parser("show", help="summarise a dataset, optionally draw a patch")
    s.add_argument("data")
    s.add_argument("--figure", help="write a PNG of one patch coloured by each field")
    s.add_argument("--index", type=int, default=0)
    s.set_defaults(func=_cmd_data_show)


cli._EXTRA_COMMANDS.append(register)
