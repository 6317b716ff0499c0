"""Where PRS loses on the real meshes: per mesh and resolution, PRS against its MC33 input and
against the oracle pipeline, with the regime each case falls in, and figures of the worst cases.

    .venv/bin/python experiments/real_mesh_losses.py --bench experiments/results/bench_real

Reads ``results.csv`` of a ``prs bench ... --methods MC33 DC PRS PRS-oracle --save-meshes`` run
(the meshes are read from ``--meshes``, default ``BENCH/meshes``). Regimes, from the measures:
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

from prs_jax.mesh import load_mesh
from prs_jax.metrics import save_error_figure
from prs_jax.results import write_markdown


def regime(mc: dict, prs: dict, oracle: dict | None) -> str:
    worse = (prs["F_2l"] < mc["F_2l"] or prs["F_inf"] < mc["F_inf"] or prs["chamfer"] > mc["chamfer"])
    if not worse:
        return "ok"
    if oracle is not None and oracle["F_2l"] >= 95.0 and oracle["F_2l"] >= mc["F_2l"]:
        return "priors"
    return "pipeline"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bench", required=True, help="a prs bench output folder (results.csv)")
    ap.add_argument("--meshes", default=None, help="saved meshes (default BENCH/meshes)")
    ap.add_argument("--out", default=None, help="output folder (default: the bench folder)")
    ap.add_argument("--worst", type=int, default=2, help="figures of the N worst cases")
    args = ap.parse_args(argv)
    bench = Path(args.bench)
    out = Path(args.out) if args.out else bench
    meshes = Path(args.meshes) if args.meshes else bench / "meshes"
    rows = [r for r in csv.DictReader(open(bench / "results.csv")) if r["status"] == "ok"]
    keys = ("F_2l", "F_inf", "FN_2l", "chamfer", "hausdorff")
    by = {}
    for r in rows:
        by.setdefault((r["shape"], int(r["resolution"])), {})[r["method"]] = {k: float(r[k]) for k in keys}
    table = ["| mesh | R | MC33 F^2λ | PRS F^2λ | oracle F^2λ | MC33 F^∞ | PRS F^∞ | MC33 chamfer | PRS chamfer | "
             "PRS − MC33 F^2λ | regime |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    cases = []
    for (shape, res), m in sorted(by.items()):
        if "MC33" not in m or "PRS" not in m:
            continue
        mc, prs, orc = m["MC33"], m["PRS"], m.get("PRS-oracle")
        reg = regime(mc, prs, orc)
        cases.append((prs["F_2l"] - mc["F_2l"], shape, res, reg))
        table.append(f"| {shape} | {res} | {mc['F_2l']:.1f} | {prs['F_2l']:.1f} | "
                     f"{orc['F_2l'] if orc else float('nan'):.1f} | {mc['F_inf']:.1f} | {prs['F_inf']:.1f} | "
                     f"{100 * mc['chamfer']:.1f} | {100 * prs['chamfer']:.1f} | "
                     f"{prs['F_2l'] - mc['F_2l']:+.1f} | {reg} |")
    counts = {k: sum(c[3] == k for c in cases) for k in ("ok", "priors", "pipeline")}
    desc = (f"{len(cases)} mesh × resolution cases: {counts['ok']} ok, {counts['priors']} lost in the learned "
            f"priors (the oracle pipeline reaches ≥ 95 F^2λ), {counts['pipeline']} lost in the pipeline itself. "
            "F in %, chamfer in hundredths of λ.")
    figures = []
    for delta, shape, res, _ in sorted(cases)[: args.worst]:
        folder = meshes / f"{shape}_r{res}"
        if not (folder / "gt.ply").exists():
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
    body = "\n".join(table) + ("\n\nWorst cases (normal error 5° blue to 20° red):\n\n" + "\n".join(figures)
                               if figures else "")
    print(write_markdown(out / "losses.md", "Where PRS loses on the real meshes", desc, body))


if __name__ == "__main__":
    main()
