"""Two or more fields priors on several validation folders, by threshold-free measures only.

    .venv/bin/python experiments/compare_eval_folders.py --names v4.2 dihedral \
        --priors RUN_A/fields.msgpack RUN_B.msgpack \
        --data DATA/fields_val DATA/val_v1_64 DATA/val_extra_64 ... --out experiments/results/X.md

For a prior straight out of training (no calibration in its card yet) against one whose card was
calibrated, the operating-point measures (band at the card's threshold, distances through the
card's map) would compare the calibration, not the network. This table compares networks: the
near-band head's FPR at the threshold that gives recall 0.95 on that folder, its AUROC and ECE,
and the distance head's own d̂ (``prs eval-priors --raw-distance``): Recall(λ), FPR(λ), RMSE;
direction Recall(10°) and the fused snap-target error. Lower-is-better columns say so. Each
(prior, folder) is one ``prs eval-priors`` call (``--cache DIR`` keeps its JSON and reuses it).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

from prs_jax.results import write_markdown

# (JSON key, column, lower is better)
MEASURES = [("band_head_fpr_at_target", "band FPR @ recall 0.95", True),
            ("band_head_auroc", "band AUROC", False),
            ("band_head_ece", "band ECE", True),
            ("distance_recall", "raw R(λ)", False),
            ("distance_fpr", "raw FPR(λ)", True),
            ("distance_rmse", "raw RMSE (λ)", True),
            ("direction_recall", "dir R(10°)", False),
            ("snap_target_error_median", "snap-target err (λ)", True)]


def evaluate(priors: str, data: str, cache: Path | None, name: str, tta: int = 1) -> dict:
    path = cache / f"{name}_{Path(data).name}.json" if cache else None
    if path is not None and path.exists():
        return json.loads(path.read_text())
    prs = Path(sys.executable).with_name("prs")
    extra = ["--tta", str(tta)] if tta > 1 else []
    out = subprocess.run([str(prs), "eval-priors", "--data", data, "--priors", priors, "--raw-distance", *extra],
                         capture_output=True, text=True, check=False)
    if out.returncode != 0:
        raise SystemExit(f"eval-priors failed on {data} with {priors}: {out.stderr.strip().splitlines()[-1:]}")
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(out.stdout)
    return json.loads(out.stdout)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--names", nargs="+", required=True)
    ap.add_argument("--priors", nargs="+", required=True, help="one exported .msgpack per name")
    ap.add_argument("--data", nargs="+", required=True, help="validation shard folders")
    ap.add_argument("--cache", type=Path, help="folder for the eval JSONs (reused when present)")
    ap.add_argument("--tta", type=int, nargs="+", help="per name: test-time rotations (`prs eval-priors "
                    "--tta`; default 1, none), so one prior can be compared with itself augmented")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    if len(args.names) != len(args.priors):
        ap.error("one --priors file per --names entry")
    tta = args.tta or [1] * len(args.names)
    if len(tta) != len(args.names):
        ap.error("one --tta value per --names entry")
    res = {(n, d): evaluate(p, d, args.cache, n, t) for n, p, t in zip(args.names, args.priors, tta)
           for d in args.data}
    head = "| folder | prior | " + " | ".join(col + (" ↓" if low else " ↑") for _, col, low in MEASURES) + " |"
    lines = [head, "| --- | --- |" + " ---: |" * len(MEASURES)]
    wins = {n: 0 for n in args.names}
    for d in args.data:
        for key, _, low in MEASURES:
            vals = {n: res[(n, d)].get(key) for n in args.names}
            if all(v is not None for v in vals.values()):
                best = (min if low else max)(vals, key=vals.get)
                wins[best] += 1
        for n in args.names:
            r = res[(n, d)]
            cells = [f"{r[k]:.3f}" if r.get(k) is not None else "" for k, _, _ in MEASURES]
            lines.append(f"| {Path(d).name} | {n} | " + " | ".join(cells) + " |")
    tally = ", ".join(f"{n} {w}" for n, w in wins.items())
    body = "\n".join(lines) + f"\n\nBest value per (folder, measure), counted: {tally} of " \
        f"{len(args.data) * len(MEASURES)}.\n"
    text = write_markdown(args.out, "Fields priors by threshold-free measures",
                          "Priors: " + ", ".join(f"{n} = `{p}`" + (f" with `--tta {t}`" if t > 1 else "")
                                                 for n, p, t in zip(args.names, args.priors, tta))
                          + ". Each cell is `prs eval-priors --data FOLDER --priors P --raw-distance`"
                          " (plus the prior's `--tta`).",
                          body, argv=argv)
    print(text)


if __name__ == "__main__":
    main()
