"""Dual Contouring (Ju, Losasso, Schaefer, Warren 2002) of an SDF grid, vectorised numpy.

Host-side, not jittable. Steps (all batched over the grid):

1. sign-changing grid edges (``grid < 0`` is inside); the crossing point on each by linear
   interpolation of the two end values;
2. the normal at each crossing: the SDF gradient by central differences on the grid
   (``np.gradient``), trilinearly interpolated at the point and normalised (Hermite data);
3. one vertex per cell with a sign change: the minimiser of the regularised QEF
   ``sum_k (n_k . (x - p_k))^2 + eps |x - m|^2`` (m the mass point of the cell's crossings),
   i.e. ``(A^T A + eps I) (x - m) = A^T b - A^T A m``, solved for all cells at once with
   ``np.linalg.solve``; the solution is clamped to its cell;
4. one quad per sign-changing edge between the four cells sharing it, ordered so that its
   normal points from the inside end of the edge to the outside end (outward), split along its
   shorter diagonal.

DC with one vertex per cell is *not* guaranteed manifold (a cell crossed by two sheets gets one
vertex); the output is returned as it is and callers report it with ``check_invariants``.
The narrow-band SDF of :func:`prs_jax.coarse.signed_distance_grid` is clamped at ``±band``;
central differences at crossing cells read points up to ``(sqrt(3) + 1) λ`` from the surface,
so pass ``band >= 3λ`` for exact gradients (the benchmark does).
"""

from __future__ import annotations

import numpy as np

__all__ = ["dual_contouring", "quads_to_triangles", "sign_change_quads", "sign_grid", "trilinear"]

# cells around an edge along axis a, as offsets along the two other axes (b, c) = (a+1, a+2)
# mod 3, counter-clockwise about +e_a (e_b x e_c = e_a)
_RING = np.array([[-1, -1], [0, -1], [0, 0], [-1, 0]])


def trilinear(values: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Trilinear interpolation of ``values`` f[nx, ny, nz, ...] at index-space ``points``
    f64[P, 3] (clamped to the grid)."""
    shape = np.asarray(values.shape[:3])
    base = np.clip(np.floor(points).astype(np.int64), 0, shape - 2)
    frac = np.clip(points - base, 0.0, 1.0)
    out = 0.0
    for dx in (0, 1):
        wx = frac[:, 0] if dx else 1.0 - frac[:, 0]
        for dy in (0, 1):
            wy = frac[:, 1] if dy else 1.0 - frac[:, 1]
            for dz in (0, 1):
                wz = frac[:, 2] if dz else 1.0 - frac[:, 2]
                w = wx * wy * wz
                v = values[base[:, 0] + dx, base[:, 1] + dy, base[:, 2] + dz]
                out = out + (w.reshape((-1,) + (1,) * (v.ndim - 1)) * v)
    return out


def dual_contouring(sdf_grid, origin, voxel_size, *, mc_verts=None, mc_faces=None,
                    regularization: float = 0.05, **params):
    """Dual contouring of the zero level set (see the module docstring).

    Args:
      sdf_grid: f[nx, ny, nz] signed distance, negative inside (world units).
      origin: f64[3] position of ``sdf_grid[0, 0, 0]``; voxel_size: λ.
      mc_verts, mc_faces: ignored (the common baseline signature).
      regularization: eps of the QEF, in units of squared unit normals (a cell's A^T A has
        trace = its number of crossings); pulls under-determined directions (flat regions, along
        a sharp edge) towards the mass point.

    Returns:
      verts f64[V, 3] (world), faces i32[F, 3] outward; may be non-manifold.

    Raises:
      ValueError: no sign change in the grid.
    """
    g, inside = sign_grid(sdf_grid, voxel_size)
    n = np.asarray(g.shape)
    n_cells = n - 1
    grad = np.stack(np.gradient(g), axis=-1)  # [nx, ny, nz, 3], world units per index step

    quads = sign_change_quads(inside)
    node, axis = quads["node"], quads["axis"]
    e = np.eye(3, dtype=np.int64)[axis]
    g0 = g[node[:, 0], node[:, 1], node[:, 2]]
    g1 = g[node[:, 0] + e[:, 0], node[:, 1] + e[:, 1], node[:, 2] + e[:, 2]]
    points = node.astype(np.float64)
    points[np.arange(len(node)), axis] += g0 / (g0 - g1)
    normals = trilinear(grad, points)
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-30)
    quad_cells = quads["cells"]
    valid_cell = quads["valid"]

    # Hermite data -> per-cell QEF sums (each crossing belongs to the (up to 4) cells around it)
    lin = np.ravel_multi_index(tuple(np.clip(quad_cells, 0, n_cells - 1).reshape(-1, 3).T),
                               tuple(n_cells)).reshape(-1, 4)
    keep = valid_cell.reshape(-1)
    owner = lin.reshape(-1)[keep]
    edge_of = np.repeat(np.arange(len(points)), 4)[keep]
    cell_lin, cell_of = np.unique(owner, return_inverse=True)
    nc = len(cell_lin)
    nn = normals[edge_of]
    pp = points[edge_of]
    ata = np.zeros((nc, 3, 3))
    atb = np.zeros((nc, 3))
    for i in range(3):
        atb[:, i] = np.bincount(cell_of, nn[:, i] * np.einsum("ij,ij->i", nn, pp), minlength=nc)
        for j in range(i, 3):
            ata[:, i, j] = ata[:, j, i] = np.bincount(cell_of, nn[:, i] * nn[:, j], minlength=nc)
    count = np.bincount(cell_of, minlength=nc).astype(np.float64)
    mass = np.stack([np.bincount(cell_of, pp[:, i], minlength=nc) for i in range(3)], 1)
    mass /= count[:, None]
    rhs = atb - np.einsum("nij,nj->ni", ata, mass)
    lhs = ata + regularization * np.eye(3)[None]
    x = mass + np.linalg.solve(lhs, rhs[..., None])[..., 0]
    cell_idx = np.stack(np.unravel_index(cell_lin, tuple(n_cells)), axis=1).astype(np.float64)
    x = np.clip(x, cell_idx, cell_idx + 1.0)

    faces = quads_to_triangles(quads, cell_lin, x, n_cells)
    verts = np.asarray(origin, np.float64)[None, :] + voxel_size * x
    return verts, faces


def sign_grid(sdf_grid, voxel_size: float) -> tuple[np.ndarray, np.ndarray]:
    """``(g f64[nx, ny, nz], inside bool[...])``: the grid with exact zeros nudged outward by
    1e-9·λ (no crossing on a grid node) and its node signs. Raises ValueError when no node
    pair changes sign."""
    g = np.asarray(sdf_grid, np.float64)
    g = np.where(g == 0.0, 1e-9 * voxel_size, g)
    inside = g < 0
    if inside.all() or not inside.any():
        raise ValueError("SDF grid has no sign change; the surface is outside the grid or empty")
    return g, inside


def sign_change_quads(inside: np.ndarray) -> dict:
    """The dual quads of a sign grid: one per grid edge whose ends differ in sign.

    Args:
      inside: bool[nx, ny, nz] node signs (True inside).

    Returns a dict of numpy arrays, one row per sign-changing edge (E of them):
      ``node`` i64[E, 3] the edge's lower end; ``axis`` i64[E] its direction;
      ``cells`` i64[E, 4, 3] the four cells around it, counter-clockwise about +axis (may lie
      outside the grid at its border); ``valid`` bool[E, 4] which of them exist;
      ``complete`` bool[E] all four exist; ``inside_low`` bool[E] the lower end is inside.
    """
    n_cells = np.asarray(inside.shape) - 1
    nodes, axes, cells = [], [], []
    for a in range(3):
        b, c = (a + 1) % 3, (a + 2) % 3
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[a], hi[a] = slice(0, -1), slice(1, None)
        node = np.argwhere(inside[tuple(lo)] != inside[tuple(hi)])  # [E, 3] lower end
        ring = np.repeat(node[:, None, :], 4, axis=1)  # [E, 4, 3]
        ring[:, :, b] += _RING[None, :, 0]
        ring[:, :, c] += _RING[None, :, 1]
        nodes.append(node)
        axes.append(np.full(len(node), a, np.int64))
        cells.append(ring)
    node = np.concatenate(nodes)
    cells = np.concatenate(cells)
    valid = np.all((cells >= 0) & (cells < n_cells), axis=-1)
    return dict(node=node, axis=np.concatenate(axes), cells=cells, valid=valid,
                complete=valid.all(axis=1), inside_low=inside[node[:, 0], node[:, 1], node[:, 2]])


def quads_to_triangles(quads: dict, cell_lin: np.ndarray, cell_vertex: np.ndarray,
                       n_cells) -> np.ndarray:
    """Triangles of the complete quads of :func:`sign_change_quads`, outward.

    Args:
      quads: :func:`sign_change_quads`.
      cell_lin: i64[C] sorted linear (C-order) indices of the cells that have a vertex; every
        cell of a complete quad must be among them.
      cell_vertex: f64[C, 3] those cells' vertices (any units; used for the diagonal choice).
      n_cells: the grid's cell counts (nx-1, ny-1, nz-1).

    Returns:
      i32[2Q, 3]: each quad split along its shorter diagonal, normals pointing from the inside
      end of the edge to the outside end.
    """
    full = quads["complete"]
    lin = np.ravel_multi_index(tuple(quads["cells"][full].reshape(-1, 3).T),
                               tuple(int(n) for n in n_cells)).reshape(-1, 4)
    vid = np.searchsorted(cell_lin, lin)  # [Q, 4]
    if len(lin) and not np.array_equal(cell_lin[np.minimum(vid, len(cell_lin) - 1)], lin):
        raise ValueError("quads_to_triangles: a quad's cell has no vertex")
    flip = ~quads["inside_low"][full]
    vid[flip] = vid[flip][:, ::-1]
    x = cell_vertex
    d02 = np.linalg.norm(x[vid[:, 0]] - x[vid[:, 2]], axis=1)
    d13 = np.linalg.norm(x[vid[:, 1]] - x[vid[:, 3]], axis=1)
    short02 = d02 <= d13
    t1 = np.where(short02[:, None], vid[:, [0, 1, 2]], vid[:, [0, 1, 3]])
    t2 = np.where(short02[:, None], vid[:, [0, 2, 3]], vid[:, [1, 2, 3]])
    return np.concatenate([t1, t2]).astype(np.int32)
