"""efem_np: EFEM 3D instance segmentation (CVPR 2023) on the CPU, in NumPy and Numba.

Segment every instance of a category (mugs, chairs, bowls, bottles, cans) in a scene point cloud
with a SIM(3)-equivariant shape prior and expectation-maximisation, without scene-level training.

Only light modules are imported here: Open3D, Numba kernels and torch load on first use.
"""

__version__ = "0.1.0"

from .config import NetworkConfig

__all__ = [
    "NetworkConfig",
]
