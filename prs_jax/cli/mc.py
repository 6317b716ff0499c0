"""`prs mc`: PRS's marching-cubes input from a user's mesh or SDF grid."""

from __future__ import annotations

import json
import sys
import time

from prs_jax.cli.common import _check_output_path, _positive_int
from prs_jax.cli.errors import CLIError


def _cmd_mc(args) -> int:
    """``prs mc``: the marching-cubes input PRS needs, from a mesh or a sampled grid."""
    from pathlib import Path

    from prs_jax.coarse.inputs import load_grid, mc_from_grid, mc_from_mesh, sidecar_path
    from prs_jax.mesh import load_mesh
    from prs_jax.mesh.io import atomic_write_bytes, save_mesh

    src, out = Path(args.input), Path(args.output)
    if not src.is_file():
        raise CLIError(f"{src}: no such file")
    _check_output_path(out, inputs=[src])
    side = sidecar_path(out)
    if side.resolve() == src.resolve():
        raise CLIError(f"{out}: its sidecar {side} would overwrite the input; choose another output name")
    t0 = time.perf_counter()
    try:
        if src.suffix.lower() in (".npy", ".npz"):
            if args.voxel_size is None or args.resolution is not None:
                raise CLIError("a grid needs --voxel-size (its spacing, in world units), not --resolution")
            made = mc_from_grid(load_grid(src), voxel_size=args.voxel_size,
                                origin=args.origin if args.origin is not None else (0.0, 0.0, 0.0),
                                kind=args.kind, source=str(src))
        else:
            if (args.resolution is None) == (args.voxel_size is None):
                raise CLIError("pass one of --resolution N (voxels along the longest side) or --voxel-size L")
            if args.origin is not None or args.kind != "auto":
                raise CLIError("--origin and --kind are for grid inputs (.npy / .npz)")
            verts, faces = load_mesh(src)
            made = mc_from_mesh(verts, faces, resolution=args.resolution, voxel_size=args.voxel_size,
                                sign=args.sign, source=str(src))
    except ValueError as err:
        line = str(err).splitlines()[0]
        raise CLIError(line if str(src) in line else f"{src}: {line}") from None
    save_mesh(out, made.verts, made.faces, protect=[src])
    atomic_write_bytes(side, (json.dumps(made.sidecar(), indent=1) + "\n").encode())
    for note in made.notes:
        print(f"mc: {note}", file=sys.stderr)
    print(f"mc: {len(made.faces)} faces, λ = {made.voxel_size:.6g} (grid {'x'.join(map(str, made.grid_shape))}, "
          f"sign by {made.sign}), {time.perf_counter() - t0:.1f} s -> {out} (+ {side.name})", flush=True)
    return 0


def register(sub) -> None:
    m = sub.add_parser("mc", help="make PRS's input (an MC33 mesh) from your own mesh or SDF grid",
                       description="Sample the signed distance of a mesh (STL/OBJ/PLY/OFF) on a grid, or take a "
                                   "sampled SDF / occupancy grid (.npy / .npz), and extract its MC33 mesh: the "
                                   "input prs remesh expects. Writes OUT and a sidecar OUT.json (λ, origin, "
                                   "grid), which prs remesh reads for an exact λ.")
    m.add_argument("input", help="a mesh file, or a grid (.npy, or .npz with sdf / occupancy / grid)")
    m.add_argument("-o", "--output", required=True, help="the MC33 mesh to write (.obj, .ply, .stl, .off)")
    m.add_argument("--resolution", type=_positive_int, default=None,
                   help="meshes: voxels along the longest side of the bounding box (e.g. 96)")
    m.add_argument("--voxel-size", type=float, default=None,
                   help="meshes: λ in mesh units (instead of --resolution); grids: their spacing (required)")
    m.add_argument("--origin", type=float, nargs=3, default=None, metavar=("X", "Y", "Z"),
                   help="grids: world position of grid[0, 0, 0] (default 0 0 0)")
    m.add_argument("--kind", choices=["auto", "sdf", "occupancy"], default="auto",
                   help="grids: a signed distance (negative inside) or an occupancy (1 inside); auto: "
                        "occupancy when every value is 0 or 1")
    m.add_argument("--sign", choices=["auto", "pseudonormal", "winding"], default="auto",
                   help="meshes: how inside is told from outside; auto: pseudonormal when the mesh is "
                        "closed and consistently oriented, else the generalized winding number")
    m.set_defaults(func=_cmd_mc, uses_jax=False)   # numpy and libigl only
