"""End to end: `segment` and `solve` on scenes of spheres with the analytic sphere prior.

The sphere prior (tests/solver_helpers.py) runs the real decoder, mesh extraction, codebook
retrieval, Procrustes and ICP, so these tests check the solver's mechanics and its symmetries;
accuracy with a trained mug prior is in test_segment_mug.py.
"""

import re

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import efem_np
from efem_np.solver.config import load_preset
from efem_np.solver.solve import solve
from solver_helpers import THREE_SPHERES, make_sphere_prior, sphere_scene

FAST = {"init_count": [60]}


@pytest.fixture(scope="module")
def prior(tmp_path_factory):
    return make_sphere_prior(tmp_path_factory.mktemp("sphere"))


@pytest.fixture(scope="module")
def scene():
    return sphere_scene(THREE_SPHERES)


@pytest.fixture(scope="module")
def seg(prior, scene):
    pts, nrm, _ = scene
    return efem_np.segment(pts, nrm, priors=(prior,), preset=FAST, seed=0)


def iou(a, b):
    return np.count_nonzero(a & b) / max(np.count_nonzero(a | b), 1)


def ap50(gt, masks, scores):
    """ScanNet-style AP at IoU 0.5 for one category (gt: (N,) instance ids, −1 background)."""
    ids = [g for g in np.unique(gt) if g >= 0]
    order = np.argsort(-np.asarray(scores), kind="stable")
    used, tp = set(), []
    for k in order:
        hit = next((g for g in ids if g not in used and iou(masks[k], gt == g) > 0.5), None)
        tp.append(hit is not None)
        if hit is not None:
            used.add(hit)
    tp = np.array(tp, dtype=float)
    if not len(ids):
        return float("nan")
    precision = np.cumsum(tp) / np.arange(1, len(tp) + 1)
    recall = np.cumsum(tp) / len(ids)
    ap, previous = 0.0, 0.0
    for p, r, t in zip(precision, recall, tp):
        if t:
            ap += p * (r - previous)
            previous = r
    return ap


def test_three_spheres_are_found(seg, scene):
    _, _, inst = scene
    assert len(seg) == 3
    assert ap50(inst, seg.masks, seg.scores) == 1.0
    assert np.all(seg.scores > 0.5) and np.all(np.diff(seg.scores) <= 0)
    # poses: a canonical sphere of radius 0.5 centred at 0 → world radius 0.05 at the sphere centre
    np.testing.assert_allclose(seg.scales, 0.1, rtol=0.05)
    for k in range(3):
        g = np.bincount(inst[seg.masks[k]] + 1).argmax() - 1
        np.testing.assert_allclose(seg.translations[k], THREE_SPHERES[g], atol=0.01)
        assert np.allclose(seg.rotations[k].T @ seg.rotations[k], np.eye(3), atol=1e-9)
        assert np.isclose(np.linalg.det(seg.rotations[k]), 1.0)
    np.testing.assert_allclose(seg.bbox_extents, 0.1, atol=0.01)


def test_labels_are_the_most_confident_mask(seg):
    assert seg.labels.dtype == np.int32 and seg.labels.shape == (seg.masks.shape[1],)
    for i in range(seg.masks.shape[1]):
        holders = np.flatnonzero(seg.masks[:, i])
        assert seg.labels[i] == (holders[0] if len(holders) else -1)


def test_meshes_are_world_frame_spheres(seg):
    assert len(seg.meshes) == len(seg)
    for mesh, t in zip(seg.meshes, seg.translations):
        r = np.linalg.norm(mesh.vertices - mesh.vertices.mean(axis=0), axis=1)
        assert abs(r.mean() - 0.05) < 0.004 and mesh.volume > 0


def test_to_open3d_and_save_roundtrip(seg, tmp_path):
    pcd = seg.to_open3d()
    assert len(pcd.points) == len(seg.labels)
    colours = np.asarray(pcd.colors)
    assert np.allclose(colours[seg.labels < 0], 0.6) and not np.allclose(colours[seg.labels == 0], 0.6)
    seg.save(tmp_path / "r.npz", mesh_dir=tmp_path / "meshes")
    back = efem_np.io.read_result(tmp_path / "r.npz")
    assert back["labels"].dtype == np.int32 and back["masks"].dtype == bool
    assert back["scores"].dtype == np.float32 and back["categories"].tolist() == ["sphere"] * 3
    for key in ("labels", "masks", "rotations", "translations", "scales", "bbox_extents"):
        np.testing.assert_array_equal(back[key], getattr(seg, key))
    assert len(list((tmp_path / "meshes").glob("r_*_sphere.ply"))) == 3


def test_load_reads_what_save_writes(seg, tmp_path):
    seg.save(tmp_path / "r.npz", mesh_dir=tmp_path / "meshes")
    back = efem_np.Segmentation.load(tmp_path / "r.npz")
    for key in ("labels", "masks", "scores", "categories", "rotations", "translations", "scales", "bbox_extents",
                "stationarity", "coverage"):
        np.testing.assert_array_equal(getattr(back, key), getattr(seg, key), err_msg=key)
        assert getattr(back, key).dtype == getattr(seg, key).dtype, key
    assert back.meshes == [] and back.points is None and len(back) == len(seg)
    # saved again, the same arrays
    back.save(tmp_path / "again.npz")
    first, second = efem_np.io.read_result(tmp_path / "r.npz"), efem_np.io.read_result(tmp_path / "again.npz")
    assert sorted(first) == sorted(second)
    for key in first:
        np.testing.assert_array_equal(first[key], second[key], err_msg=key)
    with_meshes = efem_np.Segmentation.load(tmp_path / "r.npz", mesh_dir=tmp_path / "meshes")
    assert len(with_meshes.meshes) == len(seg)
    for got, want in zip(with_meshes.meshes, seg.meshes):
        np.testing.assert_array_equal(got.faces, want.faces)
        np.testing.assert_array_equal(got.vertices, want.vertices.astype(np.float32))   # PLY holds float32
    assert len(with_meshes.to_trimesh().geometry) == len(seg)


def test_load_says_what_is_wrong_with_a_bad_file(seg, tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        efem_np.Segmentation.load(tmp_path / "nope.npz")
    (tmp_path / "text.npz").write_text("not a zip")
    with pytest.raises(ValueError, match="text.npz.* is not a readable .npz"):
        efem_np.Segmentation.load(tmp_path / "text.npz")
    fields = {"labels": seg.labels, "masks": seg.masks, "categories": seg.categories, "rotations": seg.rotations,
              "translations": seg.translations, "scales": seg.scales, "bbox_extents": seg.bbox_extents}
    np.savez(tmp_path / "no_scores.npz", **fields)
    with pytest.raises(ValueError, match="no_scores.npz.*the result has no `scores`"):
        efem_np.Segmentation.load(tmp_path / "no_scores.npz")
    np.savez(tmp_path / "short.npz", **fields, scores=seg.scores, score_stationary=np.zeros(len(seg) + 1))
    with pytest.raises(ValueError, match=r"short.npz.*`score_stationary` must be \(3,\) numbers"):
        efem_np.Segmentation.load(tmp_path / "short.npz")
    seg.save(tmp_path / "r.npz")
    with pytest.raises(FileNotFoundError, match="instance 0 has no mesh .*r_000_sphere.ply"):
        efem_np.Segmentation.load(tmp_path / "r.npz", mesh_dir=tmp_path)


def test_to_trimesh_places_canonical_surfaces_by_their_poses(seg):
    scene = seg.to_trimesh()
    names = sorted(scene.graph.nodes_geometry)
    assert names == [f"instance_{k:03d}_sphere" for k in range(len(seg))]
    for k, name in enumerate(names):
        transform, geom = scene.graph[name]
        canonical = scene.geometry[geom]
        # canonical frame: the sphere prior's unit-diameter sphere at the origin
        r = np.linalg.norm(canonical.vertices, axis=1)
        assert abs(r.mean() - 0.5) < 0.05
        np.testing.assert_allclose(transform[:3, :3], seg.scales[k] * seg.rotations[k])
        np.testing.assert_allclose(transform[:3, 3], seg.translations[k])
        placed = canonical.vertices @ transform[:3, :3].T + transform[:3, 3]
        np.testing.assert_allclose(placed, seg.meshes[k].vertices, atol=1e-9)
        assert canonical.metadata["score"] == pytest.approx(float(seg.scores[k]))
        assert canonical.metadata["category"] == "sphere" and canonical.metadata["instance"] == k
    world = scene.dump()  # the geometries with their transforms applied
    assert sorted(len(m.vertices) for m in world) == sorted(len(m.vertices) for m in seg.meshes)
    # the Segmentation's own meshes are untouched
    assert abs(np.linalg.norm(seg.meshes[0].vertices - seg.translations[0], axis=1).mean() - 0.05) < 0.004


def test_to_trimesh_without_meshes_says_why(seg):
    bare = efem_np.Segmentation(labels=seg.labels, masks=seg.masks, scores=seg.scores, categories=seg.categories,
                                rotations=seg.rotations, translations=seg.translations, scales=seg.scales,
                                bbox_extents=seg.bbox_extents)
    with pytest.raises(ValueError, match="holds no meshes"):
        bare.to_trimesh()


def test_permuting_the_points_permutes_the_labels(prior, scene, seg):
    pts, nrm, _ = scene
    perm = np.random.default_rng(5).permutation(len(pts))
    other = efem_np.segment(pts[perm], nrm[perm], priors=(prior,), preset=FAST, seed=0)
    np.testing.assert_array_equal(other.labels, seg.labels[perm])
    np.testing.assert_array_equal(other.masks, seg.masks[:, perm])
    np.testing.assert_array_equal(other.scores, seg.scores)
    np.testing.assert_allclose(other.translations, seg.translations)


def test_same_seed_same_result_whatever_the_thread_count(prior, scene, seg, monkeypatch):
    pts, nrm, _ = scene
    monkeypatch.setenv("EFEM_NP_THREADS", "1")
    one = efem_np.segment(pts, nrm, priors=(prior,), preset=FAST, seed=0)
    np.testing.assert_array_equal(one.labels, seg.labels)
    np.testing.assert_array_equal(one.scores, seg.scores)
    np.testing.assert_array_equal(one.rotations, seg.rotations)
    np.testing.assert_array_equal(one.translations, seg.translations)


def test_other_seed_same_objects(prior, scene, seg):
    pts, nrm, inst = scene
    other = efem_np.segment(pts, nrm, priors=(prior,), preset=FAST, seed=7)
    assert ap50(inst, other.masks, other.scores) == 1.0


def test_similarity_transform_moves_poses_and_keeps_masks(prior, scene):
    """The solver on s·R·x + t, with the same point order (so the same random draws pick the same
    points) and the metric settings scaled by s, gives the same masks and transformed poses.

    Only rounding differs between the two runs. It flips a rare Bernoulli or multinomial draw, after
    which the draws differ (the runs start alike and must converge to the same objects), so masks
    are compared by IoU and poses with tolerances.
    """
    pts, nrm, _ = scene
    cfg = load_preset("mug", FAST)
    r = Rotation.from_euler("xyz", [30, -50, 110], degrees=True).as_matrix()
    s, t = 2.5, np.array([3.0, -1.0, 0.7])
    base = solve(pts, nrm, [prior], [cfg], up=(0, 0, 1), seed=0)
    moved = solve((s * pts.astype(np.float64) @ r.T + t).astype(np.float32), (nrm @ r.T).astype(np.float32),
                  [prior], [cfg.scaled(s)], up=r[:, 2], seed=0)
    assert len(base.masks) == len(moved.masks) == 3
    n = len(pts)
    for k in range(3):
        a = np.zeros(n, bool)
        a[base.masks[k]] = True
        j = int(np.argmin([np.linalg.norm(s * r @ base.translations[k] + t - mt) for mt in moved.translations]))
        b = np.zeros(n, bool)
        b[moved.masks[j]] = True
        assert iou(a, b) > 0.95
        centre = np.asarray(base.latents[k].center[0], np.float64)
        np.testing.assert_allclose(moved.latents[j].center[0], s * r @ centre + t, atol=1e-4 * s)
        # The translation also carries R·(codebook centroid) for an arbitrary sphere rotation R
        # (the sampled codebook sphere's centroid is ~5e-3 canonical units off 0): millimetres.
        np.testing.assert_allclose(moved.translations[j], s * r @ base.translations[k] + t, atol=5e-3 * s)
        np.testing.assert_allclose(moved.scales[j], s * base.scales[k], rtol=1e-3)
        np.testing.assert_allclose(moved.bbox_extents[j], s * base.bbox_extents[k], rtol=0.05)
        np.testing.assert_allclose(moved.scores[j], base.scores[k], atol=0.05)
        # A sphere has no orientation: its rotation is whatever the codes of the drawn samples and
        # ICP make of it, so only its properness is checked here. Rotations are checked on an
        # asymmetric shape in test_solver_units.py::test_pose_from_codebook_recovers_a_similarity.
        assert np.isclose(np.linalg.det(moved.rotations[j]), 1.0)


def test_scene_without_objects_gives_zero_instances(prior):
    pts, nrm, _ = sphere_scene([])
    seg = efem_np.segment(pts, nrm, priors=(prior,), preset=FAST, seed=0)
    assert len(seg) == 0 and seg.masks.shape == (0, len(pts)) and np.all(seg.labels == -1)
    assert seg.rotations.shape == (0, 3, 3) and seg.categories.shape == (0,)


def test_zero_phase_two_and_one_episode_settings_run(prior, scene):
    pts, nrm, inst = scene
    seg = efem_np.segment(pts, nrm, priors=(prior,), preset={"init_count": [60], "phase2_steps": 0}, seed=0)
    assert ap50(inst, seg.masks, seg.scores) == 1.0


def test_coarse_early_steps_find_the_same_spheres(prior, scene, seg):
    pts, nrm, inst = scene
    faithful = efem_np.segment(pts, nrm, priors=(prior,), preset={**FAST, "coarse_steps": 0}, seed=0)
    # a share of 1 is the faithful method exactly
    whole = efem_np.segment(pts, nrm, priors=(prior,), preset={**FAST, "coarse_steps": 5, "coarse_fraction": 1.0},
                            seed=0)
    assert np.array_equal(whole.masks, faithful.masks) and np.array_equal(whole.scores, faithful.scores)
    seg = faithful
    coarse = efem_np.segment(pts, nrm, priors=(prior,), preset={**FAST, "coarse_steps": 5, "coarse_fraction": 0.3},
                             seed=0)
    assert ap50(inst, coarse.masks, coarse.scores) == 1.0
    # the output masks come from full-resolution steps: as large as the faithful ones
    for k in range(len(coarse)):
        best = max(iou(coarse.masks[k], m) for m in seg.masks)
        assert best > 0.9


def test_coarse_e_step_sees_only_the_subset_and_scales_inlier_counts(prior, scene):
    from efem_np.solver.estep import e_step
    from efem_np.solver.proposals import Scene, init_pool
    from efem_np.solver.mstep import encode_pool, sample_independent

    pts, nrm, _ = scene
    sc = Scene(pts, nrm)
    cfg = load_preset("mug", {**FAST, "coarse_steps": 2, "coarse_fraction": 0.25})
    rng = np.random.default_rng(0)
    pool = init_pool(sc, np.ones(len(sc), bool), 8, cfg.init_radius, "sphere", rng, 0, 0)
    samples = sample_independent(pool, prior.n_points, cfg.background_omega, rng)
    latent = encode_pool(prior, sc.points, samples)
    outside = sc.outside_subset(0.25)
    assert 0.2 < 1 - outside.mean() < 0.3
    early = e_step(sc, prior, pool, latent, samples, cfg, step=1)
    late = e_step(sc, prior, pool, latent, samples, cfg, step=2)
    assert not outside[early.support.index].any() and outside[late.support.index].any()
    # the scaled inlier counts estimate the full-resolution ones
    ratio = early.inliers[late.inliers > 200] / late.inliers[late.inliers > 200]
    assert len(ratio) and np.all((ratio > 0.75) & (ratio < 1.25))
    with pytest.raises(ValueError, match="`coarse_fraction`"):
        load_preset("mug", {"coarse_fraction": 0.0})


def test_a_proposal_with_its_own_radius_gets_that_neighbourhood(prior, scene):
    import dataclasses

    from efem_np.solver.estep import e_step
    from efem_np.solver.mstep import encode_pool, sample_independent
    from efem_np.solver.proposals import Scene, init_pool

    pts, nrm, _ = scene
    sc = Scene(pts, nrm)
    cfg = load_preset("mug", {**FAST, "error_radius": 0.06})
    rng = np.random.default_rng(0)
    pool = init_pool(sc, np.ones(len(sc), bool), 3, cfg.init_radius, "sphere", rng, 0, 0)
    samples = sample_independent(pool, prior.n_points, cfg.background_omega, rng)
    latent = encode_pool(prior, sc.points, samples)
    out = {}
    for name, radius in (("config", pool.radius), ("wide", np.array([0.0, 0.15, 0.0]))):
        nbr = e_step(sc, prior, dataclasses.replace(pool, radius=radius), latent, samples, cfg, step=1).support
        out[name] = [np.linalg.norm(sc.points[nbr.row(k)] - latent.center[k], axis=1) for k in range(3)]
    assert all(d.max() < 0.06 for d in out["config"])
    assert 0.06 < out["wide"][1].max() < 0.15 and out["wide"][0].max() < 0.06
    for k in (0, 2):    # the other proposals' neighbourhoods are as they were
        assert np.array_equal(np.sort(out["wide"][k]), np.sort(out["config"][k]))
    # limited to its region, the wide row keeps beyond error_radius only that region's points
    labels = (sc.points[:, 0] > latent.center[1, 0]).astype(np.int64)
    limited = dataclasses.replace(pool, radius=np.array([0.0, 0.15, 0.0]), region=np.array([-1, 1, -1]),
                                  region_labels=labels)
    nbr = e_step(sc, prior, limited, latent, samples, cfg, step=1).support
    wide = e_step(sc, prior, dataclasses.replace(pool, radius=np.array([0.0, 0.15, 0.0])), latent, samples, cfg,
                  step=1).support
    far = np.linalg.norm(sc.points[wide.row(1)] - latent.center[1], axis=1) >= 0.06
    assert (labels[wide.row(1)[far]] == 0).any() and (labels[wide.row(1)[far]] == 1).any()   # the test bites
    assert np.array_equal(nbr.row(1), np.sort(np.concatenate([wide.row(1)[~far],
                                                             wide.row(1)[far][labels[wide.row(1)[far]] == 1]])))
    for k in (0, 2):
        assert np.array_equal(nbr.row(k), wide.row(k))


def test_coarser_rejection_meshes_still_give_full_resolution_output_meshes(prior, scene, seg):
    pts, nrm, inst = scene
    fast = efem_np.segment(pts, nrm, priors=(prior,), preset={**FAST, "reject_mesh_resolution": 64}, seed=0)
    assert ap50(inst, fast.masks, fast.scores) == 1.0
    assert callable(fast._meshes)                      # extracted only when asked for
    meshes = fast.meshes
    assert len(meshes) == len(fast) and not callable(fast._meshes)
    # the same grid as the faithful run's meshes: about as many faces for the same sphere
    for mesh in meshes:
        nearest = min(seg.meshes, key=lambda m: np.linalg.norm(m.vertices.mean(0) - mesh.vertices.mean(0)))
        assert 0.8 < len(mesh.faces) / len(nearest.faces) < 1.25
    with pytest.raises(ValueError, match="`reject_mesh_resolution`"):
        load_preset("mug", {"reject_mesh_resolution": 48})


def test_a_dense_scene_is_solved_downsampled_and_every_point_labelled(prior, scene):
    pts, nrm, inst = scene
    seg = efem_np.segment(pts, nrm, priors=(prior,), preset={"init_count": [120]}, seed=0, max_points=8000)
    assert seg.masks.shape == (len(seg), len(pts)) and seg.labels.shape == (len(pts),)
    assert ap50(inst, seg.masks, seg.scores) == 1.0
    for k in range(len(seg)):                            # masks reach the points that were not solved
        best = max(iou(seg.masks[k], inst == g) for g in range(3))
        assert best > 0.7
    from efem_np.geometry import downsample
    thin, thin_nrm, nearest = downsample(pts, nrm, 8000, (0.0, 0.0, 1.0))
    assert 0.6 * 8000 < len(thin) <= 8000 and nearest.shape == (len(pts),)
    np.testing.assert_allclose(np.linalg.norm(thin_nrm, axis=1), 1.0, atol=1e-5)
    assert np.linalg.norm(thin[nearest] - pts, axis=1).max() < 0.05
    with pytest.raises(ValueError, match="`max_points`"):
        efem_np.segment(pts, nrm, priors=(prior,), preset=FAST, max_points=10)


def test_the_minimum_size_follows_the_scene_density_where_the_preset_asks(prior, scene):
    from efem_np.geometry import surface_density
    from efem_np.segmentation import solved_configs

    pts, nrm, inst = scene
    density = surface_density(pts)                      # about 62,000 points/m²: 4 mm spacing
    big = {**FAST, "min_proposal_size": 4000}           # each sphere has about 1,750 points
    assert len(efem_np.segment(pts, nrm, priors=(prior,), preset=big, seed=0)) == 0
    # the same minimum, stated at four times this density: 1,000 points here
    seg = efem_np.segment(pts, nrm, priors=(prior,), preset={**big, "min_size_density": 4 * density}, seed=0)
    assert ap50(inst, seg.masks, seg.scores) == 1.0
    lowered = [re.search(r"min_proposal_size lowered \(4000 to (\d+) points\)", note) for note in seg.notes]
    assert [int(m[1]) for m in lowered if m] == [pytest.approx(1000, rel=0.02)]
    # never raised, and off at 0 (the authors' fixed count)
    for setting, size in ((density / 4, 4000), (0.0, 4000), (4 * density, 1000)):
        (cfg,), note = solved_configs([load_preset("mug", {**big, "min_size_density": setting})], pts, len(pts))
        assert cfg.min_proposal_size == size and bool(note) == (size != 4000)
    # a downsampled solve: a fixed count follows the ratio of points, a stated density the new density alone
    every_other = pts[::2]
    (fixed, by_density), _ = solved_configs([load_preset("mug", big),
                                             load_preset("mug", {**big, "min_size_density": 4 * density})],
                                            every_other, len(pts))
    assert fixed.min_proposal_size == 2000
    assert by_density.min_proposal_size == round(4000 * surface_density(every_other) / (4 * density))
    with pytest.raises(ValueError, match="`min_size_density`"):
        load_preset("mug", {"min_size_density": -1.0})


def test_callback_sees_every_stage_and_changes_nothing(prior, scene, seg):
    pts, nrm, _ = scene
    events = []

    def watch(event, *, scene, episode, step, pools=None, accepted=None):
        events.append((event, step, None if pools is None else sum(len(p) for p in pools)))
        assert len(scene) == len(pts)

    watched = efem_np.segment(pts, nrm, priors=(prior,), preset=FAST, seed=0, callback=watch)
    assert np.array_equal(watched.masks, seg.masks) and np.array_equal(watched.scores, seg.scores)
    names = [e[0] for e in events]
    assert names[0] == "init" and names[-1] == "accept" and names.count("reject") == names.count("checks") == 2
    assert all(names[i + 1] == "reject" for i, n in enumerate(names) if n == "checks")
    cfg = load_preset("mug", FAST)
    assert names.count("estep") == names.count("removal") == cfg.phase1_steps + cfg.phase2_steps
    assert events[0][2] == 60 + 3          # the random crops, and one per sphere standing apart (component_seeds)


def test_component_seeds_alone_find_objects_that_stand_apart(prior, scene):
    pts, nrm, inst = scene
    seeded = efem_np.segment(pts, nrm, priors=(prior,), preset={"init_count": [0], "component_seeds": True}, seed=0)
    assert len(seeded) == 3
    for g in range(3):
        assert max(iou(m, inst == g) for m in seeded.masks) > 0.8
    none = efem_np.segment(pts, nrm, priors=(prior,), preset={"init_count": [0], "component_seeds": False}, seed=0)
    assert len(none) == 0


@pytest.fixture(scope="module")
def scene_with_a_bar():
    """The three spheres, the first with a square bar 1.2 cm thick sticking out 5 cm at its
    equator: attached to it, but beyond its output band, as a handle beyond a reconstruction."""
    pts, nrm, inst = sphere_scene(THREE_SPHERES)
    cx, cy, cz = THREE_SPHERES[0]
    gx, gy, gz = np.meshgrid(np.arange(0.052, 0.101, 0.004), np.arange(-0.006, 0.0061, 0.004),
                             np.arange(-0.006, 0.0061, 0.004), indexing="ij")
    bar = np.c_[cx + gx.ravel(), cy + gy.ravel(), cz + gz.ravel()]
    return (np.concatenate([pts, bar]).astype(np.float32),
            np.concatenate([nrm, np.tile([1.0, 0.0, 0.0], (len(bar), 1))]).astype(np.float32),
            np.concatenate([inst, np.zeros(len(bar), np.int32)]), np.r_[np.zeros(len(pts), bool), np.ones(len(bar), bool)])


@pytest.mark.parametrize("grow", [{"mask_completion": 0.3}, {"adopt_component_share": 0.5}])
def test_mask_completion_and_adoption_only_add_points_of_the_object(prior, scene_with_a_bar, grow):
    pts, nrm, inst, bar = scene_with_a_bar
    off = dict(FAST, mask_completion=0.0, adopt_component_share=1.0)
    plain = efem_np.segment(pts, nrm, priors=(prior,), preset=off, seed=0)
    grown = efem_np.segment(pts, nrm, priors=(prior,), preset=dict(off, **grow), seed=0)
    assert np.array_equal(plain.scores, grown.scores) and len(plain) == 3
    first = [k for k, m in enumerate(plain.masks) if np.bincount(inst[m][inst[m] >= 0]).argmax() == 0]
    assert len(first) == 1 and plain.masks[first[0]][bar].mean() < 0.2
    for a, b in zip(plain.masks, grown.masks):
        assert not (a & ~b).any()                                  # nothing is taken away
        g = np.bincount(inst[a][inst[a] >= 0]).argmax()
        assert np.all(inst[b & ~a] == g)                           # what is added is the same sphere's
    # completion reaches 3 cm (0.3 canonical units of a 10 cm sphere) from the surface, adoption all of the bar
    reach = np.linalg.norm(pts[bar] - np.asarray(THREE_SPHERES[0]), axis=1) - 0.05
    took = grown.masks[first[0]][bar]
    if "mask_completion" in grow:
        assert took[reach < 0.025].all() and not took[reach > 0.035].any()
    else:
        assert took.all()


@pytest.mark.parametrize("plane_weight", [True, False])
def test_support_plane_points_take_e_step_weight_only_if_plane_weight(prior, scene, plane_weight):
    from efem_np.solver.support import scene_support

    pts, nrm, inst = scene
    preset = dict(FAST, plane_weight=plane_weight)
    cfg = load_preset("mug", preset)
    most = []

    def watch(event, *, scene, episode, step, pools=None, accepted=None):
        if event != "estep":
            return
        if not hasattr(watch, "on_plane"):
            watch.on_plane = scene_support(scene, cfg).on_plane
        most.append(max(p.weight[watch.on_plane[p.support.index]].max(initial=0.0) for p in pools))

    out = efem_np.segment(pts, nrm, priors=(prior,), preset=preset, seed=0, callback=watch)
    assert watch.on_plane.sum() > 1000                  # the floor under the spheres
    assert (max(most) > 0) == plane_weight
    assert len(out) == 3
    for g in range(3):
        assert max(iou(m, inst == g) for m in out.masks) > 0.8


def test_gradient_band_changes_nothing_and_the_profile_counts_the_work(prior, scene):
    pts, nrm, _ = scene
    seg = efem_np.segment(pts, nrm, priors=(prior,), preset=dict(FAST, gradient_band=False, screen_cell=0), seed=0)
    band = efem_np.segment(pts, nrm, priors=(prior,), preset=dict(FAST, gradient_band=True, screen_cell=0), seed=0)
    assert np.array_equal(band.masks, seg.masks)
    np.testing.assert_allclose(band.scores, seg.scores, rtol=1e-6)
    # the sphere's SDF is |q| - 0.5: beyond |q| = 1.2 no point is near any threshold, so cutting
    # the neighbourhoods there changes nothing either, while the decoder sees fewer points
    cut = efem_np.segment(pts, nrm, priors=(prior,), seed=0,
                          preset=dict(FAST, gradient_band=True, screen_cell=0, neighbourhood_scale=1.2))
    assert np.array_equal(cut.masks, seg.masks)
    np.testing.assert_allclose(cut.scores, seg.scores, rtol=1e-6)
    assert sum(p["queries"] for p in cut.step_profile) < 0.9 * sum(p["queries"] for p in seg.step_profile)
    assert [p["in_band"] for p in cut.step_profile] == [p["in_band"] for p in seg.step_profile]
    cfg = load_preset("mug", FAST)
    assert len(seg.step_profile) == cfg.phase1_steps + cfg.phase2_steps == len(band.step_profile)
    for plain, banded in zip(seg.step_profile, band.step_profile):
        assert plain["step"] == banded["step"] and plain["proposals"] == banded["proposals"]
        assert plain["queries"] == banded["queries"] and plain["in_band"] == banded["in_band"]
        assert plain["weighted"] <= plain["in_band"] <= plain["queries"]
        assert plain["gradients"] == plain["queries"] and banded["gradients"] == banded["in_band"]
        assert plain["estep_s"] > 0 and plain["encode_s"] > 0
    assert sum(p["in_band"] for p in seg.step_profile) < 0.9 * sum(p["queries"] for p in seg.step_profile)
    assert seg.step_profile[0]["proposals"] == 60 + 3     # the random crops and one seed per sphere


def test_screened_e_step_gives_the_full_result_from_fewer_decoder_rows(prior, scene):
    pts, nrm, _ = scene
    band = efem_np.segment(pts, nrm, priors=(prior,), preset=dict(FAST, gradient_band=True, screen_cell=0), seed=0)
    # the sphere prior's SDF is the distance |q| - 0.5, which changes by at most 1 per unit
    screened = efem_np.segment(pts, nrm, priors=(prior,), seed=0,
                               preset=dict(FAST, gradient_band=True, screen_cell=0.1, screen_lipschitz=1.5))
    assert np.array_equal(screened.masks, band.masks)
    np.testing.assert_allclose(screened.scores, band.scores, rtol=1e-6)
    for full, cut in zip(band.step_profile, screened.step_profile):
        for key in ("step", "proposals", "queries", "in_band", "gradients", "weighted"):
            assert full[key] == cut[key], key
        assert full["evaluated"] == full["queries"] and full["lipschitz_seen"] == 0.0
        assert 0 < cut["lipschitz_seen"] <= 1.0 + 1e-4
    assert sum(p["evaluated"] for p in screened.step_profile) < 0.6 * sum(p["queries"] for p in band.step_profile)


def test_screening_warns_when_the_prior_outruns_its_lipschitz_bound(prior, scene):
    pts, nrm, _ = scene
    with pytest.warns(RuntimeWarning, match="screen_lipschitz = 0.2"):
        efem_np.segment(pts, nrm, priors=(prior,), seed=0,
                        preset=dict(FAST, gradient_band=True, screen_cell=0.2, screen_lipschitz=0.2))
