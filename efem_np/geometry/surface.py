"""Surface extraction: the zero level set of a signed distance function, as a triangle mesh.

`extract_surface` works coarse-to-fine: the full grid is evaluated only at the coarse level, and
each finer level re-evaluates only the points near the surface (a narrow band), interpolating the
rest. Marching cubes is scikit-image's.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

__all__ = ["extract_surface"]


def _upsample(values: np.ndarray) -> np.ndarray:
    """Trilinear ×2 refinement of a grid of (n+1)³ corner values to (2n+1)³."""
    n = values.shape[0] - 1
    out = np.empty((2 * n + 1,) * 3, dtype=values.dtype)
    out[::2, ::2, ::2] = values
    out[1::2, ::2, ::2] = 0.5 * (values[:-1] + values[1:])
    out[:, 1::2, ::2] = 0.5 * (out[:, :-2:2, ::2] + out[:, 2::2, ::2])
    out[:, :, 1::2] = 0.5 * (out[:, :, :-2:2] + out[:, :, 2::2])
    return out


def extract_surface(sdf: Callable[[np.ndarray], np.ndarray], center, half_size: float, *,
                    resolution: int = 128, coarse: int = 32, band: float = 2.0):
    """Zero level set of a signed distance function, coarse to fine.

    Parameters
    ----------
    sdf : callable
        ``sdf(points (M, 3) float32) -> (M,)``, negative inside. Values should be roughly metric
        distances in the grid's units (a true SDF, or a trained SDF network).
    center : (3,) array
        Centre of the cubic grid.
    half_size : float
        Half the side of the cube.
    resolution : int
        Cells per side of the final grid; must be `coarse` times a power of two.
    coarse : int
        Cells per side of the first, fully evaluated grid.
    band : float
        At each finer level, points whose interpolated |sdf| is below ``band`` times the previous
        level's cell diagonal are evaluated exactly; the others keep interpolated values. Only
        their sign matters to marching cubes, and an SDF cannot change sign within that distance.

    Returns
    -------
    vertices : (V, 3) float64, faces : (F, 3) int64
        Faces are oriented outward (towards increasing sdf). Both are empty when the grid holds no
        surface.
    evaluated : int
        How many points were evaluated (for benchmarks).
    """
    from skimage.measure import marching_cubes

    resolution, coarse = int(resolution), int(coarse)
    levels = resolution // coarse
    if coarse < 2 or resolution < coarse or resolution % coarse or levels & (levels - 1):
        raise ValueError(f"The parameter `resolution` must be `coarse` ({coarse}) times a power of two; "
                         f"got {resolution}")
    if not half_size > 0:
        raise ValueError(f"The parameter `half_size` must be > 0; got {half_size}")
    center = np.asarray(center, dtype=np.float64).reshape(3)

    def grid_points(n, mask=None):
        axis = np.linspace(-half_size, half_size, n + 1)
        if mask is None:
            g = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3)
        else:
            g = axis[np.argwhere(mask)]
        return (g + center).astype(np.float32)

    n = coarse
    values = np.asarray(sdf(grid_points(n)), dtype=np.float64).reshape((n + 1,) * 3)
    evaluated = values.size
    while n < resolution:
        cell = 2 * half_size / n
        values = _upsample(values)
        n *= 2
        near = np.abs(values) < band * cell * np.sqrt(3.0)
        if near.any():
            values[near] = np.asarray(sdf(grid_points(n, near)), dtype=np.float64)
            evaluated += int(near.sum())
    if not (values.min() < 0 < values.max()):
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), evaluated
    spacing = 2 * half_size / n
    # skimage's "descent" winds faces so that their normals point towards increasing values: out of
    # the object for an SDF (checked in tests/test_prior.py against the SDF gradient).
    verts, faces, _, _ = marching_cubes(values, level=0.0, spacing=(spacing,) * 3, gradient_direction="descent")
    verts = verts - half_size + center
    return verts, faces.astype(np.int64), evaluated
