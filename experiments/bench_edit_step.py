"""Where one flip or postprocess iteration spends its time, and what e435805..7034e43 changed there.

    .venv/bin/python experiments/bench_edit_step.py --faces 100000 --out experiments/results/bench_edit_step.md

An MC33 mesh of test shape 0 with about ``--faces`` faces (the bench_cli input) is remeshed once
with the shipped priors; on its output (the mesh the postprocess converges on) and on the input,
the pieces of an iteration are timed in one process, each jitted, medians of ``--repeats``
calls after a warm-up call. Pairs measured in the same run, the earlier way first:

* the topology after a few flips: ``compute_topology`` (three radix-sort passes over the
  half-edges) against the update of ``remesh.flip._flipped_topology`` (same arrays, checked);
* the postprocess's independent set on the 2-ring: all edges (explicit conflict lists) against
  the gathered candidates (same set, checked);
* misaligned faces: the ``[Fc, 3, 3]`` gather with a reduction over the axis of 3 against one
  coordinate at a time.

Then whole iterations: ``edit_loop`` in postprocess mode (to its fixed point) and in flip mode
(bending scores), as the pipeline calls them.
"""

from __future__ import annotations

import argparse
import importlib
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from perf_common import make_input  # the perf scripts' shared helpers

REPO = Path(__file__).resolve().parents[1]

from prs_jax.mesh.padded import allocate  # noqa: E402
from prs_jax.mesh.topology import compute_topology  # noqa: E402
from prs_jax.results import write_markdown  # noqa: E402

F = importlib.import_module("prs_jax.remesh.flip")
P = importlib.import_module("prs_jax.remesh.postprocess")
E = importlib.import_module("prs_jax.remesh.edit_loop")


def timed(fn, *args, repeats: int):
    out = fn(*args)
    jax.block_until_ready(out)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t)
    return out, 1e3 * float(np.median(times))


def misaligned_gather3(mesh, topology, dot_threshold=0.95):
    """The formula before 7034e43 (reference)."""
    fc = mesh.face_capacity
    normals = P._padded_normals(mesh)
    other = P._other_face(topology, topology.face_edges, jnp.arange(fc)[:, None])
    has = other < fc
    dots = jnp.where(has, jnp.sum(normals[:fc, None, :] * normals[other], -1), -jnp.inf)
    best = jnp.max(dots, axis=1)
    return mesh.face_mask & jnp.any(has, axis=1) & (best < dot_threshold), best


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--faces", type=int, default=100_000)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--out", default="experiments/results/bench_edit_step.md")
    args = ap.parse_args(argv)

    import trimesh

    from prs_jax.priors import load_priors_dir
    from prs_jax.priors.bending import bending_improvement
    from prs_jax.priors.providers import LearnedProvider
    from prs_jax.remesh.invariants import RemeshLimits
    from prs_jax.remesh.pipeline import RemeshConfig, aligned_scores, remesh

    work = Path(tempfile.mkdtemp(prefix="prs_bench_edit_"))
    path, n_faces, res = make_input(work, args.faces, 0)
    m = trimesh.load(path, process=False)
    v_in, f_in = np.asarray(m.vertices), np.asarray(m.faces)
    fields, flip = load_priors_dir(None, need_flip=False)
    out = remesh(v_in, f_in, LearnedProvider(fields, flip, show_progress=False), RemeshConfig(),
                 log=lambda *a: None)
    limits = RemeshLimits()
    rows, checks = [], []

    def row(what, ms, ref=None, note=""):
        rows.append(f"| {what} | {ms:.1f} | {'' if ref is None else f'{ref / ms:.2f}x'} | {note} |")
        print(rows[-1], flush=True)

    post_mesh = allocate(np.asarray(out["verts"], np.float32), np.asarray(out["faces"], np.int32))
    topo = jax.jit(compute_topology)(post_mesh)
    ec = topo.edge_capacity

    # a postprocess-sized set of flips: an iteration's picks on the output mesh would be none
    # (it is converged), so flip an independent set of ~200 random valid edges instead
    rng = np.random.default_rng(0)
    score = jnp.asarray(rng.uniform(size=ec).astype(np.float32))

    @jax.jit
    def few_flips(mesh, t, s):
        ok, _ = F.flip_validity(mesh, t, limits=limits)
        cand = ok & t.edge_mask & (s > 1.0 - 400.0 / t.edge_capacity)
        picked = F.independent_edge_set(s, cand, t)
        return F.resolve_simultaneous_flips(mesh, t, picked, s, limits=limits)

    sel = few_flips(post_mesh, topo, score)
    flipped = jax.jit(F.flip_edges)(post_mesh, topo, sel)
    sel_i = sel & topo.interior_edge_mask
    full, t_sort = timed(jax.jit(compute_topology), flipped, repeats=args.repeats)
    upd, t_upd = timed(jax.jit(F._flipped_topology), topo, flipped, sel_i, repeats=args.repeats)
    same = all(np.array_equal(np.asarray(getattr(full, k)), np.asarray(getattr(upd, k)))
               for k in full.__dataclass_fields__)
    checks.append(f"topology update equals the sort after {int(sel.sum())} flips: {same}")
    row("topology, sorted (compute_topology)", t_sort)
    row(f"topology, updated after {int(sel.sum())} flips", t_upd, t_sort)

    mis, _ = jax.jit(lambda m_, t_: P.misaligned_faces(m_, t_, 0.95))(post_mesh, topo)
    f0, f1 = topo.edge_faces[:, 0], topo.edge_faces[:, 1]
    mis_pad = jnp.concatenate([mis, jnp.zeros((1,), bool)])
    proposed = topo.edge_mask & (mis_pad[f0] | mis_pad[f1])
    ok, _ = jax.jit(lambda m_, t_, w: F.flip_validity(m_, t_, limits=limits, where=w))(post_mesh, topo, proposed)
    cand = proposed & ok
    conflicts = F.second_ring_conflicts(topo)
    a, t_full = timed(jax.jit(lambda s, c, t_: F.independent_edge_set(s, c, t_, conflicts=conflicts)),
                      score, cand, topo, repeats=args.repeats)
    b, t_comp = timed(jax.jit(lambda s, c, t_: F.independent_edge_set(s, c, t_, ring=2)),
                      score, cand, topo, repeats=args.repeats)
    checks.append(f"independent sets equal ({int(cand.sum())} candidates): {bool(jnp.all(a == b))}")
    row("independent set, 2-ring, all edges", t_full)
    row(f"independent set, 2-ring, {int(cand.sum())} candidates gathered", t_comp, t_full)

    (m_old, _), t_old = timed(jax.jit(misaligned_gather3), post_mesh, topo, repeats=args.repeats)
    (m_new, _), t_new = timed(jax.jit(lambda m_, t_: P.misaligned_faces(m_, t_, 0.95)), post_mesh, topo,
                              repeats=args.repeats)
    checks.append(f"misaligned faces: {int(m_new.sum())} now, {int(m_old.sum())} by the old formula "
                  f"({int(jnp.sum(m_new != m_old))} differ)")
    row("misaligned faces, [Fc, 3, 3] gather", t_old)
    row("misaligned faces, one coordinate at a time", t_new, t_old)

    zeros_e = np.zeros((ec,), np.float32)
    zeros_b = np.zeros((ec,), bool)
    zeros_v = np.zeros((post_mesh.vert_capacity,), bool)
    (_, rep), t_post = timed(lambda *a_: E.edit_loop(*a_, limits=limits), flipped, full, zeros_e, zeros_b,
                             zeros_v, np.float32(0.95), np.int32(20), np.bool_(True), repeats=args.repeats)
    row(f"edit_loop postprocess to its fixed point ({int(rep.iterations)} iterations, "
        f"{int(rep.applied)} flips)", t_post)

    in_mesh = allocate(np.asarray(v_in, np.float32), np.asarray(f_in, np.int32))
    in_topo = jax.jit(compute_topology)(in_mesh)
    lam = float(out["voxel_size"])
    t = time.perf_counter()
    e_b, s_b = bending_improvement(v_in, f_in, lam)
    t_bend = 1e3 * (time.perf_counter() - t)
    t = time.perf_counter()
    bending_improvement(v_in, f_in, lam, topology=in_topo)
    t_bend_topo = 1e3 * (time.perf_counter() - t)
    row("bending scores, own topology (host)", t_bend)
    row("bending scores, the loop's topology (host)", t_bend_topo, t_bend)
    s_in = aligned_scores(e_b, s_b, in_topo)
    (_, rep), t_flip = timed(lambda *a_: E.edit_loop(*a_, limits=limits), in_mesh, in_topo, s_in, zeros_b,
                             np.zeros((in_mesh.vert_capacity,), bool), np.float32(0.0), np.int32(20),
                             np.bool_(False), repeats=args.repeats)
    row(f"edit_loop one flip set on the input ({int(rep.iterations)} iterations, {int(rep.applied)} flips)",
        t_flip)

    lines = ["| piece | ms (median) | speed-up vs the row above | note |", "| --- | ---: | ---: | --- |",
             *rows, "", "Checks: " + "; ".join(checks) + "."]
    write_markdown(args.out, "One flip / postprocess iteration's pieces",
                   f"MC33 mesh of test:0 with {n_faces} faces (res {res}), remeshed once with the shipped "
                   f"priors; pieces timed on its output (edge capacity {ec}), the flip set on its input; "
                   f"jitted, medians of {args.repeats} after a warm-up, this machine (2 CPU cores). "
                   "Ratios are against the earlier way in the row above, measured in the same run.",
                   "\n".join(lines), argv=argv)
    print("\n".join(checks))


if __name__ == "__main__":
    main()
