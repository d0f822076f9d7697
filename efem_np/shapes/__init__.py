"""Procedural shape generators: watertight training shapes for the category priors.

The priors are trained on generated shapes only, so that the benchmark on real meshes measures
generalisation. Every generator draws all its parameters from ``np.random.default_rng(seed)`` (no
global state) and builds closed parts combined with exact booleans (manifold3d), so that

- the mesh is watertight, consistently wound outwards, with positive volume;
- it is in the frame of the evaluation meshes: metres, Z up, lowest point on z = 0 and the centre
  of its xy bounding box at the origin;
- the same seed gives identical vertex and face arrays, and different seeds different shapes.

Examples
--------
>>> from efem_np.shapes import generate, generate_many, CATEGORIES
>>> mesh = generate("mug", seed=3)                      # trimesh.Trimesh
>>> meshes = generate_many("chair", range(10))

Categories and their canonical orientation (the priors are trained with rotation augmentation, the
orientation here only makes the generated sets easy to look at):

- ``mug``: hollow body with wall, rim, optional foot; C, D, ear or ring handle along +x.
- ``bowl``: hollow, wide and shallow to deep, optional foot ring and rolled or flared rim.
- ``bottle``: closed body, shoulder, neck, optional cap; round, elliptic or rounded-rectangle.
- ``can``: closed cylinder with rims, beads, necked or recessed ends; tuna to tall.
- ``jar``: closed wide-mouth body with lid, or an open flower pot.
- ``chair``: four-leg (straight, tapered, splayed; rungs, apron), sled, swivel-star or pedestal
  base; square, trapezoid or round seat; solid, slatted or framed back, high or low, upright or
  reclined, flat or curved; with or without armrests; facing +y (the back on the −y side, as in
  the ShapeNet-derived evaluation chairs).
"""

from __future__ import annotations

import importlib

from ..families import CATEGORIES as _REGISTRY
from ..families import FAMILIES
from ._mesh import to_trimesh


def _generator(spec: str):
    module, _, function = spec.partition(":")
    return getattr(importlib.import_module(f".{module}", __name__), function)


_GENERATORS = {name: _generator(c.generator) for name, c in _REGISTRY.items()}

CATEGORIES = tuple(_GENERATORS)
"""Every category a generator exists for."""

KITCHEN = FAMILIES["kitchen"].categories
"""The authors' kitchen categories (``jar`` is available as an extra)."""


def _check_category(category):
    if not isinstance(category, str) or category not in _GENERATORS:
        raise ValueError(
            f"The parameter `category` must be one of {', '.join(repr(c) for c in CATEGORIES)}; got {category!r}"
        )
    return category


def _check_seed(seed):
    import numbers

    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
        raise ValueError(f"The parameter `seed` must be a non-negative integer; got {seed!r}")
    return int(seed)


def generate(category: str, seed: int):
    """Generate one random watertight shape of `category`.

    Parameters
    ----------
    category : str
        One of :data:`CATEGORIES`.
    seed : int
        Non-negative seed of ``np.random.default_rng``; the same seed gives the same mesh.

    Returns
    -------
    trimesh.Trimesh
        Watertight, outward-wound mesh in metres; Z up, min z = 0, xy bounding-box centre at 0.
    """
    import numpy as np

    gen = _GENERATORS[_check_category(category)]
    rng = np.random.default_rng(_check_seed(seed))
    return to_trimesh(gen(rng))


def generate_many(category: str, seeds):
    """Generate one shape per seed of `seeds` (an iterable of ints); returns a list of trimesh.Trimesh."""
    _check_category(category)
    return [generate(category, s) for s in seeds]


__all__ = ["CATEGORIES", "KITCHEN", "generate", "generate_many"]
