"""What withdrawing wrong snap targets can be worth: the pipeline with the ground-truth band and
the refinement's targets, with the targets more than a given error off withdrawn by an ideal
detector that knows the truth, against the exact targets.

    .venv/bin/python experiments/withdraw_ceiling.py --gt val:3 val:6 val:shell:1 val:knurl:0 \
        --resolution 64 --out experiments/results/withdraw_ceiling_val64.md

Each case is built as ``prs bench`` builds it and remeshed with the default pipeline
(``RemeshConfig``) by ``BandOracleProvider`` (the GT band, GT flips, refined targets), then
with the targets more than 0.5λ and more than 0.2λ from the true snap target withdrawn (those
vertices stay where they are), and by ``OracleProvider`` (exact targets). The gap between the
first and the withdrawn rows bounds what any rule that only withdraws targets can gain; the
gap to the oracle row is what needs targets the refinement does not find. The detector uses
the truth: this is a ceiling, not a method.
"""

from __future__ import annotations

import argparse

import numpy as np

from prs_jax.bench import _prepare_case, evaluate_pair, parse_gt_specs
from prs_jax.fields import distance_direction_to_feature, snap_targets
from prs_jax.params import PAPER
from prs_jax.priors.providers import BandOracleProvider, OracleProvider
from prs_jax.remesh.fields import FeatureFields
from prs_jax.results import write_markdown

LEVELS = (None, 0.5, 0.2)


class IdealWithdrawal(BandOracleProvider):
    """:class:`BandOracleProvider` whose refined targets more than ``max_error`` λ from the true
    snap target are withdrawn (None: none withdrawn)."""

    def __init__(self, *args, max_error=None, **kw):
        super().__init__(*args, **kw)
        self.max_error = max_error

    def fields(self, verts, faces, lam):
        out = super().fields(verts, faces, lam)
        if self.max_error is None:
            return out
        d, r, _ = distance_direction_to_feature(verts, self.segments, lam)
        err = np.linalg.norm(snap_targets(verts, out.distance, out.direction, lam)
                             - snap_targets(verts, d, r, lam), axis=1) / lam
        ok = out.refined & (err <= self.max_error)
        return FeatureFields(distance=np.where(ok, out.distance, PAPER.snap_band + 1e-3).astype(np.float32),
                             direction=out.direction, refined=ok)


def main(argv=None):
    from prs_jax.remesh.pipeline import RemeshConfig, remesh

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gt", nargs="+", required=True, help="files or test:I / val:I / val:FAMILY:I, as prs bench takes")
    ap.add_argument("--resolution", type=int, default=64)
    ap.add_argument("--samples", type=int, default=100_000)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    names = ["MC33", "refined targets", "withdrawn > 0.5λ", "withdrawn > 0.2λ", "exact targets"]
    rows = []
    for spec in parse_gt_specs(args.gt):
        c = _prepare_case(spec, args.resolution, 0)
        gt = (c["gt_verts"], c["gt_faces"], c["gt_feature_edges"])
        meshes = [(c["mc_verts"], c["mc_faces"])]
        for p in [IdealWithdrawal(*gt, max_error=e) for e in LEVELS] + [OracleProvider(*gt)]:
            out = remesh(c["mc_verts"], c["mc_faces"], p, RemeshConfig(voxel_size=c["lam"], seed=0))
            meshes.append((out["verts"], out["faces"]))
        scores = [evaluate_pair(v, f, *gt, c["lam"], n_samples=args.samples) for v, f in meshes]
        rows.append((c["name"], scores))
        print(c["name"], " | ".join(f"{n} {s['FN_2l']:.1f}/{s['F_2l']:.1f}" for n, s in zip(names, scores)), flush=True)
    lines = ["| mesh | " + " | ".join(names) + " |", "| --- |" + " ---: |" * len(names)]
    lines += [f"| {name} | " + " | ".join(f"{s['FN_2l']:.1f} / {s['F_2l']:.1f}" for s in scores) + " |"
              for name, scores in rows]
    means = [np.mean([[s["FN_2l"], s["F_2l"]] for s in (sc[i] for _, sc in rows)], axis=0) for i in range(len(names))]
    lines.append("| **mean** | " + " | ".join(f"**{m[0]:.1f} / {m[1]:.1f}**" for m in means) + " |")
    print(write_markdown(args.out, "What withdrawing wrong targets can be worth (an ideal detector)",
                         f"MC33 at {args.resolution} voxels, seed 0, the default pipeline with the GT band and GT "
                         f"flips; cells are F_N^2λ / F^2λ ({args.samples:,} samples). The withdrawn rows use the "
                         "truth to drop targets: a ceiling, not a method.", "\n".join(lines), argv=argv))


if __name__ == "__main__":
    main()
