"""Two sets of priors side by side: validation measures and the real-mesh table.

    .venv/bin/python experiments/compare_priors.py --names v1 v2 \
        --eval v1_eval.json v2_eval.json --bench BENCH_V1 BENCH_V2 --out experiments/results/priors_v2.md

``--eval`` takes the JSON that ``prs eval-priors`` prints, one per set of priors (same data);
``--bench`` one ``prs bench`` folder per set (same meshes, resolution, seed and samples; each
folder must hold the MC33 rows too, or the first folder's MC33 rows are used). Writes one
markdown table per part: the measures, and per mesh PRS F^2λ / F_N^2λ / F^∞ / chamfer with
MC33 beside it, the means, and how many meshes each set makes worse than MC33.
"""

from __future__ import annotations

import argparse
import csv
import json
from collections import defaultdict

import numpy as np

from prs_jax.results import write_markdown

EVAL_KEYS = ["band_recall", "band_fpr", "band_head_recall", "band_head_fpr", "band_head_threshold",
             "band_head_auroc", "band_head_ece", "distance_recall", "distance_fpr", "distance_rmse",
             "direction_recall", "direction_angle_q95", "snap_target_error_median"]
# per family (from `prs eval-priors --by-family`): the near band as the remeshing uses it
FAMILY_KEYS = ["band_recall", "band_fpr", "band_head_recall", "band_head_fpr"]


def read_rows(folder):
    with open(f"{folder}/results.csv") as fh:
        return [r for r in csv.DictReader(fh) if r["status"] == "ok"]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--names", nargs="+", required=True)
    ap.add_argument("--eval", nargs="+", default=[])
    ap.add_argument("--bench", nargs="+", default=[])
    ap.add_argument("--method", default="PRS")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    parts = []
    if args.eval:
        raw = [json.load(open(p)) for p in args.eval]
        evals = [e["all"] if "all" in e else e for e in raw]
        lines = ["| measure | " + " | ".join(args.names) + " |", "|" + " --- |" * (len(args.names) + 1)]
        for k in EVAL_KEYS:
            lines.append(f"| {k} | " + " | ".join(f"{e.get(k, float('nan')):.3f}" for e in evals) + " |")
        parts.append("## Validation measures (`prs eval-priors`)\n\n" + "\n".join(lines))
        families = sorted(set.intersection(*[set(e) for e in raw]) - {"all"}) if all("all" in e for e in raw) else []
        if families:
            head = ["family", "patches"] + [f"{n} {k}" for k in FAMILY_KEYS for n in args.names]
            rows = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
            for fam in families:
                cells = [fam, str(raw[0][fam].get("patches", ""))]
                cells += [f"{e[fam].get(k, float('nan')):.3f}" for k in FAMILY_KEYS for e in raw]
                rows.append("| " + " | ".join(cells) + " |")
            parts.append("## Per family (band: d̂ ≤ 2λ; band head: P ≥ its threshold)\n\n" + "\n".join(rows))
    if args.bench:
        tables = [read_rows(b) for b in args.bench]
        mc = {(r["shape"], r["resolution"]): r for t in tables for r in t if r["method"] == "MC33"}
        prs = [{(r["shape"], r["resolution"]): r for r in t if r["method"] == args.method} for t in tables]
        cases = sorted(set.intersection(*[set(p) for p in prs]) & set(mc))
        head = ["mesh", "R", "MC33 F2λ / FN2λ"] + [f"{n} F2λ / FN2λ / F∞ / chamfer" for n in args.names]
        lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
        sums = defaultdict(list)
        worse = [0] * len(prs)
        for case in cases:
            m = mc[case]
            cells = [case[0], case[1], f"{float(m['F_2l']):.1f} / {float(m['FN_2l']):.1f}"]
            sums["mc_F"].append(float(m["F_2l"]))
            sums["mc_FN"].append(float(m["FN_2l"]))
            for i, p in enumerate(prs):
                r = p[case]
                cells.append(f"{float(r['F_2l']):.1f} / {float(r['FN_2l']):.1f} / {float(r['F_inf']):.1f} / "
                             f"{float(r['chamfer']):.2e}")
                sums[f"{i}_F"].append(float(r["F_2l"]))
                sums[f"{i}_FN"].append(float(r["FN_2l"]))
                if (float(r["F_2l"]) < float(m["F_2l"]) or float(r["F_inf"]) < float(m["F_inf"])
                        or float(r["chamfer"]) > float(m["chamfer"])):
                    worse[i] += 1
            lines.append("| " + " | ".join(cells) + " |")
        mean = ["**mean**", "", f"{np.mean(sums['mc_F']):.1f} / {np.mean(sums['mc_FN']):.1f}"]
        for i in range(len(prs)):
            mean.append(f"{np.mean(sums[f'{i}_F']):.1f} / {np.mean(sums[f'{i}_FN']):.1f} "
                        f"(worse than MC33 on F2λ, F∞ or chamfer: {worse[i]} of {len(cases)})")
        lines.append("| " + " | ".join(mean) + " |")
        parts.append(f"## Real meshes (`prs bench`, {args.method})\n\n" + "\n".join(lines))
    text = write_markdown(args.out, "Priors compared: " + " vs ".join(args.names),
                          "Same data, meshes, seeds and samples for every set of priors.",
                          "\n\n".join(parts), argv=argv, prog="experiments/compare_priors.py")
    print(text)


if __name__ == "__main__":
    main()
