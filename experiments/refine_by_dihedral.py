"""Where the snap-target refinement fails, by the dihedral angle of the nearest true feature.

    .venv/bin/python experiments/refine_by_dihedral.py --gt ../shared/data/abc/*.stl \
        --resolution 64 --out experiments/results/refine_by_dihedral_real64.md
    .venv/bin/python experiments/refine_by_dihedral.py --families shell faceted blade rounded \
        --per-family 3 --resolution 64 --out experiments/results/refine_by_dihedral_val64.md

A diagnostic: by default the near-feature band is the ground truth's (``d <= 2λ``), so only
the refinement is measured (``BandOracleProvider``: ``refine_snap_targets`` with the providers'
settings); ``--band learned`` fits the shipped priors' band instead, as PRS runs it (the "in the
band" column then says how much of the true band it covers). ``--variant`` compares refinement
settings (``RefineConfig`` fields, ``'key=value,...'``) on the same inputs; tune them on
validation shapes only. Inputs
are built as ``prs bench`` builds them (``--gt``: files or ``test:I`` / ``val:I`` /
``val:FAMILY:I``, seed-0 rotation, MC33, no collapse); ``--families F --per-family N`` is short
for ``--gt val:F:0-(N-1)``. For each mesh and each class of the nearest GT
feature's dihedral angle (the angle between its two faces' normals), the table gives the near
vertices, the share with a target within 0.05λ of the truth (good), more than 0.5λ off (bad:
a snap there moves the vertex the wrong way) and with none (missed), and the median error of
the targets along the feature's bisector (the unit sum of its faces' normals; positive: the
target lies beyond the true edge, in the air). The last columns split the near vertices by
whether their feature has a smooth side narrower than a voxel (a facet, which marching cubes
cannot show): the shares among the others say what the refinement does where the feature is
visible.
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np
from scipy.spatial import cKDTree

from prs_jax.fields import ground_truth_snap, snap_targets
from prs_jax.metrics.features import feature_dihedral, feature_side_width
from prs_jax.priors.providers import BandOracleProvider
from prs_jax.priors.refine import RefineConfig
from prs_jax.results import write_markdown

CLASSES = [(30, 40), (40, 60), (60, 80), (80, 100), (100, 180)]


def parse_variant(spec: str) -> tuple[str, RefineConfig]:
    """``'default'`` or ``'key=value,key=value'`` (RefineConfig fields; ``none`` switches a rule off)."""
    if spec == "default":
        return spec, RefineConfig()
    kw = {}
    for item in spec.split(","):
        k, _, val = item.partition("=")
        if k.strip() not in {f.name for f in dataclasses.fields(RefineConfig)}:
            raise SystemExit(f"unknown refinement setting {k!r} in {spec!r}; known: "
                             f"{', '.join(f.name for f in dataclasses.fields(RefineConfig))}")
        val = val.strip().lower()
        kw[k.strip()] = {"none": None, "true": True, "false": False}.get(val) if val in ("none", "true", "false") \
            else float(val)
    return spec, RefineConfig(**kw)


def measure(name, mc_verts, mc_faces, gt_verts, gt_faces, gt_feature_edges, lam, learned=None,
            variants=(("default", RefineConfig()),)) -> list[dict]:
    _, near, truth, seg = ground_truth_snap(mc_verts, gt_verts, gt_feature_edges, lam)
    # the dihedral of the feature edge nearest each truth point (segments sampled at 11 points)
    ang, bis = feature_dihedral(gt_verts, gt_faces, gt_feature_edges)
    ts = np.linspace(0.0, 1.0, 11)
    pts = np.concatenate([seg[:, 0] * (1 - t) + seg[:, 1] * t for t in ts])
    si = cKDTree(pts).query(truth)[1] % len(seg)
    vang = ang[si]
    # features with a side narrower than a voxel: a facet marching cubes cannot show
    width = feature_side_width(gt_verts, gt_faces, gt_feature_edges)
    narrow = np.fmin(width[:, 0], width[:, 1])[si] < lam
    rows = []
    for vname, refine in variants:
        if learned is None:
            # the refinement as PRS-oracle-band runs it: the GT band
            provider = BandOracleProvider(gt_verts, gt_faces, gt_feature_edges, refine=refine)
            fields = provider.fields(mc_verts, mc_faces, lam)
            in_band = near
        else:
            # the learned band and its refined targets, as PRS runs them
            learned.refine = refine
            fields = learned.fields(mc_verts, mc_faces, lam)
            in_band = np.asarray(fields.stats["near"], bool)
        ok = np.asarray(fields.refined, bool)
        tg = snap_targets(mc_verts, fields.distance, fields.direction, lam)
        err = np.linalg.norm(tg - truth, axis=1) / lam
        # the target's error along the feature's bisector (λ; positive: beyond the true edge,
        # into the air, for a convex and a concave edge alike)
        along = np.einsum("ij,ij->i", tg - truth, bis[si]) / lam
        good, bad, miss = near & ok & (err <= 0.05), near & ok & (err > 0.5), near & ~ok
        # targets given to vertices the ground truth calls far (moves off the features)
        far_moved = ~near & ok
        for lo, hi in [(0, 180)] + CLASSES:
            k = near & (vang >= lo) & (vang < hi)
            if k.any():
                rows.append(dict(mesh=name, variant=vname, cls="all" if (lo, hi) == (0, 180) else f"{lo}-{hi}°",
                                 near=int(k.sum()), n_good=int(good[k].sum()), n_bad=int(bad[k].sum()),
                                 good=float(good[k].mean()), bad=float(bad[k].mean()),
                                 n_narrow=int(narrow[k].sum()), n_good_wide=int((good & ~narrow)[k].sum()),
                                 n_bad_wide=int((bad & ~narrow)[k].sum()),
                                 miss=float(miss[k].mean()), recall=float(in_band[k].mean()),
                                 far_moved=int(far_moved.sum()),
                                 bisector=float(np.median(along[k & ok])) if (k & ok).any() else np.nan))
    return rows


def _share(row, key) -> str:
    """``row[key]`` as a share of the near vertices whose feature's sides are at least 1λ wide."""
    wide = row["near"] - row["n_narrow"]
    return f"{row[key] / wide:.3f}" if wide else "-"


def pooled(rows) -> list[dict]:
    """Per variant and class, the shares over all meshes (weighted by near vertices)."""
    out = {}
    order = ["all"] + [f"{lo}-{hi}°" for lo, hi in CLASSES]
    for r in sorted(rows, key=lambda r: order.index(r["cls"])):
        o = out.setdefault((r["variant"], r["cls"]), dict(variant=r["variant"], cls=r["cls"], near=0,
                                                           n_good=0, n_bad=0, n_narrow=0, n_good_wide=0,
                                                           n_bad_wide=0))
        for k in ("near", "n_good", "n_bad", "n_narrow", "n_good_wide", "n_bad_wide"):
            o[k] += r[k]
    variants = list(dict.fromkeys(r["variant"] for r in rows))
    return sorted(out.values(), key=lambda o: (variants.index(o["variant"]), order.index(o["cls"])))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gt", nargs="*", default=[], help="mesh files or test:I / val:I, as prs bench takes")
    ap.add_argument("--families", nargs="*", default=[], help="generated shapes of these families (val seeds)")
    ap.add_argument("--per-family", type=int, default=2)
    ap.add_argument("--resolution", type=int, default=64)
    ap.add_argument("--band", choices=["gt", "learned"], default="gt",
                    help="whose near-feature band the refinement fits: the ground truth's (what the "
                         "refinement can do) or the shipped priors' (what PRS does)")
    ap.add_argument("--variant", nargs="+", default=["default"],
                    help="refinement settings to compare: 'default' or 'key=value,...' over RefineConfig "
                         "(e.g. 'side_width=3' or 'small_radius=none')")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    variants = [parse_variant(v) for v in args.variant]
    if not args.gt and not args.families:
        raise SystemExit("give --gt FILES or --families NAMES")
    rows = []
    from prs_jax.bench import _prepare_case, parse_gt_specs

    learned = None
    if args.band == "learned":
        from prs_jax.priors import load_priors_dir
        from prs_jax.priors.providers import LearnedProvider
        from prs_jax.remesh.config import RemeshConfig

        learned = LearnedProvider(*load_priors_dir()).for_config(RemeshConfig())

    specs = parse_gt_specs(list(args.gt) + [f"val:{fam}:0-{args.per_family - 1}" for fam in args.families])
    for spec in specs:
        c = _prepare_case(spec, args.resolution, 0)
        rows += measure(c["name"], c["mc_verts"], c["mc_faces"], c["gt_verts"], c["gt_faces"],
                        c["gt_feature_edges"], c["lam"], learned, variants)
        print(rows[-1]["mesh"], flush=True)
    lines = ["Pooled over the meshes:", "", "| variant | dihedral | near vertices | good (≤ 0.05λ) | bad (> 0.5λ) "
             "| at a side under 1λ | good, sides ≥ 1λ | bad, sides ≥ 1λ |",
             "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
    lines += [f"| {p['variant']} | {p['cls']} | {p['near']} | {p['n_good'] / p['near']:.3f} | "
              f"{p['n_bad'] / p['near']:.3f} | {p['n_narrow'] / p['near']:.3f} | {_share(p, 'n_good_wide')} "
              f"| {_share(p, 'n_bad_wide')} |" for p in pooled(rows)]
    lines += ["", "Per mesh:", "",
              "| mesh | variant | dihedral | near vertices | in the band | good (≤ 0.05λ) | bad (> 0.5λ) | missed "
              "| median error along the bisector (λ) | far vertices given targets | at a side under 1λ "
              "| good, sides ≥ 1λ |",
             "| --- | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    lines += [f"| {r['mesh']} | {r['variant']} | {r['cls']} | {r['near']} | {r['recall']:.3f} | {r['good']:.3f} "
              f"| {r['bad']:.3f} | {r['miss']:.3f} | {r['bisector']:+.2f} | {r['far_moved']} "
              f"| {r['n_narrow'] / r['near']:.3f} | {_share(r, 'n_good_wide')} |" for r in rows]
    band = ("ground-truth band d <= 2λ" if args.band == "gt"
            else "the shipped priors' band and refined targets (as PRS runs them)")
    text = write_markdown(args.out, f"Refinement quality by feature dihedral ({args.band} band)",
                          f"MC33 at {args.resolution} voxels, no collapse, {band}, the "
                          "providers' refinement settings; near vertices: ground truth d <= 2λ; "
                          "in the band: the share of them the band fitted; shares of the near vertices of each class; "
                          "bisector error positive: targets beyond the true edge, in the air; at a side under 1λ: "
                          "the nearest feature has a smooth side narrower than a voxel (a facet, "
                          "prs_jax.metrics.features.feature_side_width); good / bad, sides ≥ 1λ: the shares among "
                          "the other near vertices.",
                          "\n".join(lines), argv=argv)
    print(text)


if __name__ == "__main__":
    main()
