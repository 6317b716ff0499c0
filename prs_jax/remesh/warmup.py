"""Compile the edit stages in the background while the priors run.

A new process (every ``prs remesh`` call) traces, lowers and compiles the jitted edit stages
(snap, flip sets, postprocess; the topology and the final invariant check are numpy) on first use: about 12 s of
XLA compilation at 100k faces with an empty compilation cache, and 2-3 s of tracing, lowering
and cache loading with a warm one. All of it depends only on the mesh's padded capacities and
the run's static settings, which are known as soon as the input is prepared, so
:class:`StageWarmup` starts it then, on one background thread, while the main thread computes
the priors (network inference and the host-side refinement). Each stage is called once on an
*empty* mesh of the same capacities (no vertices, no faces, zero iterations): that fills jit's
in-memory cache for exactly the signature the pipeline calls later, and costs almost no run time.

The pipeline calls :meth:`StageWarmup.ready` before each stage: it waits until that stage's
program is compiled, so the main thread never compiles the same program a second time beside
the background one. A warm-up is only a cache fill: if it fails, or a later call's signature
differs, the stage compiles in the main thread as it would have anyway, with the same result.
"""

from __future__ import annotations

import threading

import jax
import numpy as np

from prs_jax.mesh.padded import PaddedMesh, allocate, bucket_capacity
from prs_jax.mesh.topology import host_topology
from prs_jax.params import TRUNCATION
from prs_jax.remesh.flip import flip_iterations
from prs_jax.remesh.postprocess import postprocess_loop
from prs_jax.remesh.snap import snap_vertices

STAGES = ("topology", "snap", "flip", "post")
"""The stages :meth:`StageWarmup.ready` knows. "flip" and "post" run one program
(:func:`~prs_jax.remesh.edit_loop.edit_loop`): whichever is compiled first serves both."""


def empty_like(mesh: PaddedMesh) -> PaddedMesh:
    """A mesh with ``mesh``'s capacities and no vertices or faces (host arrays put on the device
    the way :func:`~prs_jax.mesh.padded.allocate` does, so the avals match)."""
    vc, fc = mesh.vert_capacity, mesh.face_capacity
    verts, faces, zero = jax.device_put((np.zeros((vc, 3), np.float32), np.full((fc, 3), vc, np.int32),
                                         np.int32(0)))
    return PaddedMesh(verts=verts, faces=faces, n_verts=zero, n_faces=zero, error=zero,
                      edge_capacity=mesh.edge_capacity)


class StageWarmup:
    """Background compilation of the edit stages for one prepared mesh and config.

    ``StageWarmup(verts, faces, lam, config)`` starts the thread; :meth:`ready` (stage name in
    :data:`STAGES`) blocks until that stage is compiled or the warm-up gave up. ``enabled=False``
    makes every ``ready`` return at once (nothing runs in the background).
    """

    def __init__(self, verts, faces, lam: float, config, *, enabled: bool = True, face_count: int | None = None,
                 log=None):
        self._done = {name: threading.Event() for name in STAGES}
        self.capacity = None      # (vert, face) capacities compiled for, when face_count was given
        self.error: BaseException | None = None
        self._log = log
        self._said = False
        if not enabled:
            for event in self._done.values():
                event.set()
            self._thread = None
            return
        # capacities only: allocate on the host, then empty it. ``face_count``: the faces the
        # stages will see when it is not the input's (after the collapse: its target)
        if face_count is None:
            self._mesh = empty_like(allocate(verts, faces))
        else:
            fc = bucket_capacity(face_count)
            vc = max(bucket_capacity(face_count // 2 + 2), (3 * fc) // 4)
            self._mesh = empty_like(allocate(verts, faces, vert_capacity=vc, face_capacity=fc))
            self.capacity = (vc, fc)
        self._lam = float(lam)
        self._config = config
        self._thread = threading.Thread(target=self._run, name="prs-stage-warmup", daemon=True)
        self._thread.start()

    def ready(self, stage: str) -> None:
        """Wait until ``stage``'s program is compiled (or the warm-up stopped); a wait longer
        than a second is said once (a first call compiles for seconds with no other sign)."""
        if not self._done[stage].wait(1.0):
            if self._log is not None and not self._said:
                self._said = True
                self._log(f"{stage}: waiting for the edit stages to compile (a first call at this mesh size; "
                          "later calls load them from the compilation cache)")
            self._done[stage].wait()

    def join(self) -> None:
        if self._thread is not None:
            self._thread.join()

    def _run(self) -> None:
        try:
            self._compile()
        except BaseException as exc:   # a failed warm-up only means compiling later, in the caller
            self.error = exc
        finally:
            for event in self._done.values():
                event.set()

    def _compile(self) -> None:
        cfg, mesh = self._config, self._mesh
        vc = mesh.vert_capacity
        topology = jax.block_until_ready(host_topology(mesh))
        self._done["topology"].set()
        ec = topology.edge_capacity
        if cfg.snap:
            # the same argument kinds as the pipeline's calls: device arrays and Python floats
            d, r, sure = jax.device_put((np.full((vc,), TRUNCATION, np.float32),
                                         np.zeros((vc, 3), np.float32), np.ones((vc,), np.float32)))
            jax.block_until_ready(snap_vertices(mesh, topology, d, r, voxel_size=self._lam,
                                                threshold=cfg.snap_threshold, limits=cfg.limits,
                                                confidence=sure))
        self._done["snap"].set()
        if cfg.flip and cfg.flip_sets > 0:
            score = jax.device_put(np.full((ec,), -np.inf, np.float32))
            jax.block_until_ready(flip_iterations(mesh, topology, score, np.float32(cfg.flip_threshold),
                                                  np.int32(0), limits=cfg.limits))
        self._done["flip"].set()
        if cfg.post:
            protected = jax.device_put(np.zeros((vc,), bool))
            jax.block_until_ready(postprocess_loop(mesh, topology, np.zeros((ec,), bool), protected,
                                                   np.float32(cfg.post_dot), np.int32(0),
                                                   protected_fn=None, limits=cfg.limits))
        self._done["post"].set()


__all__ = ["StageWarmup", "STAGES", "empty_like"]
