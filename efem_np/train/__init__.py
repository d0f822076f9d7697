"""Training-side code (needs torch, the ``train`` extra): the torch twin of the network and exports.

Importing this package is cheap; torch loads on first use of one of its names, e.g.
``from efem_np.train import ShapePriorNet``.
"""

from __future__ import annotations

import importlib

__all__ = [
    "ShapePriorNet", "load_numpy_parameters", "sdf_loss_terms",
    "export_numpy", "save_prior", "to_authors_state_dict", "write_authors_checkpoint",
    "state_dict_from_authors", "config_from_state_dict", "check_state_dict", "convert_checkpoint",
    "TrainConfig", "TrainResult", "train", "network_for", "export_checkpoint", "AugmentConfig", "make_sample",
]

_WHERE = {
    "ShapePriorNet": "model", "load_numpy_parameters": "model", "sdf_loss_terms": "model",
    "export_numpy": "export", "save_prior": "export", "to_authors_state_dict": "export",
    "write_authors_checkpoint": "export", "state_dict_from_authors": "export",
    "config_from_state_dict": "export", "check_state_dict": "export", "convert_checkpoint": "export",
    "TrainConfig": "config", "network_for": "config", "TrainResult": "loop", "train": "loop",
    "export_checkpoint": "checkpoint",
    "AugmentConfig": "augment", "make_sample": "augment",
}


def __getattr__(name):
    if name in _WHERE:
        return getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + __all__)
