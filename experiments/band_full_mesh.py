"""The near-feature band the remeshing uses, measured on full validation meshes: the band head's
probability fused over the overlapping patches of a whole mesh (``predict_fields``, exactly what
``prs remesh`` thresholds), against the true distance to the nearest feature.

    .venv/bin/python experiments/band_full_mesh.py --resolutions 64 96 128 \
        [--v1 16] [--extra 12] [--priors default] [--out experiments/results/band_full_mesh.md]

The shapes are those of the fixed-resolution validation folders (``prs data make --split val
--shapes 16 --families v1`` and ``--shapes 12 --families extra``: shape ``i`` is
``generate_shape(split_seed("val", i))`` of those families, rotated with its seed), but scored
once per vertex of the uncollapsed MC33 mesh instead of once per vertex per patch. The patch-level
table (``priors_by_resolution*.md``, ``band_errors.md``) counts a vertex in every patch that holds
it, its border vertices included, where the network sees half a neighbourhood; the fusion weights
patch centres (σ = 1 + (ρ/R)²), so the two differ where the patch borders are wrong.

Per resolution and group (original / newer families) and per family: at the card's band threshold
(the remeshing's decision) recall and FPR; threshold-free, the FPR where recall is 0.95 (the
the band target: FPR ≤ 0.03 there); the share of the false positives at 2-3λ, 3-4λ and ≥ 4λ.
"""
from __future__ import annotations

import argparse

import numpy as np

from prs_jax.coarse import split_cases
from prs_jax.fields import distance_direction_to_feature, feature_segments
from prs_jax.priors import load_priors_dir
from prs_jax.priors.inference import predict_fields
from prs_jax.priors.weights import card_band_threshold
from prs_jax.progress import Progress
from prs_jax.results import write_markdown
from prs_jax.shapes import EXTRA_FAMILIES, FAMILIES
from prs_jax.train.evaluate import band_measures, false_positive_shares

BAND = 2.0
GROUPS = {"v1": FAMILIES, "extra": EXTRA_FAMILIES}


def cells(p, d, t_card: float) -> list[str]:
    m = band_measures(p, d <= BAND, threshold=t_card)
    vals = [m["band_head_recall"], m["band_head_fpr"], m.get("band_head_fpr_at_target", np.nan),
            *false_positive_shares(p, d, t_card, band=BAND)]
    return [f"{v:.3f}" for v in vals] + [str(int((d <= BAND).sum())), str(int((d > BAND).sum()))]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--resolutions", type=int, nargs="+", default=[64, 96, 128])
    ap.add_argument("--v1", type=int, default=16, help="val shapes of the original families")
    ap.add_argument("--extra", type=int, default=12, help="val shapes of the newer families")
    ap.add_argument("--priors", default="default")
    ap.add_argument("--out", default="experiments/results/band_full_mesh.md")
    args = ap.parse_args(argv)
    fields, _ = load_priors_dir(args.priors, need_flip=False)
    t_card = card_band_threshold(fields)
    head = ["resolution", "group", "family", "shapes", "recall at card t", "FPR at card t", "FPR at recall 0.95",
            "FP at 2-3λ", "FP at 3-4λ", "FP at ≥4λ", "band vertices", "other vertices"]
    lines = ["| " + " | ".join(head) + " |", "| --- | --- | --- | " + " | ".join("---:" for _ in head[3:]) + " |"]
    counts = {"v1": args.v1, "extra": args.extra}
    bar = Progress(sum(counts.values()) * len(args.resolutions), "band on full meshes")
    for res in args.resolutions:
        pooled = []
        for group, fams in GROUPS.items():
            per = {}
            for shape, c in split_cases("val", counts[group], resolution=res, families=fams):
                d, _, _ = distance_direction_to_feature(
                    c.mc_verts, feature_segments(c.gt_verts, c.gt_feature_edges), c.voxel_size)
                p = np.asarray(predict_fields(fields, c.mc_verts, c.mc_faces, c.voxel_size)["band"], np.float64)
                per.setdefault(shape.name.rsplit("_", 1)[0], []).append((p, np.asarray(d, np.float64)))
                bar.update()
            every = [x for v in per.values() for x in v]
            pooled += every
            rows = [(f"**{group}**", every)] + [(fam, per[fam]) for fam in sorted(per)]
            for fam, items in rows:
                p, d = np.concatenate([a for a, _ in items]), np.concatenate([b for _, b in items])
                lines.append(f"| {res} | {group} | {fam} | {len(items)} | " + " | ".join(cells(p, d, t_card)) + " |")
                print(lines[-1], flush=True)
        p, d = np.concatenate([a for a, _ in pooled]), np.concatenate([b for _, b in pooled])
        lines.append(f"| {res} | pooled | | {len(pooled)} | " + " | ".join(cells(p, d, t_card)) + " |")
        print(lines[-1], flush=True)
    bar.close()
    print(write_markdown(args.out, "Near-feature band on full validation meshes (what the remeshing thresholds)",
                         f"Priors `{args.priors}`, card band threshold t = {t_card:g}. One row per vertex of "
                         "the uncollapsed MC33 mesh; band = true d ≤ 2λ. Targets (the band target): recall ≥ 0.95 "
                         "at FPR ≤ 0.03.", "\n".join(lines), argv=argv))


if __name__ == "__main__":
    main()
