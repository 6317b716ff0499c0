"""Tests of prs_jax.nn: ops (jitted and not), models, losses."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from prs_jax.nn import losses, ops
from prs_jax.nn.models import DGCNN, MeshCNN
from tests.support.synthetic import cube_grid_mesh, make_patches, mesh_topology

JIT = pytest.mark.parametrize("jit", [False, True], ids=["eager", "jit"])


def maybe_jit(fn, jit, **static):
    """fn jitted, or run op by op under jax.disable_jit (ops that are decorated with jit too)."""
    import functools
    f = functools.partial(fn, **static)
    if jit:
        return jax.jit(f)

    def eager(*a, **k):
        with jax.disable_jit():
            return f(*a, **k)

    return eager


def _pad_points(x, n_pad):
    b, n, c = x.shape
    junk = 1e3 * np.ones((b, n_pad, c), np.float32)  # far away, or they'd be attractive neighbours
    junk[:, ::2] = 0.0  # ...and some sitting exactly on top of real points
    return np.concatenate([x, junk], 1), np.concatenate([np.ones((b, n), bool), np.zeros((b, n_pad), bool)], 1)


# ------------------------------------------------------------------------------------------- knn
@JIT
def test_knn_padded_equals_unpadded(jit, np_rng):
    x = np_rng.normal(size=(2, 20, 3)).astype(np.float32)
    xp, mask = _pad_points(x, 7)
    f = maybe_jit(ops.knn, jit, k=5)
    a = np.asarray(f(jnp.asarray(x), mask=jnp.ones((2, 20), bool)))
    b = np.asarray(f(jnp.asarray(xp), mask=jnp.asarray(mask)))
    assert b.shape == (2, 27, 5)
    np.testing.assert_array_equal(np.sort(a, -1), np.sort(b[:, :20], -1))
    assert (b[:, :20] < 20).all()  # padded points never neighbours
    np.testing.assert_array_equal(b[:, 20:], np.broadcast_to(np.arange(20, 27)[None, :, None], (2, 7, 5)))
    # brute-force reference
    d = np.linalg.norm(x[:, :, None] - x[:, None], axis=-1)
    np.testing.assert_array_equal(np.sort(a, -1), np.sort(np.argsort(d, -1)[..., :5], -1))


def test_knn_fewer_points_than_k():
    x = jnp.asarray(np.random.default_rng(1).normal(size=(1, 6, 3)), jnp.float32)
    mask = jnp.asarray([[True, True, True, False, False, False]])
    nb = np.asarray(ops.knn(x, mask=mask, k=5))
    assert (nb[0, :3] < 3).all()


# ------------------------------------------------------------------------------------- edge conv
def _edge_conv_params(c, o, seed=0):
    r = np.random.default_rng(seed)
    return dict(weight_self=jnp.asarray(r.normal(size=(c, o)), jnp.float32),
                weight_diff=jnp.asarray(r.normal(size=(c, o)), jnp.float32),
                bias=jnp.asarray(r.normal(size=(o,)), jnp.float32))


@JIT
def test_edge_conv_naive_equals_factored_and_padding(jit, np_rng):
    x = np_rng.normal(size=(2, 16, 4)).astype(np.float32)
    xp, mask = _pad_points(x, 5)
    prm = _edge_conv_params(4, 8)
    nb = ops.knn(jnp.asarray(xp), mask=jnp.asarray(mask), k=6)
    naive = maybe_jit(ops.edge_conv, jit, factored=False)(jnp.asarray(xp), neighbors=nb, **prm)
    fact = maybe_jit(ops.edge_conv, jit, factored=True)(jnp.asarray(xp), neighbors=nb, **prm)
    np.testing.assert_allclose(naive, fact, rtol=1e-5, atol=1e-5)
    nb0 = ops.knn(jnp.asarray(x), mask=jnp.ones((2, 16), bool), k=6)
    unpadded = ops.edge_conv(jnp.asarray(x), neighbors=nb0, **prm)
    np.testing.assert_allclose(fact[:, :16], unpadded, rtol=1e-5, atol=1e-5)
    # slow reference: explicit loop over points and neighbours
    w = np.concatenate([prm["weight_self"], prm["weight_diff"]])
    nbn = np.asarray(nb0)
    ref = np.zeros((2, 16, 8))
    for b in range(2):
        for i in range(16):
            hs = [np.concatenate([x[b, i], x[b, j] - x[b, i]]) @ w + prm["bias"] for j in nbn[b, i]]
            hs = np.maximum(np.asarray(hs), 0.2 * np.asarray(hs))
            ref[b, i] = hs.max(0)
    np.testing.assert_allclose(unpadded, ref, rtol=1e-4, atol=1e-4)


# --------------------------------------------------------------------------------- mesh features
def _patch(n=2, **kw):
    return make_patches(n, seed=3, **kw)


@JIT
def test_mesh_edge_features_invariances(jit):
    p = _patch()
    f = maybe_jit(ops.mesh_edge_features, jit)
    verts, quads = jnp.asarray(p["verts"]), jnp.asarray(p["edge_quads"])
    emask = jnp.asarray(np.arange(quads.shape[1])[None] < p["n_edges"][:, None])
    base = np.asarray(f(verts, edge_quads=quads, edge_mask=emask))
    assert base.shape == (2, 384, 5) and np.isfinite(base).all()
    assert (base[~np.asarray(emask)] == 0).all()
    swapped = quads[..., jnp.array([1, 0, 3, 2])]
    np.testing.assert_allclose(f(verts, edge_quads=swapped, edge_mask=emask), base, atol=1e-5)
    swapped2 = quads[..., jnp.array([0, 1, 3, 2])]
    np.testing.assert_allclose(f(verts, edge_quads=swapped2, edge_mask=emask), base, atol=1e-5)
    q, _ = np.linalg.qr(np.random.default_rng(0).normal(size=(3, 3)))
    moved = verts @ jnp.asarray(q, jnp.float32).T + jnp.asarray([3.0, -1.0, 2.0])
    np.testing.assert_allclose(f(moved, edge_quads=quads, edge_mask=emask), base, atol=2e-4)


def test_mesh_edge_features_known_values():
    # flat unit square split along the diagonal (0,2): the diagonal is flat (π), angles 90° / 90°
    verts = jnp.asarray([[[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]], jnp.float32)
    quads = jnp.asarray([[[0, 2, 1, 3]]])
    feat = np.asarray(ops.mesh_edge_features(verts, edge_quads=quads, edge_mask=jnp.ones((1, 1), bool)))[0, 0]
    h = np.sqrt(0.5) / np.sqrt(2)
    np.testing.assert_allclose(feat, [np.pi, np.pi / 2, np.pi / 2, h, h], atol=1e-3)
    # fold the square by 90° about the diagonal: dihedral π/2
    verts2 = verts.at[0, 3].set(jnp.asarray([0.5, 0.5, -np.sqrt(0.5)]))
    feat2 = np.asarray(ops.mesh_edge_features(verts2, edge_quads=quads, edge_mask=jnp.ones((1, 1), bool)))
    np.testing.assert_allclose(feat2[0, 0, 0], np.pi / 2, atol=1e-3)


def _box_patch():
    """A closed box (each side split into 16 triangles) as one padded patch, λ = 1."""
    v, inp, _ = _boxes_patch([((4.0, 4.0, 4.0), (0.0, 0.0, 0.0))], subdivisions=2, patch_size=500)
    emask = np.arange(inp["edges"].shape[1])[None] < inp["n_edges"][:, None]
    return v, inp, emask


@JIT
def test_vertex_dihedral_stats_of_a_box(jit):
    """On a box the vertices of its 12 edges see a 90° convex turn, the others none; flipping the
    normals flips the sign only; rigid motions, the quad order and padding change nothing."""
    v, inp, emask = _box_patch()
    f = maybe_jit(ops.vertex_dihedral_stats, jit)
    verts, normals = jnp.asarray(inp["verts"]), jnp.asarray(inp["normals"])
    quads, em = jnp.asarray(inp["edge_quads"]), jnp.asarray(emask)
    st = np.asarray(f(verts, normals=normals, edge_quads=quads, edge_mask=em))[0]
    n = len(v)
    on_edge = (np.abs(v) > 1.999).sum(1) >= 2
    assert on_edge.sum() == 44 and (~on_edge).sum() == 54
    np.testing.assert_allclose(st[:n][on_edge, 0], np.pi / 2, atol=1e-4)
    assert (st[:n][on_edge, 1] > 0.5).all() and (st[:n][on_edge, 2] > 0.5).all()   # convex: + sign
    np.testing.assert_allclose(st[:n][on_edge, 1], st[:n][on_edge, 2], atol=1e-5)
    np.testing.assert_allclose(st[:n][~on_edge], 0.0, atol=1e-4)
    assert (st[n:] == 0).all()                                                        # padded rows
    inverted = np.asarray(f(verts, normals=-normals, edge_quads=quads, edge_mask=em))[0]
    np.testing.assert_allclose(inverted[:, :2], st[:, :2], atol=1e-6)
    np.testing.assert_allclose(inverted[:, 2], -st[:, 2], atol=1e-6)
    q, _ = np.linalg.qr(np.random.default_rng(0).normal(size=(3, 3)))
    q = q * np.sign(np.linalg.det(q))                 # a rotation (a reflection flips no sign here either)
    rot = jnp.asarray(q, jnp.float32)
    moved = np.asarray(f(verts @ rot.T + 0.5, normals=normals @ rot.T, edge_quads=quads, edge_mask=em))[0]
    np.testing.assert_allclose(moved, st, atol=1e-4)
    swapped = np.asarray(f(verts, normals=normals, edge_quads=quads[..., jnp.array([1, 0, 3, 2])], edge_mask=em))[0]
    np.testing.assert_allclose(swapped, st, atol=1e-5)


def test_dgcnn_with_dihedral_stats_uses_them_and_needs_the_quads(keys):
    _, inp, emask = _box_patch()
    verts, normals = jnp.asarray(inp["verts"]), jnp.asarray(inp["normals"])
    mask = jnp.asarray(np.arange(verts.shape[1])[None] < inp["n_verts"][:, None])
    quads, em = jnp.asarray(inp["edge_quads"]), jnp.asarray(emask)
    model = DGCNN(depth=2, width=8, k=6, heads=("distance", "band"), use_normals=True, dihedral_stats=True,
                  head_width=16)
    params = model.init(keys[0], verts, mask=mask, normals=normals, edge_quads=quads, edge_mask=em)["params"]
    assert params["edge_conv_0"]["weight_self"].shape == (9, 8)     # xyz, normal, 3 statistics
    out = model.apply({"params": params}, verts, mask=mask, normals=normals, edge_quads=quads, edge_mask=em)
    # the same geometry with every edge masked out (statistics all 0) gives other outputs
    none = model.apply({"params": params}, verts, mask=mask, normals=normals, edge_quads=quads,
                       edge_mask=jnp.zeros_like(em))
    assert np.abs(np.asarray(out["band_logit"]) - np.asarray(none["band_logit"])).max() > 1e-4
    with pytest.raises(ValueError, match=r"dihedral_stats=True\) needs normals, edge_quads and edge_mask"):
        model.apply({"params": params}, verts, mask=mask, normals=normals)


def _boxes_patch(parts, *, subdivisions: int = 3, patch_size: int = 2000):
    """Boxes ``(extents, centre)``, each side split into 2·4^subdivisions triangles, as one padded
    patch (λ = 1). Returns (vertices, patch inputs, vertex mask)."""
    import trimesh

    from prs_jax.patches import Patch
    from prs_jax.patches.inputs import patch_inputs

    vs, fs, off = [], [], 0
    for extents, centre in parts:
        box = trimesh.creation.box(extents=extents)
        for _ in range(subdivisions):
            box = box.subdivide()
        vs.append(np.asarray(box.vertices) + np.asarray(centre))
        fs.append(np.asarray(box.faces) + off)
        off += len(box.vertices)
    v, f = np.concatenate(vs), np.concatenate(fs)
    inp = patch_inputs(v, [Patch(seed_vertex=0, vert_ids=np.arange(len(v)), face_ids=np.arange(len(f)), faces=f)],
                       1.0, patch_size=patch_size)
    mask = np.arange(inp["verts"].shape[1])[None] < inp["n_verts"][:, None]
    return v, inp, mask


@JIT
def test_vertex_wall_thickness_of_a_slab_and_a_slot(jit):
    """A 1.5λ slab: the vertices inside its two big faces see a wall of 1.5λ behind them and no gap
    in front; two slabs 1λ apart: the facing sides see a 1λ gap. Flipping the normals swaps the
    channels; rigid motions and padding change nothing."""
    f = maybe_jit(ops.vertex_wall_thickness, jit)
    v, inp, mask = _boxes_patch([((6.0, 1.5, 6.0), (0.0, 0.0, 0.0))])
    verts, normals, m = jnp.asarray(inp["verts"]), jnp.asarray(inp["normals"]), jnp.asarray(mask)
    t = np.asarray(f(verts, normals=normals, mask=m))[0]
    n = len(v)
    big_face = (np.abs(v[:, 1]) > 0.7) & (np.abs(v[:, 0]) < 2.0) & (np.abs(v[:, 2]) < 2.0)
    assert big_face.sum() > 20
    np.testing.assert_allclose(t[:n][big_face, 0], 1.5, atol=1e-4)
    np.testing.assert_allclose(t[:n][big_face, 1], ops.MAX_WALL_THICKNESS, atol=1e-4)
    side = (np.abs(v[:, 0]) > 2.99) & (np.abs(v[:, 1]) < 0.5) & (np.abs(v[:, 2]) < 2.0)   # 6λ apart: none
    np.testing.assert_allclose(t[:n][side], ops.MAX_WALL_THICKNESS, atol=1e-4)
    assert (t[n:] == 0).all()
    flipped = np.asarray(f(verts, normals=-normals, mask=m))[0]
    np.testing.assert_allclose(flipped, t[:, ::-1], atol=1e-5)
    q, _ = np.linalg.qr(np.random.default_rng(1).normal(size=(3, 3)))
    rot = jnp.asarray(q * np.sign(np.linalg.det(q)), jnp.float32)
    moved = np.asarray(f(verts @ rot.T + 0.25, normals=normals @ rot.T, mask=m))[0]
    np.testing.assert_allclose(moved[:n], t[:n], atol=1e-3)

    v, inp, mask = _boxes_patch([((6.0, 1.5, 6.0), (0.0, -1.25, 0.0)), ((6.0, 1.5, 6.0), (0.0, 1.25, 0.0))])
    t = np.asarray(f(jnp.asarray(inp["verts"]), normals=jnp.asarray(inp["normals"]), mask=jnp.asarray(mask)))[0]
    facing = (np.abs(v[:, 1]) < 0.51) & (np.abs(v[:, 0]) < 2.0) & (np.abs(v[:, 2]) < 2.0)
    outer = (np.abs(v[:, 1]) > 1.99) & (np.abs(v[:, 0]) < 2.0) & (np.abs(v[:, 2]) < 2.0)
    assert facing.sum() > 20 and outer.sum() > 20
    np.testing.assert_allclose(t[:len(v)][facing], np.broadcast_to([1.5, 1.0], (facing.sum(), 2)), atol=1e-4)
    want_outer = np.broadcast_to([1.5, ops.MAX_WALL_THICKNESS], (outer.sum(), 2))
    np.testing.assert_allclose(t[:len(v)][outer], want_outer, atol=1e-4)


def test_dgcnn_with_wall_thickness_uses_it_and_needs_normals(keys):
    _, inp, mask = _boxes_patch([((6.0, 1.5, 6.0), (0.0, 0.0, 0.0))])
    verts, normals, m = jnp.asarray(inp["verts"]), jnp.asarray(inp["normals"]), jnp.asarray(mask)
    model = DGCNN(depth=2, width=8, k=6, heads=("band",), use_normals=True, wall_thickness=True, head_width=16)
    params = model.init(keys[0], verts, mask=m, normals=normals)["params"]
    assert params["edge_conv_0"]["weight_self"].shape == (8, 8)     # xyz, normal, wall, gap
    out = model.apply({"params": params}, verts, mask=m, normals=normals)["band_logit"]
    # thicken the slab to 3λ (outside the k-NN of a face vertex, so only the input differs there)
    thick = verts * jnp.asarray([1.0, 2.0, 1.0])
    other = model.apply({"params": params}, thick, mask=m, normals=normals)["band_logit"]
    assert np.abs(np.asarray(out) - np.asarray(other)).max() > 1e-4
    with pytest.raises(ValueError, match=r"wall_thickness=True\) needs normals"):
        DGCNN(depth=2, width=8, k=6, heads=("band",), wall_thickness=True).init(keys[0], verts, mask=m)


def test_mesh_edge_features_zero_length_edge_is_bounded():
    """Uncollapsed MC33 meshes have coincident vertices: a zero-length edge must give finite,
    capped ratios (they used to be height / 1e-12 and made flip training diverge)."""
    verts = jnp.asarray([[[0, 0, 0], [0, 0, 0], [1, 1, 0], [0, 1, 0]]], jnp.float32)
    quads = jnp.asarray([[[0, 1, 2, 3]]])
    feat = np.asarray(ops.mesh_edge_features(verts, edge_quads=quads, edge_mask=jnp.ones((1, 1), bool)))
    assert np.all(np.isfinite(feat))
    assert feat[0, 0, 3:].max() <= ops.MAX_HEIGHT_RATIO
    # a needle (height 50x its base) is capped, not scaled
    needle = jnp.asarray([[[0, 0, 0], [0.02, 0, 0], [0.01, 1, 0], [0.01, -1, 0]]], jnp.float32)
    feat = np.asarray(ops.mesh_edge_features(needle, edge_quads=quads, edge_mask=jnp.ones((1, 1), bool)))
    np.testing.assert_allclose(feat[0, 0, 3:], ops.MAX_HEIGHT_RATIO)


# -------------------------------------------------------------------------------------- mesh conv
@JIT
def test_mesh_conv_matches_loop_reference(jit, np_rng):
    p = _patch(1)
    e = p["edge_neighbors"].shape[1]
    x = np_rng.normal(size=(1, e, 3)).astype(np.float32)
    w = np_rng.normal(size=(5, 3, 4)).astype(np.float32)
    bias = np_rng.normal(size=(4,)).astype(np.float32)
    out = np.asarray(maybe_jit(ops.mesh_conv, jit)(jnp.asarray(x), edge_neighbors=jnp.asarray(p["edge_neighbors"]),
                                                  weight=jnp.asarray(w), bias=jnp.asarray(bias)))
    nb = p["edge_neighbors"][0]
    for i in range(0, int(p["n_edges"][0]), 7):
        g = [x[0, j] if j < e else np.zeros(3) for j in nb[i]]
        feats = [x[0, i], g[0] + g[2], g[1] + g[3], np.abs(g[0] - g[2]), np.abs(g[1] - g[3])]
        ref = sum(f @ w[t] for t, f in enumerate(feats)) + bias
        np.testing.assert_allclose(out[0, i], ref, rtol=1e-4, atol=1e-4)
    # symmetric: swapping the faces (a,b) <-> (c,d) changes nothing
    sw = jnp.asarray(p["edge_neighbors"])[..., jnp.array([2, 3, 0, 1])]
    out2 = ops.mesh_conv(jnp.asarray(x), edge_neighbors=sw, weight=jnp.asarray(w), bias=jnp.asarray(bias))
    np.testing.assert_allclose(out2, out, rtol=1e-5, atol=1e-5)


# ------------------------------------------------------------------------------------ pool/unpool
def _closed_cube(n=6):
    v, f = cube_grid_mesh(n, float(n))
    e, q, nb = mesh_topology(f)
    V, E = len(v), len(e)
    return V, E, jnp.asarray(np.where(q >= 0, q, V))[None], jnp.asarray(np.where(nb >= 0, nb, E))[None]


@JIT
def test_mesh_pool_unpool_closed_mesh(jit, np_rng):
    V, E, quads, nbrs = _closed_cube(6)
    x = jnp.asarray(np_rng.normal(size=(1, E, 3)), jnp.float32)
    f = maybe_jit(ops.mesh_pool, jit, n_verts=V, target_edges=E // 2)
    pooled, info = f(x, edge_quads=quads, edge_neighbors=nbrs, edge_mask=jnp.ones((1, E), bool))
    t = E // 2
    assert pooled.shape == (1, t, 3) and info.edge_neighbors.shape == (1, t, 4)
    n_alive = int(info.edge_mask.sum())
    assert n_alive == E - 3 * int(info.n_collapsed[0]) and n_alive <= t and not bool(info.overflow[0])
    # Euler characteristic of the pooled closed mesh: each collapse removes 1 vertex, 3 edges, 2 faces
    k = int(info.n_collapsed[0])
    faces = 2 * E // 3
    assert (V - k) - n_alive + (faces - 2 * k) == 2
    # pooled neighbourhoods: full, symmetric, no self loops, each pair closes a triangle
    P, m = np.asarray(info.edge_neighbors[0]), np.asarray(info.edge_mask[0])
    for i in np.where(m)[0]:
        assert (P[i] < t).all() and i not in P[i]
        for j in P[i]:
            assert i in P[j]
        assert P[i, 1] in P[P[i, 0]] and P[i, 3] in P[P[i, 2]]
    # the map: every input edge goes to a live pooled edge; features are group means
    e2p = np.asarray(info.edge_to_pooled[0])
    assert (e2p < n_alive).all()
    np.testing.assert_allclose(np.bincount(e2p, minlength=t)[:n_alive] > 0, True)
    ref = np.stack([np.asarray(x[0])[e2p == s].mean(0) for s in range(n_alive)])
    np.testing.assert_allclose(pooled[0, :n_alive], ref, rtol=1e-5, atol=1e-5)
    up = maybe_jit(ops.mesh_unpool, jit)(pooled, edge_to_pooled=info.edge_to_pooled)
    assert up.shape == x.shape
    np.testing.assert_allclose(up[0], np.asarray(pooled[0])[e2p])
    # pooled level can be pooled again
    pooled2, info2 = ops.mesh_pool(pooled, edge_quads=info.edge_ends, edge_neighbors=info.edge_neighbors,
                                   edge_mask=info.edge_mask, n_verts=V, target_edges=t // 2)
    left = n_alive - 3 * int(info2.n_collapsed[0])
    assert int(info2.n_collapsed[0]) > 0 and int(info2.edge_mask.sum()) == min(left, t // 2)
    assert bool(info2.overflow[0]) == (left > t // 2)  # ran out of collapsible edges: flagged


def test_mesh_pool_never_touches_boundary():
    p = _patch(2)
    ne = p["edge_neighbors"].shape[1]
    emask = jnp.asarray(np.arange(ne)[None] < p["n_edges"][:, None])
    x = jnp.asarray(np.random.default_rng(0).normal(size=(2, ne, 2)), jnp.float32)
    pooled, info = ops.mesh_pool(x, edge_quads=jnp.asarray(p["edge_quads"]),
                                 edge_neighbors=jnp.asarray(p["edge_neighbors"]),
                                 edge_mask=emask, n_verts=p["verts"].shape[1], target_edges=128, capacity=ne)
    e2p = np.asarray(info.edge_to_pooled)
    for b in range(2):
        n = int(p["n_edges"][b])
        boundary = np.any(p["edge_neighbors"][b, :n] >= ne, axis=1)
        groups = np.bincount(e2p[b, :n], minlength=ne + 1)
        assert (groups[e2p[b, :n][boundary]] == 1).all()  # boundary edges are never merged
        assert (e2p[b, n:] == ne).all()
        assert int(info.edge_mask[b].sum()) == n - 3 * int(info.n_collapsed[b])
        assert int(info.n_collapsed[b]) > 0


# ------------------------------------------------------------------------------------------- models
def test_dgcnn_shapes_and_padding_invariance(keys):
    p = _patch(2)
    verts, mask = jnp.asarray(p["verts"]), jnp.asarray(np.arange(128)[None] < p["n_verts"][:, None])
    for dynamic in (False, True):
        model = DGCNN(depth=2, width=8, k=6, heads=("distance", "direction"), dynamic=dynamic, head_width=16)
        params = model.init(keys[0], verts, mask=mask)["params"]
        out = jax.jit(lambda pr, v, m: model.apply({"params": pr}, v, mask=m))(params, verts, mask)
        d, r = np.asarray(out["distance"]), np.asarray(out["direction"])
        assert d.shape == (2, 128) and r.shape == (2, 128, 3)
        m = np.asarray(mask)
        assert (d[m] >= 0).all() and (d[m] <= 4).all() and (d[~m] == 0).all()
        np.testing.assert_allclose(np.linalg.norm(r[m], axis=-1), 1.0, atol=1e-5)
        n0 = int(p["n_verts"][0])  # same patch without padding
        out0 = model.apply({"params": params}, verts[:1, :n0], mask=jnp.ones((1, n0), bool))
        np.testing.assert_allclose(out0["distance"][0], d[0, :n0], rtol=1e-4, atol=1e-5)


def test_meshcnn_with_pooling(keys):
    p = _patch(2)
    ne = p["edge_neighbors"].shape[1]
    emask = jnp.asarray(np.arange(ne)[None] < p["n_edges"][:, None])
    model = MeshCNN(widths=(8, 8), pool_to=(160,))
    kw = dict(edge_quads=jnp.asarray(p["edge_quads"]), edge_neighbors=jnp.asarray(p["edge_neighbors"]), edge_mask=emask)
    params = model.init(keys[0], jnp.asarray(p["verts"]), **kw)["params"]
    logits = jax.jit(lambda pr: model.apply({"params": pr}, jnp.asarray(p["verts"]), **kw))(params)
    assert logits.shape == (2, ne) and np.isfinite(logits).all() and (np.asarray(logits)[~np.asarray(emask)] == 0).all()


# ------------------------------------------------------------------------------------------- losses
@JIT
def test_cotangent_laplacian_dense_reference(jit, np_rng):
    p = _patch(2)
    vals = np_rng.uniform(0, 4, size=(2, 128)).astype(np.float32)
    emask = np.arange(384)[None] < p["n_edges"][:, None]
    vmask = np.arange(128)[None] < p["n_verts"][:, None]
    lap = np.asarray(maybe_jit(ops.cotangent_laplacian, jit)(
        jnp.asarray(vals), edges=jnp.asarray(p["edges"]), weights=jnp.asarray(p["cot_weights"]),
        edge_mask=jnp.asarray(emask), vertex_mask=jnp.asarray(vmask)))
    for b in range(2):
        n, ne = int(p["n_verts"][b]), int(p["n_edges"][b])
        L = np.zeros((n, n))
        for (i, j), w in zip(p["edges"][b, :ne], p["cot_weights"][b, :ne]):
            L[i, j] = L[j, i] = w
        z = L.sum(1)
        ref = L @ vals[b, :n] / z - vals[b, :n]
        np.testing.assert_allclose(lap[b, :n], ref, rtol=1e-4, atol=1e-4)
        assert (lap[b, n:] == 0).all()
    # the loss: log-L2 + 0.1 * L_lap, with a dense reference
    pred = jnp.asarray(np.clip(vals + 0.3, 0, 4))
    loss, parts = maybe_jit(losses.distance_loss, jit)(
        pred, jnp.asarray(vals), vertex_mask=jnp.asarray(vmask), edges=jnp.asarray(p["edges"]),
        cot_weights=jnp.asarray(p["cot_weights"]), edge_mask=jnp.asarray(emask))
    kw = dict(edges=jnp.asarray(p["edges"]), weights=jnp.asarray(p["cot_weights"]), edge_mask=jnp.asarray(emask),
              vertex_mask=jnp.asarray(vmask))
    dl = np.asarray(ops.cotangent_laplacian(jnp.asarray(vals), **kw) - ops.cotangent_laplacian(pred, **kw))
    l2 = np.mean(((np.log(np.asarray(pred) + 1e-2) - np.log(vals + 1e-2)) ** 2)[vmask])
    np.testing.assert_allclose(parts["l2"], l2, rtol=1e-4)
    np.testing.assert_allclose(loss, l2 + 0.1 * np.mean((dl**2)[vmask]), rtol=1e-4)


@JIT
def test_direction_and_flip_losses(jit):
    r = jnp.asarray([[[1.0, 0, 0], [0, 1.0, 0], [0, 0, 0]]])
    rh = jnp.asarray([[[0, 1.0, 0], [0, 1.0, 0], [1.0, 0, 0]]])
    dist = jnp.asarray([[1.0, 2.0, 4.0]])
    lv = maybe_jit(losses.direction_loss, jit)(rh, r, vertex_mask=jnp.ones((1, 3), bool), distance=dist)
    np.testing.assert_allclose(lv, 1.0)  # (2 + 0) / 2 near-feature vertices
    logits = jnp.asarray([[2.0, -1.0, 0.5, 3.0]])
    s = jnp.asarray([[0.5, 0.0, 0.2, 0.9]])
    m = jnp.asarray([[True, True, True, False]])
    y = np.array([1, 0, 1.0])
    sig = 1 / (1 + np.exp(-logits[0, :3]))
    ref = -np.mean(y * np.log(sig) + (1 - y) * np.log(1 - sig))
    np.testing.assert_allclose(maybe_jit(losses.flip_bce, jit)(logits, s, mask=m), ref, rtol=1e-5)
    w = 1 / 2  # (N - n_pos) / n_pos
    refw = -np.mean(w * y * np.log(sig) + (1 - y) * np.log(1 - sig))
    np.testing.assert_allclose(maybe_jit(losses.flip_wce, jit)(logits, s, mask=m), refw, rtol=1e-5)


def test_mesh_pool_octahedron_to_known_bipyramid():
    """A known pooled mesh: collapsing one octahedron edge gives the triangular bipyramid."""
    verts = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    faces = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4],
                      [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
    e, q, nb = mesh_topology(faces)
    E, V = len(e), len(verts)
    assert E == 12
    target = [i for i, (a, b) in enumerate(e.tolist()) if {a, b} == {0, 2}][0]
    x = np.arange(1.0, E + 1.0)[:, None] + 1.0
    x[target] = 0.1                             # the smallest feature: this edge collapses first
    x = jnp.asarray(x[None], jnp.float32)
    pooled, info = ops.mesh_pool(x, edge_quads=jnp.asarray(np.where(q >= 0, q, V))[None],
                                 edge_neighbors=jnp.asarray(np.where(nb >= 0, nb, E))[None],
                                 edge_mask=jnp.ones((1, E), bool), n_verts=V, target_edges=9)
    assert int(info.n_collapsed[0]) == 1 and int(info.edge_mask[0].sum()) == 9
    ends = np.asarray(info.edge_ends[0])[np.asarray(info.edge_mask[0])]
    pooled_edges = {tuple(sorted(p)) for p in ends.tolist()}
    assert len(pooled_edges) == 9                                 # no duplicate edge
    merged = ({0, 2} & {v for p in pooled_edges for v in p}).pop()  # the vertex that stays
    degree = np.bincount(ends.reshape(-1), minlength=V)
    assert degree[{0, 2}.difference({merged}).pop()] == 0           # the other one is gone
    assert degree[merged] == 4 and degree[1] == 4 and degree[3] == 4  # the equator triangle
    assert degree[4] == 3 and degree[5] == 3                        # the two apexes
    assert {tuple(sorted((merged, w))) for w in (1, 3, 4, 5)} <= pooled_edges
    # features: each pooled edge is the mean of the input edges merged into it
    e2p = np.asarray(info.edge_to_pooled[0])
    xs = np.asarray(x[0, :, 0])
    for slot in range(9):
        np.testing.assert_allclose(float(pooled[0, slot, 0]), xs[e2p == slot].mean(), rtol=1e-6)
    # two wing pairs merge; the collapsed edge joins its first face's pair: groups 3, 2, 1 x 7
    assert sorted(np.bincount(e2p, minlength=9).tolist()) == [1] * 7 + [2, 3]


def test_packed_sort_helpers_equal_argsort(np_rng):
    from prs_jax.mesh.topology import stable_argsort_small

    # MeshCNN pooling orders vertices and ranks with these instead of comparator sorts
    for n, hi in ((1, 0), (50, 3), (3200, 512), (1000, 10**6)):
        keys = np_rng.integers(0, hi + 1, n).astype(np.int32)
        got = np.asarray(jax.jit(stable_argsort_small, static_argnums=1)(jnp.asarray(keys), hi))
        np.testing.assert_array_equal(got, np.argsort(keys, kind="stable"))
        perm = np_rng.permutation(n).astype(np.int32)
        np.testing.assert_array_equal(np.asarray(ops.inverse_permutation(jnp.asarray(perm))),
                                      np.argsort(perm))
    # a key range too large to pack falls back to the plain stable argsort
    keys = np_rng.integers(0, 2**30, 64).astype(np.int32)
    np.testing.assert_array_equal(np.asarray(stable_argsort_small(jnp.asarray(keys), 2**30)),
                                  np.argsort(keys, kind="stable"))
