"""Cross-sections where the facet rule withdraws a wrong refined target (a picture for
``docs/decisions/facet-rule.md``).

    .venv/bin/python experiments/facet_rule_figure.py --gt val:facets:0 --resolution 64 \
        --out experiments/results/facet_rule_sections_facets64.png

With the ground-truth band, the refinement without the facet rule and with it run on the same
MC33 input; among the near vertices whose target is more than 0.5λ off without the rule and
withdrawn with it, ``--panels`` are drawn (seeded choice). Each panel is the plane through the
true snap target across the nearest ground-truth feature edge, 1λ thick. It shows:

- the ground truth's section (black);
- the input's vertices in the slab: grey where they lie on a side found off the band, orange in
  the band;
- the vertex (red star), its target without the rule (blue square) and the truth (green +).

Axes are in λ about the truth.
"""

from __future__ import annotations

import argparse

import numpy as np

from prs_jax.bench import _prepare_case, parse_gt_specs
from prs_jax.fields import ground_truth_snap
from prs_jax.metrics.features import point_segment_distance_auto
from prs_jax.priors.refine import RefineConfig, refine_snap_targets
from prs_jax.results import command_line, git_commit


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gt", default="val:facets:0", help="one bench spec (a file, test:I or val:FAMILY:I)")
    ap.add_argument("--resolution", type=int, default=64)
    ap.add_argument("--panels", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import trimesh

    c = _prepare_case(parse_gt_specs([args.gt])[0], args.resolution, 0)
    v, f, lam = c["mc_verts"], c["mc_faces"], c["lam"]
    gv, gf, fe = c["gt_verts"], c["gt_faces"], c["gt_feature_edges"]
    _, near, truth, seg = ground_truth_snap(v, gv, fe, lam)
    off, ok_off = refine_snap_targets(v, f, near, lam, **RefineConfig(facet_radius=None).kwargs())
    _, ok_on = refine_snap_targets(v, f, near, lam, **RefineConfig().kwargs())
    err = np.linalg.norm(off - truth, axis=1) / lam
    cand = np.nonzero(near & ok_off & (err > 0.5) & ~ok_on)[0]
    if len(cand) == 0:
        raise SystemExit(f"{args.gt}: the facet rule withdraws no wrong target at {args.resolution} voxels")
    picks = np.random.default_rng(args.seed).choice(cand, min(args.panels, len(cand)), replace=False)
    edge = point_segment_distance_auto(truth[picks], seg)[2]      # the feature edge each truth lies on
    band_vertex = np.zeros(len(v), bool)
    band_vertex[f[near[f].any(1)].ravel()] = True
    gt = trimesh.Trimesh(gv, gf, process=False)
    fig, axs = plt.subplots(1, len(picks), figsize=(5 * len(picks), 5), squeeze=False)
    for ax, i, e in zip(axs[0], picks, edge):
        t = seg[e, 1] - seg[e, 0]
        t /= np.linalg.norm(t)
        u = np.cross(t, [0.0, 0.0, 1.0] if abs(t[2]) < 0.9 else [1.0, 0.0, 0.0])
        u /= np.linalg.norm(u)
        w = np.cross(t, u)

        def frame(p, o=truth[i]):
            q = (np.atleast_2d(p) - o) / lam
            return q @ u, q @ w, q @ t

        sec = gt.section(plane_origin=truth[i], plane_normal=t)
        for line in ([] if sec is None else sec.discrete):
            a, b, _ = frame(line)
            ax.plot(a, b, "k-", lw=1.0)
        a, b, along = frame(v)
        slab = (np.abs(along) <= 0.5) & (np.hypot(a, b) <= 4.0)
        for mask, colour, label in ((slab & ~band_vertex, "0.6", "input vertex, side"),
                                    (slab & band_vertex, "tab:orange", "input vertex, band")):
            ax.scatter(a[mask], b[mask], s=14, c=colour, label=label)
        for p, style, label in ((v[i], "r*", "vertex"), (off[i], "bs", "target, no facet rule"),
                                (truth[i], "g+", "truth")):
            pa, pb, _ = frame(p)
            ax.plot(pa, pb, style, ms=11, mew=2, label=label)
        ax.set_xlim(-4, 4)
        ax.set_ylim(-4, 4)
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
        ax.set_title(f"vertex {i}: target {err[i]:.2f}λ off, withdrawn", fontsize=10)
    axs[0][0].legend(fontsize=8, loc="lower left")
    fig.suptitle(f"{c['name']}, MC33 at {args.resolution} voxels, GT band: cross-sections in λ "
                 f"(commit {git_commit()})\n{command_line(argv)}", fontsize=9)
    fig.tight_layout()
    fig.savefig(args.out, dpi=80)
    print(f"{len(cand)} wrong targets withdrawn; figure: {args.out}")


if __name__ == "__main__":
    main()
