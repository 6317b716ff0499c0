"""Would the fusion have used a patch that the fields prior's flatness skip leaves out?

    .venv/bin/python experiments/flat_patch_exclusion.py --gt val:1@256 val:rounded:1@192 \
        --faces 1000000 --out experiments/results/flat_patch_exclusion.md

For each mesh (``--gt SPEC@RESOLUTION``, as ``prs bench`` takes the specs; ``--faces``: the
generated test shape at about that many faces) the fields prior runs on every patch of the
covering. For each angle of ``--angles``, the table counts the patches in which no two adjacent
faces turn by more than that angle (what ``InferenceConfig.fields_skip_flat_deg`` skips), how
many of them the fusion would have used (the 10% quantile of the patch's d̂ at most
``exclude_threshold``), and the smallest such quantile among them. None used means the skip
leaves the fields as they are on that mesh.
"""

from __future__ import annotations

import argparse

import numpy as np

from prs_jax.results import write_markdown


def exclusion_rows(label, verts, faces, lam, fields, cfg, angles) -> list[str]:
    from prs_jax.priors.inference import dense_patches, flat_patches, patch_inputs, run_model

    patches = dense_patches(verts, faces, lam, cfg)
    inp = patch_inputs(verts, patches, lam, patch_size=cfg.patch_size)
    out = {}
    for prior in fields:
        out.update(run_model(prior, inp, cfg.batch_size))
    real = np.arange(inp["verts"].shape[1])[None] < inp["n_verts"][:, None]
    q = np.nanquantile(np.where(real, out["distance"], np.nan), cfg.exclude_quantile, axis=1)
    used = q <= cfg.exclude_threshold
    kept = np.asarray(inp["kept"])
    rows = []
    for deg in angles:
        flat = flat_patches(verts, faces, patches, deg)[kept]
        low = f"{q[flat].min():.2f}" if flat.any() else "-"
        rows.append(f"| {label} | {len(faces)} | {len(kept)} | {int((~used).sum())} | {deg:g}° | {int(flat.sum())} | "
                    f"{int((flat & used).sum())} | {low} |")
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gt", nargs="*", default=[], help="SPEC@RESOLUTION, e.g. val:1@256 or a mesh file@128")
    ap.add_argument("--faces", type=int, nargs="*", default=[], help="the generated test shape at about these faces")
    ap.add_argument("--angles", type=float, nargs="+", default=[1.0, 5.0, 8.0])
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    from perf_common import stage_cases  # the benchmarks' generated inputs

    from prs_jax.bench import _prepare_case
    from prs_jax.priors import load_priors_dir
    from prs_jax.priors.inference import InferenceConfig

    fields, flip = load_priors_dir("default")
    cfg = InferenceConfig.from_cards(list(fields) + [flip])
    lines = ["| mesh | faces | patches | excluded by the fusion | flatness angle | patches skipped | of them used "
             "by the fusion | smallest q10 of d̂ among them (λ) |", "|" + " --- |" * 8]
    for spec in args.gt:
        name, _, res = spec.rpartition("@")
        if not name or not res.isdigit():
            raise SystemExit(f"--gt takes SPEC@RESOLUTION, got {spec!r}")
        c = _prepare_case(name, int(res), 0)
        lines += exclusion_rows(f"{c['name']} at {res}", c["mc_verts"], c["mc_faces"], c["lam"], fields, cfg,
                                args.angles)
        print(lines[-1], flush=True)
    for label, v, f, lam in stage_cases(None, 96, args.faces, 0) if args.faces else []:
        lines += exclusion_rows(label, v, f, lam, fields, cfg, args.angles)
        print(lines[-1], flush=True)
    text = write_markdown(args.out, "Flat patches and the fusion's exclusion",
                          f"Shipped priors, MC33 inputs (seed-0 rotation), exclusion rule q10(d̂) > "
                          f"{cfg.exclude_threshold:g}λ; a patch is skipped at an angle when no two adjacent faces "
                          "of it turn by more.", "\n".join(lines), argv=argv)
    print(text)


if __name__ == "__main__":
    main()
