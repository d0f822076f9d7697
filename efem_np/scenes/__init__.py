"""Synthetic table-top scenes with ground truth (the benchmark's setups, docs/method.md §5).

>>> from efem_np.scenes import make_scene, make_scenes
>>> scene = make_scene("mug", "pile", seed=0)                                  # doctest: +SKIP
>>> make_scenes("mug", "tree", 10, "runs/mug_tree", meshes="data/meshes/mug")  # doctest: +SKIP

Stages: `layout` (where the objects go), `render` (virtual depth cameras and fusion), `generate`
(whole scenes in the scene-file contract) and `preview` (a PNG per scene). Open3D, trimesh and
matplotlib are imported on first use.
"""

from ._names import CATEGORIES, CHAIR_SETUPS, KITCHEN, SETUPS

__all__ = ["CATEGORIES", "CHAIR_SETUPS", "KITCHEN", "SETUPS", "make_scene", "make_scenes", "save_preview"]


def make_scene(*args, **kwargs):
    """See `efem_np.scenes.generate.make_scene`."""
    from .generate import make_scene as _make_scene

    return _make_scene(*args, **kwargs)


def make_scenes(*args, **kwargs):
    """See `efem_np.scenes.generate.make_scenes`."""
    from .generate import make_scenes as _make_scenes

    return _make_scenes(*args, **kwargs)


def save_preview(*args, **kwargs):
    """See `efem_np.scenes.preview.save_preview`."""
    from .preview import save_preview as _save_preview

    return _save_preview(*args, **kwargs)
