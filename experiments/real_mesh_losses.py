"""Where PRS loses on the real meshes: per mesh and resolution, PRS against its MC33 input and
against the oracle pipeline, with the regime each case falls in, and figures of the worst cases.

    .venv/bin/python experiments/real_mesh_losses.py --bench OUT_R64 OUT_R96 OUT_R128 \
        --out experiments/results/bench_real

Reads ``results.csv`` of one or more ``prs bench ... --methods MC33 DC PRS PRS-oracle
--save-meshes`` runs (the meshes are read from each run's ``meshes`` folder). With several runs
it also writes their union as ``results.csv`` and ``summary.md`` in ``--out``, and ``runs.md``
with the command and commit of every run behind them. It checks the
real-mesh targets: per case no worse than MC33 on F^2λ, F^∞ and Chamfer, Hausdorff at
most MC33's + 0.5λ; per resolution mean F_N^2λ >= 1.25x and F^2λ >= 1.15x MC33. Regimes:
  - ``ok``: PRS is no worse than MC33 on F^2λ, F^∞ and Chamfer;
  - ``priors``: the oracle pipeline reaches >= 95 F^2λ, so the loss is in the learned fields
    (missed or wrong detections, wrong snap targets);
  - ``pipeline``: the oracle too stays below 95 (or below MC33): the collapse, thin walls with
    features from both sides within 2λ, or features closer than the fitting radius.
Writes ``losses.md`` beside the CSV (command and commit inside) and ``figures/worst_*.png``.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

from prs_jax.bench import latest_rows, run_records, summarize, write_runs
from prs_jax.mesh import load_mesh
from prs_jax.metrics import save_error_figure
from prs_jax.results import git_commit, write_csv, write_markdown


def regime(mc: dict, prs: dict, oracle: dict | None) -> str:
    worse = (prs["F_2l"] < mc["F_2l"] or prs["F_inf"] < mc["F_inf"] or prs["chamfer"] > mc["chamfer"])
    if not worse:
        return "ok"
    if oracle is not None and oracle["F_2l"] >= 95.0 and oracle["F_2l"] >= mc["F_2l"]:
        return "priors"
    return "pipeline"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bench", required=True, nargs="+", help="prs bench output folders (results.csv)")
    ap.add_argument("--out", default=None, help="output folder (default: the one bench folder)")
    ap.add_argument("--worst", type=int, default=2, help="figures of the N worst cases")
    args = ap.parse_args(argv)
    benches = [Path(b) for b in args.bench]
    if args.out is None and len(benches) > 1:
        ap.error("--out is required with several bench folders")
    out = Path(args.out) if args.out else benches[0]
    all_rows, runs = [], []
    for b in benches:
        for r in csv.DictReader(open(b / "results.csv")):
            all_rows.append({**r, "resolution": int(r["resolution"])})
        runs += run_records(b)
    if len(benches) > 1:
        # a (shape, resolution, method) measured in several runs: the later run's row counts
        all_rows = latest_rows(all_rows)
        write_csv(out / "results.csv", all_rows)
        runs = write_runs(out / "runs.md", runs)
        shapes = list(dict.fromkeys(r["shape"] for r in all_rows))
        commits = "; ".join(sorted({k for _, _, k in runs}))
        text = summarize(all_rows, command="python experiments/real_mesh_losses.py --bench "
                                           f"{' '.join(args.bench)} --out {out}",
                         shapes=shapes, commit=f"runs at {commits} (runs.md); merged at {git_commit()}")
        (out / "summary.md").write_text(text)
    rows = [r for r in all_rows if r["status"] == "ok"]

    def meshes_of(shape, res):
        for b in benches:
            if (b / "meshes" / f"{shape}_r{res}" / "gt.ply").exists():
                return b / "meshes" / f"{shape}_r{res}"
        return None
    keys = ("F_2l", "F_inf", "FN_2l", "chamfer", "hausdorff")
    by = {}
    for r in rows:
        by.setdefault((r["shape"], int(r["resolution"])), {})[r["method"]] = {k: float(r[k]) for k in keys}
    table = ["| mesh | R | MC33 F^2λ | PRS F^2λ | oracle F^2λ | NDC F^2λ | MC33 F^∞ | PRS F^∞ | MC33 chamfer | "
             "PRS chamfer | PRS − MC33 F^2λ | PRS − NDC F^2λ | regime |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    cases = []
    for (shape, res), m in sorted(by.items()):
        if "MC33" not in m or "PRS" not in m:
            continue
        mc, prs, orc, ndc = m["MC33"], m["PRS"], m.get("PRS-oracle"), m.get("NDC")
        ndc_f = ndc["F_2l"] if ndc else float("nan")
        reg = regime(mc, prs, orc)
        cases.append((prs["F_2l"] - mc["F_2l"], shape, res, reg))
        table.append(f"| {shape} | {res} | {mc['F_2l']:.1f} | {prs['F_2l']:.1f} | "
                     f"{orc['F_2l'] if orc else float('nan'):.1f} | {ndc_f:.1f} | {mc['F_inf']:.1f} | "
                     f"{prs['F_inf']:.1f} | {100 * mc['chamfer']:.1f} | {100 * prs['chamfer']:.1f} | "
                     f"{prs['F_2l'] - mc['F_2l']:+.1f} | {prs['F_2l'] - ndc_f:+.1f} | {reg} |")
    counts = {k: sum(c[3] == k for c in cases) for k in ("ok", "priors", "pipeline")}
    targets = ["", "The real-mesh targets:", "",
               "| R | cases | worse F^2λ | worse F^∞ | worse chamfer | Hausdorff > MC33 + 0.5λ | "
               "mean F_N^2λ PRS / MC33 (≥ 1.25) | mean F^2λ PRS / MC33 (≥ 1.15) |",
               "|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for res in sorted({r for _, r in by}):
        sel = [m for (_, r), m in by.items() if r == res and "MC33" in m and "PRS" in m]
        if not sel:
            continue
        worse = {k: sum((m["PRS"][k] > m["MC33"][k]) if k == "chamfer" else (m["PRS"][k] < m["MC33"][k])
                        for m in sel) for k in ("F_2l", "F_inf", "chamfer")}
        haus = sum(m["PRS"]["hausdorff"] > m["MC33"]["hausdorff"] + 0.5 for m in sel)
        ratio = {k: sum(m["PRS"][k] for m in sel) / max(sum(m["MC33"][k] for m in sel), 1e-9)
                 for k in ("FN_2l", "F_2l")}
        targets.append(f"| {res} | {len(sel)} | {worse['F_2l']} | {worse['F_inf']} | {worse['chamfer']} | "
                       f"{haus} | {ratio['FN_2l']:.3f} | {ratio['F_2l']:.3f} |")
    desc = (f"{len(cases)} mesh × resolution cases: {counts['ok']} ok, {counts['priors']} lost in the learned "
            f"priors (the oracle pipeline reaches ≥ 95 F^2λ), {counts['pipeline']} lost in the pipeline itself. "
            "F in %, chamfer in hundredths of λ.")
    figures = []
    for delta, shape, res, _ in sorted(cases)[: args.worst]:
        folder = meshes_of(shape, res)
        if folder is None:
            continue
        shown = {}
        for name, file in (("MC33", "input_mc33.ply"), ("PRS", "PRS.ply"), ("PRS-oracle", "PRS-oracle.ply")):
            if (folder / file).exists():
                shown[name] = load_mesh(folder / file)
        fig = out / "figures" / f"worst_{shape}_r{res}.png"
        fig.parent.mkdir(parents=True, exist_ok=True)
        save_error_figure(fig, shown, load_mesh(folder / "gt.ply"),
                          title=f"{shape}, R = {res}: PRS {delta:+.1f} F^2λ against MC33")
        figures.append(f"![{shape} R={res}](figures/{fig.name})")
    body = "\n".join(table + targets) + ("\n\nWorst cases (normal error 5° blue to 20° red):\n\n" + "\n".join(figures)
                               if figures else "")
    print(write_markdown(out / "losses.md", "Where PRS loses on the real meshes", desc, body))


if __name__ == "__main__":
    main()
