"""Neural Dual Contouring (Chen, Tagliasacchi, Funkhouser, Zhang, SIGGRAPH 2022), SDF input, in JAX.

A peer baseline, inference only, from the published weights (``ndc_sdf_float_weights.npz``: the
pre-release SDF model of the public NDC repository, converted to numpy with PyTorch names and
layouts; MIT licence). The weights are not shipped: :func:`find_ndc_weights` looks for them in
``$PRS_NDC_WEIGHTS``, then in ``shared/data/peers/ndc`` beside the repository (``../shared``).

The model (checked against our own results, see ``tests/baselines/test_ndc.py``):

* input: the SDF at grid nodes in voxel units (cell edge = 1), negative inside, padded by 3
  nodes on every side with the sign of the nearest border node (NDC pads with ±10) and clipped
  to [-2, 2];
* network: ``conv_0`` (3×3×3, 1→64), ``res_1``, ``conv_1`` (3×3×3), ``res_2``, ``conv_2``
  (3×3×3), ``res_3``..``res_8``, ``conv_3``, ``conv_4`` (1×1×1), ``conv_out_float`` (1×1×1, →3);
  leaky ReLU (0.01) after each conv except the last; a residual block is
  ``lrelu(x + conv_2(lrelu(conv_1(x))))``. The three 3×3×3 convolutions are unpadded, so the
  output has one entry per input node, entry (i, j, k) belonging to the cell whose lowest corner
  is node (i, j, k);
* output: per cell, a vertex offset in [0, 1]³ (clipped) from the cell's lowest corner;
* mesh: as in dual contouring, one quad per sign-changing grid edge between the four cells
  around it (signs from the input SDF), split along its shorter diagonal
  (:func:`prs_jax.baselines.dual_contouring.quads_to_triangles`). Like NDC's own output, the mesh
  can be non-manifold where one cell is crossed by two sheets.

:func:`ndc_network` is a pure function of (params, padded input) and is jitted; it runs on
fixed-size blocks of the grid (``block`` cells plus a 3-node halo) and only on the blocks that
hold a sign change, so the cost follows the surface, not the volume, and one compilation serves
every grid. :func:`neural_dual_contouring` is host-side (numpy around the jitted network).
:func:`ndc_from_mesh` (``NDC-mesh`` in the benchmark) is NDC given only PRS's input, the MC33
mesh: the SDF is recomputed from that mesh.
"""

from __future__ import annotations

import os
from functools import lru_cache
from pathlib import Path

import numpy as np

from prs_jax.baselines.dual_contouring import quads_to_triangles, sign_change_quads, sign_grid
from prs_jax.coarse import signed_distance_grid
from prs_jax.coarse.extract import marching_cubes_33

__all__ = ["NDCWeightsError", "find_ndc_weights", "load_ndc_params", "ndc_network",
           "ndc_cell_offsets", "ndc_from_mesh", "neural_dual_contouring"]

WEIGHTS_FILE = "ndc_sdf_float_weights.npz"
HALO = 3  # nodes lost per side by the three unpadded 3x3x3 convolutions
CLIP = 2.0  # the network's input range, in voxels
_RES_BLOCKS = tuple(f"res_{i}" for i in range(1, 9))
# layer order of the forward pass: (name, kind)
_LAYERS = (("conv_0", "conv3"), ("res_1", "res"), ("conv_1", "conv3"), ("res_2", "res"),
           ("conv_2", "conv3")) + tuple((r, "res") for r in _RES_BLOCKS[2:]) + (
    ("conv_3", "conv1"), ("conv_4", "conv1"), ("conv_out_float", "out"))


class NDCWeightsError(RuntimeError):
    """The NDC weights are missing or do not have the expected names and shapes."""


def find_ndc_weights() -> Path:
    """Path of the NDC weights: ``$PRS_NDC_WEIGHTS`` if set, else ``shared/data/peers/ndc``
    beside the repository or the working directory. Raises :class:`NDCWeightsError`."""
    env = os.environ.get("PRS_NDC_WEIGHTS")
    if env:
        p = Path(env)
        if not p.is_file():
            raise NDCWeightsError(f"PRS_NDC_WEIGHTS={env} is not a file; point it at {WEIGHTS_FILE}")
        return p
    repo = Path(__file__).resolve().parents[2]
    for root in (repo.parent / "shared", Path.cwd().parent / "shared", Path.cwd() / "shared"):
        p = root / "data" / "peers" / "ndc" / WEIGHTS_FILE
        if p.is_file():
            return p
    raise NDCWeightsError(f"NDC weights not found: set PRS_NDC_WEIGHTS to {WEIGHTS_FILE} "
                          "(they are not shipped; see ../shared/data/peers/ndc/README.md)")


def _expected_shapes() -> dict:
    shapes = {"conv_0.weight": (64, 1, 3, 3, 3), "conv_out_float.weight": (3, 64, 1, 1, 1),
              "conv_out_float.bias": (3,)}
    for name in ("conv_1", "conv_2"):
        shapes[f"{name}.weight"] = (64, 64, 3, 3, 3)
    for name in ("conv_3", "conv_4"):
        shapes[f"{name}.weight"] = (64, 64, 1, 1, 1)
    for r in _RES_BLOCKS:
        for c in ("conv_1", "conv_2"):
            shapes[f"{r}.{c}.weight"] = (64, 64, 1, 1, 1)
            shapes[f"{r}.{c}.bias"] = (64,)
    for name in ("conv_0", "conv_1", "conv_2", "conv_3", "conv_4"):
        shapes[f"{name}.bias"] = (64,)
    return shapes


def load_ndc_params(path=None) -> dict:
    """The network's parameters as a pytree of float32 arrays in channels-last layout:
    3×3×3 kernels as [kD, kH, kW, in, out], 1×1×1 kernels as [in, out].

    Raises :class:`NDCWeightsError` (one line) on a missing, unreadable or mismatched file."""
    path = Path(path) if path is not None else find_ndc_weights()
    try:
        with np.load(path) as z:
            raw = {k: np.asarray(z[k], np.float32) for k in z.files}
    except Exception as exc:  # noqa: BLE001 - any unreadable file gets the same one-line error
        raise NDCWeightsError(f"cannot read NDC weights {path}: {type(exc).__name__}: {exc}") from exc
    for key, shape in _expected_shapes().items():
        if key not in raw:
            raise NDCWeightsError(f"NDC weights {path} lack {key}; is this the SDF float model?")
        if raw[key].shape != shape:
            raise NDCWeightsError(f"NDC weights {path}: {key} has shape {raw[key].shape}, "
                                  f"expected {shape}")
        if not np.all(np.isfinite(raw[key])):
            raise NDCWeightsError(f"NDC weights {path}: {key} holds non-finite values")

    def kernel(key):
        w = raw[key]
        return w.transpose(2, 3, 4, 1, 0) if w.shape[2] == 3 else w[:, :, 0, 0, 0].T

    params = {}
    for name, kind in _LAYERS:
        if kind == "res":
            params[name] = {c: {"w": kernel(f"{name}.{c}.weight"), "b": raw[f"{name}.{c}.bias"]}
                            for c in ("conv_1", "conv_2")}
        else:
            params[name] = {"w": kernel(f"{name}.weight"), "b": raw[f"{name}.bias"]}
    return params


def _lrelu(x):
    import jax.numpy as jnp  # lazy: the baseline registry imports this module; jax loads when NDC runs

    return jnp.where(x >= 0, x, 0.01 * x)


def _conv3(x, p):
    import jax  # lazy: the baseline registry imports this module; jax loads when NDC runs

    y = jax.lax.conv_general_dilated(x, p["w"], window_strides=(1, 1, 1), padding="VALID",
                                     dimension_numbers=("NDHWC", "DHWIO", "NDHWC"))
    return y + p["b"]


def _conv1(x, p):
    return x @ p["w"] + p["b"]


def ndc_network(params, x):
    """The NDC forward pass. Pure; jit it (``jax.jit(ndc_network)``).

    Args:
      params: :func:`load_ndc_params`.
      x: f32[B, D, H, W] clipped voxel-unit SDF blocks, each with its 3-node halo.

    Returns:
      f32[B, D-6, H-6, W-6, 3]: raw vertex offsets (not yet clipped to [0, 1]).
    """
    h = x[..., None]  # [B, D, H, W, 1]
    for name, kind in _LAYERS:
        p = params[name]
        if kind == "conv3":
            h = _lrelu(_conv3(h, p))
        elif kind == "conv1":
            h = _lrelu(_conv1(h, p))
        elif kind == "res":
            h = _lrelu(h + _conv1(_lrelu(_conv1(h, p["conv_1"])), p["conv_2"]))
        else:
            h = _conv1(h, p)
    return h


@lru_cache(maxsize=1)
def _jitted_network():
    import jax  # lazy: the baseline registry imports this module; jax loads when NDC runs

    return jax.jit(ndc_network)


def network_input(sdf_grid, voxel_size) -> np.ndarray:
    """f32[nx+6, ny+6, nz+6]: the SDF in voxel units, padded by the border's sign, clipped."""
    g = np.asarray(sdf_grid, np.float64) / float(voxel_size)
    g = np.pad(g, HALO, mode="edge")
    return np.clip(g, -CLIP, CLIP).astype(np.float32)


def ndc_cell_offsets(sdf_grid, voxel_size, *, params=None, block: int = 16, batch: int = 4,
                     cells=None) -> np.ndarray:
    """The network's clipped per-cell vertex offsets.

    Runs the network block by block (``block`` cells per side, ``batch`` blocks per call; one
    compilation for any grid) over the blocks that hold a requested cell.

    Args:
      sdf_grid: f[nx, ny, nz] signed distance (world units), negative inside.
      voxel_size: λ, the grid spacing.
      params: :func:`load_ndc_params` (loaded from :func:`find_ndc_weights` when None).
      cells: optional i64[C, 3] cells whose offsets are wanted (default: all cells).

    Returns:
      f32[nx-1, ny-1, nz-1, 3] offsets in [0, 1]³ (zeros in blocks that were not run).
    """
    import jax.numpy as jnp  # lazy: the baseline registry imports this module; jax loads when NDC runs

    params = load_ndc_params() if params is None else params
    x = network_input(sdf_grid, voxel_size)
    n_cells = np.asarray(sdf_grid.shape) - 1
    n_blocks = -(-n_cells // block)
    if cells is None:
        wanted = np.ones(tuple(n_blocks), bool)
    else:
        wanted = np.zeros(tuple(n_blocks), bool)
        b = np.asarray(cells, np.int64) // block
        wanted[b[:, 0], b[:, 1], b[:, 2]] = True
    todo = np.argwhere(wanted)
    # pad the input so every block (with halo) is in range
    full = n_blocks * block + 2 * HALO
    xpad = np.pad(x, [(0, max(0, int(full[a] - x.shape[a]))) for a in range(3)], mode="edge")
    out = np.zeros(tuple(n_blocks * block) + (3,), np.float32)
    net = _jitted_network()
    side = block + 2 * HALO
    for start in range(0, len(todo), batch):
        chunk = todo[start:start + batch]
        xs = np.zeros((batch, side, side, side), np.float32)
        for i, (bi, bj, bk) in enumerate(chunk):
            o = np.array([bi, bj, bk]) * block
            xs[i] = xpad[o[0]:o[0] + side, o[1]:o[1] + side, o[2]:o[2] + side]
        ys = np.asarray(net(params, jnp.asarray(xs)))
        for i, (bi, bj, bk) in enumerate(chunk):
            o = np.array([bi, bj, bk]) * block
            out[o[0]:o[0] + block, o[1]:o[1] + block, o[2]:o[2] + block] = ys[i]
    out = out[:n_cells[0], :n_cells[1], :n_cells[2]]
    return np.clip(out, 0.0, 1.0)


def neural_dual_contouring(sdf_grid, origin, voxel_size, *, mc_verts=None, mc_faces=None,
                           params=None, block: int = 16, **unused):
    """NDC on an SDF grid (the common baseline signature; see the module docstring).

    Returns:
      verts f64[V, 3] (world), faces i32[F, 3] outward; may be non-manifold.

    Raises:
      NDCWeightsError: the weights are missing or malformed.
      ValueError: no sign change in the grid.
    """
    g, inside = sign_grid(sdf_grid, voxel_size)
    params = load_ndc_params() if params is None else params
    quads = sign_change_quads(inside)
    n_cells = np.asarray(g.shape) - 1
    cells = np.unique(quads["cells"][quads["complete"]].reshape(-1, 3), axis=0)
    offsets = ndc_cell_offsets(g, voxel_size, params=params, block=block, cells=cells)
    lin = np.ravel_multi_index(tuple(cells.T), tuple(n_cells))
    x = cells.astype(np.float64) + offsets[cells[:, 0], cells[:, 1], cells[:, 2]]
    faces = quads_to_triangles(quads, lin, x, n_cells)
    verts = np.asarray(origin, np.float64)[None, :] + voxel_size * x
    return verts, faces


def ndc_from_mesh(sdf_grid, origin, voxel_size, *, mc_verts=None, mc_faces=None, params=None,
                  block: int = 16, **unused):
    """NDC given only what PRS is given: the MC33 mesh (and λ). The SDF grid it needs is
    recomputed from that mesh (:func:`prs_jax.coarse.signed_distance_grid`, narrow band 3λ, on
    the mesh's own grid), so the chamfers and aliasing of MC33 are in NDC's input too.

    Raises:
      ValueError: no MC33 mesh given and none can be extracted.
    """
    if mc_verts is None or mc_faces is None:
        mc_verts, mc_faces = marching_cubes_33(sdf_grid, origin, voxel_size)
    grid, grid_origin = signed_distance_grid(np.asarray(mc_verts, np.float64),
                                             np.asarray(mc_faces, np.int64), voxel_size,
                                             band=3.0 * voxel_size)
    return neural_dual_contouring(grid, grid_origin, voxel_size, params=params, block=block)
