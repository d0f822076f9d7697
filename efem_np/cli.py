"""The ``efem-np`` command line (also ``python -m efem_np``).

Each subcommand is a pair: ``_add_<name>(subparsers)`` declares its arguments and
``_cmd_<name>(args) -> int`` runs it. Heavy modules are imported inside the ``_cmd_`` functions, so
``efem-np --help`` and ``efem-np info`` stay fast and work without Open3D or torch.

Usage errors exit with code 2 and one line on stderr: argparse's own errors, and any `ValueError`,
`TypeError` or `FileNotFoundError` that a subcommand raises (the library's way of rejecting an
input), and a missing optional dependency (`MissingExtraError`, with the pip line that installs
it). Pass ``--traceback`` to see the full traceback instead. Warnings are one line each,
``efem-np: warning: ...``, and what the library assumed about an input (estimated normals, say) is
one ``efem-np: note: ...`` line.
"""

from __future__ import annotations

import argparse
import os
import sys

from ._errors import one_line
from .families import DEFAULT_FAMILY, FAMILIES

__all__ = ["main"]

PROG = "efem-np"


class _Parser(argparse.ArgumentParser):
    """An `argparse.ArgumentParser` whose usage errors are a single line on stderr (exit code 2)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


# -- info ------------------------------------------------------------------------------------------

def _add_info(subparsers) -> None:
    p = subparsers.add_parser(
        "info", help="show versions, CPU threads and the shipped priors",
        description="Show the versions of efem_np, Python and the libraries it uses, the CPU "
                    "threads available, and one line per shipped prior (--cards: its network and "
                    "training card too).")
    p.add_argument("--cards", action="store_true", help="also print each prior's network and training card")
    p.set_defaults(func=_cmd_info)


def _dist_version(*names: str) -> str | None:
    """Installed version of the first of the distributions `names` that is installed."""
    from importlib import metadata

    for name in names:
        try:
            return metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return None


def _fmt(value) -> str:
    """A training-card value in a few characters: floats to 4 significant digits, lists joined."""
    if isinstance(value, bool) or value is None:
        return str(value)
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    return str(value)


def _is_figure(value) -> bool:
    """Whether a training-card value is a figure worth one ``key=value`` (not a nested table)."""
    if isinstance(value, (list, tuple)):
        return len(value) <= 6 and all(isinstance(v, (int, float, str)) for v in value)
    return isinstance(value, (int, float, str, bool))


def _card_lines(card) -> list[str]:
    """The main figures of a training card: its top-level scalars, then one line per sub-table."""
    if not isinstance(card, dict) or not card:
        return ["training card: none"]
    top = [f"{k}={_fmt(v)}" for k, v in card.items() if _is_figure(v)]
    lines = [f"training: {', '.join(top)}"] if top else []
    for key, table in card.items():
        if isinstance(table, dict):
            figures = [f"{k}={_fmt(v)}" for k, v in table.items() if _is_figure(v)]
            if figures:
                lines.append(f"{key}: {', '.join(figures)}")
    return lines or ["training card: no figures"]


def _prior_lines(path, cards: bool = True) -> list[str]:
    """What `info` prints for one weight file (one line, or with `cards` its network and training
    card as well); a file that fails to load gives one error line."""
    try:
        from .nn.weights import load_weights

        weights = load_weights(path)
        header, cfg = weights.header, weights.config
        categories = header.get("categories") or []
        card = header.get("training_card") or {}
        iou = card.get("val_iou")
        iou = iou.get(iou.get("exported", "best")) if isinstance(iou, dict) else iou  # the exported model's
        figure = f"validation IoU {_fmt(iou)}" if isinstance(iou, (int, float)) else None
        if not cards:
            return [f"{path.stem}: {', '.join(map(str, categories)) or '?'}; up {_fmt(header.get('up_axis', '?'))}; "
                    f"N_O {cfg.n_points}, c_dim {cfg.c_dim}"
                    + (f"; iterations {_fmt(card['iterations'])}" if "iterations" in card else "")
                    + (f"; {figure}" if figure else "")]
        lines = [f"{path.stem}: categories {', '.join(map(str, categories)) or '?'}, "
                 f"up axis {_fmt(header.get('up_axis', '?'))}",
                 f"network: encoder widths {cfg.feat_dims[0]}..{cfg.feat_dims[-1]}, "
                 f"c_dim {cfg.c_dim}, decoder {cfg.decoder_blocks}x{cfg.decoder_hidden}, "
                 f"N_O {cfg.n_points}"]
        lines += _card_lines(header.get("training_card"))
    # Any failure (bad zip, wrong schema, hash mismatch, a module not importable) is reported for
    # this file only, so one broken file does not hide the others.
    except Exception as exc:  # noqa: BLE001
        kind = "" if isinstance(exc, ValueError) else f"{type(exc).__name__}: "
        return [f"{path.name}: error: {kind}{one_line(exc)}"]
    return [lines[0]] + [f"  {line}" for line in lines[1:]]


def _cmd_info(args) -> int:
    import os
    import platform

    from . import __version__
    from ._parallel import usable_cores
    from ._resources import shipped_weights_dir

    out = [f"efem_np {__version__}",
           f"Python {platform.python_version()} ({sys.executable}) on {platform.platform()}",
           "libraries:"]
    for label, dists in (("numpy", ("numpy",)), ("scipy", ("scipy",)), ("numba", ("numba",)),
                         ("scikit-image", ("scikit-image",)), ("trimesh", ("trimesh",)),
                         ("open3d", ("open3d-cpu", "open3d"))):
        out.append(f"  {label:<13} {_dist_version(*dists) or 'NOT INSTALLED'}")
    # torch is looked up, never imported: importing it costs seconds and it is optional.
    torch = _dist_version("torch")
    out.append(f"  {'torch':<13} " + (f"{torch} (training available)" if torch else
                                      "not installed (needed only to train priors: the 'train' extra)"))

    out.append(f"CPU threads: {os.cpu_count()} ({usable_cores()} usable by this process)")

    folder = shipped_weights_dir()
    files = sorted(folder.glob("*.npz")) if folder.is_dir() else []
    out.append(f"shipped priors ({folder}){'' if args.cards else '; --cards for their training cards'}:")
    if not files:
        out.append("  no shipped priors yet")
    for path in files:
        out += [f"  {line}" for line in _prior_lines(path, cards=args.cards)]
    print("\n".join(out))
    return 0


# -- train -----------------------------------------------------------------------------------------



def _add_train(subparsers) -> None:
    p = subparsers.add_parser(
        "train", help="train a shape prior on a shape cache (needs torch: the 'train' extra)",
        description="Train a shape prior (encoder + SDF decoder) on a cache of normalised shapes, "
                    "validate it by occupancy IoU on held-out shapes, and export the best model with "
                    "its pose-retrieval codebook to a weight file. Checkpoints go to the work folder; "
                    "running the same command again resumes. Needs torch (the 'train' extra).")
    p.add_argument("--category", required=True, choices=tuple(FAMILIES),
                   help="which of the authors' recipes (network, augmentation, schedule) to follow")
    p.add_argument("--cache", required=True, metavar="DIR", help="shape cache of the training shapes")
    p.add_argument("--val-cache", metavar="DIR", help="shape cache of held-out shapes (default: no validation)")
    p.add_argument("--out", required=True, metavar="FILE.npz", help="weight file to write")
    p.add_argument("--work-dir", metavar="DIR",
                   help="checkpoint.pt and log.jsonl go here (default: next to --out, <name>.train/)")
    p.add_argument("--iterations", type=int, metavar="N",
                   help="iterations (default: the authors' 80000, chairs 800000); the lr milestones scale with it")
    p.add_argument("--batch", type=int, default=32, metavar="B", help="shapes per iteration (default: 32, as the authors)")
    p.add_argument("--recipe", choices=("cpu", "authors"), default="cpu",
                   help="'cpu' (default): the authors' recipe plus a calibrated initialisation that lets a "
                        "short CPU run learn (see efem_np.train.config.CPU_RECIPE); 'authors': exactly theirs")
    p.add_argument("--lr", type=float, default=1e-4, help="Adam learning rate (default: 1e-4, as the authors)")
    p.add_argument("--architecture", choices=tuple(FAMILIES), metavar="CATEGORY",
                   help="use another category's network (e.g. 'mug' for chairs: no attention layers and "
                        "N_O = 512, cheaper per iteration on a CPU; default: the category's own)")
    p.add_argument("--width-scale", type=float, default=1.0, metavar="S",
                   help="narrow the network: encoder widths and c_dim x S, decoder max(128, 256 S) (default: 1.0)")
    p.add_argument("--decoder-hidden", type=int, metavar="H",
                   help="the SDF decoder's width instead of --width-scale's (a narrower decoder is cheaper at "
                        "inference: `python tools/bench_network.py --decoder-hidden H` prices it)")
    p.add_argument("--time-limit", type=float, metavar="MIN",
                   help="stop (checkpoint and export included) within this many minutes; run again to resume")
    p.add_argument("--resume", action=argparse.BooleanOptionalAction, default=True,
                   help="continue from the work folder's checkpoint if there is one (default: yes)")
    p.add_argument("--seed", type=int, default=12345, metavar="S", help="initialisation and data seed (default: 12345)")
    p.add_argument("--init-from", metavar="CHECKPOINT.pt",
                   help="start from the matching parameters of another run's checkpoint (e.g. the mug "
                        "prior's, to train kitchen or chair faster); ignored when resuming")
    p.add_argument("--threads", type=int, metavar="T", help="CPU threads (default: all cores)")
    p.add_argument("--device", default="cpu", metavar="DEV",
                   help="where the network trains: 'cpu' (default) or 'cuda[:N]' (a CUDA build of torch); "
                        "checkpoints resume on either")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="set a number field of the training recipe (efem_np.train.config.TrainConfig), e.g. "
                        "w_sign=1 or clean_iterations=2000; may be repeated")
    p.add_argument("--views", type=int, nargs=2, metavar=("LO", "HI"),
                   help="depth views per training example, drawn from LO to HI (default: the category's, mugs "
                        "and kitchen 4 12, chairs 1 12); validation keeps the category's range")
    p.add_argument("--no-codebook", action="store_true", help="do not build the codebook into the weight file")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_train)


#: TrainConfig fields that --set may change; the rest have their own flags or are not numbers.
_TRAIN_SET_FIELDS = ("w_uniform", "w_near", "w_scale", "w_center", "w_sign", "sign_margin", "w_consistency",
                     "clean_iterations", "ema_decay", "centroid_noise_std", "loss_threshold", "near_weight",
                     "far_weight", "loss_clip", "grad_clip", "lr_gamma", "val_every", "checkpoint_every",
                     "val_max_shapes")


def _train_overrides(items, config_class) -> dict:
    import dataclasses

    types = {f.name: f.type for f in dataclasses.fields(config_class)}
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or key not in _TRAIN_SET_FIELDS:
            raise ValueError(f"--set takes FIELD=VALUE with FIELD one of {', '.join(_TRAIN_SET_FIELDS)}; got {item!r}")
        kind = int if "int" in str(types[key]) else float
        try:
            out[key] = kind(value)
        except ValueError:
            raise ValueError(f"--set {key} must be {'an integer' if kind is int else 'a number'}; got {value!r}") from None
    return out


def _cmd_train(args) -> int:
    import os
    from pathlib import Path

    from ._extras import require

    # Looked up, not imported here: torch belongs to efem_np.train only.
    require("torch", "train", f"{PROG} train")
    from .train.config import TrainConfig
    from .train.loop import train

    if args.batch < 1:
        raise ValueError(f"--batch must be >= 1; got {args.batch}")
    if not args.lr > 0:
        raise ValueError(f"--lr must be > 0; got {args.lr}")
    if args.iterations is not None and args.iterations < 0:
        raise ValueError(f"--iterations must be >= 0; got {args.iterations}")
    if args.time_limit is not None and not args.time_limit > 0:
        raise ValueError(f"--time-limit must be > 0 minutes; got {args.time_limit}")
    if args.threads is not None and args.threads < 1:
        raise ValueError(f"--threads must be >= 1; got {args.threads}")
    out = Path(args.out)
    if out.suffix != ".npz":
        raise ValueError(f"--out must be a .npz file; got {args.out!r}")
    if not out.parent.is_dir():
        raise FileNotFoundError(f"--out folder {out.parent} does not exist")
    for flag, path in (("--cache", args.cache), ("--val-cache", args.val_cache), ("--init-from", args.init_from)):
        if path is not None and not os.path.exists(path):
            raise FileNotFoundError(f"{flag} {path} does not exist")
    work = Path(args.work_dir) if args.work_dir else out.with_name(out.stem + ".train")
    from .train.config import network_for

    extra = {}
    if args.architecture is not None:
        extra["network"] = network_for(args.architecture, args.width_scale)
    if args.decoder_hidden is not None:
        if args.decoder_hidden < 1:
            raise ValueError(f"--decoder-hidden must be a width >= 1; got {args.decoder_hidden}")
        network = extra.get("network") or network_for(args.category, args.width_scale)
        extra["network"] = network.replace(decoder_hidden=args.decoder_hidden)
    extra.update(_train_overrides(args.set, TrainConfig))
    if args.views is not None:
        lo, hi = args.views
        if not 1 <= lo <= hi:
            raise ValueError(f"--views takes LO HI with 1 <= LO <= HI; got {lo} {hi}")
        from .train.augment import AugmentConfig

        n_points = (extra.get("network") or network_for(args.category, args.width_scale)).n_points
        own = AugmentConfig.for_category(args.category, n_points=n_points)
        extra["augment"] = own.replace(view_range=(lo, hi))
        extra["val_view_range"] = own.view_range
    cfg = TrainConfig.for_category(args.category, iterations=args.iterations, width_scale=args.width_scale,
                                   recipe=args.recipe, **extra, batch_size=args.batch, lr=args.lr, seed=args.seed,
                                   codebook=not args.no_codebook)
    result = train(args.cache, args.val_cache, work, cfg, resume=args.resume, progress=not args.quiet,
                   time_limit_s=None if args.time_limit is None else 60.0 * args.time_limit,
                   weights_path=out, threads=args.threads, init_from=args.init_from, device=args.device)
    iou = "n/a" if result.best_iou is None else f"{result.best_iou:.4f} (iteration {result.best_iteration})"
    print(f"wrote {result.weights_path}: {result.iterations}/{cfg.iterations} iterations, best IoU {iou}, "
          f"{result.wall_time_s / 60:.1f} min; log {result.log_path}")
    if not result.finished:
        print(f"stopped by the time limit; run the same command again to resume from {result.checkpoint_path}")
    return 0


# -- segment ---------------------------------------------------------------------------------------

def _add_segment(subparsers) -> None:
    p = subparsers.add_parser(
        "segment", help="find every instance of the prior categories in a scene point cloud",
        description="Segment a scene with EFEM: every instance of the requested priors' categories, with a "
                    "mask, a confidence, a pose and a mesh. The scene is in metres with Z up (see --units and "
                    "--up-axis otherwise). Writes the result file (labels, masks, scores, categories, "
                    "rotations, translations, scales, bbox_extents) and prints a summary.")
    p.add_argument("scene", metavar="SCENE",
                   help="scene file in metres, Z up: .npz (points, optional normals), .npy (N,3)/(N,6), "
                        ".ply/.pcd/.xyz, or a ScanNet scene folder (its *_vh_clean_2.ply)")
    p.add_argument("--prior", action="append", metavar="NAME_OR_FILE",
                   help=f"a shipped prior ({_shipped_names()}) or a weight file; repeat for several "
                        f"(default: mug)")
    p.add_argument("--units", choices=("m", "cm", "mm"), default="m",
                   help="unit of the scene's coordinates; the result's lengths are in the same unit (default: m)")
    p.add_argument("--out", metavar="RESULT.npz", help="result file to write, its folder created if needed (default: "
                                                       "next to the scene, <SCENE stem>.result.npz for a .npz "
                                                       "scene and <SCENE name>.result.npz otherwise, e.g. "
                                                       "scan.ply.result.npz)")
    p.add_argument("--format", choices=("npz", "scannet"), default="npz",
                   help="npz: the result file (default). scannet: the ScanNet instance benchmark's layout in the "
                        "folder --out (required): <scene id>.txt, one line 'pred_mask/<scene id>_<k>.txt LABEL_ID "
                        "CONFIDENCE' per instance, and one 0/1-per-line mask file per instance")
    p.add_argument("--mesh-dir", metavar="DIR", help="also write one PLY mesh per instance into DIR")
    p.add_argument("--png", metavar="OUT.png", help="also draw the scene coloured by instance, with meshes, boxes "
                                                    "and confidences, into this PNG (needs matplotlib)")
    p.add_argument("--preset", metavar="NAME_OR_FILE", help="solver preset for every prior (default: each "
                                                            "prior's own, e.g. mug)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="settings",
                   help="override one solver setting (YAML value, e.g. init_count=[200]); repeatable")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="random seed (default: 0)")
    p.add_argument("--up-axis", choices=("x", "y", "z"), default="z", help="the scene's up axis (default: z)")
    p.add_argument("--max-points", type=int, default=200_000, metavar="N",
                   help="solve a denser scene on a voxel downsampling of at most N points; 0: never "
                        "(default: 200000)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_segment)


def _cmd_segment(args) -> int:
    import time
    from pathlib import Path

    from .scannet import is_scannet_scan, scannet_files, scene_id_of
    from .segmentation import segment

    start = time.perf_counter()
    if Path(args.scene).is_dir() and is_scannet_scan(args.scene):
        scene = scannet_files(args.scene)["scan"]
    else:
        scene = _existing_file(args.scene, "scene", hint="segment-many takes folders")
    if args.format == "scannet":
        if not args.out:
            raise ValueError("--format scannet needs --out DIR, the submission folder")
        out = Path(args.out)
        if out.exists() and not out.is_dir():
            raise ValueError(f"--out {out} is a file; --format scannet writes a folder")
    else:
        out = Path(args.out) if args.out else default_result_path(scene)
        if out.suffix != ".npz":
            raise ValueError(f"--out must be a .npz file; got {str(out)!r}")
        if out.is_dir():
            raise ValueError(f"--out {out} is a folder; give the result file's name (RESULT.npz)")
    if args.seed < 0:
        raise ValueError(f"--seed must be >= 0; got {args.seed}")
    if args.png is not None:
        from ._extras import require

        png = Path(args.png)
        if png.suffix.lower() != ".png":
            raise ValueError(f"--png must be a .png file; got {args.png!r}")
        require("matplotlib", "viz", "--png")
    preset = _preset_from_args(args)
    seg = segment(scene, priors=tuple(args.prior or (DEFAULT_FAMILY,)), preset=preset, seed=args.seed,
                  progress=not args.quiet, up_axis=args.up_axis, max_points=args.max_points or None,
                  units=args.units)
    for text in seg.notes:
        _note(text)
    if args.format == "scannet":
        out = seg.save_scannet(out, scene_id_of(scene), mesh_dir=args.mesh_dir)
    else:
        out.parent.mkdir(parents=True, exist_ok=True)
        seg.save(out, mesh_dir=args.mesh_dir)
    if args.png is not None:
        from .viz import plot_segmentation

        png.parent.mkdir(parents=True, exist_ok=True)
        plot_segmentation(seg, path=args.png)
    seconds = time.perf_counter() - start
    lines = [f"{scene.name}: {len(seg)} instance{'s' if len(seg) != 1 else ''} in {len(seg.labels)} points, "
             f"{seconds:.1f} s; wrote {out}"]
    for k in range(len(seg)):
        lines.append(f"  {k:3d} {seg.categories[k]:<10} score {seg.scores[k]:.3f}  points {int(seg.masks[k].sum()):6d}"
                     f"  scale {seg.scales[k]:.3g}  at ({', '.join(f'{v:.3f}' for v in seg.translations[k])})")
    if args.mesh_dir and len(seg):
        lines.append(f"meshes in {args.mesh_dir}")
    if args.png is not None:
        lines.append(f"picture {args.png}")
    print("\n".join(lines))
    return 0


def _preset_from_args(args):
    """The solver preset of --preset and --set: a loaded preset, the overrides alone, or None."""
    from .solver.config import load_preset, parse_override

    overrides = dict(parse_override(text) for text in args.settings)
    return load_preset(args.preset, overrides) if args.preset else (overrides or None)


def default_result_path(scene):
    """Where `segment` writes the result of `scene` by default: beside it, ``scene_000.result.npz``
    for a scene file ``scene_000.npz`` (the name `eval` pairs), and the full name plus
    ``.result.npz`` for any other file (``scan.ply.result.npz``), so that ``scan.ply`` and
    ``scan.pcd`` never write the same file."""
    from pathlib import Path

    scene = Path(scene)
    base = scene.stem if scene.suffix.lower() == ".npz" else scene.name
    return scene.with_name(base + ".result.npz")


def _existing_file(path, what: str, *, hint: str = ""):
    """`path` as a Path if it is a file; else FileNotFoundError or ValueError saying what it is."""
    from pathlib import Path

    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{what} {path} is a folder; expected a file" + (f" ({hint})" if hint else ""))
    if not p.is_file():
        raise FileNotFoundError(f"{what} file {path} does not exist")
    return p


def _prior_names() -> list:
    """The shipped prior names, then the categories only a multi-category prior covers (for help)."""
    try:
        from .prior import shipped_categories

        return shipped_categories()
    except Exception:  # noqa: BLE001  help must never fail, even with a broken weights folder
        return []


def _shipped_names() -> str:
    return ", ".join(_prior_names()) or "see efem-np info"


# -- segment-many (a folder of scenes on a Dask cluster) -------------------------------------------

def _add_segment_many(subparsers) -> None:
    p = subparsers.add_parser(
        "segment-many", help="segment every scene of folders on a Dask cluster (needs the 'batch' extra)",
        description="Segment every scene file of the given folders (or files) with EFEM on a Dask cluster: a local "
                    "cluster of --workers processes, or an existing scheduler. Writes OUT/<path inside the folder>"
                    ".result.npz per scene (as baseline does, so eval pairs them) and OUT/segment-many.json. Scenes "
                    "whose result file exists are skipped, so running the same command again resumes; a scene "
                    "that fails is reported and the others go on (exit code 1 if any failed). Needs "
                    "dask.distributed: pip install 'efem_np[batch]'.")
    p.add_argument("scenes", nargs="+", metavar="SCENE_OR_DIR",
                   help="scene files (.npz, .ply, .pcd, .xyz, .npy) or folders, searched recursively")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created if missing)")
    p.add_argument("--prior", action="append", metavar="NAME_OR_FILE",
                   help=f"a shipped prior ({_shipped_names()}) or a weight file; repeat for several "
                        f"(default: mug)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="an existing dask.distributed scheduler (tcp://host:8786) instead of a local cluster; its "
                        "workers need efem_np and the same file paths")
    p.add_argument("--workers", type=int, metavar="N", help="local cluster workers (default: the cores available)")
    p.add_argument("--threads-per-worker", type=int, default=1, metavar="T",
                   help="threads of each local worker and its priors (default: 1)")
    p.add_argument("--preset", metavar="NAME_OR_FILE", help="solver preset for every prior (default: each prior's own)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="settings",
                   help="override one solver setting (YAML value, e.g. init_count=[200]); repeatable")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="random seed of every scene (default: 0)")
    p.add_argument("--up-axis", choices=("x", "y", "z"), default="z", help="the scenes' up axis (default: z)")
    p.add_argument("--format", choices=("npz", "scannet"), default="npz",
                   help="npz: one result file per scene (default). scannet: the ScanNet instance benchmark's layout "
                        "in OUT: <scene id>.txt per scene, masks in OUT/pred_mask/")
    p.add_argument("--mesh-dir", metavar="DIR", help="also write each instance's mesh (PLY) into DIR")
    p.add_argument("--png", action="store_true", help="also draw each scene beside its result (needs matplotlib)")
    p.add_argument("--overwrite", action="store_true", help="segment scenes whose result file exists again")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_segment_many)


def _cmd_segment_many(args) -> int:
    from ._extras import require

    require("distributed", "batch", "segment-many", shown="dask.distributed")
    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers must be >= 1; got {args.workers}")
    if args.threads_per_worker < 1:
        raise ValueError(f"--threads-per-worker must be >= 1; got {args.threads_per_worker}")
    if args.seed < 0:
        raise ValueError(f"--seed must be >= 0; got {args.seed}")
    from .batch import segment_many

    preset = _preset_from_args(args)
    summary = segment_many(args.scenes, tuple(args.prior or (DEFAULT_FAMILY,)), out_dir=args.out, client=args.scheduler,
                           n_workers=args.workers, threads_per_worker=args.threads_per_worker, preset=preset,
                           seed=args.seed, up_axis=args.up_axis, mesh_dir=args.mesh_dir, png=args.png,
                           overwrite=args.overwrite, progress=not args.quiet, format=args.format)
    lines = [f"segment-many: {len(summary.done)} segmented, {len(summary.skipped)} skipped (result exists), "
             f"{len(summary.failed)} failed, on {summary.workers} worker{'s' if summary.workers != 1 else ''} in "
             f"{summary.wall_s:.1f} s; summary {args.out}/segment-many.json"]
    lines += [f"  failed: {r['scene']}: {r['error']}" for r in summary.failed]
    print("\n".join(lines))
    return 0 if summary.ok else 1


# -- make-scenes, eval, baseline (the benchmark's scenes, scoring and classical baseline) --------

def _add_make_scenes(subparsers) -> None:
    from .scenes._names import CATEGORIES, CHAIR_SETUPS, SETUPS  # names only: --help stays fast

    p = subparsers.add_parser(
        "make-scenes", help="generate synthetic table-top (or floor) scenes with ground truth",
        description="Generate scenes for one category and setup: objects placed as the setup says, seen by "
                    "four virtual depth cameras, fused, voxel-downsampled, with camera-facing normals and "
                    "per-point instance / semantic ground truth. Writes DIR/scene_000.npz ... (the scene-file "
                    "contract) and a preview PNG per scene.")
    without = [c for c in CATEGORIES if c not in _prior_names()]
    p.add_argument("--category", required=True, choices=CATEGORIES,
                   help="object category (kitchen: bottles, bowls, cans and mugs together)"
                        + (f"; no prior ships for {', '.join(without)} (scenes for evaluating other methods only)"
                           if without else ""))
    setups = SETUPS + tuple(s for s in CHAIR_SETUPS if s not in SETUPS)
    p.add_argument("--setup", required=True, type=str.lower, choices=setups,
                   help="z, so3, pile, tree (mugs), box or shelf; chairs z, so3, pile, room (a furnished room, "
                        "scanned as ScanNet is)")
    p.add_argument("--n", type=int, default=10, metavar="N", help="number of scenes (default: 10)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created if missing)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="seed of the first scene; scene i has "
                                                                    "seed S + i (default: 0)")
    p.add_argument("--meshes", metavar="DIR", help="take objects from this folder of meshes (.ply/.obj/.stl/.off/"
                                                   ".glb, metres, Z up, standing on z = 0) (default: procedural "
                                                   "shapes with held-out seeds)")
    p.add_argument("--objects", type=int, metavar="K", help="objects per scene (default: random, 4-8)")
    p.add_argument("--size", type=float, nargs=2, metavar=("LO", "HI"),
                   help="scale every object so that its longest side (m; a mug's with the handle) is drawn "
                        "from LO to HI, e.g. 0.15 0.19 for the widest mugs (default: household sizes for "
                        "procedural shapes, real meshes at their own size, each times 0.85-1.15)")
    p.add_argument("--width", type=int, default=640, help="camera image width in pixels (default: 640)")
    p.add_argument("--height", type=int, default=480, help="camera image height in pixels (default: 480)")
    p.add_argument("--voxel", type=float, metavar="M",
                   help="voxel size of the fused cloud, metres: one point per occupied voxel (default: the "
                        "setup's own, 3 mm for table tops, 1.5 cm for chairs, 2.5 cm for a room; a real ScanNet "
                        "chair has about as few points as one at 4 cm)")
    p.add_argument("--preview", action=argparse.BooleanOptionalAction, default=None,
                   help="write a preview PNG per scene (default: when matplotlib is installed)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_make_scenes)


def _cmd_make_scenes(args) -> int:
    import os

    from ._extras import available, install_hint, require
    from .scenes.generate import make_scenes

    if args.n < 1:
        raise ValueError(f"--n must be >= 1; got {args.n}")
    if args.seed < 0:
        raise ValueError(f"--seed must be >= 0; got {args.seed}")
    if args.meshes is not None and not os.path.isdir(args.meshes):
        raise FileNotFoundError(f"--meshes folder {args.meshes} does not exist")
    if args.voxel is not None and not 0 < args.voxel < 1:
        raise ValueError(f"--voxel must be a size in metres with 0 < M < 1; got {args.voxel:g}")
    if args.size is not None and not 0 < args.size[0] <= args.size[1] < 10:
        raise ValueError(f"--size must be LO HI in metres with 0 < LO <= HI < 10; got {args.size[0]:g} {args.size[1]:g}")
    preview = args.preview
    if preview:
        require("matplotlib", "viz", "--preview")
    if preview is None:
        preview = available("matplotlib")
        if not preview:
            _note(f"no preview PNGs: they need matplotlib: {install_hint('viz')}")
    done = make_scenes(args.category, args.setup, args.n, args.out, seed=args.seed, meshes=args.meshes,
                       preview=preview, progress=not args.quiet, n_objects=args.objects,
                       width=args.width, height=args.height, size=args.size, voxel=args.voxel)
    seconds = sorted(d["seconds"] for d in done)
    print(f"wrote {len(done)} {args.category}/{args.setup} scene{'s' if len(done) != 1 else ''} to {args.out}: "
          f"{min(d['n_objects'] for d in done)}-{max(d['n_objects'] for d in done)} objects, "
          f"{min(d['n_points'] for d in done)}-{max(d['n_points'] for d in done)} points, "
          f"median {seconds[len(seconds) // 2]:.2f} s per scene")
    return 0


def _add_eval(subparsers) -> None:
    p = subparsers.add_parser(
        "eval", help="score result files against scene files (AP, AP50, AP25)",
        description="ScanNet-style instance AP as the EFEM authors compute it: IoU thresholds 0.50:0.05:0.90 "
                    "(AP), 0.5 (AP50) and 0.25 (AP25), masks under 100 points ignored, greedy matching by "
                    "strict IoU > threshold. Prints a table per category and setup, then one JSON line.")
    p.add_argument("--gt", required=True, nargs="+", metavar="DIR_OR_FILE",
                   help="scene files or folders; also ScanNet scenes as distributed (*_vh_clean_2.ply with its "
                        "segs and aggregation JSON files beside it)")
    p.add_argument("--pred", required=True, nargs="+", metavar="DIR_OR_FILE",
                   help="result files or folders, or the ScanNet layout (<scene id>.txt and pred_mask/); paired "
                        "with the scenes by their path inside the folder, a .result ending ignored, ScanNet scenes "
                        "by scene id")
    p.add_argument("--categories", default="chair", metavar="NAMES",
                   help="ScanNet ground truth: the categories to score, comma-separated (default: chair)")
    p.add_argument("--scannet-labels", metavar="TSV",
                   help="ScanNet ground truth: scannetv2-labels.combined.tsv, which maps each object's label to "
                        "its NYU40 class (chair: 5) as the benchmark does (default: the one beside the scans or up "
                        "to three folders above; without one, objects are matched by their free-text labels)")
    p.add_argument("--class-agnostic", action="store_true",
                   help="ignore categories: every prediction may match every object")
    p.add_argument("--min-region", type=int, default=100, metavar="N",
                   help="masks and objects with fewer points are not counted (default: 100)")
    p.set_defaults(func=_cmd_eval)


def _cmd_eval(args) -> int:
    import json

    from ._json import json_safe
    from .evaluation import evaluate_files, format_table

    if args.min_region < 0:
        raise ValueError(f"--min-region must be >= 0; got {args.min_region}")
    categories = [c.strip() for c in args.categories.split(",") if c.strip()]
    if not categories:
        raise ValueError(f"--categories must name at least one category; got {args.categories!r}")
    result = evaluate_files(args.gt, args.pred, class_agnostic=args.class_agnostic,
                            min_region_size=args.min_region, scannet_categories=categories,
                            scannet_labels=args.scannet_labels)
    for text in result["notes"]:
        _note(text)
    print(format_table(result))
    summary = {"groups": [{k: g[k] for k in ("category", "setup", "scenes", "ap", "ap50", "ap25", "masks")}
                          | {"classes": {n: {k: c[k] for k in ("ap", "ap50", "ap25", "n_gt", "n_pred", "masks")}
                                         for n, c in g["classes"].items()}}
                          for g in result["groups"]],
               "mean": result["mean"]}
    print(json.dumps(json_safe(summary), sort_keys=True))
    return 0


def _add_explain(subparsers) -> None:
    p = subparsers.add_parser(
        "explain", help="segment scenes with ground truth and say what happened to every object",
        description="Run EFEM on scene files that carry ground truth and report every object's fate: "
                    "accepted (with IoU, recall, precision), poor mask, never started, died in phase 1 "
                    "(too small or duplicate, at which step), drifted (onto what), rejected (which check, "
                    "with its value), removed in phase 2, or merged. Prints a table per scene and a "
                    "summary of the causes, then one JSON line.")
    p.add_argument("scenes", nargs="+", metavar="SCENE", help="scene files with ground truth (.npz)")
    p.add_argument("--prior", action="append", metavar="NAME_OR_FILE",
                   help=f"a shipped prior ({_shipped_names()}) or a weight file; repeat for several (default: mug)")
    p.add_argument("--preset", metavar="NAME_OR_FILE", help="solver preset for every prior (default: each "
                                                            "prior's own)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="settings",
                   help="override one solver setting (YAML value); repeatable")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="random seed (default: 0)")
    p.add_argument("--json", metavar="OUT.json", help="also write every object's fate to this file")
    p.add_argument("--out-dir", metavar="DIR",
                   help="also write each scene's segmentation to DIR, named as `segment` names it "
                        "(scene_000.result.npz, replacing one of that name), so that `efem-np eval --pred DIR` scores "
                        "the same solve")
    p.set_defaults(func=_cmd_explain)


def _cmd_explain(args) -> int:
    import json
    from dataclasses import asdict

    from ._json import json_safe
    from .fates import FATES, explain, format_fates, summarise
    from .io import atomic_write

    scenes = [_existing_file(s, "scene") for s in args.scenes]
    if args.seed < 0:
        raise ValueError(f"--seed must be >= 0; got {args.seed}")
    preset = _preset_from_args(args)
    out_dir = _result_folder(args.out_dir, scenes) if args.out_dir else None
    everything, rows = [], []
    for scene in scenes:
        seg, fates = explain(scene, priors=tuple(args.prior or (DEFAULT_FAMILY,)), preset=preset, seed=args.seed)
        if out_dir is not None:
            out_dir.mkdir(parents=True, exist_ok=True)
            seg.save(out_dir / default_result_path(scene).name)
        print(format_fates(fates, str(scene)) + "\n")
        everything += fates
        rows.append({"scene": str(scene), "objects": [asdict(f) for f in fates]})
    total = summarise(everything)
    print("| " + " | ".join(FATES) + " | median IoU | median recall | median precision |")
    print("|" + "---|" * (len(FATES) + 3))
    print("| " + " | ".join(str(total[f]) for f in FATES) + " | "
          + " | ".join(f"{total[k]:.2f}" for k in ("median_iou", "median_recall", "median_precision")) + " |")
    if args.json:
        from pathlib import Path

        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        with atomic_write(args.json, "w") as fh:
            json.dump(json_safe({"scenes": rows, "summary": total}), fh, indent=1)
    print(json.dumps(json_safe(total), sort_keys=True))
    return 0


def _result_folder(folder, scenes):
    """`folder` as a Path, checked before any solve: a folder (or nothing yet), where no two of
    `scenes` would write the same result file."""
    from pathlib import Path

    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise ValueError(f"--out-dir {folder} is a file; give the folder for the result files")
    names = [default_result_path(s).name for s in scenes]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ValueError(f"--out-dir: scenes of the same name would write one result file twice ({', '.join(twice)})")
    return folder


def _add_baseline(subparsers) -> None:
    p = subparsers.add_parser(
        "baseline", help="segment scenes with plane removal + DBSCAN (the classical baseline)",
        description="Remove the support plane (Open3D RANSAC), cluster the rest with DBSCAN, keep clusters of "
                    "object size, and write one result file per scene (the same format as segment), "
                    "OUT/<path inside the scene folder>.result.npz.")
    p.add_argument("scenes", nargs="+", metavar="SCENE", help="scene files (.npz, .ply, .pcd, .xyz, .npy) or folders")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created if missing)")
    p.add_argument("--category", help="category the clusters are labelled with (default: the scene file's; "
                                      "'object' for other point clouds)")
    p.add_argument("--eps", type=float, help="DBSCAN radius in metres (default: 0.005, chairs 0.025)")
    p.add_argument("--min-points", type=int, help="DBSCAN core-point count (default: 5)")
    p.add_argument("--plane-distance", type=float, help="plane inlier distance in metres (default: 0.006, "
                                                        "chairs 0.02)")
    p.add_argument("--max-planes", type=int, help="planes to remove at most (default: 1; shelf scenes 6)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_baseline)


def _cmd_baseline(args) -> int:
    from pathlib import Path

    from tqdm import tqdm

    from .evaluation import DBSCANConfig, dbscan_segment, write_baseline_result
    from .io import POINT_CLOUD_SUFFIXES, read_points, read_scene

    overrides = {k: v for k, v in (("eps", args.eps), ("min_points", args.min_points),
                                   ("plane_distance", args.plane_distance), ("max_planes", args.max_planes))
                 if v is not None}
    for key in ("eps", "plane_distance"):
        if key in overrides and not overrides[key] > 0:
            raise ValueError(f"--{key.replace('_', '-')} must be > 0; got {overrides[key]}")
    for key in ("min_points", "max_planes"):
        if key in overrides and overrides[key] < 1:
            raise ValueError(f"--{key.replace('_', '-')} must be >= 1; got {overrides[key]}")
    jobs = []
    for item in args.scenes:
        p = Path(item)
        if p.is_dir():
            files = sorted(f for f in p.rglob("*") if f.suffix.lower() in POINT_CLOUD_SUFFIXES
                           and not f.name.startswith(".") and ".result" not in f.name)
            if not files:
                raise FileNotFoundError(f"scene folder {item} holds no scene or point cloud files")
            jobs += [(f, f.relative_to(p)) for f in files]
        elif p.is_file():
            jobs.append((p, Path(p.name)))
        else:
            raise FileNotFoundError(f"scene {item} does not exist")
    out_root = Path(args.out)
    counts = []
    for path, rel in tqdm(jobs, desc="baseline", disable=args.quiet):
        setup = None
        if path.suffix.lower() == ".npz":
            scene = read_scene(path)
            # the baseline does not classify: clusters of a mixed scene are plain objects (eval --class-agnostic)
            default = scene["categories"][0] if len(scene["categories"]) == 1 else "object"
            points, category, setup = scene["points"], args.category or default, scene["setup"]
        else:
            points, _ = read_points(path)
            category = args.category or "object"
        cfg = DBSCANConfig.for_category(category, setup, **overrides)
        result = dbscan_segment(points, category=category, config=cfg)
        target = out_root / rel.with_name(rel.stem + ".result.npz")
        target.parent.mkdir(parents=True, exist_ok=True)
        write_baseline_result(target, result, config=cfg)
        counts.append(len(result))
    print(f"wrote {len(jobs)} result file{'s' if len(jobs) != 1 else ''} to {out_root}: "
          f"{sum(counts)} instances ({min(counts)}-{max(counts)} per scene)")
    return 0


# -- bench -----------------------------------------------------------------------------------------

def _add_bench(subparsers) -> None:
    p = subparsers.add_parser(
        "bench", help="run the benchmark suite (EFEM and DBSCAN) and write a markdown table",
        description="Run a fixed benchmark suite: mug z/so3/pile/tree/box/shelf, chair z/so3/pile/room and kitchen "
                    "pile, and at the ends of the ranges the widest mugs and bowls and chair rooms as sparse as "
                    "ScanNet (mug_z_wide, mug_pile_wide, bowl_pile_wide, chair_room_sparse), from generated "
                    "shapes with held-out seeds and from real meshes (--meshes), plus "
                    "development scenes (--dev-scenes); both default to the folders meshes/ and scenes/ of "
                    "$EFEM_NP_DATA when that is set. Scores EFEM "
                    "(the shipped prior of each category) and the plane + DBSCAN baseline by AP / AP50 / AP25, "
                    "with the median seconds and the peak memory per scene (each scene runs in its own "
                    "process). Writes OUT/bench.md and OUT/bench.json; running the same command again "
                    "resumes, skipping finished scenes and results.")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder: scenes, results, bench.md, bench.json")
    p.add_argument("--quick", action="store_true",
                   help="the quick suite: one small generated mug z scene (3 mugs, 320 x 240) and light EFEM "
                        "settings; with --setups, those sets at that scale")
    p.add_argument("--scenes-per-setup", type=int, metavar="N",
                   help="scenes per generated set (default: 5; --quick: 1)")
    p.add_argument("--setups", metavar="LIST",
                   help="only these sets, comma-separated: names (mug_pile), categories (chair) or patterns (*_pile)")
    p.add_argument("--methods", default="efem,dbscan", metavar="LIST",
                   help="comma-separated methods: efem, dbscan (default: both)")
    meshes = p.add_mutually_exclusive_group()
    meshes.add_argument("--meshes", metavar="DIR",
                        help="mesh root of the real-mesh sets, one folder per category (default: "
                             "$EFEM_NP_DATA/meshes if present; --quick: none)")
    meshes.add_argument("--no-meshes", action="store_true", help="skip the real-mesh sets")
    dev = p.add_mutually_exclusive_group()
    dev.add_argument("--dev-scenes", metavar="DIR",
                     help="development scenes, one set per sub-folder (default: $EFEM_NP_DATA/scenes if present; "
                          "--quick: none)")
    dev.add_argument("--no-dev-scenes", action="store_true", help="skip the development scenes")
    p.add_argument("--seed", type=int, default=0, metavar="S",
                   help="scene seeds 2000000 + 1000 S + i, EFEM seed S (default: 0)")
    p.add_argument("--prior", action="append", default=[], metavar="CATEGORY=NAME_OR_FILE",
                   help="use this prior for a category instead of the shipped one (e.g. chair=runs/chairA.npz); "
                        "repeatable")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="settings",
                   help="override one EFEM solver setting for every prior (YAML value); repeatable")
    p.add_argument("--timeout", type=float, metavar="SECONDS", help="a method taking longer on one scene fails it")
    p.add_argument("--readme", metavar="FILE", help="also write the tables into FILE between the lines "
                                                    "'<!-- efem-np bench: begin -->' and '<!-- efem-np bench: end -->'")
    p.add_argument("--no-pictures", action="store_true",
                   help="skip the pictures (per set: PR curves of the methods and EFEM on the first scene, "
                        "under OUT/pictures)")
    p.add_argument("--list", action="store_true", help="list the sets that would run, and exit")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_bench)


def _cmd_bench(args) -> int:
    import json
    from pathlib import Path

    from . import bench

    if args.scenes_per_setup is not None and not 1 <= args.scenes_per_setup <= 1000:
        raise ValueError(f"--scenes-per-setup must be from 1 to 1000; got {args.scenes_per_setup}")
    if not 0 <= args.seed <= 1_000_000:
        raise ValueError(f"--seed must be from 0 to 1000000; got {args.seed}")
    if args.timeout is not None and not args.timeout > 0:
        raise ValueError(f"--timeout must be > 0 seconds; got {args.timeout}")
    methods = bench.check_methods(args.methods, name="--methods")
    for flag, path in (("--meshes", args.meshes), ("--dev-scenes", args.dev_scenes), ("--readme", args.readme)):
        if path is not None and not (Path(path).is_file() if flag == "--readme" else Path(path).is_dir()):
            raise FileNotFoundError(f"{flag} {'file' if flag == '--readme' else 'folder'} {path} does not exist")
    if Path(args.out).is_file():
        raise ValueError(f"--out must be a folder; {args.out} is a file")
    meshes = None if args.no_meshes else (args.meshes or "auto")
    dev = None if args.no_dev_scenes else (args.dev_scenes or "auto")
    priors = {}
    for text in args.prior:
        cat, sep, spec = text.partition("=")
        if not sep or not cat.strip() or not spec.strip():
            raise ValueError(f"--prior must read CATEGORY=NAME_OR_FILE (e.g. chair=runs/chairA.npz); got {text!r}")
        if cat.strip() not in bench.PRIOR_FOR:
            raise ValueError(f"--prior category must be one of {', '.join(bench.PRIOR_FOR)}; got {cat.strip()!r}")
        priors[cat.strip()] = spec.strip()
    settings = {}
    if args.settings:
        from .solver.config import parse_override

        settings = dict(parse_override(text) for text in args.settings)

    def auto(value, default):
        return (None if args.quick else default()) if value == "auto" else value

    sets = bench.suite_sets(quick=args.quick and args.setups is None, meshes=auto(meshes, bench.default_meshes_dir),
                            dev_scenes=auto(dev, bench.default_dev_scenes_dir))
    sets = bench.select_sets(sets, args.setups, name="--setups")
    if args.list:
        for s in sets:
            print(f"{s.source}/{s.name}" + (f" ({len(s.files)} scenes)" if s.files else ""))
        return 0
    bench.run_suite(args.out, quick=args.quick, scenes_per_setup=args.scenes_per_setup, setups=args.setups,
                    methods=methods, meshes=meshes, dev_scenes=dev, seed=args.seed, priors=priors or None,
                    efem_settings=settings or None, timeout=args.timeout, progress=not args.quiet,
                    readme=args.readme, pictures=not args.no_pictures)
    report = json.loads((Path(args.out) / "bench.json").read_text(encoding="utf-8"))  # the notes and counts too
    for note in report["notes"]:
        print(f"{PROG} bench: {note}", file=sys.stderr)
    print((Path(args.out) / "bench.md").read_text(encoding="utf-8"))
    c = report["counts"]
    n = len(report["rows"])
    print(f"wrote {Path(args.out) / 'bench.md'} and bench.json: {n} row{'s' if n != 1 else ''}; "
          f"scenes made {c['scenes_made']}, reused {c['scenes_reused']}; method runs {c['runs']}, "
          f"reused {c['runs_reused']}, failed {c['failed']}"
          + (f"; pictures in {Path(args.out) / 'pictures'}" if report["pictures"] else ""))
    return 0


# -- entry point -----------------------------------------------------------------------------------

class _one_line_warnings:
    """Show warnings as ``efem-np: warning: <message>``, without the source line (for the command's
    duration): a user of the command reads about their input, not about a line of our code."""

    def __enter__(self):
        import warnings

        self._saved = warnings.showwarning

        def show(message, category, filename, lineno, file=None, line=None):
            print(f"{PROG}: warning: {one_line(message) if isinstance(message, BaseException) else message}",
                  file=sys.stderr if file is None else file)

        warnings.showwarning = show
        return self

    def __exit__(self, *exc):
        import warnings

        warnings.showwarning = self._saved
        return False


def _note(text: str) -> None:
    """One line on stderr saying what was assumed about the input."""
    print(f"{PROG}: note: {text}", file=sys.stderr)


def _build_parser() -> argparse.ArgumentParser:
    from . import __version__

    parser = _Parser(prog=PROG, description="EFEM instance segmentation of scene point clouds "
                                            "on the CPU (NumPy + Numba).")
    parser.add_argument("--version", action="version", version=f"efem_np {__version__}")
    parser.add_argument("--traceback", action="store_true",
                        help="on an input error, show the full traceback (for bug reports)")
    # Subparsers inherit the parser class, so their usage errors are one line too.
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", title="commands",
                                       required=True)
    _add_info(subparsers)
    _add_train(subparsers)
    _add_segment(subparsers)
    _add_segment_many(subparsers)
    _add_make_scenes(subparsers)
    _add_eval(subparsers)
    _add_explain(subparsers)
    _add_baseline(subparsers)
    _add_bench(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the command line.

    Parameters
    ----------
    argv : list of str, optional
        The arguments without the program name; ``sys.argv[1:]`` when omitted.

    Returns
    -------
    int
        The exit code: 0 on success, 2 for bad usage or a rejected input.
    """
    parser = _build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version and usage errors: return the code, don't exit
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    from ._extras import MissingExtraError

    try:
        with _one_line_warnings():
            return int(args.func(args) or 0)
    except (ValueError, TypeError, FileNotFoundError, MissingExtraError) as exc:
        if args.traceback:
            raise
        print(f"{PROG}: error: {one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # stdout closed early (`efem-np segment ... | head`): every file is already written, so
        # stop quietly, and point stdout at devnull so the interpreter's final flush cannot fail
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
