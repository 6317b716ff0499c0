"""The feature-aware collapse (prs_jax.remesh.collapse): each collapse keeps the mesh valid and
the input within the tolerance; merged feature vertices land on the feature; frozen vertices and
their faces are kept; in the pipeline it is valid and guarded, and ``prs remesh --collapse``
takes a fraction or ``none``."""

import numpy as np
import pytest

from prs_jax.coarse import make_coarse
from prs_jax.mesh import allocate, check_invariants
from prs_jax.mesh.host import surface_distance, surface_distance_to
from prs_jax.mesh.info import invariant_summary
from prs_jax.mesh.invariants import output_violations
from prs_jax.remesh.collapse import CollapseConfig, collapse_edges, point_triangle_distance
from prs_jax.shapes import box_shape
from tests.support.synthetic import cube_edge_distance

HALF = 0.5


@pytest.fixture(scope="module")
def cube():
    c = make_coarse(box_shape((1.0, 1.0, 1.0)), seed=0, resolution=24, rotate=False, collapse_fraction=None)
    v = np.asarray(c.mc_verts, np.float64)
    d, q = cube_edge_distance(v, HALF)
    near = d <= 2.0 * c.voxel_size
    return v, np.asarray(c.mc_faces, np.int64), c.voxel_size, q, near


def _valid(v, f, ref_v, ref_f):
    out, ref = invariant_summary(v, f), invariant_summary(ref_v, ref_f)
    return output_violations(out, ref, same_vertices=False)


def test_point_triangle_distance_matches_a_dense_sampling():
    rng = np.random.default_rng(0)
    tri = rng.normal(size=(50, 3, 3))
    p = rng.normal(size=(50, 3)) * 2
    d = point_triangle_distance(p, tri[:, 0], tri[:, 1], tri[:, 2])
    # barycentric grid on each triangle: the true distance is at most the sampled one, and close
    s, t = np.meshgrid(np.linspace(0, 1, 201), np.linspace(0, 1, 201))
    keep = s + t <= 1
    s, t = s[keep], t[keep]
    pts = tri[:, None, 0] + s[None, :, None] * (tri[:, None, 1] - tri[:, None, 0]) \
        + t[None, :, None] * (tri[:, None, 2] - tri[:, None, 0])
    sampled = np.linalg.norm(pts - p[:, None], axis=-1).min(1)
    assert np.all(d <= sampled + 1e-9)
    assert np.all(sampled - d < 0.02)
    # a degenerate triangle (a segment) is measured by its edges
    z = point_triangle_distance(np.array([[0.0, 1.0, 0.0]]), np.zeros((1, 3)), np.array([[1.0, 0, 0]]),
                                np.array([[2.0, 0, 0]]))
    assert z[0] == pytest.approx(1.0)


def test_triangle_quality_gives_the_smallest_corner_angles_sine():
    from prs_jax.remesh.collapse import _triangle_quality
    rng = np.random.default_rng(1)
    tri = rng.normal(size=(200, 3, 3))
    tri[0] = [[0, 0, 0], [1, 0, 0], [2, 0, 0]]            # collinear: a zero angle
    tri[1] = [[0, 0, 0], [0, 0, 0], [1, 1, 0]]            # two corners at one point
    tri[2] = [[0, 0, 0], [1, 0, 0], [0.5, 1e-4, 0]]       # a needle
    rows = [np.ascontiguousarray(tri[:, k].T) for k in range(3)]
    area, sine, normal = _triangle_quality(*rows)

    def corner(a, b, c):
        u, w = b - a, c - a
        cos = np.einsum("ij,ij->i", u, w) / np.maximum(np.linalg.norm(u, axis=1) * np.linalg.norm(w, axis=1), 1e-300)
        return np.arccos(np.clip(cos, -1, 1))

    smallest = np.minimum(np.minimum(corner(tri[:, 0], tri[:, 1], tri[:, 2]), corner(tri[:, 1], tri[:, 2], tri[:, 0])),
                          corner(tri[:, 2], tri[:, 0], tri[:, 1]))
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    np.testing.assert_allclose(area, 0.5 * np.linalg.norm(cross, axis=1), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(sine[3:], np.sin(smallest[3:]), rtol=1e-9)
    assert sine[0] == 0 and sine[1] == 0 and sine[2] == pytest.approx(np.sin(smallest[2]), rel=1e-6)
    unit = cross[3:] / np.linalg.norm(cross[3:], axis=1, keepdims=True)
    np.testing.assert_allclose(normal[:, 3:].T, unit, atol=1e-12)


def test_length_order_is_lexsorts_with_ties_broken_by_the_second_key():
    from prs_jax.remesh.collapse import _length_order
    rng = np.random.default_rng(2)
    for n in (0, 1, 2, 50, 5000):
        length = np.round(rng.random(n) * 8) / 8          # many exact ties
        tiebreak = rng.random(n)
        np.testing.assert_array_equal(_length_order(length, tiebreak), np.lexsort((tiebreak, length)))
    distinct = rng.random(300)
    np.testing.assert_array_equal(_length_order(distinct, rng.random(300)), np.argsort(distinct))


def test_one_ring_from_faces_is_the_one_ring_over_their_edges(cube):
    """The collapse's face-based dilation marks exactly the vertices one edge away (or marked),
    counted from the edge list by brute force, and two hops are two such rings."""
    from prs_jax.mesh.host import unique_edges
    from prs_jax.remesh.collapse import _dilate

    rng = np.random.default_rng(4)
    faces = cube[1]
    edges = unique_edges(faces)[0]
    n = int(faces.max()) + 1
    for share in (0.0, 0.01, 0.2):
        mask = rng.random(n) < share
        rings = [mask]
        for _ in range(2):
            grown = rings[-1].copy()
            for a, b in edges:
                if rings[-1][a] or rings[-1][b]:
                    grown[a] = grown[b] = True
            rings.append(grown)
        np.testing.assert_array_equal(_dilate(mask, faces), rings[1])
        np.testing.assert_array_equal(_dilate(mask, faces, 2), rings[2])


def test_collapse_without_targets_stays_valid_on_the_input_and_keeps_input_vertices(cube):
    v, f, lam, _, _ = cube
    r = collapse_edges(v, f, voxel_size=lam)
    assert len(r.faces) < 0.6 * len(f)
    assert _valid(r.verts, r.faces, v, f) == []
    # every input vertex stays within the tolerance (a little slack: only each collapse's own
    # star is checked, the guard measures the whole mesh)
    assert surface_distance(v, r.verts, r.faces).max() <= 0.35 * lam
    # half-edge collapses: every output vertex is the input vertex it kept the index of
    np.testing.assert_array_equal(r.verts, v[r.source])
    # owner: each input vertex maps to a collapsed vertex within a few λ of it
    assert np.linalg.norm(r.verts[r.owner] - v, axis=1).max() < 3 * lam
    assert r.report["applied"] > 0 and r.report["faces"] == len(r.faces)


def test_untargeted_merges_keep_only_vertices_on_the_input_surface(cube):
    """A mesh whose vertices were moved off the input surface (``input_verts`` the original
    ones): a merge without targets keeps one end, and only ends still at their input position,
    or within the tolerance of the input surface, may be kept."""
    v, f, lam, _, _ = cube
    rng = np.random.default_rng(3)
    moved = rng.random(len(v)) < 0.3
    w = v + np.where(moved[:, None], rng.normal(size=v.shape) * 0.3 * lam, 0.0)
    r = collapse_edges(w, f, voxel_size=lam, input_verts=v, input_faces=f)
    assert r.report["applied"] > 0
    assert r.report["rejected"].get("surface", 0) > 0
    # every vertex that absorbed another is on the input surface (within the tolerance)
    absorbed = np.bincount(r.owner, minlength=len(r.verts)) > 1
    d = surface_distance_to(v, f)(r.verts[absorbed])
    assert absorbed.sum() > 0 and d.max() <= CollapseConfig().tolerance * lam + 1e-12


def test_merged_feature_vertices_land_on_the_feature(cube):
    v, f, lam, q, near = cube
    r = collapse_edges(v, f, voxel_size=lam, target=q, has_target=near, config=CollapseConfig(face_fraction=0.33))
    assert _valid(r.verts, r.faces, v, f) == []
    moved = np.linalg.norm(r.verts - v[r.source], axis=1) > 1e-9
    assert moved.sum() > 20                      # vertices merged onto their mean target
    d, _ = cube_edge_distance(r.verts[moved], HALF)
    assert np.median(d) < 0.05 * lam and d.max() < 0.5 * lam
    # carried targets are the input's (or a mean of two on the same edge): still on the edges
    dt, _ = cube_edge_distance(r.target[r.has_target], HALF)
    assert dt.max() < 0.5 * lam


def test_targets_that_disagree_never_merge(cube):
    v, f, lam, q, near = cube
    # every near vertex targets a point far from its neighbours' (alternating by index)
    bogus = q + np.where((np.arange(len(v)) % 2 == 0)[:, None], 3 * lam, -3 * lam) * np.array([1.0, 0, 0])
    r = collapse_edges(v, f, voxel_size=lam, target=bogus, has_target=near)
    assert r.report["rejected"].get("targets", 0) > 0
    # no two near input vertices of different parity share a collapsed vertex
    owners = r.owner[near]
    parity = (np.arange(len(v)) % 2)[near]
    mixed = [np.unique(parity[owners == o]).size > 1 for o in np.unique(owners)]
    assert not any(mixed)


def test_frozen_vertices_keep_their_position_and_faces(cube):
    v, f, lam, _, _ = cube
    frozen = v[:, 0] > 0.3
    r = collapse_edges(v, f, voxel_size=lam, frozen=frozen)
    assert len(r.faces) < len(f)
    kept = np.flatnonzero(frozen)
    assert np.all(np.isin(kept, r.source))       # never merged away
    new_of = r.owner[kept]
    np.testing.assert_array_equal(r.verts[new_of], v[kept])
    # every face around a frozen vertex is still there, renumbered
    old_faces = f[np.any(frozen[f], axis=1)]
    renumbered = {tuple(np.roll(t, -int(np.argmin(t)))) for t in r.owner[old_faces]}
    present = {tuple(np.roll(t, -int(np.argmin(t)))) for t in r.faces}
    assert renumbered <= present


def test_bad_collapse_settings_are_refused():
    with pytest.raises(ValueError, match="face fraction"):
        CollapseConfig(face_fraction=0.0)
    with pytest.raises(ValueError, match="tolerance"):
        CollapseConfig(tolerance=-1.0)


def test_pipeline_collapse_is_valid_sharp_and_smaller(cube):
    from prs_jax.priors.providers import OracleProvider
    from prs_jax.remesh.pipeline import RemeshConfig, remesh

    shape = box_shape((1.0, 1.0, 1.0))
    v, f, lam, _, _ = cube
    provider = OracleProvider(shape.verts, shape.faces, shape.feature_edges)
    quiet = lambda *a, **k: None  # noqa: E731
    on = remesh(v, f, provider, RemeshConfig(voxel_size=lam, collapse=CollapseConfig()), log=quiet)
    off = remesh(v, f, provider, RemeshConfig(voxel_size=lam, collapse=None), log=quiet)
    assert len(off["faces"]) == len(f) and off["collapsed"] is None
    assert len(on["faces"]) < 0.5 * len(f) and on["report"]["collapse"]["applied"] > 0
    s_on = check_invariants(allocate(on["verts"], on["faces"])).summary()
    s_in = check_invariants(allocate(v, f)).summary()
    assert output_violations(s_on, s_in, same_vertices=False) == []
    assert on["report"]["guard"]["remaining_bad_samples"] == 0
    # sharper than without the collapse: the output's vertices near the cube's edges lie on them
    d_on, _ = cube_edge_distance(on["verts"], HALF)
    d_off, _ = cube_edge_distance(off["verts"], HALF)
    band_on, band_off = d_on[d_on < 1.5 * lam], d_off[d_off < 1.5 * lam]
    assert np.mean(band_on < 0.05 * lam) >= np.mean(band_off < 0.05 * lam)
    # snapped is on the output's vertices; owner maps every prepared vertex to one
    assert len(on["snapped"]) == len(on["verts"]) and on["owner"].max() < len(on["verts"])


def test_harm_the_collapse_made_is_replayed_before_any_edit(cube, monkeypatch):
    """A merged vertex off the surface is harm the guard cannot remove (a frozen vertex keeps
    its collapsed place): it is measured on the collapsed mesh, and the collapse is replayed
    around it before the first edit runs."""
    import prs_jax.remesh.pipeline as P
    from prs_jax.priors.providers import OracleProvider

    shape = box_shape((1.0, 1.0, 1.0))
    v, f, lam, _, _ = cube
    calls = []
    real_collapse, real_replay, real_edit = P.collapse_edges, P.replay_collapse, P._edit

    def harmful_collapse(*a, **k):
        r = real_collapse(*a, **k)
        merged = np.flatnonzero(np.bincount(r.owner, minlength=len(r.verts)) > 1)
        r.verts = r.verts.copy()
        r.verts[merged[len(merged) // 2]] *= 1.0 + 3.0 * lam      # pushed 1.5λ out of the cube
        calls.append("collapse")
        return r

    def replay(*a, **k):
        calls.append("replay")
        return real_replay(*a, **k)

    def edit(*a, **k):
        calls.append("edit")
        return real_edit(*a, **k)

    monkeypatch.setattr(P, "collapse_edges", harmful_collapse)
    monkeypatch.setattr(P, "replay_collapse", replay)
    monkeypatch.setattr(P, "_edit", edit)
    provider = OracleProvider(shape.verts, shape.faces, shape.feature_edges)
    out = P.remesh(v, f, provider, P.RemeshConfig(voxel_size=lam, collapse=CollapseConfig()), log=lambda *a, **k: None)
    assert calls[:3] == ["collapse", "replay", "edit"] and calls.count("replay") == 1
    guard = out["report"]["guard"]
    assert guard["remaining_bad_samples"] == 0 and guard["remaining_bad_vertices"] == 0


def test_replay_reproduces_the_first_run_and_keeps_frozen_vertices(cube):
    from prs_jax.remesh.collapse import replay_collapse

    v, f, lam, q, near = cube
    first = collapse_edges(v, f, voxel_size=lam, target=q, has_target=near)
    same = replay_collapse(v, f, first, target=q, has_target=near)
    np.testing.assert_array_equal(same.faces, first.faces)
    np.testing.assert_array_equal(same.verts, first.verts)
    np.testing.assert_array_equal(same.owner, first.owner)
    frozen = v[:, 0] > 0.3
    again = replay_collapse(v, f, first, target=q, has_target=near, frozen=frozen)
    assert _valid(again.verts, again.faces, v, f) == []
    assert len(first.faces) < len(again.faces) < len(f)
    kept = np.flatnonzero(frozen)
    assert np.all(np.isin(kept, again.source))
    np.testing.assert_array_equal(again.verts[again.owner[kept]], v[kept])
    old_faces = f[np.any(frozen[f], axis=1)]
    renumbered = {tuple(np.roll(t, -int(np.argmin(t)))) for t in again.owner[old_faces]}
    present = {tuple(np.roll(t, -int(np.argmin(t)))) for t in again.faces}
    assert renumbered <= present
    # away from the frozen region the replay made the first run's collapses
    assert again.report["applied"] > 0.5 * first.report["applied"] and again.report["skipped"] > 0


def test_the_collapse_does_not_depend_on_its_check_chunk(cube, monkeypatch):
    """The checks run CHECK_CHUNK candidates at a time; every candidate is checked alone, so any
    chunk size gives the same collapses, targets and refusal counts."""
    from prs_jax.remesh import collapse

    v, f, lam, q, near = cube
    whole = collapse_edges(v, f, voxel_size=lam, target=q, has_target=near)
    monkeypatch.setattr(collapse, "CHECK_CHUNK", 37)
    chunked = collapse_edges(v, f, voxel_size=lam, target=q, has_target=near)
    for name in ("verts", "faces", "owner", "source", "target", "has_target"):
        np.testing.assert_array_equal(getattr(chunked, name), getattr(whole, name))
    assert chunked.report == whole.report and whole.report["applied"] > 0


def test_the_collapse_does_not_depend_on_its_threads(cube, monkeypatch):
    """Chunks of checks and each round's face data run on a thread pool where there are cores:
    with none, one or three threads (small chunks, so that every step has several), the
    collapses, targets and refusal counts are the same."""
    import concurrent.futures

    from prs_jax.remesh import collapse

    v, f, lam, q, near = cube
    monkeypatch.setattr(collapse, "CHECK_CHUNK", 23)
    runs = []
    for pool in (None, concurrent.futures.ThreadPoolExecutor(1), concurrent.futures.ThreadPoolExecutor(3)):
        monkeypatch.setattr(collapse, "_check_pool", lambda p=pool: p)
        runs.append(collapse_edges(v, f, voxel_size=lam, target=q, has_target=near))
        if pool is not None:
            pool.shutdown()
    for run in runs[1:]:
        for name in ("verts", "faces", "owner", "source", "target", "has_target"):
            np.testing.assert_array_equal(getattr(run, name), getattr(runs[0], name))
        assert run.report == runs[0].report
    assert runs[0].report["applied"] > 0


def _bipyramid(n: int):
    """A closed bipyramid over an n-gon: apexes of degree n; with n = 3 every ring edge's ends
    share three neighbours (the link condition fails)."""
    ring = np.stack([np.cos(2 * np.pi * np.arange(n) / n), np.sin(2 * np.pi * np.arange(n) / n), np.zeros(n)], 1)
    verts = np.concatenate([ring, [[0, 0, 1.0], [0, 0, -1.0]]])
    i, j = np.arange(n), (np.arange(n) + 1) % n
    faces = np.concatenate([np.stack([i, j, np.full(n, n)], 1), np.stack([j, i, np.full(n, n + 1)], 1)])
    return verts, faces


@pytest.mark.parametrize("chunk", [65536, 5])
def test_common_neighbours_match_set_intersections(cube, monkeypatch, chunk):
    """The link condition's padded-ring comparison counts the same shared neighbours as set
    intersection, for rows narrower and wider than LINK_WIDTH and in any chunking, and returns
    the two shared ones where there are exactly two."""
    from prs_jax.mesh.host import unique_edges
    from prs_jax.remesh import collapse

    monkeypatch.setattr(collapse, "LINK_CHUNK", chunk)
    counts = []
    for faces in (cube[1], _bipyramid(3)[1], _bipyramid(20)[1]):
        edges = unique_edges(faces)[0]
        _, starts, _, ring_of, degree = collapse._rings(edges, int(faces.max()) + 1)
        common, opp = collapse._common_neighbours(edges[:, 0], edges[:, 1], ring_of, starts, degree)
        rings = [set(ring_of[a:b]) for a, b in zip(starts[:-1], starts[1:])]
        shared = [rings[a] & rings[b] for a, b in edges]
        np.testing.assert_array_equal(common, [len(x) for x in shared])
        for k in np.flatnonzero(common == 2):
            assert set(opp[k]) == shared[k]
        counts.append((int(degree.max()), np.bincount(common).tolist()))
    # the triangular bipyramid's three ring edges share three neighbours; the 20-gon's apexes
    # are wider than LINK_WIDTH
    assert counts[1][1] == [0, 0, 6, 3]
    assert counts[2][0] == 20 > collapse.LINK_WIDTH
