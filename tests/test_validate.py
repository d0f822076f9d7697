"""Input coercion and checks: every error path names the argument and what it was given."""

import numpy as np
import pytest

from efem_np._validate import (as_normals, as_point_cloud, as_points, as_rng, check_choice,
                               check_scalar)


@pytest.fixture(scope="module")
def o3d():
    return pytest.importorskip("open3d", reason="open3d is not installed")

RNG = np.random.default_rng(0)
P = RNG.normal(size=(20, 3))
N = P / np.linalg.norm(P, axis=1, keepdims=True)


# -- as_points -------------------------------------------------------------------------------------
def test_as_points_converts_and_copies():
    src = P.copy()
    out = as_points(src)
    assert out.dtype == np.float32 and out.shape == (20, 3) and out.flags.c_contiguous
    np.testing.assert_allclose(out, P, rtol=1e-6)
    out[:] = 0
    np.testing.assert_array_equal(src, P)
    f32 = P.astype(np.float32)
    out = as_points(f32)
    assert not np.shares_memory(out, f32)
    strided = np.asfortranarray(P)[::2]
    assert as_points(strided, dtype=np.float64).flags.c_contiguous
    assert as_points(P, dtype=np.float64).dtype == np.float64


def test_as_points_array_likes():
    np.testing.assert_array_equal(as_points([[0, 1, 2], [3, 4, 5]]), [[0, 1, 2], [3, 4, 5]])
    assert as_points(((1.0, 2.0, 3.0),)).shape == (1, 3)
    ints = np.arange(9, dtype=np.int64).reshape(3, 3)
    out = as_points(ints)
    assert out.dtype == np.float32
    np.testing.assert_array_equal(out, ints)
    assert as_points(np.arange(6, dtype=np.uint8).reshape(2, 3)).dtype == np.float32


@pytest.mark.parametrize("value, got", [
    (np.zeros((5, 4)), r"got shape \(5, 4\) of float64"),
    (np.zeros((2, 5, 3)), r"got shape \(2, 5, 3\) of float64"),
    (np.zeros(3), r"got shape \(3,\) of float64; for a single point use `point\[None\]`"),
    (np.zeros((4, 6)), r"got shape \(4, 6\)"),
])
def test_as_points_shape_errors(value, got):
    with pytest.raises(ValueError, match=r"The parameter `pts` must be an \(N, 3\) array of float32; " + got):
        as_points(value, "pts")


def test_as_points_dtype_errors():
    with pytest.raises(ValueError, match=r"`points` must be .*; got shape \(1, 3\) of <U1; convert it with "
                                         r"`.astype\(np.float32\)`"):
        as_points([["a", "b", "c"]])
    with pytest.raises(ValueError, match=r"got shape \(2, 3\) of object; convert it with `.astype"):
        as_points(np.array([[1, 2, None], [1, 2, 3]], dtype=object))
    with pytest.raises(ValueError, match=r"got shape \(2, 3\) of complex128 \(complex\)"):
        as_points(np.zeros((2, 3), complex))
    with pytest.raises(ValueError, match=r"got shape \(2, 3\) of bool \(boolean arrays are not coordinates\)"):
        as_points(np.zeros((2, 3), bool))
    with pytest.raises(ValueError, match="`points` must be .*; got a sequence that is not an array"):
        as_points([[1, 2, 3], [1, 2]])
    with pytest.raises(TypeError, match="`points` must be an .*; got NoneType None"):
        as_points(None)
    with pytest.raises(TypeError, match="`points` must be an .*; got str 'cloud.ply'"):
        as_points("cloud.ply")
    with pytest.raises(ValueError, match="`dtype` must be float32 or float64; got int32"):
        as_points(P, dtype=np.int32)


def test_as_points_counts_and_finite():
    with pytest.raises(ValueError, match="`points` must be an array of at least 1 point; got 0"):
        as_points(np.zeros((0, 3)))
    with pytest.raises(ValueError, match="`points` must be an array of at least 30 points; got 20"):
        as_points(P, min_points=30)
    bad = P.copy()
    bad[[1, 4], 0] = np.nan
    bad[7, 2] = np.inf
    with pytest.raises(ValueError, match=r"`points` must be finite \(as float32\); got 3 of 20 rows with NaN or inf"):
        as_points(bad)
    with pytest.raises(ValueError, match="got 1 of 1 rows with NaN or inf"):
        as_points([[1e300, 0, 0]])  # finite in float64, inf in float32
    assert np.isnan(as_points(bad, finite="allow")).any()
    with pytest.raises(ValueError, match="`finite` must be one of 'error', 'allow'; got 'drop'"):
        as_points(P, finite="drop")


# -- Open3D and trimesh ----------------------------------------------------------------------------
def _legacy(o3d, normals):
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P))
    if normals:
        pc.normals = o3d.utility.Vector3dVector(N)
    return pc


def _tensor(o3d, normals):
    pc = o3d.t.geometry.PointCloud(o3d.core.Tensor(P.astype(np.float32)))
    if normals:
        pc.point.normals = o3d.core.Tensor(N.astype(np.float32))
    return pc


@pytest.mark.parametrize("make", [_legacy, _tensor], ids=["legacy", "tensor"])
@pytest.mark.parametrize("with_normals", [False, True])
def test_open3d_point_clouds(o3d, make, with_normals):
    pc = make(o3d, with_normals)
    pts = as_points(pc)
    np.testing.assert_allclose(pts, P, rtol=1e-6)
    pts[:] = 0  # a copy: the cloud is unchanged
    src = np.asarray(pc.points) if make is _legacy else pc.point.positions.numpy()
    np.testing.assert_allclose(src, P, rtol=1e-6)
    res = as_point_cloud(pc)
    np.testing.assert_allclose(res.points, P, rtol=1e-6)
    assert res.keep.all() and res.keep.shape == (20,)
    if with_normals:
        np.testing.assert_allclose(res.normals, N, rtol=1e-5)
        assert res.normals_valid.all()
        assert as_point_cloud(pc, normals=False).normals is None
        with pytest.raises(ValueError, match="Normals were given twice: in `points` and as `normals`"):
            as_point_cloud(pc, normals=N)
    else:
        assert res.normals is None and res.normals_valid is None
        np.testing.assert_allclose(as_point_cloud(pc, normals=N).normals, N, rtol=1e-5)


def test_open3d_empty_and_vectors(o3d):
    with pytest.raises(ValueError, match="at least 1 point; got 0"):
        as_points(o3d.t.geometry.PointCloud())
    with pytest.raises(ValueError, match="at least 1 point; got 0"):
        as_points(o3d.geometry.PointCloud())
    np.testing.assert_allclose(as_points(o3d.utility.Vector3dVector(P)), P, rtol=1e-6)
    np.testing.assert_allclose(as_points(o3d.core.Tensor(P)), P, rtol=1e-6)
    with pytest.raises(TypeError, match="`normals` must be an \\(N, 3\\) array; got an open3d"):
        as_normals(_legacy(o3d, True), 20)
    with pytest.raises(TypeError, match="`points` must be an .*; got an open3d.*TriangleMesh"):
        as_points(o3d.geometry.TriangleMesh.create_box())
    res = as_point_cloud(P, normals=o3d.core.Tensor(N))
    np.testing.assert_allclose(res.normals, N, rtol=1e-5)


def test_trimesh_point_cloud():
    trimesh = pytest.importorskip("trimesh")
    np.testing.assert_allclose(as_points(trimesh.PointCloud(P)), P, rtol=1e-6)


# -- as_point_cloud --------------------------------------------------------------------------------
def test_point_cloud_six_columns():
    src = np.hstack([P, 3 * N])
    res = as_point_cloud(src)
    np.testing.assert_allclose(res.points, P, rtol=1e-6)
    np.testing.assert_allclose(res.normals, N, rtol=1e-5)  # normalised
    assert not np.shares_memory(res.normals, src)
    np.testing.assert_allclose(as_point_cloud(src, normalize=False).normals, 3 * N, rtol=1e-5)
    assert as_point_cloud(src, normals=False).normals is None
    with pytest.raises(ValueError, match="Normals were given twice"):
        as_point_cloud(src, normals=N)
    with pytest.raises(ValueError, match=r"`points` must be an \(N, 3\) or \(N, 6\) array of float32; "
                                         r"got shape \(20, 4\) of float64"):
        as_point_cloud(np.zeros((20, 4)))
    zero = src.copy()
    zero[[2, 3], 3:] = 0
    with pytest.raises(ValueError, match=r"`points\[:, 3:6\]` must be non-zero vectors; got 2 of 20 normals"):
        as_point_cloud(zero)
    with pytest.raises(ValueError, match=r"`normals` must be one normal per point \(20 rows, as `points`\); "
                                         "got 19 rows"):
        as_point_cloud(P, normals=N[:19])


def test_point_cloud_drop_non_finite():
    pts, nrm = P.copy(), N.copy()
    pts[3, 1] = np.nan
    nrm[5, 0] = np.inf
    with pytest.raises(ValueError, match=r"`points` and `normals` must be finite \(as float32\); got 2 of 20 "
                                         r"rows with NaN or inf \(pass finite='drop' to drop them\)"):
        as_point_cloud(pts, normals=nrm)
    res = as_point_cloud(pts, normals=nrm, finite="drop")
    expect = np.ones(20, bool)
    expect[[3, 5]] = False
    np.testing.assert_array_equal(res.keep, expect)
    np.testing.assert_allclose(res.points, P[expect], rtol=1e-6)
    np.testing.assert_allclose(res.normals, N[expect], rtol=1e-5)
    full = np.full(20, -1)
    full[res.keep] = np.arange(18)  # mapping back to input order
    assert full[3] == full[5] == -1 and full[19] == 17
    with pytest.raises(ValueError, match="at least 19 points; got 18 finite rows of 20"):
        as_point_cloud(pts, normals=nrm, finite="drop", min_points=19)
    with pytest.raises(ValueError, match="`finite` must be one of 'error', 'drop'; got 'allow'"):
        as_point_cloud(pts, finite="allow")


def test_point_cloud_zero_normals_mask():
    nrm = N.copy()
    nrm[4] = 0
    res = as_point_cloud(P, normals=nrm, zero_normals="mask")
    assert not res.normals_valid[4] and res.normals_valid.sum() == 19
    np.testing.assert_array_equal(res.normals[4], 0)


# -- as_normals ------------------------------------------------------------------------------------
def test_as_normals():
    src = 2 * N
    out = as_normals(src, 20)
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1, rtol=1e-6)
    out[:] = 0
    np.testing.assert_array_equal(src, 2 * N)
    assert as_normals(src, 20, normalize=False, dtype=np.float64).dtype == np.float64
    with pytest.raises(ValueError, match=r"`nrm` must be one normal per point \(21 rows\); got 20 rows"):
        as_normals(N, 21, "nrm")
    with pytest.raises(ValueError, match=r"`normals` must be an \(N, 3\) array of float32; got shape \(20, 2\)"):
        as_normals(N[:, :2], 20)
    bad = N.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match=r"`normals` must be finite \(as float32\); got 1 of 20 rows"):
        as_normals(bad, 20)
    z = N.copy()
    z[[1, 2, 3]] = 0
    with pytest.raises(ValueError, match="`normals` must be non-zero vectors; got 3 of 20 normals of length < 1e-06"):
        as_normals(z, 20)
    out, valid = as_normals(z, 20, zero="mask")
    assert valid.sum() == 17 and not valid[1:4].any()
    np.testing.assert_array_equal(out[1:4], 0)
    with pytest.raises(ValueError, match="`zero` must be one of 'error', 'mask'; got 'fix'"):
        as_normals(z, 20, zero="fix")


# -- scalars, choices, rotations, seeds ------------------------------------------------------------
def test_check_scalar():
    assert check_scalar(np.float32(0.5), "sigma") == 0.5 and type(check_scalar(1, "sigma")) is float
    assert check_scalar(np.int64(3), "k", kind=int, low=1) == 3 and type(check_scalar(np.int64(3), "k", kind=int)) is int
    with pytest.raises(TypeError, match="The parameter `k` must be an int; got float 2.0"):
        check_scalar(2.0, "k", kind=int)
    with pytest.raises(TypeError, match="The parameter `k` must be an int; got bool True"):
        check_scalar(True, "k", kind=int)
    with pytest.raises(TypeError, match="The parameter `sigma` must be a float; got str '0.1'"):
        check_scalar("0.1", "sigma")
    with pytest.raises(ValueError, match="The parameter `sigma` must be a float > 0; got 0.0"):
        check_scalar(0, "sigma", low=0, low_inclusive=False)
    with pytest.raises(ValueError, match="The parameter `frac` must be a float >= 0 and < 1; got 1.0"):
        check_scalar(1.0, "frac", low=0, high=1, high_inclusive=False)
    with pytest.raises(ValueError, match="The parameter `k` must be an int <= 10; got 11"):
        check_scalar(11, "k", kind=int, high=10)
    with pytest.raises(ValueError, match="The parameter `sigma` must be a number; got nan"):
        check_scalar(float("nan"), "sigma")
    with pytest.raises(ValueError, match="The parameter `sigma` must be finite; got inf"):
        check_scalar(np.inf, "sigma")
    assert check_scalar(np.inf, "sigma", finite=False, low=0) == np.inf


def test_check_choice():
    assert check_choice("drop", "finite", ["error", "drop"]) == "drop"
    with pytest.raises(ValueError, match="The parameter `mode` must be one of 'a', 'b'; got 'c'"):
        check_choice("c", "mode", ("a", "b"))
    with pytest.raises(ValueError, match="The parameter `level` must be one of 0, 1; got True"):
        check_choice(True, "level", (0, 1))
    with pytest.raises(ValueError, match="The parameter `mode` must be one of 'a', 'b'; got array"):
        check_choice(np.array(["a", "b"]), "mode", ("a", "b"))


def test_as_rng():
    g = np.random.default_rng(1)
    assert as_rng(g) is g
    assert as_rng(5).random() == np.random.default_rng(5).random()
    assert as_rng(np.int64(5)).random() == np.random.default_rng(5).random()
    assert isinstance(as_rng(None), np.random.Generator)
    assert isinstance(as_rng(np.random.SeedSequence(3)), np.random.Generator)
    with pytest.raises(TypeError, match="The parameter `seed` must be None, a non-negative int or a "
                                        "np.random.Generator; got bool"):
        as_rng(True)
    with pytest.raises(ValueError, match="The parameter `seed` must be a non-negative int; got -1"):
        as_rng(-1)
    with pytest.raises(TypeError, match=r"got RandomState \(use np.random.default_rng instead\)"):
        as_rng(np.random.RandomState(0))
    with pytest.raises(TypeError, match="got float"):
        as_rng(1.5)
