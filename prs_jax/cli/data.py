"""`prs data make` / `prs data show`: training datasets."""

from __future__ import annotations

import json

from prs_jax.cli.errors import CLIError


def _cmd_data_make(args) -> int:
    from prs_jax.patches.dataset import DataConfig, make_dataset

    if args.patch_size not in (500, 2000):
        raise CLIError(f"--patch-size must be 500 or 2000, not {args.patch_size}")
    if args.shapes <= 0:
        raise CLIError("--shapes must be positive")
    if not 0 <= args.seed <= 9:
        raise CLIError(f"--seed must be in 0..9, not {args.seed}")
    if args.max_patches <= 0:
        raise CLIError(f"--max-patches must be positive, not {args.max_patches}")
    if args.collapse is not None and not 0.0 < args.collapse <= 1.0:
        raise CLIError(f"--collapse must be a fraction in (0, 1], not {args.collapse}")
    lo, hi = args.resolution[0], args.resolution[-1]
    if len(args.resolution) > 2 or not 8 <= lo <= hi:
        raise CLIError("--resolution takes one value or LO HI with 8 <= LO <= HI")
    try:
        cfg = DataConfig(patch_size=args.patch_size, stages=args.stages, seed=args.seed,
                         resolution_range=(lo, hi), collapse_fraction=args.collapse,
                         max_seeds=args.max_patches, families=args.families, labels=args.labels)
    except ValueError as err:   # --families (checked by DataConfig, before anything is written)
        raise CLIError(str(err)) from None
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
    m.add_argument("--seed", type=int, default=0,
                   help="dataset seed 0..9: shape i is split_seed(split, seed*10^6 + i), so "
                        "different seeds give disjoint shapes (default 0)")
    m.add_argument("--patch-size", type=int, default=500, help="n_v: 500 or 2000")
    m.add_argument("--stages", choices=["raw", "snapped", "both"], default="raw",
                   help="raw coarse meshes, GT-snapped meshes (flip training) or both")
    m.add_argument("--resolution", type=int, nargs="+", default=[80, 128],
                   help="voxels along the longest side: one value or a range LO HI (default 80 128)")
    m.add_argument("--collapse", type=float, default=None,
                   help="keep this fraction of the MC faces by the paper's short-edge collapse "
                        "(the paper: 0.33, `prs remesh --uniform-collapse`; default: none, the shipped priors' data)")
    m.add_argument("--max-patches", type=int, default=1000,
                   help="patches per shape at most (a random, spatially spread subset of the "
                        "Poisson-disk seeds; fewer patches from more shapes buy variety)")
    m.add_argument("--families", default="v1",
                   help="shape families: v1 (the original 13), all (adds thin shells, filleted "
                        "blocks, knurls, near-threshold facets, blades), extra (only those five), "
                        "or family names joined by commas (e.g. shell,knurl)")
    m.add_argument("--labels", choices=["all", "fields"], default="all",
                   help="labels to compute: all, or fields (distance and direction only, for a "
                        "fields prior: about 2.5x faster, no surface improvement, so the flip "
                        "prior cannot train on it)")
    m.add_argument("--workers", type=int, default=1)
    m.set_defaults(func=_cmd_data_make)
    s = dsub.add_parser("show", help="summarise a dataset, optionally draw a patch")
    s.add_argument("data")
    s.add_argument("--figure", help="write a PNG of one patch coloured by each field")
    s.add_argument("--index", type=int, default=0)
    s.set_defaults(func=_cmd_data_show)
