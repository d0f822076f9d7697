"""Procedural shape generators: watertight, framed, sized, deterministic, and shaped like the category."""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest

from efem_np import shapes
from efem_np.shapes import CATEGORIES, KITCHEN, generate, generate_many

SEEDS = range(6)

# (height range, largest xy extent range) in metres that every generated shape must satisfy
SIZES = {
    "mug": ((0.065, 0.135), (0.08, 0.23)),
    "bowl": ((0.02, 0.16), (0.1, 0.28)),
    "bottle": ((0.15, 0.32), (0.04, 0.12)),
    "can": ((0.03, 0.16), (0.045, 0.115)),
    "jar": ((0.06, 0.2), (0.04, 0.22)),
    "chair": ((0.75, 1.1), (0.38, 0.75)),
}

REAL_MESHES = Path(__file__).resolve().parents[2] / "shared" / "data" / "meshes"


@functools.lru_cache(maxsize=None)
def _mesh(category, seed):
    return generate(category, seed)


def test_category_lists():
    assert set(CATEGORIES) == {"mug", "bowl", "bottle", "can", "jar", "chair"}
    assert KITCHEN == ("bottle", "bowl", "can", "mug")
    assert "jar" in CATEGORIES and "jar" not in KITCHEN
    assert set(shapes.__all__) >= {"CATEGORIES", "KITCHEN", "generate", "generate_many"}


def test_unknown_category_lists_the_valid_ones():
    with pytest.raises(ValueError, match=r"`category` must be one of 'mug', 'bowl'.*'chair'; got 'teapot'"):
        generate("teapot", 0)
    with pytest.raises(ValueError, match="`category`"):
        generate_many(3, [0])


@pytest.mark.parametrize("seed", [-1, 1.5, "3", True])
def test_bad_seed(seed):
    with pytest.raises(ValueError, match="`seed` must be a non-negative integer"):
        generate("can", seed)


@pytest.mark.parametrize("category", CATEGORIES)
@pytest.mark.parametrize("seed", SEEDS)
def test_watertight_framed_and_sized(category, seed):
    m = _mesh(category, seed)
    assert m.is_watertight and m.is_winding_consistent and m.is_volume
    assert m.volume > 0  # outward winding
    assert m.body_count == 1  # one connected solid, no floating parts
    assert 1500 <= len(m.faces) <= 25000
    lo, hi = m.bounds
    assert abs(lo[2]) < 1e-9  # standing on z = 0
    np.testing.assert_allclose((lo[:2] + hi[:2]) / 2, 0.0, atol=1e-9)  # xy bounding-box centre
    (h0, h1), (w0, w1) = SIZES[category]
    assert h0 <= m.extents[2] <= h1
    assert w0 <= m.extents[:2].max() <= w1


@pytest.mark.parametrize("category", CATEGORIES)
def test_deterministic_by_seed(category):
    a, b = generate(category, 11), generate(category, 11)
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.faces, b.faces)
    many = generate_many(category, [11, 12])
    np.testing.assert_array_equal(many[0].vertices, a.vertices)
    assert len(many) == 2


@pytest.mark.parametrize("category", CATEGORIES)
def test_seeds_differ(category):
    ext = np.array([_mesh(category, s).extents for s in SEEDS])
    vol = np.array([_mesh(category, s).volume for s in SEEDS])
    for i in range(len(ext)):
        for j in range(i):
            assert np.abs(ext[i] - ext[j]).max() > 1e-3 or abs(vol[i] - vol[j]) > 0.02 * vol[i]


def _first_hit_down(m, x, y):
    """z of the first surface hit by a ray cast straight down at (x, y) from above; None on a miss."""
    tri = m.triangles  # (F, 3, 3)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
    ok = np.abs(det) > 1e-18
    u = ((x - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (y - a[:, 1])) / np.where(ok, det, 1.0)
    v = ((b[:, 0] - a[:, 0]) * (y - a[:, 1]) - (x - a[:, 0]) * (b[:, 1] - a[:, 1])) / np.where(ok, det, 1.0)
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1)
    if not hit.any():
        return None
    z = a[:, 2] + u * (b[:, 2] - a[:, 2]) + v * (c[:, 2] - a[:, 2])
    return z[hit].max()


@pytest.mark.parametrize("seed", SEEDS)
def test_mug_has_a_handle_and_an_open_top(seed):
    m = _mesh("mug", seed)
    assert m.euler_number <= 0  # genus >= 1: the handle closes a loop
    ex = m.extents
    assert ex[0] > ex[1] + 0.01  # the handle sticks out along +x
    # the body axis: the handle lies in the xz plane, so the body is the part spanning y
    axis_x = m.bounds[0, 0] + m.bounds[1, 1]
    z = _first_hit_down(m, axis_x, 0.0)
    assert z is not None and 0.0 < z < 0.3 * ex[2]  # the ray reaches the inner bottom: no lid


@pytest.mark.parametrize("seed", SEEDS)
def test_bowl_is_open(seed):
    m = _mesh("bowl", seed)
    z = _first_hit_down(m, 0.0, 0.0)
    assert z is not None and 0.0 < z < 0.5 * m.extents[2]


@pytest.mark.parametrize("category", ["bottle", "can"])
@pytest.mark.parametrize("seed", SEEDS)
def test_closed_categories_have_a_top(category, seed):
    m = _mesh(category, seed)
    z = _first_hit_down(m, 0.0, 0.0)
    assert z is not None and z > 0.85 * m.extents[2]


def test_jars_are_lidded_or_open_pots():
    kinds = set()
    for s in range(12):
        m = _mesh("jar", s)
        z = _first_hit_down(m, 0.0, 0.0)  # None: straight through a pot's drain hole
        kinds.add("lidded" if z is not None and z > 0.85 * m.extents[2] else "pot")
    assert kinds == {"lidded", "pot"}


def _section_loops(m, z):
    sec = m.section(plane_origin=[0.0, 0.0, z], plane_normal=[0.0, 0.0, 1.0])
    return 0 if sec is None else len(sec.discrete)


@pytest.mark.parametrize("seed", range(10))
def test_chair_has_legs_or_a_base(seed):
    m = _mesh("chair", seed)
    loops = max(_section_loops(m, z) for z in (0.15, 0.2, 0.25, 0.3))
    if loops >= 3:
        return  # legs (or sled uprights)
    # a swivel star or pedestal: one column above a wide footprint on the floor
    v = m.vertices
    foot = v[v[:, 2] < 0.08, :2]
    assert loops >= 1 and np.ptp(foot, axis=0).min() > 0.35


@pytest.mark.parametrize("seed", range(10))
def test_chair_has_a_full_width_back(seed):
    m = _mesh("chair", seed)
    v = m.vertices
    top = v[v[:, 2] > 0.9 * m.extents[2]]
    assert np.ptp(top[:, 0]) > 0.25  # the back's top spans the seat, not one post
    assert top[:, 1].mean() < 0.0  # and stands at the rear (the chair faces +y)


def test_chair_bases_cover_all_kinds():
    from efem_np.shapes import chair

    bases = {chair.sample(np.random.default_rng(s))["base"] for s in range(40)}
    assert bases == set(chair.BASES)


def test_mug_handle_styles_cover_all_kinds():
    from efem_np.shapes import mug

    styles = set()
    for s in range(40):
        rng = np.random.default_rng(s)
        styles.add(mug.sample_handle(rng, mug.sample_body(rng))["style"])
    assert styles == set(mug.HANDLE_STYLES)


@pytest.mark.skipif(not REAL_MESHES.is_dir(), reason=f"real evaluation meshes not found at {REAL_MESHES}")
@pytest.mark.parametrize("category", CATEGORIES)
def test_generated_sizes_cover_real_meshes(category):
    trimesh = pytest.importorskip("trimesh")
    files = sorted((REAL_MESHES / category).glob("*.ply"))
    if not files:
        pytest.skip(f"no real {category} meshes in {REAL_MESHES}")
    gen = np.array([_mesh(category, s).extents for s in range(40)])
    g_h, g_w = gen[:, 2], gen[:, :2].max(1)
    for f in files:  # within the range of 40 generated shapes, give or take 10 %
        e = trimesh.load(f, force="mesh").extents
        assert g_h.min() * 0.9 <= e[2] <= g_h.max() * 1.1, f.name
        assert g_w.min() * 0.9 <= e[:2].max() <= g_w.max() * 1.1, f.name


def test_contact_sheet_tool(tmp_path):
    pytest.importorskip("matplotlib")
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "tools" / "shape_contact_sheet.py"
    spec = importlib.util.spec_from_file_location("shape_contact_sheet", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = tmp_path / "mug.png"
    mod.main(["mug", str(out), "--n", "2"])
    assert out.stat().st_size > 10_000
