"""Component seeds, mask completion and the rejection's reasons (`efem_np.solver.support`, `reject`)."""

import numpy as np
import pytest
import trimesh

from efem_np.solver.config import SolverConfig
from efem_np.solver.proposals import Pool, Ragged, Scene, init_pool
from efem_np.solver.reject import _outside, planar_share, support_share
from efem_np.solver.support import adopt_components, complete_masks, component_crops, scene_support, shed_support

UP = np.array([0.0, 0.0, 1.0])


def table(rng, half=0.3, spacing=0.004):
    axis = np.arange(-half, half, spacing)
    gx, gy = np.meshgrid(axis, axis, indexing="ij")
    return np.c_[gx.ravel(), gy.ravel(), np.zeros(gx.size)] + np.c_[rng.uniform(-1e-3, 1e-3, (gx.size, 2)),
                                                                      np.zeros(gx.size)]


def cylinder_wall(centre, radius, height, spacing=0.004):
    """The side of an upright cylinder standing on z = 0, sampled on a grid of `spacing`."""
    n_around = int(2 * np.pi * radius / spacing)
    a = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
    z = np.arange(spacing, height, spacing)
    ga, gz = np.meshgrid(a, z, indexing="ij")
    return np.c_[centre[0] + radius * np.cos(ga.ravel()), centre[1] + radius * np.sin(ga.ravel()), gz.ravel()]


def handle(centre, radius, spacing=0.004):
    """A bar sticking out of the wall at x = centre + radius, 3 cm long, at mid height."""
    x = np.arange(centre[0] + radius + spacing, centre[0] + radius + 0.03, spacing)
    y = np.arange(-0.006, 0.0061, spacing) + centre[1]
    gx, gy = np.meshgrid(x, y, indexing="ij")
    return np.c_[gx.ravel(), gy.ravel(), np.full(gx.size, 0.04)]


def scene_of(*parts):
    pts = np.concatenate(parts).astype(np.float32)
    labels = np.concatenate([np.full(len(p), i - 1) for i, p in enumerate(parts)])
    return Scene(pts, np.tile(UP, (len(pts), 1)).astype(np.float32)), labels


def test_components_off_the_support_plane_become_seed_crops():
    rng = np.random.default_rng(0)
    a, b = cylinder_wall((-0.1, 0, 0), 0.04, 0.1), cylinder_wall((0.12, 0.05, 0), 0.04, 0.1)
    wide = cylinder_wall((0.0, -0.2, 0), 0.09, 0.05)        # radius 9 cm: beyond error_radius 0.08
    scene, labels = scene_of(table(rng), a, b, wide)
    cfg = SolverConfig(error_radius=0.08, component_seeds=True, min_proposal_size=300)
    support = scene_support(scene, cfg)
    # the bottom rows of each wall lie within support_plane_distance of the table, and on it
    above = scene.points[:, 2] > cfg.support_plane_distance
    assert support.on_plane[labels == -1].all() and not support.on_plane[(labels >= 0) & above].any()
    available = np.ones(len(scene), bool)
    crops, radii = component_crops(scene, support, available, cfg)
    assert sorted({int(labels[c][0]) for c in crops}) == [0, 1] and radii == [0.0, 0.0]
    for c in crops:
        assert len(np.unique(labels[c])) == 1
        assert len(c) == np.count_nonzero((labels == labels[c][0]) & ~support.on_plane)
    # an unavailable object is no crop, and a crop keeps only available points
    available[labels == 0] = False
    assert [int(labels[c][0]) for c in component_crops(scene, support, available, cfg)[0]] == [1]
    # the crops follow the random ones in the pool, with the next ids, and draw no random number
    rng_a, rng_b = np.random.default_rng(5), np.random.default_rng(5)
    plain = init_pool(scene, np.ones(len(scene), bool), 10, 0.05, "sphere", rng_a, 0, 7)
    seeded = init_pool(scene, np.ones(len(scene), bool), 10, 0.05, "sphere", rng_b, 0, 7, crops=crops)
    assert seeded.ids.tolist() == list(range(7, 19)) and rng_a.random() == rng_b.random()
    for k in range(10):
        assert np.array_equal(plain.support.row(k), seeded.support.row(k))
    for j, c in enumerate(crops):
        assert np.array_equal(seeded.support.row(10 + j), np.sort(c))
    assert not seeded.radius.any()                      # every proposal has the config's neighbourhood


def test_a_wide_component_gets_a_seed_with_a_neighbourhood_that_holds_it():
    rng = np.random.default_rng(0)
    a = cylinder_wall((-0.15, 0, 0), 0.04, 0.1)
    wide = cylinder_wall((0.1, -0.2, 0), 0.09, 0.05)        # reaches about 9 cm from its centroid
    scene, labels = scene_of(table(rng), a, wide)
    cfg = SolverConfig(error_radius=0.08, component_seeds=True, min_proposal_size=300, seed_reach=0.12)
    support = scene_support(scene, cfg)
    crops, radii = component_crops(scene, support, np.ones(len(scene), bool), cfg)
    assert [int(labels[c][0]) for c in crops] == [0, 1] and radii == [0.0, 0.12]
    assert len(component_crops(scene, support, np.ones(len(scene), bool), cfg.replace(seed_reach=0.0))[0]) == 1
    pool = init_pool(scene, np.ones(len(scene), bool), 2, 0.05, "sphere", np.random.default_rng(1), 0, 0,
                     crops=crops, crop_radii=radii)
    assert pool.radius.tolist() == [0.0, 0.0, 0.0, 0.12] and pool.take([3, 0]).radius.tolist() == [0.12, 0.0]
    # with the scene's labels, the wide seed's proposal is limited to its own component (Pool.region)
    pool = init_pool(scene, np.ones(len(scene), bool), 2, 0.05, "sphere", np.random.default_rng(1), 0, 0,
                     crops=crops, crop_radii=radii, region_labels=support.component)
    assert pool.region.tolist() == [-1, -1, -1, int(support.component[crops[1][0]])]
    assert pool.take([3, 0]).region.tolist() == [pool.region[3], -1] and pool.region_labels is support.component
    # adoption allows the same reach: the wide wall, half held, is adopted only with seed_reach
    half = crops[1][scene.points[crops[1], 0] > 0.1]
    for reach, adopted in ((0.12, True), (0.0, False)):
        cands = [dict(mask=half, score=1.0, prior_index=0)]
        adopt_components(scene, support, cands, [cfg.replace(adopt_component_share=0.4, seed_reach=reach)],
                         np.zeros(len(scene), bool))
        assert (len(cands[0]["mask"]) == len(crops[1])) == adopted
    with pytest.raises(ValueError, match="`seed_reach`: expected 0 \\(off\\) or a length >= error_radius"):
        SolverConfig(error_radius=0.08, seed_reach=0.05)


def test_support_normal_angle_keeps_an_objects_base_off_the_table():
    rng = np.random.default_rng(2)
    walls = [cylinder_wall((-0.1, 0, 0), 0.04, 0.1), cylinder_wall((0.12, 0.05, 0), 0.04, 0.1)]
    scene, labels = scene_of(table(rng), *walls)
    radial = [np.c_[w[:, :2] - w[:, :2].mean(axis=0), np.zeros(len(w))] for w in walls]
    unit = [r / np.linalg.norm(r, axis=1, keepdims=True) for r in radial]
    normals = np.concatenate([np.tile(UP, (int((labels == -1).sum()), 1))] + unit)
    scene = Scene(scene.points, normals.astype(np.float32))
    base = (labels >= 0) & (scene.points[:, 2] <= 0.006)
    assert base.sum() > 100
    old = scene_support(scene, SolverConfig())
    assert old.on_plane[base].all()                      # within the distance: on the table
    cfg = SolverConfig(support_normal_angle=60.0)
    new = scene_support(scene, cfg)
    assert new.on_plane[labels == -1].all() and not new.on_plane[labels >= 0].any()
    for k in (0, 1):                                     # each wall is one component, base included
        assert len(np.unique(new.component[labels == k])) == 1
    with pytest.raises(ValueError, match="`support_normal_angle`: expected degrees in"):
        SolverConfig(support_normal_angle=0.0)
    from efem_np.geometry import find_planes
    with pytest.raises(ValueError, match="`normals` must have the shape of `points`"):
        find_planes(scene.points, max_planes=1, distance=0.006, min_fraction=0, normals=normals[:10], max_angle=60)


def mesh_of_cylinder(centre, radius, height):
    m = trimesh.creation.cylinder(radius=radius, height=height, sections=64)
    m.apply_translation([centre[0], centre[1], height / 2])
    return trimesh.Trimesh(*trimesh.remesh.subdivide_to_size(m.vertices, m.faces, 0.003))


def test_completion_takes_the_attached_handle_but_not_the_table_or_the_neighbour():
    rng = np.random.default_rng(1)
    body, bar = cylinder_wall((0, 0, 0), 0.04, 0.1), handle((0, 0, 0), 0.04)
    touching = cylinder_wall((0.115, 0, 0), 0.04, 0.1)     # the handle's tip touches this one
    scene, labels = scene_of(table(rng), body, bar, touching)
    cfg = SolverConfig(mask_completion=0.3, error_radius=0.15)
    support = scene_support(scene, cfg)
    mug, other = np.flatnonzero(labels == 0), np.flatnonzero(labels == 2)
    # the output masks left the handle out; the reconstruction is the body alone (scale 0.1 m:
    # the band is 3 cm, so it reaches the whole 3 cm handle and a sliver of the neighbour)
    candidates = [dict(mask=mug.copy(), score=0.9, scale=0.1, prior_index=0,
                       mesh=mesh_of_cylinder((0, 0), 0.04, 0.1)),
                  dict(mask=other[::2].copy(), score=0.5, scale=0.1, prior_index=0,
                       mesh=mesh_of_cylinder((0.115, 0), 0.04, 0.1))]
    complete_masks(scene, support, candidates, [cfg], np.zeros(len(scene), bool))
    got = candidates[0]["mask"]
    assert set(np.flatnonzero(labels == 1)) <= set(got) and set(mug) <= set(got)
    assert not np.isin(got, np.flatnonzero(labels == -1)).any()          # no table point
    assert not np.isin(got, other[::2]).any()                            # nothing of the other's mask
    assert np.isin(candidates[1]["mask"], other).all()                   # the other grew over its own points
    assert len(candidates[1]["mask"]) > 0.9 * len(other)
    # off: masks stay as they were; blocked points are never taken
    off = [dict(c, mask=mug.copy()) for c in candidates[:1]]
    complete_masks(scene, support, off, [cfg.replace(mask_completion=0.0)], np.zeros(len(scene), bool))
    assert np.array_equal(off[0]["mask"], mug)
    blocked = labels == 1
    again = [dict(candidates[0], mask=mug.copy())]
    complete_masks(scene, support, again, [cfg], blocked)
    assert not np.isin(again[0]["mask"], np.flatnonzero(blocked)).any()


def top_disc(centre, radius, height, spacing=0.004):
    """The flat, closed top of an upright cylinder at `height`, sampled on a grid of `spacing`."""
    axis = np.arange(-radius, radius + spacing / 2, spacing)
    gx, gy = np.meshgrid(axis, axis, indexing="ij")
    inside = gx.ravel() ** 2 + gy.ravel() ** 2 <= (radius - spacing / 2) ** 2
    return np.c_[centre[0] + gx.ravel()[inside], centre[1] + gy.ravel()[inside], np.full(inside.sum(), height)]


def test_mask_support_pieces_gives_masks_their_flat_tops_and_takes_the_table_ring_away():
    rng = np.random.default_rng(3)
    centres = [(-0.15, 0.0), (0.15, 0.0)]
    walls = [cylinder_wall(c, 0.08, 0.1) for c in centres]
    tops = [top_disc(c, 0.08, 0.1) for c in centres]      # two closed tops of one height: one plane
    scene, labels = scene_of(table(rng), *walls, *tops)
    radial = [np.c_[w[:, :2] - np.asarray(c), np.zeros(len(w))] for w, c in zip(walls, centres)]
    normals = np.concatenate([np.tile(UP, (int((labels == -1).sum()), 1))]
                             + [r / np.linalg.norm(r, axis=1, keepdims=True) for r in radial]
                             + [np.tile(UP, (len(t), 1)) for t in tops])
    scene = Scene(scene.points, normals.astype(np.float32))
    on_top = (labels == 2) | (labels == 3)
    cfg = SolverConfig(support_normal_angle=60.0, mask_completion=0.3, error_radius=0.15)
    plain = scene_support(scene, cfg)
    # the two tops hold the 5 % a support plane needs, each of them less
    assert plain.on_plane[on_top].all() and plain.small_piece is None
    assert np.array_equal(plain.large, plain.on_plane)
    both = on_top.sum() / len(scene)
    assert both >= cfg.support_plane_fraction > both / 2
    cfg_on = cfg.replace(mask_support_pieces=True)
    support = scene_support(scene, cfg_on)
    assert np.array_equal(support.on_plane, plain.on_plane) and np.array_equal(support.component, plain.component)
    assert np.array_equal(support.small_piece, on_top)
    # the output band left the top out and took a ring of table about the base
    base = np.linalg.norm(scene.points[:, :2] - np.asarray(centres[0]), axis=1)
    ring = np.flatnonzero((labels == -1) & (base < 0.09))
    wall = np.flatnonzero(labels == 0)
    mesh = mesh_of_cylinder(centres[0], 0.08, 0.1)
    for config, gets_top in ((cfg, False), (cfg_on, True)):
        sup = scene_support(scene, config)
        candidates = [dict(mask=np.union1d(wall, ring), score=0.9, scale=0.1, prior_index=0, mesh=mesh)]
        complete_masks(scene, sup, candidates, [config], np.zeros(len(scene), bool))
        shed_support(sup, candidates, [config])
        got = candidates[0]["mask"]
        assert set(wall) <= set(got)
        assert not np.isin(got, np.flatnonzero(labels == 3)).any()       # the other object's top stays out
        if gets_top:                                                     # its own top in, no table point
            assert set(np.flatnonzero(labels == 2)) <= set(got)
            assert not np.isin(got, np.flatnonzero(labels == -1)).any()
        else:                                                            # no top, and the ring stays
            assert not np.isin(got, np.flatnonzero(on_top)).any()
            assert np.isin(ring, got).all()
    # a blocked top is never taken
    candidates = [dict(mask=np.union1d(wall, ring), score=0.9, scale=0.1, prior_index=0, mesh=mesh)]
    complete_masks(scene, support, candidates, [cfg_on], labels == 2)
    assert not np.isin(candidates[0]["mask"], np.flatnonzero(labels == 2)).any()


def test_adoption_takes_the_rest_of_an_object_standing_apart_and_nothing_of_a_shared_one():
    rng = np.random.default_rng(2)
    apart = cylinder_wall((-0.15, 0, 0), 0.04, 0.1)
    left, right = cylinder_wall((0.1, 0, 0), 0.04, 0.1), cylinder_wall((0.18, 0, 0), 0.04, 0.1)  # touching
    scene, labels = scene_of(table(rng), apart, left, right)
    cfg = SolverConfig(adopt_component_share=0.5, error_radius=0.15)
    support = scene_support(scene, cfg)
    mine = lambda k: np.flatnonzero((labels == k) & ~support.on_plane)   # noqa: E731
    # the first mask holds the lower 70 % of the mug standing apart, as an undersized fit would
    low = mine(0)[scene.points[mine(0), 2] < 0.07]
    candidates = [dict(mask=low.copy(), score=0.2, prior_index=0),
                  dict(mask=mine(1)[:int(0.8 * len(mine(1)))].copy(), score=0.9, prior_index=0),
                  dict(mask=mine(2)[:50].copy(), score=0.1, prior_index=0)]
    adopt_components(scene, support, candidates, [cfg], np.zeros(len(scene), bool))
    assert np.array_equal(candidates[0]["mask"], mine(0))
    # the touching pair is one component that two instances hold: neither takes the rest
    assert len(candidates[1]["mask"]) == int(0.8 * len(mine(1))) and len(candidates[2]["mask"]) == 50
    # not more than the share, a blocked point, a component too wide for error_radius, or off: no change
    for share, blocked, radius in ((0.75, None, 0.15), (0.5, mine(0)[-1:], 0.15), (0.5, None, 0.05),
                                   (1.0, None, 0.15)):
        again = [dict(mask=low.copy(), score=0.2, prior_index=0)]
        stop = np.zeros(len(scene), bool)
        if blocked is not None:
            stop[blocked] = True
        adopt_components(scene, support, again, [cfg.replace(adopt_component_share=share, error_radius=radius)],
                         stop)
        assert np.array_equal(again[0]["mask"], low), (share, blocked, radius)


def test_support_share_tells_a_fit_to_the_board_from_an_object_on_it():
    rng = np.random.default_rng(2)
    wall = cylinder_wall((0, 0, 0), 0.04, 0.1)
    board = table(rng)
    board = board[np.linalg.norm(board[:, :2], axis=1) > 0.04]         # the object hides what is under it
    scene, labels = scene_of(board, wall)
    wall_normals = np.c_[wall[:, :2], np.zeros(len(wall))] / 0.04       # the wall faces outwards
    scene = Scene(scene.points, np.concatenate([np.tile(UP, (np.count_nonzero(labels == -1), 1)), wall_normals]),
                  UP)
    cfg = SolverConfig(support_normal_angle=60.0, support_share_th=0.3)
    on_support = scene_support(scene, cfg).on_plane
    r = np.linalg.norm(scene.points[:, :2].astype(np.float64), axis=1)
    near = np.flatnonzero(r < 0.1)
    # proposal 0 fits the object: its band is the wall, and the table within one band of its foot;
    # proposal 1 fits a mug-sized patch of the table; proposal 2 has an empty band
    sdf0 = np.where(labels[near] == 0, 0.0, np.where(r[near] < 0.045, 0.03, 1.0))
    sdf1 = np.where(labels[near] == -1, 0.0, 1.0)
    sdf2 = np.full(len(near), np.nan)
    support = Ragged(np.array([0, 1, 2, 3]) * len(near), np.tile(near, 3))
    pool = Pool(0, np.arange(3), support, np.ones(3 * len(near)), sdf=np.concatenate([sdf0, sdf1, sdf2]),
                deg=np.zeros(3 * len(near)))
    shares = [support_share(pool, k, on_support, cfg) for k in range(3)]
    mask0 = near[sdf0 < cfg.output_sdf_th]
    assert shares[0] == pytest.approx(on_support[mask0].mean()) and shares[0] < 0.15
    assert shares[1] == pytest.approx(1.0) and shares[2] == 0.0
    # the normal angle limits the mask too: with every angle over output_normal_th, nothing is in it
    far = Pool(0, np.arange(3), support, np.ones(3 * len(near)), sdf=pool.sdf, deg=np.full(3 * len(near), 181.0))
    assert support_share(far, 1, on_support, cfg) == 0.0


def test_planar_share_tells_a_board_from_the_wall_of_a_mug():
    rng = np.random.default_rng(3)
    wall = cylinder_wall((0, 0, 0), 0.04, 0.1)
    wall_normals = np.c_[wall[:, :2], np.zeros(len(wall))] / 0.04
    panel = table(rng, half=0.05)[:, [2, 0, 1]] + [0.2, 0, 0.05]         # an upright board facing x
    noisy = panel + rng.normal(0, 0.0015, panel.shape)                      # depth noise of a real sensor
    pts = np.concatenate([wall, noisy]).astype(np.float32)
    nrm = np.concatenate([wall_normals, np.tile([1.0, 0, 0], (len(panel), 1))]).astype(np.float32)
    scene = Scene(pts, nrm, UP)
    cfg = SolverConfig()
    on_wall, on_panel = np.arange(len(wall)), np.arange(len(wall), len(pts))
    assert planar_share(scene, on_wall, cfg) < 0.3
    assert planar_share(scene, on_panel, cfg) > 0.95
    # a board fit that took a sliver of the mug is still mostly the board
    assert planar_share(scene, np.concatenate([on_panel, on_wall[:len(on_wall) // 10]]), cfg) > 0.8
    assert planar_share(scene, on_wall[:2], cfg) == 0.0


def test_rejection_says_which_check_failed_and_by_how_much():
    assert _outside("radial", 0.05, (0.03, 0.08), " m") == ""
    assert _outside("radial", 0.092, (0.03, 0.08), " m") == "radial 0.092 m > 0.080"
    assert _outside("height", 0.01, (0.015, 0.1), " m") == "height 0.010 m < 0.015"
    assert _outside("tilt", float("nan"), (0, 35), " deg") == "tilt not finite"


@pytest.mark.parametrize("bad, match", [({"component_seeds": 1}, "`component_seeds`: expected true or false"),
                                        ({"component_link": 0.0}, "`component_link`"),
                                        ({"mask_completion": -0.1}, "`mask_completion`"),
                                        ({"support_planes": -1}, "`support_planes`"),
                                        ({"support_share_th": 1.5}, "`support_share_th`: expected a share"),
                                        ({"support_share_th": -0.1}, "`support_share_th`"),
                                        ({"planar_share_th": 2}, "`planar_share_th`: expected a share"),
                                        ({"adopt_component_share": 1.2}, "`adopt_component_share`: expected"),
                                        ({"support_plane_pieces": 1}, "`support_plane_pieces`: expected true or false"),
                                        ({"plane_weight": "no"}, "`plane_weight`: expected true or false")])
def test_support_settings_are_checked(bad, match):
    with pytest.raises(ValueError, match=match):
        SolverConfig(**bad)
    assert SolverConfig(support_plane_distance=0.006).scaled(10.0).support_plane_distance == pytest.approx(0.06)


def test_a_final_mask_left_on_one_plane_is_dropped():
    from efem_np.solver.support import drop_planar_masks

    rng = np.random.default_rng(4)
    wall = cylinder_wall((0, 0, 0), 0.04, 0.1)
    wall_normals = np.c_[wall[:, :2], np.zeros(len(wall))] / 0.04
    panel = table(rng, half=0.05)[:, [2, 0, 1]] + [0.2, 0, 0.05]          # an upright board facing x
    pts = np.concatenate([wall, panel]).astype(np.float32)
    nrm = np.concatenate([wall_normals, np.tile([1.0, 0, 0], (len(panel), 1))]).astype(np.float32)
    scene = Scene(pts, nrm, UP)
    on_wall, on_panel = np.arange(len(wall)), np.arange(len(wall), len(pts))
    candidates = [dict(mask=on_wall, score=0.5, prior_index=0), dict(mask=on_panel, score=0.4, prior_index=0),
                  dict(mask=on_panel, score=0.3, prior_index=1)]
    configs = [SolverConfig(planar_share_th=0.6), SolverConfig()]            # the second prior: check off
    kept = drop_planar_masks(scene, candidates, configs)
    assert [c["score"] for c in kept] == [0.5, 0.3]
    assert kept[0] is candidates[0] and len(candidates) == 3                 # the input list is left as it was
