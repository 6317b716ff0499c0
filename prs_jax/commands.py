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


def register(sub) -> None:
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
