"""The solver's stages one by one, against hand computations and distributions."""

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.sparse import csr_matrix

from efem_np.solver.config import SolverConfig, load_preset, parse_override, preset_names
from efem_np.solver.estep import normal_angle, schedule, screened_sdf_and_grad, weights_from_errors
from efem_np.solver.joint import sample_joint
from efem_np.solver.mstep import multinomial_rows, sample_independent
from efem_np.solver.proposals import Pool, Ragged, Scene, init_pool
from efem_np.solver.reject import pose_one, prepare_codebook, proper_procrustes
from efem_np.solver.removal import duplicate_keep, inclusion_keep, surface_overlap_keep


def ragged(rows):
    owner = np.concatenate([np.full(len(r), i) for i, r in enumerate(rows)]).astype(np.int64)
    index = np.concatenate([np.asarray(r, np.int64) for r in rows])
    return Ragged.from_rows(owner, index, len(rows))[0]


# -- packed rows --------------------------------------------------------------------------------------

def test_ragged_sorts_rows_takes_and_looks_up():
    r = ragged([[5, 1, 3], [], [2, 0]])
    assert r.offsets.tolist() == [0, 3, 3, 5] and r.index.tolist() == [1, 3, 5, 0, 2]
    sub, entries = r.take([2, 0])
    assert sub.index.tolist() == [0, 2, 1, 3, 5] and entries.tolist() == [3, 4, 0, 1, 2]
    assert r.lookup([0, 0, 2, 1], [3, 2, 2, 0]).tolist() == [1, -1, 4, -1]
    dense = r.to_sparse(n_points=6).toarray()
    assert dense.tolist()[2] == [1, 0, 1, 0, 0, 0]


def test_radius_search_matches_brute_force_and_excludes():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1, 1, (2000, 3)).astype(np.float32)
    scene = Scene(pts, np.tile([0, 0, 1.0], (2000, 1)))
    centres = pts[:7]
    exclude = rng.random(2000) < 0.3
    got = scene.radius_search(centres, 0.3, exclude=exclude)
    got_cyl = scene.radius_search(centres, 0.3, cylinder=True)
    for k, c in enumerate(centres):
        d = np.linalg.norm(pts - c, axis=1)
        assert set(got.row(k)) == set(np.flatnonzero((d < 0.3) & ~exclude))
        d2 = np.linalg.norm(pts[:, :2] - c[:2], axis=1)
        assert set(got_cyl.row(k)) == set(np.flatnonzero(d2 < 0.3))
        assert np.all(np.diff(got.row(k)) > 0)
    # a smaller radius per centre, in a ball and in a cylinder
    radii = np.linspace(0.05, 0.3, 7)
    cut = scene.radius_search(centres, 0.3, exclude=exclude, radii=radii)
    cut_cyl = scene.radius_search(centres, 0.3, cylinder=True, radii=radii)
    for k, c in enumerate(centres):
        d = np.linalg.norm(pts - c, axis=1)
        assert set(cut.row(k)) == set(np.flatnonzero((d < radii[k]) & ~exclude))
        d2 = np.linalg.norm(pts[:, :2] - c[:2], axis=1)
        assert set(cut_cyl.row(k)) == set(np.flatnonzero(d2 < radii[k]))
        assert np.all(np.diff(cut.row(k)) > 0)


def test_init_pool_crops_around_available_anchors():
    rng = np.random.default_rng(1)
    pts = rng.uniform(0, 1, (3000, 3)).astype(np.float32)
    available = pts[:, 0] < 0.5
    pool = init_pool(Scene(pts, np.tile([0, 0, 1.0], (3000, 1))), available, 20, 0.1, "sphere",
                     np.random.default_rng(0), 0, 100)
    assert len(pool) == 20 and pool.ids.tolist() == list(range(100, 120))
    assert np.all(available[pool.support.index]) and np.all(pool.weight == 1)
    for k in range(20):
        row = pts[pool.support.row(k)]
        # each crop is a ball of radius 0.1 around one of its own points (the anchor)
        assert min(np.linalg.norm(row - a, axis=1).max() for a in row) < 0.2


def test_init_pool_anchors_only_where_asked_but_crops_from_all_available_points():
    rng = np.random.default_rng(2)
    pts = rng.uniform(0, 1, (4000, 3)).astype(np.float32)
    scene = Scene(pts, np.tile([0, 0, 1.0], (4000, 1)))
    available = pts[:, 0] < 0.5
    off_plane = pts[:, 0] > 0.4   # anchors only in 0.4 < x < 0.5
    pool = init_pool(scene, available, 30, 0.15, "sphere", np.random.default_rng(0), 0, 0, anchors_from=off_plane)
    assert len(pool) == 30 and np.all(available[pool.support.index])
    for k in range(30):
        row = pts[pool.support.row(k)]
        assert row[:, 0].max() > 0.4  # the anchor is in the strip
        assert row[:, 0].min() < 0.4  # and the crop reaches points outside it
    # no available point left to anchor on: anchors fall back to all available points
    none = init_pool(scene, available, 5, 0.15, "sphere", np.random.default_rng(0), 0, 0,
                     anchors_from=np.zeros(4000, bool))
    assert len(none) == 5


def test_find_planes_marks_floor_and_walls_not_objects():
    from efem_np.geometry import find_planes

    rng = np.random.default_rng(3)
    floor = np.c_[rng.uniform(0, 4, (6000, 2)), rng.normal(0, 0.003, 6000)]
    wall = np.c_[rng.normal(0, 0.003, 3000), rng.uniform(0, 4, 3000), rng.uniform(0, 2, 3000)]
    d = rng.normal(size=(800, 3))
    ball = 0.3 * d / np.linalg.norm(d, axis=1, keepdims=True) + [2, 2, 0.5]
    pts = np.concatenate([floor, wall, ball])
    on = find_planes(pts, max_planes=6, distance=0.02, min_fraction=0.05)
    assert on[:9000].mean() > 0.99 and on[9000:].mean() < 0.1
    # a plane under min_fraction ends the search, unless it is the first and always_first is set
    assert not find_planes(ball, max_planes=2, distance=0.02, min_fraction=0.5).any()
    assert find_planes(ball, max_planes=2, distance=0.02, min_fraction=0.5, always_first=True).any()


def test_find_planes_with_normals_passes_over_slabs_through_objects():
    """A grid of 15 upright cylinders: a 12 mm horizontal slab through their walls holds more points
    than a real board does, but its points face sideways. With normals the search sets each slab
    aside and goes on to the board; without them the slabs are planes."""
    from efem_np.geometry import find_planes

    def cylinder(cx, cy, r=0.04, h=0.1, sp=0.004):
        a, z = np.meshgrid(np.linspace(0, 2 * np.pi, int(2 * np.pi * r / sp), endpoint=False), np.arange(sp, h, sp),
                           indexing="ij")
        a, z = a.ravel(), z.ravel()
        return np.c_[cx + r * np.cos(a), cy + r * np.sin(a), z], np.c_[np.cos(a), np.sin(a), np.zeros(a.size)]

    gx, gy = np.meshgrid(np.arange(-0.3, 0.3, 0.004), np.arange(-0.3, 0.3, 0.004), indexing="ij")
    floor = np.c_[gx.ravel(), gy.ravel(), np.zeros(gx.size)]
    bx, by = np.meshgrid(np.arange(0.5, 0.62, 0.004), np.arange(-0.06, 0.06, 0.004), indexing="ij")
    board = np.c_[bx.ravel(), by.ravel(), np.full(bx.size, 0.3)]
    walls = [cylinder(x, y) for x in (-0.2, -0.1, 0, 0.1, 0.2) for y in (-0.15, 0, 0.15)]
    pts = np.concatenate([floor, board] + [w[0] for w in walls])
    normals = np.concatenate([np.tile([0.0, 0.0, 1.0], (len(floor) + len(board), 1))] + [w[1] for w in walls])
    part = np.r_[np.zeros(len(floor)), np.ones(len(board)), np.full(len(pts) - len(floor) - len(board), 2)]
    kw = dict(max_planes=12, distance=0.006, min_fraction=0.01, always_first=True, normals=normals)
    plain = find_planes(pts, max_angle=90.0, **kw)
    assert plain[part == 2].mean() > 0.5 and plain[part == 1].all()
    facing = find_planes(pts, max_angle=60.0, **kw)
    assert facing[part == 0].all() and facing[part == 1].all() and not facing[part == 2].any()


def test_find_planes_with_a_piece_link_passes_over_the_tops_of_objects_of_one_height():
    """Two flat-topped boxes of one height on a table, and a board: the boxes' tops lie on one
    plane that holds more points than the board, in two pieces, each under min_fraction."""
    from efem_np.geometry import find_planes

    def square(x0, y0, side, z, sp=0.004):
        gx, gy = np.meshgrid(np.arange(x0, x0 + side, sp), np.arange(y0, y0 + side, sp), indexing="ij")
        return np.c_[gx.ravel(), gy.ravel(), np.full(gx.size, z)]

    table = square(-0.5, -0.5, 1.0, 0.0)
    tops = np.concatenate([square(-0.3, -0.3, 0.16, 0.12), square(0.1, 0.1, 0.16, 0.12)])
    board = square(0.6, -0.2, 0.2, 0.3)
    pts = np.concatenate([table, tops, board])
    part = np.r_[np.zeros(len(table)), np.ones(len(tops)), np.full(len(board), 2)]
    kw = dict(max_planes=4, distance=0.006, min_fraction=len(board) / len(pts) * 0.9, always_first=True)
    assert len(tops) / 2 < kw["min_fraction"] * len(pts) < len(tops)
    plain = find_planes(pts, **kw)
    assert plain[part == 1].all() and plain[part == 2].all()
    pieces = find_planes(pts, piece_link=0.01, **kw)
    assert pieces[part == 0].all() and not pieces[part == 1].any() and pieces[part == 2].all()


def test_anchor_plane_settings_are_checked_and_scale_with_the_scene():
    cfg = SolverConfig(anchor_planes=4, anchor_plane_distance=0.02)
    assert cfg.scaled(1000.0).anchor_plane_distance == pytest.approx(20.0)
    with pytest.raises(ValueError, match="`anchor_planes`: expected an int >= 0"):
        SolverConfig(anchor_planes=-1)
    with pytest.raises(ValueError, match="`anchor_plane_distance`: expected a length > 0"):
        SolverConfig(anchor_plane_distance=0.0)


class _DistanceDecoder:
    """A decoder whose SDF is the distance to a sphere of radius 0.5 about each latent's centre."""

    rows = 0

    def sdf(self, latent, x, offsets):
        return self.sdf_and_grad(latent, x, offsets)[0]

    def sdf_and_grad(self, latent, x, offsets, band=None):
        own = np.repeat(np.arange(len(offsets) - 1), np.diff(offsets))
        q = (x - latent.center[own]) / latent.scale[own, None]
        r = np.linalg.norm(q, axis=1)
        self.rows += len(x)
        grad = q / r[:, None] / latent.scale[own, None]
        if band is not None:
            grad[np.abs(r - 0.5) > band] = np.nan
        return (r - 0.5).astype(np.float32), grad.astype(np.float32)


def test_screened_sdf_is_exact_near_the_surface_and_a_bound_elsewhere():
    from types import SimpleNamespace

    rng = np.random.default_rng(0)
    x = np.c_[rng.uniform(-0.4, 0.4, size=(6000, 2)), np.full(6000, 0.1)].astype(np.float32)   # a table top
    nbr = ragged([list(range(0, 3000)), list(range(3000, 6000))])
    latent = SimpleNamespace(center=np.array([[0.0, 0, 0], [0.05, 0, 0]]), scale=np.array([0.2, 0.25]))
    dec = _DistanceDecoder()
    full, full_grad = dec.sdf_and_grad(latent, x, nbr.offsets, band=0.1)
    dec.rows = 0
    sdf, grad, evaluated, seen = screened_sdf_and_grad(dec, latent, x, nbr, 0.2, 1.2, 0.1, 0.1)
    assert evaluated == dec.rows < 0.6 * len(x)
    near = np.abs(full) <= 0.1
    np.testing.assert_array_equal(sdf[near], full[near])
    np.testing.assert_array_equal(grad[near], full_grad[near])
    far = ~near
    assert np.all(np.abs(sdf[far]) > 0.1) and np.all(np.abs(sdf[far]) <= np.abs(full[far]) + 1e-6)
    assert np.all(np.sign(sdf[far]) == np.sign(full[far]))
    assert 0.5 < seen <= 1.0 + 1e-5                     # a distance changes by at most 1 per unit
    # a bound just above the limit stays above it in float32, where a threshold test reads it
    q = (x - latent.center[nbr.owner()]) / latent.scale[nbr.owner(), None]
    rep = np.unique(np.column_stack([nbr.owner(), np.floor(q / 0.2)]), axis=0, return_index=True, return_inverse=True)
    first = rep[1][rep[2].reshape(-1)]
    bound = (np.abs(full[first].astype(np.float64))
             - 1.2 * np.linalg.norm(x.astype(np.float64) - x[first], axis=1) / latent.scale[nbr.owner()])
    row = np.flatnonzero((bound > 0.2) & (bound.astype(np.float32) < bound))[0]
    sdf_edge, *_ = screened_sdf_and_grad(dec, latent, x, nbr, 0.2, 1.2, bound[row] - 1e-12, None)
    assert abs(float(sdf_edge[row])) > bound[row] - 1e-12
    # a bound below the truth screens out points that are in the band: `seen` shows it
    *_, seen_low = screened_sdf_and_grad(dec, latent, x, nbr, 0.2, 0.1, 0.1, 0.1)
    assert seen_low > 0.1


def test_screening_settings_are_checked_and_scale_with_the_scene():
    with pytest.raises(ValueError, match="`screen_cell`: 0.01 needs gradient_band"):
        SolverConfig(screen_cell=0.01)
    with pytest.raises(ValueError, match="`screen_lipschitz`: expected a number > 0"):
        SolverConfig(screen_lipschitz=0.0)
    # canonical units: the same cubes whatever the scene's unit
    assert SolverConfig(screen_cell=0.1, gradient_band=True).scaled(100.0).screen_cell == 0.1


# -- M-step ----------------------------------------------------------------------------------------

def test_multinomial_rows_follows_the_weights():
    rows = ragged([[0, 1, 2], [3, 4]])
    w = np.array([1.0, 3.0, 0.0, 1e-30, 3e-30])          # tiny row weights must still be exact
    pos = multinomial_rows(rows, w, 40000, np.random.default_rng(0))
    assert pos.shape == (2, 40000)
    f0 = np.bincount(pos[0], minlength=5)[:3] / 40000
    f1 = np.bincount(pos[1], minlength=5)[3:] / 40000
    np.testing.assert_allclose(f0, [0.25, 0.75, 0.0], atol=0.01)
    np.testing.assert_allclose(f1, [0.25, 0.75], atol=0.01)


def test_multinomial_all_zero_row_is_uniform_and_empty_row_refused():
    rows = ragged([[0, 1]])
    pos = multinomial_rows(rows, np.zeros(2), 20000, np.random.default_rng(0))
    assert abs(np.mean(pos == 0) - 0.5) < 0.02
    with pytest.raises(ValueError, match="at least one point"):
        multinomial_rows(ragged([[0], []]), np.ones(1), 3, np.random.default_rng(0))


def test_bernoulli_with_omega_then_raw_weights():
    # W = 1e-4 = Ω: kept with probability 1/2, then drawn in proportion to the raw W.
    rows = ragged([[0, 1]])
    pool = Pool(0, np.array([0]), rows, np.array([1.0, 1e-4]))
    hits = [np.mean(sample_independent(pool, 10, 1e-4, np.random.default_rng(s)) == 1) for s in range(3000)]
    # P(point 1 kept) = 0.5; if kept, each draw picks it with 1e-4 / (1 + 1e-4).
    assert np.mean(hits) < 0.01
    lone = Pool(0, np.array([0]), rows, np.array([0.0, 1e-4]))      # only point 1 has weight
    assert np.all(sample_independent(lone, 50, 1e-4, np.random.default_rng(0)) == 1)


# -- E-step ----------------------------------------------------------------------------------------

def test_weightless_points_draw_no_random_number():
    # the same proposal with and without points of negligible weight draws the same samples
    rows = ragged([[0, 1, 2, 3, 4]])
    w = np.array([0.5, 1e-40, 0.2, 0.0, 0.9])
    full = sample_independent(Pool(0, np.array([0]), rows, w), 50, 1e-4, np.random.default_rng(3))
    slim = sample_independent(Pool(0, np.array([0]), ragged([[0, 2, 4]]), w[[0, 2, 4]]), 50, 1e-4,
                              np.random.default_rng(3))
    np.testing.assert_array_equal(full, slim)
    assert set(full.ravel()) <= {0, 2, 4}


def test_schedule_is_truncated_linear():
    assert schedule((3, 30), 0, 10) == 3 and schedule((3, 30), 5, 10) == 16.5
    assert schedule((3, 30), 10, 10) == 30 and schedule((3, 30), 17, 10) == 30


def test_weights_follow_the_authors_formula():
    cfg = SolverConfig()
    sdf = np.array([0.0, 0.05, -0.05, 0.2, 0.01, np.nan])
    deg = np.array([0.0, 10.0, 50.0, 0.0, 80.0, 0.0])
    w, inlier = weights_from_errors(sdf, deg, cfg, step=12)        # end values: k 30 / 0.006, th 0.07 / 60
    expect = np.exp(-np.array([0, 30 * 0.05 + 0.06, 30 * 0.05 + 0.3, 100, 0.3 + 100, np.nan]))
    np.testing.assert_allclose(w[:5], expect[:5], rtol=1e-12)
    assert w[5] == 0 and inlier.tolist() == [True, True, True, False, False, False]


def test_normal_angle_is_signed():
    obs = np.array([[0, 0, 1.0], [0, 0, 1.0], [0, 0, 1.0]])
    grad = np.array([[0, 0, 5.0], [0, 0, -2.0], [0, 3.0, 3.0]])
    np.testing.assert_allclose(normal_angle(obs, grad), [0, 180, 45], atol=1e-6)


# -- removal -----------------------------------------------------------------------------------------

def masks_of(rows, n=20):
    return csr_matrix(np.array([[i in r for i in range(n)] for r in rows], dtype=float))


def test_duplicates_keep_the_best_s1_of_each_group():
    a, b = list(range(0, 10)), list(range(10, 20))
    m = masks_of([a, a[:9], b, b, a])
    keep = duplicate_keep(m, np.array([0.2, 0.9, 0.5, 0.5, 0.1]), 0.7)
    assert keep.tolist() == [False, True, True, False, False]   # tie 0.5/0.5: the first stays


def test_duplicates_with_zero_scores_keep_a_group_member():
    # The authors' argmax over all proposals would re-activate proposal 0 (not in the group).
    m = masks_of([list(range(10, 20)), list(range(0, 10)), list(range(0, 10))])
    keep = duplicate_keep(m, np.array([0.5, 0.0, 0.0]), 0.7)
    assert keep.tolist() == [True, True, False]


def test_inclusion_removes_contained_proposals_in_order():
    m = masks_of([list(range(0, 5)), list(range(0, 10)), list(range(12, 20))])
    assert inclusion_keep(m, np.ones(3, bool), 0.8).tolist() == [False, True, True]
    assert inclusion_keep(m, np.array([True, False, True]), 0.8).tolist() == [True, False, True]


def _sphere(centre, radius, n=2000, seed=0):
    d = np.random.default_rng(seed).normal(size=(n, 3))
    return np.asarray(centre) + radius * d / np.linalg.norm(d, axis=1, keepdims=True)


def test_one_surface_fitted_twice_keeps_the_more_confident():
    # scale 0.1 m per canonical unit, tolerance 0.1 canonical: surfaces within 1 cm count as shared
    one = _sphere([0, 0, 0.05], 0.05)
    shifted = _sphere([0, 0, 0.056], 0.05, seed=1)      # the same object, fitted 6 mm higher
    touching = _sphere([0.1, 0, 0.05], 0.05, seed=2)    # a neighbour touching it
    far = _sphere([1.0, 0, 0.05], 0.05, seed=3)
    scales = np.full(4, 0.1)
    keep, into = surface_overlap_keep([one, shifted, touching, far], scales, [0.5, 0.9, 0.7, 0.1], 0.5, 0.1)
    assert keep.tolist() == [False, True, True, True] and into.tolist() == [1, -1, -1, -1]
    # the decision follows the confidence, not the order
    keep, into = surface_overlap_keep([shifted, one], scales[:2], [0.2, 0.3], 0.5, 0.1)
    assert keep.tolist() == [False, True] and into.tolist() == [1, -1]
    # 1 turns the rule off; an empty surface is never removed and removes nothing
    assert surface_overlap_keep([one, shifted], scales[:2], [0.5, 0.9], 1.0, 0.1)[0].all()
    assert surface_overlap_keep([np.zeros((0, 3)), one], scales[:2], [0.9, 0.5], 0.5, 0.1)[0].all()


def test_one_surface_rule_against_a_brute_force_count():
    a, b = _sphere([0, 0, 0], 0.05, 500), _sphere([0.03, 0, 0], 0.05, 500, seed=5)
    gaps = np.linalg.norm(a[:, None] - b[None], axis=-1).min(axis=1)
    share = np.mean(gaps < 0.1 * 0.1)
    assert 0.05 < share < 0.95
    for th in (share - 0.01, share + 0.01):
        keep, _ = surface_overlap_keep([a, b], [0.1, 0.1], [0.1, 0.2], th, 0.1)
        assert keep.tolist() == [share <= th, True]


# -- joint phase -------------------------------------------------------------------------------------

def test_joint_sampling_shares_points_by_score_times_weight():
    # Point 0 is claimed by both proposals: S·W = 0.3 vs 0.1 (Ω tiny), so A owns it 3/4 of the time.
    rows_a, rows_b = ragged([[0, 1]]), ragged([[0, 2]])
    a = Pool(0, np.array([0]), rows_a, np.array([1.0, 1.0]), stationarity=np.array([0.3]))
    b = Pool(1, np.array([1]), rows_b, np.array([1.0, 1.0]), stationarity=np.array([0.1]))
    share = []
    for seed in range(400):
        sa, sb = sample_joint([a, b], 3, [50, 50], 1e-9, np.random.default_rng(seed))
        share.append(np.any(sa == 0))
        assert not np.any(sb == 1) and not np.any(sa == 2)
    assert abs(np.mean(share) - 0.75) < 0.07


def test_joint_sampling_gives_an_unowned_proposal_its_best_free_point():
    rows = ragged([[0, 1, 2]])
    pool = Pool(0, np.array([0]), rows, np.array([1e-12, 3e-12, 2e-12]), stationarity=np.array([1.0]))
    (samples,) = sample_joint([pool], 3, [20], 1.0, np.random.default_rng(0))   # Ω dwarfs S·W
    assert np.all(samples == 1)


# -- rejection: pose ------------------------------------------------------------------------------

def test_proper_procrustes_never_reflects():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(50, 3))
    r = Rotation.random(random_state=1).as_matrix()
    np.testing.assert_allclose(proper_procrustes((a @ r.T).T @ a), r, atol=1e-10)
    mirrored = a * [1, 1, -1]                    # best orthogonal fit is a reflection
    got = proper_procrustes(mirrored.T @ a)
    assert np.isclose(np.linalg.det(got), 1.0)


def test_pose_from_codebook_recovers_a_similarity(tmp_path):
    from solver_helpers import SphereFitPrior, SMALL, sphere_params
    from efem_np.solver.codebook import pca_basis
    from efem_np.nn.weights import load_weights, save_weights

    path = save_weights(tmp_path / "p.npz", sphere_params(), SMALL, categories=["x"], up_axis="z")
    prior = SphereFitPrior(load_weights(path))
    rng = np.random.default_rng(3)
    # An asymmetric canonical shape: an ellipsoid with a bump.
    v = rng.normal(size=(4000, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    shape = v * [0.5, 0.3, 0.2] + np.where(v[:, :1] > 0.8, 0.15, 0.0) * [1, 0, 0]
    lat = prior.encode(shape[rng.integers(0, 4000, SMALL.n_points)][None])
    basis, proj, var = pca_basis(lat.z_so3)
    cb = prepare_codebook({"z_so3": lat.z_so3, "z_inv": lat.z_inv, "scale": lat.scale, "center": lat.center,
                           "z_so3_proj": proj, "pcl": shape[None].astype(np.float16)})
    r = Rotation.from_euler("zyx", [40, 25, -60], degrees=True).as_matrix()
    s, t = 0.2, np.array([1.0, -2.0, 0.5])
    world = s * shape @ r.T + t
    obs = lat.transformed(r, s, t)
    cfg = SolverConfig(retrieval_k=(1, 0, 0), icp_iterations=3)
    rot, trans, scale, s_db, score, _ = pose_one(world, np.asarray(obs.center[0], np.float64), obs.z_so3[0],
                                              obs.z_inv[0], float(obs.scale[0]), cb, cfg)
    angle = np.degrees(Rotation.from_matrix(rot @ r.T).magnitude())
    assert angle < 3 and abs(scale - s) < 1e-3 * s and score > 0.9
    np.testing.assert_allclose(trans, t, atol=0.01 * s)
    # the balanced score equals the pooled one for clouds of equal size, and differs only in its
    # weighting when they are not
    center = np.asarray(obs.center[0], np.float64)
    args = (center, obs.z_so3[0], obs.z_inv[0], float(obs.scale[0]), cb, cfg)
    assert pose_one(world, *args, balanced_score=True)[4] == pytest.approx(score, abs=1e-12)
    fewer = world[:1000] + 0.4 * s * np.eye(3)[0] * (np.arange(1000)[:, None] % 2)  # half the samples moved off
    pooled = pose_one(fewer, *args)[4]
    balanced = pose_one(fewer, *args, balanced_score=True)[4]
    assert balanced != pytest.approx(pooled) and 0 < pooled < 1 and 0 < balanced < 1


# -- presets -------------------------------------------------------------------------------------------

def test_every_shipped_preset_loads_and_mirrors_the_authors():
    assert {"mug", "mug_synthetic", "kitchen", "chair", "chair_synthetic", "chair_scannet"} <= set(preset_names())
    mug = load_preset("mug")
    assert mug.init_count == (400,) and mug.init_radius == 0.07 and mug.sdf_th == (0.1, 0.07)
    # not the authors' (0.11 m, radial 0.03-0.08 m): mugs up to 18 cm across with the handle
    assert mug.error_radius == 0.14 and mug.scale_radial == (0.03, 0.13)
    # a speed setting that leaves every result as it is (test_segment), in every preset
    assert all(load_preset(name).gradient_band for name in preset_names())
    assert load_preset("mug_synthetic").sdf_th == (0.1, 0.1)
    scannet = load_preset("chair_scannet")
    assert scannet.init_crop == "cylinder" and scannet.episodes == 3 and scannet.orientation_range == (0, 35)
    assert load_preset("chair").retrieval_k == (23, 1, 1) and load_preset("chair").n_store == 30000
    # not the authors': their 0.65 m neighbourhood for every proposal, and a wider one for a chair standing apart
    assert load_preset("chair").error_radius == 0.65 and load_preset("chair").seed_reach == 0.85
    assert all(load_preset(name).seed_reach == 0 for name in preset_names() if name != "chair")
    # our addition, the same in every preset
    assert {(c.surface_overlap_th, c.surface_overlap_tol, c.surface_overlap_points)
            for c in map(load_preset, preset_names())} == {(0.5, 0.1, 0.3)}


def test_preset_overrides_from_mapping_yaml_and_text(tmp_path):
    assert load_preset({"init_count": [50]}).init_count == (50,)
    assert load_preset("chair", {"phase2_steps": 0}).phase2_steps == 0
    f = tmp_path / "p.yaml"
    f.write_text("init_radius: 0.1\nphase1_steps: 3\n")
    cfg = load_preset(f)
    assert cfg.init_radius == 0.1 and cfg.phase1_steps == 3 and cfg.error_radius == SolverConfig().error_radius
    assert parse_override("init_crop=cylinder") == ("init_crop", "cylinder")
    assert parse_override("sdf_k=[1, 2]") == ("sdf_k", [1, 2])


@pytest.mark.parametrize("bad, match", [
    ({"init_radus": 0.1}, "unknown solver setting `init_radus`"),
    ({"init_crop": "cube"}, "`init_crop`"),
    ({"sdf_k": [1]}, "`sdf_k`"),
    ({"phase1_steps": -1}, "`phase1_steps`"),
    ({"mesh_resolution": 100}, "`mesh_resolution`"),
    ({"init_radius": 0}, "`init_radius`"),
])
def test_bad_settings_are_named(bad, match):
    with pytest.raises(ValueError, match=match):
        load_preset("mug", bad)


def test_unknown_preset_name_lists_the_shipped_ones():
    with pytest.raises(ValueError, match="mug_synthetic"):
        load_preset("mugs")
    with pytest.raises(ValueError, match="KEY=VALUE"):
        parse_override("init_count")


def test_scaled_config_scales_lengths_only():
    cfg = load_preset("mug").scaled(2.0)
    assert cfg.init_radius == 0.14 and cfg.error_radius == 0.28 and cfg.scale_height == (0.03, 0.2)
    assert cfg.sdf_th == (0.1, 0.07) and cfg.coverage_sdf_th == 0.03


def test_a_duplicate_gives_its_mask_to_the_instance_it_lies_on():
    import trimesh

    from efem_np.solver.solve import _merge_one_surface

    def cand(z, score, mask, id=0):
        mesh = trimesh.creation.icosphere(subdivisions=3, radius=0.05).apply_translation([0, 0, z])
        return dict(id=id, mesh=mesh, scale=0.1, score=score, mask=np.asarray(mask))

    upper, lower, other = cand(0.056, 0.7, [5, 6, 7, 8], 3), cand(0.05, 0.5, [1, 2, 5, 6], 4), cand(0.3, 0.6, [20, 21], 5)
    out = _merge_one_surface([upper, lower, other], SolverConfig())
    assert [c["score"] for c in out] == [0.7, 0.6]
    assert out[0]["mask"].tolist() == [1, 2, 5, 6, 7, 8] and out[1]["mask"].tolist() == [20, 21]
    assert out[0]["merged"] == [4] and "merged" not in out[1]      # what the fate report reads
    # sharing fewer of its points than surface_overlap_points (0.3): two objects, both kept
    upper, lower = cand(0.056, 0.7, [5, 6, 7, 8]), cand(0.05, 0.5, [1, 2, 3, 5])
    assert len(_merge_one_surface([upper, lower, other], SolverConfig())) == 3


def test_a_proposal_sampled_as_one_point_ends_without_a_warning(tmp_path):
    from efem_np.solver.solve import _estimate, _Timer
    from solver_helpers import make_sphere_prior, sphere_scene

    prior = make_sphere_prior(tmp_path)
    pts, nrm, _ = sphere_scene([(0.0, 0.0, 0.05)], table=0.15)
    scene = Scene(pts, nrm)
    pool = init_pool(scene, np.ones(len(pts), bool), 3, 0.07, "sphere", np.random.default_rng(0), 0, 0)
    samples = np.stack([pool.support.row(k)[np.random.default_rng(k).integers(0, len(pool.support.row(k)),
                                                                             prior.n_points)] for k in range(3)])
    samples[1] = samples[1, 0]                   # what the joint M-step gives a proposal that owns no point
    out = _estimate(scene, prior, pool, samples, SolverConfig(), 0, None, _Timer(), 14)
    assert out.ids.tolist() == [pool.ids[0], pool.ids[2]] and len(out.inliers) == 2
    samples[[0, 2]] = samples[1]
    out = _estimate(scene, prior, pool, samples, SolverConfig(), 0, None, _Timer(), 14)
    assert len(out) == 0 and len(out.inliers) == 0


def _two_spheres_four_crops(tmp_path):
    """The sphere prior, two spheres on a table, and a pool of four proposals: each sphere's points
    twice (0, 1, then 2, 3), with the generator the tests draw from next."""
    from solver_helpers import make_sphere_prior, sphere_scene

    prior = make_sphere_prior(tmp_path)
    pts, nrm, inst = sphere_scene([(0.0, 0.0, 0.05), (0.25, 0.0, 0.05)], table=0.3)
    scene = Scene(pts, nrm)
    rng = np.random.default_rng(0)
    spheres = [np.flatnonzero(inst == 0), np.flatnonzero(inst == 1)]
    pool = init_pool(scene, np.ones(len(pts), bool), 0, 0.07, "sphere", rng, 0, 0, crops=spheres + spheres)
    return prior, pts, scene, spheres, pool, rng


def test_mstep_guard_keeps_the_previous_latent_of_a_proposal_whose_new_one_lost_its_object(tmp_path):
    from efem_np.nn import Latent
    from efem_np.solver.solve import _estimate, _Timer

    prior, pts, scene, spheres, pool, rng = _two_spheres_four_crops(tmp_path)

    def draw(p):
        return np.stack([p.support.row(k)[rng.choice(p.support.counts[k], prior.n_points, p=p.weight[
            p.support.offsets[k]:p.support.offsets[k + 1]] / p.weight[p.support.offsets[k]:p.support.offsets[k + 1]].sum())]
            for k in range(len(p))])

    first = _estimate(scene, prior, pool, draw(pool), SolverConfig(), 0, None, _Timer(), 14)
    samples = draw(first)
    good = prior.encode(pts[samples])

    class Halving(type(prior)):
        """The encoder's failure: one draw of a proposal's points gives half its scale."""
        def encode(self, points):
            lat = super().encode(points)
            scale = lat.scale.copy()
            scale[1] *= 0.5
            return Latent(lat.z_so3, lat.z_inv, scale, lat.center)

    prior.__class__ = Halving
    stats = {}
    runs = {}
    for guard in (0.0, 0.5):
        profile = []
        runs[guard] = _estimate(scene, prior, first, samples, SolverConfig(mstep_guard=guard, phase1_steps=1), 1, None, _Timer(), 14,
                                profile=profile)
        stats[guard] = profile[0]
    off, on = runs[0.0], runs[0.5]
    assert off.inliers[1] < 0.5 * first.inliers[1]                    # the halved latent lost its object
    assert on.ids.tolist() == first.ids.tolist() and len(on.inliers) == len(first)
    # proposal 1 keeps its previous latent, evaluated again: as good as a sound draw
    assert on.latent.scale[1] == first.latent.scale[1]
    assert on.stationarity[1] > 0.9 and abs(on.latent.scale[1] - good.scale[1]) < 0.05 * good.scale[1]
    assert on.inliers[1] > 2 * off.inliers[1]
    assert stats[0.5]["guard_checked"] == 1 and stats[0.5]["guard_kept"] == 1 and "guard_kept" not in stats[0.0]
    assert stats[0.5]["queries"] == stats[0.0]["queries"] + on.support.counts[1]
    # every other proposal is the unguarded step's, entry for entry
    for k in (0, 2, 3):
        np.testing.assert_array_equal(on.support.row(k), off.support.row(k))
        lo, hi = on.support.offsets[k], on.support.offsets[k + 1]
        olo, ohi = off.support.offsets[k], off.support.offsets[k + 1]
        np.testing.assert_array_equal(on.weight[lo:hi], off.weight[olo:ohi])
        assert on.latent.scale[k] == off.latent.scale[k] and on.stationarity[k] == off.stationarity[k]
    assert on.extra["held"].tolist() == [False, True, False, False]
    # held once only: the same loss at the next step stands, as it would without the guard
    profile = []
    again = _estimate(scene, prior, on, draw(on), SolverConfig(mstep_guard=0.5, phase1_steps=1), 2, None, _Timer(), 14,
                      profile=profile)
    assert again.inliers[1] < 0.5 * on.inliers[1] and again.latent.scale[1] < 0.6 * on.latent.scale[1]
    assert profile[0]["guard_checked"] == 0 and not again.extra["held"].any()
    # never in phase 1
    profile = []
    early = _estimate(scene, prior, first, samples, SolverConfig(mstep_guard=0.5, phase1_steps=2), 1, None, _Timer(),
                      14, profile=profile)
    assert early.latent.scale[1] == off.latent.scale[1] and "guard_checked" not in profile[0]
    # never at the last step, which makes the output masks
    profile = []
    last = _estimate(scene, prior, first, samples, SolverConfig(mstep_guard=0.5, phase1_steps=1), 1, None, _Timer(),
                     1, profile=profile)
    assert last.latent.scale[1] == off.latent.scale[1] and "guard_checked" not in profile[0]
    with pytest.raises(ValueError, match="`mstep_guard`"):
        SolverConfig(mstep_guard=1.5)


def test_latent_memory_sends_a_shrinking_proposal_back_to_its_best_latent(tmp_path):
    from efem_np.nn import Latent
    from efem_np.solver.solve import _estimate, _LatentMemory, _Timer

    # crops 0 and 2 sit on the first sphere, 1 and 3 on the second
    prior, pts, scene, spheres, pool, rng = _two_spheres_four_crops(tmp_path)
    cfg = SolverConfig(latent_memory=0.8, phase1_steps=15)

    def draw(p):
        return np.stack([p.support.row(k)[np.random.default_rng(k).integers(0, p.support.counts[k], prior.n_points)]
                         for k in range(len(p))])

    memory = _LatentMemory()
    # before the schedule's end the thresholds still move: such a step's inliers are not recorded
    _estimate(scene, prior, pool, draw(pool), cfg, cfg.schedule_end_step - 1, None, _Timer(), 19, memory=memory)
    assert memory.best == {}
    start = cfg.schedule_end_step
    first = _estimate(scene, prior, pool, draw(pool), cfg, start, None, _Timer(), 19, memory=memory)
    assert sorted(memory.best) == [0, 1, 2, 3] and memory.best[1][0] == first.inliers[1]
    # started at phase 2 (latent_memory_start), it records nothing in phase 1
    late_cfg, late = dataclasses.replace(cfg, latent_memory_start=cfg.phase1_steps), _LatentMemory()
    _estimate(scene, prior, pool, draw(pool), late_cfg, start, None, _Timer(), 19, memory=late)
    assert late.best == {}
    _estimate(scene, prior, pool, draw(pool), late_cfg, cfg.phase1_steps, None, _Timer(), 19, memory=late)
    assert sorted(late.best) == [0, 1, 2, 3]

    class Shrinking(type(prior)):
        """A prior that reconstructs the second sphere too small."""
        def encode(self, points):
            lat = super().encode(points)
            scale = lat.scale.copy()
            scale[[1, 3]] *= 0.6
            return Latent(lat.z_so3, lat.z_inv, scale, lat.center)

    prior.__class__ = Shrinking
    # each proposal's next draw from its own sphere, as a converged M-step draws
    samples = np.stack([rng.choice(spheres[k % 2], prior.n_points) for k in range(4)])
    runs, stats = {}, {}
    for share in (0.0, 0.8):
        profile, mem = [], _LatentMemory()
        mem.best = dict(memory.best)
        runs[share] = _estimate(scene, prior, first, samples, dataclasses.replace(cfg, latent_memory=share),
                                start + 1, None, _Timer(), 19, profile=profile, memory=mem)
        stats[share] = profile[0]
    off, on = runs[0.0], runs[0.8]
    for k in (1, 3):
        assert off.inliers[k] < 0.8 * first.inliers[k]
        # back on its best latent, explaining more than the shrunken one
        assert on.latent.scale[k] == first.latent.scale[k] and on.inliers[k] > off.inliers[k]
    for k in (0, 2):     # no loss, no second evaluation
        np.testing.assert_array_equal(on.support.row(k), off.support.row(k))
        assert on.stationarity[k] == off.stationarity[k] and on.latent.scale[k] == off.latent.scale[k]
    assert stats[0.8]["memory_kept"] == 2 and "memory_kept" not in stats[0.0]
    assert stats[0.8]["queries"] == stats[0.0]["queries"] + on.support.counts[1] + on.support.counts[3]
    # at the last step it holds too, unless latent_memory_last is off: that step makes the output
    for at_last in (True, False):
        profile, mem = [], _LatentMemory()
        mem.best = dict(memory.best)
        last = _estimate(scene, prior, first, samples, dataclasses.replace(cfg, latent_memory_last=at_last),
                         start + 1, None, _Timer(), start + 1, profile=profile, memory=mem)
        if at_last:
            assert profile[0]["memory_kept"] == 2 and last.latent.scale[1] == first.latent.scale[1]
        else:
            assert "memory_kept" not in profile[0] and last.latent.scale[1] == off.latent.scale[1]
    # a new phase starts without a memory: the first step only records
    memory.forget()
    again = _estimate(scene, prior, first, samples, cfg, 15, None, _Timer(), 19, memory=memory)
    assert again.latent.scale[1] == off.latent.scale[1] and memory.best[1][0] == again.inliers[1]
    with pytest.raises(ValueError, match="`latent_memory`"):
        SolverConfig(latent_memory=1.5)
    with pytest.raises(ValueError, match="`latent_memory_last`: expected true or false"):
        SolverConfig(latent_memory_last="no")
    for start in (-2, 1.5, True):
        with pytest.raises(ValueError, match="`latent_memory_start`: expected a step"):
            SolverConfig(latent_memory_start=start)
    for key in ("latent_memory", "mstep_guard"):      # a word, not a share: named, not a TypeError
        with pytest.raises(ValueError, match=f"`{key}`: expected a number"):
            SolverConfig(**{key: "half"})


def test_thin_walls_that_touch_are_two_objects_because_each_sees_its_own_points():
    # a bowl nested in a bowl, as thin shells a wall's thickness apart: their surfaces are close
    # everywhere, but the points each one explains are its own
    def shell(r_in, r_out, seed):
        return np.concatenate([_sphere([0, 0, 0], r_in, seed=seed), _sphere([0, 0, 0], r_out, seed=seed + 1)])

    inner, outer = shell(0.045, 0.05, 0), shell(0.0505, 0.0555, 2)
    args = ([inner, outer], [0.1, 0.1], [0.2, 0.9], 0.5, 0.1)
    assert surface_overlap_keep(*args)[0].tolist() == [False, True]              # surfaces alone: merged
    own = [np.arange(0, 500), np.arange(480, 1500)]                                # 20 of 500 points shared
    assert surface_overlap_keep(*args, masks=own, points_th=0.3)[0].tolist() == [True, True]
    split = [np.arange(0, 500), np.arange(250, 1500)]                              # half its points: one object
    keep, into = surface_overlap_keep(*args, masks=split, points_th=0.3)
    assert keep.tolist() == [False, True] and into.tolist() == [1, -1]


def test_chair_room_is_the_chair_preset_with_anchors_off_the_planes():
    # ... as the chair preset was before its component seeds, mask completion, plane normal test,
    # support-piece masks, latent memory, wide seeds and second episode, which were not measured
    # together with the anchors
    room, chair = load_preset("chair_room").to_dict(), load_preset("chair").to_dict()
    changed = {k for k in room if room[k] != chair[k]}
    later = {"component_seeds", "mask_completion", "adopt_component_share", "support_normal_angle",
             "mask_support_pieces", "latent_memory", "seed_reach"}
    rounds = {"episodes", "init_count"}
    assert changed == {"anchor_planes", "description"} | later | rounds and room["anchor_planes"] == 6
    default = SolverConfig().to_dict()
    assert all(room[k] == default[k] for k in later)
    assert (room["episodes"], list(room["init_count"])) == (1, [100])
    assert (chair["episodes"], list(chair["init_count"])) == (2, [100, 100])


def test_cube_grouping_kernel_equals_numpy_unique():
    from efem_np.solver._kernels import group_cells
    from efem_np.solver.estep import _cube_groups, _groups

    rng = np.random.default_rng(3)
    cases = [
        # many queries per cube, negative coordinates, owners of very different sizes
        (np.sort(rng.integers(0, 7, 5000)), rng.integers(-6, 6, size=(5000, 3))),
        # few queries spread over a wide span: the per-owner sort instead of the dense table
        (np.sort(rng.integers(0, 3, 400)), rng.integers(-10**5, 10**5, size=(400, 3))),
        # one owner, one cube; and a single query
        (np.zeros(50, np.int64), np.tile([[2, -3, 4]], (50, 1))),
        (np.array([5]), np.array([[0, 0, 0]])),
    ]
    for owner, ijk in cases:
        owner, ijk = owner.astype(np.int64), ijk.astype(np.int64)
        want_first, want_inverse = _groups(np.column_stack([owner, ijk]))
        first, inverse = group_cells(owner, ijk)
        np.testing.assert_array_equal(first, want_first)
        np.testing.assert_array_equal(inverse, want_inverse)
        got = _cube_groups(owner, ijk)
        np.testing.assert_array_equal(got[0], want_first)
        np.testing.assert_array_equal(got[1], want_inverse)
    # owners out of order, or spans no int64 key holds: the NumPy path, same answer
    owner = np.array([1, 0, 1, 0], np.int64)
    ijk = np.array([[0, 0, 0], [1, 1, 1], [0, 0, 0], [2**40, -2**40, 2**40]], np.int64)
    for got, want in zip(_cube_groups(owner, ijk), _groups(np.column_stack([owner, ijk]))):
        np.testing.assert_array_equal(got, want)
