"""`segment`: every instance of the requested categories in a scene point cloud.

    >>> seg = efem_np.segment("scene.npz", priors=("mug",), seed=0)
    >>> seg.labels                  # (N,) int32 in input order, -1 = background
    >>> seg.masks, seg.scores       # (K, N) bool, (K,) confidences
    >>> seg.meshes[0]               # trimesh.Trimesh in world coordinates
    >>> seg.save("result.npz")      # the result-file contract

Input handling, decided once here:

- **Non-finite rows** (NaN or inf in a point or its normal) are dropped with a `UserWarning`
  naming their count; they get label −1 and are False in every mask, so the outputs keep the input
  length and order. The scene is never refused for them (depth sensors emit NaN for missing
  returns).
- **Too few points**: a cloud with fewer finite points than the smallest instance the presets
  accept (the largest ``min_proposal_size`` of the priors' presets) raises ValueError: it cannot
  hold an object.
- **Normals**: given normals are normalised; zero-length ones, or all of them when none are
  given, are estimated with Open3D — ``estimate_normals`` with a hybrid search (radius 5 × the
  median nearest-neighbour spacing, at most 30 neighbours), then oriented towards a viewpoint far
  above the scene's centroid (along ``up_axis``), as for a camera looking down at a table: the
  sides of objects face every way, so many estimated normals come out flipped (the README says how
  many), and Open3D's tangent-plane propagation is slower without doing better. Give normals when
  you have them; `Segmentation.notes` says when they were estimated.
- **Units**: coordinates are metres (`units` converts cm and mm in, and the result's lengths back
  out). A scene too sparse for the priors' largest objects to span a few point spacings, or
  smaller than their smallest object, is refused with the unit it looks like.
- **Order**: the solver works on the points sorted lexicographically by (point, normal), and maps
  its results back, so permuting the input permutes the labels and masks and changes nothing else.
- Inputs are never modified.
"""

from __future__ import annotations

import logging
import os
import time
import warnings
from pathlib import Path

import numpy as np

from .families import DEFAULT_FAMILY
from .geometry.pointcloud import NORMALS_METHOD, downsample, estimate_normals, point_spacing, surface_density

__all__ = ["Segmentation", "segment"]

log = logging.getLogger(__name__)

_UP = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}


class Segmentation:
    """The instances found in one scene, most confident first.

    Attributes
    ----------
    labels : (N,) int32
        Instance of each input point (the most confident instance whose mask holds it), −1 for
        background, in input order.
    masks : (K, N) bool
        Instance masks (they may overlap; AP is computed on these).
    scores : (K,) float32
        Confidence C = S1 · min(S2, δ_C) / δ_C, decreasing.
    categories : (K,) str
        The category of each instance: its prior's category; for a multi-category prior
        (kitchen), the category of the training shape its pose was retrieved from.
    rotations : (K, 3, 3), translations : (K, 3), scales : (K,)
        Canonical → world similarity: ``x_world = scale · R · x_canonical + t``.
    bbox_extents : (K, 3)
        Full side lengths (m) of the instance's reconstructed surface along its canonical axes.
    stationarity, coverage : (K,) float32
        The two factors of the confidence (S1, S2).
    points : (N, 3) float32
        The input points, NaN in the rows that were dropped as non-finite.
    timings : dict of str → seconds
        Time per solver stage (and ``prepare``: validation and normals; ``total``).
    active_counts : list of (step, [active proposals per prior])
    step_profile : list of dict
        The decoder's work and the seconds of every E-step (`efem_np.solver.solve.SolverResult`).
    notes : list of str
        What `segment` assumed or changed about the input, one sentence each (normals estimated,
        scene downsampled); the command line prints them on stderr.
    """

    def __init__(self, *, labels, masks, scores, categories, rotations, translations, scales, bbox_extents,
                 stationarity=None, coverage=None, points=None, meshes=None, timings=None, active_counts=None,
                 step_profile=None, notes=None):
        k = len(scores)
        self.labels = np.asarray(labels, dtype=np.int32)
        self.masks = np.asarray(masks, dtype=bool).reshape(k, len(self.labels))
        self.scores = np.asarray(scores, dtype=np.float32)
        self.categories = np.asarray(categories, dtype=str).reshape(k)
        self.rotations = np.asarray(rotations, dtype=np.float64).reshape(k, 3, 3)
        self.translations = np.asarray(translations, dtype=np.float64).reshape(k, 3)
        self.scales = np.asarray(scales, dtype=np.float64).reshape(k)
        self.bbox_extents = np.asarray(bbox_extents, dtype=np.float64).reshape(k, 3)
        self.stationarity = np.zeros(k, np.float32) if stationarity is None else np.asarray(stationarity, np.float32)
        self.coverage = np.zeros(k, np.float32) if coverage is None else np.asarray(coverage, np.float32)
        self.points = None if points is None else np.asarray(points, dtype=np.float32)
        self._meshes = meshes
        self.timings = dict(timings or {})
        self.active_counts = list(active_counts or [])
        self.step_profile = list(step_profile or [])
        self.notes = list(notes or [])

    def __len__(self) -> int:
        return len(self.scores)

    def __repr__(self) -> str:
        cats = ", ".join(f"{c}:{s:.2f}" for c, s in zip(self.categories, self.scores))
        return f"Segmentation({len(self)} instances in {len(self.labels)} points: [{cats}])"

    @property
    def poses(self) -> np.ndarray:
        """(K, 4, 4) canonical → world matrices (rotation and translation; scale in `scales`)."""
        out = np.tile(np.eye(4), (len(self), 1, 1))
        out[:, :3, :3] = self.rotations
        out[:, :3, 3] = self.translations
        return out

    @property
    def meshes(self) -> list:
        """Reconstructed surfaces (trimesh, world frame), one per instance.

        They are the meshes the rejection stage extracted (needed for coverage anyway), kept with
        the result, or, when that stage used a coarser grid (``reject_mesh_resolution``), extracted
        at ``mesh_resolution`` on first access. A `Segmentation` built from a result file has none
        (empty list) unless the meshes were given.
        """
        if callable(self._meshes):
            self._meshes = self._meshes()
        return list(self._meshes or [])

    def to_open3d(self):
        """An `open3d.geometry.PointCloud` of the finite input points, coloured by instance.

        Background points are grey; instance k gets the k-th colour of matplotlib's tab20 cycle.
        """
        import open3d as o3d

        if self.points is None:
            raise ValueError("this Segmentation holds no points (it was read from a result file)")
        finite = np.isfinite(self.points).all(axis=1)
        palette = np.array(INSTANCE_COLOURS, dtype=np.float64) / 255.0
        colours = np.full((len(self.points), 3), 0.6)
        fg = self.labels >= 0
        colours[fg] = palette[self.labels[fg] % len(palette)]
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(self.points[finite].astype(np.float64)))
        pcd.colors = o3d.utility.Vector3dVector(colours[finite])
        return pcd

    def to_trimesh(self):
        """A `trimesh.Scene` of the reconstructed instances, each placed by its pose.

        Node ``instance_<k:03d>_<category>`` holds instance k's surface in its canonical frame and
        the canonical → world similarity (``scale · R`` and ``t``) as its transform, so
        ``scene.dump()`` gives the world-frame surfaces and ``scene.graph[node][0]`` the pose.
        Each geometry's ``metadata`` holds its ``score``, ``category`` and ``instance`` index.
        """
        import trimesh

        meshes = self.meshes
        if len(self) and not meshes:
            raise ValueError("this Segmentation holds no meshes (a result file stores none); segment the scene "
                             "again, or read the meshes written with --mesh-dir")
        scene = trimesh.Scene()
        for k, mesh in enumerate(meshes):
            if not self.scales[k] > 0:
                raise ValueError(f"instance {k} has scale {self.scales[k]}; its pose cannot place a mesh")
            transform = np.eye(4)
            transform[:3, :3] = self.scales[k] * self.rotations[k]
            transform[:3, 3] = self.translations[k]
            canonical = mesh.copy()
            canonical.apply_transform(np.linalg.inv(transform))
            canonical.metadata.update(score=float(self.scores[k]), category=str(self.categories[k]), instance=k)
            name = f"instance_{k:03d}_{self.categories[k]}"
            scene.add_geometry(canonical, node_name=name, geom_name=name, transform=transform)
        return scene

    def save(self, path, *, mesh_dir=None) -> None:
        """Write the result file (``efem_np.io.write_result``); with `mesh_dir`, also one PLY per instance.

        `Segmentation.load` reads both back."""
        from .io import write_result

        write_result(path, labels=self.labels, masks=self.masks, scores=self.scores, categories=self.categories,
                     rotations=self.rotations, translations=self.translations, scales=self.scales,
                     bbox_extents=self.bbox_extents,
                     **{key: getattr(self, attr) for attr, key in _SCORE_KEYS})
        if mesh_dir is not None:
            self.save_meshes(mesh_dir, stem=Path(os.fspath(path)).stem)

    @classmethod
    def load(cls, path, *, mesh_dir=None) -> "Segmentation":
        """Read a result file: what `save` writes (also ``efem-np segment`` and ``efem-np baseline``).

        Parameters
        ----------
        path : str or path-like
            The result file (.npz, the result-file contract, checked by `efem_np.io.read_result`).
        mesh_dir : str or path-like, optional
            The folder `save` wrote the meshes to (``--mesh-dir``): its
            ``<stem>_<k:03d>_<category>.ply`` files become `meshes` (their vertices rounded to
            float32, as PLY stores them). Default: no meshes.

        Returns
        -------
        Segmentation
            The file's fields; ``stationarity`` and ``coverage`` from ``score_stationary`` and
            ``score_coverage`` where the file holds them, else zeros (the baseline's files). It
            holds no points (a result file stores none) and no timings.

        Raises
        ------
        FileNotFoundError
            If the file, or with `mesh_dir` one of its meshes, does not exist.
        ValueError
            If it is not a readable .npz or breaks the contract; the message names the file and
            the field.
        """
        from .io import read_result

        fields = read_result(path)
        where = f"result file {str(Path(os.fspath(path)))!r}"
        k = len(fields["scores"])
        factors = {}
        for attr, key in _SCORE_KEYS:
            if key in fields:
                a = np.asarray(fields[key])
                if a.shape != (k,) or a.dtype.kind not in "fiu":
                    raise ValueError(f"{where}: `{key}` must be ({k},) numbers, one per instance; got shape "
                                     f"{a.shape} of {a.dtype}")
                factors[attr] = a
        meshes = None
        if mesh_dir is not None:
            import trimesh

            folder, stem = Path(os.fspath(mesh_dir)), Path(os.fspath(path)).stem
            meshes = []
            for i, category in enumerate(fields["categories"]):
                target = _mesh_file(folder, stem, i, category)
                if not target.is_file():
                    raise FileNotFoundError(f"{where}: instance {i} has no mesh {str(target)!r} (written by "
                                            f"save(..., mesh_dir=) or --mesh-dir)")
                meshes.append(trimesh.load(target, file_type="ply", force="mesh", process=False))
        return cls(labels=fields["labels"], masks=fields["masks"], scores=fields["scores"],
                   categories=fields["categories"], rotations=fields["rotations"],
                   translations=fields["translations"], scales=fields["scales"],
                   bbox_extents=fields["bbox_extents"], meshes=meshes, **factors)

    def save_scannet(self, folder, scene_id: str, *, mesh_dir=None) -> Path:
        """Write the instances in the ScanNet instance benchmark's layout (`efem_np.scannet.write_submission`):
        ``folder/<scene_id>.txt`` and one mask file per instance in ``folder/pred_mask/``. Returns
        the summary file's path. With `mesh_dir`, also one PLY per instance, named after `scene_id`."""
        from .scannet import write_submission

        summary = write_submission(folder, scene_id, self.masks, self.scores, self.categories)
        if mesh_dir is not None:
            self.save_meshes(mesh_dir, stem=scene_id)
        return summary

    def save_meshes(self, folder, *, stem: str = "instance") -> list[Path]:
        """Write ``<stem>_<k:03d>_<category>.ply`` per instance into `folder` (created if needed)."""
        from .io import atomic_write

        folder = Path(os.fspath(folder))
        folder.mkdir(parents=True, exist_ok=True)
        written = []
        for k, mesh in enumerate(self.meshes):
            target = _mesh_file(folder, stem, k, self.categories[k])
            with atomic_write(target) as f:
                mesh.export(f, file_type="ply")
            written.append(target)
        return written


# The scores a result file stores besides the confidence: (attribute, file key).
_SCORE_KEYS = (("stationarity", "score_stationary"), ("coverage", "score_coverage"))


def _mesh_file(folder: Path, stem: str, k: int, category: str) -> Path:
    """Where `Segmentation.save_meshes` writes instance `k`'s mesh and `Segmentation.load` finds it."""
    return folder / f"{stem}_{k:03d}_{category}.ply"


# matplotlib's tab20 (without its greys), for instance colours
INSTANCE_COLOURS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
                    (140, 86, 75), (227, 119, 194), (188, 189, 34), (23, 190, 207), (174, 199, 232),
                    (255, 187, 120), (152, 223, 138), (255, 152, 150), (197, 176, 213), (196, 156, 148),
                    (247, 182, 210), (219, 219, 141), (158, 218, 229)]


# -- inputs ------------------------------------------------------------------------------------------

def load_priors(priors):
    """The priors `segment` was given, loaded, and the category name each labels its instances with."""
    from .prior import ShapePrior, UnknownPriorError, load_prior

    if isinstance(priors, (str, os.PathLike, ShapePrior)):
        priors = (priors,)
    try:
        items = list(priors)
    except TypeError:
        raise TypeError(f"The parameter `priors` must be a prior name, a path, a ShapePrior or a sequence of "
                        f"them; got {type(priors).__name__}") from None
    if not items:
        raise ValueError("The parameter `priors` must name at least one prior; got an empty sequence")
    loaded, names = [], []
    for item in items:
        if isinstance(item, ShapePrior):
            prior = item
        elif isinstance(item, (str, os.PathLike)):
            try:
                prior = load_prior(item)
            except UnknownPriorError as exc:
                raise ValueError(f"The parameter `priors` names an unknown prior {exc.name!r}: "
                                 + exc.expected()) from None
        else:
            raise TypeError(f"The parameter `priors` must hold prior names, paths or ShapePrior objects; got "
                            f"{type(item).__name__}")
        loaded.append(prior)
        cats = prior.categories
        names.append(cats[0] if len(cats) == 1 else prior.name)
    if len(set(names)) != len(names):
        raise ValueError(f"The parameter `priors` must not repeat a category; got {names}")
    return loaded, names


def _output_meshes(result, rank, priors, configs):
    """The rejection stage's meshes, or a function that extracts them at the output grid when
    the rejection stage used a coarser one (`SolverConfig.reject_mesh_resolution`)."""
    order = [int(i) for i in rank]
    if all(configs[result.prior_index[i]].reject_resolution == configs[result.prior_index[i]].mesh_resolution
           for i in order):
        return [result.meshes[i] for i in order]

    def extract():
        out = []
        for i in order:
            cfg = configs[result.prior_index[i]]
            if cfg.reject_resolution == cfg.mesh_resolution:
                out.append(result.meshes[i])
            else:
                out.append(priors[result.prior_index[i]].mesh(result.latents[i], resolution=cfg.mesh_resolution,
                                                             coarse=cfg.mesh_coarse))
        return out

    return extract


def _instance_category(prior, name: str, matched: str) -> str:
    """A single-category prior's name; for a multi-category prior (kitchen), the category of the
    training shape that posed the instance (codebook names are ``<category>-<seed>``), else the
    prior's name."""
    cats = prior.categories
    if len(cats) == 1:
        return name
    head = matched.rsplit("-", 1)[0] if "-" in matched else ""
    return head if head in cats else name


def solver_configs(preset, priors, names):
    """One SolverConfig per prior (see `segment`)."""
    from collections.abc import Mapping

    from .solver.config import SolverConfig, load_preset, preset_names

    shipped = set(preset_names())

    def default_for(prior, name):
        for candidate in (name, prior.name):
            if candidate in shipped:
                return candidate
        return DEFAULT_FAMILY

    defaults = [default_for(p, n) for p, n in zip(priors, names)]
    if isinstance(preset, Mapping) and preset and all(k in names for k in preset):
        return [load_preset(preset.get(n), default=d) for n, d in zip(names, defaults)]
    if preset is None or isinstance(preset, Mapping):
        return [load_preset(preset, default=d) for d in defaults]
    if isinstance(preset, (str, os.PathLike, SolverConfig)):
        cfg = load_preset(preset)
        return [cfg] * len(priors)
    raise TypeError(f"The parameter `preset` must be None, a preset name, a path, a mapping or a SolverConfig; "
                    f"got {type(preset).__name__}")


#: Metres per unit of the input, for `segment`'s `units`.
UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}

# An object must span this many point spacings at the very least to hold the few hundred points
# (`min_proposal_size`) a proposal needs; a scene much sparser than that, relative to the
# priors' largest objects, is in other units than metres.
_MIN_SPANS_PER_OBJECT = 8.0
_TYPICAL_SPACING = 0.005  # m


def solved_configs(configs, solve_points, n_points: int) -> tuple[list, str]:
    """The configs as `solve` gets them for `solve_points` (metres), drawn from `n_points`.

    The size rule counts points, and a count stands for a surface area only at one density:
    - a config with ``min_size_density`` lowers ``min_proposal_size`` by the solved cloud's
      surface density over it (at least 1 point) where the cloud is sparser, so the minimum
      covers the same area; downsampling is thereby accounted for;
    - any other keeps the input's density: its minimum is scaled by ``len(solve_points) /
      n_points`` (1 unless `max_points` downsampled the scene).

    Returns the configs (new objects where changed) and a note for `Segmentation.notes` on the
    density rule ("" when it changed nothing).
    """
    ratio = len(solve_points) / n_points
    density = surface_density(solve_points) if any(c.min_size_density > 0 for c in configs) else 0.0
    out, lowered = [], []
    for c in configs:
        if c.min_size_density > 0:
            if 0 < density < c.min_size_density:
                size = max(1, int(round(c.min_proposal_size * density / c.min_size_density)))
                lowered.append(f"{c.min_proposal_size} to {size}")
                c = c.replace(min_proposal_size=size)
        elif ratio != 1:
            c = c.replace(min_proposal_size=max(1, int(round(c.min_proposal_size * ratio))))
        out.append(c)
    if not lowered:
        return out, ""
    return out, (f"min_proposal_size lowered ({', '.join(lowered)} points) for the scene's surface density, "
                 f"{density:.0f} points/m², below the preset's min_size_density")


def check_scene_scale(spacing: float, extent: float, configs, names, units: str = "m") -> None:
    """Raise ValueError when a scene, read in metres, cannot hold an object of any of the priors.

    `spacing` is the median nearest-neighbour distance and `extent` the largest side of the
    bounding box, both already in metres. The priors' size ranges are the presets' scale
    checks (``scale_radial``, ``scale_height``). A millimetre scene read as metres is 1000x too
    sparse and too large: the error says which unit it looks like.
    """
    largest = max(2.0 * max(c.scale_radial[1], c.scale_height[1]) for c in configs)
    smallest = min(2.0 * max(c.scale_radial[0], c.scale_height[0]) for c in configs)
    what = ", ".join(f"{n} {2 * c.scale_radial[0]:.3g}-{2 * c.scale_radial[1]:.3g} m across"
                     for n, c in zip(names, configs))
    if spacing > largest / _MIN_SPANS_PER_OBJECT:
        # Of the units under which the scene could hold objects, the one giving the spacing
        # nearest to a depth sensor's few millimetres.
        as_unit = {u: spacing * UNITS[u] / UNITS[units] for u in UNITS if u != units}
        guess = sorted((u for u, d in as_unit.items() if 0 < d <= largest / _MIN_SPANS_PER_OBJECT),
                       key=lambda u: abs(np.log(as_unit[u] / _TYPICAL_SPACING)))
        hint = (f"it looks like {_UNIT_NAMES[guess[0]]}: pass units='{guess[0]}' (--units {guess[0]})"
                if guess else "give it in metres")
        raise ValueError(f"The parameter `points` must be in {_UNIT_NAMES[units]}; its median point spacing is "
                         f"{spacing / UNITS[units]:.3g} {units} and its extent {extent / UNITS[units]:.3g} {units}, "
                         f"too sparse for the priors' objects ({what}) to hold a few hundred points each: {hint}")
    if 0 < extent < smallest / 2:
        raise ValueError(f"The parameter `points` must be in {_UNIT_NAMES[units]}; the whole scene is "
                         f"{extent / UNITS[units]:.3g} {units} across, smaller than the priors' smallest objects "
                         f"({what}): check its units")


_UNIT_NAMES = {"m": "metres", "cm": "centimetres", "mm": "millimetres"}


def _rescaled_meshes(meshes, factor: float):
    """`meshes` (a list, or a function returning one) with every vertex times `factor`."""
    def rescale():
        got = meshes() if callable(meshes) else meshes
        return [m.copy().apply_scale(factor) for m in got]

    return rescale


#: Scenes with more points are solved on a voxel-downsampled copy (see `segment`).
DEFAULT_MAX_POINTS = 200_000


def segment(points, normals=None, *, priors=(DEFAULT_FAMILY,), preset=None, seed=0, progress: bool = False,
            up_axis: str = "z", max_points: int | None = DEFAULT_MAX_POINTS, callback=None,
            units: str = "m") -> Segmentation:
    """Find every instance of the prior categories in a scene (EFEM, docs/method.md §3).

    Parameters
    ----------
    points : (N, 3) or (N, 6) array_like, Open3D point cloud, or path
        Scene points in metres (with normals as columns 3–6 or in the point cloud), or a file:
        a scene .npz (``points`` and optional ``normals``), .npy, or .ply/.pcd/.xyz read by Open3D.
    normals : (N, 3) array_like, optional
        Outward (towards the sensor) normals. Estimated with Open3D when absent (see the module
        docstring).
    priors : sequence of str, path or ShapePrior
        Shipped prior names (``efem_np.shipped_priors()``), weight files, or loaded priors. Several
        priors solve jointly in phase 2.
    preset : None, str, path, mapping or SolverConfig
        None: each prior's own preset (the preset named like its category, else ``mug``). A name
        or path: that preset for every prior. A mapping of settings: overrides on top of each
        prior's preset (``{"init_count": [200]}``); a mapping from category names to any of the
        above: per prior. Unknown settings raise ValueError naming them.
    seed : int, np.random.Generator or None
        Randomness of the proposals and samples. The same inputs and seed give identical results
        on any thread count (``EFEM_NP_THREADS``).
    progress : bool
        A tqdm bar on stderr.
    up_axis : {'z', 'y', 'x'}
        The scene's up axis (cylinder crops, orientation checks, normal orientation).
    max_points : int or None
        A scene with more finite points is solved on an Open3D voxel downsampling of it with
        the smallest voxel that leaves at most this many points, and every input point then
        takes the masks of its nearest solved point. The solver's cost grows with the points
        in each proposal's neighbourhood, so this bounds time and memory on dense scans (a
        1M-point scan); a scene below it is solved as it is.
        ``min_proposal_size`` is scaled by the downsampling ratio. None: never downsample.
        A preset with ``min_size_density`` instead lowers ``min_proposal_size`` wherever the
        solved cloud is sparser than that density (`solved_configs`).
    callback : callable, optional
        Watches the EM solve (`efem_np.solver.solve.solve`): called with each event (initial
        proposals, E-steps, removals, rejections, acceptance) and the live proposal pools, in the
        solver's point order, which is the lexicographic order of the finite input points (and
        normals); read only.
    units : {'m', 'cm', 'mm'}
        The unit of the input coordinates. The scene is solved in metres (the priors' presets
        are metric) and every length of the result (translations, scales, box extents, meshes)
        is given back in the input's unit. A scene whose point spacing and extent cannot be
        metres for the priors' objects raises ValueError saying which unit it looks like.

    Returns
    -------
    Segmentation
        Its `notes` say what was assumed (estimated normals, downsampling).
    """
    from ._validate import as_point_cloud, as_rng, check_choice
    from .solver.solve import solve

    start = time.perf_counter()
    check_choice(up_axis, "up_axis", tuple(_UP))
    check_choice(units, "units", tuple(UNITS))
    to_metres = UNITS[units]
    up = np.asarray(_UP[up_axis])
    rng = as_rng(seed)
    if max_points is not None and (isinstance(max_points, bool) or not isinstance(max_points, (int, np.integer))
                                   or max_points < 1000):
        raise ValueError(f"The parameter `max_points` must be None or an int >= 1000; got {max_points!r}")
    prior_objs, names = load_priors(priors)
    configs = solver_configs(preset, prior_objs, names)

    if isinstance(points, (str, os.PathLike)):
        from .io import read_points

        file_points, file_normals = read_points(points)
        if normals is None:
            normals = file_normals
        points = file_points
    min_points = max(c.min_proposal_size for c in configs)
    cloud = as_point_cloud(points, "points", normals=normals, dtype=np.float32, min_points=0,
                           finite="drop", zero_normals="mask")
    n_input = len(cloud.keep)
    dropped = n_input - len(cloud.points)
    if len(cloud.points) < min_points:
        raise ValueError(f"The parameter `points` must hold at least {min_points} finite points (the smallest "
                         f"instance the preset accepts, `min_proposal_size`); got {len(cloud.points)}")
    pts = cloud.points
    nrm = cloud.normals
    notes = []
    spacing = point_spacing(pts)
    extent = float(np.ptp(pts, axis=0).max())
    check_scene_scale(spacing * to_metres, extent * to_metres, configs, names, units)
    if dropped:
        warnings.warn(f"segment: dropped {dropped} of {n_input} points with NaN or inf coordinates or normals; "
                      f"they are labelled background", UserWarning, stacklevel=2)
    if to_metres != 1.0:
        pts = (pts.astype(np.float64) * to_metres).astype(np.float32)
    if nrm is None or not cloud.normals_valid.all():
        estimated = estimate_normals(pts, up, spacing=spacing * to_metres)
        if nrm is None:
            nrm = estimated
            notes.append(f"normals were not given: estimated them ({NORMALS_METHOD}); give the sensor's "
                         f"normals where you have them, as these are often flipped")
        else:
            bad = ~cloud.normals_valid
            warnings.warn(f"segment: {int(bad.sum())} zero-length normals were re-estimated with Open3D",
                          UserWarning, stacklevel=2)
            nrm = nrm.copy()
            nrm[bad] = estimated[bad]
    # Solve on a canonical point order (lexicographic), so that a permutation of the input
    # permutes the labels and nothing else.
    order = np.lexsort(np.concatenate([pts, nrm], axis=1).T[::-1])
    solve_pts, solve_nrm, nearest = pts[order], nrm[order], None
    if max_points is not None and len(solve_pts) > max_points:
        solve_pts, solve_nrm, nearest = downsample(solve_pts, solve_nrm, int(max_points), up)
        thin_order = np.lexsort(np.concatenate([solve_pts, solve_nrm], axis=1).T[::-1])
        solve_pts, solve_nrm = solve_pts[thin_order], solve_nrm[thin_order]
        nearest = np.argsort(thin_order)[nearest]
        notes.append(f"solved on a voxel downsampling to {len(solve_pts)} of {len(pts)} points (max_points); "
                     f"every input point takes its nearest solved point's masks")
    configs, lowered = solved_configs(configs, solve_pts, len(pts))
    if lowered:
        notes.append(lowered)
    t_prepare = time.perf_counter() - start

    result = solve(solve_pts, solve_nrm, prior_objs, configs, up=up, seed=rng, progress=progress, callback=callback)

    k = len(result.scores)
    # Most confident first; ties keep the acceptance order (stable sort).
    rank = np.argsort(-result.scores, kind="stable")
    kept_rows = np.flatnonzero(cloud.keep)
    masks = np.zeros((k, n_input), dtype=bool)
    for row, i in enumerate(rank):
        if nearest is None:
            masks[row, kept_rows[order[result.masks[i]]]] = True
        else:
            solved = np.zeros(len(solve_pts), dtype=bool)
            solved[result.masks[i]] = True
            masks[row, kept_rows[order[solved[nearest]]]] = True
    labels = np.full(n_input, -1, dtype=np.int32)
    for row in range(k - 1, -1, -1):                     # the most confident instance wins
        labels[masks[row]] = row
    timings = {"prepare": t_prepare, **result.timings, "total": time.perf_counter() - start}
    raw_points = np.full((n_input, 3), np.nan, dtype=np.float32)
    raw_points[kept_rows] = cloud.points
    to_input = 1.0 / to_metres
    meshes = _output_meshes(result, rank, prior_objs, configs)
    if to_metres != 1.0:
        meshes = _rescaled_meshes(meshes, to_input)
    return Segmentation(labels=labels, masks=masks, scores=result.scores[rank],
                        categories=[_instance_category(prior_objs[result.prior_index[i]], names[result.prior_index[i]],
                                                       result.matched_shapes[i] if result.matched_shapes else "")
                                    for i in rank],
                        rotations=result.rotations[rank], translations=result.translations[rank] * to_input,
                        scales=result.scales[rank] * to_input, bbox_extents=result.bbox_extents[rank] * to_input,
                        stationarity=result.stationarity[rank], coverage=result.coverage[rank], points=raw_points,
                        meshes=meshes, timings=timings, active_counts=result.active_counts,
                        step_profile=result.step_profile, notes=notes)
