"""Compare a `prs bench` run on the real meshes with the scoreboard, per mesh and resolution.

    .venv/bin/python experiments/compare_real.py --new /work/runs/s19_real/results.csv \
        --ref experiments/results/bench_peers/results.csv --out experiments/results/bench_peers/check_7034e43.md

For every (mesh, resolution, method) in both files: F^2λ and F_N^2λ of the new run, of the
reference and the difference, then the means per resolution and the largest drop. The
speed work's rule: no quality measure of the real-mesh table drops by more than 0.3 points.
"""

from __future__ import annotations

import argparse
import csv
from collections import defaultdict

from prs_jax.results import write_markdown

MEASURES = (("F_2l", "F^2λ"), ("FN_2l", "F_N^2λ"))


def load(path):
    rows = {}
    for r in csv.DictReader(open(path)):
        if r.get("status", "ok") == "ok":
            rows[(r["shape"], int(r["resolution"]), r["method"])] = r
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--new", required=True, help="results.csv of the new run")
    ap.add_argument("--ref", default="experiments/results/bench_peers/results.csv",
                    help="results.csv of the scoreboard (default: bench_peers, the real-mesh table of record)")
    ap.add_argument("--methods", nargs="+", default=["PRS", "MC33"])
    ap.add_argument("--label", default="new", help="what the new run is (for the table)")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    new, ref = load(args.new), load(args.ref)
    keys = sorted((k for k in new if k in ref and k[2] in args.methods), key=lambda k: (k[2], k[1], k[0]))
    if not keys:
        raise SystemExit("compare_real: no (mesh, resolution, method) in both files")
    head = ["mesh", "res", "method"] + [f"{lab} {w}" for _, lab in MEASURES for w in ("new", "ref", "Δ")]
    lines = ["| " + " | ".join(head) + " |", "| " + " | ".join(["---"] * 3 + ["---:"] * 6) + " |"]
    sums = defaultdict(lambda: [0.0] * 4 + [0])
    worst = (0.0, None)
    for k in keys:
        cells = [k[0], str(k[1]), k[2]]
        acc = sums[(k[2], k[1])]
        for i, (col, lab) in enumerate(MEASURES):
            a, b = float(new[k][col]), float(ref[k][col])
            cells += [f"{a:.2f}", f"{b:.2f}", f"{a - b:+.2f}"]
            acc[2 * i] += a
            acc[2 * i + 1] += b
            if a - b < worst[0]:
                worst = (a - b, f"{k[0]} at {k[1]} ({k[2]}, {lab})")
        acc[4] += 1
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "| method | res | meshes | F^2λ new | F^2λ ref | Δ | F_N^2λ new | F_N^2λ ref | Δ |",
              "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for (method, res), acc in sorted(sums.items()):
        n = acc[4]
        lines.append(f"| {method} | {res} | {n} | {acc[0] / n:.2f} | {acc[1] / n:.2f} | {(acc[0] - acc[1]) / n:+.2f} | "
                     f"{acc[2] / n:.2f} | {acc[3] / n:.2f} | {(acc[2] - acc[3]) / n:+.2f} |")
    lines += ["", f"Largest drop: {worst[0]:+.2f} points" + (f", {worst[1]}." if worst[1] else " (none).")]
    write_markdown(args.out, f"Real meshes: {args.label} against the scoreboard",
                   f"New: `{args.new}`; reference: `{args.ref}`. F in percent, 100,000 samples, seed 0 "
                   "(the bench's default rotation). Rows in both files only.", "\n".join(lines), argv=argv)
    print("\n".join(lines[-3:]))


if __name__ == "__main__":
    main()
