"""The one surface sampler (`efem_np.geometry.sample_surface`): on the faces, area-weighted, seeded."""

import numpy as np
import pytest
import trimesh
from mesh_helpers import sphere_with_hole

from efem_np.geometry import sample_surface


@pytest.mark.parametrize("pick", ["cumsum", "choice"])
def test_surface_samples_are_on_the_faces_with_their_normals(pick):
    box = trimesh.creation.box((1.0, 2.0, 3.0))
    pts, nrm = sample_surface(box, 3000, np.random.default_rng(0), pick=pick)
    on_face = np.isclose(np.abs(pts), [0.5, 1.0, 1.5]).any(axis=1)
    assert on_face.all()
    np.testing.assert_allclose(np.abs(nrm).max(axis=1), 1.0)
    assert np.all((pts * nrm).sum(axis=1) > 0)                       # outward
    # area weighting: the two 1x2 faces hold 4 of the 22 units of area
    assert abs(np.mean(np.isclose(np.abs(pts[:, 2]), 1.5)) - 4 / 22) < 0.02


def test_both_picks_draw_the_same_uniforms_and_follow_the_seed():
    mesh = sphere_with_hole()
    a_rng, b_rng = np.random.default_rng(3), np.random.default_rng(3)
    a = sample_surface(mesh, 5000, a_rng)
    b = sample_surface(mesh, 5000, b_rng, pick="choice")
    # the same 3n uniforms consumed, and (away from rounding at a triangle boundary) the same points
    assert a_rng.random() == b_rng.random()
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    again = sample_surface(mesh, 5000, 3)
    assert all(np.array_equal(x, y) for x, y in zip(a, again))
    with pytest.raises(ValueError, match="`pick`"):
        sample_surface(mesh, 10, 0, pick="even")
    with pytest.raises(ValueError, match="`mesh`"):
        sample_surface(trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 1, 2]], process=False), 10, 0,
                       pick="choice")
