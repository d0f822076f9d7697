"""efem_np: EFEM 3D instance segmentation (CVPR 2023) on the CPU, in NumPy and Numba.

Segment every instance of a category (mugs, chairs, bowls, bottles, cans) in a scene point cloud
with a SIM(3)-equivariant shape prior and expectation-maximisation, without scene-level training.

Open3D and torch are never imported here (torch only ever under `efem_np.train`).
"""

__version__ = "0.1.0"

from .config import NetworkConfig
from .nn import Decoder, Encoder, Latent, parameter_shapes, random_parameters
from .nn.weights import WeightFile, WeightFileError, load_weights, read_header, save_weights
from .prior import ShapePrior, load_prior, shipped_priors
from .segmentation import Segmentation, segment

__all__ = [
    "NetworkConfig",
    "Encoder",
    "Decoder",
    "Latent",
    "parameter_shapes",
    "random_parameters",
    "WeightFile",
    "WeightFileError",
    "load_weights",
    "read_header",
    "save_weights",
    "ShapePrior",
    "load_prior",
    "shipped_priors",
    "segment",
    "Segmentation",
]
