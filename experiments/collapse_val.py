"""The feature-aware collapse against the uncollapsed default, on validation shapes, end to end.

    .venv/bin/python experiments/collapse_val.py --resolution 96 --gt val:0 val:1 ... \
        --variant none --variant collapse --variant 'collapse:face_fraction=0.5' \
        --out experiments/results/collapse_val96.md

Each input (``prs bench`` specs; seed-0 rotation, MC33) is remeshed with the shipped priors
(learned fields, refinement, bending flips: ``prs bench``'s ``PRS``) once per variant and scored
against its ground truth as ``prs bench`` scores it. A variant is ``none`` (no collapse),
``collapse`` (:class:`~prs_jax.remesh.collapse.CollapseConfig` defaults) or
``collapse:FIELD=VALUE,...`` (those fields changed), optionally followed by ``;oracle`` for
ground-truth fields. Per variant: the means of F_N^2λ, F^2λ, Chamfer and Hausdorff, the output
faces against the input's, the shapes worse than MC33 on F^2λ, and the median seconds (in
process). Validation shapes only: the script refuses the real meshes.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from prs_jax.results import write_markdown


def parse_variant(text: str):
    """``(label, CollapseConfig | None, priors)`` from ``none`` / ``collapse[:k=v,...][;oracle]``."""
    from prs_jax.remesh.collapse import CollapseConfig

    body, _, priors = text.partition(";")
    priors = priors or "learned"
    if body == "none":
        return text, None, priors
    name, _, params = body.partition(":")
    if name != "collapse":
        raise SystemExit(f"unknown variant {text!r}: none or collapse[:field=value,...]")
    kw = {}
    for item in filter(None, params.split(",")):
        key, _, value = item.partition("=")
        kind = type(getattr(CollapseConfig(), key))
        kw[key] = kind(float(value)) if kind is int else kind(value)
    return text, CollapseConfig(**kw), priors


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gt", nargs="+", required=True)
    ap.add_argument("--resolution", type=int, default=96)
    ap.add_argument("--variant", action="append", required=True)
    ap.add_argument("--samples", type=int, default=100_000)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    if any(s.startswith("abc") or "/shared/data/" in s or "fandisk" in s for s in args.gt):
        raise SystemExit("collapse_val.py chooses defaults: give validation shapes, not the real meshes")
    from prs_jax.bench import _prepare_case, evaluate_pair
    from prs_jax.priors import load_priors_dir
    from prs_jax.priors.providers import LearnedProvider, OracleProvider
    from prs_jax.remesh.pipeline import RemeshConfig, remesh

    variants = [parse_variant(v) for v in args.variant]
    fields, flip = load_priors_dir("default")
    rows = {label: [] for label, _, _ in variants}
    per_shape = []
    for spec in args.gt:
        case = _prepare_case(spec, args.resolution, 0)
        mc = evaluate_pair(case["mc_verts"], case["mc_faces"], case["gt_verts"], case["gt_faces"],
                           case["gt_feature_edges"], case["lam"], n_samples=args.samples)
        line = {"shape": case["name"], "MC33": mc["F_2l"]}
        for label, collapse, priors in variants:
            provider = (OracleProvider(case["gt_verts"], case["gt_faces"], case["gt_feature_edges"])
                        if priors == "oracle" else LearnedProvider(fields, flip))
            config = dataclasses.replace(RemeshConfig(voxel_size=case["lam"]), collapse=collapse)
            t0 = time.perf_counter()
            out = remesh(case["mc_verts"], case["mc_faces"], provider, config, log=lambda *a: None)
            sec = time.perf_counter() - t0
            m = evaluate_pair(out["verts"], out["faces"], case["gt_verts"], case["gt_faces"],
                              case["gt_feature_edges"], case["lam"], n_samples=args.samples)
            g = out["report"].get("guard", {})
            ratio = len(out["faces"]) / len(case["mc_faces"])
            rows[label].append((m["FN_2l"], m["F_2l"], m["chamfer"], m["hausdorff"], ratio,
                                m["F_2l"] < mc["F_2l"], g.get("frozen", 0), sec))
            line[label] = (m["FN_2l"], m["F_2l"], ratio)
            col = out["report"].get("collapse", {})
            print(f"{case['name']} {label}: F_N^2λ {m['FN_2l']:.1f} F^2λ {m['F_2l']:.1f} (MC33 {mc['F_2l']:.1f}) "
                  f"faces {ratio:.2f} frozen {g.get('frozen', 0)} ({sec:.1f} s; collapse "
                  f"{col.get('seconds', 0):.1f} s, {col.get('attempts', 0)} attempts)", flush=True)
        per_shape.append(line)
    lines = ["| variant | F_N^2λ | F^2λ | chamfer | Hausdorff (λ) | faces / input | worse than MC33 (F^2λ) "
             "| frozen per mesh | median s |", "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for label, vals in rows.items():
        a = np.array(vals, float)
        lines.append(f"| {label} | {a[:, 0].mean():.2f} | {a[:, 1].mean():.2f} | {a[:, 2].mean():.2f} | "
                     f"{a[:, 3].mean():.2f} | {a[:, 4].mean():.2f} | {int(a[:, 5].sum())} | {a[:, 6].mean():.0f} | "
                     f"{np.median(a[:, 7]):.1f} |")
    labels = [label for label, _, _ in variants]
    lines += ["", "Per shape, F_N^2λ / F^2λ / faces kept:", "",
              "| shape | MC33 F^2λ | " + " | ".join(labels) + " |",
              "| --- | ---: | " + " | ".join("---:" for _ in labels) + " |"]
    for p in per_shape:
        cells = " | ".join("{:.1f} / {:.1f} / {:.2f}".format(*p[lb]) for lb in labels)
        lines.append(f"| {p['shape']} | {p['MC33']:.1f} | {cells} |")
    text = write_markdown(args.out, f"Feature-aware collapse at {args.resolution} voxels",
                          f"{len(args.gt)} inputs, MC33 at {args.resolution} voxels, shipped priors, the "
                          "default pipeline with each collapse variant; means over the inputs.",
                          "\n".join(lines), argv=argv)
    print(text)


if __name__ == "__main__":
    main()
