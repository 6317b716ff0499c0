"""Beyond the paper: a second snap/flip pass and corner snaps, learned priors beside the oracle.

    .venv/bin/python experiments/second_pass.py --split val --shapes 4 --resolution 64 96

Rows: the default pipeline (one pass); ``passes=2`` (the priors rerun on pass 1's output);
for the oracle also ``snap_corners`` (GT corners) with one and two passes (the learned provider
reports no corners). Validation-split shapes by default, so that the choice of a default is not
made on the test split or the real meshes. Writes experiments/results/second_pass.md with the
command and commit; times are seconds per mesh on this machine.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from prs_jax.coarse import split_cases
from prs_jax.metrics import format_table, surface_measures
from prs_jax.priors import load_priors_dir
from prs_jax.priors.providers import LearnedProvider, OracleProvider
from prs_jax.remesh.pipeline import RemeshConfig, remesh
from prs_jax.results import write_markdown

MEASURES = ("FN_2l", "F_2l", "FN_inf", "F_inf")
KEYS = MEASURES + ("seconds",)
VARIANTS = {"learned": (("1 pass (default)", dict()), ("2 passes", dict(passes=2))),
            "oracle": (("1 pass (default)", dict()), ("2 passes", dict(passes=2)),
                       ("1 pass + corners", dict(snap_corners=True)),
                       ("2 passes + corners", dict(passes=2, snap_corners=True)))}


def measure_variants(split: str, n_shapes: int, resolutions, priors: str, variants, *, repeats: int = 1,
                     mc_row: bool = True, log=print):
    """Remesh ``n_shapes`` shapes of ``split`` at each resolution with every variant
    ``(provider, label, RemeshConfig overrides)`` (provider ``learned`` or ``oracle``) and score
    them. Each variant runs ``repeats`` times and the last run is timed (``repeats=2`` leaves the
    compilation out). Returns ``(rows, names)``: one row per shape and variant (``res``, ``shape``,
    ``method``, ``seconds``, ``resnapped``: vertices the re-snap moved in pass 1, the measures),
    with an ``MC33 input`` row per shape when ``mc_row``."""
    fields, flip = load_priors_dir(priors)
    rows, names = [], []
    for res in resolutions:
        for shape, c in split_cases(split, n_shapes, resolution=res):
            gt = (c.gt_verts, c.gt_faces, c.gt_feature_edges)
            names.append(f"{shape.name}@{res}")
            if mc_row:
                m0 = surface_measures(c.mc_verts, c.mc_faces, *gt, c.voxel_size, n_samples=100_000, seed=0)
                rows.append(dict(res=res, shape=shape.name, method="MC33 input", seconds=0.0, resnapped=0,
                                 **{k: float(m0.get(k, 0.0)) for k in MEASURES}))
            for pname, label, overrides in variants:
                cfg = RemeshConfig(voxel_size=c.voxel_size, **overrides)
                for _ in range(repeats):
                    prov = LearnedProvider(fields, flip) if pname == "learned" else OracleProvider(*gt)
                    t0 = time.perf_counter()
                    out = remesh(c.mc_verts, c.mc_faces, prov, cfg, log=lambda *a, **k: None)
                    sec = time.perf_counter() - t0
                m = surface_measures(out["verts"], out["faces"], *gt, c.voxel_size, n_samples=100_000, seed=0)
                moved = int(out["report"].get("resnap", {}).get("applied", 0))
                rows.append(dict(res=res, shape=shape.name, method=label, seconds=sec, resnapped=moved,
                                 **{k: float(m[k]) for k in MEASURES}))
                log(f"{shape.name:>18}@{res} {label:<42} " + " ".join(f"{k}={m[k]:.2f}" for k in MEASURES)
                    + f" re-snapped={moved} t={sec:.2f}s")
    return rows, names


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--split", default="val", choices=["val", "test"])
    ap.add_argument("--shapes", type=int, default=4)
    ap.add_argument("--resolution", type=int, nargs="+", default=[64, 96])
    ap.add_argument("--priors", default="default")
    ap.add_argument("--out", default="experiments/results/second_pass.md")
    args = ap.parse_args(argv)
    variants = [(p, f"{p}: {label}", ov) for p in VARIANTS for label, ov in VARIANTS[p]]
    rows, names = measure_variants(args.split, args.shapes, args.resolution, args.priors, variants,
                                   log=lambda msg: print(msg, flush=True))
    tables = []
    for res in args.resolution:
        sel = [r for r in rows if r["res"] == res]
        methods = list(dict.fromkeys(r["method"] for r in sel))
        means = [dict(method=m, **{k: float(np.mean([r[k] for r in sel if r["method"] == m])) for k in KEYS})
                 for m in methods]
        tables.append(f"### R = {res}\n\n" + format_table(means, [(k, "max") for k in KEYS[:4]] + [("seconds", None)]))
    print(write_markdown(args.out, "Second snap/flip pass and corner snaps",
                         f"{args.shapes} {args.split}-split shapes per resolution ({', '.join(names)}), MC33 input, "
                         f"priors {args.priors}; F in %, means over shapes; seconds per mesh (this machine, "
                         "2 CPU cores, shared with other jobs while it ran).",
                         "\n\n".join(tables), argv=argv))


if __name__ == "__main__":
    main()
