"""`ShapePrior`: a trained category prior, ready for inference (encode, SDF, gradient, mesh).

    >>> prior = efem_np.load_prior("mug")             # a shipped prior, or a path to a .npz
    >>> latent = prior.encode(points)                   # (N, 3) or (B, N, 3) world points, N >= n_points
    >>> d, n = prior.sdf_and_grad(latent, queries)      # canonical-unit SDF and its gradient
    >>> mesh = prior.mesh(latent)                       # trimesh.Trimesh in world coordinates

SDF values are in the prior's canonical units (the object normalised to a unit box); multiply by
``latent.scale`` for metres. Gradients are with respect to the world query point.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ._resources import shipped_weights_dir
from .families import DEFAULT_FAMILY
from .geometry import extract_surface
from .nn import Decoder, Encoder, Latent
from .nn.weights import WeightFile, load_weights

__all__ = ["ShapePrior", "UnknownPriorError", "load_prior", "shipped_priors", "shipped_categories"]

# Half side of the mesh-extraction cube in canonical units: the training shapes fit in the unit
# box [-0.5, 0.5]³ of their canonical frame, but a latent carries the object's world rotation, so
# the box must hold any rotation of it (radius √3/2), plus a margin.
MESH_HALF_SIZE = 0.9


def shipped_priors() -> list[str]:
    """Names of the priors that ship with this installation (``weights/<name>.npz``)."""
    return sorted(p.stem for p in Path(shipped_weights_dir()).glob("*.npz"))


def shipped_categories() -> list[str]:
    """Every name `load_prior` takes without a path: the shipped priors, then the categories that
    only a shipped multi-category prior covers (``bowl`` from ``kitchen``)."""
    return shipped_priors() + sorted(_shipped_categories())


class UnknownPriorError(ValueError):
    """A prior asked for by name that is neither shipped nor a file; `name` and `known` say which."""

    def __init__(self, name: str, known):
        self.name, self.known = name, list(known)
        super().__init__(f"The parameter `name_or_path` must be {self.expected()}; got {name!r}")

    def expected(self) -> str:
        """What a prior name may be, as a phrase (callers that name their own argument reuse it)."""
        return (f"a shipped prior or category ({', '.join(self.known) or 'none are shipped yet'}) or a path to "
                f"a .npz weight file")


def load_prior(name_or_path=DEFAULT_FAMILY, *, dtype=np.float32, threads: int | None = None) -> "ShapePrior":
    """Load a shipped prior by name ("mug", "chair", "kitchen") or any weight file by path.

    A category name that only a shipped multi-category prior covers ("bowl", "bottle", "can")
    loads that prior restricted to the category: ``load_prior("bowl")`` is the kitchen prior
    with ``categories == ["bowl"]``, so a segmentation with it labels every instance "bowl".
    """
    path = Path(os.fspath(name_or_path))
    if path.suffix != ".npz" and not path.exists():
        shipped = Path(shipped_weights_dir()) / f"{path.name}.npz"
        if not shipped.exists():
            covering = _covering_prior(path.name)
            if covering is not None:
                return ShapePrior(load_weights(covering), dtype=dtype, threads=threads, category=path.name)
            raise UnknownPriorError(os.fspath(name_or_path), shipped_categories())
        path = shipped
    return ShapePrior(load_weights(path), dtype=dtype, threads=threads)


def _shipped_categories() -> dict:
    """Category → weight file, for the categories of shipped multi-category priors."""
    from .nn.weights import read_header

    out = {}
    for stem in shipped_priors():
        f = Path(shipped_weights_dir()) / f"{stem}.npz"
        try:
            cats = list(read_header(f)["categories"])
        except Exception:  # noqa: BLE001  a broken file is reported when it is loaded by name
            continue
        if len(cats) > 1:
            for c in cats:
                if c not in out and c not in shipped_priors():
                    out[c] = f
    return out


def _covering_prior(category: str):
    return _shipped_categories().get(category)


class ShapePrior:
    """A SIM(3)-equivariant shape prior.

    Parameters
    ----------
    weights : WeightFile
        From `efem_np.nn.weights.load_weights`.
    dtype : float32 (default) or float64
    threads : int, optional
        Threads for the network (default: the cores available).
    category : str, optional
        Restrict a multi-category prior to one of its categories (what `categories` reports and
        what segmentation labels its instances).
    """

    def __init__(self, weights: WeightFile, *, dtype=np.float32, threads: int | None = None,
                 category: str | None = None):
        own = list(weights.header["categories"])
        if category is not None and category not in own:
            raise ValueError(f"The parameter `category` must be one of the prior's categories ({', '.join(own)}); "
                             f"got {category!r}")
        self._category = category
        self.weights = weights
        self.config = weights.config
        self.encoder = Encoder(weights.params, weights.config, dtype=dtype, threads=threads)
        self.decoder = Decoder(weights.params, weights.config, dtype=dtype, threads=threads)

    @property
    def name(self) -> str:
        return Path(self.weights.path).stem

    @property
    def categories(self) -> list:
        if self._category is not None:
            return [self._category]
        return list(self.weights.header["categories"])

    @property
    def up_axis(self) -> str:
        return self.weights.header["up_axis"]

    @property
    def n_points(self) -> int:
        """N_O: the number of points the encoder was trained on (feed this many)."""
        return self.config.n_points

    @property
    def training_card(self) -> dict:
        return dict(self.weights.header.get("training_card", {}))

    def __repr__(self) -> str:
        return f"ShapePrior({self.name!r}, categories={self.categories}, n_points={self.n_points})"

    # -- network ----------------------------------------------------------------------------------
    def encode(self, points, *, seed=0) -> Latent:
        """Latent Θ of one cloud (N, 3) or a batch of clouds (B, N, 3), in world coordinates.

        The encoder's kNN graphs only mean what they meant in training at the density it was
        trained on, ``n_points`` points per object. A larger cloud (a fused scan of 20k points,
        say) is therefore first reduced to ``n_points`` points drawn uniformly without
        replacement, as the solver's M-step also feeds ``n_points``; feeding all N points would
        build the graphs on a density the network never saw and give a wrong shape.

        Parameters
        ----------
        points : (N, 3) or (B, N, 3) array_like, or an Open3D point cloud
            N ≥ ``n_points``. One subset of indices is drawn for the whole batch.
        seed : int or np.random.Generator
            Randomness of that subset (only used when N > ``n_points``).
        """
        from ._validate import as_points, as_rng

        arr = np.asarray(points) if not hasattr(points, "points") else points
        if isinstance(arr, np.ndarray) and arr.ndim == 3:
            if arr.shape[-1] != 3 or arr.dtype.kind not in "iuf":
                raise ValueError(f"The parameter `points` must be (N, 3) or (B, N, 3) numbers; got shape "
                                 f"{arr.shape} of {arr.dtype}")
            clouds = arr
        else:
            clouds = as_points(points, "points", dtype=np.float64, min_points=1)[None]
        n, need = clouds.shape[1], self.n_points
        if n < need:
            raise ValueError(f"The parameter `points` must hold at least {need} points per cloud (`n_points`, the "
                             f"cloud size this prior's encoder was trained on); got {n}. For a sparser object, "
                             f"draw {need} points with replacement (points[rng.integers(0, {n}, {need})]), as "
                             f"the solver's M-step does")
        if n > need:
            keep = np.sort(as_rng(seed).choice(n, size=need, replace=False))
            clouds = clouds[:, keep]
        return self.encoder(clouds)

    def _queries(self, latent: Latent, x):
        x = np.asarray(x)
        if x.ndim == 2 and len(latent) == 1:
            return x[None], True
        return x, False

    def sdf(self, latent: Latent, x) -> np.ndarray:
        """SDF (canonical units, negative inside) at world points x: (M, 3) for one latent, else (B, M, 3)."""
        q, single = self._queries(latent, x)
        out = self.decoder.sdf(latent, q)
        return out[0] if single else out

    def sdf_and_grad(self, latent: Latent, x):
        """SDF and ∂sdf/∂x at world points; same layouts as `sdf`, gradient (..., 3)."""
        q, single = self._queries(latent, x)
        d, g = self.decoder.sdf_and_grad(latent, q)
        return (d[0], g[0]) if single else (d, g)

    # -- meshes -----------------------------------------------------------------------------------
    def mesh(self, latent: Latent, *, resolution: int = 128, coarse: int = 32):
        """Surface of each latent as a `trimesh.Trimesh` in world coordinates.

        Coarse-to-fine marching cubes (`efem_np.geometry.extract_surface`) over a cube of half side
        0.9 canonical units around the centre. Faces point outward. Returns one mesh for a
        one-item latent, else a list; a latent with no surface gives an empty mesh.
        """
        import trimesh

        meshes = []
        for i in range(len(latent)):
            one = latent[i]
            center = np.asarray(one.center[0], dtype=np.float64)
            scale = float(one.scale[0])
            verts, faces, _ = extract_surface(lambda p: self.decoder.sdf(one, p[None])[0] * scale, center,
                                              MESH_HALF_SIZE * scale, resolution=resolution, coarse=coarse)
            meshes.append(trimesh.Trimesh(verts, faces, process=False))
        return meshes[0] if len(meshes) == 1 else meshes
