"""The one report every remeshing stage returns: ``stage(mesh, ...) -> (mesh, StageReport)``.

A :class:`StageReport` is a pytree of jnp values, so stages build it inside ``jit`` and
``lax`` loops accumulate it (:meth:`StageReport.merge`); the host turns it into plain numbers
with :meth:`StageReport.to_dict` once, after the stage. ``seconds`` is filled in on the host.
"""

from __future__ import annotations

import dataclasses
import time

import jax
import numpy as np

from prs_jax.remesh.invariants import N_REASONS, reason_counts_to_dict
from prs_jax.runtime import register_pytree_class


def _as_array(value):
    """``value`` as an array: traced and device values as they are, anything else as numpy."""
    return value if isinstance(value, jax.Array) else np.asarray(value)


def _add(a, b):
    """``a + b``; on the host (numpy) when neither is traced. :meth:`StageReport.merge` runs both
    inside ``lax`` loops and in host loops (the flip sets), where an eager jnp add would compile
    a program per shape in every new process."""
    if isinstance(a, jax.core.Tracer) or isinstance(b, jax.core.Tracer):
        return a + b
    return np.asarray(a) + np.asarray(b)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class StageReport:
    """What a stage proposed, rejected and applied.

    Attributes:
      proposed: ``i32[]`` edits proposed (vertices for the snap, edges for flips).
      applied: ``i32[]`` edits applied.
      rejected: ``i32[N_REASONS]`` proposed edits not applied, by
        :class:`~prs_jax.remesh.invariants.Reason`.
      iterations: ``i32[]`` rounds (snap withdrawals) or iterations (flips) run.
      seconds: ``f32[]`` wall time of the stage (set on the host; 0 inside jit).
      extra: stage-specific values (``i32[]`` / ``f32[]`` counts, or per-element arrays such
        as the snap's ``moved bool[Vc]``); scalars are summed by :meth:`merge`.
    """

    proposed: jax.Array
    applied: jax.Array
    rejected: jax.Array
    iterations: jax.Array
    seconds: jax.Array
    extra: dict

    @staticmethod
    def zeros(**extra) -> "StageReport":
        """An empty report whose ``extra`` has the given initial values (for loop carries)."""
        # numpy constants: inside jit they are staged as constants; eagerly, jnp would compile
        # a small program per value in every new process
        return StageReport(proposed=np.int32(0), applied=np.int32(0),
                           rejected=np.zeros((N_REASONS,), np.int32), iterations=np.int32(0),
                           seconds=np.float32(0), extra={k: _as_array(v) for k, v in extra.items()})

    def merge(self, other: "StageReport", **extra) -> "StageReport":
        """The sum of two reports (jittable); ``extra`` entries given here replace the summed
        ones (use it for minima, first values or per-element arrays)."""
        summed = {k: _add(self.extra[k], other.extra[k]) for k in self.extra if k in other.extra}
        summed.update(extra)
        return StageReport(proposed=_add(self.proposed, other.proposed),
                           applied=_add(self.applied, other.applied),
                           rejected=_add(self.rejected, other.rejected),
                           iterations=_add(self.iterations, other.iterations),
                           seconds=_add(self.seconds, other.seconds), extra=summed)

    def with_seconds(self, seconds: float) -> "StageReport":
        return dataclasses.replace(self, seconds=np.float32(seconds))

    def timed_since(self, t0: float) -> "StageReport":
        """This report with ``seconds`` = now − ``t0`` (``time.perf_counter``), taken after the
        stage's device work has finished: JAX dispatches asynchronously, so a clock read right
        after the call would time the dispatch and bill the work to whatever reads it next."""
        jax.block_until_ready(self)
        return self.with_seconds(time.perf_counter() - t0)

    def to_dict(self) -> dict:
        """Host-side plain numbers (not jittable): counts as ints, ``rejected`` as
        ``{reason name: count}``, scalar extras as numbers; per-element arrays are left out."""
        out = dict(proposed=int(self.proposed), applied=int(self.applied),
                   rejected=reason_counts_to_dict(self.rejected), iterations=int(self.iterations),
                   seconds=float(self.seconds))
        for key, value in self.extra.items():
            arr = np.asarray(value)
            if arr.ndim == 0:
                out[key] = arr.item()
            elif key.startswith("rejected") and arr.shape == (N_REASONS,):
                out[key] = reason_counts_to_dict(arr)
        return out


register_pytree_class(StageReport, "StageReport")   # exported programs rebuild it (runtime.exported_jit)


__all__ = ["StageReport"]
