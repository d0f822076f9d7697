"""efem_np.viz and the EM trace it draws (efem_np.solver.trace): figures of segmentations, EM
traces, PR curves and prior sheets; `segment --png`.

The pictures are checked for what can be checked without looking: the projection and box
geometry against analytic cases, the trace against the solver's own result (tracing changes
nothing), PNG files that decode to the figure's size and are not blank, and every error path.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("matplotlib")

import efem_np  # noqa: E402
from efem_np import viz  # noqa: E402
from efem_np.evaluation import evaluate  # noqa: E402
from efem_np.solver.trace import EMStage, trace_segment  # noqa: E402
from efem_np.viz import _camera, _draw, _offscreen, scene as viz_scene  # noqa: E402
from solver_helpers import THREE_SPHERES, make_sphere_prior, sphere_scene  # noqa: E402

LIGHT = {"init_count": [40], "phase1_steps": 5, "phase2_steps": 2, "mesh_resolution": 32, "mesh_coarse": 16,
         "component_seeds": False}  # exactly init_count initial proposals, whatever the scene


@pytest.fixture(scope="module")
def prior(tmp_path_factory):
    return make_sphere_prior(tmp_path_factory.mktemp("sphere"))


@pytest.fixture(scope="module")
def scene():
    return sphere_scene(THREE_SPHERES)


@pytest.fixture(scope="module")
def traced(prior, scene):
    pts, nrm, _ = scene
    return trace_segment(pts, nrm, priors=(prior,), preset=LIGHT, seed=0, keep_steps=(0, 1))


def _png(path: Path):
    import matplotlib.image as mpimg

    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = mpimg.imread(path)
    assert img.ndim == 3 and img[..., :3].std() > 0.01            # not a blank picture
    return img


# -- geometry ------------------------------------------------------------------------------------------

def test_view_bases_are_orthonormal_and_the_top_view_is_a_plan():
    for name, (az, el) in viz.VIEWS.items():
        right, up, toward = _camera.view_basis(az, el)
        np.testing.assert_allclose(np.stack([right, up, toward]) @ np.stack([right, up, toward]).T, np.eye(3),
                                   atol=1e-12, err_msg=name)
        np.testing.assert_allclose(np.cross(right, up), toward, atol=1e-12)   # right-handed
    right, up, toward = _camera.view_basis(*viz.VIEWS["top"])
    np.testing.assert_allclose([right, up, toward], np.eye(3), atol=1e-12)   # x right, y up, seen from +z


def test_boxes_are_centred_on_the_mesh_along_the_result_axes():
    import trimesh
    from scipy.spatial.transform import Rotation

    rot = Rotation.from_euler("zyx", [30, 10, -20], degrees=True).as_matrix()
    box = trimesh.creation.box(extents=(0.1, 0.2, 0.3))
    box.apply_transform(np.block([[rot, np.array([[0.3], [-0.1], [0.2]])], [np.zeros((1, 3)), np.ones((1, 1))]]))
    corners = viz_scene._instance_boxes(rot[None], np.zeros((1, 3)), np.array([[0.1, 0.2, 0.3]]), [box], None, None)[0]
    np.testing.assert_allclose(np.sort(corners, axis=0), np.sort(np.asarray(box.vertices), axis=0), atol=1e-9)


def test_instance_colours_are_those_of_to_open3d(traced):
    seg, _ = traced
    pytest.importorskip("open3d")
    pcd = seg.to_open3d()
    finite = np.isfinite(seg.points).all(axis=1)
    expected = _draw.label_colours(seg.labels[finite])
    fg = seg.labels[finite] >= 0
    np.testing.assert_allclose(np.asarray(pcd.colors)[fg], expected[fg])


# -- the EM trace ------------------------------------------------------------------------------------------

def test_tracing_changes_nothing(prior, scene, traced):
    pts, nrm, _ = scene
    seg, _ = traced
    plain = efem_np.segment(pts, nrm, priors=(prior,), preset=LIGHT, seed=0)
    assert len(seg) == len(plain) >= 1
    for name in ("labels", "masks", "scores", "rotations", "translations", "scales", "bbox_extents"):
        np.testing.assert_array_equal(getattr(seg, name), getattr(plain, name), err_msg=name)


def test_trace_stages(scene, traced):
    pts, _, _ = scene
    seg, trace = traced
    keys = [k for _, k in trace.keys]
    assert keys == ["initial", "step0", "step1", "converged", "deduplicated", "rejected", "joint converged",
                    "joint", "joint rejected"]
    assert trace.points.shape == pts.shape
    # the solver's points are the input's, reordered
    np.testing.assert_array_equal(np.sort(trace.points, axis=0), np.sort(pts, axis=0))
    initial = trace.stage("initial")
    assert len(initial) == 40 and initial.step is None
    assert trace.stage("converged").step == LIGHT["phase1_steps"] - 1
    ids = [set(trace.stage(k).ids.tolist()) for k in ("initial", "converged", "deduplicated", "rejected")]
    assert ids[3] <= ids[2] <= ids[1] <= ids[0]                      # proposals only ever leave
    for st in trace.stages:
        assert st.offsets[0] == 0 and st.offsets[-1] == len(st.index) == len(st.weight)
        assert len(st.index) == 0 or (st.index.min() >= 0 and st.index.max() < len(pts))
        assert np.all(st.weight >= trace.min_weight)
    # every accepted instance comes from a proposal that survived the final rejection
    assert len(trace.stage("joint rejected")) >= len(seg)
    # the initial crops: every crop point within the crop radius of its centroid's anchor region
    owner = initial.owner(len(pts))
    assert (owner >= 0).mean() > 0.5 and owner.max() < len(initial)


def test_trace_of_two_priors_keeps_each_priors_e_step(prior, scene, tmp_path):
    # in phase 1 the solver reports its E-steps prior by prior; the step's stage must hold each
    # prior's E-step output (before removal: every initial proposal), not a removal's result
    pts, nrm, _ = scene
    ball = make_sphere_prior(tmp_path, seed=1, category="ball")
    seg, trace = trace_segment(pts, nrm, priors=(prior, ball), preset=LIGHT, seed=0, keep_steps=(0, 1))
    initial, step0 = trace.stage("initial"), trace.stage("step0")
    np.testing.assert_array_equal(np.bincount(step0.prior_index, minlength=2), [40, 40])
    np.testing.assert_array_equal(step0.ids, initial.ids)
    assert set(trace.stage("step1").ids) <= set(step0.ids)
    assert set(np.unique(trace.stage("converged").prior_index)) <= {0, 1}
    plain = efem_np.segment(pts, nrm, priors=(prior, ball), preset=LIGHT, seed=0)
    np.testing.assert_array_equal(seg.masks, plain.masks)


def test_stage_owner_takes_the_largest_weight_then_the_first_row():
    st = EMStage("x", "x", 0, 0, np.zeros(2, np.int64), np.arange(2), np.zeros((2, 3)),
                 np.array([0, 3, 5]), np.array([0, 1, 2, 1, 2]), np.array([1.0, 0.6, 0.9, 0.8, 0.9], np.float32))
    np.testing.assert_array_equal(st.owner(4), [0, 1, 0, -1])


def test_trace_errors(prior, scene, traced):
    pts, nrm, _ = scene
    _, trace = traced
    with pytest.raises(KeyError, match="recorded: .*converged"):
        trace.stage("nope")
    with pytest.raises(ValueError, match="`min_weight`"):
        trace_segment(pts, nrm, priors=(prior,), min_weight=0.0)
    with pytest.raises(ValueError, match="`keep_steps`"):
        trace_segment(pts, nrm, priors=(prior,), keep_steps=(-1,))
    with pytest.raises(TypeError, match="unexpected keyword arguments \\['bogus'\\]"):
        trace_segment(pts, nrm, priors=(prior,), bogus=1)


# -- figures --------------------------------------------------------------------------------------------

def test_plot_segmentation_writes_a_png(traced, tmp_path):
    from matplotlib.figure import Figure

    seg, _ = traced
    fig = viz.plot_segmentation(seg, path=tmp_path / "scene.png", renderer="matplotlib", dpi=50)
    assert isinstance(fig, Figure) and len(fig.axes) == 2
    img = _png(tmp_path / "scene.png")
    w, h = fig.get_size_inches() * 50
    assert img.shape[:2] == (round(h), round(w))
    # one label per instance in each view
    texts = [t.get_text() for ax in fig.axes for t in ax.texts]
    assert len(texts) == 2 * len(seg) and all("sphere" in t for t in texts)


def test_plot_segmentation_from_a_result_file(traced, scene, tmp_path):
    seg, _ = traced
    seg.save(tmp_path / "r.npz")
    fig = viz.plot_segmentation(tmp_path / "r.npz", seg.points, views="top", meshes=True, renderer="matplotlib")
    assert len(fig.axes) == 1
    with pytest.raises(ValueError, match="`points` must be given"):
        viz.plot_segmentation(tmp_path / "r.npz")
    with pytest.raises(ValueError, match="one row per label"):
        viz.plot_segmentation(tmp_path / "r.npz", seg.points[:10])


@pytest.mark.parametrize("kwargs, exc, match", [
    ({"renderer": "vtk"}, ValueError, "`renderer` must be one of 'auto', 'open3d', 'matplotlib'"),
    ({"views": ["isometric"]}, ValueError, "`views` must be one of 'oblique'"),
    ({"views": [(0, 120)]}, ValueError, "elevation in \\[-90, 90\\]"),
    ({"views": []}, ValueError, "at least one view"),
    ({"path": "x.jpg"}, ValueError, "`path` must be a .png"),
    ({"path": "/no/such/folder/x.png"}, FileNotFoundError, "existing folder"),
    ({"max_points": 0}, ValueError, "`max_points`"),
])
def test_plot_segmentation_errors(traced, kwargs, exc, match):
    seg, _ = traced
    with pytest.raises(exc, match=match):
        viz.plot_segmentation(seg, **kwargs)


def test_plot_segmentation_refuses_other_objects():
    with pytest.raises(TypeError, match="`seg` must be a Segmentation"):
        viz.plot_segmentation(42)


def test_renderer_choice(monkeypatch):
    assert isinstance(viz.offscreen_available(), bool)
    monkeypatch.setenv("EFEM_NP_RENDERER", "matplotlib")
    assert _offscreen.pick_renderer("auto") == "matplotlib"
    monkeypatch.setenv("EFEM_NP_RENDERER", "povray")
    with pytest.raises(ValueError, match="EFEM_NP_RENDERER"):
        _offscreen.pick_renderer("auto")
    monkeypatch.delenv("EFEM_NP_RENDERER")
    if not viz.offscreen_available():
        assert _offscreen.pick_renderer("auto") == "matplotlib"
        with pytest.raises(RuntimeError, match="OffscreenRenderer"):
            _offscreen.pick_renderer("open3d")


def test_plot_em_steps(traced, tmp_path):
    seg, trace = traced
    fig = viz.plot_em_steps(trace, seg, stages=("initial", "step0", "converged", "deduplicated", "final"),
                            path=tmp_path / "em.png", dpi=50)
    assert len(fig.axes) == 6                                              # five stages + the counts
    _png(tmp_path / "em.png")
    counts = fig.axes[-1].lines[0].get_ydata()
    assert counts[0] == 40 and list(counts[1:]) == [sum(c) for _, c in seg.active_counts]
    assert "40 proposals" in fig.axes[0].get_title()
    # without a trace: the final state and the counts only
    assert len(viz.plot_em_steps(None, seg).axes) == 2
    with pytest.raises(KeyError, match="no stage 'bogus'"):
        viz.plot_em_steps(trace, seg, stages=("bogus",))
    with pytest.raises(TypeError, match="`trace` must be an EMTrace"):
        viz.plot_em_steps(seg)
    with pytest.raises(ValueError, match="needs a trace"):
        viz.plot_em_steps(None, None)


def test_plot_pr_curves(tmp_path):
    n = 1000
    instance = np.full(n, -1, np.int32)
    instance[:200], instance[200:400] = 0, 1
    gt = {"instance": instance, "semantic": (instance >= 0).astype(np.int32), "categories": ["mug"]}
    good = {"masks": np.array([instance == 0, instance == 1]), "scores": [0.9, 0.8], "categories": ["mug"] * 2}
    merged = {"masks": np.array([instance >= 0]), "scores": [1.0], "categories": ["mug"]}
    res = {"efem_np": evaluate([gt], [good], curves=True), "DBSCAN": evaluate([gt], [merged], curves=True)}
    fig = viz.plot_pr_curves(res, path=tmp_path / "pr.png")
    _png(tmp_path / "pr.png")
    (ax,) = fig.axes
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels == ["efem_np AP50 1.00", "DBSCAN AP50 0.00"]
    np.testing.assert_allclose(ax.lines[0].get_xdata(), res["efem_np"]["classes"]["mug"]["pr"][0.5]["recall"])
    assert len(viz.plot_pr_curves(res["efem_np"], iou=0.25).axes) == 1
    with pytest.raises(ValueError, match="curves=True"):
        viz.plot_pr_curves(evaluate([gt], [good]))
    with pytest.raises(ValueError, match="`iou` must be one of 0.25, 0.5"):
        viz.plot_pr_curves(res, iou=0.42)
    with pytest.raises(TypeError, match="`results`"):
        viz.plot_pr_curves({"a": 3})


def test_plot_prior_sheet(prior, tmp_path):
    import trimesh

    spheres = [trimesh.creation.icosphere(subdivisions=3, radius=r) for r in (0.04, 0.06)]
    rng = np.random.default_rng(0)
    cloud = rng.normal(size=(600, 3))
    cloud = 0.05 * cloud / np.linalg.norm(cloud, axis=1, keepdims=True)
    fig = viz.plot_prior_sheet(prior, [*spheres, cloud], resolution=32, path=tmp_path / "sheet.png")
    _png(tmp_path / "sheet.png")
    titles = [ax.get_title() for ax in fig.axes]
    assert len(titles) == 3 and "Chamfer-L1" in titles[0] and "Chamfer-L1" not in titles[2]
    # the sphere prior reconstructs spheres: a small Chamfer distance
    chamfer = float(titles[0].split("Chamfer-L1 ")[1].split(" %")[0])
    assert chamfer < 2.0
    with pytest.raises(ValueError, match="`shapes` must hold trimesh meshes"):
        viz.plot_prior_sheet(prior, [np.zeros((5, 3))])
    with pytest.raises(ValueError, match="`n`"):
        viz.plot_prior_sheet(prior, n=0)
    with pytest.raises(TypeError, match="`prior`"):
        viz.plot_prior_sheet(3)


def test_plot_prior_sheet_from_depth_views_with_truth(prior, tmp_path):
    import trimesh

    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.4)
    fig = viz.plot_prior_sheet(prior, [ball, ball.copy()], names=["ball a", "ball b"], n_views=4, show_truth=True,
                               ncols=3, resolution=32, path=tmp_path / "views.png")
    _png(tmp_path / "views.png")
    titles = [ax.get_title() for ax in fig.axes]
    # truth beside each reconstruction; an odd ncols is rounded down to keep the pairs on one row
    assert titles[0] == "ball a\ntruth and input" and titles[1].startswith("ball a\nChamfer-L1")
    assert titles[2].startswith("ball b\ntruth") and len(titles) == 4
    assert fig.axes[1].get_subplotspec().get_geometry()[:2] == (2, 2)
    assert "4 depth views" in fig._suptitle.get_text() and "truth (grey)" in fig._suptitle.get_text()
    # the input is partial (seen from 4 views) yet the ball is reconstructed
    assert float(titles[1].split("Chamfer-L1 ")[1].split(" %")[0]) < 3.0
    with pytest.raises(ValueError, match="`names`"):
        viz.plot_prior_sheet(prior, [ball], names=["a", "b"])
    with pytest.raises(ValueError, match="`n_views`"):
        viz.plot_prior_sheet(prior, [ball], n_views=0)
    with pytest.raises(ValueError, match="need meshes"):
        viz.plot_prior_sheet(prior, [np.random.default_rng(0).normal(size=(600, 3))], show_truth=True)


# -- efem-np segment --png ----------------------------------------------------------------------------

def test_cli_segment_png(prior, scene, tmp_path):
    from efem_np.io import write_scene

    pts, nrm, inst = scene
    write_scene(tmp_path / "s.npz", points=pts, normals=nrm, instance=inst, semantic=(inst >= 0).astype(np.int32),
                category="sphere", setup="z")
    run = [sys.executable, "-m", "efem_np", "segment", str(tmp_path / "s.npz"), "--prior", prior.weights.path,
           "--quiet", "--set", "init_count=[10]", "--set", "phase1_steps=2", "--set", "phase2_steps=0"]
    res = subprocess.run(run + ["--png", str(tmp_path / "s.png")], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert f"picture {tmp_path / 's.png'}" in res.stdout
    _png(tmp_path / "s.png")
    res = subprocess.run(run + ["--png", str(tmp_path / "s.jpg")], capture_output=True, text=True, timeout=300)
    assert res.returncode == 2 and res.stderr.count("\n") == 1 and "--png must be a .png file" in res.stderr, res.stderr
    # a folder that does not exist yet is made, as for --out
    res = subprocess.run(run + ["--png", str(tmp_path / "new" / "s.png")], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    _png(tmp_path / "new" / "s.png")


def test_large_meshes_are_simplified_for_the_picture_not_thinned():
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=5, radius=0.05)            # 20,480 faces
    v, f = _draw.decimate(np.asarray(sphere.vertices), np.asarray(sphere.faces), 2000)
    assert 1000 < len(f) <= 2000
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 0.05, rtol=0.02)   # still the sphere, closed
    assert trimesh.Trimesh(v, f, process=True).is_watertight


def test_a_failing_open3d_render_falls_back_to_matplotlib(traced, monkeypatch):
    seg, _ = traced

    def broken(*args, **kwargs):
        raise RuntimeError("Open3D's OffscreenRenderer failed: simulated")

    monkeypatch.setattr(_offscreen, "probe", lambda: "gpu")
    monkeypatch.setattr(_offscreen, "render", broken)
    monkeypatch.delenv("EFEM_NP_RENDERER", raising=False)
    with pytest.warns(RuntimeWarning, match="simulated; drawn with matplotlib instead"):
        fig = viz.plot_segmentation(seg, views="top")
    assert fig.axes[0].collections                                   # the matplotlib scatter
    with pytest.raises(RuntimeError, match="simulated"):
        viz.plot_segmentation(seg, views="top", renderer="open3d")
    monkeypatch.setattr(_offscreen, "probe", lambda: "software")
    assert _offscreen.pick_renderer("auto") == "matplotlib"               # a CPU Vulkan driver is too slow for auto


@pytest.mark.skipif(_offscreen.probe() != "gpu", reason="Open3D's OffscreenRenderer has no GPU Vulkan driver here "
                                                         "(software rendering takes minutes), so matplotlib is what runs")
def test_open3d_renderer_draws_the_scene(traced, tmp_path):
    seg, _ = traced
    fig = viz.plot_segmentation(seg, views=("top", "oblique"), renderer="open3d", max_points=5000,
                                path=tmp_path / "o3d.png")
    for ax in fig.axes:
        (img,) = ax.images
        a = img.get_array()
        assert a.shape[0] == a.shape[1] == 800 and a.std() > 1           # square, not blank
    _png(tmp_path / "o3d.png")
