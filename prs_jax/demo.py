"""``prs demo``: the README's main job on an embedded default (a generated CAD shape).

Generates a test-split shape, extracts its MC33 mesh at ``resolution`` voxels, remeshes it with
the shipped priors and with the oracle (ground-truth fields), scores MC33 / PRS / PRS-oracle
with the surface measures, and writes the meshes, ``results.json`` and ``comparison.png``
(renders coloured by normal error, like the paper's figures).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path


def run_demo(out_dir, *, seed: int = 0, resolution: int = 96, priors="default",
             log=lambda m: print(m, file=sys.stderr, flush=True), show_progress: bool = True) -> dict:
    from prs_jax.coarse import make_coarse
    from prs_jax.mesh import save_mesh
    from prs_jax.mesh.io import atomic_write_bytes
    from prs_jax.metrics import surface_measures
    from prs_jax.metrics.render import save_error_figure
    from prs_jax.priors import PriorsError, load_priors_dir
    from prs_jax.priors.providers import LearnedProvider, OracleProvider
    from prs_jax.remesh.pipeline import RemeshConfig, remesh
    from prs_jax.shapes import generate_shape, split_seed

    t_start = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    shape_seed = split_seed("test", seed)
    shape = generate_shape(shape_seed)
    c = make_coarse(shape, seed=shape_seed, resolution=resolution, collapse_fraction=None)
    lam = c.voxel_size
    log(f"demo: shape {shape.name}, MC33 at {resolution} voxels: {len(c.mc_faces)} faces, "
        f"λ = {lam:.5g}")
    gt = (c.gt_verts, c.gt_faces, c.gt_feature_edges)
    meshes = {"MC33": (c.mc_verts, c.mc_faces)}
    reports = {}
    try:
        fields, flip = load_priors_dir(priors)
        learned = LearnedProvider(fields, flip, progress=log, show_progress=show_progress)
    except PriorsError as exc:
        learned = None
        log(f"demo: no learned priors ({exc}); showing the oracle only")
    runs = [("PRS", learned), ("PRS-oracle", OracleProvider(*gt))]
    for name, provider in runs:
        if provider is None:
            continue
        log(f"demo: remeshing with {name} ...")
        t0 = time.perf_counter()
        res = remesh(c.mc_verts, c.mc_faces, provider, RemeshConfig(voxel_size=lam), log=log)
        meshes[name] = (res["verts"], res["faces"])
        reports[name] = dict(res["report"], seconds=time.perf_counter() - t0)
    results = {}
    for name, (v, f) in meshes.items():
        m = surface_measures(v, f, *gt, lam, n_samples=100_000, seed=0)
        results[name] = {k: float(m[k]) for k in ("FN_2l", "F_2l", "FN_inf", "F_inf",
                                                  "chamfer", "hausdorff")}
        results[name]["faces"] = int(len(f))
    save_mesh(out / "gt.ply", c.gt_verts, c.gt_faces)
    for name, (v, f) in meshes.items():
        save_mesh(out / f"{name.lower().replace('-', '_')}.ply", v, f)
    save_error_figure(out / "comparison.png", meshes, (c.gt_verts, c.gt_faces),
                      title=f"{shape.name}: normal error (5°-20°), MC33 at {resolution} voxels")
    summary = dict(shape=shape.name, seed=shape_seed, resolution=resolution, voxel_size=lam,
                   measures=results, reports=reports,
                   seconds=time.perf_counter() - t_start)
    atomic_write_bytes(out / "results.json", json.dumps(summary, indent=1, default=float).encode())
    lines = ["method        FN_2l   F_2l  FN_inf  F_inf  faces"]
    for name, r in results.items():
        lines.append(f"{name:<12} {r['FN_2l']:6.1f} {r['F_2l']:6.1f} {r['FN_inf']:6.1f} "
                     f"{r['F_inf']:6.1f} {r['faces']:6d}")
    print("\n".join(lines))
    print(f"demo: wrote {out}/comparison.png, results.json and meshes in "
          f"{summary['seconds']:.0f} s")
    return summary
