"""The names of the scene categories and setups (no heavy imports: the CLI reads them for --help)."""

from ..families import CATEGORIES as _OBJECTS
from ..families import FAMILIES

SETUPS = ("z", "so3", "pile", "tree", "box", "shelf")
"""Table-top setups (the paper's mug setups; ``tree`` needs objects with a handle)."""

CHAIR_SETUPS = ("z", "so3", "pile", "room")
"""Setups for chairs, which stand on a floor (``room``: among walls, tables and a cabinet, seen as a scan)."""

KITCHEN = FAMILIES["kitchen"].categories
"""The categories of ``kitchen`` scenes (the authors' kitchen prior)."""

CATEGORIES = tuple(_OBJECTS) + tuple(name for name, f in FAMILIES.items() if len(f.categories) > 1)
"""Scene categories: one object category each, or a family's several (``kitchen``: bottles, bowls, cans and mugs)."""
