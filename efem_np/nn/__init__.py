"""The frozen shape-prior network in NumPy + Numba (no torch).

`Encoder` maps point clouds to the SIM(3) latent `Latent`; `Decoder` evaluates the SDF and its
gradient. Parameter names and shapes are listed by `parameter_shapes`.
"""

from .decoder import Decoder
from .encoder import Encoder, Latent
from .params import decoder_parameter_shapes, encoder_parameter_shapes, parameter_shapes, random_parameters

__all__ = ["Encoder", "Decoder", "Latent", "parameter_shapes", "encoder_parameter_shapes",
           "decoder_parameter_shapes", "random_parameters"]
