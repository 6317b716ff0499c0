"""What the remeshing stages get from the priors: :class:`FeatureFields` (per vertex, in λ) and
the :class:`FieldProvider` interface that providers implement (the oracle and learned ones live
in :mod:`prs_jax.priors.providers`, a layer above).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from prs_jax.mesh import MeshError
from prs_jax.params import PAPER

__all__ = ["FeatureFields", "FieldProvider"]


@dataclasses.dataclass(frozen=True)
class FeatureFields:
    """The fields a provider gives the snap, on the prepared mesh's vertices (host numpy).

    Attributes:
      distance: ``f32[V]`` distance to the nearest feature, in λ (truncated at ε).
      direction: ``f32[V, 3]`` unit direction towards it (0 where unknown).
      distance_spread: ``f32[V]`` or None: the fusion spread (a confidence) of learned fields.
      refined: ``bool[V]`` or None: vertices whose target the geometric refinement replaced.
      learned_distance, learned_direction: the network's fused fields as it predicted them (before
        the band head's gate and the refinement), or None.
      band_probability: ``f32[V]`` or None: P(d <= 2λ) from a prior with a band head, calibrated
        by its card's map where it has one (``--save-fields`` writes it; the snap decisions use
        the head's own probability and threshold, so the map never changes a mesh).
      stats: anything else the provider reports (patch counts, seconds).
    """

    distance: np.ndarray
    direction: np.ndarray
    distance_spread: np.ndarray | None = None
    refined: np.ndarray | None = None
    learned_distance: np.ndarray | None = None
    learned_direction: np.ndarray | None = None
    band_probability: np.ndarray | None = None
    stats: dict = dataclasses.field(default_factory=dict)

    @classmethod
    def coerce(cls, value, n_verts: int) -> "FeatureFields":
        """Accept :class:`FeatureFields` or a dict with at least ``distance`` and ``direction``
        (what user-written providers may return), and check the shapes (one-line errors)."""
        if isinstance(value, dict):
            if "distance" not in value or "direction" not in value:
                raise ValueError("a field provider must return distance and direction")
            names = {f.name for f in dataclasses.fields(cls)} - {"stats"}
            value = cls(**{k: v for k, v in value.items() if k in names},
                        stats={k: v for k, v in value.items() if k not in names})
        d, r = np.asarray(value.distance), np.asarray(value.direction)
        if d.shape != (n_verts,) or r.shape != (n_verts, 3):
            raise ValueError(f"fields must be distance f32[{n_verts}] and direction f32[{n_verts}, 3], "
                             f"got {d.shape} and {r.shape}")
        bad = ~np.isfinite(d)
        if n_verts and bad.mean() > 0.5:
            # a broken prior (weights that parse but compute NaN) would otherwise remesh nothing
            # and exit 0: stop with what is wrong
            raise MeshError(f"the priors gave no finite distance for {100 * bad.mean():.0f}% of the "
                            f"{n_verts} vertices; the weights are damaged or do not fit this mesh "
                            "(check them with prs eval-priors, or retrain)")
        return value

    def arrays(self) -> dict:
        """The per-vertex arrays that are present, by name (for saving)."""
        return {f.name: np.asarray(getattr(self, f.name)) for f in dataclasses.fields(self)
                if f.name != "stats" and getattr(self, f.name) is not None}


class FieldProvider:
    """Interface: ``fields(verts, faces, lam) -> FeatureFields`` and
    ``improvement(verts, faces, lam) -> (edges i64[E, 2], scores f32[E])``.

    An ``improvement`` that takes a keyword ``topology`` is also given the
    :class:`~prs_jax.mesh.MeshTopology` of the padded mesh (on the device) whose first rows are
    ``verts`` and ``faces``, so it need not compute the edges again (the bending scores use it)."""

    flip_threshold: float = PAPER.flip_stop
    name = "provider"

    def fields(self, verts, faces, lam) -> FeatureFields:  # pragma: no cover - interface
        raise NotImplementedError

    def improvement(self, verts, faces, lam, *, topology=None) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError  # pragma: no cover

    def corners(self, verts, faces, lam) -> np.ndarray | None:
        """Feature corners ``f[K, 3]`` (where three or more feature curves meet, or a curve
        ends), in world units, or None when the provider does not know them."""
        return None

    def for_config(self, config) -> "FieldProvider":
        """This provider adapted to one run's settings (a
        :class:`~prs_jax.remesh.config.RemeshConfig`: its seed, the snap band); providers
        without such settings return themselves."""
        return self
