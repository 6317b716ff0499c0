"""Flax (linen) modules for the PRS field estimators. They hold parameters and call ``ops``.

* ``DGCNN``: per-vertex distance-to-feature d̂ (λ units, in [0, 4]) and/or direction-to-feature
  r̂ (unit 3-vectors) from patch-local positions (optionally normals), in λ units.
* ``MeshCNN``: per-edge logits of "flipping this edge improves the surface" (s(e) > α_s).
"""
from __future__ import annotations

from typing import Sequence

import flax.linen as nn
import jax.numpy as jnp

from prs_jax.nn import ops
from prs_jax.params import TRUNCATION  # ε = 4λ


class EdgeConvLayer(nn.Module):
    """Parameters of one ``ops.edge_conv`` (h = leaky_relu(W_s x_i + W_d (x_j - x_i) + b))."""

    features: int
    factored: bool = True

    @nn.compact
    def __call__(self, x, *, neighbors):
        c = x.shape[-1]
        init = nn.initializers.variance_scaling(1.0, "fan_in", "truncated_normal")
        w_s = self.param("weight_self", lambda k, s: init(k, s) / jnp.sqrt(2.0), (c, self.features))
        w_d = self.param("weight_diff", lambda k, s: init(k, s) / jnp.sqrt(2.0), (c, self.features))
        b = self.param("bias", nn.initializers.zeros, (self.features,))
        return ops.edge_conv(x, neighbors=neighbors, weight_self=w_s, weight_diff=w_d, bias=b,
                             factored=self.factored)


class DGCNN(nn.Module):
    """DGCNN-style per-vertex regressor.

    depth blocks of [k-NN graph -> EdgeConv(width) -> pointwise Dense(width)], the block outputs
    concatenated, a global (masked max) feature appended, then an MLP head per output.
    ``dynamic=True`` recomputes the k-NN graph in feature space before every block after the
    first (DGCNN); otherwise the xyz graph is used throughout (pass it precomputed as
    ``neighbors`` to skip the O(N^2) ``ops.knn``).
    """

    depth: int = 4
    width: int = 64
    k: int = 16
    heads: Sequence[str] = ("distance",)
    dynamic: bool = False
    factored: bool = True
    use_normals: bool = False
    head_width: int = 128
    # three more inputs per vertex: max / mean / signed mean turning angle of its mesh edges
    # (ops.vertex_dihedral_stats); needs normals, edge_quads and edge_mask
    dihedral_stats: bool = False
    # two more: the distance to the opposite surface behind / in front of the vertex, in λ
    # (ops.vertex_wall_thickness: thin shells and narrow slots); needs normals only
    wall_thickness: bool = False

    @nn.compact
    def __call__(self, verts, *, mask, normals=None, neighbors=None, edge_quads=None, edge_mask=None):
        """verts f[B, N, 3], mask bool[B, N], normals f[B, N, 3] | None, neighbors i32[B, N, k] | None,
        edge_quads i32[B, E, 4] and edge_mask bool[B, E] (only with ``dihedral_stats``).

        Returns {'distance': f[B, N] in [0, 4], 'direction': f[B, N, 3] unit, 'band_logit': f[B, N]}
        (the requested heads); padded rows are 0.
        """
        x = verts
        if self.use_normals:
            x = jnp.concatenate([verts, normals], axis=-1)  # [B, N, 6]
        if self.dihedral_stats:
            if normals is None or edge_quads is None or edge_mask is None:
                raise ValueError("DGCNN(dihedral_stats=True) needs normals, edge_quads and edge_mask")
            stats = ops.vertex_dihedral_stats(verts, normals=normals, edge_quads=edge_quads, edge_mask=edge_mask)
            x = jnp.concatenate([x, jnp.where(mask[..., None], stats, 0.0)], axis=-1)
        if self.wall_thickness:
            if normals is None:
                raise ValueError("DGCNN(wall_thickness=True) needs normals")
            x = jnp.concatenate([x, ops.vertex_wall_thickness(verts, normals=normals, mask=mask)], axis=-1)
        if neighbors is None:
            neighbors = ops.knn(verts, mask=mask, k=self.k)  # [B, N, k]
        m = mask[..., None]
        feats = []
        for i in range(self.depth):
            nbr = ops.knn(x, mask=mask, k=self.k) if (self.dynamic and i > 0) else neighbors
            x = EdgeConvLayer(self.width, self.factored, name=f"edge_conv_{i}")(x, neighbors=nbr)
            x = nn.leaky_relu(nn.Dense(self.width, name=f"point_{i}")(x), 0.2)  # [B, N, W]
            x = jnp.where(m, x, 0.0)
            feats.append(x)
        h = jnp.concatenate(feats, axis=-1)  # [B, N, depth*W]
        g = nn.leaky_relu(nn.Dense(2 * self.width, name="global")(h), 0.2)
        g = ops.masked_max(g, mask=mask)  # [B, 2W]
        h = jnp.concatenate([h, jnp.broadcast_to(g[:, None, :], h.shape[:2] + g.shape[-1:])], -1)
        out = {}
        for head in self.heads:
            z = nn.leaky_relu(nn.Dense(self.head_width, name=f"{head}_hidden")(h), 0.2)
            if head == "distance":
                z = nn.Dense(1, name="distance_out")(z)[..., 0]
                # ε·sigmoid: bounded to (0, ε) with a gradient everywhere. A clipped softplus
                # has zero gradient above ε, and with 70% of training vertices at d = ε the
                # whole head saturated there and stopped learning (seen in the first run).
                out["distance"] = jnp.where(mask, TRUNCATION * nn.sigmoid(z), 0.0)
            elif head == "direction":
                z = nn.Dense(3, name="direction_out")(z)
                out["direction"] = jnp.where(m, ops.safe_normalize(z), 0.0)
            elif head == "band":
                # logit of P(d <= band radius); sigmoid at inference (fused as a probability)
                z = nn.Dense(1, name="band_out")(z)[..., 0]
                out["band_logit"] = jnp.where(mask, z, 0.0)
            else:
                raise ValueError(f"unknown DGCNN head {head!r} (expected 'distance', 'direction' or 'band')")
        return out


class MeshConvLayer(nn.Module):
    """Parameters of one ``ops.mesh_conv``."""

    features: int

    @nn.compact
    def __call__(self, x, *, edge_neighbors):
        c = x.shape[-1]
        init = nn.initializers.variance_scaling(1.0, "fan_in", "truncated_normal", in_axis=(0, 1), out_axis=2)
        w = self.param("weight", init, (5, c, self.features))
        b = self.param("bias", nn.initializers.zeros, (self.features,))
        return ops.mesh_conv(x, edge_neighbors=edge_neighbors, weight=w, bias=b)


class MeshCNN(nn.Module):
    """MeshCNN U-Net for per-edge surface-improvement logits.

    Encoder level i: two MeshConv(widths[i]) with a residual; then, if ``pool_to`` has an entry
    for this level, ``ops.mesh_pool`` down to pool_to[i] edges. The decoder mirrors it with
    ``ops.mesh_unpool`` and skip concatenation. ``pool_to=None`` means no pooling (the paper pools
    2280 -> 1200 edges once).
    """

    widths: Sequence[int] = (32, 64, 64)
    pool_to: Sequence[int] | None = None
    max_degree: int = 16

    @nn.compact
    def __call__(self, verts, *, edge_quads, edge_neighbors, edge_mask):
        """verts f[B, V, 3]; edge_quads, edge_neighbors i32[B, E, 4]; edge_mask bool[B, E] -> f[B, E]."""
        n_verts = verts.shape[1]
        x = ops.mesh_edge_features(verts, edge_quads=edge_quads, edge_mask=edge_mask)  # [B, E, 5]
        pools = list(self.pool_to or ())
        levels = []
        nbrs, emask = edge_neighbors, edge_mask
        quads = edge_quads
        for i, w in enumerate(self.widths):
            y = nn.leaky_relu(MeshConvLayer(w, name=f"enc_{i}_a")(x, edge_neighbors=nbrs), 0.2)
            y = y + nn.leaky_relu(MeshConvLayer(w, name=f"enc_{i}_b")(y, edge_neighbors=nbrs), 0.2)
            x = jnp.where(emask[..., None], y, 0.0)
            if i < len(pools):
                levels.append((x, nbrs, emask))
                x, info = ops.mesh_pool(x, edge_quads=quads, edge_neighbors=nbrs, edge_mask=emask,
                                        n_verts=n_verts, target_edges=int(pools[i]), max_degree=self.max_degree)
                levels[-1] = levels[-1] + (info,)
                nbrs, emask = info.edge_neighbors, info.edge_mask
                quads = info.edge_ends  # pooled endpoints: all a further pooling level needs
        for j in reversed(range(len(levels))):
            skip, nbrs, emask, info = levels[j]
            x = ops.mesh_unpool(x, edge_to_pooled=info.edge_to_pooled)  # [B, E_j, C]
            x = jnp.concatenate([x, skip], axis=-1)
            x = nn.leaky_relu(MeshConvLayer(skip.shape[-1], name=f"dec_{j}")(x, edge_neighbors=nbrs), 0.2)
            x = jnp.where(emask[..., None], x, 0.0)
        logits = nn.Dense(1, name="flip_out")(nn.leaky_relu(nn.Dense(self.widths[0], name="flip_hidden")(x), 0.2))
        return jnp.where(edge_mask, logits[..., 0], 0.0)
