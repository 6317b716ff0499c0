"""One `prs remesh IN -o OUT`: read, check, remesh, write, report."""

from __future__ import annotations

import json
import sys
import time

from prs_jax.cli.common import _enable_jax, _remesh_collapse, make_provider


def _remesh_one(args, input_path, output_path, *, provider=None, report=None, save_fields=None,
                name_lines: bool = False) -> dict:
    """Remesh one file (what `prs remesh IN -o OUT` does); returns a summary row. A batch passes
    one ``provider`` for all its files: the priors load (and their jitted apply compiles) once."""
    from pathlib import Path

    import numpy as np

    from prs_jax.mesh.info import check_remesh_input, refuse_unless_memory_fits
    from prs_jax.mesh.io import atomic_write_bytes, load_mesh, save_mesh

    t0 = time.perf_counter()
    # in a batch every line names its file (the lines of --jobs N workers interleave)
    tag = f"{Path(input_path).name}: " if name_lines else ""
    log = (lambda *a, **k: None) if args.quiet else \
        (lambda msg: print(f"{tag}{msg}", file=sys.stderr, flush=True))
    verts, faces = load_mesh(input_path)
    # refuse a bad input before importing jax and loading the priors (~1 s instead of ~4 s)
    checked = check_remesh_input(verts, faces, require_mc_like=not args.force)
    refuse_unless_memory_fits(len(faces))
    _enable_jax()
    from prs_jax.remesh.guard import GuardConfig
    from prs_jax.remesh.pipeline import RemeshConfig, remesh

    provider = make_provider(args, log) if provider is None else provider
    voxel_size = args.voxel_size
    if voxel_size is None:
        from prs_jax.coarse.inputs import read_sidecar, sidecar_path

        side = read_sidecar(input_path)     # written by `prs mc`: the exact λ of the grid
        if side is not None:
            voxel_size = float(side["voxel_size"])
            log(f"prepare: λ = {voxel_size:.6g} from {sidecar_path(input_path).name} (prs mc)")
    cfg = RemeshConfig(voxel_size=voxel_size, snap=not args.no_snap, flip=not args.no_flip,
                       post=not args.no_post, flip_sets=args.flip_sets,
                       collapse=_remesh_collapse(args), collapse_fraction=args.uniform_collapse,
                       seed=args.seed, require_mc_like=not args.force,
                       guard=None if args.no_guard else GuardConfig(),
                       passes=args.passes, snap_corners=args.snap_corners,
                       resnap=not args.no_resnap, warmup=not args.no_warmup)
    out = remesh(verts, faces, provider, cfg, log=log, checked=checked)
    save_mesh(output_path, out["verts"], out["faces"], protect=[input_path])
    rep = out["report"]
    if report:
        atomic_write_bytes(report, json.dumps(rep, indent=1, default=float).encode())
    if save_fields:
        import io

        pv, pf = out["prepared"]
        arrays = dict(vertices=pv, faces=pf, voxel_size=np.float64(out["voxel_size"]))
        if out["fields"] is not None:
            arrays.update(out["fields"].arrays())
        if out.get("improvement") is not None:
            arrays.update(improvement_vertices=out["improvement"][0],
                          improvement_faces=out["improvement"][1],
                          edges=out["improvement"][2], surface_improvement=out["improvement"][3])
        buf = io.BytesIO()
        np.savez_compressed(buf, **arrays)
        atomic_write_bytes(save_fields, buf.getvalue())
    snaps = rep.get("snap", {}).get("applied", 0)
    flips = rep.get("flip", {}).get("applied", 0) if "flip" in rep else 0
    post = rep.get("post", {}).get("applied", 0)
    seconds = time.perf_counter() - t0
    guard = rep.get("guard")
    kept = f", {guard['frozen']} vertices kept as input by the guard" if guard and guard["frozen"] else ""
    print(f"remesh: {rep['prepare']['input_faces']} faces in -> {len(out['faces'])} out, "
          f"{snaps} snaps, {flips} flips, {post} postprocess flips{kept}, λ = {out['voxel_size']:.5g}, "
          f"{seconds:.1f} s -> {output_path}", flush=True)
    return dict(input=str(input_path), output=str(output_path), status="ok", error="",
                faces_in=int(rep["prepare"]["input_faces"]), faces_out=int(len(out["faces"])),
                voxel_size=float(out["voxel_size"]), seconds=round(seconds, 2),
                guard_frozen=int(guard["frozen"]) if guard else 0)
