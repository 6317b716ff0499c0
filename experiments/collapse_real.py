"""A `prs bench` run of a new PRS variant on the real meshes against the scoreboard's MC33, NDC
and PRS rows, with the targets set for the collapse checked per resolution (F_N^2λ at least
NDC + 5, F^2λ at least NDC + 3, no case worse than its MC33 input).

    .venv/bin/python experiments/collapse_real.py --new RUN/results.csv --method 'PRS safe-collapse' \
        --out experiments/results/collapse_real.md

Per resolution: the means of F^2λ, F_N^2λ, F^∞, Chamfer, Hausdorff and faces of MC33, NDC, PRS
(the scoreboard, ``experiments/results/bench_peers/results.csv``) and the new variant (meshes in
both files only), then the cases where the variant is worse than its MC33 input (F^2λ, F^∞,
Chamfer; Hausdorff more than 0.5λ above MC33's) and its F_N^2λ margin over NDC.
"""

from __future__ import annotations

import argparse
import csv
from collections import defaultdict

import numpy as np

from prs_jax.results import write_markdown

COLUMNS = (("F_2l", "F^2λ"), ("FN_2l", "F_N^2λ"), ("F_inf", "F^∞"), ("chamfer", "chamfer (λ/100)"),
           ("hausdorff", "Hausdorff (λ)"), ("n_faces", "#F"))


def load(path, methods):
    rows = {}
    for r in csv.DictReader(open(path)):
        if r.get("status", "ok") == "ok" and r["method"] in methods:
            rows[(r["shape"], int(r["resolution"]), r["method"])] = r
    return rows


def value(row, key):
    """The measure as the scoreboard prints it (Chamfer in hundredths of λ; the CSV holds λ)."""
    x = float(row[key])
    return 100 * x if key == "chamfer" else x


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--new", required=True, help="results.csv of the new run")
    ap.add_argument("--method", required=True, help="the variant's method name in the new run")
    ap.add_argument("--oracle-method",
                    help="the same variant with ground-truth fields in the new run (the ceiling row, shown beside "
                         "the scoreboard's PRS-oracle)")
    ap.add_argument("--ref", default="experiments/results/bench_peers/results.csv")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    new = load(args.new, {args.method} | ({args.oracle_method} if args.oracle_method else set()))
    ref = load(args.ref, {"MC33", "NDC", "PRS", "PRS-oracle"})
    by_res = defaultdict(list)
    for shape, res, _ in new:
        if all((shape, res, m) in ref for m in ("MC33", "NDC", "PRS")):
            by_res[res].append(shape)
    lines = []
    for res in sorted(by_res):
        shapes = sorted(by_res[res])
        lines += [f"## R = {res} ({len(shapes)} meshes)", "",
                  "| method | " + " | ".join(h for _, h in COLUMNS) + " |",
                  "| --- |" + " ---: |" * len(COLUMNS)]
        rows_of = [("MC33", "MC33", ref), ("NDC", "NDC", ref), ("PRS (scoreboard)", "PRS", ref),
                   (args.method, args.method, new)]
        if args.oracle_method and all((s, res, "PRS-oracle") in ref and (s, res, args.oracle_method) in new
                                      for s in shapes):
            rows_of += [("PRS-oracle (scoreboard)", "PRS-oracle", ref), (args.oracle_method, args.oracle_method, new)]
        for label, method, table in rows_of:
            means = [np.mean([value(table[(s, res, method)], k) for s in shapes]) for k, _ in COLUMNS]
            lines.append(f"| {label} | " + " | ".join(f"{m:.1f}" if k != "n_faces" else f"{m:.0f}"
                                                       for m, (k, _) in zip(means, COLUMNS)) + " |")
        worse = defaultdict(list)
        for s in shapes:
            n, mc = new[(s, res, args.method)], ref[(s, res, "MC33")]
            for key in ("F_2l", "F_inf"):
                if value(n, key) < value(mc, key):
                    worse[key].append(s)
            if value(n, "chamfer") > value(mc, "chamfer"):
                worse["chamfer"].append(s)
            if value(n, "hausdorff") > value(mc, "hausdorff") + 0.5:
                worse["hausdorff"].append(s)
        ndc = np.mean([value(ref[(s, res, "NDC")], "FN_2l") for s in shapes])
        fn = np.mean([value(new[(s, res, args.method)], "FN_2l") for s in shapes])
        ndc_f = np.mean([value(ref[(s, res, "NDC")], "F_2l") for s in shapes])
        ff = np.mean([value(new[(s, res, args.method)], "F_2l") for s in shapes])
        lines += ["", f"F_N^2λ over NDC: {fn - ndc:+.1f} (target +5); F^2λ over NDC: {ff - ndc_f:+.1f} (target +3).  ",
                  "Worse than MC33: " + "; ".join(f"{k}: {', '.join(v) or 'none'}" for k, v in
                                                  (("F^2λ", worse["F_2l"]), ("F^∞", worse["F_inf"]),
                                                   ("chamfer", worse["chamfer"]),
                                                   ("Hausdorff > MC33 + 0.5λ", worse["hausdorff"]))), ""]
        lines += ["| mesh | PRS F_N^2λ / F^2λ / #F | new F_N^2λ / F^2λ / #F |", "| --- | ---: | ---: |"]
        for s in shapes:
            p, n = ref[(s, res, "PRS")], new[(s, res, args.method)]
            lines.append(f"| {s} | {value(p, 'FN_2l'):.1f} / {value(p, 'F_2l'):.1f} / {int(float(p['n_faces']))} | "
                         f"{value(n, 'FN_2l'):.1f} / {value(n, 'F_2l'):.1f} / {int(float(n['n_faces']))} |")
        lines.append("")
    text = write_markdown(args.out, f"Real meshes: {args.method} against the scoreboard",
                          f"New: `{args.new}`; reference: `{args.ref}`. F in percent, 100,000 samples, seed 0.",
                          "\n".join(lines), argv=argv)
    print(text)


if __name__ == "__main__":
    main()
