"""Remeshing stages: snap, flips, independent sets, postprocess, on tiny meshes with known answers
and on perturbed real-ish meshes, always through the shared invariant checker."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from prs_jax import mesh as M
from prs_jax import remesh as R
from prs_jax.remesh import Reason
from tests.support import meshes

JIT_MODES = [pytest.param(True, id="jit"), pytest.param(False, id="nojit")]
LIMITS = R.RemeshLimits()
N = 8   # every grid here is N x N vertices, so the jitted stages compile once per shape


# Meshes of the same capacities share every compiled stage: the grids and the icosphere use one
# shape, the tiny meshes (quad, tetrahedron, octahedron) another. This keeps the file fast.
CAPS = dict(vert_capacity=96, face_capacity=128, edge_capacity=256)


def run(fn, *args, jit=True, **kw):
    if jit:
        return jax.jit(fn, static_argnames=tuple(kw))(*args, **kw)
    with jax.disable_jit():
        return fn(*args, **kw)


topo = jax.jit(M.compute_topology)
find_edges = jax.jit(M.find_edges)
face_normals = jax.jit(M.face_normals)
flip_edges = jax.jit(R.flip_edges)


@jax.jit
def _invariants(mesh, strict):
    areas = M.face_areas(mesh)
    mean = jnp.sum(areas) / mesh.n_faces
    return M.check_invariants(mesh, min_area=strict * LIMITS.min_area_rel * mean,
                              min_angle_deg=strict * LIMITS.min_angle_deg)


def faces_of(mesh):
    return np.asarray(mesh.faces[: int(mesh.n_faces)])


def edge_set(mesh, t=None):
    t = topo(mesh) if t is None else t
    return {tuple(e) for e in np.asarray(t.edges[: int(t.n_edges)]).tolist()}


def boundary_set(mesh):
    t = topo(mesh)
    e = np.asarray(t.edges)[np.asarray(t.boundary_edge_mask)]
    return {tuple(x) for x in e.tolist()}


def assert_valid(mesh, reference=None, *, strict=True):
    """Shared invariant check; with a reference, vertex count, Euler characteristic and the
    boundary are unchanged. ``strict`` also applies the remesh needle/area bounds."""
    s = _invariants(mesh, jnp.float32(strict)).summary()
    assert s["valid"], s
    if reference is not None:
        r = _invariants(reference, jnp.float32(0)).summary()
        assert s["n_verts"] == r["n_verts"] and s["n_faces"] == r["n_faces"]
        assert s["euler_characteristic"] == r["euler_characteristic"]
        assert boundary_set(mesh) == boundary_set(reference)
    return s


def grid_mesh(z=None, noise=0.0, seed=0):
    v, f = meshes.grid(N, N, z)
    if noise:
        v = v + np.random.default_rng(seed).normal(scale=noise, size=v.shape)
    return M.allocate(v, f, **CAPS)


def vid(i, j):
    return i * N + j


# ------------------------------------------------------------------------------------- flips
@pytest.mark.parametrize("jit", JIT_MODES)
def test_quad_flip_known_result(jit):
    v, f = meshes.quad()               # faces (0,1,2), (0,2,3); diagonal 0-2 is edge 1
    mesh = M.allocate(v, f)
    t = topo(mesh)
    ok, reason = run(lambda m, tt: R.flip_validity(m, tt, limits=LIMITS), mesh, t, jit=jit)
    assert np.asarray(ok)[:5].tolist() == [False, True, False, False, False]
    assert np.asarray(reason)[1] == Reason.OK
    # edge (0,2): f0 = face 1 = (0,2,3) runs 0->2, so a=0, b=2, c=3, d=1; f0 <- (c,d,b),
    # f1 = face 0 <- (d,c,a)
    flipped = run(R.flip_edges, mesh, t, ok, jit=jit)
    assert faces_of(flipped).tolist() == [[1, 3, 0], [3, 1, 2]]
    nt = topo(flipped)
    assert (1, 3) in edge_set(flipped, nt) and (0, 2) not in edge_set(flipped, nt)
    np.testing.assert_allclose(np.asarray(face_normals(flipped))[:2], [[0, 0, 1], [0, 0, 1]],
                               atol=1e-6)
    assert_valid(flipped, mesh)
    # flipping back restores the original triangulation (as a set of faces)
    ok2, _ = R.flip_validity(flipped, nt, limits=LIMITS)
    back = flip_edges(flipped, nt, ok2)
    assert {tuple(sorted(x)) for x in faces_of(back).tolist()} == {(0, 1, 2), (0, 2, 3)}


def test_boundary_edges_are_rejected():
    v, f = meshes.quad()
    mesh = M.allocate(v, f)
    t = topo(mesh)
    ok, reason = R.flip_validity(mesh, t, limits=LIMITS)
    boundary = np.asarray(t.boundary_edge_mask)
    assert boundary.sum() == 4
    assert np.all(np.asarray(reason)[boundary] == Reason.BOUNDARY)
    assert not np.any(np.asarray(ok)[boundary])
    pad = ~np.asarray(t.edge_mask)
    assert np.all(np.asarray(reason)[pad] == Reason.INACTIVE) and not np.any(np.asarray(ok)[pad])
    # flipping a boundary edge is ignored even if selected
    same = flip_edges(mesh, t, jnp.asarray(boundary))
    assert faces_of(same).tolist() == faces_of(mesh).tolist()


@pytest.mark.parametrize("jit", JIT_MODES)
def test_tetrahedron_every_flip_creates_an_existing_edge(jit):
    v, f = meshes.tetrahedron()
    mesh = M.allocate(v, f)
    t = topo(mesh)
    ok, reason = run(lambda m, tt: R.flip_validity(m, tt, limits=LIMITS), mesh, t, jit=jit)
    assert np.all(np.asarray(reason)[:6] == Reason.EDGE_EXISTS)
    assert not np.any(np.asarray(ok))


def test_padding_does_not_change_flip_validity():
    v, f = meshes.quad()
    small = M.allocate(v, f)
    big = M.allocate(v, f, **CAPS)
    ts, tb = topo(small), topo(big)
    ne = int(ts.n_edges)
    rs = np.asarray(R.flip_validity(small, ts, limits=LIMITS)[1])
    rb = np.asarray(R.flip_validity(big, tb, limits=LIMITS)[1])
    np.testing.assert_array_equal(rs[:ne], rb[:ne])
    assert np.all(rb[ne:] == Reason.INACTIVE)


def test_simultaneous_flips_with_the_same_new_diagonal_conflict():
    # octahedron: edges (+x,+y) and (-x,-y) are face-disjoint and both would create (+z,-z)
    v = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    px, nx, py, ny, pz, nz = range(6)
    f = [(px, py, pz), (py, nx, pz), (nx, ny, pz), (ny, px, pz),
         (py, px, nz), (nx, py, nz), (ny, nx, nz), (px, ny, nz)]
    mesh = M.allocate(v, np.array(f))
    assert_valid(mesh)
    t = topo(mesh)
    idx = np.asarray(find_edges(t.edges, t.n_edges, jnp.array([px, nx]), jnp.array([py, ny])))
    ok, _ = R.flip_validity(mesh, t, limits=LIMITS)
    assert np.asarray(ok)[idx].all()
    sel = np.zeros(t.edge_capacity, bool)
    sel[idx] = True
    assert bool(R.independent_edge_set(jnp.ones(t.edge_capacity), jnp.asarray(sel), t)[idx].all())
    prio = np.zeros(t.edge_capacity, np.float32)
    prio[idx[1]] = 1.0
    kept = np.asarray(jax.jit(R.resolve_simultaneous_flips, static_argnames="limits")(
        mesh, t, jnp.asarray(sel), jnp.asarray(prio), limits=LIMITS))
    assert kept.sum() == 1 and kept[idx[1]]
    # applying both would make (+z,-z) non-manifold; the resolved set is valid
    both = flip_edges(mesh, t, jnp.asarray(sel))
    assert not _invariants(both, jnp.float32(0)).summary()["valid"]
    assert_valid(flip_edges(mesh, t, jnp.asarray(kept)), mesh)


def _greedy_reference(score, cand, nbrs):
    """Slow, obvious sequential greedy: highest score first (ties: lower index)."""
    order = sorted(np.flatnonzero(cand), key=lambda e: (-score[e], e))
    chosen, blocked = set(), set()
    for e in order:
        if e in blocked:
            continue
        chosen.add(e)
        blocked.update(int(x) for x in nbrs[e])
    return chosen


def test_independent_edge_set_on_icosphere_many_seeds():
    v, f = meshes.icosphere(2)
    mesh = M.allocate(v, f)
    t = topo(mesh)
    ec = t.edge_capacity
    seeds = 16
    keys = jax.random.split(jax.random.PRNGKey(0), 2 * seeds)
    scores = jax.vmap(lambda k: jax.random.uniform(k, (ec,)))(keys[:seeds])
    # a coarse score grid makes ties common: the tie-break must still give a valid set
    scores = scores.at[: seeds // 2].set(jnp.round(scores[: seeds // 2] * 4) / 4)
    cands = jax.vmap(lambda k: jax.random.bernoulli(k, 0.7, (ec,)))(keys[seeds:]) & t.edge_mask
    sel = np.asarray(jax.jit(jax.vmap(lambda s, c: R.independent_edge_set(s, c, t)))(scores,
                                                                                     cands))
    fe = np.asarray(t.face_edges)[: int(mesh.n_faces)]
    nbrs = np.asarray(t.edge_neighbors)
    for s, c, chosen in zip(np.asarray(scores), np.asarray(cands), sel):
        assert not np.any(chosen & ~c)
        assert np.all(chosen[fe].sum(1) <= 1)           # no two selected edges share a face
        for e in np.flatnonzero(c & ~chosen):           # maximal, highest score first
            nb = nbrs[e][nbrs[e] < ec]
            assert np.any(chosen[nb] & (s[nb] >= s[e])), e
        assert set(np.flatnonzero(chosen).tolist()) == _greedy_reference(s, c, nbrs)


@pytest.mark.parametrize("ring", [1, 2])
def test_independent_edge_set_compact_path_is_the_greedy(ring):
    """Few candidates on a mesh past compact_size's floor: the rounds run on the gathered
    candidates (the postprocess's case) and must give the sequential greedy's set, as the
    full-array path does (explicit conflict lists force it)."""
    from prs_jax.remesh.flip import compact_size, conflict_lists
    v, f = meshes.icosphere(5)
    mesh = M.allocate(v, f)
    t = topo(mesh)
    ec = t.edge_capacity
    assert compact_size(ec) < ec, "the mesh must be large enough for the compact path"
    rng = np.random.default_rng(ring)
    score = np.round(rng.uniform(size=ec) * 8).astype(np.float32) / 8   # ties are common
    cand = np.zeros(ec, bool)
    cand[rng.choice(int(t.n_edges), 300, replace=False)] = True
    assert cand.sum() <= compact_size(ec)
    nbrs = np.asarray(conflict_lists(t, jnp.arange(ec, dtype=jnp.int32), ring))
    compact = np.asarray(jax.jit(lambda s, c: R.independent_edge_set(s, c, t, ring=ring))(score, cand))
    full = np.asarray(jax.jit(lambda s, c: R.independent_edge_set(s, c, t, conflicts=jnp.asarray(nbrs)))(
        score, cand))
    ref = _greedy_reference(score, cand, [[x for x in row if x < ec and x != e] for e, row in enumerate(nbrs)])
    assert set(np.flatnonzero(compact).tolist()) == ref
    np.testing.assert_array_equal(compact, full)
    assert 10 < compact.sum() < 300       # some candidates blocked, some picked


def _same_topology(a, b):
    return [k for k in a.__dataclass_fields__
            if not np.array_equal(np.asarray(getattr(a, k)), np.asarray(getattr(b, k)))]


@pytest.mark.parametrize("which", ["icosphere", "grid"])
def test_topology_updated_after_flips_equals_the_sorted_one(which):
    """A few flips at a time (the incremental path of after_flips, closed and open meshes):
    every topology array equals compute_topology's on the flipped mesh, over several rounds."""
    from prs_jax.remesh.flip_ops import _flipped_topology, after_flips, compact_size
    v, f = meshes.icosphere(5) if which == "icosphere" else meshes.grid(60, 50)
    if which == "grid":
        v = np.asarray(v, np.float64)
        v[:, 2] = 0.05 * np.sin(v[:, 0] * 3.0) * np.cos(v[:, 1] * 2.0)
    mesh = M.allocate(v, f)
    t = topo(mesh)
    rng = np.random.default_rng(3)

    @jax.jit
    def one_round(mesh, t, score):
        ok, _ = R.flip_validity(mesh, t, limits=LIMITS)
        picked = R.independent_edge_set(score, ok & t.edge_mask & (score > 0.9), t)
        sel = R.resolve_simultaneous_flips(mesh, t, picked, score, limits=LIMITS)
        new_mesh = R.flip_edges(mesh, t, sel)
        carried, values = after_flips(t, new_mesh, sel, score, -1.0)
        direct = _flipped_topology(t, new_mesh, sel & t.interior_edge_mask)
        return sel, new_mesh, carried, direct, values

    total = 0
    for _ in range(3):
        score = jnp.asarray(rng.uniform(size=t.edge_capacity).astype(np.float32))
        sel, mesh, carried, direct, values = one_round(mesh, t, score)
        n = int(sel.sum())
        assert 0 < n <= compact_size(t.edge_capacity)
        total += n
        ref = topo(mesh)
        assert _same_topology(direct, ref) == []
        assert _same_topology(carried, ref) == []
        # the values moved by the merge's id map are those a search by vertex pair finds
        np.testing.assert_array_equal(np.asarray(values), np.asarray(R.carry_edge_values(t, ref, score, -1.0)))
        assert (np.asarray(values) == -1.0).sum() >= n      # the diagonals are new
        t = ref
    assert_valid(mesh, strict=False)
    assert total > 100


def test_topology_update_falls_back_when_a_diagonal_exists():
    """On a tetrahedron every flip's diagonal is already an edge: the update must give what
    the sort gives on the (non-manifold) result, through its fallback."""
    from prs_jax.remesh.flip_ops import _flipped_topology
    v, f = meshes.tetrahedron()
    mesh = M.allocate(v, f, **CAPS)
    t = topo(mesh)
    sel = np.zeros(t.edge_capacity, bool)
    sel[0] = True
    new_mesh = flip_edges(mesh, t, jnp.asarray(sel))
    direct = jax.jit(_flipped_topology)(t, new_mesh, jnp.asarray(sel))
    assert _same_topology(direct, topo(new_mesh)) == []


# ------------------------------------------------------------------------------------- snaps
def line_fields(mesh, x0, voxel):
    """Distance (in λ) and direction to the line x = x0 in the plane; padded rows get 0."""
    vc = mesh.vert_capacity
    x = np.asarray(mesh.verts[:, 0])
    dist = np.abs(x - x0) / voxel
    direction = np.zeros((vc, 3), np.float32)
    direction[:, 0] = np.sign(x0 - x)
    dist[int(mesh.n_verts):] = 0.0          # padded vertices are "near": they must not move
    return jnp.asarray(dist, jnp.float32), jnp.asarray(direction)


@pytest.mark.parametrize("jit", JIT_MODES)
def test_snap_grid_onto_line_moves_exactly_the_near_vertices(jit):
    mesh = grid_mesh()
    t = topo(mesh)
    voxel = 0.25                            # threshold 2λ = 0.5: only the column x = 3 is near
    dist, direction = line_fields(mesh, 3.2, voxel)
    with jax.disable_jit(not jit):    # snap_vertices is jitted itself
        out, rep = R.snap_vertices(mesh, t, dist, direction, voxel_size=voxel, limits=LIMITS)
    d = rep.to_dict()
    assert d["proposed"] == N and d["applied"] == N - 2 and d["rejected"] == {"boundary": 2}
    old, new = np.asarray(mesh.verts), np.asarray(out.verts)
    expect = old.copy()
    inner = [vid(3, j) for j in range(1, N - 1)]
    expect[inner, 0] = 3.2
    np.testing.assert_allclose(new, expect, atol=1e-6)
    assert np.asarray(rep.extra["moved"]).sum() == N - 2 and np.asarray(rep.extra["moved"])[inner].all()
    assert faces_of(out).tolist() == faces_of(mesh).tolist()
    assert_valid(out, mesh)


def test_snap_that_folds_a_face_is_withdrawn():
    mesh = grid_mesh()
    t = topo(mesh)
    vc = mesh.vert_capacity
    dist = np.full(vc, 10.0, np.float32)       # far: not proposed
    direction = np.zeros((vc, 3), np.float32)
    fold, fine = vid(3, 3), vid(5, 5)
    dist[fold], direction[fold] = 1.9, (1, 0, 0)     # past its neighbour at x = 4: folds
    dist[fine], direction[fine] = 0.2, (0, 1, 0)
    out, rep = R.snap_vertices(mesh, t, jnp.asarray(dist), jnp.asarray(direction),
                               voxel_size=1.0, limits=LIMITS)
    assert rep.to_dict()["rejected"] == {"normal_flip": 1}
    assert np.asarray(rep.extra["reason"])[fold] == Reason.NORMAL_FLIP
    moved = np.asarray(rep.extra["moved"])
    assert moved[fine] and not moved[fold] and moved.sum() == 1
    np.testing.assert_allclose(np.asarray(out.verts)[fine], [5, 5.2, 0], atol=1e-6)
    np.testing.assert_allclose(np.asarray(out.verts)[fold], [3, 3, 0])
    assert_valid(out, mesh)


def test_snap_collapsing_columns_reaches_a_valid_fixed_point():
    # four columns within 2λ of x = 3.5 would all land on the line: faces between them collapse
    mesh = grid_mesh()
    t = topo(mesh)
    dist, direction = line_fields(mesh, 3.5, 1.0)
    conf = jnp.ones(mesh.vert_capacity).at[vid(2, 2)].set(0.1)    # one unsure vertex
    out, rep = R.snap_vertices(mesh, t, dist, direction, voxel_size=1.0, limits=LIMITS,
                               confidence=conf)
    d = rep.to_dict()
    assert d["unsure"] == 1 and d["proposed"] == 4 * N - 1
    assert d["applied"] > 0 and d["rejected"].get("degenerate", 0) > 0
    assert d["applied"] + sum(d["rejected"].values()) == d["proposed"]
    assert not np.asarray(rep.extra["moved"])[vid(2, 2)]
    assert_valid(out, mesh)
    # a tighter round budget (whole faces withdrawn sooner) is still valid
    out2, _ = R.snap_vertices(mesh, t, dist, direction, voxel_size=1.0, limits=LIMITS,
                              max_rounds=0)
    assert_valid(out2, mesh)


# -------------------------------------------------------------- random edits keep invariants
def random_improvement(seed):
    def fn(mesh, t):
        return jax.random.uniform(jax.random.PRNGKey(seed), (t.edge_capacity,), minval=-0.5)
    return fn


def test_random_stages_on_perturbed_icosphere_keep_invariants():
    v, f = meshes.icosphere(1)
    v = v + np.random.default_rng(3).normal(scale=0.04, size=v.shape)
    mesh = M.allocate(v, f, **CAPS)
    assert_valid(mesh)
    out, rep = R.flip_sets(mesh, random_improvement(1), n_sets=2, limits=LIMITS)
    d = rep.to_dict()
    assert d["applied"] > 0 and d["sets"] == 2 and d["iterations"] >= 2
    assert_valid(out, mesh)
    out2, prep = R.postprocess(out, limits=LIMITS)
    p = prep.to_dict()
    assert p["applied"] > 0
    assert p["min_gain"] > 0            # every iteration that flipped raised the alignment
    assert p["gain"] >= p["min_gain"]
    assert_valid(out2, mesh)
    # snap with random fields: about half the vertices propose moves of up to 0.4
    vc = out2.vert_capacity
    k1, k2 = jax.random.split(jax.random.PRNGKey(5))
    dist = jax.random.uniform(k1, (vc,), maxval=4.0)
    direction = jax.random.normal(k2, (vc, 3))
    out3, srep = R.snap_vertices(out2, topo(out2), dist, direction, voxel_size=0.1,
                                 limits=LIMITS)
    sd = srep.to_dict()
    assert sd["applied"] > 0 and sd["applied"] + sum(sd["rejected"].values()) == sd["proposed"]
    assert_valid(out3, mesh)


def test_random_flips_on_noisy_grid_keep_boundary_and_invariants():
    mesh = grid_mesh(noise=0.1, seed=2)
    assert_valid(mesh)
    out, rep = R.flip_sets(mesh, random_improvement(7), n_sets=3, limits=LIMITS)
    d = rep.to_dict()
    assert d["applied"] > 0 and d["sets"] == 3
    assert "boundary" in d["rejected"]
    assert d["applied"] + sum(d["rejected"].values()) <= d["proposed"]
    assert_valid(out, mesh)
    out2, _ = R.postprocess(out, limits=LIMITS)
    assert_valid(out2, mesh)


# ------------------------------------------------------------------- chamfered ridge, repaired
ALPHA = 1.0
N_PLUS = np.array([ALPHA, -ALPHA, 1.0]) / np.sqrt(1 + 2 * ALPHA ** 2)    # side x > y
N_MINUS = np.array([-ALPHA, ALPHA, 1.0]) / np.sqrt(1 + 2 * ALPHA ** 2)   # side x < y


def chamfered_ridge():
    """An N x N grid folded along x = y (a ridge z = -α|x - y|), every cell split along its
    anti-diagonal, so the cells on the crease are chamfered: their two faces straddle it."""
    v, _ = meshes.grid(N, N, lambda x, y: -ALPHA * np.abs(x - y))
    f = []
    for i in range(N - 1):
        for j in range(N - 1):
            p, q, r, s = vid(i, j), vid(i + 1, j), vid(i + 1, j + 1), vid(i, j + 1)
            f += [(p, q, s), (q, r, s)]
    return M.allocate(v, np.array(f), **CAPS)


def crease_edges():
    return [(vid(i, i), vid(i + 1, i + 1)) for i in range(N - 1)]


def chamfer_edges():
    return [(vid(i, i + 1), vid(i + 1, i)) for i in range(N - 1)]     # (lo, hi)


_BARY = np.array([(i, j, 6 - i - j) for i in range(1, 5) for j in range(1, 6 - i)], float) / 6


def _normal_deviation(p0, p1, p2):
    """Area and mean |n - n_true| over interior samples of triangles (jittable)."""
    area, _, n = R.triangle_measures(p0, p1, p2)
    pts = (_BARY[:, 0, None, None] * p0 + _BARY[:, 1, None, None] * p1
           + _BARY[:, 2, None, None] * p2)                                   # [S, E, 3]
    side = (pts[..., 0] - pts[..., 1])[..., None]
    truth = jnp.where(side > 0, jnp.asarray(N_PLUS, jnp.float32),
                      jnp.asarray(N_MINUS, jnp.float32))
    dev = jnp.mean(M.geometry.safe_norm(n[None] - truth), axis=0)
    return area, dev


@jax.jit
def oracle_improvement(mesh, t):
    """Surface improvement from the known true normals: the area-weighted normal deviation of
    the quad before minus after the flip (positive = the flip aligns the faces better)."""
    a, b, c, d = R.quad_vertices(t)
    pv = M.geometry.padded_verts(mesh)
    pa, pb, pc, pd = pv[a], pv[b], pv[c], pv[d]
    ao0, do0 = _normal_deviation(pa, pb, pc)
    ao1, do1 = _normal_deviation(pb, pa, pd)
    an0, dn0 = _normal_deviation(pc, pd, pb)
    an1, dn1 = _normal_deviation(pd, pc, pa)
    old = (ao0 * do0 + ao1 * do1) / jnp.maximum(ao0 + ao1, 1e-12)
    new = (an0 * dn0 + an1 * dn1) / jnp.maximum(an0 + an1, 1e-12)
    return jnp.where(t.interior_edge_mask, old - new, 0.0)


def true_face_normals(mesh):
    v, f = mesh.to_numpy()
    c = v[f].mean(1)
    return np.where((c[:, 0] > c[:, 1])[:, None], N_PLUS, N_MINUS)


def test_chamfered_ridge_is_repaired_by_oracle_flips_and_kept_by_postprocess():
    mesh = chamfered_ridge()
    assert_valid(mesh)
    edges = edge_set(mesh)
    assert not any(e in edges for e in crease_edges())
    normals = np.asarray(M.face_normals(mesh))[: int(mesh.n_faces)]
    assert np.sum(np.einsum("ij,ij->i", normals, true_face_normals(mesh)) < 0.999) == 2 * (N - 1)

    out, rep = R.flip_sets(mesh, oracle_improvement, n_sets=2, limits=LIMITS)
    assert_valid(out, mesh)
    edges = edge_set(out)
    assert all(e in edges for e in crease_edges())
    assert not any(e in edges for e in chamfer_edges())
    assert int(rep.applied) == N - 1
    normals = np.asarray(M.face_normals(out))[: int(out.n_faces)]
    np.testing.assert_allclose(normals, true_face_normals(out), atol=1e-5)

    # postprocess with the crease protected leaves the crease (and everything else) in place
    t = topo(out)
    crease = np.zeros(t.edge_capacity, bool)
    ce = np.array(crease_edges())
    crease[np.asarray(find_edges(t.edges, t.n_edges, jnp.asarray(ce[:, 0]),
                                   jnp.asarray(ce[:, 1])))] = True
    out2, prep = R.postprocess(out, protected_edges=jnp.asarray(crease), limits=LIMITS)
    assert int(prep.applied) == 0 and int(prep.iterations) == 1
    assert faces_of(out2).tolist() == faces_of(out).tolist()


def test_postprocess_repairs_chamfers_unless_protected():
    mesh = chamfered_ridge()
    # unprotected: the chamfer faces agree with none of their neighbours, and flipping their
    # diagonal onto the crease raises the summed neighbour alignment
    out, rep = R.postprocess(mesh, limits=LIMITS)
    assert rep.to_dict()["misaligned_first"] == 2 * (N - 1)
    assert_valid(out, mesh)
    assert all(e in edge_set(out) for e in crease_edges())
    assert rep.to_dict()["misaligned_last"] == 0

    # protected (a callable, re-evaluated each iteration): the chamfer diagonals stay
    chamfer = np.array(chamfer_edges())

    @jax.jit
    def protect(m, t):
        idx = M.find_edges(t.edges, t.n_edges, jnp.asarray(chamfer[:, 0]),
                           jnp.asarray(chamfer[:, 1]))
        return jnp.zeros(t.edge_capacity, bool).at[idx].set(True, mode="drop")

    out2, rep2 = R.postprocess(mesh, protected_edges=protect, limits=LIMITS)
    assert rep2.to_dict()["rejected_first"].get("protected", 0) == N - 1
    assert all(tuple(e) in edge_set(out2) for e in chamfer.tolist())
    assert_valid(out2, mesh)


def test_postprocess_loop_equals_a_host_loop_of_steps():
    """The lax.while_loop postprocess makes exactly the flips of the obvious host loop."""
    mesh = grid_mesh(noise=0.15, seed=4)
    out, rep = R.postprocess(mesh, limits=LIMITS, max_iters=6)
    m, t = mesh, topo(mesh)
    protected = jnp.zeros((t.edge_capacity,), bool)
    applied, iterations = 0, 0
    for _ in range(6):
        m, t, protected, stats = R.postprocess_step(m, t, protected, jnp.float32(0.95), limits=LIMITS)
        iterations += 1
        applied += int(stats.applied)
        if int(stats.applied) == 0:
            break
    assert faces_of(out).tolist() == faces_of(m).tolist()
    assert int(rep.applied) == applied and int(rep.iterations) == iterations
    assert applied > 0


def test_postprocess_protected_vertices_keep_edges_between_them():
    """The pipeline's protection: edges whose both endpoints are protected never flip."""
    mesh = chamfered_ridge()
    chamfer = np.array(chamfer_edges())
    pv = np.zeros(mesh.vert_capacity, bool)
    pv[chamfer.reshape(-1)] = True
    out, rep = R.postprocess(mesh, protected_vertices=jnp.asarray(pv), limits=LIMITS)
    assert all(tuple(e) in edge_set(out) for e in chamfer.tolist())
    assert rep.to_dict()["rejected_first"].get("protected", 0) >= N - 1
    assert_valid(out, mesh)
    with pytest.raises(ValueError, match="protected_vertices"):
        R.postprocess(mesh, protected_vertices=jnp.zeros(3, bool))


def _resolve_reference(sel, prio, a, b, c, d, valence, need):
    """The two rules of resolve_simultaneous_flips, written sequentially with a global order:
    duplicates of a new diagonal keep the first flip in priority order (higher priority, ties:
    lower index); then, while a vertex would drop below ``need``, drop at each such vertex the
    last flip (in that order) that has it as ``a`` or ``b``."""
    prio = np.where(np.isfinite(prio), prio, -np.inf)
    order = sorted(range(len(sel)), key=lambda e: (-prio[e], e))
    rank = np.empty(len(sel), int)
    rank[order] = np.arange(len(sel))
    sel = sel.copy()
    seen = set()
    for e in order:
        if sel[e]:
            key = (min(c[e], d[e]), max(c[e], d[e]))
            if key in seen:
                sel[e] = False
            seen.add(key)
    while True:
        new = valence.copy()
        for e in np.flatnonzero(sel):
            new[a[e]] -= 1
            new[b[e]] -= 1
            new[c[e]] += 1
            new[d[e]] += 1
        bad = new < need
        viol = [e for e in np.flatnonzero(sel) if bad[a[e]] or bad[b[e]]]
        if not viol:
            return sel
        worst = {}
        for e in np.flatnonzero(sel):
            for v in (a[e], b[e]):
                worst[v] = max(worst.get(v, -1), rank[e])
        drop = [e for e in np.flatnonzero(sel)
                if (bad[a[e]] and rank[e] == worst[a[e]]) or (bad[b[e]] and rank[e] == worst[b[e]])]
        sel[drop] = False


def test_resolve_simultaneous_flips_matches_a_sequential_reference():
    # random selections (not face-disjoint, so both rules fire often) with tied, infinite and
    # signed-zero priorities on an icosphere and a grid
    rng = np.random.default_rng(7)
    resolve = jax.jit(R.resolve_simultaneous_flips, static_argnames="limits")
    withdrawn = 0
    for mesh in (M.allocate(*meshes.icosphere(1), **CAPS), M.allocate(*meshes.grid(N, N), **CAPS)):
        t = topo(mesh)
        a, b, c, d = (np.asarray(x) for x in R.quad_vertices(t))
        fixed = np.asarray(R.boundary_vertices(mesh, t))
        need = np.concatenate([np.where(fixed, 2, LIMITS.min_valence), [0]])
        valence = np.concatenate([np.asarray(t.valence), [0]])
        ok = np.asarray(R.flip_validity(mesh, t, limits=LIMITS)[0])
        for trial in range(18):
            sel = ok & (rng.random(t.edge_capacity) < rng.choice([0.3, 0.7, 0.9]))
            kind = trial % 3
            if kind == 0:
                prio = rng.random(t.edge_capacity).astype(np.float32)
            elif kind == 1:
                prio = rng.choice(np.float32([0.0, -0.0, 1.0]), t.edge_capacity)
            else:
                prio = np.where(rng.random(t.edge_capacity) < 0.3, -np.inf,
                                rng.random(t.edge_capacity)).astype(np.float32)
            got = np.asarray(resolve(mesh, t, jnp.asarray(sel), jnp.asarray(prio), limits=LIMITS))
            want = _resolve_reference(sel, prio + np.float32(0.0), a, b, c, d, valence, need)
            np.testing.assert_array_equal(got, want)
            withdrawn += int(sel.sum() - want.sum())
    assert withdrawn >= 10    # the rules were exercised, not just passed through


def test_triangle_measures_match_a_numpy_reference():
    rng = np.random.default_rng(3)
    p = rng.normal(size=(3, 200, 3)).astype(np.float32)
    p[1:, :10] = p[0, :10]                    # collapsed triangles: all corners equal
    p[2, 10:20] = p[1, 10:20]                 # two corners equal
    area, angle, normal = (np.asarray(x) for x in jax.jit(R.triangle_measures)(*p))
    cross = np.cross(p[1] - p[0], p[2] - p[0]).astype(np.float64)
    n = np.linalg.norm(cross, axis=1)
    np.testing.assert_allclose(area, 0.5 * n, rtol=1e-5, atol=1e-7)
    ok = n > 1e-6
    np.testing.assert_allclose(normal[ok], cross[ok] / n[ok, None], atol=1e-5)
    assert not normal[:10].any() and not area[:10].any() and not angle[:10].any()
    corners = []
    for i in range(3):
        u, w = p[(i + 1) % 3] - p[i], p[(i + 2) % 3] - p[i]
        corners.append(np.arctan2(np.linalg.norm(np.cross(u, w), axis=1), np.sum(u * w, 1)))
    np.testing.assert_allclose(angle[20:], np.min(corners, 0)[20:], atol=1e-5)
    assert np.isfinite(angle).all() and np.isfinite(normal).all()


def test_checks_on_the_proposed_edges_only_match_the_checks_on_every_edge():
    """flip_validity(where=...) and alignment_gain(where=...) gather the marked edges
    (compact_size at a time, in as many passes as they need): on a mesh large enough for
    several passes, the marked edges get exactly the all-edge answer, the others the fill."""
    from prs_jax.remesh.flip import compact_size
    from prs_jax.remesh.postprocess import alignment_gain

    v, f = meshes.icosphere(5)                               # 20480 faces, 30720 edges
    rng = np.random.default_rng(0)
    v = v * (1 + 0.02 * rng.standard_normal((len(v), 1)))   # bumpy: a mix of reasons and gains
    mesh = M.allocate(v, f)
    t = topo(mesh)
    ec = t.edge_capacity
    k = compact_size(ec)
    assert k < ec
    validity = jax.jit(lambda m, tt, w: R.flip_validity(m, tt, limits=LIMITS, where=w))
    gain = jax.jit(alignment_gain)
    ok_all, reason_all = (np.asarray(x) for x in R.flip_validity(mesh, t, limits=LIMITS))
    gain_all = np.asarray(gain(mesh, t))
    for frac in (0.02, 0.5):                                 # one pass; about eight passes
        where = rng.random(ec) < frac
        ok, reason = (np.asarray(x) for x in validity(mesh, t, jnp.asarray(where)))
        g = np.asarray(gain(mesh, t, jnp.asarray(where)))
        real = where & np.asarray(t.edge_mask)
        assert (real.sum() > k) == (frac == 0.5)
        np.testing.assert_array_equal(reason[real], reason_all[real])
        np.testing.assert_array_equal(ok[real], ok_all[real])
        assert np.all(reason[~real] == Reason.INACTIVE) and not ok[~real].any()
        np.testing.assert_array_equal(g[where], gain_all[where])
        assert np.all(g[~where] == 0)
    assert len(set(reason_all[np.asarray(t.edge_mask)])) >= 2 and ok_all.any()


def test_after_flips_equals_a_rebuild_whether_or_not_anything_flipped():
    """The skipped rebuild (nothing flipped) and the rebuild give the same topology and values."""
    from prs_jax.remesh.flip import after_flips, carry_edge_values

    v, f = meshes.icosphere(2)
    mesh = M.allocate(v, f)
    t = topo(mesh)
    values = jnp.asarray(np.random.default_rng(0).normal(size=t.edge_capacity).astype(np.float32))
    ok, _ = R.flip_validity(mesh, t, limits=LIMITS)
    one = np.zeros(t.edge_capacity, bool)
    one[int(np.flatnonzero(np.asarray(ok))[0])] = True
    for flipped in (np.zeros(t.edge_capacity, bool), one):
        new_mesh = flip_edges(mesh, t, jnp.asarray(flipped))
        got_topology, got_values = jax.jit(after_flips, static_argnums=(4,))(
            t, new_mesh, jnp.asarray(flipped), values, -np.inf)
        want_topology = topo(new_mesh)
        want_values = carry_edge_values(t, want_topology, values, -jnp.inf)
        for a, b in zip(jax.tree.leaves(got_topology), jax.tree.leaves(want_topology)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        np.testing.assert_array_equal(np.asarray(got_values), np.asarray(want_values))
    # the flip really changed the edges, so the second case exercised the rebuild
    assert not np.array_equal(np.asarray(topo(new_mesh).edges), np.asarray(t.edges))


def test_flip_iterations_equal_a_host_loop_of_flip_steps():
    """The shared edit loop (remesh.edit_loop) in flip mode makes exactly the flips of
    flip_step iterated on the host, with the same report; its postprocess mode is checked by
    test_postprocess_loop_equals_a_host_loop_of_steps."""
    mesh = grid_mesh(noise=0.15, seed=5)
    t0 = topo(mesh)
    score = jnp.asarray(np.random.default_rng(1).uniform(-1, 1, t0.edge_capacity).astype(np.float32))
    out, rep = R.flip_iterations(mesh, t0, score, np.float32(0.2), np.int32(10), limits=LIMITS)
    m, t, s = mesh, t0, score
    mod = jnp.zeros((mesh.face_capacity,), bool)
    applied = proposed = stale = iterations = 0
    rejected = np.zeros_like(np.asarray(rep.rejected))
    for _ in range(10):
        m, t, s, mod, stats = R.flip_step(m, t, s, mod, jnp.float32(0.2), limits=LIMITS)
        iterations += 1
        applied += int(stats.applied)
        proposed += int(stats.proposed)
        stale += int(stats.extra["stale"])
        rejected += np.asarray(stats.rejected)
        if int(stats.applied) == 0:
            break
    assert applied > 0 and iterations > 1
    assert faces_of(out).tolist() == faces_of(m).tolist()
    assert (int(rep.applied), int(rep.proposed), int(rep.iterations), int(rep.extra["stale"])) == (
        applied, proposed, iterations, stale)
    np.testing.assert_array_equal(np.asarray(rep.rejected), rejected)
    assert set(rep.extra) == {"stale", "deferred", "sets"}


def test_flip_sets_and_postprocess_return_the_topology_of_their_output():
    """``return_topology=True``: the topology the loops end with is compute_topology of the
    mesh they return, array for array (the pipeline carries it to the next stage instead of
    sorting the edges again), and asking for it changes nothing else."""
    v, f = meshes.icosphere(2)
    v = v + np.random.default_rng(4).normal(scale=0.03, size=v.shape)
    mesh = M.allocate(v, f, **CAPS)
    out, t_out, rep = R.flip_sets(mesh, random_improvement(2), n_sets=2, limits=LIMITS, return_topology=True)
    assert int(rep.applied) > 0
    assert _same_topology(t_out, topo(out)) == []
    plain, _ = R.flip_sets(mesh, random_improvement(2), n_sets=2, limits=LIMITS, topology=topo(mesh))
    assert faces_of(plain).tolist() == faces_of(out).tolist()
    post, t_post, prep = R.postprocess(out, limits=LIMITS, topology=t_out, return_topology=True)
    assert int(prep.applied) > 0
    assert _same_topology(t_post, topo(post)) == []
    post_plain, _ = R.postprocess(out, limits=LIMITS)
    assert faces_of(post_plain).tolist() == faces_of(post).tolist()
