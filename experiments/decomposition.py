"""Where PRS loses on the real meshes, by stage: the learned band or the geometric refinement.

    .venv/bin/python experiments/decomposition.py --bench experiments/results/bench_peers \
        /work/runs/bench_oracle_band_96_v41 --resolution 96 \
        --out experiments/results/bench_real/decomposition_96.md

Reads the ``results.csv`` of the given bench folders (a later folder's row replaces an earlier
one's) and, per mesh at one resolution, sets four methods side by side: MC33; PRS (learned
band, refined targets); PRS-oracle-band (GT band, the same refinement); PRS-oracle (GT
targets). 'Lost to the band' is oracle-band − PRS; 'lost to the refinement' is oracle −
oracle-band; negative means the learned pipeline beats the GT band there. Diagnostic only:
nothing is fitted or chosen on these meshes.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

from prs_jax.bench import latest_rows, run_records
from prs_jax.results import write_markdown

METHODS = ("MC33", "PRS", "PRS-oracle-band", "PRS-oracle")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bench", nargs="+", required=True)
    ap.add_argument("--resolution", type=int, required=True)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    rows, runs = [], []
    for b in map(Path, args.bench):
        rows += [{**r, "resolution": int(r["resolution"])} for r in csv.DictReader(open(b / "results.csv"))]
        runs += run_records(b)
    rows = [r for r in latest_rows(rows) if r["resolution"] == args.resolution and r["status"] == "ok"
            and not str(r.get("spec", "")).startswith(("test:", "val:"))]
    by = {}
    for r in rows:
        by.setdefault(r["shape"], {})[r["method"]] = r
    shapes = sorted(s for s, m in by.items() if all(k in m for k in METHODS))
    if not shapes:
        raise SystemExit(f"no mesh has all of {', '.join(METHODS)} at {args.resolution} voxels")
    lines = ["| mesh | MC33 | PRS (learned band, refined targets) | PRS-oracle-band (GT band, refined targets) "
             "| PRS-oracle (GT targets) | lost to the band | lost to the refinement |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for key, label in (("FN_2l", "F_N^2λ"), ("F_2l", "F^2λ")):
        lines.append(f"| **{label}** | | | | | | |")
        cols = []
        for s in shapes:
            v = [float(by[s][m][key]) for m in METHODS]
            cols.append(v)
            lines.append(f"| {s} | " + " | ".join(f"{x:.1f}" for x in v)
                         + f" | {v[2] - v[1]:+.1f} | {v[3] - v[2]:+.1f} |")
        mean = [sum(c[i] for c in cols) / len(cols) for i in range(4)]
        lines.append("| **mean** | " + " | ".join(f"{x:.1f}" for x in mean)
                     + f" | {mean[2] - mean[1]:+.1f} | {mean[3] - mean[2]:+.1f} |")
    commits = "; ".join(sorted({k for _, _, k in runs}))
    desc = (f"{len(shapes)} real meshes at {args.resolution} voxels, seed 0, 100,000 samples. Rows: the later run's "
            f"row for each mesh and method, from the runs behind the inputs (their runs.md or summary.md; commits "
            f"{commits}). 'Lost to the band' = oracle-band − PRS; 'lost to the refinement' = oracle − oracle-band. "
            "Diagnostic only: nothing was tuned on these meshes.")
    print(write_markdown(args.out, "Where PRS loses on the real meshes: band or refinement", desc,
                         "\n".join(lines), argv=argv))


if __name__ == "__main__":
    main()
