"""Losses of the PRS field estimators (pure, jittable; masked means divide by the mask sum).

Distances are in λ units and truncated at ε = 4 (``TRUNCATION``).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import optax

from prs_jax.nn import ops
from prs_jax.params import PAPER, TRUNCATION

FLIP_THRESHOLD = PAPER.flip_label_threshold  # α_s


def distance_loss(pred, target, *, vertex_mask, edges, cot_weights, edge_mask, log_eps: float = 1e-2,
                  laplacian_weight: float = 0.1, use_log: bool = True):
    """Eq. 5: L2(log(d + eps), log(d̂ + eps)) + laplacian_weight * L_lap (eqs. 6-7).

    pred, target: f[B, V]; vertex_mask: bool[B, V]; edges: i32[B, E, 2]; cot_weights: f[B, E];
    edge_mask: bool[B, E]. Both terms are means over real vertices. ``use_log=False`` gives the
    plain L2 ablation. Returns (loss, {'l2': ., 'lap': .}).
    """
    if use_log:
        a, b = jnp.log(pred + log_eps), jnp.log(target + log_eps)
    else:
        a, b = pred, target
    l2 = ops.masked_mean((a - b) ** 2, mask=vertex_mask)
    lap = jnp.float32(0.0)
    if laplacian_weight:
        kw = dict(edges=edges, weights=cot_weights, edge_mask=edge_mask, vertex_mask=vertex_mask)
        diff = ops.cotangent_laplacian(target, **kw) - ops.cotangent_laplacian(pred, **kw)
        lap = ops.masked_mean(diff**2, mask=vertex_mask)
    return l2 + laplacian_weight * lap, {"l2": l2, "lap": lap}


def direction_loss(pred, target, *, vertex_mask, distance):
    """Mean squared error |r - r̂|^2 over real vertices nearer than ε (distance < 4).

    pred, target: f[B, V, 3]; vertex_mask: bool[B, V]; distance: f[B, V] ground truth.
    """
    near = vertex_mask & (distance < TRUNCATION)
    return ops.masked_mean(jnp.sum((pred - target) ** 2, -1), mask=near)


def band_bce(logits, distance, *, vertex_mask, radius: float = 2.0, pos_weight: float = 1.0):
    """BCE of the near-feature band head against labels d <= radius, mean over real vertices.

    logits, distance: f[B, V] (distance: ground truth in λ); vertex_mask: bool[B, V].
    ``pos_weight`` > 1 weights the near vertices up (1: plain BCE, a calibrated probability).
    """
    labels = (distance <= radius).astype(logits.dtype)
    per = -(pos_weight * labels * jax.nn.log_sigmoid(logits) + (1.0 - labels) * jax.nn.log_sigmoid(-logits))
    return ops.masked_mean(per, mask=vertex_mask)


def flip_bce(logits, improvement, *, mask, threshold: float = FLIP_THRESHOLD):
    """BCE of ŝ = sigmoid(logits) against labels improvement > α_s; mean over masked edges."""
    labels = (improvement > threshold).astype(logits.dtype)
    return ops.masked_mean(optax.sigmoid_binary_cross_entropy(logits, labels), mask=mask)


def flip_wce(logits, improvement, *, mask, threshold: float = FLIP_THRESHOLD):
    """Weighted BCE (appendix eq. 9): positives weighted by w = (N - Σ s)/Σ s.

    The paper writes the weight with ŝ; we use the labels s (the usual class-balancing weight, and
    not a function of the prediction), computed per batch over masked edges, without gradient.
    """
    labels = (improvement > threshold).astype(logits.dtype)
    m = mask.astype(logits.dtype)
    n_pos = jnp.sum(labels * m)
    n = jnp.sum(m)
    w = jax.lax.stop_gradient(jnp.where(n_pos > 0, (n - n_pos) / jnp.maximum(n_pos, 1.0), 1.0))
    per = -(w * labels * jax.nn.log_sigmoid(logits) + (1.0 - labels) * jax.nn.log_sigmoid(-logits))
    return ops.masked_mean(per, mask=mask)
