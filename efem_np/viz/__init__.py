"""Pictures of segmentations, EM runs, evaluations and priors: matplotlib figures and PNG files.

    >>> from efem_np import viz
    >>> from efem_np.solver.trace import trace_segment
    >>> fig = viz.plot_segmentation(seg, path="scene.png")         # instances, meshes, boxes, scores
    >>> seg, trace = trace_segment("scene.npz", priors=("mug",), seed=0)
    >>> fig = viz.plot_em_steps(trace, seg)                          # initial crops ... final
    >>> fig = viz.plot_pr_curves({"efem_np": res, "DBSCAN": res_db})  # evaluate(..., curves=True)
    >>> fig = viz.plot_prior_sheet("mug", n=8)                       # reconstructions of held-out shapes

Every ``plot_*`` function returns a `matplotlib.figure.Figure` (shown inline in a notebook after
``%matplotlib inline``; no pyplot state is created) and, with ``path=``, also writes it as a PNG
(atomically, `efem_np.io.atomic_write`).

One module per kind of picture: `scene` (a segmented scene, drawn with matplotlib or Open3D's
offscreen renderer, see there), `em_steps` (the proposals at the EM stages), `pr_curves`,
`prior_sheet` (a prior's reconstructions).

Views are ``"oblique"`` (azimuth −60°, elevation 30°), ``"top"``, ``"front"`` (from −y), ``"side"``
(from +x), or an ``(azimuth, elevation)`` pair in degrees, for a scene with Z up (`VIEWS`).
"""

from ._camera import VIEWS
from ._figure import save_png
from ._offscreen import RENDERERS, offscreen_available
from .em_steps import plot_em_steps
from .pr_curves import plot_pr_curves
from .prior_sheet import plot_prior_sheet
from .scene import plot_segmentation

__all__ = ["RENDERERS", "VIEWS", "offscreen_available", "save_png", "plot_segmentation", "plot_em_steps",
           "plot_pr_curves", "plot_prior_sheet"]
