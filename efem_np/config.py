"""Configuration objects.

`NetworkConfig` describes one shape-prior network completely: every width, depth and flag of the
VN-DGCNN encoder and the ``inner`` SDF decoder. It is stored verbatim in the JSON header of every
weight file, so a weight file alone is enough to rebuild its network (NumPy or torch).

The authors' three configurations (docs/method.md §1.1) are available as `NetworkConfig.efem_mug()`,
`NetworkConfig.efem_chair()` and `NetworkConfig.efem_kitchen()`; smaller CPU-trainable networks are
the same code path with other numbers.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Mapping

from .families import FAMILIES

__all__ = ["NetworkConfig"]


@dataclass(frozen=True)
class NetworkConfig:
    """Architecture of a SIM(3)-equivariant shape prior.

    Parameters
    ----------
    feat_dims : tuple of int
        Vector channels of each encoder layer (its length is the number of layers).
    down_sample_layers, down_sample_factors : tuple of int
        At the start of layer ``down_sample_layers[j]`` the point set is reduced by farthest point
        sampling to ``N // down_sample_factors[j]`` points.
    atten_start_layer : int
        First layer that aggregates neighbours with VN attention instead of the mean. A value not
        smaller than the number of layers (the authors use 100) means no attention.
    atten_head_channels : int
        Channels per attention head (heads = width / this).
    res_global_start_layer : int or None
        First layer followed by a global residual convolution (concatenating the mean feature);
        ``None`` disables them.
    num_knn : int
        Neighbours in the dynamic kNN graph, the point itself included.
    use_dg : bool
        kNN in the current feature space (dynamic graph). When false, kNN on the 3D coordinates.
    c_dim : int
        Vector channels of the latent code z_so3 (and the length of z_inv).
    center_hidden : int
        Hidden width of the VN residual block that predicts the centre offset.
    center_pred_scale : bool
        Multiply the centre offset by `scale_factor` (the authors' kitchen prior).
    scale_factor : float
        The scale Θ_s is the mean channel norm of the pooled feature times this.
    leak_neg_slope : float
        Negative slope of the VN leaky ReLU.
    decoder_hidden, decoder_blocks : int
        Width and number of ResNet blocks of the SDF decoder.
    n_points : int
        N_O, the number of points the encoder is trained on and fed at inference.
    """

    feat_dims: tuple = (32, 32, 64, 64, 128, 256, 512)
    down_sample_layers: tuple = (2, 4, 5)
    down_sample_factors: tuple = (2, 4, 4)
    atten_start_layer: int = 100
    atten_head_channels: int = 16
    res_global_start_layer: int | None = 2
    num_knn: int = 16
    use_dg: bool = True
    c_dim: int = 256
    center_hidden: int = 128
    center_pred_scale: bool = False
    scale_factor: float = 64000.0
    leak_neg_slope: float = 0.2
    decoder_hidden: int = 256
    decoder_blocks: int = 5
    n_points: int = 512
    extra: Mapping[str, Any] = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self):
        object.__setattr__(self, "feat_dims", tuple(int(v) for v in self.feat_dims))
        object.__setattr__(self, "down_sample_layers", tuple(int(v) for v in self.down_sample_layers))
        object.__setattr__(self, "down_sample_factors", tuple(int(v) for v in self.down_sample_factors))
        self.validate()

    # -- derived quantities ----------------------------------------------------------------------
    @property
    def num_layers(self) -> int:
        return len(self.feat_dims)

    def has_attention(self, layer: int) -> bool:
        return layer >= self.atten_start_layer and layer >= 1

    def has_global_conv(self, layer: int) -> bool:
        return self.res_global_start_layer is not None and layer >= self.res_global_start_layer

    def points_per_layer(self, n_points: int | None = None) -> list[int]:
        """Number of points each encoder layer works on for an input of ``n_points``."""
        n = self.n_points if n_points is None else int(n_points)
        factors = dict(zip(self.down_sample_layers, self.down_sample_factors))
        counts = []
        for i in range(self.num_layers):
            if i in factors:
                n = n // factors[i]
            counts.append(n)
        return counts

    def min_input_points(self) -> int:
        """Smallest input size for which every kNN graph has `num_knn` candidate points.

        Layer i searches neighbours among the points of layer i-1 (the input for layer 0), so every
        count but the last must reach `num_knn`, and the last must be at least one point.
        """
        n = self.num_knn
        while True:
            counts = self.points_per_layer(n)
            if min(counts[:-1], default=n) >= self.num_knn and counts[-1] >= 1:
                return n
            n += 1

    # -- checks and (de)serialisation --------------------------------------------------------------
    def validate(self) -> None:
        def bad(msg):
            raise ValueError(f"invalid NetworkConfig: {msg}")

        if len(self.feat_dims) < 1 or any(c < 1 for c in self.feat_dims):
            bad(f"`feat_dims` must be positive widths, got {self.feat_dims}")
        if len(self.down_sample_layers) != len(self.down_sample_factors):
            bad("`down_sample_layers` and `down_sample_factors` must have the same length, got "
                f"{self.down_sample_layers} and {self.down_sample_factors}")
        if any(not 1 <= i < self.num_layers for i in self.down_sample_layers):
            bad(f"`down_sample_layers` must lie in 1..{self.num_layers - 1}, got {self.down_sample_layers}")
        if any(f < 1 for f in self.down_sample_factors):
            bad(f"`down_sample_factors` must be >= 1, got {self.down_sample_factors}")
        if self.atten_head_channels < 1:
            bad(f"`atten_head_channels` must be >= 1, got {self.atten_head_channels}")
        for i in range(1, self.num_layers):
            if self.has_attention(i) and self.feat_dims[i] % self.atten_head_channels:
                bad(f"attention layer {i} width {self.feat_dims[i]} is not a multiple of "
                    f"`atten_head_channels` {self.atten_head_channels}")
        if self.num_knn < 1:
            bad(f"`num_knn` must be >= 1, got {self.num_knn}")
        for name in ("c_dim", "center_hidden", "decoder_hidden", "n_points"):
            if int(getattr(self, name)) < 1:
                bad(f"`{name}` must be >= 1, got {getattr(self, name)}")
        if self.decoder_blocks < 0:
            bad(f"`decoder_blocks` must be >= 0, got {self.decoder_blocks}")
        if not self.scale_factor > 0:
            bad(f"`scale_factor` must be > 0, got {self.scale_factor}")
        if self.n_points < self.min_input_points():
            bad(f"`n_points` {self.n_points} leaves fewer than `num_knn` {self.num_knn} points in a "
                f"layer; use at least {self.min_input_points()}")

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d.pop("extra")
        for k, v in d.items():
            if isinstance(v, tuple):
                d[k] = list(v)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "NetworkConfig":
        names = {f.name for f in dataclasses.fields(cls)} - {"extra"}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"invalid NetworkConfig: unknown keys {unknown}; valid keys are {sorted(names)}")
        return cls(**dict(d))

    def replace(self, **changes) -> "NetworkConfig":
        return dataclasses.replace(self, **changes)

    # -- the authors' configurations (docs/method.md §1.1), from the family registry --------------------
    @classmethod
    def efem_mug(cls) -> "NetworkConfig":
        """The authors' mug prior (`mugs.yaml`): no attention, N_O = 512."""
        return cls(**FAMILIES["mug"].network)

    @classmethod
    def efem_kitchen(cls) -> "NetworkConfig":
        """The authors' four-category kitchen prior (`kit4cates.yaml`): centre offset × 64000."""
        return cls(**FAMILIES["kitchen"].network)

    @classmethod
    def efem_chair(cls) -> "NetworkConfig":
        """The authors' chair prior (`chairs.yaml`): VN attention from layer 2, N_O = 1024."""
        return cls(**FAMILIES["chair"].network)
