"""Where the geometric refinement misses on the real meshes: near-feature vertices with one
feature within 2λ against those with two or more (dense features, corners, thin walls).

    .venv/bin/python experiments/feature_density.py --gt ../shared/data/abc/*.stl \
        ../shared/data/classic/fandisk.obj --resolution 64 96 128 \
        --scores experiments/results/bench_peers/results.csv \
        --out experiments/results/bench_real/feature_density.md

Each case is built exactly as `prs bench` builds it (same seed, rotation, λ and MC33 input).
The near vertices are the GT band (d <= 2λ), so the learned priors are out of the picture; the
refinement runs as the bench's ``PRS-oracle-band`` runs it (:class:`BandOracleProvider`, the learned
provider's settings). A near vertex is *dense* when some GT
feature point within 2λ of it lies more than 1λ from its closest feature point and off that
feature's line (more than 30° from its tangent): a second feature, a corner, or the far side
of a wall thinner than 2λ. Its target error is measured against its closest GT feature point
(eq. 1), which is itself ambiguous there. Columns: the dense share of the near vertices, and
per regime the share of near vertices given no target, and the share whose target is more
than 0.5λ off, beside the scoreboard's PRS and oracle F_N^2λ. Diagnostic only: nothing is fitted
or chosen on these meshes.
"""

from __future__ import annotations

import argparse
import csv

import numpy as np
from scipy.spatial import cKDTree

from prs_jax.bench import _prepare_case, parse_gt_specs
from prs_jax.fields import distance_direction_to_feature, feature_segments
from prs_jax.params import PAPER
from prs_jax.priors.providers import BandOracleProvider
from prs_jax.results import write_markdown


def dense_mask(points, closest, segments, lam: float, *, radius: float = 2.0, apart: float = 1.0,
               min_angle_deg: float = 30.0, spacing: float = 0.1) -> np.ndarray:
    """``bool[N]``: a second feature within ``radius`` λ of each point (see the module text)."""
    segs = np.asarray(segments, np.float64).reshape(-1, 2, 3)
    length = np.linalg.norm(segs[:, 1] - segs[:, 0], axis=1)
    n = np.maximum(np.ceil(length / (spacing * lam)).astype(int), 1)
    seg_of = np.repeat(np.arange(len(segs)), n + 1)
    # points 0, 1/k, ..., 1 along each segment of k pieces, without a loop over segments
    t = (np.arange(len(seg_of)) - np.repeat(np.cumsum(n + 1) - (n + 1), n + 1)) / np.repeat(n, n + 1)
    samples = segs[seg_of, 0] + t[:, None] * (segs[seg_of, 1] - segs[seg_of, 0])
    tangent = (segs[:, 1] - segs[:, 0]) / np.maximum(length, 1e-300)[:, None]
    # the tangent at each point's closest feature point: that of the nearest sample
    t1 = tangent[seg_of[cKDTree(samples).query(closest)[1]]]
    pairs = cKDTree(points).sparse_distance_matrix(cKDTree(samples), radius * lam, output_type="ndarray")
    i, j = pairs["i"].astype(np.int64), pairs["j"].astype(np.int64)
    off = samples[j] - closest[i]
    dist = np.linalg.norm(off, axis=1)
    sin = np.linalg.norm(np.cross(off, t1[i]), axis=1) / np.maximum(dist, 1e-300)
    second = (dist > apart * lam) & (sin > np.sin(np.deg2rad(min_angle_deg)))
    out = np.zeros(len(points), bool)
    out[i[second]] = True
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gt", nargs="+", required=True)
    ap.add_argument("--resolution", type=int, nargs="+", default=[64, 96, 128])
    ap.add_argument("--scores", default=None, help="a results.csv with PRS and PRS-oracle rows")
    ap.add_argument("--out", default="experiments/results/bench_real/feature_density.md")
    args = ap.parse_args(argv)
    scores = {}
    if args.scores:
        for r in csv.DictReader(open(args.scores)):
            scores[(r["shape"], int(r["resolution"]), r["method"])] = float(r["FN_2l"])
    lines = ["| mesh | R | near vertices | dense share | no target, one feature | no target, dense | "
             "off > 0.5λ, one feature | off > 0.5λ, dense | PRS F_N^2λ | oracle F_N^2λ | oracle − PRS |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    rows = []
    for spec in parse_gt_specs(args.gt):
        for res in args.resolution:
            c = _prepare_case(spec, res, 0)
            lam, v, f = c["lam"], c["mc_verts"], c["mc_faces"]
            segs = feature_segments(c["gt_verts"], c["gt_feature_edges"])
            d, _, closest = distance_direction_to_feature(v, segs, lam)
            near = d <= PAPER.snap_band
            # the GT band with the learned provider's refinement (the bench's PRS-oracle-band)
            ff = BandOracleProvider(c["gt_verts"], c["gt_faces"], c["gt_feature_edges"]).fields(v, f, lam)
            ok = np.asarray(ff.refined, bool)
            tg = v + (np.asarray(ff.distance, np.float64) * lam)[:, None] * ff.direction
            off = ok & (np.linalg.norm(tg - closest, axis=1) > 0.5 * lam)
            idx = np.nonzero(near)[0]
            dense = dense_mask(v[idx], closest[idx], segs, lam)
            one = ~dense
            prs, orc = (scores.get((c["name"], res, m), float("nan")) for m in ("PRS", "PRS-oracle"))
            share = lambda x, m: x[idx][m].mean() if m.any() else np.nan  # noqa: E731
            row = dict(share=dense.mean(), none_one=share(~ok, one), none_dense=share(~ok, dense),
                       off_one=share(off, one), off_dense=share(off, dense), gap=orc - prs)
            rows.append(row)
            lines.append(f"| {c['name']} | {res} | {len(idx)} | {100 * row['share']:.0f}% | "
                         f"{100 * row['none_one']:.1f}% | {100 * row['none_dense']:.1f}% | "
                         f"{100 * row['off_one']:.1f}% | {100 * row['off_dense']:.1f}% | {prs:.1f} | {orc:.1f} | "
                         f"{row['gap']:+.1f} |")
            print(lines[-1], flush=True)
    share, gap = np.array([r["share"] for r in rows]), np.array([r["gap"] for r in rows])
    ok = np.isfinite(gap)
    corr = float(np.corrcoef(share[ok], gap[ok])[0, 1]) if ok.sum() > 2 else float("nan")
    desc = (f"{len(rows)} cases, seed 0 (the bench's rotation and MC33 input), GT near band, the learned "
            "provider's refinement settings. Pearson correlation of the dense share with the oracle − PRS "
            f"gap: {corr:.2f}.")
    print(write_markdown(args.out, "Refinement misses by feature density on the real meshes", desc,
                         "\n".join(lines), argv=argv))


if __name__ == "__main__":
    main()
