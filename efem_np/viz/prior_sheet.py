"""Contact sheets of a prior's reconstructions of shapes."""

from __future__ import annotations

import math
import os

import numpy as np

from ..evaluation.metrics import chamfer_l1
from ..families import DEFAULT_FAMILY
from ._camera import frame, parse_view, view_basis
from ._draw import draw_mesh
from ._figure import check_path, new_figure, save_if_asked

__all__ = ["plot_prior_sheet"]


def plot_prior_sheet(prior=DEFAULT_FAMILY, shapes=None, *, n: int = 8, category: str | None = None, seed: int = 3_000_000,
                     ncols: int = 4, resolution: int = 64, n_points: int | None = None, n_views: int | None = None,
                     show_truth: bool = False, names=None, view="oblique", path=None, title: str | None = None,
                     figsize=None, dpi: int = 100):
    """A contact sheet of a prior's reconstructions: each shape's input points over its reconstructed mesh.

    Each panel encodes ``n_points`` points of a shape (`ShapePrior.encode`): sampled uniformly on
    its surface, or from `n_views` virtual depth views as a scene would show it. It extracts the
    reconstruction (`ShapePrior.mesh`) and labels it with the Chamfer-L1 distance between the
    reconstruction and the shape (mean of both directions, 5,000 surface samples each, % of the
    shape's bounding-box diagonal). With `show_truth`, the true mesh and the input are drawn in a
    panel of their own to the left of each reconstruction.

    Parameters
    ----------
    prior : str, path or ShapePrior
        A shipped prior name, a weight file, or a loaded prior.
    shapes : sequence of trimesh.Trimesh or (M, 3) arrays, optional
        The shapes (metres). Arrays are point clouds: encoded as they are, no Chamfer distance.
        Default: `n` procedural shapes of `category` (`efem_np.shapes.generate`) with seeds from
        `seed` (3,000,000 and up are held out of every prior's training and validation).
    n : int
        Number of procedural shapes.
    category : str, optional
        Procedural category; default the prior's categories in turn.
    seed : int
        First procedural seed.
    ncols : int
    resolution : {16, 32, 64, 128, 256}
        Marching-cubes resolution of the reconstructions, refined from 32³ (16³ for 16) near the
        surface only, so the cost grows with the surface's cells; the solver uses 128.
    n_points : int, optional
        Points fed to the encoder; default the prior's N_O.
    n_views : int, optional
        Take the input from this many virtual depth views of each mesh
        (`efem_np.geometry.render_depth_views`, seeded), fused and resampled to `n_points`:
        the partial input of ``tools/eval_prior.py``. Default: uniform surface samples.
    show_truth : bool
        Draw each true mesh (grey) with the input beside its reconstruction (meshes only).
    names : sequence of str, optional
        Panel labels of `shapes` (default ``shape 0``, ``shape 1``, …).
    view : str or (azimuth, elevation)
    path : str or path-like, optional
        Also write the figure to this PNG.
    title : str, optional
    figsize : (float, float), optional
    dpi : int

    Returns
    -------
    matplotlib.figure.Figure
    """
    import trimesh

    from .._validate import check_scalar
    from ..prior import ShapePrior, load_prior

    check_path(path)
    check_scalar(n, "n", kind=int, low=1, high=200)
    check_scalar(ncols, "ncols", kind=int, low=1)
    if resolution not in (16, 32, 64, 128, 256) or isinstance(resolution, bool):
        raise ValueError(f"The parameter `resolution` must be 16, 32, 64, 128 or 256; got {resolution!r}")
    check_scalar(seed, "seed", kind=int, low=0)
    if isinstance(prior, ShapePrior):
        pr = prior
    elif isinstance(prior, (str, os.PathLike)):
        pr = load_prior(prior)
    else:
        raise TypeError(f"The parameter `prior` must be a prior name, a weight-file path or a ShapePrior; got "
                        f"{type(prior).__name__}")
    n_in = pr.n_points if n_points is None else check_scalar(n_points, "n_points", kind=int,
                                                             low=pr.config.min_input_points())
    if n_views is not None:
        check_scalar(n_views, "n_views", kind=int, low=1, high=64)
    if not isinstance(show_truth, (bool, np.bool_)):
        raise TypeError(f"The parameter `show_truth` must be a bool; got {type(show_truth).__name__}")
    name, (az, el) = parse_view(view)
    basis = view_basis(az, el)
    items = []
    if shapes is None:
        from ..shapes import CATEGORIES, generate

        cats = [category] if category is not None else [c for c in pr.categories if c in CATEGORIES] or [DEFAULT_FAMILY]
        if category is not None and category not in CATEGORIES:
            raise ValueError(f"The parameter `category` must be one of {', '.join(map(repr, CATEGORIES))}; got "
                             f"{category!r}")
        for i in range(n):
            cat = cats[i % len(cats)]
            items.append((f"{cat} seed {seed + i}", generate(cat, seed + i)))
    else:
        shapes = list(shapes)
        if names is not None:
            names = [str(x) for x in names]
            if len(names) != len(shapes):
                raise ValueError(f"The parameter `names` must hold one label per shape ({len(shapes)}); got {len(names)}")
        for i, s in enumerate(shapes):
            if isinstance(s, trimesh.Trimesh):
                items.append((names[i] if names else f"shape {i}", s))
            else:
                a = np.asarray(s, np.float64)
                if a.ndim != 2 or a.shape[1] != 3 or len(a) < pr.config.min_input_points():
                    raise ValueError(f"The parameter `shapes` must hold trimesh meshes or (M, 3) point arrays with M >= "
                                     f"{pr.config.min_input_points()}; item {i} has shape {a.shape}")
                items.append((names[i] if names else f"points {i}", a))
        if not items:
            raise ValueError("The parameter `shapes` must hold at least one shape")
    if (n_views is not None or show_truth) and not any(isinstance(s, trimesh.Trimesh) for _, s in items):
        raise ValueError("The parameters `n_views` and `show_truth` need meshes in `shapes`, not only point clouds")
    rng = np.random.default_rng(0)
    per_shape = 2 if show_truth else 1
    k = len(items) * per_shape
    ncols = max(per_shape, min(ncols, k) // per_shape * per_shape)   # a truth panel stays beside its reconstruction
    nrows = math.ceil(k / ncols)
    fig = new_figure(figsize or (3.0 * ncols, 3.2 * nrows), dpi)
    right, up, _ = basis
    for i, (label, shape) in enumerate(items):
        is_mesh = isinstance(shape, trimesh.Trimesh)
        if is_mesh and n_views is not None:
            from ..geometry.camera import render_depth_views

            seen = np.concatenate(render_depth_views(shape, n_views, seed=rng))
            pts = seen[rng.integers(0, len(seen), n_in)]
        elif is_mesh:
            pts = np.asarray(trimesh.sample.sample_surface(shape, n_in, seed=rng)[0], np.float64)
        else:
            pts = shape[rng.choice(len(shape), n_in, replace=len(shape) < n_in)]
        latent = pr.encode(pts)
        recon = pr.mesh(latent, resolution=resolution, coarse=min(32, resolution))
        text = label
        if isinstance(shape, trimesh.Trimesh) and len(recon.faces):
            truth = np.asarray(trimesh.sample.sample_surface(shape, 5000, seed=rng)[0])
            got = np.asarray(trimesh.sample.sample_surface(recon, 5000, seed=rng)[0])
            percent = 100.0 * chamfer_l1(truth, got) / float(np.linalg.norm(shape.extents))
            text += f"\nChamfer-L1 {percent:.2f} %"
        elif not len(recon.faces):
            text += "\nno surface"
        extent_pts = np.concatenate([pts, np.asarray(recon.vertices).reshape(-1, 3)])
        if show_truth:
            ax = fig.add_subplot(nrows, ncols, per_shape * i + 1)
            if is_mesh:
                extent_pts = np.concatenate([extent_pts, np.asarray(shape.vertices)])
                frame(ax, extent_pts, basis)
                draw_mesh(ax, shape, basis, (0.75, 0.75, 0.75), alpha=1.0, zorder=2)
            else:
                frame(ax, extent_pts, basis)
            ax.scatter(pts @ right, pts @ up, s=2.0, c="tab:red", linewidths=0, alpha=0.8, zorder=3)
            ax.set_title(f"{label}\ntruth and input", fontsize=7)
        ax = fig.add_subplot(nrows, ncols, per_shape * i + per_shape)
        frame(ax, extent_pts, basis)
        draw_mesh(ax, recon, basis, (0.55, 0.7, 0.9), alpha=1.0, zorder=2, edges=True)
        ax.scatter(pts @ right, pts @ up, s=2.0, c="tab:red", linewidths=0, alpha=0.8, zorder=3)
        ax.set_title(text, fontsize=7)
    source = f"{n_views} depth views" if n_views is not None else "the surface"
    parts = "truth (grey), " if show_truth else ""
    fig.suptitle(title or f"prior {pr.name!r}: {parts}reconstructions (blue) of {n_in} input points (red) from "
                          f"{source}, {name} view", fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 0.96))     # room for the suptitle
    return save_if_asked(fig, path)
