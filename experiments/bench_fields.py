"""Time of the fields prior on a whole mesh (``predict_fields``: covering, patch inputs, network,
fusion) with and without the planar-patch skip, in process, the settings interleaved.

    .venv/bin/python experiments/bench_fields.py --faces 100000 1000000 --skip 1 5 --repeats 3 \
        --out experiments/results/bench_fields_skip.md

For each input (``stage_cases``'s, as ``bench_collapse.py`` takes them) the fields prior runs with
``InferenceConfig(fields_skip_flat_deg=None)`` (every patch; the baseline) and with each
``--skip`` angle, ``--repeats`` times in turn after one warm-up call of each, in one process. The
result column is the sha256 of every fused output (distance, direction, spreads, counts, band),
so a skip that leaves the fields as they were says so.
"""

from __future__ import annotations

import dataclasses
import hashlib

import numpy as np
from perf_common import interleaved, speed_cells, stage_arguments, stage_cases  # shared perf helpers

from prs_jax.results import write_markdown

KEYS = ("distance", "direction", "distance_spread", "direction_spread", "count", "band", "band_spread")


def main(argv=None):
    ap = stage_arguments(__doc__.splitlines()[0], "fields")
    ap.add_argument("--skip", type=float, nargs="+", default=[1.0], help="fields_skip_flat_deg angles to time")
    args = ap.parse_args(argv)
    if args.baseline:
        raise SystemExit("bench_fields.py compares skip settings in one checkout, not commits; drop --baseline")
    from prs_jax.priors import load_priors_dir
    from prs_jax.priors.inference import InferenceConfig, predict_fields

    fields, _ = load_priors_dir("default")
    base_cfg = InferenceConfig.from_cards(fields)
    settings = [("every patch", dataclasses.replace(base_cfg, fields_skip_flat_deg=None))]
    settings += [(f"skip planar at {deg:g}°", dataclasses.replace(base_cfg, fields_skip_flat_deg=deg))
                 for deg in args.skip]
    lines = ["| input | faces | setting | patches skipped / all | median s | all s | speed-up | fields |",
             "|" + " --- |" * 8]
    for label, v, f, lam in stage_cases(args.gt, args.resolution, args.faces, args.shape):
        for _, cfg in settings:                       # compile and warm every setting once
            predict_fields(fields, v, f, lam, cfg)
        times, last = interleaved(settings, args.repeats, label, lambda cfg: predict_fields(fields, v, f, lam, cfg))
        digests = {}
        for name, out in last.items():
            h = hashlib.sha256()
            for key in KEYS:
                if key in out:
                    h.update(np.ascontiguousarray(out[key]).tobytes())
            digests[name] = h.hexdigest()[:12]
        for name, _ in settings:
            out = last[name]
            lines.append(f"| {label} | {len(f)} | {name} | {out.get('skipped', 0)} / {out['patches']} | "
                         + speed_cells(times, digests, name, settings[0][0]) + " |")
    text = write_markdown(args.out, "The fields prior with and without the planar-patch skip",
                          "Shipped priors, in process on this machine's CPU, medians over the repeats; speed-up = "
                          "median over repeats of the every-patch time / this setting's in the same repeat; fields = "
                          "sha256 of every fused output.", "\n".join(lines), argv=argv)
    print(text)


if __name__ == "__main__":
    main()
