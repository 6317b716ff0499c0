"""How much the do-no-harm guard freezes around each harm: its radius, end to end.

    .venv/bin/python experiments/guard_radius.py --resolution 64 --radius 0.5 1.0 1.5 2.5 \
        --gt val:0 val:1 ... FILES --out experiments/results/guard_radius_val.md

Each input (``prs bench`` specs: ``val:I`` or mesh files such as those written by
``experiments/export_shapes.py``; seed-0 rotation, MC33) is remeshed with the shipped priors and
the default pipeline once per guard radius, and scored against its ground truth as ``prs bench``
scores it (100k samples). Per radius: the means of F_N^2λ and F^2λ, the guard's re-runs and
frozen vertices per mesh, the harms left (the guard's own measure, from the input mesh alone:
its contract), and the median seconds (in process; the first call of the process includes JAX
compilation). Validation shapes only: never the real meshes.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from prs_jax.results import write_markdown


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gt", nargs="+", required=True)
    ap.add_argument("--resolution", type=int, default=64)
    ap.add_argument("--radius", type=float, nargs="+", default=[1.0, 2.5])
    ap.add_argument("--samples", type=int, default=100_000)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    if any(s.startswith("abc") or "/shared/data/" in s for s in args.gt):
        raise SystemExit("guard_radius.py chooses a default: give validation shapes, not the real meshes")
    from prs_jax.bench import _prepare_case, evaluate_pair
    from prs_jax.priors import load_priors_dir
    from prs_jax.priors.providers import LearnedProvider
    from prs_jax.remesh.guard import GuardConfig
    from prs_jax.remesh.pipeline import RemeshConfig, remesh

    fields, _ = load_priors_dir("default", need_flip=False)
    rows = {r: [] for r in args.radius}
    per_shape = []
    for spec in args.gt:
        case = _prepare_case(spec, args.resolution, 0)
        line = {"shape": case["name"]}
        for r in args.radius:
            t0 = time.perf_counter()
            out = remesh(case["mc_verts"], case["mc_faces"], LearnedProvider(fields, None),
                         RemeshConfig(voxel_size=case["lam"], guard=GuardConfig(radius=r)), log=lambda *a: None)
            sec = time.perf_counter() - t0
            m = evaluate_pair(out["verts"], out["faces"], case["gt_verts"], case["gt_faces"],
                              case["gt_feature_edges"], case["lam"], n_samples=args.samples)
            g = out["report"]["guard"]
            rows[r].append((m["FN_2l"], m["F_2l"], g["rounds"], g["frozen"],
                            g["remaining_bad_samples"] + g["remaining_bad_vertices"], sec))
            line[r] = m["FN_2l"]
            print(f"{case['name']} radius {r:g}: F_N^2λ {m['FN_2l']:.1f} F^2λ {m['F_2l']:.1f} "
                  f"re-runs {g['rounds']} frozen {g['frozen']} ({sec:.1f} s)", flush=True)
        per_shape.append(line)
    lines = ["| guard radius (λ) | F_N^2λ | F^2λ | re-runs per mesh | frozen vertices per mesh "
             "| harms left (all meshes) | median s |", "| ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for r, vals in rows.items():
        a = np.array(vals)
        lines.append(f"| {r:g} | {a[:, 0].mean():.2f} | {a[:, 1].mean():.2f} | {a[:, 2].mean():.2f} | "
                     f"{a[:, 3].mean():.0f} | {int(a[:, 4].sum())} | {np.median(a[:, 5]):.1f} |")
    lines += ["", "F_N^2λ per shape:", "",
              "| shape | " + " | ".join(f"r = {r:g}" for r in args.radius) + " |",
              "| --- | " + " | ".join("---:" for _ in args.radius) + " |"]
    lines += [f"| {p['shape']} | " + " | ".join(f"{p[r]:.1f}" for r in args.radius) + " |" for p in per_shape]
    text = write_markdown(args.out, f"Guard radius at {args.resolution} voxels",
                          f"{len(args.gt)} validation inputs, MC33 at {args.resolution} voxels, shipped priors, "
                          "default pipeline except the guard's radius; means over the inputs.",
                          "\n".join(lines), argv=argv)
    print(text)


if __name__ == "__main__":
    main()
