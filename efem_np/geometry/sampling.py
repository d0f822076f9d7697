"""Seeded, area-uniform samples on the surface of a triangle mesh.

One draw for the whole package: ``n`` uniforms pick each sample's triangle (with probability
proportional to its area), then ``n`` and ``n`` more give its barycentric coordinates, folded onto
the triangle. Nothing but the given generator is consumed, so a seed fixes the samples, and the
count is fixed, as the encoder's inputs and the training caches need (the authors'
``sample_surface_even`` returns a variable count, docs/method.md §6.4). trimesh's `sample_surface`
draws the coordinates interleaved, so the same seed gives other samples there.
"""

from __future__ import annotations

import numpy as np

from .._validate import as_rng, check_choice, check_scalar

__all__ = ["sample_surface", "FACE_PICKS"]

FACE_PICKS = ("cumsum", "choice")


def sample_surface(mesh, n: int, seed, *, pick: str = "cumsum") -> tuple[np.ndarray, np.ndarray]:
    """`n` area-uniform points on a triangle mesh, with the unit normals of their faces.

    Parameters
    ----------
    mesh : trimesh.Trimesh or efem_np.geometry.MeshSDF
        Anything with ``vertices`` (V, 3) and ``faces`` (F, 3).
    n : int
    seed : int or np.random.Generator
        A Generator is advanced by exactly ``3 n`` uniforms.
    pick : {"cumsum", "choice"}
        How a uniform picks a triangle: ``"cumsum"`` searches it in the cumulative areas (the
        solver's rejection stage); ``"choice"`` is ``Generator.choice`` with the area shares (the
        training data, the scenes and `check_mesh`). Both use the same uniforms for the same
        distribution, but round differently, so a uniform on the boundary between two triangles
        may pick a different one; each caller keeps the pick its stored results were made with.

    Returns
    -------
    points : (n, 3) float64
    normals : (n, 3) float64
        Zero for a sample on a degenerate face.
    """
    n = check_scalar(n, "n", kind=int, low=0)
    check_choice(pick, "pick", FACE_PICKS)
    rng = as_rng(seed)
    tri = np.asarray(mesh.vertices, dtype=np.float64)[np.asarray(mesh.faces)]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    double_area = np.linalg.norm(cross, axis=1)
    if pick == "choice":
        area = 0.5 * double_area
        total = area.sum()
        if not total > 0:
            raise ValueError("The parameter `mesh` must have triangles of non-zero area to sample its surface")
        face = rng.choice(len(tri), size=n, p=area / total)
    else:
        cum = np.cumsum(double_area)
        face = np.minimum(np.searchsorted(cum, rng.random(n) * cum[-1], side="right"), len(tri) - 1)
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1  # fold the unit square onto the triangle: uniform barycentrics
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    t = tri[face]
    points = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
    normals = cross[face] / np.maximum(double_area[face], 1e-300)[:, None]
    return points, normals
