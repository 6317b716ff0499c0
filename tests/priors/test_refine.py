"""The geometric refinement of snap targets (priors/refine.py), with ground-truth near masks."""

import numpy as np
from manifold3d import Manifold

from prs_jax.coarse import make_coarse
from prs_jax.fields import distance_direction_to_feature, feature_segments, snap_targets
from prs_jax.priors.refine import RefineConfig, refine_snap_targets
from prs_jax.shapes import box_shape
from prs_jax.shapes.procedural import shape_from_manifold


def _targets(c, **kw):
    lam = c.voxel_size
    d, r, _ = distance_direction_to_feature(c.mc_verts, feature_segments(c.gt_verts, c.gt_feature_edges), lam)
    near = d <= 2.0
    truth = snap_targets(c.mc_verts, d, r, lam)
    tg, ok = refine_snap_targets(c.mc_verts, c.mc_faces, near, lam, **kw)
    err = np.linalg.norm(tg - truth, axis=1) / lam
    return near, ok, err


def _holed_plate(radius: float, res: int = 40):
    """A plate with a through hole of ``radius`` λ, as MC33 at ``res`` voxels, and a mask of the
    vertices within two radii of the hole's axis (its rim and wall)."""
    solid = Manifold.cube([1.0, 0.8, 0.3], center=True) - \
        Manifold.cylinder(0.5, radius / res, radius / res, 64, center=True)
    shape, why = shape_from_manifold(solid, "holed", 0, normalise=False)
    assert shape is not None, why
    c = make_coarse(shape, seed=2, resolution=res, collapse_fraction=None)
    return c, np.linalg.norm(c.mc_verts[:, :2], axis=1) < 2.0 * radius / res


def test_box_edges_are_recovered_from_the_sides():
    c = make_coarse(box_shape((1.0, 0.7, 0.5)), seed=5, resolution=32, collapse_fraction=None)
    for kw in (dict(), dict(side_normal_deg=3.0)):
        near, ok, err = _targets(c, **kw)
        assert ok[near].mean() > 0.9, kw
        assert np.median(err[near & ok]) < 0.02 and np.quantile(err[near & ok], 0.9) < 0.1, kw
        assert not ok[~near].any()    # only the near vertices get targets


def test_band_faces_join_their_side_where_the_band_covers_it():
    """A fin 3λ wide: its top lies inside the band of its two rims, so the original rule finds no
    side there; with coplanar band faces joining a side, most fin-top vertices get a target, and
    the targets stay precise."""
    lam_res = 40
    fin_w = 3.0 / lam_res
    solid = Manifold.cube([1.0, 0.6, 0.3], center=True) + \
        Manifold.cube([0.8, fin_w, 0.2], center=True).translate([0.0, 0.0, 0.25])
    shape, why = shape_from_manifold(solid, "fin", 0, normalise=False)
    assert shape is not None, why
    c = make_coarse(shape, seed=1, resolution=lam_res, collapse_fraction=None)
    near, ok_old, err_old = _targets(c)
    _, ok_new, err_new = _targets(c, side_normal_deg=3.0)
    assert ok_new[near].mean() > ok_old[near].mean() + 0.1    # measured 0.84 -> 0.99
    assert np.quantile(err_new[near & ok_new], 0.9) <= np.quantile(err_old[near & ok_old], 0.9) + 0.05
    assert np.mean(err_new[near & ok_new] <= 0.05) > 0.85    # measured 0.93


def test_band_oracle_snaps_only_to_refined_targets():
    """BandOracleProvider: GT band, refinement targets; near vertices without a target get ε (no
    GT target leaks in), and the remesh gets close to the full oracle on a rotated box."""
    from prs_jax.metrics import surface_measures
    from prs_jax.priors.providers import BandOracleProvider, OracleProvider
    from prs_jax.remesh.pipeline import RemeshConfig, remesh

    c = make_coarse(box_shape((1.0, 0.7, 0.5)), seed=6, resolution=28, collapse_fraction=None)
    gt = (c.gt_verts, c.gt_faces, c.gt_feature_edges)
    band = BandOracleProvider(*gt)
    f = band.fields(c.mc_verts, c.mc_faces, c.voxel_size)
    assert f.refined.any() and np.all(f.distance[~f.refined] == 4.0)
    quiet = lambda *a, **k: None  # noqa: E731
    scores = {}
    for name, prov in (("band", band), ("oracle", OracleProvider(*gt))):
        out = remesh(c.mc_verts, c.mc_faces, prov, RemeshConfig(voxel_size=c.voxel_size), log=quiet)
        scores[name] = surface_measures(out["verts"], out["faces"], *gt, c.voxel_size, n_samples=40_000)["F_2l"]
    mc = surface_measures(c.mc_verts, c.mc_faces, *gt, c.voxel_size, n_samples=40_000)["F_2l"]
    assert scores["band"] > mc + 10 and scores["band"] > scores["oracle"] - 5, (mc, scores)


def test_sides_that_no_surface_fits_give_no_target():
    """max_side_rms: a side whose fit leaves a large residual (here, noise of ±0.4λ on the
    vertices away from the edges) is not used; exact planar sides still are."""
    c = make_coarse(box_shape((1.0, 0.7, 0.5)), seed=5, resolution=32, collapse_fraction=None)
    near, ok, err = _targets(c, side_normal_deg=3.0, max_side_rms=0.1)
    assert ok[near].mean() > 0.9 and np.median(err[near & ok]) < 0.02   # flat sides: unchanged
    lam = c.voxel_size
    segs = c.gt_verts[np.asarray(c.gt_feature_edges, np.int64).reshape(-1, 2)]
    d, _, _ = distance_direction_to_feature(c.mc_verts, segs, lam)
    rng = np.random.default_rng(0)
    noisy = c.mc_verts + np.where((d > 2.0)[:, None], rng.uniform(-0.4, 0.4, c.mc_verts.shape) * lam, 0.0)
    # the original side rule (sides = faces off the band, all of them noisy here; with the 3°
    # rule the clean band faces would form sides of their own)
    _, ok_any = refine_snap_targets(noisy, c.mc_faces, d <= 2.0, lam)
    _, ok_rms = refine_snap_targets(noisy, c.mc_faces, d <= 2.0, lam, max_side_rms=0.1)
    assert ok_any[d <= 2.0].mean() > 0.8 and ok_rms[d <= 2.0].mean() < 0.2


def test_small_ball_fits_the_rim_of_a_small_hole():
    """A through hole of radius 4λ: within the 8λ ball its wall wraps round and is no height
    field, so the large-ball fit misses or misplaces the rim; the second fit in a 4λ ball
    (``small_radius``) covers more of the rim, more precisely, and changes nothing where the
    large ball's sides already fit (``rms_switch`` = inf keeps every large-ball target)."""
    c, rim = _holed_plate(4.0)
    near, ok_big, err_big = _targets(c, side_normal_deg=3.0)
    _, ok_small, err_small = _targets(c, side_normal_deg=3.0, small_radius=4.0)
    sel = near & rim
    good_big = (ok_big & (err_big <= 0.25))[sel].mean()
    good_small = (ok_small & (err_small <= 0.25))[sel].mean()
    assert good_small > good_big + 0.05, (good_big, good_small)
    assert (ok_small | ~ok_big).all()          # the second fit only adds or replaces targets
    _, ok_keep, err_keep = _targets(c, side_normal_deg=3.0, small_radius=4.0, rms_switch=np.inf)
    np.testing.assert_array_equal(err_keep[ok_big], err_big[ok_big])


def test_segment_quadric_fit_matches_a_direct_least_squares_fit():
    """_fit_quadrics sums the normal equations per contiguous group and gets the quadric's
    residual from those sums; a per-group np.linalg.lstsq over the points must agree."""
    from prs_jax.priors.refine import _fit_quadrics

    rng = np.random.default_rng(3)
    lam = 0.05
    sizes = np.array([40, 12, 80, 9, 25])          # 9 < 10 points: too few for a quadric
    rels, frames = [], []
    for g, n in enumerate(sizes):
        uv = rng.uniform(-4 * lam, 4 * lam, (n, 2))
        # a curved side for even groups, a noisy plane for odd ones
        h = (2.0 * uv[:, 0] ** 2 - 0.5 * uv[:, 0] * uv[:, 1]) / lam if g % 2 == 0 else 0.0
        w = h + rng.normal(0, 0.001 * lam, n)
        frame, _ = np.linalg.qr(rng.normal(size=(3, 3)))     # columns: n, t2, t1
        pts = w[:, None] * frame[:, 0] + uv[:, 1:2] * frame[:, 1] + uv[:, 0:1] * frame[:, 2]
        rels.append(pts - pts.mean(0))
        frames.append(frame)
    rel = np.concatenate(rels).T
    starts = np.r_[0, np.cumsum(sizes)[:-1]]
    coef, use, rms = _fit_quadrics(np.ascontiguousarray(rel), starts, sizes, np.stack(frames), lam,
                                   np.ones(len(sizes), bool))
    for g, (r, fr) in enumerate(zip(rels, frames)):
        u, v, w = r @ fr[:, 2], r @ fr[:, 1], r @ fr[:, 0]
        basis = np.stack([u * u, u * v, v * v, u, v, np.ones_like(u)], 1)
        sol = np.linalg.lstsq(basis, w, rcond=None)[0]
        rms_q = np.sqrt(np.mean((w - basis @ sol) ** 2))
        rms_p = np.sqrt(np.mean(w ** 2))
        expect_use = sizes[g] >= 10 and rms_p > 0.02 * lam and rms_q < 0.5 * rms_p
        assert use[g] == expect_use, g
        assert use[g] == (g % 2 == 0 and sizes[g] >= 10), g
        if use[g]:
            np.testing.assert_allclose(coef[g], sol, rtol=1e-6, atol=1e-6 * np.abs(sol).max())
            np.testing.assert_allclose(rms[g], rms_q, rtol=1e-3, atol=1e-9 * lam)
        else:
            np.testing.assert_allclose(rms[g], rms_p, rtol=1e-9)


def test_query_chunks_on_threads_give_the_single_thread_targets(monkeypatch):
    """The fit runs its query chunks on a thread pool; every chunk is computed alone, so one
    thread and two (with chunks small enough that there are many) give identical targets."""
    import prs_jax.priors.refine as refine

    c = make_coarse(box_shape((1.0, 0.7, 0.5)), seed=5, resolution=32, collapse_fraction=None)
    monkeypatch.setattr(refine, "QUERY_CHUNK", 37)
    got = {}
    for threads in ("1", "2"):
        monkeypatch.setenv("PRS_INFERENCE_THREADS", threads)
        assert refine.refine_threads() == int(threads)
        near, ok, err = _targets(c, side_normal_deg=3.0, small_radius=4.0)
        assert near.sum() > 4 * 37          # several chunks
        got[threads] = (ok, err)
    np.testing.assert_array_equal(got["1"][0], got["2"][0])
    np.testing.assert_array_equal(got["1"][1], got["2"][1])


def test_sides_joined_through_a_hole_in_the_band_are_split_locally():
    """A 3λ gap in the near band along one box edge joins that edge's two sides into one global
    component, so no vertex along the whole edge finds two sides; with ``split_rms`` each ball
    splits the badly fitting side by normals and the edge's targets come back, precise."""
    c = make_coarse(box_shape((1.0, 0.7, 0.5)), seed=5, resolution=32, collapse_fraction=None)
    lam = c.voxel_size
    segs = c.gt_verts[np.asarray(c.gt_feature_edges, np.int64).reshape(-1, 2)]
    d, r, _ = distance_direction_to_feature(c.mc_verts, segs, lam)
    truth = c.mc_verts + (d * lam)[:, None] * r          # closest feature point
    # the longest box edge (about 29λ): the vertices whose closest feature point lies on it, with
    # the gap at its middle (s: arc length from there, world units)
    a, b = segs[np.argmax(np.linalg.norm(segs[:, 1] - segs[:, 0], axis=1))]
    u = (b - a) / np.linalg.norm(b - a)
    s = np.einsum("vk,k->v", truth - 0.5 * (a + b), u)
    on_line = np.linalg.norm(truth - 0.5 * (a + b) - s[:, None] * u, axis=1) < 0.05 * lam
    near = d <= 2.0
    gap = near & on_line & (np.abs(s) < 1.5 * lam)
    assert gap.sum() > 5
    edge = near & on_line & (np.abs(s) > 4.0 * lam) & (np.abs(s) < 0.5 * np.linalg.norm(b - a) - 2.0 * lam)
    assert edge.sum() > 50
    for kw in (dict(), dict(side_normal_deg=3.0)):
        _, ok_global = refine_snap_targets(c.mc_verts, c.mc_faces, near & ~gap, lam, **kw)
        tg, ok = refine_snap_targets(c.mc_verts, c.mc_faces, near & ~gap, lam, split_rms=0.1, **kw)
        err = np.linalg.norm(tg - truth, axis=1) / lam
        assert ok_global[edge].mean() < 0.3, kw
        assert ok[edge].mean() > 0.9 and np.median(err[edge & ok]) < 0.02, (kw, ok[edge].mean())
        # the other edges (some of whose balls reach the joined side) lose nothing
        other = near & ~on_line
        tg0, _ = refine_snap_targets(c.mc_verts, c.mc_faces, near & ~gap, lam, **kw)
        err0 = np.linalg.norm(tg0 - truth, axis=1) / lam
        assert ok[other].mean() >= ok_global[other].mean()
        assert np.mean((err <= 0.05)[other & ok]) >= np.mean((err0 <= 0.05)[other & ok_global]) - 0.01


def test_a_hole_wall_is_not_split_into_a_fake_crease():
    """A through hole of radius 6λ: its wall wraps round inside the ball, so its fit is poor and
    it is a split candidate. Split by normals without the spread check, the two halves' planes
    meet in a feature that is not there and about a quarter of the rim targets land more than
    0.5λ off (measured 0.24); with the check (the default, 10°) the halves' normals are too
    wide for a crease, nothing is split, and the rim keeps the targets of the unsplit fit."""
    c, rim = _holed_plate(6.0)
    base = dict(side_normal_deg=3.0, small_radius=4.0)
    near, ok0, err0 = _targets(c, **base)
    _, ok_wide, err_wide = _targets(c, split_rms=0.1, split_spread_deg=None, **base)
    _, ok, err = _targets(c, split_rms=0.1, **base)
    sel = near & rim
    assert (ok_wide & (err_wide > 0.5))[sel].mean() > 0.1
    assert (ok & (err > 0.5))[sel].mean() <= (ok0 & (err0 > 0.5))[sel].mean() + 0.01
    assert (ok & (err <= 0.25))[sel].mean() >= (ok0 & (err0 <= 0.25))[sel].mean() - 0.01


def test_surface_gate_withdraws_virtual_edges_over_a_narrow_cone_chamfer():
    """A cylinder whose top rim is cut by a cone 1λ wide: MC33 cannot resolve the chamfer, so the
    sides meet in the rim that is not there, about 0.7λ outside the input surface; the gate
    (max_surface_dist) withdraws those targets and keeps the good ones."""
    res, w, r, h = 40, 1.0 / 40, 0.4, 0.3
    top = r + h - w                         # a cone through (r - w, h) and (r, h - w)
    solid = Manifold.cylinder(h, r, r, 96) ^ Manifold.cylinder(top, top, 0.0, 96)
    shape, why = shape_from_manifold(solid, "cone_chamfer", 0, normalise=False)
    assert shape is not None, why
    c = make_coarse(shape, seed=1, resolution=res, collapse_fraction=None)
    kw = dict(side_normal_deg=3.0, small_radius=4.0, split_rms=0.1)
    near, ok_any, err_any = _targets(c, **kw)
    _, ok_gate, err_gate = _targets(c, max_surface_dist=0.65, **kw)
    bad_any = np.sum(near & ok_any & (err_any > 0.5))
    bad_gate = np.sum(near & ok_gate & (err_gate > 0.5))
    assert bad_any >= 50 and bad_gate <= 0.6 * bad_any      # measured 116 -> 59
    good = lambda ok, err: np.mean(ok[near] & (err[near] <= 0.05))     # noqa: E731
    assert good(ok_gate, err_gate) >= good(ok_any, err_any) - 0.01   # measured 0.673 -> 0.675


def _wedge_points(chamfer: float | None, third_side: bool = False):
    """Input vertices around a convex right-angled edge along z (the solid is x < 0, y < 0; λ = 1):
    the two sides, and either a chamfer ``x + y = -chamfer`` between them or nothing (a sharp
    edge); ``third_side`` adds a face across the edge (z = 0.3), as at a corner of the part."""
    s = np.linspace(0.05, 1.9, 12)
    z = np.linspace(-0.9, 0.9, 7)
    pts = [np.c_[np.zeros_like(s), -s, zz * np.ones_like(s)] for zz in z]          # side x = 0
    pts += [np.c_[-s, np.zeros_like(s), zz * np.ones_like(s)] for zz in z]         # side y = 0
    if chamfer is not None:
        u = np.linspace(0.1, 0.9, 5) * chamfer
        pts = [p[np.abs(p[:, 0] + p[:, 1]) > chamfer] for p in pts]               # sides end at the creases
        pts += [np.c_[-u, -(chamfer - u), zz * np.ones_like(u)] for zz in z]
    if third_side:
        g = -np.linspace(0.15, 1.2, 5)
        pts.append(np.array([[a, b, 0.3] for a in g for b in g]))
    return np.concatenate(pts)


def test_facet_rule_withdraws_targets_over_a_narrow_chamfer_only():
    """Two plane sides meet at a virtual edge; input vertices past both planes between them are
    a facet the band covers, and the target is doubted; a sharp edge and a third side across
    the edge (a corner of the part) are not."""
    from scipy.spatial import cKDTree

    from prs_jax.priors.refine import _facet_doubts

    x = np.zeros((1, 3))
    n1, n2 = np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]])
    for chamfer, third, doubted in ((None, False, False), (None, True, False), (0.9, False, True),
                                    (0.3, False, True)):
        v = _wedge_points(chamfer, third)
        assert _facet_doubts(v, cKDTree(v), 2.0, x, n1, n2, 1.0)[0] == doubted, (chamfer, third)
        # the same edge concave (the solid on the other side): the facet lies outside both planes
        assert _facet_doubts(v, cKDTree(v), 2.0, x, -n1, -n2, 1.0)[0] == doubted, (chamfer, third)


def test_facet_rule_withdraws_wrong_targets_over_facets_narrower_than_the_band():
    """Blocks whose edges are coarse polygonal fillets a fraction of a voxel wide (the `facets`
    probe family): MC33 cannot show the facets, so the sides meet at the corner they cut off.
    The facet rule withdraws many of those wrong targets and keeps the good ones."""
    from prs_jax.shapes.procedural import generate_shape

    bad, good = np.zeros(2), np.zeros(2)
    for seed in (1, 2, 5):
        c = make_coarse(generate_shape(seed, family="facets"), seed=seed, resolution=40, collapse_fraction=None)
        for k, facet_radius in enumerate((None, 2.0)):
            near, ok, err = _targets(c, **{**RefineConfig().kwargs(), "facet_radius": facet_radius})
            bad[k] += np.sum(near & ok & (err > 0.5))
            good[k] += np.mean(ok[near] & (err[near] <= 0.05)) / 3
    assert bad[0] >= 100 and bad[1] <= 0.75 * bad[0]            # measured 225 -> 142
    assert good[1] >= good[0] - 0.005                           # measured 0.152 -> 0.152
