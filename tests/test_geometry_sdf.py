"""The robust signed distance (`efem_np.geometry.sdf`): exact cases, holes, overlapping parts, the
fast winding number against the exact sum and its NumPy twin, and the development meshes in
../shared/data/meshes (those tests skip when the folder is absent).
"""

import numpy as np
import pytest
import trimesh
from mesh_helpers import REAL_MESHES, box_sdf, sphere, sphere_with_hole

from efem_np.geometry import (MeshSDF, check_mesh, normalize_mesh, read_mesh, robust_signed_distance,
                              sample_surface, winding_number)


def test_sphere_signed_distance_matches_analytic_within_discretisation():
    r = 0.4
    m = sphere(r)
    # the flat facets lie inside the sphere by at most r minus the smallest centre-to-face distance
    normals = m.face_normals
    plane_dist = np.abs(np.einsum("ij,ij->i", normals, m.triangles[:, 0]))
    disc = r - plane_dist.min()
    pts = np.random.default_rng(0).uniform(-0.55, 0.55, (20_000, 3))
    exact = np.linalg.norm(pts, axis=1) - r
    for method in ("auto", "winding", "vote", "parity"):
        sdf = robust_signed_distance(m, pts, method=method)
        assert sdf.dtype == np.float32 and sdf.shape == (len(pts),)
        assert np.abs(sdf - exact).max() <= disc + 1e-5, method
        clear = np.abs(exact) > 2 * disc
        assert np.array_equal(sdf[clear] < 0, exact[clear] < 0), method


def test_box_signed_distance_is_exact():
    extents = np.array([0.6, 0.4, 0.2])
    m = trimesh.creation.box(extents=extents)
    pts = np.random.default_rng(1).uniform(-0.55, 0.55, (20_000, 3))
    ref = box_sdf(pts, extents / 2)
    for method in ("auto", "winding"):
        sdf = robust_signed_distance(m, pts, method=method)
        np.testing.assert_allclose(sdf, ref, atol=2e-6)
        inside = np.all(np.abs(pts) < extents / 2 - 1e-4, axis=1)
        outside = np.any(np.abs(pts) > extents / 2 + 1e-4, axis=1)
        assert (sdf[inside] < 0).all() and (sdf[outside] > 0).all()


def test_mesh_with_hole_gets_correct_signs():
    r = 0.4
    m = sphere_with_hole(r)
    sdf = MeshSDF(m)
    assert sdf.auto_method() == "winding"
    rng = np.random.default_rng(2)
    pts = rng.uniform(-0.55, 0.55, (30_000, 3))
    rad = np.linalg.norm(pts, axis=1)
    well_in, well_out = rad < 0.8 * r, rad > 1.2 * r
    for method in ("auto", "winding", "vote"):
        s = sdf.signed_distance(pts, method=method)
        assert (s[well_in] < 0).all(), method
        assert (s[well_out] > 0).all(), method
    # the winding number dips near the hole but stays far from the 1/2 threshold inside
    w = sdf.winding_number(pts[well_in])
    assert w.min() > 0.8
    # a bigger hole (60 faces): still right, where Open3D's compute_occupancy (any nsamples) is not
    big = MeshSDF(sphere_with_hole(r, 60))
    s = big.signed_distance(pts)
    assert (s[well_in] < 0).all() and (s[well_out] > 0).all()


def test_overlapping_closed_parts_are_inside_where_parity_fails():
    """A union of two overlapping closed boxes (a procedural shape): ray parity calls the overlap outside."""
    a = trimesh.creation.box(extents=[0.6, 0.2, 0.2])
    b = trimesh.creation.box(extents=[0.3, 0.3, 0.6])  # no coplanar faces
    m = trimesh.util.concatenate([a, b])
    sdf = MeshSDF(m)
    assert sdf.watertight and not sdf.single_body and sdf.auto_method() == "winding"
    overlap = np.random.default_rng(3).uniform(-0.09, 0.09, (500, 3))
    assert (sdf.signed_distance(overlap) < 0).all()
    assert not sdf.inside(overlap, method="parity").any()  # what plain parity would have given


def test_fast_winding_number_matches_exact_sum():
    m = sphere_with_hole()
    pts = np.random.default_rng(4).uniform(-0.55, 0.55, (3000, 3))
    fast = winding_number(m, pts)
    exact = winding_number(m, pts, beta=np.inf)
    err = np.abs(fast - exact)
    assert err.max() < 0.1 and err.mean() < 0.01  # the sign threshold is 0.5
    inverted = trimesh.Trimesh(m.vertices, m.faces[:, ::-1], process=False)
    np.testing.assert_allclose(winding_number(inverted, pts, beta=np.inf), -exact, atol=1e-9)


def test_signed_distance_errors_name_the_argument():
    with pytest.raises(ValueError, match="`points`"):
        robust_signed_distance(sphere(), np.zeros((4, 2)))
    with pytest.raises(ValueError, match="`method`"):
        robust_signed_distance(sphere(), np.zeros((4, 3)), method="magic")
    with pytest.raises(TypeError, match="`mesh`"):
        robust_signed_distance(np.zeros((3, 3)), np.zeros((4, 3)))
    with pytest.raises(ValueError, match="`mesh`"):
        MeshSDF(trimesh.Trimesh())


def test_winding_number_kernels_match_naive_twin():
    """The Numba winding number (exact sum and the fast tree) against the NumPy twin in tests/naive.py."""
    import naive

    mesh = trimesh.creation.torus(0.3, 0.1) if hasattr(trimesh.creation, "torus") else trimesh.creation.icosphere(3)
    mesh = mesh.copy()
    keep = np.ones(len(mesh.faces), bool)
    keep[:7] = False                                  # a hole: values strictly between 0 and 1 appear
    mesh.update_faces(keep)
    pts = np.random.default_rng(0).uniform(-0.5, 0.5, size=(300, 3))
    want = naive.winding_number(mesh.vertices, mesh.faces, pts)
    np.testing.assert_allclose(winding_number(mesh, pts, beta=np.inf), want, atol=1e-9)
    assert np.abs(winding_number(mesh, pts) - want).max() < 0.1


# ------------------------------------------------------------------------------------------------
# the development meshes

# (file, usable): YCB scans with small holes, a watertight GSO scan, ShapeNet polygon soups (two
# usable, two whose inside is ill-defined: a single-sided mug, and one with overlapping inconsistent parts)
REAL_CASES = [
    ("mug/ycb_025_mug.ply", True), ("bowl/ycb_024_bowl.ply", True), ("cup/ycb_065-d_cups.ply", True),
    ("mug/gso_Room_Essentials_Mug_White_Yellow.ply", True),
    ("bottle/shapenet_1cf98e5b6fff5471c8724d5673a063a6.ply", True),
    ("chair/shapenet_341e24df542e0676d42b9650f19dd425.ply", True),
    ("mug/shapenet_1f035aa5fc6da0983ecac81e09b15ea9.ply", False),
    ("mug/shapenet_3a7439cfaa9af51faf1af397e14a566d.ply", False),
]


def _fill_reference(sdf: MeshSDF, points, res=128):
    """Voxel flood fill: voxels reachable from the border without crossing the (dilated) surface are outside."""
    from scipy import ndimage

    lo, hi = -0.56, 0.56
    h = (hi - lo) / res
    rng = np.random.default_rng(0)
    surf = sample_surface(sdf, 400_000, rng, pick="choice")[0]
    shell = np.zeros((res,) * 3, bool)
    idx = np.clip(((surf - lo) / h).astype(int), 0, res - 1)
    shell[tuple(idx.T)] = True
    shell = ndimage.binary_dilation(shell, iterations=1)
    labels, _ = ndimage.label(~shell)
    border = np.unique(np.concatenate([labels[[0, -1]].ravel(), labels[:, [0, -1]].ravel(),
                                       labels[:, :, [0, -1]].ravel()]))
    outside = np.isin(labels, border[border > 0])
    q = np.clip(((points - lo) / h).astype(int), 0, res - 1)
    return ~outside[tuple(q.T)], 3 * h  # inside; trust only points farther than 3 voxels


@pytest.fixture(scope="module")
def real_meshes():
    if not REAL_MESHES.is_dir():
        pytest.skip(f"the development meshes are not here ({REAL_MESHES} is absent)")
    return {f: normalize_mesh(read_mesh(REAL_MESHES / f))[0] for f, _ in REAL_CASES}


@pytest.mark.parametrize("file,usable", REAL_CASES)
def test_real_meshes_verdict_and_robust_sign(real_meshes, file, usable):
    mesh = real_meshes[file]
    sdf = MeshSDF(mesh)
    info = check_mesh(sdf)
    assert info["usable"] == usable, info["reason"]
    if not usable:
        assert info["reason"].startswith("ill-defined inside")
        return
    rng = np.random.default_rng(7)
    pts = np.concatenate([rng.uniform(-0.55, 0.55, (1000, 3)),
                          sample_surface(sdf, 1000, rng, pick="choice")[0] + rng.normal(0, 0.02, (1000, 3))])
    d = sdf.unsigned_distance(pts)
    inside = sdf.signed_distance(pts) < 0
    # reference 1: the exact winding number (every triangle summed), away from the surface
    far = d > 0.005
    exact = np.abs(sdf.winding_number(pts[far], beta=np.inf)) > 0.5
    assert np.mean(inside[far] == exact) >= 0.98
    # reference 2: a voxel flood fill, where it is trustworthy (closed up to holes below a voxel)
    fill, margin = _fill_reference(sdf, pts)
    sure = d > margin
    assert np.mean(inside[sure] == fill[sure]) >= 0.98
