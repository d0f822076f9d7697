"""efem_np: EFEM 3D instance segmentation (CVPR 2023) on the CPU, in NumPy and Numba.

Segment every instance of a category (mugs, chairs, bowls, bottles, cans) in a scene point cloud
with a SIM(3)-equivariant shape prior and expectation-maximisation, without scene-level training.

Open3D and torch are never imported here (torch only ever under `efem_np.train`).
"""

__version__ = "0.1.0"

from .evaluation import evaluate
from .io import read_points
from .prior import ShapePrior, UnknownPriorError, load_prior, shipped_priors
from .scenes import make_scene
from .segmentation import Segmentation, segment

# The pipeline a user runs, in its order. The network and weight-file internals live in
# `efem_np.nn` and `efem_np.nn.weights`, the solver in `efem_np.solver`.
__all__ = [
    "read_points",
    "load_prior",
    "shipped_priors",
    "ShapePrior",
    "UnknownPriorError",
    "segment",
    "Segmentation",
    "make_scene",
    "evaluate",
]
