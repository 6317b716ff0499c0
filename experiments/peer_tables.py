"""The benchmark tables of record: every method against every real mesh and the generated test
shapes, at each resolution, merged from several `prs bench` runs.

    .venv/bin/python experiments/peer_tables.py --bench RUN1 RUN2 ... --out experiments/results/bench_peers

Each run's ``results.csv`` is read in the order given; a (shape, resolution, method) measured by
several runs keeps the later run's row. Rows are split into the real meshes (files) and the
generated test shapes (``test:N``) and summarised separately (`prs bench`'s Table 2 layout:
means per method per resolution, best bold, a manifold count), in
``OUT/real/summary.md`` and ``OUT/test/summary.md``; ``OUT/results.csv`` holds the union and
``OUT/runs.md`` the command and commit of every run (a merged folder given as a run contributes
the runs in its own ``runs.md``).
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

from prs_jax.bench import latest_rows, run_records, summarize, write_runs
from prs_jax.results import git_commit, write_csv

ORDER = ("MC33", "MC", "DC", "EMC", "BNF", "GNF", "NDC", "NDC-mesh", "PRS (paper)", "PRS", "PRS 2-pass",
         "PRS-oracle")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bench", nargs="+", required=True)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    rows, runs = [], []
    for b in map(Path, args.bench):
        for r in csv.DictReader(open(b / "results.csv")):
            rows.append({**r, "resolution": int(r["resolution"]), "run": str(b)})
        runs += run_records(b)
    rows = latest_rows(rows)
    rank = {m: i for i, m in enumerate(ORDER)}
    rows.sort(key=lambda r: (r["resolution"], rank.get(r["method"], len(ORDER)), r["method"]))
    out = Path(args.out)
    write_csv(out / "results.csv", rows)
    commits = "; ".join(sorted({c for _, _, c in runs}))
    for kind, sel in (("real", [r for r in rows if not str(r.get("spec", "")).startswith("test:")]),
                      ("test", [r for r in rows if str(r.get("spec", "")).startswith("test:")])):
        if not sel:
            continue
        shapes = list(dict.fromkeys(r["shape"] for r in sel))
        text = summarize(sel, command=f"python experiments/peer_tables.py --bench "
                                      f"{' '.join(args.bench)} --out {args.out}",
                         shapes=shapes, commit=f"runs at {commits}; merged at {git_commit()}")
        (out / kind).mkdir(parents=True, exist_ok=True)
        (out / kind / "summary.md").write_text(text)
        print(text)
    write_runs(out / "runs.md", runs)


if __name__ == "__main__":
    main()
